#!/bin/bash
# What sharing the L2 stage saves (docs/BENCHMARKS.md, "L2, removal and generation share their first
# optimisation"): removal and generation each alone in a fresh cache, then L2, removal and generation one after
# the other in one cache; the wall times, the reported time per object, and whether the examples are the same
# bytes. Usage: scripts/baselines_shared_stage.sh RUN DATA OUT  (DATA with ImageSets/val.txt; VFIELD: the binary).
set -euo pipefail
V=${VFIELD:-target/release/vfield}
R=$1; D=$2; O=$3
rm -rf "$O"; mkdir -p "$O"
timed() { # label, then the vfield arguments
  local label=$1; shift
  local s; s=$(date +%s.%N)
  "$V" "$@" > /dev/null 2> "$O/$label.err"
  echo "$label: $(echo "$(date +%s.%N) - $s" | bc) s wall"
}
attack() { echo attack --run "$R" --method "$1" --data "$D" --split val --out "$O/$2" --cache "$O/$3"; }
timed removal_alone $(attack removal removal_alone cache_removal)
timed generation_alone $(attack generation generation_alone cache_generation)
timed l2_shared $(attack l2 l2_shared cache_shared)
timed removal_shared $(attack removal removal_shared cache_shared)
timed generation_shared $(attack generation generation_shared cache_shared)
grep -h "kept L2 stage" "$O"/*_shared.err
for m in removal generation; do
  python3 - "$O" "$m" <<'PY'
import json, sys
o, m = sys.argv[1:]
a, b = (json.load(open(f"{o}/{m}_{k}/attack.json")) for k in ("alone", "shared"))
print(f"{m}: reported {a['seconds_per_object']:.4f} s per object alone, {b['seconds_per_object']:.4f} shared; "
      f"ASR {a['asr_percent']:.2f} / {b['asr_percent']:.2f} %")
PY
  for f in "$O/cache_$m"/"$m"-*/*.bin; do
    cmp "$f" "$O/cache_shared/$(basename "$(dirname "$f")")/$(basename "$f")"
  done
  echo "$m: every cached example byte-identical"
done
