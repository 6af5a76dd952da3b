#!/usr/bin/env bash
# `pip install ./python` as a user does it, in a fresh venv, offline (no index, the system's
# setuptools): then the installed module, not the source tree, is imported.
set -euo pipefail
src=$1
venv=$(mktemp -d "${TMPDIR:-/tmp}/magrig-venv.XXXXXX")
trap 'rm -rf "$venv"' EXIT
# Debian's Python (its setuptools and wheel packages); another python3 first on PATH (pyenv) may
# have neither.
py=/usr/bin/python3
[ -x "$py" ] || py=python3
"$py" -m venv --system-site-packages "$venv"
# From a copy: setuptools writes build/ and *.egg-info beside the sources it builds.
cp -r "$src/python" "$venv/src"
"$venv/bin/pip" install --quiet --no-index --no-build-isolation "$venv/src"
cd "$venv"
"$venv/bin/python" -c '
import magrig, sys
assert magrig.__file__.startswith(sys.prefix), magrig.__file__
print("installed", magrig.__version__, "at", magrig.__file__)
'
