#!/bin/bash
# One-sided fields (docs/METHOD.md, "One-sided slides"): is the field rows' range bias on damaged cars (docs/RESULTS.md,
# "Where the damage's cost goes") made by fields that slide cars' points towards the sensor? For one seed of a
# bench run BENCH, learns a bank with the bench's fields recipe plus `[field] slide = SLIDE` (`away`: dents only)
# against that seed's standard detector, trains the bench's 3D-VField recipe with it, and evaluates it beside the
# run's standard and 3D-VField detectors of the same seed on tuning sets that no table reports: KITTI-like seed
# 1007 (200 frames), CrashD-like seed 21 (600 scenes), Waymo-like seed 1013 (200 frames). Then the box errors with
# their oracles (scripts/bench_box_errors.sh) on the KITTI-like and the normal CrashD-like cars.
# Usage: scripts/tuning/slide.sh BENCH SEED OUT [SLIDE]   (VFIELD: the binary to use; rerun to continue)
set -euo pipefail
V=$(realpath "${VFIELD:-target/release/vfield}")
B=$(realpath "$1"); S=$2; mkdir -p "$3"; O=$(realpath "$3"); SLIDE=${4:-away}
HERE=$(cd "$(dirname "$0")" && pwd)
J=$O/jobs; mkdir -p "$J"
cd "$B"   # the bench's configs name their files relative to the run folder

# The tuning sets, laid out as a bench run's data jobs so that bench_box_errors.sh reads them.
if [ ! -f "$J/data-kitti/ds/ImageSets/val.txt" ]; then
  "$V" sim kitti --frames 200 --seed 1007 --out "$O/sets/kitti" --quiet
  mkdir -p "$J/data-kitti/ds/ImageSets"
  ln -sfn "$O/sets/kitti/training" "$J/data-kitti/ds/training"
  cat "$O/sets/kitti/ImageSets/train.txt" "$O/sets/kitti/ImageSets/val.txt" | sort > "$J/data-kitti/ds/ImageSets/val.txt.tmp"
  mv "$J/data-kitti/ds/ImageSets/val.txt.tmp" "$J/data-kitti/ds/ImageSets/val.txt"
fi
[ -f "$O/sets/crashd/vfield-manifest.json" ] || "$V" sim crashd --frames 600 --seed 21 --out "$O/sets/crashd" --quiet
mkdir -p "$J/data-crashd"; ln -sfn "$O/sets/crashd" "$J/data-crashd/ds"
[ -f "$O/sets/waymo/vfield-manifest.json" ] || "$V" sim waymo --frames 200 --seed 1013 --out "$O/sets/waymo" --quiet

# The one-sided bank: the bench's fields recipe (all six variants in one process, not six shards).
BANK=$O/bank-$SLIDE-s$S.safetensors
if [ ! -f "$BANK" ]; then
  { sed "s/^name = .*/name = \"tuning-$SLIDE-s$S\"/" "$B/jobs/fields-s$S-0of6/learn.toml"; printf '[field]\nslide = "%s"\n' "$SLIDE"; } \
    > "$O/learn-$SLIDE-s$S.toml"
  "$V" learn --run "$B/jobs/train-standard-s$S/run" --data "$B/jobs/data-kitti/ds" --out "$BANK" \
    --config "$O/learn-$SLIDE-s$S.toml" --device flex --quiet > "$O/learn-$SLIDE-s$S.log" 2>&1
fi

# The detector: the bench's 3D-VField recipe with the one-sided bank.
T=$O/train-$SLIDE-s$S
mkdir -p "$T"
sed -e "s/^name = .*/name = \"tuning-$SLIDE-s$S\"/" -e "s#^bank = .*#bank = \"$BANK\"#" \
  "$B/jobs/train-vfield-s$S/config.toml" > "$T/config.toml"
grep -q "^bank = \"$BANK\"" "$T/config.toml" || { echo "no bank line in the 3D-VField config" >&2; exit 1; }
[ -f "$T/run/done" ] || { "$V" train --config "$T/config.toml" --data "$B/jobs/data-kitti/ds" --out "$T/run" \
  --resume --quiet --device flex > "$T/log.txt" 2>&1 && touch "$T/run/done"; }

# Predictions and APs of the three detectors on the tuning sets (the bench's eval commands).
for row in standard vfield "$SLIDE"; do
  case $row in standard | vfield) R=$B/jobs/train-$row-s$S/run ;; *) R=$T/run ;; esac
  E=$J/eval-$row-s$S; mkdir -p "$E"
  [ -f "$E/done" ] && continue
  "$V" predict --run "$R" --data "$J/data-kitti/ds" --split val --out "$E/pred_kitti" --device flex > "$E/log.txt"
  "$V" eval --gt "$J/data-kitti/ds/training/label_2" --pred "$E/pred_kitti" --classes Car --bootstrap 1000 \
    --json "$E/kitti.json" --quiet --split "$J/data-kitti/ds/ImageSets/val.txt" >> "$E/log.txt"
  "$V" predict --run "$R" --data "$O/sets/crashd/kitti" --split "" --out "$E/pred_crashd" --device flex >> "$E/log.txt"
  "$V" eval --gt "$O/sets/crashd/kitti/training/label_2" --pred "$E/pred_crashd" --classes Car --bootstrap 1000 \
    --json "$E/crashd.json" --quiet --no-2d --crashd-splits "$O/sets/crashd/kitti/ImageSets" \
    --groups-json "$E/crashd_groups.json" >> "$E/log.txt"
  "$V" predict --run "$R" --data "$O/sets/waymo" --split "" --out "$E/pred_waymo" --device flex --transfer >> "$E/log.txt"
  "$V" eval --gt "$O/sets/waymo/training/label_0" --pred "$E/pred_waymo" --classes Car --bootstrap 1000 \
    --json "$E/waymo.json" --quiet --no-2d --transfer --iou Car=0.5 >> "$E/log.txt"
  touch "$E/done"
done

VFIELD=$V "$HERE/../bench_box_errors.sh" "$O" "$O/box_errors-s$S" "standard vfield $SLIDE" "$S"
python3 "$HERE/slide.py" "$O" "$SLIDE" "$S"
