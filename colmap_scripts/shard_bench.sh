#!/usr/bin/env bash
# What sharding costs: one `tiepoint match` over an image folder, then the same
# match as N shards run one after another (`--shard K/N`) and `tiepoint
# merge_shards`, each under /usr/bin/time; prints a Markdown table (wall time, CPU
# time, peak memory of each run), the shards' and the merge's total CPU time against
# the single run's, and whether the two databases are equal row for row (every row
# of the six COLMAP tables, by sqlite3).
#
# Usage: colmap_scripts/shard_bench.sh IMAGES WORKSPACE [--shards N] [-- MATCH ARGS...]
#   IMAGES     folder of images
#   WORKSPACE  output folder (created; refused when it holds single.db already):
#              single.db, sharded.db, shards/, one log per run, shard_bench.md
#   --shards N number of shards (default 4)
#   after --   passed to every match and to the merge, e.g. -- --max_image_size 800
# Options: -h, --help
# Environment: TIEPOINT_BIN (default target/release/tiepoint beside this script).
set -euo pipefail

usage() {
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
}
images=""
workspace=""
shards=4
extra=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        -h | --help)
            usage
            exit 0
            ;;
        --shards)
            shards=${2:?--shards needs a number}
            shift 2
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
                echo "shard_bench.sh: unexpected argument '$1'" >&2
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
    echo "shard_bench.sh: tiepoint binary $tiepoint_bin not found (cargo build --release)" >&2
    exit 2
fi
if [[ ! -d $images ]]; then
    echo "shard_bench.sh: IMAGES $images is not a folder" >&2
    exit 2
fi
for tool in sqlite3 /usr/bin/time; do
    if ! command -v "$tool" > /dev/null; then
        echo "shard_bench.sh: $tool is missing (bash colmap_scripts/setup.sh installs it)" >&2
        exit 2
    fi
done
mkdir -p "$workspace"
if [[ -e $workspace/single.db ]]; then
    echo "shard_bench.sh: $workspace/single.db exists; give a new WORKSPACE" >&2
    exit 2
fi

rows=()
# Runs one command under /usr/bin/time; appends "name|wall|cpu|rss" to rows.
timed() {
    local name=$1
    shift
    local log=$workspace/$name.log
    # A run that skipped inputs exits 1; the bench treats only 2 as a failure.
    local rc=0
    /usr/bin/time -f '%e %U %S %M' -o "$workspace/$name.time" "$@" > "$log" 2>&1 || rc=$?
    if [[ $rc -ge 2 ]]; then
        echo "shard_bench.sh: $name failed (exit $rc); see $log" >&2
        tail -n 20 "$log" >&2
        exit 2
    fi
    local wall user sys rss
    read -r wall user sys rss < <(tail -n 1 "$workspace/$name.time")
    rows+=("$name|$wall|$(awk -v u="$user" -v s="$sys" 'BEGIN { printf "%.1f", u + s }')|$((rss / 1024))")
}

common=(--image_path "$images" "${extra[@]}")
timed single "$tiepoint_bin" match --database_path "$workspace/single.db" "${common[@]}"
for ((k = 0; k < shards; k++)); do
    timed "shard-$k" "$tiepoint_bin" match --database_path "$workspace/sharded.db" \
        --shard "$k/$shards" --shard_store "$workspace/shards" "${common[@]}"
done
timed merge "$tiepoint_bin" merge_shards --database_path "$workspace/sharded.db" \
    --shard_store "$workspace/shards" --require_complete "${common[@]}"

dump() {
    local table key
    for table in cameras:camera_id images:image_id keypoints:image_id descriptors:image_id \
        matches:pair_id two_view_geometries:pair_id; do
        key=${table#*:}
        table=${table%%:*}
        echo "== $table"
        # Quote mode writes blobs as hex, so keypoints and matches compare in full.
        sqlite3 -readonly -cmd ".mode quote" "$1" "SELECT * FROM $table ORDER BY $key"
    done
}
single_sum=$(dump "$workspace/single.db" | sha256sum | cut -d' ' -f1)
sharded_sum=$(dump "$workspace/sharded.db" | sha256sum | cut -d' ' -f1)
equal="no (differ: $single_sum vs $sharded_sum)"
[[ $single_sum == "$sharded_sum" ]] && equal="yes (sha256 of the table dumps $single_sum)"

{
    echo "| run | wall s | CPU s | peak RSS MiB |"
    echo "|---|---|---|---|"
    for r in "${rows[@]}"; do
        IFS='|' read -r name wall cpu rss <<< "$r"
        echo "| $name | $wall | $cpu | $rss |"
    done
    echo
    awk -F'|' -v n="$shards" '
        $1 == "single" { single = $3 }
        $1 ~ /^shard-/ { shards += $3 }
        $1 == "merge" { merge = $3 }
        END {
            printf "CPU time: single run %.1f s; %d shards %.1f s + merge %.1f s = %.1f s (%.2f x the single run)\n",
                single, n, shards, merge, shards + merge, (shards + merge) / single
        }' < <(printf '%s\n' "${rows[@]}")
    echo "databases equal row for row: $equal"
    echo "machine: $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg)"
} | tee "$workspace/shard_bench.md"
[[ $single_sum == "$sharded_sum" ]]
