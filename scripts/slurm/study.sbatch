#!/bin/bash
# The Phase II study as a Slurm array: task I of N runs `glassbox study --shard I/N` into its own
# folder OUT/shard_I (resumable: a task cancelled or failed and submitted again skips the runs it
# finished). Then, once every task is done:
#
#     glassbox study merge --out OUT/all OUT/shard_*
#
# Usage (N is given explicitly, so that a single resubmitted task knows the split):
#
#     sbatch --array=1-16 scripts/slurm/study.sbatch 16 /scratch/study --track data/ethz
#     sbatch --array=3    scripts/slurm/study.sbatch 16 /scratch/study --track data/ethz   # redo task 3
#
# GLASSBOX names the binary (default: `glassbox` on the PATH); each task runs on
# SLURM_CPUS_PER_TASK threads. docs/study.md, "On a cluster".
#SBATCH --job-name=glassbox-study
#SBATCH --cpus-per-task=2
#SBATCH --output=glassbox-study_%A_%a.log
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: sbatch --array=1-N study.sbatch N OUT [glassbox study options...]" >&2
  exit 2
fi
shards=$1
out=$2
shift 2
task=${SLURM_ARRAY_TASK_ID:?not a Slurm array task (sbatch --array=1-N)}
if ! [ "$task" -ge 1 ] 2>/dev/null || [ "$task" -gt "$shards" ]; then
  echo "array task $task outside 1..$shards" >&2
  exit 2
fi
mkdir -p "$out"
exec "${GLASSBOX:-glassbox}" study --quiet --jobs "${SLURM_CPUS_PER_TASK:-1}" \
  --shard "$task/$shards" --out "$out/shard_$task" "$@"
