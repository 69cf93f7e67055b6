#!/bin/bash
# Merge the shards of a cluster bake into the files one bake writes. Submitted by `submit`
# with --dependency=afterok:<array job> --kill-on-invalid-dep=yes, so it runs only when every
# shard succeeded, and is cancelled (rather than pending forever) when one failed.
#SBATCH --job-name=obscurance-merge
#SBATCH --ntasks=1
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: sbatch $0 SHARDS_DIR OUT_DIR [merge options...]" >&2; exit 2; }
shards_dir=$1 out_dir=$2
shift 2
exec "${OBSCURANCE_BIN:-obscurance}" merge "$shards_dir" -o "$out_dir" "$@"
