#!/bin/bash
# Row ROW minus row BASE on the tuning sets of scripts/tuning/variant.sh, paired over frames: the bench's
# `paired-ROW` commands (`vfield eval --pair`, 1000 resamples) on the predictions variant.sh kept, one pair per
# seed, the mean difference over the seeds with its 95 % interval over frames; then the table (paired.py), with
# the differences at each seed and their interval over seeds (Student's t).
# Usage: scripts/tuning/paired.sh OUT BASE ROW "SEED ..."   (VFIELD: the binary to use)
# e.g.   scripts/tuning/paired.sh /work/eps vfield eps60 "0 1 2"
set -euo pipefail
V=$(realpath "${VFIELD:-target/release/vfield}")
O=$(realpath "$1"); BASE=$2; ROW=$3; SEEDS=$4
J=$O/jobs; P=$O/paired-$ROW-vs-$BASE; mkdir -p "$P"
pairs() { for s in $SEEDS; do echo "--pair $J/eval-$BASE-s$s/pred_$1 $J/eval-$ROW-s$s/pred_$1"; done; }
first=${SEEDS%% *}
# shellcheck disable=SC2046  # the pairs are words
"$V" eval --gt "$J/data-kitti/ds/training/label_2" --pred "$J/eval-$BASE-s$first/pred_kitti" --classes Car --metrics 3d \
  --bootstrap 1000 --pairs-json "$P/kitti.json" --quiet --split "$J/data-kitti/ds/ImageSets/val.txt" \
  --difficulties easy,moderate,hard $(pairs kitti) > "$P/kitti.txt" 2>&1
# shellcheck disable=SC2046
"$V" eval --gt "$O/sets/waymo/training/label_0" --pred "$J/eval-$BASE-s$first/pred_waymo" --classes Car --metrics 3d \
  --bootstrap 1000 --pairs-json "$P/waymo.json" --quiet --no-2d --transfer --iou Car=0.5 --difficulties visible \
  $(pairs waymo) > "$P/waymo.txt" 2>&1
# shellcheck disable=SC2046
"$V" eval --gt "$O/sets/crashd/kitti/training/label_2" --pred "$J/eval-$BASE-s$first/pred_crashd" --classes Car \
  --metrics 3d --bootstrap 1000 --pairs-json "$P/crashd.json" --quiet --no-2d \
  --crashd-splits "$O/sets/crashd/kitti/ImageSets" --difficulties visible $(pairs crashd) > "$P/crashd.txt" 2>&1
python3 "$(dirname "$0")/paired.py" "$O" "$BASE" "$ROW" "$SEEDS"
