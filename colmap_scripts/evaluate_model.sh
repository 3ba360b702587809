#!/usr/bin/env bash
# `tiepoint eval model --format json` of a model against a ground truth, into a file:
# MODELS is a model folder (cameras.bin or cameras.txt) or a mapper's output folder, of
# which the largest model is taken (colmap_scripts/largest_model.sh). OUT is left
# empty when there is no model or it cannot be evaluated, so that a table can say "no
# model" instead of failing.
#
# Usage: colmap_scripts/evaluate_model.sh MODELS GT OUT
# Environment:
#   TIEPOINT_BIN   tiepoint binary (default target/release/tiepoint beside this script)
# Exit codes: 0 done (OUT written, maybe empty); 2 usage.
set -euo pipefail

script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
tiepoint_bin=${TIEPOINT_BIN:-$script_dir/../target/release/tiepoint}
if (($# != 3)); then
    echo "usage: colmap_scripts/evaluate_model.sh MODELS GT OUT" >&2
    exit 2
fi
models=$1 gt=$2 out=$3
: >"$out"
if [[ -f $models/cameras.bin || -f $models/cameras.txt ]]; then
    model=$models
elif ! model=$(TIEPOINT_BIN=$tiepoint_bin bash "$script_dir/largest_model.sh" "$models" 2>/dev/null); then
    exit 0
fi
# Exit 1 names model images without ground truth: the numbers are still right.
"$tiepoint_bin" eval model --input_path "$model" --gt_path "$gt" --format json \
    >"$out" 2>/dev/null || [[ $? -eq 1 ]] || : >"$out"
