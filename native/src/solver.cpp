#include "moebius/solver.h"

#include <Eigen/SparseCholesky>
#ifdef MOEBIUS_HAVE_CHOLMOD
#include <Eigen/CholmodSupport>
#endif
#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

namespace moebius {

Index VariableLayout::addNodes(Index count, int size) {
  if (count < 0 || size <= 0) throw InvalidArgumentError("addNodes: bad node count or size");
  const Index first = numNodes();
  for (Index n = 0; n < count; ++n) offsets_.push_back(offsets_.back() + size);
  fixed_.resize(fixed_.size() + count, 0);
  return first;
}

namespace {

class EigenCholesky final : public SparseCholesky {
 public:
  void analyzePattern(const SparseMatrix& lower) override { ldlt_.analyzePattern(lower); }
  bool factorize(const SparseMatrix& lower) override {
    ldlt_.factorize(lower);
    if (ldlt_.info() != Eigen::Success) return false;
    // A definite normal matrix has a positive D; a non-positive pivot means trouble.
    return (ldlt_.vectorD().array() > 0.0).all();
  }
  Vector solve(const Vector& rhs) const override { return ldlt_.solve(rhs); }
  const char* name() const override { return "eigen-simplicial-ldlt"; }

 private:
  Eigen::SimplicialLDLT<SparseMatrix, Eigen::Lower, Eigen::AMDOrdering<int>> ldlt_;
};

constexpr size_t kStallWindow = 10;
constexpr int kFactorizationRetries = 6;
// A chord step longer than this fraction of the previous step asks for a fresh factorisation.
constexpr double kChordContraction = 0.5;

#ifdef MOEBIUS_HAVE_CHOLMOD
// CHOLMOD's supernodal LL^T: dense BLAS kernels on the supernodes, much faster on 3D meshes.
class CholmodCholesky final : public SparseCholesky {
 public:
  // Not positive definite is an expected outcome (the solver adds damping), not a message for
  // stderr inside Blender.
  CholmodCholesky() { llt_.cholmod().print = 0; }
  void analyzePattern(const SparseMatrix& lower) override { llt_.analyzePattern(lower); }
  bool factorize(const SparseMatrix& lower) override {
    llt_.factorize(lower);
    return llt_.info() == Eigen::Success;
  }
  Vector solve(const Vector& rhs) const override { return llt_.solve(rhs); }
  const char* name() const override { return "cholmod-supernodal-llt"; }

 private:
  Eigen::CholmodSupernodalLLT<SparseMatrix, Eigen::Lower> llt_;
};
#endif

double secondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace

std::unique_ptr<SparseCholesky> makeEigenCholesky() { return std::make_unique<EigenCholesky>(); }
std::unique_ptr<SparseCholesky> makeCholmodCholesky() {
#ifdef MOEBIUS_HAVE_CHOLMOD
  return std::make_unique<CholmodCholesky>();
#else
  return nullptr;
#endif
}

std::unique_ptr<SparseCholesky> makeDefaultCholesky() {
  if (auto cholmod = makeCholmodCholesky()) return cholmod;
  return makeEigenCholesky();
}

// Per residual set: the nodes of every block, and for every ordered pair of block positions the
// offset of the row node inside the column node's list of the lower-triangular pattern.
struct SetLayout {
  const ResidualSet* set = nullptr;
  bool isConstraint = false;
  int residuals = 0;
  int nodes = 0;
  int columns = 0;                // sum of node sizes (all blocks of a set share node sizes)
  std::vector<Index> blockNodes;  // numBlocks * nodes
  std::vector<int> pairOffset;    // numBlocks * nodes * nodes, -1 when not stored
};

struct ConstrainedGaussNewton::Impl {
  const LeastSquaresProblem& problem;
  std::unique_ptr<SparseCholesky> cholesky;
  std::vector<Index> freeOffset;  // per node, -1 when fixed
  Index numFree = 0;
  std::vector<SetLayout> sets;
  SparseMatrix normal;  // lower triangle, fixed pattern
  std::vector<Index> diagonalIndex;
  int maxResiduals = 0, maxColumns = 0, maxNodes = 0;
  double setupSeconds = 0.0;
  bool factorizationValid = false;  // the numeric factorisation chord steps may reuse

  Impl(const LeastSquaresProblem& p, std::unique_ptr<SparseCholesky> c)
      : problem(p), cholesky(std::move(c)) {}

  void build();
  // The gradient J^T W r over the free unknowns and, when `withMatrix`, the normal matrix.
  void assemble(const Vector& x, double alpha, Vector& gradient, bool withMatrix = true);
  // J_C(x)^T C(x) over the free unknowns, for the second-order correction.
  void constraintGradient(const Vector& x, Vector& gradient) const;
  // Residual norms at x: sum of squares and L-infinity of the energies, L-infinity of constraints.
  void norms(const Vector& x, double& energy, double& energyLInf, double& constraintLInf,
             double& constraintSquares) const;
};

void ConstrainedGaussNewton::Impl::build() {
  const auto start = std::chrono::steady_clock::now();
  const VariableLayout& layout = problem.layout;
  const Index numNodes = layout.numNodes();
  freeOffset.assign(numNodes, -1);
  numFree = 0;
  for (Index n = 0; n < numNodes; ++n) {
    if (layout.isFixed(n)) continue;
    freeOffset[n] = numFree;
    numFree += layout.nodeSize(n);
  }

  auto addSets = [&](const std::vector<std::unique_ptr<ResidualSet>>& list, bool constraint) {
    for (const auto& set : list) {
      SetLayout s;
      s.set = set.get();
      s.isConstraint = constraint;
      s.residuals = set->residualsPerBlock();
      s.nodes = set->nodesPerBlock();
      const Index blocks = set->numBlocks();
      s.blockNodes.resize(blocks * s.nodes);
      for (Index b = 0; b < blocks; ++b) set->blockNodes(b, &s.blockNodes[b * s.nodes]);
      for (Index node : s.blockNodes) {
        if (node < 0 || node >= numNodes) {
          throw InvalidArgumentError("residual block refers to node " + std::to_string(node) +
                                     " outside the variable layout");
        }
      }
      s.columns = 0;
      if (blocks > 0) {
        for (int p = 0; p < s.nodes; ++p) s.columns += layout.nodeSize(s.blockNodes[p]);
      }
      maxResiduals = std::max(maxResiduals, s.residuals);
      maxColumns = std::max(maxColumns, s.columns);
      maxNodes = std::max(maxNodes, s.nodes);
      sets.push_back(std::move(s));
    }
  };
  addSets(problem.energies, false);
  addSets(problem.constraints, true);

  // Node-level lower pattern: for each free column node, the free row nodes after it.
  std::vector<std::vector<Index>> rowNodes(numNodes);
  for (const SetLayout& s : sets) {
    const Index blocks = s.set->numBlocks();
    for (Index b = 0; b < blocks; ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      for (int p = 0; p < s.nodes; ++p) {
        for (int q = 0; q < s.nodes; ++q) {
          const Index row = nodes[p], col = nodes[q];
          if (row > col && freeOffset[row] >= 0 && freeOffset[col] >= 0) {
            rowNodes[col].push_back(row);
          }
        }
      }
    }
  }
  for (Index n = 0; n < numNodes; ++n) {
    auto& rows = rowNodes[n];
    std::sort(rows.begin(), rows.end());
    rows.erase(std::unique(rows.begin(), rows.end()), rows.end());
  }

  // Scalar CSC of the lower triangle: column j of node b holds rows j.. of b, then each row node.
  std::vector<int> colPtr(numFree + 1, 0);
  std::vector<int> rowIdx;
  std::vector<std::vector<int>> rowNodePrefix(numNodes);
  for (Index b = 0; b < numNodes; ++b) {
    if (freeOffset[b] < 0) continue;
    const int size = layout.nodeSize(b);
    auto& prefix = rowNodePrefix[b];
    prefix.resize(rowNodes[b].size());
    int below = 0;
    for (size_t r = 0; r < rowNodes[b].size(); ++r) {
      prefix[r] = below;
      below += layout.nodeSize(rowNodes[b][r]);
    }
    for (int j = 0; j < size; ++j) {
      const Index col = freeOffset[b] + j;
      for (int r = j; r < size; ++r) rowIdx.push_back(static_cast<int>(freeOffset[b] + r));
      for (Index rowNode : rowNodes[b]) {
        for (int r = 0; r < layout.nodeSize(rowNode); ++r) {
          rowIdx.push_back(static_cast<int>(freeOffset[rowNode] + r));
        }
      }
      colPtr[col + 1] = static_cast<int>(rowIdx.size());
    }
  }
  if (rowIdx.size() > static_cast<size_t>(std::numeric_limits<int>::max())) {
    throw InvalidArgumentError("the normal matrix is too large for 32-bit indices");
  }
  normal = SparseMatrix(numFree, numFree);
  normal.resizeNonZeros(static_cast<Index>(rowIdx.size()));
  std::copy(colPtr.begin(), colPtr.end(), normal.outerIndexPtr());
  std::copy(rowIdx.begin(), rowIdx.end(), normal.innerIndexPtr());
  std::fill(normal.valuePtr(), normal.valuePtr() + rowIdx.size(), 0.0);
  diagonalIndex.resize(numFree);
  for (Index c = 0; c < numFree; ++c) diagonalIndex[c] = colPtr[c];

  // Per block pair offsets into the column node's row list.
  for (SetLayout& s : sets) {
    const Index blocks = s.set->numBlocks();
    s.pairOffset.assign(blocks * s.nodes * s.nodes, -1);
    for (Index b = 0; b < blocks; ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      for (int p = 0; p < s.nodes; ++p) {
        for (int q = 0; q < s.nodes; ++q) {
          const Index row = nodes[p], col = nodes[q];
          if (row < col || freeOffset[row] < 0 || freeOffset[col] < 0) continue;
          int offset = 0;
          if (row > col) {
            const auto& rows = rowNodes[col];
            const auto it = std::lower_bound(rows.begin(), rows.end(), row);
            offset = rowNodePrefix[col][it - rows.begin()];
          }
          s.pairOffset[(b * s.nodes + p) * s.nodes + q] = offset;
        }
      }
    }
  }
  // Nothing to factorise when every variable is fixed (back ends reject empty matrices).
  if (numFree > 0) cholesky->analyzePattern(normal);
  setupSeconds = secondsSince(start);
}

void ConstrainedGaussNewton::Impl::assemble(const Vector& x, double alpha, Vector& gradient,
                                            bool withMatrix) {
  const VariableLayout& layout = problem.layout;
  double* values = normal.valuePtr();
  const int* colPtr = normal.outerIndexPtr();
  if (withMatrix) std::fill(values, values + normal.nonZeros(), 0.0);
  gradient.setZero(numFree);
  std::vector<double> residual(maxResiduals), jacobian(maxResiduals * maxColumns);
  std::vector<int> columnStart(maxNodes + 1), sizes(maxNodes);
  for (const SetLayout& s : sets) {
    const double weight = s.isConstraint ? 1.0 : alpha * alpha;
    const Index blocks = s.set->numBlocks();
    const int R = s.residuals, K = s.columns;
    for (Index b = 0; b < blocks; ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      s.set->evaluate(b, x, residual.data(), jacobian.data());
      columnStart[0] = 0;
      for (int p = 0; p < s.nodes; ++p) {
        sizes[p] = layout.nodeSize(nodes[p]);
        columnStart[p + 1] = columnStart[p] + sizes[p];
      }
      for (int p = 0; p < s.nodes; ++p) {
        const Index rowBase = freeOffset[nodes[p]];
        if (rowBase < 0) continue;
        for (int r = 0; r < sizes[p]; ++r) {
          double sum = 0.0;
          for (int k = 0; k < R; ++k) sum += jacobian[k * K + columnStart[p] + r] * residual[k];
          gradient[rowBase + r] += weight * sum;
        }
        if (!withMatrix) continue;
        for (int q = 0; q < s.nodes; ++q) {
          const int offset = s.pairOffset[(b * s.nodes + p) * s.nodes + q];
          if (offset < 0) continue;
          const bool diagonal = nodes[p] == nodes[q];
          const Index colBase = freeOffset[nodes[q]];
          for (int j = 0; j < sizes[q]; ++j) {
            const int column = colPtr[colBase + j];
            const int firstRow = diagonal ? j : 0;
            // Row node entries start after the diagonal node's rows j..size-1 in this column.
            const int start = diagonal ? column - j : column + (sizes[q] - j) + offset;
            for (int r = firstRow; r < sizes[p]; ++r) {
              double sum = 0.0;
              for (int k = 0; k < R; ++k) {
                sum += jacobian[k * K + columnStart[p] + r] * jacobian[k * K + columnStart[q] + j];
              }
              values[start + r] += weight * sum;
            }
          }
        }
      }
    }
  }
}

void ConstrainedGaussNewton::Impl::constraintGradient(const Vector& x, Vector& gradient) const {
  const VariableLayout& layout = problem.layout;
  gradient.setZero(numFree);
  std::vector<double> residual(maxResiduals), jacobian(maxResiduals * maxColumns);
  for (const SetLayout& s : sets) {
    if (!s.isConstraint) continue;
    const int R = s.residuals, K = s.columns;
    for (Index b = 0; b < s.set->numBlocks(); ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      s.set->evaluate(b, x, residual.data(), jacobian.data());
      int column = 0;
      for (int p = 0; p < s.nodes; ++p) {
        const int size = layout.nodeSize(nodes[p]);
        const Index rowBase = freeOffset[nodes[p]];
        if (rowBase >= 0) {
          for (int r = 0; r < size; ++r) {
            double sum = 0.0;
            for (int k = 0; k < R; ++k) sum += jacobian[k * K + column + r] * residual[k];
            gradient[rowBase + r] += sum;
          }
        }
        column += size;
      }
    }
  }
}

void ConstrainedGaussNewton::Impl::norms(const Vector& x, double& energy, double& energyLInf,
                                         double& constraintLInf, double& constraintSquares) const {
  constraintSquares = 0.0;
  energy = 0.0;
  energyLInf = 0.0;
  constraintLInf = 0.0;
  for (const SetLayout& s : sets) {
    const Index blocks = s.set->numBlocks();
    double sumSquares = 0.0, maxAbs = 0.0;
    // Threads only pay off on big sets; on small ones their start-up dominates.
#pragma omp parallel reduction(+ : sumSquares) reduction(max : maxAbs) if (blocks > 50000)
    {
      std::vector<double> residual(s.residuals);
#pragma omp for schedule(static)
      for (Index b = 0; b < blocks; ++b) {
        s.set->evaluate(b, x, residual.data(), nullptr);
        for (double value : residual) {
          // NaN must win the maximum so a broken step is never accepted.
          const double magnitude =
              std::isnan(value) ? std::numeric_limits<double>::infinity() : std::abs(value);
          sumSquares += value * value;
          maxAbs = std::max(maxAbs, magnitude);
        }
      }
    }
    if (s.isConstraint) {
      constraintLInf = std::max(constraintLInf, maxAbs);
      constraintSquares += sumSquares;
    } else {
      energy += sumSquares;
      energyLInf = std::max(energyLInf, maxAbs);
    }
  }
}

ConstrainedGaussNewton::ConstrainedGaussNewton(const LeastSquaresProblem& problem,
                                               GaussNewtonOptions options,
                                               std::unique_ptr<SparseCholesky> cholesky)
    : problem_(problem),
      options_(options),
      impl_(
          std::make_unique<Impl>(problem, cholesky ? std::move(cholesky) : makeDefaultCholesky())) {
  impl_->build();
}

ConstrainedGaussNewton::~ConstrainedGaussNewton() = default;

Index ConstrainedGaussNewton::numFreeVariables() const { return impl_->numFree; }

IterationReport ConstrainedGaussNewton::evaluate(const Vector& x) const {
  IterationReport report;
  double constraintSquares = 0.0;
  impl_->norms(x, report.energy, report.energyLInf, report.constraintLInf, constraintSquares);
  return report;
}

SolveReport ConstrainedGaussNewton::solve(Vector& x, const ProgressCallback& progress) {
  const auto start = std::chrono::steady_clock::now();
  const VariableLayout& layout = problem_.layout;
  if (x.size() != layout.numVariables()) {
    throw InvalidArgumentError("solve: x has " + std::to_string(x.size()) +
                               " entries, the layout has " + std::to_string(layout.numVariables()));
  }
  SolveReport report;
  report.setupSeconds = impl_->setupSeconds;
  const bool hasEnergy = !problem_.energies.empty();
  bool constrained = false;
  for (const auto& set : problem_.constraints) constrained = constrained || set->numBlocks() > 0;
  const double tolerance = options_.constraintTolerance;

  double energy, energyLInf, constraintLInf, constraintSquares;
  impl_->norms(x, energy, energyLInf, constraintLInf, constraintSquares);
  double alpha = options_.alpha0;
  auto merit = [&](double eLInf, double cLInf) { return std::max(alpha * eLInf, cLInf); };
  auto objective = [&](double e, double cSquares) { return alpha * alpha * e + cSquares; };

  // Scatter between the full vector and the free unknowns.
  std::vector<Index> freeToFull(impl_->numFree);
  for (Index n = 0; n < layout.numNodes(); ++n) {
    const Index base = impl_->freeOffset[n];
    if (base < 0) continue;
    for (int r = 0; r < layout.nodeSize(n); ++r) freeToFull[base + r] = layout.offset(n) + r;
  }

  Vector gradient, trial;
  const double beta2 = options_.beta * options_.beta;
  // Extra damping, Levenberg-Marquardt style: grows when the line search had to cut the step
  // hard (the linear model was poor) and shrinks back when full steps work again.
  double damping = 0.0;
  double previousStep = std::numeric_limits<double>::infinity();
  for (int iteration = 1; iteration <= options_.maxIterations; ++iteration) {
    if (impl_->numFree == 0) {
      report.converged = constraintLInf <= tolerance;
      break;
    }
    if (constraintLInf <= tolerance && !hasEnergy) {
      report.converged = true;
      break;
    }
    const bool chord = options_.chordSteps && impl_->factorizationValid;
    if (chord) {
      impl_->assemble(x, alpha, gradient, false);
    } else {
      impl_->assemble(x, alpha, gradient);
      double* values = impl_->normal.valuePtr();
      for (Index c = 0; c < impl_->numFree; ++c) {
        values[impl_->diagonalIndex[c]] += beta2 + damping;
      }
      // Round-off can make a barely definite normal matrix fail; more damping makes it definite.
      bool factorized = impl_->cholesky->factorize(impl_->normal);
      for (int retry = 0; !factorized && retry < kFactorizationRetries; ++retry) {
        const double extra = std::max(damping * 9.0, options_.dampingStart * 1e4);
        for (Index c = 0; c < impl_->numFree; ++c) values[impl_->diagonalIndex[c]] += extra;
        damping += extra;
        factorized = impl_->cholesky->factorize(impl_->normal);
      }
      impl_->factorizationValid = factorized;
      if (!factorized) {
        report.factorizationFailed = true;
        break;
      }
    }
    const Vector step = impl_->cholesky->solve(-gradient);

    IterationReport it;
    it.iteration = iteration;
    it.alpha = alpha;
    const double merit0 = merit(energyLInf, constraintLInf);
    const double objective0 = objective(energy, constraintSquares);
    double eta = 1.0;
    bool accepted = false;
    bool usedCorrection = false;
    double trialEnergy = 0, trialELInf = 0, trialCLInf = 0, trialCSquares = 0;
    // The paper's L-infinity test alone rejects every descent step while the largest residual
    // cannot move (next to a pin, say), so a drop of the Gauss-Newton objective also counts.
    auto improves = [&] {
      impl_->norms(trial, trialEnergy, trialELInf, trialCLInf, trialCSquares);
      return merit(trialELInf, trialCLInf) < merit0 ||
             objective(trialEnergy, trialCSquares) < objective0;
    };
    Vector correction;
    while (eta >= options_.minStep) {
      trial = x;
      for (Index c = 0; c < impl_->numFree; ++c) trial[freeToFull[c]] += eta * step[c];
      if (improves()) {
        accepted = true;
        break;
      }
      if (eta == 1.0 && !problem_.constraints.empty()) {
        // Second-order correction: a full step along curved constraints leaves them by the
        // square of its length; one more solve with the same factorisation brings it back.
        impl_->constraintGradient(trial, correction);
        const Vector back = impl_->cholesky->solve(-correction);
        for (Index c = 0; c < impl_->numFree; ++c) trial[freeToFull[c]] += back[c];
        if (improves()) {
          accepted = true;
          usedCorrection = true;
          break;
        }
      }
      eta *= 0.5;
    }
    if (chord && (!accepted || eta < 1.0)) {
      // The old matrix no longer models the problem here: redo the iteration with a fresh one.
      impl_->factorizationValid = false;
      --iteration;
      continue;
    }
    const double stepLength = eta * step.lpNorm<Eigen::Infinity>();
    if (chord) {
      // A full chord step: the damping stays as it was. Steps that do not shrink fast enough
      // mean the old matrix models the problem poorly: a fresh one next time.
      if (stepLength > kChordContraction * previousStep) {
        impl_->factorizationValid = false;
      }
    } else if (!accepted || eta < options_.dampingTrigger) {
      damping = damping > 0.0 ? damping * 10.0 : options_.dampingStart;
    } else if (eta == 1.0) {
      damping = damping > options_.dampingStart ? damping * 0.1 : 0.0;
    }
    it.damping = damping;
    if (accepted) previousStep = stepLength;
    const double previousEnergy = energy;
    if (accepted) {
      if (usedCorrection) it.stepLInf = (trial - x).lpNorm<Eigen::Infinity>();
      x.swap(trial);
      energy = trialEnergy;
      energyLInf = trialELInf;
      constraintLInf = trialCLInf;
      constraintSquares = trialCSquares;
      it.eta = eta;
      if (!usedCorrection) it.stepLInf = stepLength;
      it.corrected = usedCorrection;
    }
    it.energy = energy;
    it.energyLInf = energyLInf;
    it.constraintLInf = constraintLInf;
    it.merit = merit(energyLInf, constraintLInf);
    it.objective = objective(energy, constraintSquares);
    report.history.push_back(it);
    report.iterations = iteration;
    if (progress && !progress(it)) {
      report.cancelled = true;
      break;
    }
    if (constraintLInf <= tolerance) {
      // Without constraints the energy change alone stops too early on flat minima: the step
      // decides, so warm and cold starts end at the same minimiser.
      const bool stationary =
          !accepted || it.stepLInf <= options_.stepTolerance ||
          (constrained && std::abs(previousEnergy - energy) <=
                              options_.energyTolerance * std::max(previousEnergy, 1e-300));
      if (stationary) {
        report.converged = true;
        break;
      }
    } else if (alpha <= options_.alphaMin) {
      // At the smallest energy weight only the constraints drive the steps: no step, or no
      // real progress over a stretch of iterations, means they cannot be met from here.
      const size_t n = report.history.size();
      const bool stalled =
          n > kStallWindow && report.history[n - 1 - kStallWindow].alpha <= options_.alphaMin &&
          constraintLInf > 0.99 * report.history[n - 1 - kStallWindow].constraintLInf;
      if (!accepted || stalled) break;
    }
    // The weight falls so that the iterates settle on the constraints; without constraints it
    // stays, so the iterates converge to the energy's minimiser whatever the start.
    if (constrained) alpha = std::max(alpha * options_.alphaDecay, options_.alphaMin);
  }
  report.energy = energy;
  report.maxConstraintError = constraintLInf;
  report.solveSeconds = secondsSince(start);
  return report;
}

double jacobianError(const ResidualSet& set, const VariableLayout& layout, const Vector& x,
                     double h) {
  const int R = set.residualsPerBlock(), N = set.nodesPerBlock();
  std::vector<Index> nodes(N);
  double worst = 0.0;
  Vector probe = x;
  for (Index b = 0; b < set.numBlocks(); ++b) {
    set.blockNodes(b, nodes.data());
    int K = 0;
    for (Index node : nodes) K += layout.nodeSize(node);
    std::vector<double> residual(R), plus(R), minus(R), jacobian(R * K);
    set.evaluate(b, x, residual.data(), jacobian.data());
    int column = 0;
    for (Index node : nodes) {
      for (int r = 0; r < layout.nodeSize(node); ++r, ++column) {
        const Index at = layout.offset(node) + r;
        probe[at] = x[at] + h;
        set.evaluate(b, probe, plus.data(), nullptr);
        probe[at] = x[at] - h;
        set.evaluate(b, probe, minus.data(), nullptr);
        probe[at] = x[at];
        for (int k = 0; k < R; ++k) {
          const double numeric = (plus[k] - minus[k]) / (2.0 * h);
          worst = std::max(worst, std::abs(numeric - jacobian[k * K + column]));
        }
      }
    }
  }
  return worst;
}

}  // namespace moebius
