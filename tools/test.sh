#!/usr/bin/env bash
# The project's test command: installs what it needs, builds from scratch, runs every suite,
# then the GoogleTest suite under ASan + UBSan (tools/sanitize.sh, build-asan) and each libFuzzer
# target for FUZZ_SECONDS (tools/fuzz.sh, build-fuzz).
#   bash tools/test.sh            (BUILD_DIR=build; SANITIZE=0 or FUZZ_SECONDS=0 skip those steps)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
build_dir=${BUILD_DIR:-build}

bash tools/install_deps.sh

rm -rf "$build_dir"
cmake -S . -B "$build_dir" -DCMAKE_BUILD_TYPE=Release
cmake --build "$build_dir" -j"$(nproc)"

echo "== GoogleTest (native library)"
ctest --test-dir "$build_dir" --output-on-failure -j"$(nproc)"

echo "== pytest (Python API and CLI)"
MOEBIUS_BUILD_DIR="$root/$build_dir" python3 -m pytest tests/python -q

if [ -x tests/blender/run.sh ]; then
  echo "== Blender add-on (headless)"
  MOEBIUS_BUILD_DIR="$root/$build_dir" tests/blender/run.sh
fi

if [ "${SANITIZE:-1}" != 0 ]; then
  echo "== GoogleTest under AddressSanitizer + UBSan (tools/sanitize.sh)"
  bash tools/sanitize.sh
fi

if [ "${FUZZ_SECONDS:-60}" != 0 ]; then
  echo "== libFuzzer targets, ${FUZZ_SECONDS:-60} s each (tools/fuzz.sh)"
  bash tools/fuzz.sh
fi
