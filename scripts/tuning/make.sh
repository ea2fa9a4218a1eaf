#!/bin/bash
# A tuning split for field-learning choices: a folder whose train split is the embedded benchmark's (DATA, e.g.
# the learning check's `vfield sim kitti --frames 600 --seed 7`) and whose val split is 200 frames of another
# seed (1007), which no table reports. Usage: scripts/tuning/make.sh DATA OUT  (VFIELD: the binary to use).
set -euo pipefail
V=${VFIELD:-target/release/vfield}
S=$(realpath "$1"); mkdir -p "$2"; O=$(realpath "$2")
[ -f "$O/raw/vfield-manifest.json" ] || "$V" sim kitti --frames 200 --seed 1007 --out "$O/raw"
rm -rf "$O/data"; mkdir -p "$O/data/ImageSets" "$O/data/training/"{velodyne,label_2,calib}
link() { # source folder, source id, new id
  ln -s "$1/training/velodyne/$2.bin" "$O/data/training/velodyne/$3.bin"
  ln -s "$1/training/label_2/$2.txt" "$O/data/training/label_2/$3.txt"
  ln -s "$1/training/calib/$2.txt" "$O/data/training/calib/$3.txt"
}
while read -r id; do link "$S" "$id" "$id"; done < "$S/ImageSets/train.txt"
cp "$S/ImageSets/train.txt" "$O/data/ImageSets/train.txt"
: > "$O/data/ImageSets/val.txt"
for f in "$O"/raw/training/velodyne/*.bin; do
  id=$(basename "$f" .bin); n=$(printf "%06d" $((10#$id + 100000)))
  link "$O/raw" "$id" "$n"; echo "$n" >> "$O/data/ImageSets/val.txt"
done
wc -l "$O"/data/ImageSets/*.txt
