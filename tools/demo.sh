#!/usr/bin/env bash
# The demo: builds, deforms a generated planar strip in exact metric-conformal mode with the
# CLI, writes demo/plate_mc.obj and prints the conformal measures of the result; then, in
# headless Blender, deforms and interpolates the sample scene blend_samples/poses.blend with the
# add-on's batch.py, saves $BUILD_DIR/demo/poses_demo.blend and renders the rest shape beside the
# results into $BUILD_DIR/demo/poses_demo.png (tools/render_demo.py, Cycles on the CPU).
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

# Headless Blender: Debian's blender and python3-numpy (as tests/blender/run.sh installs them).
missing=()
command -v blender >/dev/null 2>&1 || missing+=(blender)
dpkg -s python3-numpy >/dev/null 2>&1 || missing+=(python3-numpy)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "demo.sh: install these Debian packages first: ${missing[*]}" >&2
    exit 1
  fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi
out="$root/$build_dir/demo"
mkdir -p "$out"
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
export MOEBIUS_BUILD_DIR="$root/$build_dir"
export BLENDER_USER_SCRIPTS="$scratch/scripts" BLENDER_USER_CONFIG="$scratch/config"
run_blender() {  # run_blender SCENE.blend SCRIPT ARGS...: quiet unless it fails
  local scene=$1 script=$2
  shift 2
  if ! blender -b --factory-startup "$scene" --python-exit-code 1 -P "$script" -- "$@" \
      >"$scratch/log" 2>&1; then
    cat "$scratch/log" >&2
    exit 1
  fi
  grep -E '^(Info: Made|batch.py:|render_demo.py:)' "$scratch/log" || true
}
echo "== $(blender --version 2>/dev/null | head -n 1): blend_samples/poses.blend"
batch=addon/moebius_deform/batch.py
run_blender blend_samples/poses.blend "$batch" deform --object Strip --pins LeftEnd,RightEnd \
  --key Lift --mode mc --save "$scratch/deformed.blend"
run_blender "$scratch/deformed.blend" "$batch" interpolate --object Strip --from PoseA \
  --to PoseB --steps 4 --save "$out/poses_demo.blend"
run_blender "$out/poses_demo.blend" tools/render_demo.py --object Strip --key Basis --key Lift \
  --key "PoseA>PoseB 001" --key "PoseA>PoseB 003" --out "$out/poses_demo.png" --samples 12
echo "demo: wrote $out/poses_demo.blend (Strip: target Lift deformed, in-betweens PoseA>PoseB)"
echo "demo: wrote $out/poses_demo.png (left to right: Basis | Lift | PoseA>PoseB 001 | 003)"
