#!/usr/bin/env bash
# The whole tiepoint pipeline on one image folder, printing each step's wall time:
#   1. tiepoint match   --database_path WORKSPACE/database.db --image_path IMAGES
#                       --stats_path WORKSPACE/match_stats.json [extra match args]
#   2. colmap mapper    --database_path WORKSPACE/database.db --image_path IMAGES
#                       --output_path WORKSPACE/sparse
#   3. tiepoint refine  --input_path WORKSPACE/sparse/0 --output_path WORKSPACE/refined
#                       --stats_path WORKSPACE/refine_stats.json
# then `tiepoint model_stats` of sparse/0 and of refined.
#
# Usage: colmap_scripts/pipeline.sh IMAGES WORKSPACE [-- EXTRA MATCH ARGS...]
#   IMAGES     folder of images
#   WORKSPACE  output folder (created). A WORKSPACE that already holds database.db,
#              sparse/ or refined/ is refused: nothing there is ever overwritten.
#   after --    passed to `tiepoint match` as they are, e.g.
#              -- --single_camera --tracks grid:4 --max_image_size 1024
#              -- --cache_path OTHER.db.tiepoint   (reuse a match store: no network run)
# Options: -h, --help   this text.
# Environment:
#   TIEPOINT_BIN   tiepoint binary (default target/release/tiepoint beside this script)
#   COLMAP         colmap binary (default colmap on PATH)
#   MAPPER_ARGS    extra `colmap mapper` options, appended (later ones win)
#   SKIP_REFINE=1  stop after the mapper
# Exit codes: 0 done; 1 finished but incomplete (match skipped inputs, or the mapper
# built more than one model); 2 failed; 3 the mapper ran but built no model (no
# initial image pair: e.g. tracks too fragmented).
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
# Dense matches give several times SIFT's 3D points, so the mapper's bundle
# adjustments take longer than with SIFT; COLMAP's iteration limits bound them.
set -euo pipefail

usage() {
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
}

images=""
workspace=""
match_extra=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        -h | --help)
            usage
            exit 0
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
    echo "usage: colmap_scripts/pipeline.sh IMAGES WORKSPACE [-- EXTRA MATCH ARGS...] (--help)" >&2
    exit 2
fi

script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
colmap_bin=${COLMAP:-colmap}
export QT_QPA_PLATFORM=offscreen

if [[ ! -d $images ]]; then
    echo "pipeline.sh: image folder $images does not exist" >&2
    exit 2
fi
if [[ ! -x $tiepoint_bin ]]; then
    echo "pipeline.sh: tiepoint binary $tiepoint_bin not found (cargo build --release, or set TIEPOINT_BIN)" >&2
    exit 2
fi
if ! command -v "$colmap_bin" >/dev/null 2>&1; then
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

# 1. match
start=$(date +%s.%N)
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
match_s=$(seconds_since "$start")
echo "time match:  $match_s s"

# 2. mapper
mkdir -p "$sparse"
start=$(date +%s.%N)
# shellcheck disable=SC2086
if ! "$colmap_bin" mapper --database_path "$database" --image_path "$images" \
    --output_path "$sparse" \
    --Mapper.min_num_matches 15 \
    --Mapper.tri_ignore_two_view_tracks 1 \
    --Mapper.ba_refine_principal_point 0 \
    --Mapper.extract_colors 0 \
    ${MAPPER_ARGS:-} >>"$log" 2>&1; then
    if grep -q "No good initial image pair found" "$log"; then
        echo "time mapper: $(seconds_since "$start") s"
        echo "pipeline.sh: colmap mapper found no initial image pair: no model (the matches do not form tracks it can start from); see $log" >&2
        exit 3
    fi
    echo "pipeline.sh: colmap mapper failed; last lines of $log:" >&2
    tail -n 20 "$log" >&2
    exit 2
fi
mapper_s=$(seconds_since "$start")
echo "time mapper: $mapper_s s"
if [[ ! -d $sparse/0 ]]; then
    echo "pipeline.sh: the mapper built no model; see $log" >&2
    exit 3
fi
models=$(find "$sparse" -mindepth 1 -maxdepth 1 -type d | wc -l)
if [[ $models -gt 1 ]]; then
    echo "pipeline.sh: the mapper built $models models; sparse/0 is refined" >&2
    incomplete=1
fi
echo "-- model_stats $sparse/0"
"$tiepoint_bin" model_stats --input_path "$sparse/0"

# 3. refine
if [[ ${SKIP_REFINE:-0} != 1 ]]; then
    start=$(date +%s.%N)
    if ! "$tiepoint_bin" refine --database_path "$database" --image_path "$images" \
        --input_path "$sparse/0" --output_path "$refined" \
        --stats_path "$workspace/refine_stats.json" >>"$log" 2>&1; then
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
