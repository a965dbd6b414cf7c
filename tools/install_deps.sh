#!/usr/bin/env bash
# Installs the build and test dependencies from Debian and PyPI (idempotent, quick when present).
set -euo pipefail
# clang and its runtime libraries (libFuzzer) are for tools/fuzz.sh.
debian_packages=(build-essential libeigen3-dev libgtest-dev libsuitesparse-dev libopenblas0-pthread
  clang libclang-rt-14-dev)
missing=()
for package in "${debian_packages[@]}"; do
  dpkg -s "$package" >/dev/null 2>&1 || missing+=("$package")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "install these Debian packages first: ${missing[*]}" >&2
    exit 1
  fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi
python3 -m pip install -q --disable-pip-version-check numpy pybind11 pytest cmake
