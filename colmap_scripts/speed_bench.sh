#!/usr/bin/env bash
# Speed in one run: `tiepoint match` on a scene (default Herz-Jesus-P8, all pairs,
# --max_image_size 1440 --single_camera --tracks none) against COLMAP 3.8 SIFT's
# extraction + matching on the same images (colmap_scripts/sift_baseline.sh, whose
# mapper step is run but left out of the ratio). Prints both wall times, the
# ratio tiepoint / SIFT, and tiepoint's CPU time and peak RSS (with /usr/bin/time).
#
# Usage: colmap_scripts/speed_bench.sh WORKSPACE [SCENE] [SIZE]
#   WORKSPACE  output folder, created; refuses to run if it holds tiepoint.db or sift/
#   SCENE      default ../shared/data/strecha/Herz-Jesus-P8 beside the repository
#   SIZE       tiepoint's --max_image_size, default 1440
# Environment: TIEPOINT_BIN (default target/release/tiepoint), COLMAP, extra match
# options in TIEPOINT_MATCH_ARGS.
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 WORKSPACE [SCENE] [SIZE]" >&2
    exit 2
fi
workspace=$1
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
scene=${2:-$script_dir/../../shared/data/strecha/Herz-Jesus-P8}
size=${3:-1440}
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
images=$scene/images
if [[ ! -d $images ]]; then
    echo "error: $images does not exist" >&2
    exit 2
fi
if [[ -e $workspace/tiepoint.db || -e $workspace/sift ]]; then
    echo "error: $workspace already holds a run; choose another WORKSPACE" >&2
    exit 2
fi
mkdir -p "$workspace"
timer=()
if [[ -x /usr/bin/time ]]; then
    timer=(/usr/bin/time -v -o "$workspace/time.txt")
fi

start=$(date +%s.%N)
# shellcheck disable=SC2086
"${timer[@]}" "$tiepoint_bin" match --database_path "$workspace/tiepoint.db" \
    --image_path "$images" --single_camera --tracks none --max_image_size "$size" \
    ${TIEPOINT_MATCH_ARGS:-} 2>"$workspace/tiepoint.log" \
    || { echo "error: tiepoint match failed; see $workspace/tiepoint.log" >&2; exit 2; }
end=$(date +%s.%N)
tiepoint_s=$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.1f", b - a }')
tr '\r' '\n' <"$workspace/tiepoint.log" | grep -E '^(matched|wrote|done)' || true
if [[ -s $workspace/time.txt ]]; then
    awk -F': ' '/User time|System time/ { s += $2 } /Maximum resident/ { r = $2 }
        END { printf "tiepoint CPU %.1f s, peak RSS %d MiB\n", s, r / 1024 }' "$workspace/time.txt"
fi

"$script_dir/sift_baseline.sh" "$images" "$workspace/sift" | tee "$workspace/sift.txt"
sift_s=$(awk '$1 == "feature_extractor" || $1 == "exhaustive_matcher" { s += $2 } END { printf "%.1f", s }' \
    "$workspace/sift.txt")
echo "== $(basename "$scene"): tiepoint match at $size px ${tiepoint_s} s; COLMAP SIFT extraction + matching ${sift_s} s; ratio tiepoint / SIFT $(awk -v a="$tiepoint_s" -v b="$sift_s" 'BEGIN { printf "%.2f", a / b }')"
