#!/usr/bin/env bash
# COLMAP 3.8 SIFT baseline, exactly the protocol of docs/conventions.md
# ("The COLMAP SIFT baseline"):
#   colmap feature_extractor --ImageReader.single_camera 1 --SiftExtraction.use_gpu 0
#   colmap exhaustive_matcher --SiftMatching.use_gpu 0
#   colmap mapper
# with COLMAP's defaults otherwise (max_image_size 3200, SIMPLE_RADIAL camera, all
# cores). Prints the wall time of each step and then `tiepoint model_stats` of the
# largest model (sparse/0).
#
# Usage: colmap_scripts/sift_baseline.sh IMAGES WORKSPACE
#   IMAGES     folder of images (files COLMAP cannot read as images are skipped by it)
#   WORKSPACE  output folder; it gets database.db and sparse/. An existing
#              WORKSPACE/database.db or WORKSPACE/sparse is never touched: the script
#              refuses to run.
# Environment:
#   COLMAP        colmap binary (default: colmap on PATH)
#   TIEPOINT_BIN  tiepoint binary (default: target/release/tiepoint beside this script)
set -euo pipefail

if [[ $# -ne 2 ]]; then
    echo "usage: $0 IMAGES WORKSPACE" >&2
    exit 2
fi
images=$1
workspace=$2
colmap_bin=${COLMAP:-colmap}
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
export QT_QPA_PLATFORM=offscreen

if [[ ! -d $images ]]; then
    echo "error: image folder $images does not exist" >&2
    exit 2
fi
if ! command -v "$colmap_bin" >/dev/null 2>&1; then
    echo "error: colmap binary '$colmap_bin' not found (apt-get install -y colmap)" >&2
    exit 2
fi
database=$workspace/database.db
sparse=$workspace/sparse
if [[ -e $database || -e $sparse ]]; then
    echo "error: $database or $sparse already exists; choose an empty WORKSPACE" >&2
    exit 2
fi
mkdir -p "$sparse"
log=$workspace/colmap.log
: >"$log"

# Runs one COLMAP step, its output appended to the log, and prints its wall time.
step() {
    local name=$1
    shift
    local start end
    start=$(date +%s.%N)
    if ! "$colmap_bin" "$@" >>"$log" 2>&1; then
        echo "error: colmap $name failed; see $log" >&2
        tail -n 20 "$log" >&2
        exit 2
    fi
    end=$(date +%s.%N)
    printf '%-20s %8.1f s\n' "$name" "$(awk -v a="$start" -v b="$end" 'BEGIN { print b - a }')"
}

help_text=$("$colmap_bin" -h 2>/dev/null || true)
version=$(printf '%s\n' "$help_text" | sed -n 's/.*\(COLMAP [0-9][0-9.]*\).*/\1/p' | sed -n 1p)
echo "COLMAP SIFT baseline: $images -> $workspace (${version:-colmap, version unknown})"
step feature_extractor feature_extractor \
    --database_path "$database" --image_path "$images" \
    --ImageReader.single_camera 1 --SiftExtraction.use_gpu 0
step exhaustive_matcher exhaustive_matcher \
    --database_path "$database" --SiftMatching.use_gpu 0
step mapper mapper \
    --database_path "$database" --image_path "$images" --output_path "$sparse"

model=$sparse/0
if [[ ! -d $model ]]; then
    echo "error: mapper produced no model in $sparse; see $log" >&2
    exit 1
fi
echo "models: $(find "$sparse" -mindepth 1 -maxdepth 1 -type d | wc -l) (statistics of $model)"
if [[ -x $tiepoint_bin ]]; then
    "$tiepoint_bin" model_stats --input_path "$model"
else
    echo "error: tiepoint binary $tiepoint_bin not found (cargo build --release or set TIEPOINT_BIN)" >&2
    exit 1
fi
