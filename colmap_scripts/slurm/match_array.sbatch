#!/usr/bin/env bash
#SBATCH --job-name=tiepoint-match
# One shard of `tiepoint match`, as one task of a Slurm job array: task K of N matches
# its share of the pair list into SHARD_STORE/shard-K-of-N/ and never writes the
# database (merge.sbatch does, once every task has finished).
#
# Usage: sbatch --array=0-(N-1) [--cpus-per-task=C] [--mem=M] \
#            colmap_scripts/slurm/match_array.sbatch DATABASE IMAGES SHARD_STORE [MATCH ARGS...]
#   DATABASE     the COLMAP database merge.sbatch will write (need not exist yet)
#   IMAGES       the image folder
#   SHARD_STORE  the folder of the shard stores, on storage every node sees
#   MATCH ARGS   further `tiepoint match` options, the same for every task and for the
#                merge (e.g. --single_camera --max_image_size 1024)
# The arguments go after the script's path, as for any batch script; colmap_scripts/
# slurm/submit.sh submits this with the merge and the mapping after it.
#
# Which shard: `--shard auto` by default, i.e. K = SLURM_ARRAY_TASK_ID -
# SLURM_ARRAY_TASK_MIN and N = SLURM_ARRAY_TASK_COUNT, right for an array 0-(N-1).
# To run one shard again, set SHARD_COUNT=N: then K = SLURM_ARRAY_TASK_ID, N =
# SHARD_COUNT (`--shard K/N`), so that
#     SHARD_COUNT=4 sbatch --array=2 colmap_scripts/slurm/match_array.sbatch DB IMAGES STORE
# runs shard 2 of 4 (Slurm sets SLURM_ARRAY_TASK_MIN=2 and SLURM_ARRAY_TASK_COUNT=1 for
# that job, which `--shard auto` would read as shard 0 of 1: without SHARD_COUNT an array
# that is not 0-(N-1) in steps of 1 is refused). SHARD_INDEX=K instead of
# an array index runs shard K of SHARD_COUNT as a plain job. A rerun skips the pairs its
# store already holds.
#
# Resources: per task, as sbatch options at submission: --cpus-per-task=C (the
# matcher's threads: RAYON_NUM_THREADS is set to the job's CPUs unless already set,
# since a node without CPU binding would let every task take all its CPUs) and
# --mem=M (e.g. 8G).
# Environment:
#   TIEPOINT       tiepoint binary (default: `tiepoint` on PATH, else
#                  TIEPOINT_REPO/target/release/tiepoint)
#   TIEPOINT_REPO  the checkout (submit.sh sets it; default: the submission folder when
#                  it is one, else the checkout this file is in, when run without sbatch)
#   SHARD_COUNT, SHARD_INDEX  as above
# Exit codes: those of `tiepoint match`, except 1 (finished, some inputs skipped, named
# in the log): that is 0 here, as in pipeline.sh, so that the merge runs and decides
# (its --require_complete refuses a pair list with pairs missing); 2 failed.
set -euo pipefail

name=match_array.sbatch
if [[ $# -lt 3 ]]; then
    echo "usage: sbatch --array=0-(N-1) colmap_scripts/slurm/$name DATABASE IMAGES SHARD_STORE [MATCH ARGS...]" >&2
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

if [[ -n ${SHARD_COUNT:-} ]]; then
    index=${SHARD_INDEX:-${SLURM_ARRAY_TASK_ID:-}}
    if [[ ! $SHARD_COUNT =~ ^[1-9][0-9]*$ ]]; then
        echo "$name: SHARD_COUNT must be a positive count, not '$SHARD_COUNT'" >&2
        exit 2
    fi
    if [[ ! $index =~ ^[0-9]+$ ]]; then
        echo "$name: SHARD_COUNT is set but there is no shard index (submit with --array=K or set SHARD_INDEX=K)" >&2
        exit 2
    fi
    if ((index >= SHARD_COUNT)); then
        echo "$name: shard index $index is not below SHARD_COUNT=$SHARD_COUNT (shards are 0..$((SHARD_COUNT - 1)))" >&2
        exit 2
    fi
    shard=$index/$SHARD_COUNT
elif [[ -n ${SHARD_INDEX:-} ]]; then
    echo "$name: SHARD_INDEX needs SHARD_COUNT" >&2
    exit 2
elif [[ -n ${SLURM_ARRAY_TASK_ID:-} ]]; then
    # `--shard auto` is right only for an array 0-(N-1): a resubmitted part of one
    # (--array=2) would silently match everything as shard 0 of 1.
    if [[ ${SLURM_ARRAY_TASK_MIN:-0} != 0 || ${SLURM_ARRAY_TASK_STEP:-1} != 1 ]]; then
        echo "$name: the array's indices are ${SLURM_ARRAY_TASK_MIN:-?}..${SLURM_ARRAY_TASK_MAX:-?} step ${SLURM_ARRAY_TASK_STEP:-?}, not 0-(N-1): set SHARD_COUNT=N to run shards of N by their array index" >&2
        exit 2
    fi
    shard=auto
else
    echo "$name: not an array task: submit with sbatch --array=0-(N-1), or set SHARD_COUNT (and SHARD_INDEX)" >&2
    exit 2
fi

# Without CPU binding rayon would size its pool to the node, not to the job.
cpus=${SLURM_CPUS_PER_TASK:-${SLURM_JOB_CPUS_PER_NODE:-}}
if [[ $cpus =~ ^[0-9]+$ && -z ${RAYON_NUM_THREADS:-} ]]; then
    export RAYON_NUM_THREADS=$cpus
fi
where="job ${SLURM_JOB_ID:-(not under Slurm)}"
if [[ -n ${SLURM_ARRAY_TASK_ID:-} ]]; then
    where="array job $SLURM_ARRAY_JOB_ID, task $SLURM_ARRAY_TASK_ID of $SLURM_ARRAY_TASK_MIN..$SLURM_ARRAY_TASK_MAX"
fi
echo "$name: shard $shard ($where) on $(hostname), ${RAYON_NUM_THREADS:-all} threads"
echo "$name: $TIEPOINT match --database_path $database --image_path $images --shard $shard --shard_store $store${*:+ $*}"

set +e
"$TIEPOINT" match --database_path "$database" --image_path "$images" \
    --shard "$shard" --shard_store "$store" "$@"
rc=$?
set -e
if [[ $rc -eq 1 ]]; then
    echo "$name: tiepoint match finished with skipped inputs (named above); the merge decides whether the pair list is complete" >&2
    exit 0
fi
exit "$rc"
