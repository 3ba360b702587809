#!/usr/bin/env bash
# tiepoint match on a Strecha scene (default Herz-Jesus-P8, all pairs), then the pair
# pose AUC against the ground-truth cameras:
#   tiepoint match --single_camera --tracks none --max_image_size S   (S = 1024, 1440)
#   tiepoint eval pairs --gt_path SCENE/gt_dense_cameras
# Prints the wall time of each match run and the eval summary (AUC@5/10/20 and the
# mean verified matches per pair; the SIFT row of docs/conventions.md for
# Herz-Jesus-P8: 0.946 / 0.973 / 0.986 and 1,671).
#
# Usage: colmap_scripts/match_bench.sh WORKSPACE [SCENE] [SIZES...]
#   WORKSPACE  output folder, created; refuses to run if WORKSPACE/<size>.db exists
#   SCENE      default ../shared/data/strecha/Herz-Jesus-P8 beside the repository
#   SIZES      default 1024 1440
# Environment: TIEPOINT_BIN (default target/release/tiepoint), extra match options in
# TIEPOINT_MATCH_ARGS (e.g. "--rotation none").
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 WORKSPACE [SCENE] [SIZES...]" >&2
    exit 2
fi
workspace=$1
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
scene=${2:-$script_dir/../../shared/data/strecha/Herz-Jesus-P8}
shift $(( $# >= 2 ? 2 : 1 ))
sizes=("$@")
if [[ ${#sizes[@]} -eq 0 ]]; then
    sizes=(1024 1440)
fi
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
if [[ ! -d $scene/images || ! -d $scene/gt_dense_cameras ]]; then
    echo "error: $scene needs images/ and gt_dense_cameras/" >&2
    exit 2
fi
mkdir -p "$workspace"
for size in "${sizes[@]}"; do
    db=$workspace/$size.db
    if [[ -e $db ]]; then
        echo "error: $db exists; choose another WORKSPACE" >&2
        exit 2
    fi
    start=$(date +%s.%N)
    # shellcheck disable=SC2086
    "$tiepoint_bin" match --database_path "$db" --image_path "$scene/images" \
        --single_camera --tracks none --max_image_size "$size" ${TIEPOINT_MATCH_ARGS:-}
    end=$(date +%s.%N)
    echo "== $(basename "$scene") max_image_size $size: tiepoint match $(echo "$end - $start" | bc) s"
    "$tiepoint_bin" eval pairs --database_path "$db" --gt_path "$scene/gt_dense_cameras"
done
