// How many threads OpenBLAS gets while CHOLMOD runs (sparse_cholesky.cpp), exposed for tests.
#pragma once

#include <cstddef>

namespace moebius::detail {

/// Supernodal factors from this many values on (256 MiB) keep the host's OpenBLAS threads:
/// beast's CV factor (155M values) factorised 20 % faster on two threads than on one, while
/// spot's and cheburashka's (5M and 12M) and planar discs of 4.4k and 20k faces gained nothing
/// (bench/RESULTS.md).
inline constexpr size_t kThreadedBlasEntries = size_t{1} << 25;

/// The BLAS threads for one CHOLMOD call on a factor of `factorEntries` values, given the
/// host's OpenBLAS setting `configured`: all of them for large factors, else one.
int blasThreadsFor(int configured, size_t factorEntries);

/// The threads the last CHOLMOD factorisation or solve gave OpenBLAS; 0 before the first, or
/// when the process's BLAS is not OpenBLAS (its setting is then left alone).
int lastBlasThreads();

}  // namespace moebius::detail
