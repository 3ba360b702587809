#!/usr/bin/env bash
# The COLMAP SIFT baseline of docs/conventions.md on the Strecha scenes, measured
# with tiepoint's evaluators: for each scene, colmap_scripts/sift_baseline.sh
# (per-step wall times, model_stats), then `tiepoint eval model` and
# `tiepoint eval pairs` against gt_dense_cameras.
# Scenes run one after the other (never two COLMAP runs at once).
#
# Usage: colmap_scripts/bench_baseline.sh WORKSPACE [SCENE...]
#   WORKSPACE  empty or new folder; gets WORKSPACE/<scene>/ per scene
#   SCENE      folders under $TIEPOINT_DATA/strecha (default: Herz-Jesus-P8 fountain-P11)
# Environment:
#   TIEPOINT_DATA  data folder (default: ../shared/data beside the project)
#   TIEPOINT_BIN   tiepoint binary (default: target/release/tiepoint)
#
# The baseline table of docs/conventions.md for comparison (COLMAP 3.8 SIFT, CPU):
#   fountain-P11   11/11, 14,810 points, 6.3 mm, AUC 0.909/0.950/0.975, 2,216 inliers/pair
#   Herz-Jesus-P8   8/8,   7,553 points, 7.9 mm, AUC 0.946/0.973/0.986, 1,671 inliers/pair
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 WORKSPACE [SCENE...]" >&2
    exit 2
fi
workspace=$1
shift
scenes=("$@")
if [[ ${#scenes[@]} -eq 0 ]]; then
    scenes=(Herz-Jesus-P8 fountain-P11)
fi
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
data=${TIEPOINT_DATA:-$script_dir/../../shared/data}
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
export TIEPOINT_BIN=$tiepoint_bin

for scene in "${scenes[@]}"; do
    root=$data/strecha/$scene
    if [[ ! -d $root/images || ! -d $root/gt_dense_cameras ]]; then
        echo "error: $root/images or $root/gt_dense_cameras missing" >&2
        exit 2
    fi
    out=$workspace/$scene
    echo "=== $scene"
    "$script_dir/sift_baseline.sh" "$root/images" "$out"
    echo "--- eval model"
    "$tiepoint_bin" eval model --input_path "$out/sparse/0" --gt_path "$root/gt_dense_cameras" | head -n 9
    "$tiepoint_bin" eval model --input_path "$out/sparse/0" --gt_path "$root/gt_dense_cameras" --format json >"$out/eval_model.json"
    echo "--- eval pairs"
    "$tiepoint_bin" eval pairs --database_path "$out/database.db" --gt_path "$root/gt_dense_cameras" | head -n 7
    "$tiepoint_bin" eval pairs --database_path "$out/database.db" --gt_path "$root/gt_dense_cameras" --format json >"$out/eval_pairs.json"
done
