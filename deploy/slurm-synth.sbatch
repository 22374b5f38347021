#!/usr/bin/env bash
# Render an iternet-rgbd dataset as a Slurm array job: each array task renders the scenes
# k with k % SLURM_ARRAY_TASK_COUNT == task index (iternet reads SLURM_ARRAY_TASK_ID,
# SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT when --shard-index/--shard-count are absent).
# Writes are atomic and finished views are skipped, so requeued or rerun tasks lose nothing.
#
#   sbatch --array=0-63 deploy/slurm-synth.sbatch /shared/datasets/iternet-rooms 3214
#
#SBATCH --job-name=iternet-synth
#SBATCH --cpus-per-task=32
#SBATCH --mem=8G
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --output=logs/synth-%A_%a.out
set -euo pipefail
OUT=${1:?usage: sbatch --array=0-N deploy/slurm-synth.sbatch OUT_DIR SCENES}
SCENES=${2:?number of scenes}
ITERNET=${ITERNET:-iternet}
# The same settings in every task (a mismatch is refused by dataset.json).
exec "$ITERNET" synth --out "$OUT" --scenes "$SCENES" --views 4 \
  --width 640 --height 480 --spp 512 --seed 0 --threads "${SLURM_CPUS_PER_TASK:-1}"
