#!/bin/bash
# Where a bench run's rows lose their 3D AP: `vfield eval --box-errors-json` of every (row, seed) on the KITTI-like val
# split and on the CrashD-like normal cars (clean and crash), from the predictions the eval jobs kept, then one
# table per set (scripts/bench_box_errors.py).
# Usage: scripts/bench_box_errors.sh RUN_DIR OUT "ROW ..." "SEED ..."   (VFIELD: the binary to use)
# e.g.   scripts/bench_box_errors.sh /work/bk/s3 /work/t/be "standard vfield no-learn" "0 1 2"
set -euo pipefail
V=$(realpath "${VFIELD:-target/release/vfield}")
J=$(realpath "$1")/jobs; mkdir -p "$2"; O=$(realpath "$2")
C=$J/data-crashd/ds/kitti
cat "$C"/ImageSets/1?_*.txt > "$O/normal_crash.txt"
cat "$C"/ImageSets/clean_ex1?.txt > "$O/normal_clean.txt"
for s in $4; do
  for r in $3; do
    E=$J/eval-$r-s$s
    [ -d "$E/pred_crashd" ] || { echo "no predictions in $E: skipped"; continue; }
    for g in crash clean; do
      "$V" eval --gt "$C/training/label_2" --pred "$E/pred_crashd" --classes Car --no-2d \
        --split "$O/normal_$g.txt" --difficulties visible --box-errors-json "$O/$r-s$s-$g.json" \
        > "$O/$r-s$s-$g.txt"
    done
    "$V" eval --gt "$J/data-kitti/ds" --pred "$E/pred_kitti" --classes Car --split val \
      --box-errors-json "$O/$r-s$s-kitti.json" > "$O/$r-s$s-kitti.txt"
  done
done
python3 "$(dirname "$0")/bench_box_errors.py" "$O" "$3" "$4"
