#!/bin/bash
# Is the bank under-learned? The full variant (ray, inverse-distance k = 2, clamp on, G = 12), one variant, learned
# for 30 epochs with the ASR on all the tuning frames after every epoch, at the default learning rate (0.05) and
# at 4x it; the default profile learns 5 epochs. Usage: scripts/tuning/schedule.sh RUN OUT [SEEDS]
# (RUN: the detector's run folder; OUT: make.sh's folder; SEEDS: default "0").
set -uo pipefail
V=$(realpath "${VFIELD:-target/release/vfield}")
RUN=$(realpath "$1"); cd "$2"
for seed in ${3:-0}; do
  for lr in 0.05 0.2; do
    name="sched_lr${lr}_s$seed"
    [ -f "$name.safetensors" ] && continue
    printf 'name = "%s"\n[field]\naggregation = "inverse-distance"\nk = 2\nclamp = true\n[grouping]\ngroups = 12\noffset_bins = 0\n[learn]\nvariant = "full"\nvariants = 1\nepochs = 30\nlr = %s\nseed = %s\nval_every = 1\nepoch_val_frames = 0\nmax_frames = 0\nmax_val_frames = 0\npatience = 0\n' "$name" "$lr" "$seed" > "$name.toml"
    /usr/bin/time -f "%e s" "$V" learn --run "$RUN" --data data --out "$name.safetensors" --config "$name.toml" --quiet > "$name.log" 2>&1
    echo "$name $(tail -2 "$name.log" | tr '\n' ' ')"
  done
done
