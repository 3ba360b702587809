#!/usr/bin/env bash
# The whole tiepoint pipeline on one image folder, printing each step's wall time:
#   1. tiepoint match   --database_path WORKSPACE/database.db --image_path IMAGES
#                       --stats_path WORKSPACE/match_stats.json [extra match args]
#   2. the mapper (--mapper): colmap mapper --database_path WORKSPACE/database.db
#                       --image_path IMAGES --output_path WORKSPACE/sparse, or COLMAP 4's
#                       incremental or global mapper through pycolmap 4.2.1 on a copy
#                       of the database (colmap_scripts/pycolmap_mapper.py)
#   3. tiepoint refine  --input_path WORKSPACE/sparse/N --output_path WORKSPACE/refined
#                       --stats_path WORKSPACE/refine_stats.json --image_check_max_error auto
#      (the image check's threshold measured on the database and the model: the
#      model is the mapper's, which its bundle adjustment converged, as the measured
#      threshold assumes; docs/decisions/192-image-check.md)
#      where sparse/N is the model with the most registered images (ties: the lowest
#      N; colmap_scripts/largest_model.sh chooses it and the script prints it)
# then `tiepoint model_stats` of sparse/N and of refined.
#
# Usage: colmap_scripts/pipeline.sh [--mapper colmap|pycolmap|pycolmap-global] IMAGES WORKSPACE
#            [-- EXTRA MATCH ARGS...]
#   IMAGES     folder of images
#   WORKSPACE  output folder (created). A WORKSPACE that already holds database.db,
#              sparse/ or refined/ is refused: nothing there is ever overwritten.
#   after --    passed to `tiepoint match` as they are, e.g.
#              -- --single_camera --tracks grid:4 --max_image_size 1024
#              -- --cache_path OTHER.db.tiepoint   (reuse a match store: no network run)
# Options:
#   --mapper colmap           Debian's COLMAP 3.8 `colmap mapper` (the default)
#   --mapper pycolmap         pycolmap.incremental_mapping (COLMAP 4's incremental mapper)
#   --mapper pycolmap-global  pycolmap.global_mapping (COLMAP 4's global mapper)
#            Both pycolmap mappers run in the cached venv of colmap_scripts/pycolmap_venv.sh
#            (setup.sh --with-pycolmap makes it; else it is made on first use, from PyPI).
#            COLMAP 4 upgrades the schema of a database it opens: they map a copy, and
#            WORKSPACE/database.db stays a COLMAP 3.8 database (refine reads it).
#   --from_database DB        no matching: map a copy of the tiepoint database DB
#            (copied to WORKSPACE/database.db; DB is only read), e.g. to map one
#            database with each mapper. No match args after -- then.
#   -h, --help   this text.
# Environment:
#   TIEPOINT_BIN   tiepoint binary (default target/release/tiepoint beside this script)
#   COLMAP         colmap binary (default colmap on PATH)
#   PYCOLMAP_PYTHON  python with pycolmap 4.2.1 (default: the cached venv's)
#   MAPPER_ARGS    extra mapper options, appended: `colmap mapper` options (one of
#                  the four below named there replaces this script's value), or
#                  for the pycolmap mappers pycolmap_mapper.py's `--set NAME=VALUE`
#                  (e.g. --set mapper.init_min_num_inliers=50)
#   SKIP_REFINE=1  stop after the mapper
# Exit codes: 0 done; 1 finished but incomplete (match skipped inputs, or the mapper
# built more than one model: the largest is refined); 2 failed; 3 the mapper ran but
# built no model (no initial image pair: e.g. tracks too fragmented).
#
# Mapper options. COLMAP 3.8's defaults are kept, so that rows are comparable with
# the SIFT baseline (colmap_scripts/sift_baseline.sh runs the mapper with defaults
# too); the ones that matter for dense detector-free matches, stated explicitly:
#   --Mapper.min_num_matches 15          pairs with fewer verified matches are
#                                        ignored (tiepoint's fine-match count uses
#                                        the same 15)
#   --Mapper.tri_ignore_two_view_tracks 1  two-view tracks are not triangulated:
#                                        fragmented tracks (--tracks none) give few
#                                        points, which is what the track strategies
#                                        are compared on
#   --Mapper.ba_refine_principal_point 0 the principal point stays at the centre
#   --Mapper.extract_colors 0            no colour pass over the images (time only)
# The pycolmap mappers get the same four where COLMAP 4 has them (see
# pycolmap_mapper.py --help; the global mapper has no colour switch).
# Dense matches give several times SIFT's 3D points, so the mapper's bundle
# adjustments take longer than with SIFT; COLMAP's iteration limits bound them.
set -euo pipefail

usage() {
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
}

images=""
workspace=""
mapper=colmap
from_database=""
match_extra=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        -h | --help)
            usage
            exit 0
            ;;
        --mapper)
            if [[ $# -lt 2 ]]; then
                echo "pipeline.sh: --mapper needs a value: colmap, pycolmap or pycolmap-global" >&2
                exit 2
            fi
            mapper=$2
            shift 2
            ;;
        --mapper=*)
            mapper=${1#--mapper=}
            shift
            ;;
        --from_database)
            if [[ $# -lt 2 ]]; then
                echo "pipeline.sh: --from_database needs a database path" >&2
                exit 2
            fi
            from_database=$2
            shift 2
            ;;
        --)
            shift
            match_extra=("$@")
            break
            ;;
        -*)
            echo "pipeline.sh: unknown option $1 (extra match options go after --)" >&2
            exit 2
            ;;
        *)
            if [[ -z $images ]]; then
                images=$1
            elif [[ -z $workspace ]]; then
                workspace=$1
            else
                echo "pipeline.sh: unexpected argument $1" >&2
                exit 2
            fi
            shift
            ;;
    esac
done
if [[ -z $images || -z $workspace ]]; then
    echo "usage: colmap_scripts/pipeline.sh [--mapper colmap|pycolmap|pycolmap-global] IMAGES WORKSPACE [-- EXTRA MATCH ARGS...] (--help)" >&2
    exit 2
fi
case "$mapper" in
    colmap | pycolmap | pycolmap-global) ;;
    *)
        echo "pipeline.sh: unknown mapper '$mapper' (colmap, pycolmap or pycolmap-global)" >&2
        exit 2
        ;;
esac

script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
colmap_bin=${COLMAP:-colmap}
export QT_QPA_PLATFORM=offscreen

if [[ ! -d $images ]]; then
    echo "pipeline.sh: image folder $images does not exist" >&2
    exit 2
fi
if [[ -n $from_database ]]; then
    if [[ ! -f $from_database ]]; then
        echo "pipeline.sh: database $from_database does not exist" >&2
        exit 2
    fi
    # A closed database has no write-ahead log left: a plain copy is then complete.
    if [[ -s $from_database-wal ]]; then
        echo "pipeline.sh: $from_database has a write-ahead log ($from_database-wal): is it open in another program? Close it first" >&2
        exit 2
    fi
    if [[ ${#match_extra[@]} -gt 0 ]]; then
        echo "pipeline.sh: match args after -- do nothing with --from_database (nothing is matched)" >&2
        exit 2
    fi
fi
if [[ ! -x $tiepoint_bin ]]; then
    echo "pipeline.sh: tiepoint binary $tiepoint_bin not found (cargo build --release, or set TIEPOINT_BIN)" >&2
    exit 2
fi
if [[ $mapper == colmap ]] && ! command -v "$colmap_bin" >/dev/null 2>&1; then
    echo "pipeline.sh: colmap binary '$colmap_bin' not found (apt-get install -y colmap, or set COLMAP)" >&2
    exit 2
fi
database=$workspace/database.db
sparse=$workspace/sparse
refined=$workspace/refined
for existing in "$database" "$sparse" "$refined"; do
    if [[ -e $existing ]]; then
        echo "pipeline.sh: $existing already exists; choose a new WORKSPACE (nothing was changed)" >&2
        exit 2
    fi
done
if [[ $mapper != colmap ]]; then
    if [[ -n ${PYCOLMAP_PYTHON:-} ]]; then
        pycolmap_python=$PYCOLMAP_PYTHON
    elif ! pycolmap_python=$(bash "$script_dir/pycolmap_venv.sh"); then
        echo "pipeline.sh: no python with pycolmap 4.2.1 (bash colmap_scripts/setup.sh --with-pycolmap, or set PYCOLMAP_PYTHON)" >&2
        exit 2
    fi
fi
mkdir -p "$workspace"
images=$(cd "$images" && pwd)
log=$workspace/pipeline.log
: >"$log"
incomplete=0

seconds_since() {
    awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'
}

echo "== tiepoint pipeline: $images -> $workspace (log $log)"
total_start=$(date +%s.%N)

# 1. match (or the copy of --from_database)
start=$(date +%s.%N)
if [[ -n $from_database ]]; then
    cp "$from_database" "$database"
    echo "copied $from_database to $database (no matching)" | tee -a "$log"
else
    set +e
    "$tiepoint_bin" match --database_path "$database" --image_path "$images" \
        --stats_path "$workspace/match_stats.json" "${match_extra[@]}" 2>&1 | tee -a "$log"
    rc=${PIPESTATUS[0]}
    set -e
    if [[ $rc -eq 1 ]]; then
        echo "pipeline.sh: tiepoint match skipped some inputs (named above); continuing" >&2
        incomplete=1
    elif [[ $rc -ne 0 ]]; then
        echo "pipeline.sh: tiepoint match failed (exit $rc); see $log" >&2
        exit 2
    fi
fi
match_s=$(seconds_since "$start")
echo "time match:  $match_s s"

# 2. mapper
start=$(date +%s.%N)
case "$mapper" in
    colmap)
        mkdir -p "$sparse"
        # COLMAP 3.8 refuses an option given twice: one MAPPER_ARGS names replaces ours.
        defaults=()
        for option in "--Mapper.min_num_matches 15" "--Mapper.tri_ignore_two_view_tracks 1" \
            "--Mapper.ba_refine_principal_point 0" "--Mapper.extract_colors 0"; do
            if [[ " ${MAPPER_ARGS:-} " != *" ${option%% *} "* ]]; then
                read -r -a pair <<<"$option"
                defaults+=("${pair[@]}")
            fi
        done
        # shellcheck disable=SC2086
        if ! "$colmap_bin" mapper --database_path "$database" --image_path "$images" \
            --output_path "$sparse" "${defaults[@]}" ${MAPPER_ARGS:-} >>"$log" 2>&1; then
            if grep -q "No good initial image pair found" "$log"; then
                echo "time mapper: $(seconds_since "$start") s"
                echo "pipeline.sh: colmap mapper found no initial image pair: no model (the matches do not form tracks it can start from); see $log" >&2
                exit 3
            fi
            echo "pipeline.sh: colmap mapper failed; last lines of $log:" >&2
            tail -n 20 "$log" >&2
            exit 2
        fi
        ;;
    pycolmap | pycolmap-global)
        kind=incremental
        [[ $mapper == pycolmap-global ]] && kind=global
        set +e
        # shellcheck disable=SC2086
        "$pycolmap_python" "$script_dir/pycolmap_mapper.py" "$kind" \
            --database_path "$database" --image_path "$images" --output_path "$sparse" \
            ${MAPPER_ARGS:-} >>"$log" 2>&1
        rc=$?
        set -e
        if [[ $rc -eq 3 ]]; then
            echo "time mapper: $(seconds_since "$start") s"
            echo "pipeline.sh: pycolmap's $kind mapper built no model; see $log" >&2
            exit 3
        elif [[ $rc -ne 0 ]]; then
            echo "pipeline.sh: pycolmap's $kind mapper failed; last lines of $log:" >&2
            tail -n 20 "$log" >&2
            exit 2
        fi
        grep -E "^(model [0-9]+:|pycolmap .* mapper:)" "$log" || true
        ;;
esac
mapper_s=$(seconds_since "$start")
echo "time mapper: $mapper_s s"
set +e
model=$(TIEPOINT_BIN=$tiepoint_bin bash "$script_dir/largest_model.sh" "$sparse")
rc=$?
set -e
if [[ $rc -eq 3 ]]; then
    echo "pipeline.sh: the mapper built no model; see $log" >&2
    exit 3
elif [[ $rc -ne 0 ]]; then
    echo "pipeline.sh: choosing the largest model of $sparse failed (exit $rc)" >&2
    exit 2
fi
models=$(find "$sparse" -mindepth 1 -maxdepth 1 -type d | wc -l)
if [[ $models -gt 1 ]]; then
    echo "pipeline.sh: the mapper built $models models; the largest, $model, is refined" >&2
    incomplete=1
fi
echo "largest model: $model"
echo "-- model_stats $model"
"$tiepoint_bin" model_stats --input_path "$model"

# 3. refine
if [[ ${SKIP_REFINE:-0} != 1 ]]; then
    start=$(date +%s.%N)
    if ! "$tiepoint_bin" refine --database_path "$database" --image_path "$images" \
        --input_path "$model" --output_path "$refined" \
        --stats_path "$workspace/refine_stats.json" --image_check_max_error auto \
        >>"$log" 2>&1; then
        echo "pipeline.sh: tiepoint refine failed; last lines of $log:" >&2
        tail -n 20 "$log" >&2
        exit 2
    fi
    refine_s=$(seconds_since "$start")
    echo "time refine: $refine_s s"
    echo "-- model_stats $refined"
    "$tiepoint_bin" model_stats --input_path "$refined"
else
    refine_s=skipped
fi
echo "== times (s): match $match_s, mapper $mapper_s, refine $refine_s, total $(seconds_since "$total_start")"
exit $incomplete
