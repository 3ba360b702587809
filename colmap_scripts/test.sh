#!/usr/bin/env bash
# The test command: set-up without the release binary build, then every test of the
# CPU build, then the GPU path's tests (feature `gpu`) on whatever Vulkan adapter
# exists; on a machine without a GPU that is Mesa's software Vulkan, which set-up
# installs (mesa-vulkan-drivers). A GPU test that finds no adapter fails.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash colmap_scripts/setup.sh --no-build
cargo test --release
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
cargo test --release --features gpu --test gpu_matcher --test gpu_match_cli
