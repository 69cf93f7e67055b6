#!/bin/bash
# One shard of a cluster bake, as one task of a Slurm job array (submit with `submit`, or
# `sbatch --array=0-$((N-1)) bake-array.sbatch SCENE SHARDS_DIR N [bake options...]`).
# Array task K bakes shard K/N into SHARDS_DIR (shard-K-of-N.cache + .json); N is passed
# explicitly because a retried task (`--array=K`) sees SLURM_ARRAY_TASK_COUNT=1.
#
# Environment: OBSCURANCE_BIN (default `obscurance` on PATH). OBSCURANCE_FAIL_SHARD=K makes
# task K fail before baking: fault injection for testing the retry path, never set in production.
#SBATCH --job-name=obscurance-bake
#SBATCH --ntasks=1
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: sbatch --array=0-(N-1) $0 SCENE SHARDS_DIR N [bake options...]" >&2; exit 2; }
scene=$1 shards_dir=$2 n=$3
shift 3
: "${SLURM_ARRAY_TASK_ID:?not running as a Slurm array task}"
if [ "${OBSCURANCE_FAIL_SHARD:-}" = "$SLURM_ARRAY_TASK_ID" ]; then
  echo "obscurance: shard $SLURM_ARRAY_TASK_ID/$n fails on purpose (OBSCURANCE_FAIL_SHARD)" >&2
  exit 1
fi
exec "${OBSCURANCE_BIN:-obscurance}" bake "$scene" -o "$shards_dir" --shard auto --shards "$n" --quiet "$@"
