// The sparse Cholesky back ends, above all the complex-structured one: it must solve exactly
// what the real back ends solve, factorising the half-size complex matrix only when the real
// matrix is the real form of a complex Hermitian one.
#include <dlfcn.h>
#include <gtest/gtest.h>
#include <sys/resource.h>
#include <unistd.h>

#include <Eigen/Dense>
#include <atomic>
#include <cstdio>
#include <cstring>
#include <new>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "../../native/src/blas_threads.h"
#include "moebius/solver.h"
#ifdef _OPENMP
#include <omp.h>
#endif

namespace moebius {
namespace {

using ComplexSparse = Eigen::SparseMatrix<Complex, Eigen::ColMajor, int>;

// A sparse Hermitian positive definite n x n matrix: a ring with random complex couplings and
// chords, made diagonally dominant.
ComplexSparse hermitianMatrix(Index n, unsigned seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  std::vector<Eigen::Triplet<Complex, int>> entries;
  Eigen::VectorXd rowSum = Eigen::VectorXd::Zero(n);
  auto couple = [&](Index i, Index j) {
    if (i == j) return;
    const Complex a(uniform(random), uniform(random));
    entries.emplace_back(static_cast<int>(i), static_cast<int>(j), a);
    entries.emplace_back(static_cast<int>(j), static_cast<int>(i), std::conj(a));
    rowSum[i] += std::abs(a);
    rowSum[j] += std::abs(a);
  };
  for (Index i = 0; i < n; ++i) {
    couple(i, (i + 1) % n);
    couple(i, (i * 7 + 3) % n);
  }
  for (Index i = 0; i < n; ++i) {
    entries.emplace_back(static_cast<int>(i), static_cast<int>(i),
                         Complex(rowSum[i] + 0.5 + 0.5 * uniform(random), 0.0));
  }
  ComplexSparse a(n, n);
  a.setFromTriplets(entries.begin(), entries.end());
  return a;
}

// Lower triangle of the real form: entry a becomes the block [Re a, -Im a; Im a, Re a].
SparseMatrix realFormLower(const ComplexSparse& a) {
  std::vector<Eigen::Triplet<double, int>> entries;
  for (int col = 0; col < a.outerSize(); ++col) {
    for (ComplexSparse::InnerIterator it(a, col); it; ++it) {
      const int I = it.row(), J = col;
      const double re = it.value().real(), im = it.value().imag();
      const int rows[2] = {2 * I, 2 * I + 1}, cols[2] = {2 * J, 2 * J + 1};
      const double block[2][2] = {{re, -im}, {im, re}};
      for (int r = 0; r < 2; ++r) {
        for (int c = 0; c < 2; ++c) {
          if (rows[r] >= cols[c]) entries.emplace_back(rows[r], cols[c], block[r][c]);
        }
      }
    }
  }
  SparseMatrix lower(2 * a.rows(), 2 * a.cols());
  lower.setFromTriplets(entries.begin(), entries.end());
  return lower;
}

Vector randomVector(Index n, unsigned seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  Vector v(n);
  for (Index i = 0; i < n; ++i) v[i] = uniform(random);
  return v;
}

// The full symmetric matrix times x, from its lower triangle.
Vector multiplyLower(const SparseMatrix& lower, const Vector& x) {
  return lower.selfadjointView<Eigen::Lower>() * x;
}

bool isComplexMode(const SparseCholesky& factor) {
  return std::string(factor.name()).find("complex") != std::string::npos;
}

TEST(SparseCholeskyTest, ComplexStructuredSolvesTheRealFormOfAHermitianMatrix) {
  // CHOLMOD's complex supernodal factorisation, and Eigen's complex LDL^T (builds without it).
  for (bool cholmod : {true, false}) {
    for (Index n : {1, 2, 7, 60, 400}) {
      const SparseMatrix lower = realFormLower(hermitianMatrix(n, 11 + static_cast<unsigned>(n)));
      const Vector rhs = randomVector(2 * n, 5);
      auto complex = makeComplexStructuredCholesky(cholmod);
      complex->analyzePattern(lower);
      ASSERT_TRUE(complex->factorize(lower)) << n;
      EXPECT_TRUE(isComplexMode(*complex)) << n;
      const Vector x = complex->solve(rhs);
      EXPECT_LT((multiplyLower(lower, x) - rhs).lpNorm<Eigen::Infinity>(), 1e-12) << n;
      auto real = makeEigenCholesky();
      real->analyzePattern(lower);
      ASSERT_TRUE(real->factorize(lower));
      EXPECT_LT((x - real->solve(rhs)).lpNorm<Eigen::Infinity>(), 1e-12) << n;
    }
  }
}

TEST(SparseCholeskyTest, AMatrixWithoutTheStructureIsFactorisedAsItIs) {
  const ComplexSparse a = hermitianMatrix(50, 3);
  const Vector rhs = randomVector(100, 8);
  // One diagonal real entry changed: still symmetric positive definite, no longer a real form.
  SparseMatrix broken = realFormLower(a);
  broken.coeffRef(41, 41) += 0.25;
  // An odd size cannot be one either.
  const SparseMatrix odd = broken.topLeftCorner(99, 99);
  for (const SparseMatrix& lower : {broken, odd}) {
    auto factor = makeComplexStructuredCholesky();
    factor->analyzePattern(lower);
    ASSERT_TRUE(factor->factorize(lower));
    EXPECT_FALSE(isComplexMode(*factor));
    const Vector b = rhs.head(lower.rows());
    EXPECT_LT((multiplyLower(lower, factor->solve(b)) - b).lpNorm<Eigen::Infinity>(), 1e-12);
  }
}

TEST(SparseCholeskyTest, LosingTheStructureLaterSwitchesToTheRealFactorisation) {
  const SparseMatrix structured = realFormLower(hermitianMatrix(80, 4));
  SparseMatrix broken = structured;
  broken.coeffRef(17, 16) += 0.1;  // (2I+1, 2J) of a diagonal block: no longer zero
  const Vector rhs = randomVector(160, 9);
  auto factor = makeComplexStructuredCholesky();
  factor->analyzePattern(structured);
  ASSERT_TRUE(factor->factorize(structured));
  EXPECT_TRUE(isComplexMode(*factor));
  ASSERT_TRUE(factor->factorize(broken));
  EXPECT_FALSE(isComplexMode(*factor));
  EXPECT_LT((multiplyLower(broken, factor->solve(rhs)) - rhs).lpNorm<Eigen::Infinity>(), 1e-12);
  // And it stays correct for structured values again.
  ASSERT_TRUE(factor->factorize(structured));
  EXPECT_LT((multiplyLower(structured, factor->solve(rhs)) - rhs).lpNorm<Eigen::Infinity>(), 1e-12);
}

// Lower triangle of a mesh-like normal matrix: a rows x cols grid of nodes of 4 reals, each
// coupled to its right, lower and diagonal neighbours by a random 4 x 4 block (not a real form),
// made diagonally dominant: small supernodes, which CHOLMOD amalgamates with explicit zeros.
SparseMatrix gridNormalMatrix(Index rows, Index cols, unsigned seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  const Index n = 4 * rows * cols;
  std::vector<Eigen::Triplet<double, int>> entries;
  Vector rowSum = Vector::Zero(n);
  auto couple = [&](Index a, Index b) {
    for (int r = 0; r < 4; ++r) {
      for (int c = 0; c < 4; ++c) {
        const double value = uniform(random);
        entries.emplace_back(static_cast<int>(4 * b + r), static_cast<int>(4 * a + c), value);
        rowSum[4 * a + c] += std::abs(value);
        rowSum[4 * b + r] += std::abs(value);
      }
    }
  };
  for (Index i = 0; i < rows; ++i) {
    for (Index j = 0; j < cols; ++j) {
      const Index node = i * cols + j;
      if (j + 1 < cols) couple(node, node + 1);
      if (i + 1 < rows) couple(node, node + cols);
      if (i + 1 < rows && j + 1 < cols) couple(node, node + cols + 1);
    }
  }
  for (Index k = 0; k < n; ++k) {
    entries.emplace_back(static_cast<int>(k), static_cast<int>(k), rowSum[k] + 1.0);
  }
  SparseMatrix lower(n, n);
  lower.setFromTriplets(entries.begin(), entries.end());
  return lower;
}

TEST(SparseCholeskyTest, CholmodSolvesMeshMatricesAsEigenDoes) {
  if (makeCholmodCholesky() == nullptr) GTEST_SKIP() << "built without CHOLMOD";
  for (Index side : {1, 5, 40}) {
    const SparseMatrix lower = gridNormalMatrix(side, side + 3, 21 + static_cast<unsigned>(side));
    const Vector rhs = randomVector(lower.rows(), 13);
    auto cholmod = makeCholmodCholesky();
    cholmod->analyzePattern(lower);
    ASSERT_TRUE(cholmod->factorize(lower)) << side;
    const Vector x = cholmod->solve(rhs);
    EXPECT_LT((multiplyLower(lower, x) - rhs).lpNorm<Eigen::Infinity>(), 1e-12) << side;
    auto eigen = makeEigenCholesky();
    eigen->analyzePattern(lower);
    ASSERT_TRUE(eigen->factorize(lower));
    EXPECT_LT((x - eigen->solve(rhs)).lpNorm<Eigen::Infinity>(), 1e-12) << side;
    // The explicit zeros of merged supernodes do not hide a matrix that is not definite.
    SparseMatrix indefinite = lower;
    indefinite.coeffRef(lower.rows() / 2, lower.rows() / 2) = -1e3;
    EXPECT_FALSE(cholmod->factorize(indefinite)) << side;
    ASSERT_TRUE(cholmod->factorize(lower)) << side;
    EXPECT_LT((cholmod->solve(rhs) - x).lpNorm<Eigen::Infinity>(), 1e-15) << side;
  }
}

// Two diagonal blocks and a few nodes coupled to nothing: an elimination forest, as meshes with
// several components give.
SparseMatrix forestMatrix() {
  const SparseMatrix first = gridNormalMatrix(30, 34, 3), second = gridNormalMatrix(12, 50, 4);
  const Index isolated = 5, n = first.rows() + second.rows() + isolated;
  std::vector<Eigen::Triplet<double, int>> entries;
  auto place = [&](const SparseMatrix& block, Index offset) {
    for (int col = 0; col < block.outerSize(); ++col) {
      for (SparseMatrix::InnerIterator it(block, col); it; ++it) {
        entries.emplace_back(static_cast<int>(it.row() + offset), static_cast<int>(col + offset),
                             it.value());
      }
    }
  };
  place(first, 0);
  place(second, first.rows());
  for (Index k = first.rows() + second.rows(); k < n; ++k) {
    entries.emplace_back(static_cast<int>(k), static_cast<int>(k),
                         2.0 + static_cast<double>(k % 3));
  }
  SparseMatrix lower(n, n);
  lower.setFromTriplets(entries.begin(), entries.end());
  return lower;
}

// Factors of megabytes are solved by two threads, one half of the elimination tree each, then
// the separators above them: the same solution as a serial LDL^T, bit for bit the same on every
// solve (the threads' shares are summed in a fixed order), real and complex.
TEST(SparseCholeskyTest, TwoThreadSweepsSolveLargeFactorsAsEigenDoes) {
  if (makeCholmodCholesky() == nullptr) GTEST_SKIP() << "built without CHOLMOD";
  const std::vector<SparseMatrix> matrices = {gridNormalMatrix(60, 63, 2), forestMatrix(),
                                              realFormLower(hermitianMatrix(1500, 8))};
  for (size_t m = 0; m < matrices.size(); ++m) {
    const SparseMatrix& lower = matrices[m];
    const Vector rhs = randomVector(lower.rows(), 17);
    auto factor = m == 2 ? makeComplexStructuredCholesky() : makeCholmodCholesky();
    factor->analyzePattern(lower);
    ASSERT_TRUE(factor->factorize(lower)) << m;
    EXPECT_EQ(isComplexMode(*factor), m == 2);
    const Vector x = factor->solve(rhs);
    const double scale = rhs.lpNorm<Eigen::Infinity>();
    EXPECT_LT((multiplyLower(lower, x) - rhs).lpNorm<Eigen::Infinity>(), 1e-12 * scale) << m;
    auto eigen = makeEigenCholesky();
    eigen->analyzePattern(lower);
    ASSERT_TRUE(eigen->factorize(lower));
    EXPECT_LT((x - eigen->solve(rhs)).lpNorm<Eigen::Infinity>(),
              1e-12 * x.lpNorm<Eigen::Infinity>())
        << m;
    for (int again = 0; again < 3; ++again) {
      const Vector y = factor->solve(rhs);
      EXPECT_EQ(0, std::memcmp(x.data(), y.data(), sizeof(double) * x.size())) << m;
    }
  }
}

// solveSingle rounds a real factor to single precision in place: its solutions are the double
// ones to single precision (these matrices are well conditioned), solve() gives the same until
// the next factorisation, and that factorisation is exact again, bit for bit what it was
// (CHOLMOD clears each supernode before factorising it, so the rounded values leave no trace).
// On one thread and on two. Complex factors and Eigen's back end solve in double.
TEST(SparseCholeskyTest, SinglePrecisionSolvesLastUntilTheNextFactorisation) {
  if (makeCholmodCholesky() == nullptr) GTEST_SKIP() << "built without CHOLMOD";
  const std::vector<SparseMatrix> matrices = {gridNormalMatrix(12, 15, 5),
                                              gridNormalMatrix(60, 63, 2)};
  for (size_t m = 0; m < matrices.size(); ++m) {
    const SparseMatrix& lower = matrices[m];
    const Vector rhs = randomVector(lower.rows(), 23);
    auto factor = makeCholmodCholesky();
    factor->analyzePattern(lower);
    ASSERT_TRUE(factor->factorize(lower)) << m;
    const Vector x = factor->solve(rhs);
    const double size = x.lpNorm<Eigen::Infinity>();
    EXPECT_FALSE(factor->isRounded()) << m;
    const Vector single = factor->solveSingle(rhs);
    EXPECT_TRUE(factor->isRounded()) << m;
    const double error = (single - x).lpNorm<Eigen::Infinity>();
    EXPECT_LT(error, 1e-5 * size) << m;
    EXPECT_GT(error, 1e-12 * size) << m;  // rounded, not the double factor
    const Vector afterRounding = factor->solve(rhs);
    EXPECT_EQ(0, std::memcmp(single.data(), afterRounding.data(), sizeof(double) * x.size())) << m;

    SparseMatrix other = lower;
    for (Index d = 0; d < other.rows(); ++d) other.coeffRef(d, d) *= 2.0;
    ASSERT_TRUE(factor->factorize(other)) << m;
    EXPECT_FALSE(factor->isRounded()) << m;
    const Vector y = factor->solve(rhs);
    EXPECT_LT((multiplyLower(other, y) - rhs).lpNorm<Eigen::Infinity>(),
              1e-12 * rhs.lpNorm<Eigen::Infinity>())
        << m;
    factor->solveSingle(rhs);
    ASSERT_TRUE(factor->factorize(lower)) << m;
    const Vector again = factor->solve(rhs);
    EXPECT_EQ(0, std::memcmp(x.data(), again.data(), sizeof(double) * x.size())) << m;
  }
  // Without a single-precision solve, solveSingle is solve.
  const SparseMatrix hermitian = realFormLower(hermitianMatrix(1500, 8));
  auto complex = makeComplexStructuredCholesky();
  complex->analyzePattern(hermitian);
  ASSERT_TRUE(complex->factorize(hermitian));
  ASSERT_TRUE(isComplexMode(*complex));
  const SparseMatrix lower = gridNormalMatrix(12, 15, 5);
  auto eigen = makeEigenCholesky();
  eigen->analyzePattern(lower);
  ASSERT_TRUE(eigen->factorize(lower));
  for (const SparseCholesky* factor : {complex.get(), eigen.get()}) {
    const Vector rhs = randomVector(factor == eigen.get() ? lower.rows() : hermitian.rows(), 23);
    const Vector x = factor->solve(rhs), single = factor->solveSingle(rhs);
    EXPECT_EQ(0, std::memcmp(x.data(), single.data(), sizeof(double) * x.size())) << factor->name();
    EXPECT_FALSE(factor->isRounded()) << factor->name();
  }
}

// Threads of this process (Linux), -1 when unknown.
long processThreads() {
  std::FILE* status = std::fopen("/proc/self/status", "r");
  if (status == nullptr) return -1;
  char line[256];
  long threads = -1;
  while (std::fgets(line, sizeof line, status) != nullptr) {
    if (std::sscanf(line, "Threads: %ld", &threads) == 1) break;
  }
  std::fclose(status);
  return threads;
}

// CHOLMOD's supernodal factorisation asks OpenMP for 4 threads to copy large supernodes, on any
// machine; on 2 cores their spinning slowed every solve (bench/RESULTS.md). The factorisation must
// start no thread and leave the caller's OpenMP settings as they were.
TEST(SparseCholeskyTest, CholmodStartsNoThreadsOfItsOwn) {
  if (makeCholmodCholesky() == nullptr) GTEST_SKIP() << "built without CHOLMOD";
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  // Supernodes of tens of thousands of values: past CHOLMOD's threshold for its parallel copies.
  const SparseMatrix lower = gridNormalMatrix(40, 43, 5);
  EXPECT_EXIT(
      {
        const long before = processThreads();
#ifdef _OPENMP
        const int levels = omp_get_max_active_levels();
#endif
        auto factor = makeCholmodCholesky();
        factor->analyzePattern(lower);
        if (!factor->factorize(lower)) _exit(3);
        const Vector x = factor->solve(Vector::Ones(lower.rows()));
        if ((multiplyLower(lower, x) - Vector::Ones(lower.rows())).lpNorm<Eigen::Infinity>() >
            1e-12) {
          _exit(4);
        }
#ifdef _OPENMP
        if (omp_get_max_active_levels() != levels) _exit(5);
#endif
        const long after = processThreads();
        _exit(before < 0 || after <= before ? 0 : 6);
      },
      ::testing::ExitedWithCode(0), "");
}

// One BLAS thread below the threshold, the host's setting from it on: by size, never by load.
TEST(SparseCholeskyTest, BlasThreadsFollowTheFactorsSize) {
  using detail::blasThreadsFor;
  using detail::kThreadedBlasEntries;
  EXPECT_EQ(blasThreadsFor(2, 0), 1);
  EXPECT_EQ(blasThreadsFor(2, kThreadedBlasEntries - 1), 1);
  EXPECT_EQ(blasThreadsFor(2, kThreadedBlasEntries), 2);
  EXPECT_EQ(blasThreadsFor(8, 4 * kThreadedBlasEntries), 8);
  EXPECT_EQ(blasThreadsFor(1, 4 * kThreadedBlasEntries), 1);
}

// A small factorisation runs OpenBLAS on one thread, also with every core busy (spinning BLAS
// threads that were not scheduled made such factorisations 25-40x slower), and the host's
// setting stays as it was, also after solves on two threads at once.
TEST(SparseCholeskyTest, SmallFactorisationsRunOpenBlasOnOneThreadAndKeepTheHostsSetting) {
  if (makeCholmodCholesky() == nullptr) GTEST_SKIP() << "built without CHOLMOD";
  using GetThreads = int (*)();
  using SetThreads = void (*)(int);
  const auto get = reinterpret_cast<GetThreads>(dlsym(RTLD_DEFAULT, "openblas_get_num_threads"));
  const auto set = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"));
  if (get == nullptr || set == nullptr) GTEST_SKIP() << "the BLAS is not OpenBLAS";
  const int hostSetting = get();
  set(2);
  const SparseMatrix lower = gridNormalMatrix(40, 43, 5);
  auto factor = makeCholmodCholesky();
  factor->analyzePattern(lower);
  std::atomic<bool> stop{false};
  std::atomic<unsigned> spinning{0};
  std::vector<std::thread> busy;
  const unsigned cores = std::max(1u, std::thread::hardware_concurrency());
  for (unsigned c = 0; c < cores; ++c) {
    busy.emplace_back([&] {
      ++spinning;
      while (!stop.load(std::memory_order_relaxed)) {
      }
    });
  }
  while (spinning.load() < cores) std::this_thread::yield();
  const bool factorized = factor->factorize(lower);
  const int threadsUsed = detail::lastBlasThreads();
  const int settingAfter = get();
  std::vector<std::thread> solvers;
  std::atomic<int> failures{0};
  for (int t = 0; t < 2; ++t) {
    solvers.emplace_back([&] {
      auto own = makeCholmodCholesky();
      own->analyzePattern(lower);
      for (int k = 0; k < 5; ++k) failures += own->factorize(lower) ? 0 : 1;
    });
  }
  for (std::thread& thread : solvers) thread.join();
  const int settingAfterConcurrentSolves = get();
  stop = true;
  for (std::thread& thread : busy) thread.join();
  set(hostSetting);
  ASSERT_TRUE(factorized);
  EXPECT_EQ(threadsUsed, 1);
  EXPECT_EQ(settingAfter, 2);
  EXPECT_EQ(failures.load(), 0);
  EXPECT_EQ(settingAfterConcurrentSolves, 2);
  const Vector x = factor->solve(Vector::Ones(lower.rows()));
  EXPECT_LT((multiplyLower(lower, x) - Vector::Ones(lower.rows())).lpNorm<Eigen::Infinity>(),
            1e-12);
}

TEST(SparseCholeskyTest, AnIndefiniteComplexMatrixIsReported) {
  ComplexSparse a = hermitianMatrix(30, 6);
  a.coeffRef(12, 12) = Complex(-50.0, 0.0);
  const SparseMatrix lower = realFormLower(a);
  for (bool cholmod : {true, false}) {
    auto factor = makeComplexStructuredCholesky(cholmod);
    factor->analyzePattern(lower);
    EXPECT_FALSE(factor->factorize(lower)) << cholmod;
  }
}

// A back end that factorises fine and then solves to NaN the first `badSolves` times.
class NanCholesky final : public SparseCholesky {
 public:
  explicit NanCholesky(int badSolves) : inner_(makeEigenCholesky()), badSolves_(badSolves) {}
  void analyzePattern(const SparseMatrix& lower) override { inner_->analyzePattern(lower); }
  bool factorize(const SparseMatrix& lower) override { return inner_->factorize(lower); }
  Vector solve(const Vector& rhs) const override {
    if (badSolves_-- > 0) return Vector::Constant(rhs.size(), std::nan(""));
    return inner_->solve(rhs);
  }
  const char* name() const override { return "nan"; }

 private:
  std::unique_ptr<SparseCholesky> inner_;
  mutable int badSolves_;
};

// r = x - 1 per one-real node.
class OffsetResiduals final : public ResidualSet {
 public:
  Index numBlocks() const override { return 3; }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = b; }
  void evaluate(Index b, const Vector& x, double* r, double* j) const override {
    r[0] = x[b] - 1.0;
    if (j) j[0] = 1.0;
  }
};

// A failed line search on a garbage step once meant "stationary": a converged claim at the start.
TEST(SparseCholeskyTest, AStepOfNanIsRetriedAndNeverTakenForConvergence) {
  LeastSquaresProblem problem;
  problem.layout.addNodes(3, 1);
  problem.energies.push_back(std::make_unique<OffsetResiduals>());
  {
    Vector x = Vector::Zero(3);
    ConstrainedGaussNewton solver(problem, {}, std::make_unique<NanCholesky>(1000));
    const SolveReport report = solver.solve(x);
    EXPECT_FALSE(report.converged);
    EXPECT_TRUE(report.factorizationFailed);
    EXPECT_TRUE(x.allFinite());
  }
  {
    Vector x = Vector::Zero(3);
    ConstrainedGaussNewton solver(problem, {}, std::make_unique<NanCholesky>(2));
    const SolveReport report = solver.solve(x);
    EXPECT_TRUE(report.converged);
    EXPECT_LT((x - Vector::Ones(3)).lpNorm<Eigen::Infinity>(), 1e-9);
  }
}

#if defined(__SANITIZE_ADDRESS__)
#define MOEBIUS_UNDER_ASAN 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define MOEBIUS_UNDER_ASAN 1
#endif
#endif

// Out of memory inside CHOLMOD is reported in its status only; the solve must end in an
// exception, not a crash (a missing factor) or a converged claim (a step of garbage).
TEST(SparseCholeskyTest, RunningOutOfMemoryIsAnErrorNotACrash) {
#ifdef MOEBIUS_UNDER_ASAN
  GTEST_SKIP() << "AddressSanitizer reserves address space an RLIMIT_AS would starve";
#else
  if (makeCholmodCholesky() == nullptr) GTEST_SKIP() << "built without CHOLMOD";
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  const SparseMatrix lower = realFormLower(hermitianMatrix(200000, 2));
  EXPECT_EXIT(
      {
        // A third of the address space already in use, more than the factor needs: the
        // analysis or the factorisation fails for memory.
        rlimit limit{};
        getrlimit(RLIMIT_AS, &limit);
        std::FILE* status = std::fopen("/proc/self/statm", "r");
        long pages = 0;
        if (status == nullptr || std::fscanf(status, "%ld", &pages) != 1) _exit(3);
        std::fclose(status);
        const rlim_t used = static_cast<rlim_t>(pages) * sysconf(_SC_PAGESIZE);
        limit.rlim_cur = used + (static_cast<rlim_t>(40) << 20);
        setrlimit(RLIMIT_AS, &limit);
        try {
          auto factor = makeCholmodCholesky();
          factor->analyzePattern(lower);
          factor->factorize(lower);
          factor->solve(Vector::Ones(lower.rows()));
        } catch (const Error& error) {
          _exit(std::string(error.what()).find("not enough memory") == 0 ? 0 : 4);
        } catch (const std::bad_alloc&) {
          _exit(0);
        }
        _exit(5);
      },
      testing::ExitedWithCode(0), "");
#endif
}

}  // namespace
}  // namespace moebius
