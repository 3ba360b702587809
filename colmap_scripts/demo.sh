#!/usr/bin/env bash
# The embedded-default main job: `tiepoint demo` renders the seeded aerial-ground
# scene (oblique aerial and street-level images with exact ground truth, no data to
# download), reconstructs it with COLMAP SIFT and with tiepoint (the README's
# pipeline: match, colmap mapper, refine), evaluates both against the ground truth
# and writes WORKSPACE/report.md with matches.png and cameras_top.png. The comparison
# table is printed at the end.
#
# Usage: bash colmap_scripts/demo.sh WORKSPACE [--seed N] [--overwrite] [-- MATCH ARGS]
# A non-empty WORKSPACE is refused unless --overwrite (which replaces only what an
# earlier demo wrote). Arguments after -- go to `tiepoint match`. Needs the release
# binary, colmap and the XFeat weights (bash colmap_scripts/setup.sh installs them).
set -euo pipefail

workspace=""
extra=()
match_extra=()
while [ $# -gt 0 ]; do
    case "$1" in
        --seed) extra+=(--seed "$2"); shift 2 ;;
        --overwrite) extra+=(--overwrite); shift ;;
        --) shift; match_extra=("$@"); break ;;
        -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
        -*) echo "demo.sh: unknown option $1" >&2; exit 2 ;;
        *) workspace="$1"; shift ;;
    esac
done
if [ -z "$workspace" ]; then
    echo "usage: bash colmap_scripts/demo.sh WORKSPACE [--seed N] [--overwrite]" >&2
    exit 2
fi

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
tiepoint="${TIEPOINT_BIN:-$repo/target/release/tiepoint}"
if [ ! -x "$tiepoint" ]; then
    echo "demo.sh: $tiepoint not found; run bash colmap_scripts/setup.sh first" >&2
    exit 2
fi
command -v colmap >/dev/null || { echo "demo.sh: colmap not found; run bash colmap_scripts/setup.sh first" >&2; exit 2; }
export QT_QPA_PLATFORM=offscreen

if [ ${#match_extra[@]} -gt 0 ]; then
    extra+=(-- "${match_extra[@]}")
fi
exec "$tiepoint" demo --workspace_path "$workspace" "${extra[@]}"
