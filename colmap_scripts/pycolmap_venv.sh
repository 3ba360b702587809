#!/usr/bin/env bash
# Makes, once, the Python virtual environment with pycolmap 4.2.1 (PyPI: the bindings
# of COLMAP 4.x, with its incremental and global mappers) and prints its python.
# The folder is $TIEPOINT_CACHE/venv-pycolmap-4.2.1 (default ~/.cache/tiepoint), the
# one the tests use. It is built beside its place and renamed, so a failed install
# never leaves a half environment there.
#
# Usage: bash colmap_scripts/pycolmap_venv.sh
#   prints the path of the environment's python on stdout (progress on stderr).
# Options: -h, --help   this text.
# Needs: /usr/bin/python3 with venv (Debian's python3-venv), or python3 on PATH;
# PyPI, the first time only.
# Exit codes: 0 done; 2 no python with venv, or the install failed.
set -euo pipefail

version=4.2.1
case "${1:-}" in
    -h | --help)
        awk 'NR > 1 && !/^#/ { exit } NR > 1' "$0" | sed 's/^# \{0,1\}//'
        exit 0
        ;;
    "") ;;
    *)
        echo "pycolmap_venv.sh: unknown argument $1" >&2
        exit 2
        ;;
esac

cache="${TIEPOINT_CACHE:-$HOME/.cache/tiepoint}"
venv="$cache/venv-pycolmap-$version"
python="$venv/bin/python"
works() {
    "$1" -c "import pycolmap; assert pycolmap.__version__ == '$version'" >/dev/null 2>&1
}
# One maker at a time: concurrent callers (tests run in parallel) would otherwise each
# build a venv and replace the one another caller is already using. A waiter then
# finds the finished environment.
mkdir -p "$cache"
exec 9> "$cache/.venv-pycolmap-$version.lock"
flock 9
if [[ -x $python ]] && works "$python"; then
    echo "$python"
    exit 0
fi
base=""
for candidate in /usr/bin/python3 python3; do
    if "$candidate" -c "import venv, ensurepip" >/dev/null 2>&1; then
        base=$candidate
        break
    fi
done
if [[ -z $base ]]; then
    echo "pycolmap_venv.sh: no python3 with venv (apt-get install -y python3-venv)" >&2
    exit 2
fi
tmp=$(mktemp -d "$cache/.venv-pycolmap-XXXXXX")
trap 'rm -rf "$tmp"' EXIT
echo "pycolmap_venv.sh: installing pycolmap==$version into $venv" >&2
if ! "$base" -m venv "$tmp" >&2; then
    echo "pycolmap_venv.sh: $base -m venv failed" >&2
    exit 2
fi
if ! "$tmp/bin/python" -m pip install --quiet --disable-pip-version-check "pycolmap==$version" >&2; then
    echo "pycolmap_venv.sh: pip install pycolmap==$version failed (is PyPI reachable?)" >&2
    exit 2
fi
rm -rf "$venv"
mv "$tmp" "$venv"
trap - EXIT
# Only bin/python is used after the move: it finds the environment through
# pyvenv.cfg beside it (the pip scripts' shebangs name the old folder).
if ! works "$python"; then
    echo "pycolmap_venv.sh: pycolmap does not import from $venv" >&2
    exit 2
fi
echo "$python"
