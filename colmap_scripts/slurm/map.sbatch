#!/usr/bin/env bash
#SBATCH --job-name=tiepoint-map
# The mapping after the merge (merge.sbatch): colmap_scripts/pipeline.sh
# --from_database, i.e. `colmap mapper` with pipeline.sh's mapper options on a copy of
# DATABASE (WORKSPACE/database.db), then `tiepoint refine` of the largest model into
# WORKSPACE/refined, with `tiepoint model_stats` of both.
#
# Usage: sbatch [--dependency=afterok:MERGE_JOB_ID] [--cpus-per-task=C] [--mem=M] \
#            colmap_scripts/slurm/map.sbatch DATABASE IMAGES WORKSPACE [PIPELINE OPTIONS...]
#   DATABASE   the merged database (only read)
#   IMAGES     the image folder
#   WORKSPACE  pipeline.sh's workspace (created; one that holds database.db, sparse/ or
#              refined/ is refused)
#   PIPELINE OPTIONS  e.g. --mapper pycolmap (pipeline.sh --help)
# Threads: with C CPUs (--cpus-per-task=C), `colmap mapper` gets --Mapper.num_threads C
# (unless MAPPER_ARGS names it; the pycolmap mappers get nothing) and refine
# RAYON_NUM_THREADS=C (unless set).
# Environment: TIEPOINT, TIEPOINT_REPO as in match_array.sbatch (pipeline.sh is taken
# from TIEPOINT_REPO); COLMAP, MAPPER_ARGS, SKIP_REFINE as in pipeline.sh.
# Exit codes: pipeline.sh's: 0 done; 1 the mapper built several models (the largest is
# refined); 2 failed; 3 no model.
set -euo pipefail

name=map.sbatch
if [[ $# -lt 3 ]]; then
    echo "usage: sbatch colmap_scripts/slurm/$name DATABASE IMAGES WORKSPACE [PIPELINE OPTIONS...]" >&2
    exit 2
fi
database=$1
images=$2
workspace=$3
shift 3

# Under sbatch this file runs from a copy in Slurm's spool folder, not from the checkout.
if [[ -z ${TIEPOINT_REPO:-} ]]; then
    if [[ -n ${SLURM_JOB_ID:-} && -f ${SLURM_SUBMIT_DIR:-}/colmap_scripts/slurm/$name ]]; then
        TIEPOINT_REPO=$SLURM_SUBMIT_DIR
    elif [[ -z ${SLURM_JOB_ID:-} ]]; then
        TIEPOINT_REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
    else
        echo "$name: set TIEPOINT_REPO to the tiepoint checkout (pipeline.sh is taken from there), or submit from it" >&2
        exit 2
    fi
fi
pipeline=$TIEPOINT_REPO/colmap_scripts/pipeline.sh
if [[ ! -f $pipeline ]]; then
    echo "$name: $pipeline not found (TIEPOINT_REPO=$TIEPOINT_REPO is not a tiepoint checkout)" >&2
    exit 2
fi
if [[ -z ${TIEPOINT:-} ]]; then
    TIEPOINT=$(command -v tiepoint || echo "$TIEPOINT_REPO/target/release/tiepoint")
fi
if [[ ! -x $TIEPOINT ]]; then
    echo "$name: tiepoint binary $TIEPOINT not found (set TIEPOINT or put tiepoint on PATH)" >&2
    exit 2
fi
# MAPPER_ARGS are `colmap mapper` options only for the colmap mapper (the default).
colmap_mapper=1
for arg in "$@"; do
    [[ $arg == *pycolmap* ]] && colmap_mapper=0
done
# Without CPU binding the mapper and rayon would size themselves to the node.
cpus=${SLURM_CPUS_PER_TASK:-${SLURM_JOB_CPUS_PER_NODE:-}}
if [[ $cpus =~ ^[0-9]+$ ]]; then
    if ((colmap_mapper)) && [[ " ${MAPPER_ARGS:-} " != *" --Mapper.num_threads "* ]]; then
        export MAPPER_ARGS="${MAPPER_ARGS:+$MAPPER_ARGS }--Mapper.num_threads $cpus"
    fi
    if [[ -z ${RAYON_NUM_THREADS:-} ]]; then
        export RAYON_NUM_THREADS=$cpus
    fi
fi

echo "$name: pipeline.sh${*:+ $*} --from_database $database $images $workspace (MAPPER_ARGS=${MAPPER_ARGS:-})"
TIEPOINT_BIN=$TIEPOINT exec bash "$pipeline" "$@" --from_database "$database" "$images" "$workspace"
