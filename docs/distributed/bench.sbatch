#!/bin/bash
# The benchmark (`vfield bench kitti`) as a Slurm array job: every task runs its share of the jobs (the i-th job of
# the plan belongs to task i mod K) in one shared run folder, waiting for the done markers of what it needs from the
# others; then one job writes the report.
#
#   jid=$(sbatch --parsable --array=0-7 docs/distributed/bench.sbatch)
#   sbatch --dependency=afterok:$jid --wrap "vfield bench report ${OUT:-/shared/bench-kitti}"
#
# `vfield bench kitti` reads SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT itself (and hides them from the steps
# it runs). A requeued task reuses every job that is done and continues its own from their checkpoints. Give every
# task the same options: the run folder's bench.json refuses another profile, seed count or sources.
#SBATCH --job-name=vfield-bench
#SBATCH --cpus-per-task=8
#SBATCH --mem=32G
#SBATCH --time=24:00:00
#SBATCH --output=logs/vfield-bench-%A_%a.out
set -euo pipefail
OUT=${OUT:-/shared/bench-kitti}
vfield bench kitti --profile "${PROFILE:-default}" --seeds "${SEEDS:-3}" --out "$OUT" --device "${DEVICE:-flex}" --quiet
