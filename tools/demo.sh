#!/usr/bin/env bash
# The demo: builds, deforms a generated planar strip in exact metric-conformal mode with the
# CLI, writes demo/plate_mc.obj and prints the conformal measures of the result.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
build_dir=${BUILD_DIR:-build}
bash tools/install_deps.sh
cmake -S . -B "$build_dir" -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$build_dir" -j"$(nproc)" --target moebius_cli _native
PYTHONPATH="$root/$build_dir/python" python3 tools/demo.py demo
"$build_dir/bin/moebius" deform demo/plate.obj demo/plate_pins.csv -o demo/plate_mc.obj \
  --mode mc --report demo/plate_mc.json
"$build_dir/bin/moebius" measure demo/plate.obj demo/plate_mc.obj
