#!/bin/bash
# The CrashD-like damage calibration (docs/EVALUATION.md, "The CrashD-like damage calibrated"): renders the tuning
# set `vfield sim crashd --frames 600 --seed 21` (the reported set is seed 11), predicts it with a standard-recipe
# detector RUN that no table reports, and prints each fine group's crash / clean change beside the paper's
# PointPillars (supp. Table 11). Usage: scripts/tuning/damage.sh RUN OUT  (VFIELD: the binary to use).
set -euo pipefail
V=${VFIELD:-target/release/vfield}
RUN=$1; D=$2
rm -rf "$D"; mkdir -p "$D"
"$V" sim crashd --frames 600 --seed 21 --out "$D/ds" --quiet
"$V" predict --run "$RUN" --data "$D/ds/kitti" --split "" --out "$D/pred" --device flex | tail -1
"$V" eval --gt "$D/ds/kitti/training/label_2" --pred "$D/pred" --classes Car --no-2d \
  --crashd-splits "$D/ds/kitti/ImageSets" --groups-json "$D/groups.json" --quiet > /dev/null
python3 "$(dirname "$0")/damage.py" "$D/groups.json"
