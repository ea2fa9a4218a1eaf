#!/bin/bash
# A variant of the learned fields, measured on tuning sets: for one seed of a bench run BENCH, learns a bank with the
# bench's fields recipe plus FIELD (TOML lines for the learn config's `[field]` table, e.g. `slide = "away"` or
# `eps = 0.6`) against that seed's standard detector, trains the bench's 3D-VField recipe with it (the bank carries
# its field parameters), and evaluates it as row NAME beside the run's standard and 3D-VField detectors of the same
# seed on tuning sets that no table reports: KITTI-like seed 1007 (200 frames), CrashD-like seed 21 (600 scenes),
# Waymo-like seed 1013 (200 frames). Then the box errors with their oracles (scripts/bench_box_errors.sh) on the
# KITTI-like and the normal CrashD-like cars, and the APs (scripts/tuning/variant.py).
# With BANK set to a bank file, nothing is learned and FIELD must be empty: the row trains with that bank (e.g. another
# seed's, to tell what a bank does from what its training seed does).
# NAME names the variant: its bank, detector and evaluation are kept under OUT and reused by a rerun, so another
# FIELD or BANK needs another NAME.
# Usage: scripts/tuning/variant.sh BENCH SEED OUT NAME FIELD   (VFIELD: the binary to use; rerun to continue)
# e.g.   scripts/tuning/variant.sh /work/bk/big5 0 /work/eps eps60 'eps = 0.6'
#        BANK=/work/bk/big5/jobs/bank-s0/bank.safetensors scripts/tuning/variant.sh /work/bk/big5 2 /work/eps bank0 ''
set -euo pipefail
V=$(realpath "${VFIELD:-target/release/vfield}")
B=$(realpath "$1"); S=$2; mkdir -p "$3"; O=$(realpath "$3"); NAME=$4; FIELD=$5
case $NAME in standard | vfield | *[!a-z0-9-]*) echo "NAME: letters, digits and -, not standard or vfield" >&2; exit 2 ;; esac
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

# The bank: the bench's fields recipe plus FIELD (all six variants in one process, not six shards).
if [ -n "${BANK:-}" ]; then
  [ -z "$FIELD" ] || { echo "FIELD must be empty with BANK (the bank carries its field parameters)" >&2; exit 2; }
  BANK=$(realpath "$BANK")
else
  BANK=$O/bank-$NAME-s$S.safetensors
  if [ ! -f "$BANK" ]; then
    { sed "s/^name = .*/name = \"tuning-$NAME-s$S\"/" "$B/jobs/fields-s$S-0of6/learn.toml"; printf '[field]\n%s\n' "$FIELD"; } \
      > "$O/learn-$NAME-s$S.toml"
    "$V" learn --run "$B/jobs/train-standard-s$S/run" --data "$B/jobs/data-kitti/ds" --out "$BANK" \
      --config "$O/learn-$NAME-s$S.toml" --device flex --quiet > "$O/learn-$NAME-s$S.log" 2>&1
  fi
fi

# The detector: the bench's 3D-VField recipe with that bank.
T=$O/train-$NAME-s$S
mkdir -p "$T"
sed -e "s/^name = .*/name = \"tuning-$NAME-s$S\"/" -e "s#^bank = .*#bank = \"$BANK\"#" \
  "$B/jobs/train-vfield-s$S/config.toml" > "$T/config.toml"
grep -q "^bank = \"$BANK\"" "$T/config.toml" || { echo "no bank line in the 3D-VField config" >&2; exit 1; }
[ -f "$T/run/done" ] || { "$V" train --config "$T/config.toml" --data "$B/jobs/data-kitti/ds" --out "$T/run" \
  --resume --quiet --device flex > "$T/log.txt" 2>&1 && touch "$T/run/done"; }

# Predictions and APs of the three detectors on the tuning sets (the bench's eval commands).
for row in standard vfield "$NAME"; do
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

VFIELD=$V "$HERE/../bench_box_errors.sh" "$O" "$O/box_errors-s$S" "standard vfield $NAME" "$S"
python3 "$HERE/variant.py" "$O" "$NAME" "$S"
