// Sparse Cholesky back ends behind moebius::SparseCholesky: Eigen's simplicial LDL^T and
// CHOLMOD's supernodal LL^T, each templated on the scalar and instantiated for double and
// std::complex<double>, and the complex-structured wrapper that factorises the half-size
// complex Hermitian matrix whenever the real normal matrix is the real form of one.
#include <Eigen/SparseCholesky>

#include "blas_threads.h"
#include "moebius/solver.h"
#ifdef MOEBIUS_HAVE_CHOLMOD
#include <Eigen/CholmodSupport>
#endif
#ifdef _OPENMP
#include <omp.h>
#endif
#include <dlfcn.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <complex>
#include <cstring>
#include <limits>
#include <mutex>
#include <string>
#include <system_error>
#include <thread>
#include <type_traits>
#include <vector>

namespace moebius {
namespace {

template <typename Scalar>
using ScalarSparse = Eigen::SparseMatrix<Scalar, Eigen::ColMajor, int>;
template <typename Scalar>
using ScalarVector = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;

// One factorisation of a symmetric (real) or Hermitian (complex) positive definite matrix given
// by its lower triangle.
template <typename Scalar>
class Factorization {
 public:
  virtual ~Factorization() = default;
  virtual void analyzePattern(const ScalarSparse<Scalar>& lower) = 0;
  virtual bool factorize(const ScalarSparse<Scalar>& lower) = 0;
  virtual ScalarVector<Scalar> solve(const ScalarVector<Scalar>& rhs) const = 0;
  /// SparseCholesky::solveSingle; a back end without a single-precision factor solves in double.
  virtual ScalarVector<Scalar> solveSingle(const ScalarVector<Scalar>& rhs) const {
    return solve(rhs);
  }
  /// SparseCholesky::isRounded.
  virtual bool isRounded() const { return false; }
};

template <typename Scalar>
class EigenLdlt final : public Factorization<Scalar> {
 public:
  void analyzePattern(const ScalarSparse<Scalar>& lower) override { ldlt_.analyzePattern(lower); }
  bool factorize(const ScalarSparse<Scalar>& lower) override {
    ldlt_.factorize(lower);
    if (ldlt_.info() != Eigen::Success) return false;
    // A definite matrix has a positive D (real also for Hermitian ones); anything else is trouble.
    return (ldlt_.vectorD().real().array() > 0.0).all();
  }
  ScalarVector<Scalar> solve(const ScalarVector<Scalar>& rhs) const override {
    return ldlt_.solve(rhs);
  }

 private:
  Eigen::SimplicialLDLT<ScalarSparse<Scalar>, Eigen::Lower, Eigen::AMDOrdering<int>> ldlt_;
};

#ifdef MOEBIUS_HAVE_CHOLMOD
// CHOLMOD reports running out of memory in its status, not as an exception: without this the
// solve would go on with a missing or partial factor (a crash, or a step of garbage).
void throwOnCholmodFailure(int status, Index unknowns) {
  if (status >= CHOLMOD_OK) return;  // warnings such as "not positive definite" are results
  const std::string size = std::to_string(unknowns) + " unknowns";
  if (status == CHOLMOD_OUT_OF_MEMORY || status == CHOLMOD_TOO_LARGE) {
    throw Error("not enough memory for the sparse factorisation (" + size +
                "): deform a region around the pins (region rings) or a coarser mesh");
  }
  throw Error("the sparse factorisation failed (CHOLMOD status " + std::to_string(status) + ", " +
              size + ")");
}

// CHOLMOD's supernodal factorisation opens OpenMP regions of a fixed 4 threads to copy
// supernodes, whatever OMP_NUM_THREADS says; on 2 cores their spinning fought OpenBLAS's threads
// and the solver's own work (spot_pull ED MC 1.4x slower, bench/RESULTS.md). While CHOLMOD runs,
// every OpenMP region of the calling thread gets one thread; the setting is restored after.
class SerialOpenMpRegions {
 public:
#ifdef _OPENMP
  SerialOpenMpRegions() : saved_(omp_get_max_active_levels()) { omp_set_max_active_levels(0); }
  ~SerialOpenMpRegions() { omp_set_max_active_levels(saved_); }

 private:
  int saved_;
#else
  SerialOpenMpRegions() {}  // user-provided: a guard variable, not an unused one
#endif
};

// OpenBLAS's threads wait for each other by spinning on sched_yield, which gives a core to
// nothing outside the spinner's own run queue. With one busy process beside a solve on 2 cores,
// a factorisation waited whole time slices for a BLAS thread that was not running: disc 4.4k
// exact MC took 28 to 53 s instead of 1.2 s (bench/RESULTS.md). Below kThreadedBlasEntries a
// second BLAS thread gained nothing even on an idle machine, so CHOLMOD's calls there run
// OpenBLAS on one thread. By the factor's size, not by the machine's load: the thread count
// changes the round-off, and a result must not depend on what else is running. The host's
// setting is read by the first of concurrent calls and restored by the last; another BLAS
// (no openblas_set_num_threads in the process) is left alone.
class BlasThreads {
 public:
  explicit BlasThreads(size_t factorEntries) {
    const OpenBlas& blas = OpenBlas::instance();
    if (blas.set == nullptr) return;
    active_ = true;
    const std::lock_guard<std::mutex> lock(mutex_);
    if (callers_++ == 0) hostThreads_ = blas.get();
    const int threads = detail::blasThreadsFor(hostThreads_, factorEntries);
    lastThreads_.store(threads);
    if (threads != blas.get()) blas.set(threads);
  }
  ~BlasThreads() {
    if (!active_) return;
    const OpenBlas& blas = OpenBlas::instance();
    const std::lock_guard<std::mutex> lock(mutex_);
    if (--callers_ == 0 && blas.get() != hostThreads_) blas.set(hostThreads_);
  }
  BlasThreads(const BlasThreads&) = delete;
  BlasThreads& operator=(const BlasThreads&) = delete;

 private:
  struct OpenBlas {
    void (*set)(int) = nullptr;
    int (*get)() = nullptr;
    static const OpenBlas& instance() {
      static const OpenBlas blas = [] {
        OpenBlas found;
        // In the global scope for programs; Python and Blender load the module, and so
        // CHOLMOD's BLAS, locally, so then from OpenBLAS's own library, already loaded.
        auto lookUp = [&](void* scope) {
          found.set = reinterpret_cast<void (*)(int)>(dlsym(scope, "openblas_set_num_threads"));
          found.get = reinterpret_cast<int (*)()>(dlsym(scope, "openblas_get_num_threads"));
        };
        lookUp(RTLD_DEFAULT);
        if (found.set == nullptr || found.get == nullptr) {
          if (void* library = dlopen("libopenblas.so.0", RTLD_LAZY | RTLD_NOLOAD)) lookUp(library);
        }
        if (found.get == nullptr || found.set == nullptr) {
          found.set = nullptr;
          found.get = nullptr;
        }
        return found;
      }();
      return blas;
    }
  };

  static inline std::atomic<int> lastThreads_{0};
  static inline std::mutex mutex_;  // guards the two below
  static inline int callers_ = 0;
  static inline int hostThreads_ = 0;
  bool active_ = false;

  friend int detail::lastBlasThreads();
};

// Eigen's CHOLMOD wrapper, which keeps the analysed factor to itself, with the factor's size.
template <typename Scalar>
class SupernodalLlt final : public Eigen::CholmodSupernodalLLT<ScalarSparse<Scalar>, Eigen::Lower> {
 public:
  /// The analysed (and, after a factorisation, numeric) factor; null before an analysis.
  const cholmod_factor* factor() const { return this->m_cholmodFactor; }
  /// Values CHOLMOD will allocate for the supernodal factor (0 before an analysis).
  size_t factorEntries() const { return this->m_cholmodFactor ? this->m_cholmodFactor->xsize : 0; }
  /// The last analysis' fill-reducing ordering (postordered), #n.
  std::vector<int> permutation() const {
    const cholmod_factor* factor = this->m_cholmodFactor;
    const int* perm = static_cast<const int*>(factor->Perm);
    return std::vector<int>(perm, perm + factor->n);
  }
  /// analyzePattern of a matrix already in its fill-reducing (postordered) order: CHOLMOD
  /// orders nothing and, at factorisation, reads the matrix as it is.
  void analyzePatternAsOrdered(const ScalarSparse<Scalar>& matrix) {
    cholmod_common& common = this->cholmod();
    if (this->m_cholmodFactor) {
      cholmod_free_factor(&this->m_cholmodFactor, &common);
      this->m_cholmodFactor = nullptr;
    }
    cholmod_sparse view = Eigen::viewAsCholmod(matrix.template selfadjointView<Eigen::Lower>());
    const int methods = common.nmethods;
    const int ordering = common.method[0].ordering;
    const int postorder = common.postorder;
    common.nmethods = 1;
    common.method[0].ordering = CHOLMOD_NATURAL;
    common.postorder = false;
    {
      const SerialOpenMpRegions serial;
      this->m_cholmodFactor = cholmod_analyze(&view, &common);
    }
    common.nmethods = methods;
    common.method[0].ordering = ordering;
    common.postorder = postorder;
    this->m_isInitialized = true;
    this->m_info = Eigen::Success;
    this->m_analysisIsOk = true;
    this->m_factorizationIsOk = false;
  }
  /// Whether the analysed factor keeps the matrix's order (no permutation at factorisation).
  bool keepsOrder() const {
    const cholmod_factor* factor = this->m_cholmodFactor;
    if (factor == nullptr || factor->ordering != CHOLMOD_NATURAL) return false;
    const int* perm = static_cast<const int*>(factor->Perm);
    for (size_t k = 0; k < factor->n; ++k) {
      if (perm[k] != static_cast<int>(k)) return false;
    }
    return true;
  }
};

// Forward and back substitution on CHOLMOD's supernodal factor (L L^H = the ordered matrix), the
// supernodal elimination tree cut into two halves of about equal size that run on two threads,
// then the separators above them. A chord step of a drag is mostly these two sweeps; each reads
// the whole factor once and is bound by memory bandwidth, which two cores nearly double. A half's
// updates of the separators' rows go to its own buffer, summed in a fixed order, so the round-off
// is the same on one thread or two. The schedule is the pattern's; the values may be the factor's
// own or a single-precision copy of them.
class SupernodalSolve {
 public:
  /// The schedule for the supernodes of `factor`, analysed (its pattern, not its values).
  void plan(const cholmod_factor& factor) {
    const int supernodes = static_cast<int>(factor.nsuper);
    const int* super = static_cast<const int*>(factor.super);
    const int* pi = static_cast<const int*>(factor.pi);
    const int* rows = static_cast<const int*>(factor.s);
    const int n = static_cast<int>(factor.n);
    std::vector<int> columnSupernode(n), parent(supernodes, -1), candidates;
    std::vector<double> work(supernodes), subtree(supernodes, 0.0);
    std::vector<std::vector<int>> children(supernodes);
    for (int s = 0; s < supernodes; ++s) {
      for (int k = super[s]; k < super[s + 1]; ++k) columnSupernode[k] = s;
    }
    for (int s = 0; s < supernodes; ++s) {
      const int columns = super[s + 1] - super[s], height = pi[s + 1] - pi[s];
      work[s] = static_cast<double>(columns) * height;
      if (height > columns) {
        parent[s] = columnSupernode[rows[pi[s] + columns]];
        children[parent[s]].push_back(s);
      } else {
        candidates.push_back(s);  // a root
      }
    }
    // CHOLMOD numbers every supernode before its parent.
    for (int s = 0; s < supernodes; ++s) {
      subtree[s] += work[s];
      if (parent[s] >= 0) subtree[parent[s]] += subtree[s];
    }
    // Cut the largest subtree's root off into the top while that lowers the two-thread cost:
    // the top's work plus the larger half's, the halves filled largest subtree first.
    auto larger = [&](int a, int b) {
      return subtree[a] > subtree[b] || (subtree[a] == subtree[b] && a < b);
    };
    std::vector<int> top, bestCandidates, bestTop, half, bestHalf;
    double bestCost = std::numeric_limits<double>::infinity(), topWork = 0.0, total = 0.0;
    for (int s : candidates) total += subtree[s];
    for (int cut = 0; cut <= kMaxTopCuts && !candidates.empty() && bestCost > kBalanced * total;
         ++cut) {
      std::sort(candidates.begin(), candidates.end(), larger);
      double load[2] = {0.0, 0.0};
      half.assign(candidates.size(), 0);
      for (size_t c = 0; c < candidates.size(); ++c) {
        half[c] = load[1] < load[0] ? 1 : 0;
        load[half[c]] += subtree[candidates[c]];
      }
      const double cost = topWork + std::max(load[0], load[1]);
      if (cost < bestCost) {
        bestCost = cost;
        bestCandidates = candidates;
        bestTop = top;
        bestHalf = half;
      }
      const int largest = candidates.front();
      candidates.erase(candidates.begin());
      top.push_back(largest);
      topWork += work[largest];
      candidates.insert(candidates.end(), children[largest].begin(), children[largest].end());
    }
    std::vector<int> owner(supernodes, kUnassigned);
    for (int s : bestTop) owner[s] = kTop;
    for (size_t c = 0; c < bestCandidates.size(); ++c) owner[bestCandidates[c]] = bestHalf[c];
    for (int s = supernodes - 1; s >= 0; --s) {
      if (owner[s] == kUnassigned) owner[s] = owner[parent[s]];
    }
    for (auto& h : halves_) h.clear();
    top_.clear();
    topRow_.assign(n, -1);
    topRows_ = 0;
    maxHeight_ = 0;
    for (int s = 0; s < supernodes; ++s) {
      maxHeight_ = std::max(maxHeight_, pi[s + 1] - pi[s]);
      if (owner[s] != kTop) {
        halves_[owner[s]].push_back(s);
        continue;
      }
      top_.push_back(s);
      for (int k = super[s]; k < super[s + 1]; ++k) topRow_[k] = topRows_++;
    }
    threaded_ = factor.xsize >= kThreadedSolveEntries && !halves_[0].empty() && !halves_[1].empty();
    planned_ = true;
  }
  bool planned() const { return planned_; }
  void forget() { planned_ = false; }

  /// Solves L L^H x = b in place, in the factor's (ordered) unknowns, L's values from `values`
  /// (factor.xsize of them, in the factor's layout).
  template <typename Scalar>
  void solveInPlace(const cholmod_factor& factor, const Scalar* values,
                    ScalarVector<Scalar>& b) const {
    const int* super = static_cast<const int*>(factor.super);
    ScalarVector<Scalar> separatorUpdates[2] = {ScalarVector<Scalar>::Zero(topRows_),
                                                ScalarVector<Scalar>::Zero(topRows_)};
    ScalarVector<Scalar> scratch[2] = {ScalarVector<Scalar>(maxHeight_),
                                       ScalarVector<Scalar>(maxHeight_)};
    inTwo([&](int h) {
      for (int s : halves_[h]) forward(factor, values, s, b, &separatorUpdates[h], scratch[h]);
    });
    for (int s : top_) {
      for (int k = super[s]; k < super[s + 1]; ++k) {
        b[k] -= separatorUpdates[0][topRow_[k]] + separatorUpdates[1][topRow_[k]];
      }
    }
    for (int s : top_) forward<Scalar>(factor, values, s, b, nullptr, scratch[0]);
    for (auto s = top_.rbegin(); s != top_.rend(); ++s) {
      backward(factor, values, *s, b, scratch[0]);
    }
    inTwo([&](int h) {
      for (auto s = halves_[h].rbegin(); s != halves_[h].rend(); ++s) {
        backward(factor, values, *s, b, scratch[h]);
      }
    });
  }

 private:
  template <typename Scalar>
  using Block = Eigen::Map<const Eigen::Matrix<Scalar, Eigen::Dynamic, Eigen::Dynamic>>;

  static constexpr int kMaxTopCuts = 64;
  static constexpr double kBalanced = 0.51;  // of the work on the busier thread: good enough
  static constexpr int kTop = -1;
  static constexpr int kUnassigned = -2;
  // Below about 2 MiB of factor a second thread costs more than it saves.
  static constexpr size_t kThreadedSolveEntries = size_t{1} << 18;
  // part(0) here and part(1) on a second thread for large factors, else one after the other:
  // the same arithmetic either way.
  template <typename Part>
  void inTwo(const Part& part) const {
    std::thread second;
    if (threaded_) {
      try {
        second = std::thread([&] { part(1); });
      } catch (const std::system_error&) {
        // No thread to be had (a process limit): part(1) runs on this one below.
      }
    }
    part(0);
    if (second.joinable()) {
      second.join();
    } else {
      part(1);
    }
  }

  // Supernode s: columns super[s].. of height pi[s + 1] - pi[s], its values column by column;
  // the rows below its own columns (rows[0..below)) belong to later supernodes.
  template <typename Scalar>
  struct Supernode {
    Block<Scalar> values;
    int first, columns, below;
    const int* belowRows;
  };
  template <typename Scalar>
  static Supernode<Scalar> supernode(const cholmod_factor& factor, const Scalar* values, int s) {
    const int* super = static_cast<const int*>(factor.super);
    const int* pi = static_cast<const int*>(factor.pi);
    const int* px = static_cast<const int*>(factor.px);
    const int columns = super[s + 1] - super[s], height = pi[s + 1] - pi[s];
    return {Block<Scalar>(values + px[s], height, columns), super[s], columns, height - columns,
            static_cast<const int*>(factor.s) + pi[s] + columns};
  }

  // y_s = L_ss^-1 b_s, then b_r -= L_rs y_s for the rows r below; a half's updates of the top's
  // rows go to its `separator` buffer.
  template <typename Scalar>
  void forward(const cholmod_factor& factor, const Scalar* values, int s, ScalarVector<Scalar>& b,
               ScalarVector<Scalar>* separator, ScalarVector<Scalar>& scratch) const {
    const Supernode<Scalar> node = supernode(factor, values, s);
    auto own = b.segment(node.first, node.columns);
    node.values.topRows(node.columns).template triangularView<Eigen::Lower>().solveInPlace(own);
    if (node.below == 0) return;
    auto update = scratch.head(node.below);
    update.noalias() = node.values.bottomRows(node.below) * own;
    for (int r = 0; r < node.below; ++r) {
      const int row = node.belowRows[r];
      if (separator != nullptr && topRow_[row] >= 0) {
        (*separator)[topRow_[row]] += update[r];
      } else {
        b[row] -= update[r];
      }
    }
  }

  // x_s = L_ss^-H (y_s - L_rs^H x_r).
  template <typename Scalar>
  void backward(const cholmod_factor& factor, const Scalar* values, int s, ScalarVector<Scalar>& b,
                ScalarVector<Scalar>& scratch) const {
    const Supernode<Scalar> node = supernode(factor, values, s);
    auto own = b.segment(node.first, node.columns);
    if (node.below > 0) {
      auto known = scratch.head(node.below);
      for (int r = 0; r < node.below; ++r) known[r] = b[node.belowRows[r]];
      own.noalias() -= node.values.bottomRows(node.below).adjoint() * known;
    }
    node.values.topRows(node.columns)
        .template triangularView<Eigen::Lower>()
        .adjoint()
        .solveInPlace(own);
  }

  std::vector<int> halves_[2];  // each half's supernodes, children first
  std::vector<int> top_;        // the separators above the halves, children first
  std::vector<int> topRow_;     // per column: its row in a separator buffer, or -1
  int topRows_ = 0;
  int maxHeight_ = 0;
  bool threaded_ = false;
  bool planned_ = false;
};

// Supernode amalgamation (CHOLMOD's nrelax / zrelax). The relaxed setting merges more small
// supernodes than CHOLMOD's defaults (4, 16, 48 / 0.8, 0.1, 0.05) at the price of explicit
// zeros in the factor.
struct Amalgamation {
  size_t nrelax[3];
  double zrelax[3];
};
constexpr Amalgamation kRelaxedAmalgamation{{16, 64, 192}, {0.9, 0.3, 0.1}};
// The relaxed factor is kept up to this many values (128 MiB): past it, memory comes first and
// the supernodes are large enough anyway (CV on spot: 20% more memory for no time).
constexpr size_t kRelaxedFactorBudget = size_t{1} << 24;

// Dense BLAS kernels on the supernodes: much faster than simplicial on 3D meshes.
template <typename Scalar>
class CholmodLlt final : public Factorization<Scalar> {
 public:
  // Not positive definite is an expected outcome (the solver adds damping), not a message for
  // stderr inside Blender.
  CholmodLlt() {
    cholmod_common& common = llt_.cholmod();
    common.print = 0;
    for (int k = 0; k < 3; ++k) {
      defaults_.nrelax[k] = common.nrelax[k];
      defaults_.zrelax[k] = common.zrelax[k];
    }
  }
  void analyzePattern(const ScalarSparse<Scalar>& lower) override {
    ordered_ = false;
    if constexpr (std::is_same_v<Scalar, double>) {
      // Real normal matrices of meshes (2- and 4-real nodes) split into many small supernodes
      // whose BLAS calls cost more than their flops: relaxed amalgamation factorised them 13 to
      // 26% faster from 9k to 200k unknowns; complex ones gained nothing (bench/RESULTS.md).
      analyse(lower, kRelaxedAmalgamation);
      // Too large relaxed: CHOLMOD's amalgamation on the same ordering.
      if (llt_.factorEntries() > kRelaxedFactorBudget) amalgamate(defaults_);
    } else {
      analyse(lower, defaults_);
    }
    // CHOLMOD permutes a lower triangle by two transposes at every factorisation (a third of a
    // factorisation of spot's exact MC matrix); one gather from a map built here does it.
    buildOrderedPattern(lower, llt_.permutation());
    llt_.analyzePatternAsOrdered(orderedLower_);
    throwOnFailure(lower.rows());
    ordered_ = llt_.keepsOrder();
    sweeps_.forget();
    rounded_ = false;
    if (ordered_) {
      if (llt_.factor()->is_super) sweeps_.plan(*llt_.factor());
      return;
    }
    // CHOLMOD reordered after all: the matrix as given, as before.
    analyse(lower, defaults_);
  }
  bool factorize(const ScalarSparse<Scalar>& lower) override {
    if (ordered_) gatherOrderedValues(lower);
    {
      const SerialOpenMpRegions serial;
      const BlasThreads blasThreads(llt_.factorEntries());
      llt_.factorize(ordered_ ? orderedLower_ : lower);
    }
    throwOnFailure(lower.rows());
    rounded_ = false;
    return llt_.info() == Eigen::Success;
  }
  ScalarVector<Scalar> solve(const ScalarVector<Scalar>& rhs) const override {
    if constexpr (kRounds) {
      if (rounded_) return solveRounded(rhs);
    }
    if (!ordered_) return cholmodSolve(rhs);
    const Index n = rhs.size();
    ScalarVector<Scalar> orderedSolution(n);
    for (Index k = 0; k < n; ++k) orderedSolution[k] = rhs[ordering_[k]];
    if (sweepsApply()) {
      sweeps_.solveInPlace(*llt_.factor(), static_cast<const Scalar*>(llt_.factor()->x),
                           orderedSolution);
    } else {
      orderedSolution = cholmodSolve(orderedSolution);
    }
    ScalarVector<Scalar> solution(n);
    for (Index k = 0; k < n; ++k) solution[ordering_[k]] = orderedSolution[k];
    return solution;
  }
  bool isRounded() const override { return rounded_; }
  ScalarVector<Scalar> solveSingle(const ScalarVector<Scalar>& rhs) const override {
    if constexpr (kRounds) {
      if (!rounded_) {
        if (!ordered_ || !sweepsApply()) return solve(rhs);
        roundFactor();
      }
      return solveRounded(rhs);
    }
    return solve(rhs);
  }

 private:
  void amalgamate(const Amalgamation& amalgamation) {
    cholmod_common& common = llt_.cholmod();
    for (int k = 0; k < 3; ++k) {
      common.nrelax[k] = amalgamation.nrelax[k];
      common.zrelax[k] = amalgamation.zrelax[k];
    }
  }
  void analyse(const ScalarSparse<Scalar>& lower, const Amalgamation& amalgamation) {
    amalgamate(amalgamation);
    {
      const SerialOpenMpRegions serial;
      llt_.analyzePattern(lower);
    }
    // Eigen's wrapper would dereference the missing factor of a failed analysis later.
    throwOnFailure(lower.rows());
  }

  void throwOnFailure(Index unknowns) { throwOnCholmodFailure(llt_.cholmod().status, unknowns); }

  // CHOLMOD's own substitutions, with its OpenMP regions serial and OpenBLAS's threads by size.
  ScalarVector<Scalar> cholmodSolve(const ScalarVector<Scalar>& rhs) const {
    const SerialOpenMpRegions serial;
    const BlasThreads blasThreads(llt_.factorEntries());
    return llt_.solve(rhs);
  }

  // Real factors only: Eigen's std::complex<float> kernels load a scalar as a double from its
  // 4-byte alignment (undefined behaviour, UBSan), and the planar drags that use complex factors
  // take 3-6 ms an update anyway.
  static constexpr bool kRounds = std::is_same_v<Scalar, double>;
  using Single = float;

  // Rounds the factor's values to single precision in place: the k-th Single lands at or before
  // where the k-th Scalar was, so a chunk at a time, read whole before it is written, needs no
  // copy of the factor (and memcpy, no aliasing of the two types). CHOLMOD clears each
  // supernode before it factorises it, so the next factorisation does not care.
  void roundFactor() const {
    const cholmod_factor* factor = llt_.factor();
    const Scalar* values = static_cast<const Scalar*>(factor->x);
    char* target = static_cast<char*>(factor->x);
    constexpr size_t kChunk = 1024;
    Single chunk[kChunk];
    for (size_t start = 0; start < factor->xsize; start += kChunk) {
      const size_t count = std::min(kChunk, factor->xsize - start);
      for (size_t k = 0; k < count; ++k) chunk[k] = static_cast<Single>(values[start + k]);
      std::memcpy(target + start * sizeof(Single), chunk, count * sizeof(Single));
    }
    rounded_ = true;
  }
  ScalarVector<Scalar> solveRounded(const ScalarVector<Scalar>& rhs) const {
    const Index n = rhs.size();
    ScalarVector<Single> ordered(n);
    for (Index k = 0; k < n; ++k) ordered[k] = static_cast<Single>(rhs[ordering_[k]]);
    sweeps_.solveInPlace(*llt_.factor(), static_cast<const Single*>(llt_.factor()->x), ordered);
    ScalarVector<Scalar> solution(n);
    for (Index k = 0; k < n; ++k) solution[ordering_[k]] = static_cast<Scalar>(ordered[k]);
    return solution;
  }

  // The two-thread sweeps read a numeric supernodal LL^H factor of this scalar.
  bool sweepsApply() const {
    const cholmod_factor* factor = llt_.factor();
    const int xtype = std::is_same_v<Scalar, double> ? CHOLMOD_REAL : CHOLMOD_COMPLEX;
    return sweeps_.planned() && factor != nullptr && factor->is_super && factor->is_ll &&
           factor->x != nullptr && factor->xtype == xtype;
  }

  // The lower triangle of P A P^T, (P A P^T)(i, j) = A(ordering[i], ordering[j]), and for each
  // of its entries the entry of `lower` it reads (~index where it reads the conjugate: an entry
  // of the upper triangle).
  void buildOrderedPattern(const ScalarSparse<Scalar>& lower, std::vector<int> ordering) {
    ordering_ = std::move(ordering);
    const int n = static_cast<int>(lower.rows());
    std::vector<int> position(n);
    for (int k = 0; k < n; ++k) position[ordering_[k]] = k;
    const int* outer = lower.outerIndexPtr();
    const int* inner = lower.innerIndexPtr();
    std::vector<int> start(n + 1, 0);
    for (int j = 0; j < n; ++j) {
      for (int k = outer[j]; k < outer[j + 1]; ++k) {
        ++start[std::min(position[inner[k]], position[j]) + 1];
      }
    }
    for (int j = 0; j < n; ++j) start[j + 1] += start[j];
    const int entries = start[n];
    std::vector<std::pair<int, int>> rowAndSource(entries);
    std::vector<int> next(start.begin(), start.end() - 1);
    for (int j = 0; j < n; ++j) {
      for (int k = outer[j]; k < outer[j + 1]; ++k) {
        const int a = position[inner[k]], c = position[j];
        rowAndSource[next[std::min(a, c)]++] = {std::max(a, c), a >= c ? k : ~k};
      }
    }
    orderedLower_ = ScalarSparse<Scalar>(n, n);
    orderedLower_.resizeNonZeros(entries);
    gather_.resize(entries);
    std::copy(start.begin(), start.end(), orderedLower_.outerIndexPtr());
    for (int c = 0; c < n; ++c) {
      std::sort(rowAndSource.begin() + start[c], rowAndSource.begin() + start[c + 1]);
    }
    for (int k = 0; k < entries; ++k) {
      orderedLower_.innerIndexPtr()[k] = rowAndSource[k].first;
      gather_[k] = rowAndSource[k].second;
    }
    gatherOrderedValues(lower);
  }
  void gatherOrderedValues(const ScalarSparse<Scalar>& lower) {
    const Scalar* source = lower.valuePtr();
    Scalar* target = orderedLower_.valuePtr();
    const size_t entries = gather_.size();
    for (size_t k = 0; k < entries; ++k) {
      const int from = gather_[k];
      target[k] = from >= 0 ? source[from] : Eigen::numext::conj(source[~from]);
    }
  }

  SupernodalLlt<Scalar> llt_;
  SupernodalSolve sweeps_;
  // solveSingle rounded the factor's values to Single (roundFactor) since the last factorisation.
  mutable bool rounded_ = false;
  Amalgamation defaults_;  // CHOLMOD's, as cholmod_start set them
  bool ordered_ = false;   // factorising orderedLower_, not the matrix as given
  std::vector<int> ordering_;
  ScalarSparse<Scalar> orderedLower_;
  std::vector<int> gather_;
};
#endif

template <typename Scalar>
std::unique_ptr<Factorization<Scalar>> makeFactorization(bool cholmod) {
#ifdef MOEBIUS_HAVE_CHOLMOD
  if (cholmod) return std::make_unique<CholmodLlt<Scalar>>();
#else
  (void)cholmod;
#endif
  return std::make_unique<EigenLdlt<Scalar>>();
}

class RealCholesky final : public SparseCholesky {
 public:
  RealCholesky(bool cholmod, const char* name)
      : cholmod_(cholmod), factor_(makeFactorization<double>(cholmod)), name_(name) {}
  void analyzePattern(const SparseMatrix& lower) override { factor_->analyzePattern(lower); }
  bool factorize(const SparseMatrix& lower) override { return factor_->factorize(lower); }
  Vector solve(const Vector& rhs) const override { return factor_->solve(rhs); }
  Vector solveSingle(const Vector& rhs) const override { return factor_->solveSingle(rhs); }
  bool isRounded() const override { return factor_->isRounded(); }
  const char* name() const override { return name_; }
  std::unique_ptr<SparseCholesky> emptyCopy() const override {
    return std::make_unique<RealCholesky>(cholmod_, name_);
  }

 private:
  bool cholmod_;
  std::unique_ptr<Factorization<double>> factor_;
  const char* name_;
};

// The real form of a complex n x n matrix A is the 2n x 2n matrix of 2 x 2 blocks
// [Re a, -Im a; Im a, Re a], one per entry a (the Jacobian of z -> a z in real coordinates).
// Residuals holomorphic in complex unknowns stored as (re, im) pairs give normal matrices of
// exactly that form, A = J^H J Hermitian; factorising A costs half the flops and memory of its
// real form. The structure is checked on every factorisation, so any other matrix, or one that
// loses the structure (a non-holomorphic residual, an odd count), takes the real path.
class ComplexStructuredCholesky final : public SparseCholesky {
 public:
  explicit ComplexStructuredCholesky(bool cholmod) : cholmod_(cholmod) {}

  void analyzePattern(const SparseMatrix& lower) override {
    complexMode_ = lower.rows() % 2 == 0 && buildComplexPattern(lower);
    realAnalysed_ = false;
    if (complexMode_) {
      complex_ = makeFactorization<Complex>(cholmod_);
      complex_->analyzePattern(complexLower_);
    } else {
      analyseReal(lower);
    }
  }

  bool factorize(const SparseMatrix& lower) override {
    if (complexMode_ && fillComplexValues(lower)) return complex_->factorize(complexLower_);
    if (complexMode_) {
      // Structure lost for good (a later matrix of the same problem is not complex-structured).
      complexMode_ = false;
      complex_.reset();
    }
    if (!realAnalysed_) analyseReal(lower);
    return real_->factorize(lower);
  }

  Vector solve(const Vector& rhs) const override { return solveIn(rhs, false); }
  Vector solveSingle(const Vector& rhs) const override { return solveIn(rhs, true); }
  bool isRounded() const override {
    return complexMode_ ? complex_->isRounded() : real_ != nullptr && real_->isRounded();
  }

  const char* name() const override {
    if (complexMode_) return cholmod_ ? "cholmod-supernodal-llt-complex" : "eigen-ldlt-complex";
    return cholmod_ ? "cholmod-supernodal-llt" : "eigen-simplicial-ldlt";
  }
  std::unique_ptr<SparseCholesky> emptyCopy() const override {
    return std::make_unique<ComplexStructuredCholesky>(cholmod_);
  }

 private:
  Vector solveIn(const Vector& rhs, bool single) const {
    if (!complexMode_) return single ? real_->solveSingle(rhs) : real_->solve(rhs);
    const Index n = rhs.size() / 2;
    ScalarVector<Complex> packed(n);
    for (Index i = 0; i < n; ++i) packed[i] = Complex(rhs[2 * i], rhs[2 * i + 1]);
    const ScalarVector<Complex> solution =
        single ? complex_->solveSingle(packed) : complex_->solve(packed);
    Vector result(rhs.size());
    for (Index i = 0; i < n; ++i) {
      result[2 * i] = solution[i].real();
      result[2 * i + 1] = solution[i].imag();
    }
    return result;
  }

  void analyseReal(const SparseMatrix& lower) {
    real_ = makeFactorization<double>(cholmod_);
    real_->analyzePattern(lower);
    realAnalysed_ = true;
  }

  // Complex entry (I, J), I >= J, reads the real entries (2I, 2J), (2I+1, 2J), (2I+1, 2J+1)
  // and, off the diagonal, (2I, 2J+1). False when the real pattern lacks any of them.
  bool buildComplexPattern(const SparseMatrix& lower) {
    const Index n = lower.rows() / 2;
    auto find = [&](Index row, Index col) -> Index {
      const int* begin = lower.innerIndexPtr() + lower.outerIndexPtr()[col];
      const int* end = lower.innerIndexPtr() + lower.outerIndexPtr()[col + 1];
      const int* it = std::lower_bound(begin, end, static_cast<int>(row));
      return it != end && *it == row ? it - lower.innerIndexPtr() : -1;
    };
    std::vector<Eigen::Triplet<Complex, int>> pattern;
    sources_.clear();
    Index covered = 0;  // real entries the complex ones read
    for (Index J = 0; J < n; ++J) {
      // Rows of the even column 2J below its diagonal, two per complex row.
      const int* begin = lower.innerIndexPtr() + lower.outerIndexPtr()[2 * J];
      const int* end = lower.innerIndexPtr() + lower.outerIndexPtr()[2 * J + 1];
      Index lastRow = -1;
      for (const int* it = begin; it != end; ++it) {
        const Index I = *it / 2;
        if (I == lastRow) continue;
        lastRow = I;
        Source s;
        s.realReal = find(2 * I, 2 * J);
        s.imagReal = find(2 * I + 1, 2 * J);
        s.imagImag = find(2 * I + 1, 2 * J + 1);
        s.realImag = I == J ? -1 : find(2 * I, 2 * J + 1);
        if (s.realReal < 0 || s.imagReal < 0 || s.imagImag < 0 || (I != J && s.realImag < 0)) {
          return false;
        }
        pattern.emplace_back(static_cast<int>(I), static_cast<int>(J), Complex(1.0, 0.0));
        sources_.push_back(s);
        covered += I == J ? 3 : 4;
      }
    }
    // An entry of an odd column that no complex entry reads (its even twin is absent).
    if (covered != lower.nonZeros()) return false;
    complexLower_ = ScalarSparse<Complex>(n, n);
    complexLower_.setFromTriplets(pattern.begin(), pattern.end());
    complexLower_.makeCompressed();
    // Triplets were added column by column with rows ascending: value k is source k.
    return complexLower_.nonZeros() == static_cast<Index>(sources_.size());
  }

  // Writes A's values from the real form; false when the real form is not one (beyond
  // round-off relative to the largest diagonal entry).
  bool fillComplexValues(const SparseMatrix& lower) {
    const double* v = lower.valuePtr();
    double scale = 0.0;
    for (const Source& s : sources_) scale = std::max(scale, std::abs(v[s.realReal]));
    const double slack = kStructureTolerance * scale;
    Complex* out = complexLower_.valuePtr();
    for (size_t k = 0; k < sources_.size(); ++k) {
      const Source& s = sources_[k];
      const double re = v[s.realReal], im = v[s.imagReal];
      const double otherRe = v[s.imagImag], otherIm = s.realImag < 0 ? 0.0 : -v[s.realImag];
      if (std::abs(re - otherRe) > slack || std::abs(im - otherIm) > slack) return false;
      out[k] = Complex(0.5 * (re + otherRe), 0.5 * (im + otherIm));
    }
    return true;
  }

  struct Source {
    Index realReal, imagReal, imagImag, realImag;
  };
  // Assembly round-off between entries that are equal in exact arithmetic stays far below this.
  static constexpr double kStructureTolerance = 1e-12;

  bool cholmod_;
  bool complexMode_ = false;
  bool realAnalysed_ = false;
  std::vector<Source> sources_;
  ScalarSparse<Complex> complexLower_;
  std::unique_ptr<Factorization<Complex>> complex_;
  std::unique_ptr<Factorization<double>> real_;
};

bool haveCholmod() {
#ifdef MOEBIUS_HAVE_CHOLMOD
  return true;
#else
  return false;
#endif
}

}  // namespace

namespace detail {

int blasThreadsFor(int configured, size_t factorEntries) {
  return factorEntries >= kThreadedBlasEntries ? configured : std::min(configured, 1);
}

int lastBlasThreads() {
#ifdef MOEBIUS_HAVE_CHOLMOD
  return BlasThreads::lastThreads_.load();
#else
  return 0;
#endif
}

}  // namespace detail

std::unique_ptr<SparseCholesky> makeEigenCholesky() {
  return std::make_unique<RealCholesky>(false, "eigen-simplicial-ldlt");
}

std::unique_ptr<SparseCholesky> makeCholmodCholesky() {
  if (!haveCholmod()) return nullptr;
  return std::make_unique<RealCholesky>(true, "cholmod-supernodal-llt");
}

std::unique_ptr<SparseCholesky> makeComplexStructuredCholesky(bool cholmod) {
  return std::make_unique<ComplexStructuredCholesky>(cholmod && haveCholmod());
}

std::unique_ptr<SparseCholesky> makeDefaultCholesky() { return makeComplexStructuredCholesky(); }

}  // namespace moebius
