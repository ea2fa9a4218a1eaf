#!/bin/bash
# k = 1 (nearest) against k = 2 (inverse-distance, the default; sum, clamped) with the ray constraint: full
# variant, G = 12, clamp on, 3 epochs, seeds 0-2, the ASR on the tuning split that make.sh builds.
# Usage: scripts/tuning/study.sh RUN OUT  (RUN: the detector's run folder; OUT: make.sh's folder).
set -uo pipefail
V=$(realpath "${VFIELD:-target/release/vfield}")
RUN=$(realpath "$1"); cd "$2"
for seed in 0 1 2; do
  for c in "nearest 1" "inverse-distance 2" "sum 2"; do
    set -- $c; name="$1_k$2_s$seed"
    [ -f "$name.safetensors" ] && continue
    printf 'name = "%s"\n[field]\naggregation = "%s"\nk = %s\nclamp = true\n[grouping]\ngroups = 12\noffset_bins = 0\n[learn]\nvariant = "full"\nvariants = 1\nepochs = 3\nseed = %s\nval_every = 0\nmax_frames = 0\nmax_val_frames = 0\n' "$name" "$1" "$2" "$seed" > "$name.toml"
    /usr/bin/time -f "%e s" "$V" learn --run "$RUN" --data data --out "$name.safetensors" --config "$name.toml" --quiet > "$name.log" 2>&1
    echo "$name $(tail -2 "$name.log" | tr '\n' ' ')"
  done
done
