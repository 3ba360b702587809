#!/usr/bin/env bash
# The model with the most registered images among a mapper's output folders: prints
# its path (SPARSE/N) on stdout, and each model's count on stderr. `colmap mapper`
# numbers its models 0, 1, ... by the order it built them, not by size, so sparse/0
# need not be the largest. Ties go to the lowest index N (compared as numbers).
#
# Usage: colmap_scripts/largest_model.sh SPARSE
#   SPARSE  the mapper's --output_path: sub-folders 0, 1, ... each a COLMAP model
#           (BIN or TXT). Sub-folders whose name is not a number are ignored.
# Environment:
#   TIEPOINT_BIN   tiepoint binary (default target/release/tiepoint beside this script);
#                  `tiepoint model_stats` counts the registered images
# Exit codes: 0 done (the path printed); 2 failed (usage, SPARSE missing, a model that
# cannot be read); 3 SPARSE holds no model.
set -euo pipefail

usage() {
    awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
}
if [[ $# -eq 1 && ($1 == -h || $1 == --help) ]]; then
    usage
    exit 0
fi
if [[ $# -ne 1 ]]; then
    echo "usage: colmap_scripts/largest_model.sh SPARSE (--help)" >&2
    exit 2
fi
sparse=${1%/}
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
if [[ ! -d $sparse ]]; then
    echo "largest_model.sh: $sparse is not a folder" >&2
    exit 2
fi
if [[ ! -x $tiepoint_bin ]]; then
    echo "largest_model.sh: tiepoint binary $tiepoint_bin not found (cargo build --release, or set TIEPOINT_BIN)" >&2
    exit 2
fi

best=""
best_count=-1
# Numeric order, so that a tie keeps the lowest index (10 after 9).
while read -r index; do
    model=$sparse/$index
    if ! stats=$("$tiepoint_bin" model_stats --input_path "$model" 2>&1); then
        echo "largest_model.sh: cannot read the model $model:" >&2
        echo "$stats" >&2
        exit 2
    fi
    count=$(awk -F': *' '/^Registered images:/ { print $2; exit }' <<<"$stats")
    if [[ ! $count =~ ^[0-9]+$ ]]; then
        echo "largest_model.sh: no registered-image count for $model in tiepoint model_stats' output" >&2
        exit 2
    fi
    echo "model $index: $count registered images" >&2
    if ((count > best_count)); then
        best=$model
        best_count=$count
    fi
done < <(find "$sparse" -mindepth 1 -maxdepth 1 -type d -regex '.*/[0-9]+' -printf '%f\n' | sort -n)

if [[ -z $best ]]; then
    echo "largest_model.sh: $sparse holds no model" >&2
    exit 3
fi
echo "largest model: $best ($best_count registered images)" >&2
echo "$best"
