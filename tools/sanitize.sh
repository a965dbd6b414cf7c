#!/usr/bin/env bash
# The GoogleTest suite under AddressSanitizer + UndefinedBehaviorSanitizer (gcc), in its own
# build directory (no Python module, add-on or benchmarks). Any sanitizer report fails the run.
#   bash tools/sanitize.sh            (SANITIZE_BUILD_DIR=build-asan, JOBS=nproc)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
build_dir=${SANITIZE_BUILD_DIR:-build-asan}
jobs=${JOBS:-$(nproc)}

# -O2 keeps the solver tests quick; no NDEBUG, so Eigen's index and size assertions are on too.
cmake -S . -B "$build_dir" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O2 -g -D_GLIBCXX_ASSERTIONS" \
  -DMOEBIUS_SANITIZE=ON -DMOEBIUS_BUILD_PYTHON=OFF -DMOEBIUS_BUILD_BENCH=OFF
cmake --build "$build_dir" -j"$jobs"

export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:strict_string_checks=1:check_initialization_order=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
# ctest already runs a test per core; BLAS threads on top only oversubscribe the machine.
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
ctest --test-dir "$build_dir" --output-on-failure -j"$jobs"
