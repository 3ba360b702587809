#!/usr/bin/env bash
# Where `tiepoint match` spends its time: one run on an image folder into a fresh
# database, then its wall time by stage (the `stage_seconds` of --stats_path: pair
# selection, image decoding, backbone, feature store, coarse matching, rotation
# search, scale search, fine matching, sub-pixel stage, pair store, track connection,
# view-graph check, verification and writing, other) as a Markdown table with each
# stage's share, seconds per pair, and the machine's load before and after.
#
# Usage: colmap_scripts/profile_bench.sh IMAGES WORKSPACE [-- EXTRA MATCH ARGS...]
#   IMAGES     folder of images
#   WORKSPACE  output folder (created); it gets database.db, its match store,
#              match_stats.json, match.log and profile.md. A WORKSPACE that already
#              holds database.db is refused (a rerun would read the match store and
#              time nothing but the store).
#   after --   passed to `tiepoint match`, e.g. -- --max_image_size 1440 --single_camera
# Options: -h, --help
# Environment: TIEPOINT_BIN (default target/release/tiepoint beside this script).
set -euo pipefail

usage() {
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
}
images=""
workspace=""
extra=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        -h | --help)
            usage
            exit 0
            ;;
        --)
            shift
            extra=("$@")
            break
            ;;
        *)
            if [[ -z $images ]]; then
                images=$1
            elif [[ -z $workspace ]]; then
                workspace=$1
            else
                echo "profile_bench.sh: unexpected argument '$1'" >&2
                exit 2
            fi
            shift
            ;;
    esac
done
if [[ -z $images || -z $workspace ]]; then
    usage >&2
    exit 2
fi
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
if [[ ! -x $tiepoint_bin ]]; then
    echo "profile_bench.sh: tiepoint binary $tiepoint_bin not found (cargo build --release)" >&2
    exit 2
fi
if [[ ! -d $images ]]; then
    echo "profile_bench.sh: image folder $images does not exist" >&2
    exit 2
fi
if [[ -e $workspace/database.db ]]; then
    echo "profile_bench.sh: $workspace/database.db exists; choose an empty WORKSPACE" >&2
    exit 2
fi
mkdir -p "$workspace"
load_before=$(cut -d' ' -f1-3 /proc/loadavg)
"$tiepoint_bin" match --database_path "$workspace/database.db" --image_path "$images" \
    --stats_path "$workspace/match_stats.json" "${extra[@]}" 2>"$workspace/match.log" || {
    status=$?
    echo "profile_bench.sh: tiepoint match failed ($status); see $workspace/match.log" >&2
    tail -n 20 "$workspace/match.log" >&2
    exit 2
}
load_after=$(cut -d' ' -f1-3 /proc/loadavg)
/usr/bin/python3 - "$workspace/match_stats.json" "$load_before" "$load_after" <<'EOF' | tee "$workspace/profile.md"
import json, sys
stats = json.load(open(sys.argv[1]))
stages = stats["stage_seconds"]
total = stages.pop("total")
pairs = int(stats.get("pairs", 0))
print(f"| stage | seconds | share |")
print("|---|---|---|")
for name, seconds in sorted(stages.items(), key=lambda kv: -kv[1]):
    print(f"| {name} | {seconds:.2f} | {100 * seconds / total:.1f} % |")
print(f"| total | {total:.2f} | 100 % |")
if pairs:
    print(f"\n{pairs} pairs: {total / pairs:.2f} s per pair")
print(f"\nload average (1, 5, 15 min) before: {sys.argv[2]}; after: {sys.argv[3]}")
EOF
