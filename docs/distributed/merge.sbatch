#!/bin/bash
# Join the shards of docs/distributed/learn.sbatch into one bank (run after it: --dependency=afterok:JOBID).
#SBATCH --job-name=vfield-merge
#SBATCH --output=logs/vfield-merge-%j.out
set -euo pipefail
OUT=${OUT:-banks/kitti.safetensors}
vfield bank merge --out "$OUT" "${OUT%.safetensors}".shard-*-of-*.safetensors
