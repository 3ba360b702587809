#!/usr/bin/env bash
# tiepoint's bundle adjustment against `colmap bundle_adjuster` (COLMAP 3.8) on the
# same input models, one table per model with the ratios ours / COLMAP's (final mean
# reprojection error, wall time, camera-centre error).
#
# Usage: colmap_scripts/ba_compare.sh [MODEL_DIR ...]
#   Always runs the synthetic scene (60 images, ~10k points, 0.5 px noise, perturbed
#   start; BA_BENCH_AERIAL / BA_BENCH_GROUND / BA_BENCH_POINTS / BA_BENCH_SIGMA scale
#   it), then each MODEL_DIR (e.g. a mapper's sparse/0), perturbed by
#   BA_BENCH_PERTURB (default 0.005) times its camera spread.
# Needs colmap on PATH (or COLMAP=/path/to/colmap). Timings are of one run on this
# machine, both tools using all cores.
set -euo pipefail
cd "$(dirname "$0")/.."
export QT_QPA_PLATFORM=offscreen
command -v "${COLMAP:-colmap}" >/dev/null || { echo "colmap not found (apt-get install colmap)" >&2; exit 2; }
cargo bench --bench ba
for model in "$@"; do
  BA_BENCH_MODEL="$model" cargo bench --bench ba
done
