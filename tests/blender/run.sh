#!/usr/bin/env bash
# Headless add-on tests, called by tools/test.sh after the build:
#   MOEBIUS_BUILD_DIR=<abs build dir> tests/blender/run.sh
# 1. Blender 3.4 (Debian's `blender`): the legacy add-on zip, tests/blender/run_blender.py.
# 2. PyPI's bpy for each version in $MOEBIUS_BPY_VERSIONS (default "4.5 5.0"): the extension
#    zip, pytest. python3 is used when it imports bpy itself; otherwise a venv made from python3
#    per version under ${MOEBIUS_BPY_VENVS:-~/.cache/moebius-bpy}/<version> (bpy pins numpy,
#    which must not change the project's own Python).
# Installs what is missing: blender and python3-numpy with apt-get (as root), bpy and pytest
# with pip (about 30 s and 400 MB a version). Blender's user folders go to a scratch folder.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
MOEBIUS_BUILD_DIR=$(cd "${MOEBIUS_BUILD_DIR:-$repo/build}" && pwd)
export MOEBIUS_BUILD_DIR
if [ ! -f "$MOEBIUS_BUILD_DIR/dist/moebius_deform.zip" ]; then
  echo "run.sh: $MOEBIUS_BUILD_DIR/dist/moebius_deform.zip is missing: build first" >&2
  exit 1
fi

missing=()
command -v blender >/dev/null 2>&1 || missing+=(blender)
dpkg -s python3-numpy >/dev/null 2>&1 || missing+=(python3-numpy)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "run.sh: install these Debian packages first: ${missing[*]}" >&2
    exit 1
  fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi

scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
export TMPDIR="$scratch"  # the tests' temporary files go with it
status=0

echo "== $(blender --version 2>/dev/null | head -n 1): legacy add-on"
BLENDER_USER_SCRIPTS="$scratch/blender/scripts" BLENDER_USER_CONFIG="$scratch/blender/config" \
  blender -b --factory-startup --python-exit-code 1 -P "$here/run_blender.py" || status=1

for version in ${MOEBIUS_BPY_VERSIONS:-4.5 5.0}; do
  python=python3
  if ! python3 -c "import bpy, pytest, sys; sys.exit(not bpy.app.version_string.startswith('$version'))" \
      >/dev/null 2>&1; then
    venv="${MOEBIUS_BPY_VENVS:-$HOME/.cache/moebius-bpy}/$version"
    python="$venv/bin/python"
    if ! "$python" -c "import bpy, pytest" >/dev/null 2>&1; then
      echo "== installing bpy $version into $venv"
      rm -rf "$venv"
      python3 -m venv "$venv"
      "$python" -m pip install -q --disable-pip-version-check "bpy==$version.*" pytest
    fi
  fi
  echo "== bpy $version: extension"
  BLENDER_USER_RESOURCES="$scratch/bpy-$version" "$python" -m pytest "$here" -q -p no:cacheprovider \
    || status=1
done
exit $status
