#!/usr/bin/env bash
# The embedded-default main job: builds the synthetic aerial-ground scene (seeded,
# exact ground truth, no data to download), reconstructs it with Debian's COLMAP 3.8
# mapper from the database tiepoint wrote, and reports the model's statistics and,
# where `tiepoint eval` exists, its accuracy against the ground truth.
#
# Usage: bash colmap_scripts/demo.sh WORKSPACE [--seed N] [--overwrite]
# Steps whose output exists in WORKSPACE are skipped unless --overwrite.
# Needs the release binary (bash colmap_scripts/setup.sh builds it) and colmap.
set -euo pipefail

workspace=""
seed=0
overwrite=0
while [ $# -gt 0 ]; do
    case "$1" in
        --seed) seed="$2"; shift 2 ;;
        --overwrite) overwrite=1; shift ;;
        -h|--help) sed -n '2,9p' "$0"; exit 0 ;;
        -*) echo "demo.sh: unknown option $1" >&2; exit 2 ;;
        *) workspace="$1"; shift ;;
    esac
done
if [ -z "$workspace" ]; then
    echo "usage: bash colmap_scripts/demo.sh WORKSPACE [--seed N] [--overwrite]" >&2
    exit 2
fi

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
tiepoint="${TIEPOINT_BIN:-$repo/target/release/tiepoint}"
if [ ! -x "$tiepoint" ]; then
    echo "demo.sh: $tiepoint not found; run bash colmap_scripts/setup.sh first" >&2
    exit 2
fi
command -v colmap >/dev/null || { echo "demo.sh: colmap not found; run bash colmap_scripts/setup.sh first" >&2; exit 2; }
export QT_QPA_PLATFORM=offscreen

scene="$workspace/scene"
sparse="$workspace/sparse"
mkdir -p "$workspace"
if [ "$overwrite" = 1 ]; then rm -rf "$sparse"; fi

echo "== 1. synthetic scene -> $scene"
if [ -f "$scene/database.db" ] && [ "$overwrite" = 0 ]; then
    echo "exists, skipped (--overwrite to redo)"
else
    over=()
    if [ "$overwrite" = 1 ]; then over=(--overwrite); fi
    "$tiepoint" synth --output_path "$scene" --seed "$seed" "${over[@]}"
fi

echo "== 2. colmap mapper -> $sparse"
if [ -f "$sparse/0/images.bin" ]; then
    echo "exists, skipped (--overwrite to redo)"
else
    mkdir -p "$sparse"
    start=$(date +%s)
    colmap mapper --database_path "$scene/database.db" --image_path "$scene/images" \
        --output_path "$sparse" > "$workspace/mapper.log" 2>&1 \
        || { tail -n 30 "$workspace/mapper.log" >&2; exit 2; }
    echo "mapper took $(( $(date +%s) - start )) s (log: $workspace/mapper.log)"
fi

echo "== 3. tiepoint model_stats $sparse/0"
"$tiepoint" model_stats --input_path "$sparse/0"
echo "== ground truth: tiepoint model_stats $scene/gt"
"$tiepoint" model_stats --input_path "$scene/gt"

if "$tiepoint" eval --help >/dev/null 2>&1; then
    echo "== 4. tiepoint eval model (against the ground truth)"
    "$tiepoint" eval model --input_path "$sparse/0" --gt_path "$scene/gt"
fi
echo "== done: $workspace"
