#!/usr/bin/env bash
# Builds the libFuzzer targets (clang, ASan + UBSan, fuzz/) in their own build directory and runs
# each from its seed corpus fuzz/corpus/<target>/ for a bounded time. A crash, an uncaught
# exception, a sanitizer report, a leak or an input slower than the timeout fails the run; the
# input is saved under <build>/artifacts/. New corpus entries go to <build>/corpus/<target>/.
#   bash tools/fuzz.sh [TARGET...]    (FUZZ_SECONDS=60 a target, FUZZ_BUILD_DIR=build-fuzz, JOBS)
# Reproduce a saved input: <build>/bin/<target> <build>/artifacts/<target>-crash-...
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
build_dir=${FUZZ_BUILD_DIR:-build-fuzz}
seconds=${FUZZ_SECONDS:-60}
jobs=${JOBS:-$(nproc)}
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(fuzz_obj fuzz_pins fuzz_mesh_solve)

# OpenMP is off: it only pays on huge meshes, and its thread pool costs every run time.
cmake -S . -B "$build_dir" -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DMOEBIUS_FUZZ=ON -DMOEBIUS_USE_OPENMP=OFF -DMOEBIUS_BUILD_TESTS=OFF \
  -DMOEBIUS_BUILD_PYTHON=OFF -DMOEBIUS_BUILD_BENCH=OFF
cmake --build "$build_dir" -j"$jobs" --target "${targets[@]}"

max_len() {
  case "$1" in
    fuzz_obj) echo 4096 ;;
    fuzz_pins) echo 1024 ;;
    *) echo 512 ;;
  esac
}

export OPENBLAS_NUM_THREADS=1
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
mkdir -p "$build_dir/artifacts"
summary=()
failed=0
for target in "${targets[@]}"; do
  echo "== fuzz $target (${seconds} s)"
  mkdir -p "$build_dir/corpus/$target"
  log="$build_dir/artifacts/$target.log"
  status=0
  "$build_dir/bin/$target" -max_total_time="$seconds" -max_len="$(max_len "$target")" \
    -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
    -artifact_prefix="$build_dir/artifacts/$target-" \
    "$build_dir/corpus/$target" "fuzz/corpus/$target" >"$log" 2>&1 || status=$?
  grep -E "^(INFO: Seed|#[0-9]+ +(INITED|DONE))|^Done |stat::(number_of_executed_units|average_exec_per_sec)|^SUMMARY|ERROR|==ERROR|fuzz property" "$log" || true
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  if [ "$status" -ne 0 ]; then
    failed=$((failed + 1))
    tail -n 60 "$log"
    summary+=("$target: FAILED (exit $status, log $log)")
  else
    summary+=("$target: ${runs:-?} runs, ${rate:-?} exec/s, work corpus $(ls "$build_dir/corpus/$target" | wc -l) inputs")
  fi
done
echo "== fuzz summary"
printf '%s\n' "${summary[@]}"
echo "fuzz: $((${#targets[@]} - failed)) passed, $failed failed"
[ "$failed" -eq 0 ]
