#!/usr/bin/env bash
# What refine adds and what the matcher adds: one table, one run per row, per scene
# (default Herz-Jesus-P8, fountain-P11 from ../shared/data/strecha, and the demo
# scene, seed 0). Rows:
#   sift              COLMAP SIFT (colmap_scripts/sift_baseline.sh: extraction,
#                     exhaustive matching, mapper with COLMAP's defaults)
#   sift + colmap BA  colmap bundle_adjuster on it with the principal point refined
#                     (--BundleAdjustment.refine_principal_point 1; focal length and
#                     distortion are refined by its defaults)
#   sift + refine     tiepoint refine on it, default options (patch track
#                     refinement, --intrinsics auto)
#   tiepoint          tiepoint's pipeline without refine (colmap_scripts/pipeline.sh
#                     with SKIP_REFINE=1, -- --single_camera --max_image_size 1440)
#   tiepoint + refine tiepoint refine on that model, default options
# For the demo scene the two base models are those of `tiepoint demo --seed 0`: its
# SIFT model and tiepoint's unrefined final mapper model, with the database that
# mapper read. Each model is evaluated with `tiepoint eval model` against the ground
# truth (Strecha: gt_dense_cameras, metres; demo: scene/gt, metres): camera position
# error mean / max after a similarity alignment, registered images, 3D points; the
# refinement rows add their wall time.
#
# Usage: colmap_scripts/refine_table.sh WORKSPACE [SCENES...]
#   SCENES  Strecha scene names and/or "demo" (default: Herz-Jesus-P8 fountain-P11 demo)
#   WORKSPACE/SCENE/sift/      sift_baseline.sh's workspace   } made when absent; an
#   WORKSPACE/SCENE/tiepoint/  pipeline.sh's workspace        } existing one is reused
#   WORKSPACE/demo/            tiepoint demo --seed 0's workspace (reused when there)
#   WORKSPACE/SCENE/rows/ROW/  one refinement row: the model, its log, time.txt;
#                              an existing row is reported, not recomputed (delete it
#                              to redo it)
# Prints one Markdown table and writes it to WORKSPACE/table.md.
# Options: -h, --help
# Environment: STRECHA_ROOT (default ../shared/data/strecha beside the repository),
#   TIEPOINT_BIN (default target/release/tiepoint), COLMAP (default colmap).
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
    scenes=(Herz-Jesus-P8 fountain-P11 demo)
fi
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
strecha=${STRECHA_ROOT:-$script_dir/../../shared/data/strecha}
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
colmap_bin=${COLMAP:-colmap}
export TIEPOINT_BIN=$tiepoint_bin COLMAP=$colmap_bin QT_QPA_PLATFORM=offscreen

if [[ ! -x $tiepoint_bin ]]; then
    echo "refine_table.sh: tiepoint binary $tiepoint_bin not found (cargo build --release)" >&2
    exit 2
fi
if ! command -v "$colmap_bin" >/dev/null 2>&1; then
    echo "refine_table.sh: colmap binary '$colmap_bin' not found (apt-get install -y colmap)" >&2
    exit 2
fi
for scene in "${scenes[@]}"; do
    if [[ $scene != demo && ( ! -d $strecha/$scene/images || ! -d $strecha/$scene/gt_dense_cameras ) ]]; then
        echo "refine_table.sh: $strecha/$scene needs images/ and gt_dense_cameras/" >&2
        exit 2
    fi
done
mkdir -p "$workspace"

now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

# The folder of the model with the most registered images under $1 (COLMAP numbers
# models by size only within one run's order, so count).
largest_model() {
    local best="" best_n=-1 dir n
    for dir in "$1"/*/; do
        [[ -e $dir/images.bin || -e $dir/images.txt ]] || continue
        n=$("$tiepoint_bin" model_stats --input_path "$dir" --format json |
            /usr/bin/python3 -c 'import json, sys; print(json.load(sys.stdin)["num_registered_images"])')
        if ((n > best_n)); then
            best=${dir%/}
            best_n=$n
        fi
    done
    [[ -n $best ]] || { echo "refine_table.sh: no model under $1" >&2; return 2; }
    echo "$best"
}

# One refinement row: $1 row folder, $2 kind (colmap|refine), $3 database, $4 images,
# $5 input model. Leaves ROW/model and ROW/time.txt.
refinement_row() {
    local row=$1 kind=$2 db=$3 images=$4 input=$5 start
    if [[ -e $row/time.txt ]]; then
        return 0
    fi
    rm -rf "$row"
    mkdir -p "$row/model"
    start=$(now)
    if [[ $kind == colmap ]]; then
        "$colmap_bin" bundle_adjuster --input_path "$input" --output_path "$row/model" \
            --BundleAdjustment.refine_principal_point 1 >"$row/log.txt" 2>&1
    else
        "$tiepoint_bin" refine --database_path "$db" --image_path "$images" \
            --input_path "$input" --output_path "$row/model" --overwrite \
            --stats_path "$row/stats.json" >"$row/log.txt" 2>&1
    fi
    elapsed "$start" >"$row/time.txt"
}

table=$workspace/table.md
{
    echo "| scene | row | images | 3D points | position error mean / max | refine time (s) |"
    echo "|---|---|---|---|---|---|"
} >"$table"

# A table row: $1 scene, $2 label, $3 model, $4 GT, $5 time file or "".
report() {
    local json seconds="-"
    json=$("$tiepoint_bin" eval model --input_path "$3" --gt_path "$4" --format json)
    [[ -n $5 ]] && seconds=$(cat "$5")
    /usr/bin/python3 - "$1" "$2" "$seconds" "$json" <<'EOF' | tee -a "$table"
import json, sys
scene, label, seconds, text = sys.argv[1:5]
d = json.loads(text)
s = d["statistics"]
p = d["position_error"]
# Both ground truths are in metres; millimetres for all.
print(f"| {scene} | {label} | {s['num_registered_images']}/{d['gt_images']} | "
      f"{s['num_points3d']} | {p['mean'] * 1000:.2f} / {p['max'] * 1000:.2f} mm | {seconds} |")
EOF
}

for scene in "${scenes[@]}"; do
    if [[ $scene == demo ]]; then
        demo=$workspace/demo
        if [[ ! -e $demo/report.md ]]; then
            echo "== demo: tiepoint demo --seed 0" >&2
            "$tiepoint_bin" demo --workspace_path "$demo" --seed 0 >"$workspace/demo.log" 2>&1
        fi
        images=$demo/scene/images
        gt=$demo/scene/gt
        sift_db=$demo/sift/database.db
        sift_model=$(largest_model "$demo/sift/sparse")
        # The demo's one mapper pass (the README's pipeline) from its database.
        tp_db=$demo/tiepoint/database.db
        tp_model=$(largest_model "$demo/tiepoint/sparse")
        rows=$workspace/demo_rows
    else
        images=$strecha/$scene/images
        gt=$strecha/$scene/gt_dense_cameras
        if [[ ! -e $workspace/$scene/sift/sparse ]]; then
            echo "== $scene: COLMAP SIFT" >&2
            bash "$script_dir/sift_baseline.sh" "$images" "$workspace/$scene/sift" >"$workspace/$scene.sift.log" 2>&1
        fi
        if [[ ! -e $workspace/$scene/tiepoint/sparse ]]; then
            echo "== $scene: tiepoint match + mapper" >&2
            SKIP_REFINE=1 bash "$script_dir/pipeline.sh" "$images" "$workspace/$scene/tiepoint" \
                -- --single_camera --max_image_size 1440 >"$workspace/$scene.tiepoint.log" 2>&1
        fi
        sift_db=$workspace/$scene/sift/database.db
        sift_model=$(largest_model "$workspace/$scene/sift/sparse")
        tp_db=$workspace/$scene/tiepoint/database.db
        tp_model=$(largest_model "$workspace/$scene/tiepoint/sparse")
        rows=$workspace/$scene/rows
    fi
    echo "== $scene: refinement rows" >&2
    refinement_row "$rows/sift_colmap_ba" colmap "$sift_db" "$images" "$sift_model"
    refinement_row "$rows/sift_refine" refine "$sift_db" "$images" "$sift_model"
    refinement_row "$rows/tiepoint_refine" refine "$tp_db" "$images" "$tp_model"
    report "$scene" "sift" "$sift_model" "$gt" ""
    report "$scene" "sift + colmap BA (principal point)" "$rows/sift_colmap_ba/model" "$gt" "$rows/sift_colmap_ba/time.txt"
    report "$scene" "sift + refine" "$rows/sift_refine/model" "$gt" "$rows/sift_refine/time.txt"
    report "$scene" "tiepoint" "$tp_model" "$gt" ""
    report "$scene" "tiepoint + refine" "$rows/tiepoint_refine/model" "$gt" "$rows/tiepoint_refine/time.txt"
done
echo "table: $table" >&2
