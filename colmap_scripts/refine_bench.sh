#!/usr/bin/env bash
# `tiepoint refine` with and without multi-view track refinement on real models with
# ground truth: per-round table (3D points, observations, mean reprojection error)
# and camera position error against the GT cameras (`tiepoint eval model`).
#
# Usage: colmap_scripts/refine_bench.sh [WORKSPACE ...]
#   A WORKSPACE holds database.db and sparse/0 (e.g. colmap_scripts/pipeline.sh's
#   output for one scene with SKIP_REFINE=1); its scene is its folder's name, or the
#   name of the folder above it when it is called connect/ (one of
#   $DATA/<scene>, holding images/ and gt_dense_cameras/). A file IMAGES in the
#   workspace overrides the image folder.
#   Default workspaces: $DENSE/{Herz-Jesus-P8,fountain-P11}/connect.
# Environment: DATA (default ../shared/data/strecha), DENSE (default /tmp/dense),
#   OUT (default /tmp/refine_bench), TIEPOINT (default target/release/tiepoint),
#   VARIANTS (default "none patch"; a variant is the value of --track_refinement),
#   REFINE_ARGS (extra arguments for every refine run).
# The bars of the refinement issue (after round 2: mean reprojection error <= 0.4 px,
# >= 50 % of the input's 3D points, every image registered, camera position error
# <= 5.9 mm Herz-Jesus-P8 / <= 4.7 mm fountain-P11) are checked and printed per run;
# the script fails (exit 1) when a run does not finish.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-../shared/data/strecha}
DENSE=${DENSE:-/tmp/dense}
OUT=${OUT:-/tmp/refine_bench}
TIEPOINT=${TIEPOINT:-target/release/tiepoint}
VARIANTS=${VARIANTS:-none patch}
read -r -a EXTRA <<<"${REFINE_ARGS:-}"
if [ "$TIEPOINT" = target/release/tiepoint ]; then cargo build --release; fi
[ $# -gt 0 ] || set -- "$DENSE/Herz-Jesus-P8/connect" "$DENSE/fountain-P11/connect"

bar_mm() {
  case "$1" in
    Herz-Jesus-P8) echo 5.9 ;;
    fountain-P11) echo 4.7 ;;
    *) echo nan ;;
  esac
}

mkdir -p "$OUT"
summary="$OUT/summary.txt"
: >"$summary"
for ws in "$@"; do
  scene=$(basename "$ws")
  [ "$scene" = connect ] && scene=$(basename "$(dirname "$ws")")
  images="$DATA/$scene/images"
  [ -f "$ws/IMAGES" ] && images=$(cat "$ws/IMAGES")
  gt="$DATA/$scene/gt_dense_cameras"
  for variant in $VARIANTS; do
    run="$OUT/$scene/$variant"
    rm -rf "$run"
    mkdir -p "$run"
    start=$(date +%s.%N)
    "$TIEPOINT" refine --database_path "$ws/database.db" --image_path "$images" \
      --input_path "$ws/sparse/0" --output_path "$run/refined" \
      --track_refinement "$variant" --stats_path "$run/stats.json" "${EXTRA[@]}" \
      >"$run/table.txt" 2>"$run/refine.log"
    end=$(date +%s.%N)
    "$TIEPOINT" eval model --input_path "$run/refined" --gt_path "$gt" >"$run/eval.txt"
    "$TIEPOINT" eval model --input_path "$ws/sparse/0" --gt_path "$gt" >"$run/eval_input.txt"
    python3 - "$scene" "$variant" "$run" "$(bar_mm "$scene")" "$start" "$end" <<'EOF' | tee -a "$summary"
import json, re, sys
scene, variant, run, bar_mm, start, end = sys.argv[1:]
stats = json.load(open(f"{run}/stats.json"))
def position_mm(path):
    m = re.search(r"Position error \(GT units\): mean (\S+)", open(path).read())
    return float(m.group(1)) * 1000.0
inp = stats["input"]
print(f"== {scene}, --track_refinement {variant} ({float(end) - float(start):.0f} s)")
print(f"{'stage':<10} {'images':>6} {'3D points':>9} {'observations':>12} {'reproj px':>9} {'moved':>7}")
print(f"{'input':<10} {inp['num_registered_images']:>6} {inp['num_points3d']:>9} {inp['num_observations']:>12} {inp['mean_reprojection_error_px']:>9.4f} {'-':>7}")
for r in stats["rounds"]:
    a = r["after"]
    tr = r.get("track_refinement")
    moved = str(tr["moved"]) if tr else "-"
    print(f"{'round ' + str(r['round']):<10} {a['num_registered_images']:>6} {a['num_points3d']:>9} {a['num_observations']:>12} {a['mean_reprojection_error_px']:>9.4f} {moved:>7}")
last = stats["rounds"][-1]["after"]
before_mm, after_mm = position_mm(f"{run}/eval_input.txt"), position_mm(f"{run}/eval.txt")
kept = last["num_points3d"] / inp["num_points3d"]
checks = [
    ("reproj <= 0.4 px", last["mean_reprojection_error_px"] <= 0.4),
    (f"points kept {kept:.1%} >= 50%", kept >= 0.5),
    ("all images registered", last["num_registered_images"] == inp["num_registered_images"]),
    (f"position error {before_mm:.2f} -> {after_mm:.2f} mm <= {bar_mm} mm", after_mm <= float(bar_mm)),
]
for name, ok in checks:
    print(f"  [{'pass' if ok else 'FAIL'}] {name}")
EOF
  done
done
echo "summary: $summary"
