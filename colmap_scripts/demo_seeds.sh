#!/usr/bin/env bash
# `tiepoint demo` on a range of seeds, and one Markdown table row per seed comparing
# COLMAP SIFT and tiepoint against the ground truth (ready for the README):
#   - images in the largest model, of the scene's total;
#   - camera position error median / max (m), after the least-squares similarity
#     alignment to the ground truth (`tiepoint eval model --format json`): SIFT's
#     mapper model; tiepoint's refined model, and the median of its mapper model
#     before refine;
#   - the images more than 1 m off, by name: a wrong image counts against the method
#     even when it is registered (1 m is some twenty times the median errors of a
#     right model on this scene: such an image is placed wrong, not imprecisely).
#
# Usage: colmap_scripts/demo_seeds.sh [--root DIR] [--overwrite] FIRST LAST
#            [-- EXTRA MATCH ARGS...]
#   FIRST LAST  the seeds FIRST..LAST (inclusive), each `tiepoint demo --seed N`
#   --root DIR  workspaces DIR/seedN, logs DIR/seedN.log and the evaluations
#               DIR/seedN.{sift,tiepoint_mapper,tiepoint_refined}.json (default
#               $DEMO_SEEDS_ROOT, else ./demo-seeds)
#   --overwrite rerun every seed; without it a seed whose workspace holds a finished
#               demo (report.md) is reused, and one with another demo's leftovers is
#               rerun over them (tiepoint demo --overwrite replaces only its outputs)
#   after --    passed to `tiepoint match` (tiepoint demo -- ARGS), e.g.
#               -- --view_graph none. A reused workspace must have been made with the
#               same arguments (its report.md states them), else the script stops.
# Environment:
#   TIEPOINT_BIN     tiepoint binary (default target/release/tiepoint beside this script)
#   COLMAP           colmap binary (default colmap on PATH)
#   DEMO_SEEDS_ROOT  default of --root
# Needs python3 (standard library only) to read the JSON of `tiepoint eval model`.
# Exit codes: 0 done; 1 done, but the demo failed on some seed (its row says so);
# 2 failed (usage, a missing program, a reused workspace made with other match args).
set -euo pipefail

usage() {
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
}

root=${DEMO_SEEDS_ROOT:-./demo-seeds}
overwrite=0
seeds=()
match_extra=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        -h | --help)
            usage
            exit 0
            ;;
        --root)
            if [[ $# -lt 2 ]]; then
                echo "demo_seeds.sh: --root needs a folder" >&2
                exit 2
            fi
            root=$2
            shift 2
            ;;
        --overwrite)
            overwrite=1
            shift
            ;;
        --)
            shift
            match_extra=("$@")
            break
            ;;
        -*)
            echo "demo_seeds.sh: unknown option $1 (extra match options go after --)" >&2
            exit 2
            ;;
        *)
            seeds+=("$1")
            shift
            ;;
    esac
done
if [[ ${#seeds[@]} -ne 2 || ! ${seeds[0]} =~ ^[0-9]+$ || ! ${seeds[1]} =~ ^[0-9]+$ ]]; then
    echo "usage: colmap_scripts/demo_seeds.sh [--root DIR] [--overwrite] FIRST LAST [-- EXTRA MATCH ARGS...] (--help)" >&2
    exit 2
fi
first=${seeds[0]}
last=${seeds[1]}
if ((first > last)); then
    echo "demo_seeds.sh: FIRST $first is after LAST $last" >&2
    exit 2
fi

script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
colmap_bin=${COLMAP:-colmap}
export QT_QPA_PLATFORM=offscreen
if [[ ! -x $tiepoint_bin ]]; then
    echo "demo_seeds.sh: tiepoint binary $tiepoint_bin not found (cargo build --release, or set TIEPOINT_BIN)" >&2
    exit 2
fi
if ! command -v "$colmap_bin" >/dev/null 2>&1; then
    echo "demo_seeds.sh: colmap binary '$colmap_bin' not found (apt-get install -y colmap, or set COLMAP)" >&2
    exit 2
fi
if ! command -v python3 >/dev/null 2>&1; then
    echo "demo_seeds.sh: python3 not found (apt-get install -y python3)" >&2
    exit 2
fi
mkdir -p "$root"

# What report.md states after the seed for these match args (see src/demo/report.rs).
args_suffix=""
if [[ ${#match_extra[@]} -gt 0 ]]; then
    args_suffix=" -- ${match_extra[*]}"
fi

# Runs (or reuses) the demo of seed $1; returns 1 when the demo failed.
run_seed() {
    local seed=$1 ws=$root/seed$1 log=$root/seed$1.log
    if [[ $overwrite -eq 0 && -f $ws/report.md ]]; then
        local stated
        stated=$(sed -n 's/^Command: `tiepoint demo --workspace_path .* --seed [0-9]*\(.*\)`\. Scene:.*/\1/p' "$ws/report.md")
        if [[ $stated != "$args_suffix" ]]; then
            echo "demo_seeds.sh: $ws was made with match args '${stated# -- }', not '${args_suffix# -- }'; use another --root or --overwrite" >&2
            exit 2
        fi
        echo "seed $seed: reusing $ws" >&2
        return 0
    fi
    local flags=(--workspace_path "$ws" --seed "$seed" --colmap_path "$colmap_bin")
    if [[ -d $ws && -n $(ls -A "$ws") ]]; then
        flags+=(--overwrite)
    fi
    if [[ ${#match_extra[@]} -gt 0 ]]; then
        flags+=(-- "${match_extra[@]}")
    fi
    echo "seed $seed: tiepoint demo ${flags[*]} (log $log)" >&2
    if ! "$tiepoint_bin" demo "${flags[@]}" >"$log" 2>&1; then
        echo "seed $seed: the demo failed; last lines of $log:" >&2
        tail -n 5 "$log" >&2
        return 1
    fi
}

# colmap_scripts/evaluate_model.sh: the largest model in $1 against $2, JSON into $3
# (empty when there is no model).
evaluate() {
    TIEPOINT_BIN=$tiepoint_bin bash "$script_dir/evaluate_model.sh" "$@"
}

failed=0
rows=$(mktemp)
trap 'rm -f "$rows"' EXIT
for ((seed = first; seed <= last; seed++)); do
    ws=$root/seed$seed
    status=ok
    run_seed "$seed" || status=failed
    [[ $status == failed ]] && failed=1
    evaluate "$ws/sift/sparse" "$ws/scene/gt" "$root/seed$seed.sift.json"
    evaluate "$ws/tiepoint/sparse" "$ws/scene/gt" "$root/seed$seed.tiepoint_mapper.json"
    evaluate "$ws/tiepoint/refined" "$ws/scene/gt" "$root/seed$seed.tiepoint_refined.json"
    echo "$seed $status $root/seed$seed" >>"$rows"
done

python3 - "$rows" <<'PY'
import json, sys

OFF_M = 1.0  # the script header's "more than 1 m off"

def load(path):
    try:
        with open(path) as f:
            text = f.read()
        return json.loads(text) if text.strip() else None
    except OSError:
        return None

def total(*evals):
    for e in evals:
        if e:
            return e["gt_images"]
    return None

def images(e, n):
    if not e:
        return "-"
    return f"{e['statistics']['num_registered_images']} / {n}"

def errors(e):
    if not e:
        return "-"
    p = e["position_error"]
    return f"{p['median']:.3f} / {p['max']:.3f}"

def median(e):
    return f"{e['position_error']['median']:.3f}" if e else "-"

def off(e):
    if not e:
        return "-"
    names = sorted(i["name"] for i in e["images"] if i["position_error"] > OFF_M)
    return f"{len(names)}" + (f": {', '.join(names)}" if names else "")

print("| seed | SIFT images | SIFT median / max (m) | SIFT > 1 m off | tiepoint images "
      "| tiepoint mapper median (m) | tiepoint refined median / max (m) | tiepoint > 1 m off |")
print("|---|---|---|---|---|---|---|---|")
with open(sys.argv[1]) as f:
    for line in f:
        seed, status, prefix = line.rstrip("\n").split(" ", 2)
        sift = load(f"{prefix}.sift.json")
        mapper = load(f"{prefix}.tiepoint_mapper.json")
        refined = load(f"{prefix}.tiepoint_refined.json")
        n = total(sift, mapper, refined) or "?"
        label = seed if status == "ok" else f"{seed} (demo failed)"
        cells = [label, images(sift, n), errors(sift), off(sift),
                 images(refined or mapper, n), median(mapper), errors(refined), off(refined)]
        print("| " + " | ".join(cells) + " |")
PY
exit $failed
