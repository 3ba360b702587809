#!/usr/bin/env bash
# Rotation acceptance: each Sacre Coeur image against each of its 7 rotated copies
# (45..315 degrees), 70 pairs, matched by `tiepoint match --tracks none` and verified by
# tiepoint's own RANSAC. The copies are made under neutral names (img_NNN.jpg, numbered
# in a shuffled order) so that neither the matcher nor the pair order can reveal an
# angle; the pairs file lists `original copy` per line. Prints the verified inliers of
# every pair (read from two_view_geometries with sqlite3), their minimum and mean, the
# number of pairs under 100 inliers, and the wall and CPU time (and peak RSS, with
# /usr/bin/time) of the match run.
#
# Usage: colmap_scripts/rotation_bench.sh WORKSPACE [SACRE_COEUR]
#   WORKSPACE    output folder, created; refuses to run if WORKSPACE/rot.db exists
#   SACRE_COEUR  default ../shared/data/sacre_coeur beside the repository (needs
#                mapping/ and mapping_rot/ with NAME_rotN.jpg)
# Environment: TIEPOINT_BIN (default target/release/tiepoint), extra match options in
# TIEPOINT_MATCH_ARGS (e.g. "--rotation none" for the unprotected matcher).
# Exit code: 0 when every pair keeps at least 100 inliers, 1 otherwise, 2 on error.
set -euo pipefail

if [[ $# -lt 1 ]]; then
    echo "usage: $0 WORKSPACE [SACRE_COEUR]" >&2
    exit 2
fi
workspace=$1
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
data=${2:-$script_dir/../../shared/data/sacre_coeur}
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
if [[ ! -d $data/mapping || ! -d $data/mapping_rot ]]; then
    echo "error: $data needs mapping/ and mapping_rot/" >&2
    exit 2
fi
if ! command -v sqlite3 >/dev/null 2>&1; then
    echo "error: sqlite3 not found" >&2
    exit 2
fi
db=$workspace/rot.db
if [[ -e $db ]]; then
    echo "error: $db exists; choose another WORKSPACE" >&2
    exit 2
fi
images=$workspace/images
mkdir -p "$images"

# Every file gets a neutral name; the order of numbers is shuffled with a fixed seed
# so that reruns are identical.
mapfile -t originals < <(find "$data/mapping" -maxdepth 1 -name '*.jpg' -printf '%f\n' | sort)
all=()
for name in "${originals[@]}"; do
    all+=("mapping/$name")
    stem=${name%.jpg}
    for angle in 45 90 135 180 225 270 315; do
        rotated=mapping_rot/${stem}_rot${angle}.jpg
        if [[ ! -e $data/$rotated ]]; then
            echo "error: $data/$rotated is missing" >&2
            exit 2
        fi
        all+=("$rotated")
    done
done
mapfile -t shuffled < <(printf '%s\n' "${all[@]}" | shuf --random-source=<(yes tiepoint))
declare -A neutral
: >"$workspace/names.txt"
for index in "${!shuffled[@]}"; do
    source=${shuffled[$index]}
    target=$(printf 'img_%03d.jpg' "$index")
    cp "$data/$source" "$images/$target"
    neutral[$source]=$target
    # The key, outside the image folder: neutral name, source, angle.
    echo "$target $source" >>"$workspace/names.txt"
done
pairs=$workspace/pairs.txt
: >"$pairs"
: >"$workspace/pair_angles.txt"
for name in "${originals[@]}"; do
    stem=${name%.jpg}
    for angle in 45 90 135 180 225 270 315; do
        echo "${neutral[mapping/$name]} ${neutral[mapping_rot/${stem}_rot${angle}.jpg]}" >>"$pairs"
        echo "${neutral[mapping/$name]} ${neutral[mapping_rot/${stem}_rot${angle}.jpg]} $stem $angle" \
            >>"$workspace/pair_angles.txt"
    done
done

timer=()
if [[ -x /usr/bin/time ]]; then
    timer=(/usr/bin/time -v -o "$workspace/time.txt")
fi
start=$(date +%s.%N)
status=0
# shellcheck disable=SC2086
"${timer[@]}" "$tiepoint_bin" match --database_path "$db" --image_path "$images" \
    --pairs "$pairs" --tracks none ${TIEPOINT_MATCH_ARGS:-} 2>"$workspace/match.log" || status=$?
end=$(date +%s.%N)
tr '\r' '\n' <"$workspace/match.log" | grep -v '^match \[' || true
if [[ $status -ge 2 ]]; then
    echo "error: tiepoint match failed ($status)" >&2
    exit 2
fi
seconds=$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.1f", b - a }')
cpu=unknown
if [[ -s $workspace/time.txt ]]; then
    cpu=$(awk -F': ' '/User time|System time/ { s += $2 } END { printf "%.1f", s }' "$workspace/time.txt")
    rss=$(awk -F': ' '/Maximum resident/ { print $2 }' "$workspace/time.txt")
    echo "peak RSS ${rss} KiB"
fi

# Inliers per pair: two_view_geometries.rows, keyed by pair_id of the two image ids.
query="SELECT i1.name, i2.name, COALESCE(t.rows, 0)
  FROM images i1, images i2
  LEFT JOIN two_view_geometries t
    ON t.pair_id = 2147483647 * MIN(i1.image_id, i2.image_id) + MAX(i1.image_id, i2.image_id)
  WHERE i1.name = '%s' AND i2.name = '%s';"
result=$workspace/inliers.txt
: >"$result"
while read -r a b stem angle; do
    # shellcheck disable=SC2059
    row=$(sqlite3 -separator ' ' "$db" "$(printf "$query" "$a" "$b")")
    inliers=${row##* }
    echo "$stem rot$angle $a $b ${inliers:-0}" >>"$result"
done <"$workspace/pair_angles.txt"
echo "== inliers per pair (stem, angle, neutral names, inliers)"
cat "$result"
awk -v seconds="$seconds" -v cpu="$cpu" '
    { n++; s += $5; if (min == "" || $5 < min) { min = $5; which = $1 " " $2 }
      if ($5 < 100) low++; by[$2] += $5; cnt[$2]++ }
    END {
        for (a in by) printf "mean inliers at %s: %.0f\n", a, by[a] / cnt[a]
        printf "== %d pairs: minimum %d inliers (%s), mean %.0f, %d under 100; tiepoint match %s s wall, %s s CPU\n",
            n, min, which, s / n, low + 0, seconds, cpu
        exit (low > 0 || n != 70) ? 1 : 0
    }' "$result"
