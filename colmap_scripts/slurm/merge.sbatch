#!/usr/bin/env bash
#SBATCH --job-name=tiepoint-merge
# The merge after a match array (match_array.sbatch): `tiepoint merge_shards
# --require_complete` writes every shard's pairs into DATABASE in one transaction, or,
# when any pair of the list is in no shard store, names the missing pairs and writes
# nothing. The database then holds what one `tiepoint match` run with the same options
# writes.
#
# Usage: sbatch [--dependency=afterok:ARRAY_JOB_ID] \
#            colmap_scripts/slurm/merge.sbatch DATABASE IMAGES SHARD_STORE [MATCH ARGS...]
#   the arguments of match_array.sbatch; MATCH ARGS must be those the shards used.
# Environment: TIEPOINT, TIEPOINT_REPO as in match_array.sbatch.
# Exit codes: those of `tiepoint merge_shards --require_complete`: 0 written; 2 pairs
# missing (named in the log, nothing written) or failed.
set -euo pipefail

name=merge.sbatch
if [[ $# -lt 3 ]]; then
    echo "usage: sbatch colmap_scripts/slurm/$name DATABASE IMAGES SHARD_STORE [MATCH ARGS...]" >&2
    exit 2
fi
database=$1
images=$2
store=$3
shift 3

# Under sbatch this file runs from a copy in Slurm's spool folder, not from the checkout.
if [[ -z ${TIEPOINT_REPO:-} ]]; then
    if [[ -n ${SLURM_JOB_ID:-} && -f ${SLURM_SUBMIT_DIR:-}/colmap_scripts/slurm/$name ]]; then
        TIEPOINT_REPO=$SLURM_SUBMIT_DIR
    elif [[ -z ${SLURM_JOB_ID:-} ]]; then
        TIEPOINT_REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
    fi
fi
if [[ -z ${TIEPOINT:-} ]]; then
    TIEPOINT=$(command -v tiepoint || echo "${TIEPOINT_REPO:-.}/target/release/tiepoint")
fi
if [[ ! -x $TIEPOINT ]]; then
    echo "$name: tiepoint binary $TIEPOINT not found (set TIEPOINT, put tiepoint on PATH, or set TIEPOINT_REPO to a checkout with target/release/tiepoint)" >&2
    exit 2
fi
# Without CPU binding rayon would size its pool to the node, not to the job.
cpus=${SLURM_CPUS_PER_TASK:-${SLURM_JOB_CPUS_PER_NODE:-}}
if [[ $cpus =~ ^[0-9]+$ && -z ${RAYON_NUM_THREADS:-} ]]; then
    export RAYON_NUM_THREADS=$cpus
fi

echo "$name: $TIEPOINT merge_shards --database_path $database --image_path $images --shard_store $store --require_complete${*:+ $*}"
exec "$TIEPOINT" merge_shards --database_path "$database" --image_path "$images" \
    --shard_store "$store" --require_complete "$@"
