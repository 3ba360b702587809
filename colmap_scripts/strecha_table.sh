#!/usr/bin/env bash
# The paper's Tables 6-7 on Strecha scenes: track strategies against COLMAP SIFT.
#
# Per scene (default Herz-Jesus-P8 and fountain-P11 in ../shared/data/strecha beside
# the repository), at --max_image_size 1440 with --single_camera, rows:
#   connect, none, grid:1, grid:4   tiepoint match --tracks S into a fresh database,
#                                   all from one match store (the network runs once,
#                                   for the first row; the others read the store),
#                                   then colmap mapper (colmap_scripts/pipeline.sh
#                                   with SKIP_REFINE=1: its mapper options)
#   sift                            colmap_scripts/sift_baseline.sh (docs/conventions.md)
# each model (sparse/0) evaluated with `tiepoint eval model` against gt_dense_cameras,
# before any refinement. Prints one Markdown table with the columns
#   inliers, fine matches, mean epipolar error (px, to each pair's estimated F),
#   mean track length, registered images, 3D points, reprojection error (px),
#   camera position error (mean, mm; Strecha GT is in metres)
# plus the number of models and the wall times of matching and mapping.
# The SIFT row's Table 6 numbers are computed here from its database with the
# definitions of src/tracks/stats.rs (inliers = all verified matches, fine matches =
# those of pairs with >= 15, epipolar error = mean of the two point-to-line
# distances to the pair's F), with /usr/bin/python3 and numpy.
#
# Usage: colmap_scripts/strecha_table.sh WORKSPACE [SCENES...]
#   WORKSPACE/SCENE/store        the scene's match store; one already there is reused
#                                (e.g. copied from an earlier run at 1440 px)
#   WORKSPACE/SCENE/ROW/         one row: database.db, sparse/, logs, row.json
#   A row whose row.json exists is not recomputed, only reported (delete the row's
#   folder to redo it); a row folder without row.json is refused (nothing is
#   overwritten).
# Options: -h, --help
# Environment: STRECHA_ROOT (default ../shared/data/strecha beside the repository),
#   TIEPOINT_BIN, COLMAP, ROWS (default "connect none grid:1 grid:4 sift").
set -euo pipefail

if [[ $# -lt 1 || $1 == -h || $1 == --help ]]; then
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
    [[ $# -lt 1 ]] && exit 2
    exit 0
fi
workspace=$1
shift
scenes=("$@")
if [[ ${#scenes[@]} -eq 0 ]]; then
    scenes=(Herz-Jesus-P8 fountain-P11)
fi
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
strecha=${STRECHA_ROOT:-$script_dir/../../shared/data/strecha}
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
export TIEPOINT_BIN=$tiepoint_bin
read -r -a rows <<<"${ROWS:-connect none grid:1 grid:4 sift}"
python=/usr/bin/python3

if [[ ! -x $tiepoint_bin ]]; then
    echo "strecha_table.sh: tiepoint binary $tiepoint_bin not found (cargo build --release)" >&2
    exit 2
fi
for scene in "${scenes[@]}"; do
    if [[ ! -d $strecha/$scene/images || ! -d $strecha/$scene/gt_dense_cameras ]]; then
        echo "strecha_table.sh: $strecha/$scene needs images/ and gt_dense_cameras/" >&2
        exit 2
    fi
done
if ! $python -c 'import numpy' 2>/dev/null; then
    echo "strecha_table.sh: $python with numpy is needed for the SIFT row's statistics" >&2
    exit 2
fi

seconds_since() {
    awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'
}

# Table 6 numbers of any COLMAP database (the SIFT row): JSON on stdout.
database_track_stats() {
    $python - "$1" <<'EOF'
import json, sqlite3, sys
import numpy as np

db = sqlite3.connect(f"file:{sys.argv[1]}?mode=ro", uri=True)
keypoints = {}
for image_id, rows, cols, data in db.execute("SELECT image_id, rows, cols, data FROM keypoints"):
    if rows:
        keypoints[image_id] = np.frombuffer(data, np.float32).reshape(rows, cols)[:, :2].astype(np.float64)
inliers = fine = mapper_pairs = pairs = 0
err_sum = 0.0
err_n = 0
for pair_id, rows, data, F in db.execute("SELECT pair_id, rows, data, F FROM two_view_geometries"):
    pairs += 1
    if not rows:
        continue
    inliers += rows
    if rows >= 15:
        fine += rows
        mapper_pairs += 1
    if F is None or len(F) != 72:
        continue
    id2 = pair_id % 2147483647
    id1 = (pair_id - id2) // 2147483647
    m = np.frombuffer(data, np.uint32).reshape(rows, 2)
    F = np.frombuffer(F, np.float64).reshape(3, 3)
    if not np.any(F):
        continue
    x1 = np.c_[keypoints[id1][m[:, 0]], np.ones(rows)]
    x2 = np.c_[keypoints[id2][m[:, 1]], np.ones(rows)]
    l2 = x1 @ F.T  # lines in image 2: F x1
    l1 = x2 @ F    # lines in image 1: F^T x2
    r = np.abs(np.sum(x2 * l2, axis=1))
    d2 = r / np.hypot(l2[:, 0], l2[:, 1])
    d1 = r / np.hypot(l1[:, 0], l1[:, 1])
    err_sum += float(np.sum(0.5 * (d1 + d2)))
    err_n += rows
print(json.dumps({
    "strategy": "sift", "pairs": pairs, "mapper_pairs": mapper_pairs,
    "inliers": inliers, "fine_matches": fine,
    "mean_epipolar_error_px": err_sum / err_n if err_n else None,
}))
EOF
}

# One row: computes it unless its row.json exists.
run_row() {
    local scene=$1 row=$2
    local images=$strecha/$scene/images
    local gt=$strecha/$scene/gt_dense_cameras
    local dir=$workspace/$scene/${row/:/}
    if [[ -f $dir/row.json ]]; then
        return 0
    fi
    if [[ -e $dir ]]; then
        echo "strecha_table.sh: $dir exists without row.json (an interrupted row?); delete it to redo" >&2
        exit 2
    fi
    echo "== $scene / $row -> $dir" >&2
    local match_s mapper_s start out
    if [[ $row == sift ]]; then
        start=$(date +%s.%N)
        out=$(bash "$script_dir/sift_baseline.sh" "$images" "$dir")
        printf '%s\n' "$out" >"$dir/sift_baseline.out"
        match_s=$(awk '$1 == "feature_extractor" || $1 == "exhaustive_matcher" { s += $2 } END { printf "%.1f", s }' <<<"$out")
        mapper_s=$(awk '$1 == "mapper" { printf "%.1f", $2 }' <<<"$out")
        database_track_stats "$dir/database.db" >"$dir/match_stats.json"
    else
        out=$(SKIP_REFINE=1 bash "$script_dir/pipeline.sh" "$images" "$dir" -- \
            --single_camera --max_image_size 1440 --tracks "$row" \
            --cache_path "$workspace/$scene/store") || {
            local rc=$?
            if [[ $rc -ne 1 && $rc -ne 3 ]]; then
                printf '%s\n' "$out" >&2
                echo "strecha_table.sh: $scene / $row failed" >&2
                exit 2
            fi
        }
        printf '%s\n' "$out" >"$dir/pipeline.out"
        match_s=$(awk '$1 == "time" && $2 == "match:" { print $3 }' <<<"$out")
        mapper_s=$(awk '$1 == "time" && $2 == "mapper:" { print $3 }' <<<"$out")
    fi
    local models
    models=$(find "$dir/sparse" -mindepth 1 -maxdepth 1 -type d | wc -l)
    if [[ -d $dir/sparse/0 ]]; then
        "$tiepoint_bin" eval model --input_path "$dir/sparse/0" --gt_path "$gt" --format json \
            >"$dir/eval.json" || [[ $? -eq 1 ]]
    else
        # No model: the row reports 0 registered images and 0 points.
        local n_gt
        n_gt=$(find "$gt" -maxdepth 1 -name '*.camera' | wc -l)
        jq -n --argjson n "$n_gt" '{gt_images: $n, position_error: {mean: null},
            statistics: {mean_track_length: null, num_registered_images: 0,
                         num_points3d: 0, mean_reprojection_error: null}}' >"$dir/eval.json"
    fi
    jq -n --arg scene "$scene" --arg row "$row" --argjson models "$models" \
        --argjson match_s "${match_s:-null}" --argjson mapper_s "${mapper_s:-null}" \
        --slurpfile m "$dir/match_stats.json" --slurpfile e "$dir/eval.json" \
        '{scene: $scene, row: $row, models: $models, match_s: $match_s, mapper_s: $mapper_s,
          tracks: $m[0], eval: $e[0]}' >"$dir/row.json.tmp"
    mv "$dir/row.json.tmp" "$dir/row.json"
}

for scene in "${scenes[@]}"; do
    mkdir -p "$workspace/$scene"
    for row in "${rows[@]}"; do
        run_row "$scene" "$row"
    done
done

echo
echo "Strecha, 1440 px, --single_camera; models from colmap mapper before refinement (sparse/0)."
echo "match s: tiepoint rows, the strategy and verification from the match store (the"
echo "network's time is in the log of the run that filled the store); sift, extraction + matching."
echo
echo "| scene | tracks | inliers | fine matches | mean epipolar error (px) | mean track length | registered images | 3D points | reprojection error (px) | camera position error (mm) | models | match s | mapper s |"
echo "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
for scene in "${scenes[@]}"; do
    for row in "${rows[@]}"; do
        jq -r '
          def f(n): if . == null then "-" else
            (. * pow(10; n) | round | tostring) as $d
            | ("0" * ([n + 1 - ($d | length), 0] | max) + $d) as $p
            | $p[0:($p | length) - n] + "." + $p[($p | length) - n:] end;
          "| \(.scene) | \(.row) | \(.tracks.inliers) | \(.tracks.fine_matches) | \(.tracks.mean_epipolar_error_px | f(3)) | \(.eval.statistics.mean_track_length | f(2)) | \(.eval.statistics.num_registered_images)/\(.eval.gt_images) | \(.eval.statistics.num_points3d) | \(.eval.statistics.mean_reprojection_error | f(3)) | \(.eval.position_error.mean | if . == null then null else . * 1000 end | f(1)) | \(.models) | \(.match_s | f(1)) | \(.mapper_s | f(1)) |"
        ' "$workspace/$scene/${row/:/}/row.json"
    done
done
