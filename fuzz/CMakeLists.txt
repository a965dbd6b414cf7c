# libFuzzer targets (MOEBIUS_FUZZ=ON, clang): each links the fuzzer's main and the sanitizers.
#   fuzz_obj         parseObj, then mesh validation of what it parsed
#   fuzz_pins        parsePins
#   fuzz_mesh_solve  bytes decoded into a small mesh and pins: validation and a short 2D/3D solve
# Seed corpora are in fuzz/corpus/<target>/; tools/fuzz.sh builds and runs them.
foreach(fuzz_target fuzz_obj fuzz_pins fuzz_mesh_solve)
  add_executable(${fuzz_target} ${fuzz_target}.cpp)
  target_link_libraries(${fuzz_target} PRIVATE moebius)
  target_compile_options(${fuzz_target} PRIVATE -Wall -Wextra)
  target_link_options(${fuzz_target} PRIVATE -fsanitize=fuzzer)
endforeach()
