#!/usr/bin/env bash
# Peak memory of exhaustive `tiepoint match` runs over a growing number of small
# generated images (256x192, --rotation none, --tracks none): the table of images,
# pairs, peak RSS (VmHWM of the child) and time printed by the reliability test
# `peak_memory_grows_with_images_not_with_all_features`, here over 12, 24, 48 and
# 100 images (4,950 pairs; minutes on 2 cores). The default test command runs it over
# 12 and 24 only.
#
# Measured (2 shared cores, CPU build): 12 images / 66 pairs 26.0 MiB, 24 / 276 28.9 MiB,
# 48 / 1,128 46.0 MiB, 100 / 4,950 110.8 MiB (307 s). Beyond ~24 images the growth is
# about 17 KiB per pair: features are on disk (at most 64 maps in memory), but every
# pair's sub-pixel matches are held until track connection, which needs them all.
#
# Usage: bash colmap_scripts/memory_scaling.sh [COUNTS]    (default 12,24,48,100)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
counts="${1:-12,24,48,100}"
TIEPOINT_MEMORY_IMAGES="$counts" cargo test --release --test reliability_match \
    peak_memory_grows_with_images_not_with_all_features -- --nocapture
