#!/bin/bash
# Learn a field bank as a Slurm array job: one task per shard of the N variants, then merge.
#
#   sbatch --array=0-5 docs/distributed/learn.sbatch            # 6 shards (one variant each for N = 6)
#   sbatch --dependency=afterok:JOBID docs/distributed/merge.sbatch
#
# `vfield learn` reads SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT itself; a retried task resumes from its
# checkpoints and rewrites its shard with the same bytes. Adjust the paths and resources to your cluster.
#SBATCH --job-name=vfield-learn
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --output=logs/vfield-learn-%A_%a.out
set -euo pipefail
RUN=${RUN:-runs/pointpillars_kitti}         # the detector run (`vfield train --out`)
DATA=${DATA:-datasets/kitti}                # the dataset
OUT=${OUT:-banks/kitti.safetensors}         # shards become banks/kitti.shard-I-of-K.safetensors
CONFIG=${CONFIG:-configs/learn.toml}
vfield learn --run "$RUN" --data "$DATA" --out "$OUT" --config "$CONFIG" --device "${DEVICE:-flex}"
