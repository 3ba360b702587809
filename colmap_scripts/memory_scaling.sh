#!/usr/bin/env bash
# Peak memory of exhaustive `tiepoint match` runs over a growing number of small
# generated images (256x192, --rotation none, --tracks none): the table of images,
# pairs, peak RSS (VmHWM of the child) and time printed by the reliability test
# `peak_memory_grows_with_images_not_with_all_features`, here over 12, 24, 48 and
# 100 images (4,950 pairs; minutes on 2 cores). The default test command runs it over
# 12 and 24 only.
#
# Peak memory grows with the pairs (their sub-pixel matches wait for track
# connection), not with all features: see docs/decisions/003-match-memory-scaling.md.
#
# Usage: bash colmap_scripts/memory_scaling.sh [COUNTS]    (default 12,24,48,100)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
counts="${1:-12,24,48,100}"
TIEPOINT_MEMORY_IMAGES="$counts" cargo test --release --test reliability_match \
    peak_memory_grows_with_images_not_with_all_features -- --nocapture
