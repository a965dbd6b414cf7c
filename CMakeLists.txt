cmake_minimum_required(VERSION 3.18)
project(moebius_deform VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

option(MOEBIUS_BUILD_TESTS "Build the GoogleTest suite" ON)
option(MOEBIUS_BUILD_PYTHON "Build the pybind11 Python module" ON)
option(MOEBIUS_BUILD_BENCH "Build the benchmarks in bench/" ON)
option(MOEBIUS_USE_OPENMP "Use OpenMP when it is found" ON)
option(MOEBIUS_SANITIZE "Build with AddressSanitizer and UBSan (tools/sanitize.sh)" OFF)
option(MOEBIUS_FUZZ "Build the libFuzzer targets in fuzz/ (clang only; tools/fuzz.sh)" OFF)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
if(MOEBIUS_USE_OPENMP)
  find_package(OpenMP)
endif()

# CHOLMOD (Debian's libsuitesparse-dev) is the fast sparse Cholesky; Eigen's is the fallback.
option(MOEBIUS_USE_CHOLMOD "Use CHOLMOD when it is found" ON)
if(MOEBIUS_USE_CHOLMOD)
  find_path(CHOLMOD_INCLUDE_DIR cholmod.h PATH_SUFFIXES suitesparse)
  find_library(CHOLMOD_LIBRARY cholmod)
  find_library(SUITESPARSECONFIG_LIBRARY suitesparseconfig)
endif()

if(MOEBIUS_SANITIZE OR MOEBIUS_FUZZ)
  # Every report is fatal, so no run passes over undefined behaviour.
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer
    -fno-sanitize-recover=all)
  add_link_options(-fsanitize=address,undefined)
endif()
if(MOEBIUS_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "MOEBIUS_FUZZ needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++")
  endif()
  # Coverage instrumentation for everything; the fuzzer's main is linked into fuzz/ targets only.
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()

file(GLOB MOEBIUS_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/native/src/*.cpp)
add_library(moebius STATIC ${MOEBIUS_SOURCES})
target_include_directories(moebius PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/native/include)
target_link_libraries(moebius PUBLIC Eigen3::Eigen ${CMAKE_DL_LIBS})
if(OpenMP_CXX_FOUND)
  target_link_libraries(moebius PUBLIC OpenMP::OpenMP_CXX)
endif()
if(MOEBIUS_USE_CHOLMOD AND CHOLMOD_INCLUDE_DIR AND CHOLMOD_LIBRARY)
  message(STATUS "moebius: CHOLMOD found (${CHOLMOD_LIBRARY})")
  target_include_directories(moebius PRIVATE ${CHOLMOD_INCLUDE_DIR})
  target_link_libraries(moebius PUBLIC ${CHOLMOD_LIBRARY})
  if(SUITESPARSECONFIG_LIBRARY)
    target_link_libraries(moebius PUBLIC ${SUITESPARSECONFIG_LIBRARY})
  endif()
  target_compile_definitions(moebius PRIVATE MOEBIUS_HAVE_CHOLMOD=1)
else()
  message(STATUS "moebius: CHOLMOD not found, using Eigen's simplicial LDLT")
endif()
target_compile_options(moebius PRIVATE -Wall -Wextra)

add_executable(moebius_cli native/cli/main.cpp)
set_target_properties(moebius_cli PROPERTIES OUTPUT_NAME moebius)
target_link_libraries(moebius_cli PRIVATE moebius)

if(MOEBIUS_BUILD_PYTHON)
  find_package(Python 3.8 COMPONENTS Interpreter Development.Module REQUIRED)
  if(NOT pybind11_DIR)
    # pybind11 from PyPI ships its CMake config inside the Python package.
    execute_process(COMMAND ${Python_EXECUTABLE} -m pybind11 --cmakedir
      OUTPUT_VARIABLE pybind11_DIR OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
  endif()
  find_package(pybind11 CONFIG REQUIRED)
  pybind11_add_module(_native MODULE native/python/bindings.cpp)
  target_link_libraries(_native PRIVATE moebius)
  # The package is assembled in the build tree so tests and Blender import one place.
  set(MOEBIUS_PY_PACKAGE_DIR ${CMAKE_BINARY_DIR}/python/moebius)
  set_target_properties(_native PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${MOEBIUS_PY_PACKAGE_DIR})
  file(GLOB MOEBIUS_PY_FILES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/native/python/moebius/*.py)
  add_custom_target(moebius_python_package ALL
    COMMAND ${CMAKE_COMMAND} -E make_directory ${MOEBIUS_PY_PACKAGE_DIR}
    COMMAND ${CMAKE_COMMAND} -E copy_if_different ${MOEBIUS_PY_FILES} ${MOEBIUS_PY_PACKAGE_DIR}
    DEPENDS ${MOEBIUS_PY_FILES}
    COMMENT "Assembling the moebius Python package")
  add_dependencies(_native moebius_python_package)
endif()

if(MOEBIUS_BUILD_TESTS)
  find_package(GTest REQUIRED)
  enable_testing()
  file(GLOB MOEBIUS_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/native/*.cpp)
  add_executable(moebius_tests ${MOEBIUS_TEST_SOURCES})
  target_link_libraries(moebius_tests PRIVATE moebius GTest::gtest GTest::gtest_main)
  target_compile_definitions(moebius_tests PRIVATE
    MOEBIUS_SHARED_DIR="${CMAKE_CURRENT_SOURCE_DIR}/../shared")
  include(GoogleTest)
  gtest_discover_tests(moebius_tests DISCOVERY_TIMEOUT 60)
  if(NOT MOEBIUS_FUZZ)
    # The fuzz targets without libFuzzer replay their seed corpora (fuzz/corpus/<target>/).
    foreach(fuzz_target fuzz_obj fuzz_pins fuzz_mesh_solve)
      add_executable(${fuzz_target}_replay fuzz/${fuzz_target}.cpp fuzz/replay_main.cpp)
      target_link_libraries(${fuzz_target}_replay PRIVATE moebius)
      add_test(NAME fuzz_corpus.${fuzz_target} COMMAND ${fuzz_target}_replay
        ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/${fuzz_target})
    endforeach()
  endif()
endif()

if(MOEBIUS_BUILD_BENCH)
  file(GLOB MOEBIUS_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench/*.cpp)
  foreach(bench_source ${MOEBIUS_BENCH_SOURCES})
    get_filename_component(bench_name ${bench_source} NAME_WE)
    add_executable(${bench_name} ${bench_source})
    target_link_libraries(${bench_name} PRIVATE moebius)
  endforeach()
endif()
if(MOEBIUS_FUZZ)
  add_subdirectory(fuzz)
endif()
add_subdirectory(addon)
