#!/usr/bin/env bash
# Peak RSS of `tiepoint match` on one pair at several network sizes (default 720 and
# 1440 px: 5,400 and 21,600 cells, so 16x more similarities N x M at 1440). The coarse
# matcher streams over tiles, so the peak should follow the images and feature maps
# (linear in the pixels), not N x M (the full 1440-px matrix alone would be 1.8 GiB).
# Needs /usr/bin/time (GNU time).
#
# Usage: colmap_scripts/memory_bench.sh WORKSPACE [IMAGE1 IMAGE2]
#   WORKSPACE  output folder, created; refuses to run if it exists
#   IMAGE1/2   default Herz-Jesus-P8 0000.jpg and 0001.jpg (3072x2048) beside the repository
# Environment: TIEPOINT_BIN (default target/release/tiepoint), SIZES (default "720 1440").
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 WORKSPACE [IMAGE1 IMAGE2]" >&2
    exit 2
fi
workspace=$1
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
scene=$script_dir/../../shared/data/strecha/Herz-Jesus-P8/images
image1=${2:-$scene/0000.jpg}
image2=${3:-$scene/0001.jpg}
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
if [[ ! -x /usr/bin/time ]]; then
    echo "error: /usr/bin/time (GNU time) is needed" >&2
    exit 2
fi
if [[ -e $workspace ]]; then
    echo "error: $workspace exists; choose another WORKSPACE" >&2
    exit 2
fi
mkdir -p "$workspace/images"
cp "$image1" "$image2" "$workspace/images/"
for size in ${SIZES:-720 1440}; do
    /usr/bin/time -v -o "$workspace/time_$size.txt" "$tiepoint_bin" match \
        --database_path "$workspace/$size.db" --image_path "$workspace/images" \
        --tracks none --max_image_size "$size" 2>"$workspace/match_$size.log" \
        || { echo "error: tiepoint match failed; see $workspace/match_$size.log" >&2; exit 2; }
    awk -F': ' -v size="$size" '/Maximum resident/ { rss = $2 } /Elapsed/ { wall = $2 }
        END { printf "max_image_size %s: peak RSS %.0f MiB, wall %s\n", size, rss / 1024, wall }' \
        "$workspace/time_$size.txt"
done
