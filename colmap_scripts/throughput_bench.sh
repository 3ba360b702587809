#!/usr/bin/env bash
# Throughput on a rendered city, in one run: COLMAP SIFT with exhaustive matching (and
# with its vocabulary-tree matcher when a tree file is given) against tiepoint with
# scalable pairs (retrieval by default), each through `colmap mapper`; one Markdown
# table of wall times, images in the largest model and camera position errors against
# the scene's ground truth.
#
#   1. tiepoint synth --scene SCENE --seed SEED [--width W --height H]
#      [--num_aerial A --num_ground G] --output_path WORKSPACE/scene
#      (reused when WORKSPACE/scene.args holds the same arguments)
#   2. COLMAP SIFT, exhaustive: feature_extractor (one camera per folder, CPU),
#      exhaustive_matcher (CPU), mapper, all COLMAP's defaults otherwise, in
#      WORKSPACE/sift_exhaustive
#   3. with --vocab_tree FILE: the same with vocab_tree_matcher
#      (--VocabTreeMatching.vocab_tree_path FILE) in WORKSPACE/sift_vocab_tree
#   4. colmap_scripts/pipeline.sh WORKSPACE/scene/images WORKSPACE/tiepoint --
#      --single_camera_per_folder --pairs PAIRS [extra match args]
#      (tiepoint match, colmap mapper with pipeline.sh's options, tiepoint refine of the
#      largest model)
#   5. per method `tiepoint eval model --format json` of the largest model (tiepoint:
#      the refined model) against WORKSPACE/scene/gt, printed as a table: wall time of
#      features + matching, of the mapper (and refine), in all; images; position error
#      median / max (m) after the similarity alignment; the images more than 1 m off.
#   Each step runs under /usr/bin/time -v: the table has its peak RSS, and tiepoint's
#   row the size of its match store.
#
# Usage: colmap_scripts/throughput_bench.sh [options] WORKSPACE [-- EXTRA MATCH ARGS...]
#   WORKSPACE        output folder (created). A method whose folder exists there is
#                    refused, never overwritten: remove it to rerun that method.
# Options:
#   --scene S        city_large (default: 9 buildings, 80 aerial + 120 street-level
#                    images) or city (the demo's scene)
#   --seed N         scene seed (default 0)
#   --width W --height H     image size (default: the scene's own)
#   --num_aerial A --num_ground G   image counts (default: the scene's own), e.g. a
#                    smaller instance to try the script
#   --pairs SPEC     tiepoint's pair selection (default retrieval:20)
#   --vocab_tree F   also COLMAP's vocabulary-tree matcher with tree file F (COLMAP's
#                    published trees, e.g. vocab_tree_flickr100K_words32K.bin)
#   --no_sift        tiepoint only
#   -h, --help       this text
# Environment:
#   TIEPOINT_BIN  tiepoint binary (default target/release/tiepoint beside this script)
#   COLMAP        colmap binary (default colmap on PATH)
# Needs /usr/bin/time (Debian package time) and python3 (standard library only).
# Exit codes: 0 done; 1 done, but a method gave no model (its row says so); 2 failed
# (usage, a missing program or file, a method folder that exists, a step that failed).
set -euo pipefail

script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
colmap_bin=${COLMAP:-colmap}
export QT_QPA_PLATFORM=offscreen

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'; }
die() {
    echo "throughput_bench.sh: error: $*" >&2
    exit 2
}

scene=city_large seed=0 width='' height='' num_aerial='' num_ground=''
pairs=retrieval:20 vocab_tree='' run_sift=1 workspace='' extra=()
while (($#)); do
    case $1 in
        -h | --help) usage; exit 0 ;;
        --scene) scene=${2:?--scene needs a value}; shift 2 ;;
        --seed) seed=${2:?--seed needs a value}; shift 2 ;;
        --width) width=${2:?--width needs a value}; shift 2 ;;
        --height) height=${2:?--height needs a value}; shift 2 ;;
        --num_aerial) num_aerial=${2:?--num_aerial needs a value}; shift 2 ;;
        --num_ground) num_ground=${2:?--num_ground needs a value}; shift 2 ;;
        --pairs) pairs=${2:?--pairs needs a value}; shift 2 ;;
        --vocab_tree) vocab_tree=${2:?--vocab_tree needs a value}; shift 2 ;;
        --no_sift) run_sift=0; shift ;;
        --) shift; extra=("$@"); break ;;
        -*) die "unknown option $1 (see --help)" ;;
        *)
            [[ -z $workspace ]] || die "one WORKSPACE only (got $workspace and $1)"
            workspace=$1
            shift
            ;;
    esac
done
[[ -n $workspace ]] || { usage >&2; exit 2; }
[[ -x $tiepoint_bin ]] || die "tiepoint binary $tiepoint_bin not found (cargo build --release)"
command -v "$colmap_bin" >/dev/null 2>&1 || die "colmap binary '$colmap_bin' not found (apt-get install -y colmap)"
[[ -x /usr/bin/time ]] || die "/usr/bin/time not found (apt-get install -y time)"
command -v python3 >/dev/null 2>&1 || die "python3 not found"
if [[ -n $vocab_tree && ! -f $vocab_tree ]]; then
    die "vocabulary tree $vocab_tree does not exist"
fi

mkdir -p "$workspace"
workspace=$(cd "$workspace" && pwd)
results=$workspace/throughput
mkdir -p "$results"

# --- 1. the scene ---------------------------------------------------------------
synth_args=(--scene "$scene" --seed "$seed")
[[ -n $width ]] && synth_args+=(--width "$width")
[[ -n $height ]] && synth_args+=(--height "$height")
[[ -n $num_aerial ]] && synth_args+=(--num_aerial "$num_aerial")
[[ -n $num_ground ]] && synth_args+=(--num_ground "$num_ground")
scene_dir=$workspace/scene
if [[ -d $scene_dir ]]; then
    if [[ "$(cat "$workspace/scene.args" 2>/dev/null)" != "${synth_args[*]}" ]]; then
        die "$scene_dir was rendered with other arguments ($(cat "$workspace/scene.args" 2>/dev/null || echo unknown)); remove it or choose another WORKSPACE"
    fi
    echo "scene: reusing $scene_dir (${synth_args[*]})"
else
    echo "scene: tiepoint synth ${synth_args[*]}"
    "$tiepoint_bin" synth "${synth_args[@]}" --output_path "$scene_dir" >"$workspace/synth.log" 2>&1 ||
        { tail -n 20 "$workspace/synth.log" >&2; die "tiepoint synth failed; see $workspace/synth.log"; }
    echo "${synth_args[*]}" >"$workspace/scene.args"
fi
images=$scene_dir/images
gt=$scene_dir/gt
num_images=$(find "$images" -type f | wc -l)

# Runs a command under /usr/bin/time -v; the wall seconds and peak RSS (KiB) go to
# $results/NAME.time. Its output is appended to LOG. A failure stops the script, except
# with ALLOW_FAIL=1 (the table then says what is missing).
timed() {
    local name=$1 log=$2
    shift 2
    if ! /usr/bin/time -v -o "$results/$name.timev" "$@" >>"$log" 2>&1; then
        tail -n 20 "$log" >&2
        [[ ${ALLOW_FAIL:-0} == 1 ]] || die "$name failed; see $log"
        echo "  $name failed; see $log" >&2
    fi
    python3 - "$results/$name.timev" "$results/$name.time" <<'PY'
import sys
wall = rss = 0.0
for line in open(sys.argv[1]):
    line = line.strip()
    if line.startswith("Elapsed (wall clock) time"):
        t = line.rsplit(" ", 1)[1].split(":")
        wall = sum(float(v) * 60 ** i for i, v in enumerate(reversed(t)))
    elif line.startswith("Maximum resident set size"):
        rss = float(line.rsplit(" ", 1)[1])
open(sys.argv[2], "w").write(f"{wall:.1f} {rss:.0f}\n")
PY
    printf '  %-28s %8s s\n' "$name" "$(cut -d' ' -f1 "$results/$name.time")"
}

# --- 2, 3. COLMAP SIFT ------------------------------------------------------------
sift() {
    local method=$1 matcher=$2
    shift 2
    local ws=$workspace/$method
    [[ -e $ws ]] && die "$ws exists; remove it to rerun $method"
    mkdir -p "$ws/sparse"
    local log=$ws/colmap.log
    echo "$method: COLMAP SIFT, $matcher (log $log)"
    timed "$method.features" "$log" "$colmap_bin" feature_extractor \
        --database_path "$ws/database.db" --image_path "$images" \
        --ImageReader.single_camera_per_folder 1 --SiftExtraction.use_gpu 0
    timed "$method.matching" "$log" "$colmap_bin" "$matcher" \
        --database_path "$ws/database.db" --SiftMatching.use_gpu 0 "$@"
    # COLMAP 3.8's mapper exits non-zero when it builds no model: a result here.
    ALLOW_FAIL=1 timed "$method.mapper" "$log" "$colmap_bin" mapper \
        --database_path "$ws/database.db" --image_path "$images" --output_path "$ws/sparse"
}
if ((run_sift)); then
    sift sift_exhaustive exhaustive_matcher
    if [[ -n $vocab_tree ]]; then
        sift sift_vocab_tree vocab_tree_matcher --VocabTreeMatching.vocab_tree_path "$vocab_tree"
    fi
fi

# --- 4. tiepoint ------------------------------------------------------------------
tp_ws=$workspace/tiepoint
[[ -e $tp_ws ]] && die "$tp_ws exists; remove it to rerun tiepoint"
echo "tiepoint: pipeline.sh -- --single_camera_per_folder --pairs $pairs ${extra[*]} (log $workspace/tiepoint.log)"
# pipeline.sh exits non-zero when the mapper finds no model: that is a result here.
ALLOW_FAIL=1 timed tiepoint.pipeline "$workspace/tiepoint.log" env TIEPOINT_BIN="$tiepoint_bin" COLMAP="$colmap_bin" \
    bash "$script_dir/pipeline.sh" "$images" "$tp_ws" -- \
    --single_camera_per_folder --pairs "$pairs" "${extra[@]}"
store_mib=$(du -sm "$tp_ws/database.db.tiepoint" 2>/dev/null | cut -f1 || echo 0)

# --- 5. evaluation ----------------------------------------------------------------
# colmap_scripts/evaluate_model.sh: the largest model in $1 against $2, JSON into $3
# (empty when there is no model).
evaluate() {
    TIEPOINT_BIN=$tiepoint_bin bash "$script_dir/evaluate_model.sh" "$@"
}

methods=()
if ((run_sift)); then
    methods+=(sift_exhaustive)
    [[ -n $vocab_tree ]] && methods+=(sift_vocab_tree)
    for m in "${methods[@]}"; do evaluate "$workspace/$m/sparse" "$gt" "$results/$m.json"; done
fi
evaluate "$tp_ws/refined" "$gt" "$results/tiepoint.json"
[[ -s $results/tiepoint.json ]] || evaluate "$tp_ws/sparse" "$gt" "$results/tiepoint.json"
methods+=(tiepoint)

# pipeline.sh prints its steps' times ("time match:  25.4 s").
grep -E '^time (match|mapper|refine):' "$workspace/tiepoint.log" |
    awk '{ gsub(":", "", $2); print $2, $3 }' >"$results/tiepoint.steps" || true

echo
echo "scene: ${synth_args[*]} ($num_images images), tiepoint pairs $pairs ${extra[*]}"
python3 - "$results" "$num_images" "$store_mib" "${methods[@]}" <<'PY'
import json, os, sys

OFF_M = 1.0  # "more than 1 m off", as colmap_scripts/demo_seeds.sh
results, n, store_mib, methods = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4:]

def timing(name):
    try:
        wall, rss = open(os.path.join(results, name + ".time")).read().split()
        return float(wall), float(rss) / 1024.0
    except OSError:
        return None, None

def load(name):
    try:
        text = open(os.path.join(results, name + ".json")).read()
        return json.loads(text) if text.strip() else None
    except OSError:
        return None

print("| method | features + matching s | mapper (+ refine) s | total s | peak RSS MiB "
      "| images | position error median / max (m) | > 1 m off |")
print("|---|---|---|---|---|---|---|---|")
status = 0
for m in methods:
    e = load(m)
    if m == "tiepoint":
        steps = {}
        try:
            for line in open(os.path.join(results, "tiepoint.steps")):
                k, v = line.split()
                steps[k] = float(v)
        except OSError:
            pass
        total, rss = timing("tiepoint.pipeline")
        match = steps.get("match")
        rest = sum(v for k, v in steps.items() if k != "match")
        label = f"tiepoint (store {store_mib} MiB)"
        rss_cell = f"{rss:.0f}" if rss is not None else "-"
    else:
        parts = [timing(f"{m}.{s}") for s in ("features", "matching", "mapper")]
        walls = [p[0] for p in parts]
        match = walls[0] + walls[1] if None not in walls[:2] else None
        rest = walls[2]
        total = sum(walls) if None not in walls else None
        rss_cell = f"{max(p[1] for p in parts if p[1] is not None):.0f}"
        label = "COLMAP SIFT, " + ("exhaustive" if m == "sift_exhaustive" else "vocabulary tree")
    fmt = lambda v: f"{v:.1f}" if v is not None else "-"
    if e:
        p = e["position_error"]
        off = sorted(i["name"] for i in e["images"] if i["position_error"] > OFF_M)
        cells = [f"{e['statistics']['num_registered_images']} / {n}",
                 f"{p['median']:.3f} / {p['max']:.3f}",
                 f"{len(off)}" + (f": {', '.join(off[:8])}{' …' if len(off) > 8 else ''}" if off else "")]
    else:
        cells = ["no model", "-", "-"]
        status = 1
    print("| " + " | ".join([label, fmt(match), fmt(rest), fmt(total), rss_cell] + cells) + " |")
sys.exit(status)
PY
