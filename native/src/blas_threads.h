// How many threads OpenBLAS gets while CHOLMOD runs (sparse_cholesky.cpp), exposed for tests.
#pragma once

namespace moebius::detail {

/// The BLAS threads for one CHOLMOD call: `configured` (the host's OpenBLAS setting) when a
/// core is idle for each of them, else 1. `runnable` is the machine's runnable threads now
/// (/proc/loadavg), which count the caller and, while they spin, the BLAS threads of the last
/// call, which ran with `lastThreads` (0: none yet).
int blasThreadsForLoad(int configured, int runnable, int lastThreads, int cores);

/// The threads the last CHOLMOD factorisation or solve gave OpenBLAS; 0 before the first, or
/// when the process's BLAS is not OpenBLAS (its setting is then left alone).
int lastBlasThreads();

}  // namespace moebius::detail
