#include "moebius/solver.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <limits>
#include <string>
#include <type_traits>
#include <utility>

namespace moebius {

Index VariableLayout::addNodes(Index count, int size) {
  if (count < 0 || size <= 0) throw InvalidArgumentError("addNodes: bad node count or size");
  const Index first = numNodes();
  for (Index n = 0; n < count; ++n) offsets_.push_back(offsets_.back() + size);
  fixed_.resize(fixed_.size() + count, 0);
  eliminated_.resize(eliminated_.size() + count, 0);
  damping_.resize(damping_.size() + count, 0.0);
  return first;
}

void VariableLayout::damp(Index node, double weight) {
  if (!(weight >= 0.0) || !std::isfinite(weight)) {
    throw InvalidArgumentError("damp: node " + std::to_string(node) + " given weight " +
                               std::to_string(weight) + " (must be finite and >= 0)");
  }
  damping_[node] = weight;
}

namespace {

constexpr size_t kStallWindow = 10;
// A step is on the geometric tail when it differs from alphaDecay^2 times the last one by at
// most this fraction of its length (direction and ratio both).
constexpr double kTailDeviation = 0.1;
constexpr int kFactorizationRetries = 6;
// An energy weight below this fraction of beta moves the energy by at most its square of a
// Newton step (the proximity term outweighs it), summed over all later halvings 4/3 of that:
// once the constraints are met, later iterations only polish them.
constexpr double kFrozenEnergyWeight = 0.1;
// A chord step longer than this fraction of the previous step asks for a fresh factorisation.
constexpr double kChordContraction = 0.5;
// A full chord step has to lower the objective by this fraction of what its model predicts...
constexpr double kChordAgreement = 0.5;
// ...unless the prediction is this small against the objective (round-off near convergence).
constexpr double kChordRoundOff = 1e-10;
// Relative change of the objective within its round-off (a sum over all residuals).
constexpr double kObjectiveRoundOff = 1e-13;
// Conjugate-gradient chord steps refactorise after this many solves with the kept factor beyond
// each step's first: about two factorisations' cost on bench_drag's 10k-face and 32k-quad
// meshes (a solve 11 ms against 190 ms, 0.2 s against 3.3 s), spread over many updates
// instead of one freeze.
constexpr int kKrylovSolvesPerFactorization = 32;
// KKT end phase (GaussNewtonOptions::kktEndPoint). The difference step of the curvature, relative
// to each node's norm: round-off of 1e-13 of the curvature for bilinear residuals.
constexpr double kCurvatureStep = 1e-3;
// Conjugate-gradient iterations on the multipliers per SQP step, at most; they stop once the
// step changes by this fraction (or, on a curved model, by less than the iterate's round-off).
constexpr int kKktMultiplierUpdates = 30;
constexpr double kKktMultiplierTolerance = 1e-4;
// Proximal weight of the multipliers' change (against the Schur complement's scale: its
// eigenvalues lie below 1 on a Gauss-Newton matrix): it keeps the weakly determined constraint
// directions' multipliers from jumping to the model's exact ones, which slowed the steps to a
// linear halving on a pinned sphere (12 steps; 17 at 1e-10, and with none they wander off after 13;
// woody MC and IAP take 11 and 10 steps at 1e-5 to 1e-4, 34 and 38 at 1e-2).
constexpr double kKktMultiplierProximity = 1e-4;
// SQP steps per phase at most: near a regular KKT point they converge in 7 to 13 (disc, spot,
// cow, a sphere, woody after a few Gauss-Newton steps while its curved matrices are not yet
// definite).
constexpr int kKktSteps = 120;
// A step that takes the constraint error above this multiple of kktStart, or above the cap, is
// rejected (and retried with 100 times the damping); this many rejections abandon the phase.
// Woody's first steps from 1e-4 leave the constraints by 0.17 (MC) and 0.10 (IAP) on their way
// to minimisers with 31 % and 94 % of the path's energy. From 3e-2 a pulled sphere_1k's steps
// reach 1.2 and converge, while a random pull of a disc (DeformPlanarTest.
// AnAbandonedEndPhaseLeavesThePathsEnd) wandered at errors of 2 to 130 for 22 steps with no cap;
// capped at 1, the sphere from 0.1 gave up (31 -> 40 iterations).
constexpr double kKktConstraintGrowth = 1e4;
constexpr double kKktConstraintCap = 10.0;
constexpr int kKktRejections = 3;
// Steps that shrink by less than this ratio, this many times in a row, abandon the phase: a
// damped model that creeps along a flat direction; so do this many steps in a row none shorter
// than the shortest before them: steps that wander at one length (a CV deformer's MC after
// contradictory targets, its constraint error between 1e-4 and 3e-3 for 66 steps). Converging
// steps can zig-zag longer than that: a pinned sphere's ED MC alternated 1e-3 and 1e-2 for 7
// steps before it converged in 18.
constexpr double kKktSlowRatio = 0.9;
constexpr int kKktSlowSteps = 5;
constexpr int kKktWanderSteps = 10;
// Converged: constraints met and a step below this fraction of the iterate's size, or one that
// no longer halves and is below this fraction of the phase's first step (round-off's floor:
// quad_band_1600's exact MC steps fell quadratically from 2e-2 to 3e-11, 1.5e-9 of the first,
// and at 1e-9 the phase wandered there for 15 steps and gave up).
constexpr double kKktRoundOff = 1e-13;
constexpr double kKktStepTolerance = 1e-8;
// Two curved steps in a row each below this fraction of the one before: the rate is quadratic,
// and the next step would be about step^3 / previous^2; below round-off, the iterate is where
// the phase would end one factorisation later (spot_pull ED MC: steps 1.1e-6, 3.7e-11 -> 4.5e-20).
constexpr double kKktQuadraticRatio = 0.1;
// Damping of a curved matrix that is not definite, relative to its largest diagonal entry.
constexpr double kKktDampingStart = 1e-8;
constexpr double kKktDampingEnd = 1e-4;
// The Lagrangian's gradient, against the larger of its two parts, at a KKT point.
constexpr double kKktStationarity = 1e-8;

double secondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

template <int N>
using Size = std::integral_constant<int, N>;

// kernel(Size<R>, Size<K>) for a set of blocks of R residuals and K columns: fixed sizes for the
// sets the deformation problems use ((4, 14), (4, 8), (4, 18), (1, 4), (1, 8) in space; (2, 10),
// (2, 8), (2, 4), (1, 2) in the plane), Eigen::Dynamic for any other.
template <typename Kernel>
void withBlockSizes(int residuals, int columns, const Kernel& kernel) {
  const auto is = [&](int r, int k) { return residuals == r && columns == k; };
  if (is(4, 14)) return kernel(Size<4>{}, Size<14>{});
  if (is(4, 8)) return kernel(Size<4>{}, Size<8>{});
  if (is(4, 18)) return kernel(Size<4>{}, Size<18>{});
  if (is(1, 4)) return kernel(Size<1>{}, Size<4>{});
  if (is(1, 8)) return kernel(Size<1>{}, Size<8>{});
  if (is(2, 10)) return kernel(Size<2>{}, Size<10>{});
  if (is(2, 8)) return kernel(Size<2>{}, Size<8>{});
  if (is(2, 4)) return kernel(Size<2>{}, Size<4>{});
  if (is(1, 2)) return kernel(Size<1>{}, Size<2>{});
  kernel(Size<Eigen::Dynamic>{}, Size<Eigen::Dynamic>{});
}

}  // namespace

// Per residual set: the nodes of every block, and for every ordered pair of block positions the
// offset of the row node inside the column node's list of the lower-triangular pattern.
struct SetLayout {
  const ResidualSet* set = nullptr;
  bool isConstraint = false;
  int residuals = 0;
  int nodes = 0;
  int columns = 0;                // sum of node sizes (all blocks of a set share node sizes)
  Index firstRow = 0;             // its first residual among all sets' (energies first)
  std::vector<Index> blockNodes;  // numBlocks * nodes
  std::vector<int> pairOffset;    // numBlocks * nodes * nodes, -1 when not stored
  // Same indexing: for a kept row node and an eliminated column node, the start of their
  // coupling block in Impl::coupling (-1 otherwise); empty when the set has no eliminated node.
  std::vector<Index> couplingOffset;
  // Per block its R x K Jacobian from the last assemble(keepJacobians): conjugate-gradient
  // chord steps only (empty until then, and after releaseFactorization).
  std::vector<double> jacobians;
};

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// A node solved for through the Schur complement, with the kept nodes it shares blocks with.
struct EliminatedNode {
  int size = 0;
  Index freeBase = 0;                // its first free unknown (after all kept ones)
  std::vector<Index> neighbours;     // kept nodes, ascending
  std::vector<Index> couplingStart;  // per neighbour: its row-major size(n) x size block
  Index blockStart = 0;              // its size x size block in eliminatedBlocks / inverses
  std::vector<int> pairOffset;       // neighbours^2, (row a, column b) for a >= b, else -1
};

struct ConstrainedGaussNewton::Impl {
  const LeastSquaresProblem& problem;
  std::unique_ptr<SparseCholesky> cholesky;
  std::vector<Index> freeOffset;  // per node, -1 when fixed; kept nodes first, then eliminated
  Index numFree = 0;
  Index numKept = 0;  // free unknowns in the sparse factorisation
  std::vector<SetLayout> sets;
  SparseMatrix normal;  // lower triangle over the kept unknowns, fixed pattern
  std::vector<Index> diagonalIndex;
  // (index into normal's values / into eliminatedBlocks, weight^2) per damped diagonal entry.
  std::vector<std::pair<Index, double>> keptDamping, eliminatedDamping;
  std::vector<EliminatedNode> eliminated;
  std::vector<Index> eliminatedIndex;    // per node, its entry in `eliminated` or -1
  std::vector<double> coupling;          // N_{kept, eliminated} blocks
  std::vector<double> eliminatedBlocks;  // N_{e, e} blocks as assembled
  std::vector<double> inverses;          // (N_{e, e} + shift)^-1 of the last factorisation
  std::vector<double> keptValues;        // N_{kept, kept} as assembled, before the complement
  Vector gaugeDiagonal;                  // per free unknown, the layout's damping weight^2
  double appliedShift = 0.0;             // diagonal shift already in `normal` (no elimination)
  bool freshlyAssembled = false;         // `normal` holds the assembly, not yet a complement
  int maxResiduals = 0, maxColumns = 0, maxNodes = 0;
  Index numRows = 0;  // residuals of all sets, in SetLayout::firstRow order
  double setupSeconds = 0.0;
  bool factorizationValid = false;  // the numeric factorisation chord steps may reuse
  int factorizations = 0;           // numeric factorisations so far
  // GaussNewtonOptions::chordSubspaceSize: orthonormal right-hand sides and their solves, on
  // the factorisation counted subspaceFactorization.
  std::vector<Vector> subspaceRhs, subspaceSolves;
  int subspaceFactorization = -1;
  bool analysed = false;                     // `cholesky` holds the pattern's analysis
  double factorizedAlpha = 0.0;              // the energy weight of that factorisation
  double fastestFactorizationSeconds = 0.0;  // of the numeric factorisations so far
  int krylovSolves = 0;    // solves with the factorisation past each chord step's first
  int chordsAccepted = 0;  // chord steps taken on it
  // A plain chord step on it failed or contracted too slowly: later chord steps on it go to
  // conjugate gradients at once (GaussNewtonOptions::chordKrylovIterations).
  bool krylovNext = false;
  // Conjugate gradients failed on a factorisation that had taken no chord step: plain chord
  // steps alone until one is taken, so a problem where chords keep failing (suzanne's polygon
  // constraints) does not pay for the iterations on every update.
  bool krylovSuspended = false;
  // Where the last solve stopped short of convergence, for a solve that resumes it.
  bool resumable = false;
  double resumeAlpha = 0.0, resumeDamping = 0.0;
  // The last solve ended with a usable weight in resumeAlpha (trackingAlphaFloor starts there).
  bool trackable = false;
  bool tracked = false;  // the last solve tracked (GaussNewtonOptions::trackingAlphaFloor)
  // The last accepted step, against which a resumed run judges its first chord step.
  double resumeStep = std::numeric_limits<double>::infinity();
  // (alpha, constraint error) of the last kStallWindow + 1 iterations, over resumed runs too.
  std::deque<std::pair<double, double>> recent;
  // The last full step (x before minus after, all variables; empty after any other step) and
  // whether it was alphaDecay^2 times the one before: the tail of the path, over resumed runs.
  Vector tailStep;
  bool tailRatioHeld = false;
  // The SQP end phase (GaussNewtonOptions::kktEndPoint), over resumed runs too.
  struct KktPhase {
    bool active = false;
    bool abandoned = false;  // gave up: the path goes on to its own end
    double alpha = 0.0;      // its fixed energy weight
    Vector multipliers;      // #numRows, the constraint rows' Lagrange multipliers
    Vector start;            // x where it began, and the path's weight there
    double startAlpha = 0.0;
    double startConstraintError = 0.0;
    // Where a solve stopped inside the phase whose iterate was farther from the constraints than
    // the start: the caller got the start, and a resumed solve goes on from here (else empty).
    Vector stoppedAt;
    bool startConverged = false;  // the path would have ended there
    double damping = 0.0;         // relative to the largest diagonal entry of the matrix
    int rejections = 0;
    // The last step's model: damped (or Gauss-Newton after curved ones), and the Lagrangian's
    // gradient at its start against the larger of its two parts (0 at a KKT point).
    bool damped = false;
    bool newton = false;  // the last step's model was the curved one, undamped
    double stationarity = 0.0;
    double firstStep = 0.0;
    double previousStep = std::numeric_limits<double>::infinity();
    bool previousQuadratic = false;  // the last accepted step was a quadratic-rate one
    int steps = 0;
    int acceptedSteps = 0;
    int slowSteps = 0;
    double shortestStep = std::numeric_limits<double>::infinity();
    int stepsSinceShortest = 0;
    bool curvedFailed = false;  // the last step's curved matrix was not definite
  } kkt;

  Impl(const LeastSquaresProblem& p, std::unique_ptr<SparseCholesky> c)
      : problem(p), cholesky(std::move(c)) {}

  bool kept(Index node) const { return freeOffset[node] >= 0 && eliminatedIndex[node] < 0; }
  // Index into normal's values of row 0 of row node block (`offset` in column node `colNode`'s
  // list, `diagonal` when the two are one node) in column j of colNode: add the row.
  int valueStart(Index colNode, int j, int offset, bool diagonal) const {
    const int column = normal.outerIndexPtr()[freeOffset[colNode] + j];
    // Row node entries start after the diagonal node's rows j..size-1 in this column.
    return diagonal ? column - j : column + (problem.layout.nodeSize(colNode) - j) + offset;
  }
  void build();
  // The back end's analysis of the normal matrix's pattern (once, or again after a release).
  void analyse();
  // solveStep(rhs, single) through the span of the kept factorisation's last `size` solves
  // (GaussNewtonOptions::chordSubspaceSize); `reused` tells whether it took no substitution.
  Vector chordSolve(const Vector& rhs, bool single, int size, double tolerance, bool& reused);
  // The gradient J^T W r over the free unknowns and, when `withMatrix`, the normal matrix.
  // `keepJacobians` (without the matrix) stores every block's Jacobian for applyNormal.
  // `curvature` (#numRows, or null): the matrix also gets sum_k curvature_k Hess r_k, the
  // Newton matrix of a Lagrangian with these residual weights.
  void assemble(const Vector& x, double alpha, Vector& gradient, bool withMatrix = true,
                bool keepJacobians = false, const Vector* curvature = nullptr);
  // assemble()'s part for set s with its weight (R residuals, K columns; Eigen::Dynamic for any).
  template <int R, int K>
  void assembleSet(SetLayout& s, const Vector& x, double weight, Vector& gradient, bool withMatrix,
                   bool keepJacobians, const Vector* curvature);
  // All residuals at x (#numRows, SetLayout::firstRow order).
  void residuals(const Vector& x, Vector& out) const;
  // With the Jacobians the last assemble(keepJacobians) stored: out (#numRows) = J_C v on the
  // constraint rows, 0 on the energy rows...
  void constraintProduct(const Vector& v, Vector& out) const;
  // ...and out (#numFree) += J_C^T c, reading c's constraint rows.
  void addConstraintTransposed(const Vector& c, Vector& out) const;
  // Squared Frobenius norms of the stored energy and constraint Jacobians (free columns).
  void jacobianNorms(double& energySquares, double& constraintSquares) const;
  // Adds `shift` to the diagonal of the assembled normal matrix, forms the Schur complement of
  // the eliminated nodes and factorises it; false when not positive definite.
  bool factorize(double shift);
  // The layout's per-node damping (VariableLayout::damp) on the freshly zeroed diagonals.
  void addGaugeDamping(double* values);
  // Subtracts eliminated node e's part of the Schur complement from the kept values and keeps
  // (N_ee + shift)^-1; false when that block is not positive definite. E: e's size, or Dynamic.
  template <int E>
  bool complementNode(const EliminatedNode& e, double shift, double* values);
  // The step D with N D = -gradient, through the last factorisation.
  // `single`: with the factor rounded to single precision (SparseCholesky::solveSingle).
  Vector solveStep(const Vector& gradient, bool single = false) const;
  // Adds N_ke N_ee^-1 g_e of eliminated node e to the reduced right-hand side.
  template <int E>
  void reduceNode(const EliminatedNode& e, const Vector& gradient, Vector& reduced) const;
  // e's part of the step from the kept part: -N_ee^-1 (g_e + N_ek D_k).
  template <int E>
  void backSubstituteNode(const EliminatedNode& e, const Vector& gradient, Vector& step) const;
  // out = (J^T W J + gauge damping + shift) v over the free unknowns, with the Jacobians the
  // last assemble(keepJacobians) stored and the energies weighted alpha^2: the matrix a
  // factorisation there would factorise, without forming it.
  void applyNormal(double alpha, double shift, const Vector& v, Vector& out) const;
  // out += weight J^T J v over the blocks of set s (R residuals, K columns; Eigen::Dynamic for
  // any).
  template <int R, int K>
  void applySet(const SetLayout& s, double weight, const Vector& v, Vector& out) const;
  // The step with that matrix's D = -gradient by conjugate gradients preconditioned by the
  // kept factorisation, from its chord step (solveStep(gradient, single)); `iterations` gets the
  // count, `solved` whether the residual fell to `tolerance` of the first.
  Vector krylovStep(double alpha, double shift, const Vector& gradient, const Vector& chordStep,
                    int maxIterations, double tolerance, bool single, int& iterations,
                    bool& solved) const;
  // J_C(x)^T C(x) over the free unknowns, for the second-order correction.
  void constraintGradient(const Vector& x, Vector& gradient) const;
  // Residual norms at x: sum of squares and L-infinity of the energies, L-infinity of constraints.
  void norms(const Vector& x, double& energy, double& energyLInf, double& constraintLInf,
             double& constraintSquares) const;
  // One SQP step of the end phase from x: the equality-constrained model's solution by
  // conjugate gradients on its multipliers, on one factorisation. `step` gets it (#numFree); false
  // when no matrix could be factorised.
  bool kktStep(const Vector& x, double shift, double weightRatio, Vector& step);
};

void ConstrainedGaussNewton::Impl::build() {
  const auto start = std::chrono::steady_clock::now();
  const VariableLayout& layout = problem.layout;
  const Index numNodes = layout.numNodes();
  freeOffset.assign(numNodes, -1);
  eliminatedIndex.assign(numNodes, -1);
  numFree = 0;
  for (Index n = 0; n < numNodes; ++n) {
    if (layout.isFixed(n) || layout.isEliminated(n)) continue;
    freeOffset[n] = numFree;
    numFree += layout.nodeSize(n);
  }
  numKept = numFree;
  Index blockSize = 0;
  for (Index n = 0; n < numNodes; ++n) {
    if (layout.isFixed(n) || !layout.isEliminated(n)) continue;
    EliminatedNode e;
    e.size = layout.nodeSize(n);
    e.freeBase = numFree;
    e.blockStart = blockSize;
    freeOffset[n] = numFree;
    numFree += e.size;
    blockSize += static_cast<Index>(e.size) * e.size;
    eliminatedIndex[n] = static_cast<Index>(eliminated.size());
    eliminated.push_back(std::move(e));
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
      s.firstRow = numRows;
      numRows += blocks * s.residuals;
      maxResiduals = std::max(maxResiduals, s.residuals);
      maxColumns = std::max(maxColumns, s.columns);
      maxNodes = std::max(maxNodes, s.nodes);
      sets.push_back(std::move(s));
    }
  };
  addSets(problem.energies, false);
  addSets(problem.constraints, true);

  // An eliminated node couples to the kept nodes of its blocks; two in one block would make
  // the eliminated part of the normal matrix more than block diagonal.
  for (SetLayout& s : sets) {
    const Index blocks = s.set->numBlocks();
    for (Index b = 0; b < blocks; ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      Index found = -1;
      for (int p = 0; p < s.nodes; ++p) {
        if (eliminatedIndex[nodes[p]] < 0) continue;
        if (found >= 0 && found != nodes[p]) {
          throw InvalidArgumentError("a residual block depends on the eliminated nodes " +
                                     std::to_string(found) + " and " + std::to_string(nodes[p]));
        }
        found = nodes[p];
      }
      if (found < 0) continue;
      EliminatedNode& e = eliminated[eliminatedIndex[found]];
      for (int p = 0; p < s.nodes; ++p) {
        if (kept(nodes[p])) e.neighbours.push_back(nodes[p]);
      }
    }
  }
  Index couplingSize = 0;
  for (EliminatedNode& e : eliminated) {
    std::sort(e.neighbours.begin(), e.neighbours.end());
    e.neighbours.erase(std::unique(e.neighbours.begin(), e.neighbours.end()), e.neighbours.end());
    for (Index n : e.neighbours) {
      e.couplingStart.push_back(couplingSize);
      couplingSize += static_cast<Index>(layout.nodeSize(n)) * e.size;
    }
  }
  coupling.assign(couplingSize, 0.0);
  eliminatedBlocks.assign(blockSize, 0.0);
  inverses.assign(blockSize, 0.0);

  // Node-level lower pattern: for each kept column node, the kept row nodes after it, from the
  // blocks and from the Schur complement of every eliminated node.
  std::vector<std::vector<Index>> rowNodes(numNodes);
  for (const SetLayout& s : sets) {
    const Index blocks = s.set->numBlocks();
    for (Index b = 0; b < blocks; ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      for (int p = 0; p < s.nodes; ++p) {
        for (int q = 0; q < s.nodes; ++q) {
          const Index row = nodes[p], col = nodes[q];
          if (row > col && kept(row) && kept(col)) rowNodes[col].push_back(row);
        }
      }
    }
  }
  for (const EliminatedNode& e : eliminated) {
    for (size_t a = 0; a < e.neighbours.size(); ++a) {
      for (size_t c = 0; c < a; ++c) rowNodes[e.neighbours[c]].push_back(e.neighbours[a]);
    }
  }
  for (Index n = 0; n < numNodes; ++n) {
    auto& rows = rowNodes[n];
    std::sort(rows.begin(), rows.end());
    rows.erase(std::unique(rows.begin(), rows.end()), rows.end());
  }

  // Scalar CSC of the lower triangle: column j of node b holds rows j.. of b, then each row node.
  std::vector<int> colPtr(numKept + 1, 0);
  std::vector<int> rowIdx;
  std::vector<std::vector<int>> rowNodePrefix(numNodes);
  for (Index b = 0; b < numNodes; ++b) {
    if (!kept(b)) continue;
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
  normal = SparseMatrix(numKept, numKept);
  normal.resizeNonZeros(static_cast<Index>(rowIdx.size()));
  std::copy(colPtr.begin(), colPtr.end(), normal.outerIndexPtr());
  std::copy(rowIdx.begin(), rowIdx.end(), normal.innerIndexPtr());
  std::fill(normal.valuePtr(), normal.valuePtr() + rowIdx.size(), 0.0);
  diagonalIndex.resize(numKept);
  for (Index c = 0; c < numKept; ++c) diagonalIndex[c] = colPtr[c];
  // The damped nodes' diagonal entries, found once: assembly adds their weights every time.
  gaugeDiagonal.setZero(numFree);
  for (Index n = 0; n < layout.numNodes(); ++n) {
    const double weight = layout.damping(n) * layout.damping(n);
    if (weight == 0.0 || freeOffset[n] < 0) continue;
    const int size = layout.nodeSize(n);
    for (int r = 0; r < size; ++r) {
      gaugeDiagonal[freeOffset[n] + r] = weight;
      if (eliminatedIndex[n] >= 0) {
        eliminatedDamping.emplace_back(eliminated[eliminatedIndex[n]].blockStart + r * size + r,
                                       weight);
      } else {
        keptDamping.emplace_back(diagonalIndex[freeOffset[n] + r], weight);
      }
    }
  }

  // Offset of row node `row` in column node `col`'s list (0 on the diagonal).
  auto rowOffset = [&](Index row, Index col) {
    if (row == col) return 0;
    const auto& rows = rowNodes[col];
    const auto it = std::lower_bound(rows.begin(), rows.end(), row);
    return rowNodePrefix[col][it - rows.begin()];
  };
  for (SetLayout& s : sets) {
    const Index blocks = s.set->numBlocks();
    s.pairOffset.assign(blocks * s.nodes * s.nodes, -1);
    bool touchesEliminated = false;
    for (Index node : s.blockNodes)
      touchesEliminated = touchesEliminated || eliminatedIndex[node] >= 0;
    if (touchesEliminated) {
      s.couplingOffset.assign(blocks * s.nodes * s.nodes, -1);
    }
    for (Index b = 0; b < blocks; ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      for (int p = 0; p < s.nodes; ++p) {
        for (int q = 0; q < s.nodes; ++q) {
          const Index row = nodes[p], col = nodes[q];
          const Index at = (b * s.nodes + p) * s.nodes + q;
          if (kept(row) && eliminatedIndex[col] >= 0) {
            const EliminatedNode& e = eliminated[eliminatedIndex[col]];
            const auto it = std::lower_bound(e.neighbours.begin(), e.neighbours.end(), row);
            s.couplingOffset[at] = e.couplingStart[it - e.neighbours.begin()];
          }
          if (row < col || !kept(row) || !kept(col)) continue;
          s.pairOffset[at] = rowOffset(row, col);
        }
      }
    }
  }
  for (EliminatedNode& e : eliminated) {
    const size_t m = e.neighbours.size();
    e.pairOffset.assign(m * m, -1);
    for (size_t a = 0; a < m; ++a) {
      for (size_t c = 0; c <= a; ++c) {
        e.pairOffset[a * m + c] = rowOffset(e.neighbours[a], e.neighbours[c]);
      }
    }
  }
  // The analysis waits for the first factorisation: a Deformer whose drag previews solve
  // another problem (PreviewProblem::Relaxed) needs it only at the release (beast's CV: 5 s).
  setupSeconds = secondsSince(start);
}

void ConstrainedGaussNewton::Impl::assemble(const Vector& x, double alpha, Vector& gradient,
                                            bool withMatrix, bool keepJacobians,
                                            const Vector* curvature) {
  double* values = normal.valuePtr();
  if (withMatrix) {
    std::fill(values, values + normal.nonZeros(), 0.0);
    std::fill(coupling.begin(), coupling.end(), 0.0);
    std::fill(eliminatedBlocks.begin(), eliminatedBlocks.end(), 0.0);
    appliedShift = 0.0;
    freshlyAssembled = true;
    addGaugeDamping(values);
  }
  gradient.setZero(numFree);
  for (SetLayout& s : sets) {
    const double weight = s.isConstraint ? 1.0 : alpha * alpha;
    withBlockSizes(s.residuals, s.columns, [&](auto r, auto k) {
      assembleSet<decltype(r)::value, decltype(k)::value>(s, x, weight, gradient, withMatrix,
                                                          keepJacobians, curvature);
    });
  }
}

template <int R, int K>
void ConstrainedGaussNewton::Impl::assembleSet(SetLayout& s, const Vector& x, double weight,
                                               Vector& gradient, bool withMatrix,
                                               bool keepJacobians, const Vector* curvature) {
  const VariableLayout& layout = problem.layout;
  double* values = normal.valuePtr();
  using Jacobian = Eigen::Matrix<double, R, K, Eigen::RowMajor>;
  using Normal = Eigen::Matrix<double, K, K, Eigen::RowMajor>;
  const Index numBlocks = s.set->numBlocks();
  const int residuals = s.residuals, columns = s.columns;
  // Row-major R x K, as ResidualSet::evaluate writes it; sized once for a dynamic set.
  Jacobian jacobian;
  Eigen::Matrix<double, R, 1> residual;
  Eigen::Matrix<double, K, 1> blockGradient;
  Normal blockNormal;
  jacobian.resize(residuals, columns);
  residual.resize(residuals);
  blockGradient.resize(columns);
  blockNormal.resize(columns, columns);
  std::vector<int> columnStart(s.nodes + 1), sizes(s.nodes);
  const size_t blockValues = static_cast<size_t>(residuals) * columns;
  if (keepJacobians) s.jacobians.resize(static_cast<size_t>(numBlocks) * blockValues);
  const bool curved = withMatrix && curvature != nullptr;
  Vector probe;
  Jacobian probeJacobian;
  Eigen::Matrix<double, R, 1> probeResidual, curvatureWeights;
  Normal hessian;
  if (curved) {
    probe = x;
    probeJacobian.resize(residuals, columns);
    probeResidual.resize(residuals);
    curvatureWeights.resize(residuals);
    hessian.resize(columns, columns);
  }
  // With curvature the block's matrix is weighted before the scatter, which then adds it as is.
  const double scatterWeight = curved ? 1.0 : weight;
  for (Index b = 0; b < numBlocks; ++b) {
    const Index* nodes = &s.blockNodes[b * s.nodes];
    s.set->evaluate(b, x, residual.data(), jacobian.data());
    columnStart[0] = 0;
    for (int p = 0; p < s.nodes; ++p) {
      sizes[p] = layout.nodeSize(nodes[p]);
      columnStart[p + 1] = columnStart[p] + sizes[p];
    }
    if (keepJacobians) {
      // Fixed nodes' columns as zeros, which applyNormal multiplies by their zero entries
      // (whatever the Jacobian holds there, inf or NaN included, stays out of the product).
      Eigen::Map<Jacobian> kept(&s.jacobians[b * blockValues], residuals, columns);
      kept = jacobian;
      for (int p = 0; p < s.nodes; ++p) {
        if (freeOffset[nodes[p]] < 0) kept.middleCols(columnStart[p], sizes[p]).setZero();
      }
    }
    blockGradient.noalias() = jacobian.transpose() * residual;
    // J^T J whole, K x K, coefficient-wise (Eigen's GEMM costs more at these sizes): a fixed
    // node's rows and columns are computed and skipped below, cheaper than a product per pair.
    if (withMatrix) blockNormal.noalias() = jacobian.transpose().lazyProduct(jacobian);
    if (curved) {
      // The set's own curvature where it has one; else column c of sum_k w_k Hess r_k is
      // d(J^T w)/dx_c: forward differences (K more evaluations of the block, 4x a plain
      // assembly on spot), exact up to round-off for residuals bilinear in the unknowns, with
      // a step relative to the node so that it scales with the input.
      curvatureWeights = curvature->segment(s.firstRow + b * residuals, residuals);
      // Coefficient-wise products: Eigen's GEMV costs more at these sizes.
      const Eigen::Matrix<double, K, 1> base = jacobian.transpose().lazyProduct(curvatureWeights);
      hessian.setZero();
      const bool analytic = s.set->addCurvature(b, x, curvatureWeights.data(), hessian.data());
      for (int p = 0; p < s.nodes && !analytic; ++p) {
        if (freeOffset[nodes[p]] < 0) continue;
        const Index offset = layout.offset(nodes[p]);
        const double nodeNorm = x.segment(offset, sizes[p]).norm();
        const double h = kCurvatureStep * (nodeNorm > 0.0 ? nodeNorm : 1.0);
        for (int r = 0; r < sizes[p]; ++r) {
          const double value = x[offset + r];
          probe[offset + r] = value + h;
          s.set->evaluate(b, probe, probeResidual.data(), probeJacobian.data());
          probe[offset + r] = value;
          hessian.col(columnStart[p] + r) =
              (probeJacobian.transpose().lazyProduct(curvatureWeights) - base) / h;
        }
      }
      blockNormal = weight * blockNormal + 0.5 * (hessian + hessian.transpose());
    }
    for (int p = 0; p < s.nodes; ++p) {
      const Index rowBase = freeOffset[nodes[p]];
      if (rowBase < 0) continue;
      const int rowStart = columnStart[p];
      gradient.segment(rowBase, sizes[p]) += weight * blockGradient.segment(rowStart, sizes[p]);
      if (!withMatrix) continue;
      const Index rowEliminated = eliminatedIndex[nodes[p]];
      if (rowEliminated >= 0) {
        // Its own block, whole; its couplings are stored with the kept node as the row.
        const EliminatedNode& e = eliminated[rowEliminated];
        double* block = &eliminatedBlocks[e.blockStart];
        for (int q = 0; q < s.nodes; ++q) {
          if (nodes[q] != nodes[p]) continue;
          for (int r = 0; r < e.size; ++r) {
            for (int j = 0; j < e.size; ++j) {
              block[r * e.size + j] +=
                  scatterWeight * blockNormal(rowStart + r, columnStart[q] + j);
            }
          }
        }
        continue;
      }
      for (int q = 0; q < s.nodes; ++q) {
        const int colStart = columnStart[q];
        const Index at = (b * s.nodes + p) * s.nodes + q;
        if (!s.couplingOffset.empty() && s.couplingOffset[at] >= 0) {
          double* block = &coupling[s.couplingOffset[at]];
          for (int r = 0; r < sizes[p]; ++r) {
            for (int j = 0; j < sizes[q]; ++j) {
              block[r * sizes[q] + j] += scatterWeight * blockNormal(rowStart + r, colStart + j);
            }
          }
          continue;
        }
        const int offset = s.pairOffset[at];
        if (offset < 0) continue;
        const bool diagonal = nodes[p] == nodes[q];
        for (int j = 0; j < sizes[q]; ++j) {
          const int start = valueStart(nodes[q], j, offset, diagonal);
          for (int r = diagonal ? j : 0; r < sizes[p]; ++r) {
            values[start + r] += scatterWeight * blockNormal(rowStart + r, colStart + j);
          }
        }
      }
    }
  }
}

template <int E>
bool ConstrainedGaussNewton::Impl::complementNode(const EliminatedNode& e, double shift,
                                                  double* values) {
  using Block = Eigen::Matrix<double, E, E, Eigen::RowMajor>;
  // A kept node's coupling to e: at most 4 rows (a quaternion) with a fixed E, no allocation.
  using Coupling = Eigen::Matrix<double, Eigen::Dynamic, E, Eigen::RowMajor,
                                 E == Eigen::Dynamic ? Eigen::Dynamic : 4, E>;
  using CouplingMap = Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, E, Eigen::RowMajor>>;
  const VariableLayout& layout = problem.layout;
  Block block = Eigen::Map<const Block>(&eliminatedBlocks[e.blockStart], e.size, e.size);
  block.diagonal().array() += shift;
  const Eigen::LLT<Block> llt(block);
  if (llt.info() != Eigen::Success) return false;
  const Block inverse = llt.solve(Block::Identity(e.size, e.size));
  Eigen::Map<Block>(&inverses[e.blockStart], e.size, e.size) = inverse;
  const size_t m = e.neighbours.size();
  for (size_t a = 0; a < m; ++a) {
    const int rows = layout.nodeSize(e.neighbours[a]);
    const Coupling scaled = CouplingMap(&coupling[e.couplingStart[a]], rows, e.size) * inverse;
    for (size_t c = 0; c <= a; ++c) {
      const Index colNode = e.neighbours[c];
      const int cols = layout.nodeSize(colNode);
      const CouplingMap other(&coupling[e.couplingStart[c]], cols, e.size);
      const bool diagonal = a == c;
      const int offset = e.pairOffset[a * m + c];
      for (int j = 0; j < cols; ++j) {
        const int start = valueStart(colNode, j, offset, diagonal);
        for (int r = diagonal ? j : 0; r < rows; ++r) {
          values[start + r] -= scaled.row(r).dot(other.row(j));
        }
      }
    }
  }
  return true;
}

void ConstrainedGaussNewton::Impl::addGaugeDamping(double* values) {
  for (const auto& [at, weight] : keptDamping) values[at] += weight;
  for (const auto& [at, weight] : eliminatedDamping) eliminatedBlocks[at] += weight;
}

void ConstrainedGaussNewton::Impl::analyse() {
  // Nothing to factorise when every kept variable is fixed (back ends reject empty matrices).
  if (numKept > 0) cholesky->analyzePattern(normal);
  analysed = true;
}

bool ConstrainedGaussNewton::Impl::factorize(double shift) {
  if (!analysed) analyse();
  ++factorizations;
  double* values = normal.valuePtr();
  if (eliminated.empty()) {
    for (Index c = 0; c < numKept; ++c) values[diagonalIndex[c]] += shift - appliedShift;
    appliedShift = shift;
    return numKept == 0 || cholesky->factorize(normal);
  }
  // The complement starts from the assembled kept block each time (retries change the shift).
  if (freshlyAssembled) {
    keptValues.assign(values, values + normal.nonZeros());
    freshlyAssembled = false;
  } else {
    std::copy(keptValues.begin(), keptValues.end(), values);
  }
  for (Index c = 0; c < numKept; ++c) values[diagonalIndex[c]] += shift;
  const VariableLayout& layout = problem.layout;
  for (const EliminatedNode& e : eliminated) {
    // Fixed-size kernels for the deviations' 2 (planar) and 4 (quaternion) reals next to nodes
    // of at most 4 reals; anything else the general way.
    const bool small = std::all_of(e.neighbours.begin(), e.neighbours.end(),
                                   [&](Index n) { return layout.nodeSize(n) <= 4; });
    const bool ok = small && e.size == 2   ? complementNode<2>(e, shift, values)
                    : small && e.size == 4 ? complementNode<4>(e, shift, values)
                                           : complementNode<Eigen::Dynamic>(e, shift, values);
    if (!ok) return false;
  }
  return numKept == 0 || cholesky->factorize(normal);
}

template <int E>
void ConstrainedGaussNewton::Impl::reduceNode(const EliminatedNode& e, const Vector& gradient,
                                              Vector& reduced) const {
  using Block = Eigen::Matrix<double, E, E, Eigen::RowMajor>;
  using Column = Eigen::Matrix<double, E, 1>;
  const Eigen::Map<const Block> inverse(&inverses[e.blockStart], e.size, e.size);
  const Column t = inverse * gradient.segment(e.freeBase, e.size);
  const VariableLayout& layout = problem.layout;
  for (size_t a = 0; a < e.neighbours.size(); ++a) {
    const int rows = layout.nodeSize(e.neighbours[a]);
    const double* B = &coupling[e.couplingStart[a]];
    double* out = &reduced[freeOffset[e.neighbours[a]]];
    for (int r = 0; r < rows; ++r) {
      double sum = 0.0;
      for (int j = 0; j < e.size; ++j) sum += B[r * e.size + j] * t[j];
      out[r] += sum;
    }
  }
}

template <int E>
void ConstrainedGaussNewton::Impl::backSubstituteNode(const EliminatedNode& e,
                                                      const Vector& gradient, Vector& step) const {
  using Block = Eigen::Matrix<double, E, E, Eigen::RowMajor>;
  using Column = Eigen::Matrix<double, E, 1>;
  Column u = gradient.segment(e.freeBase, e.size);
  const VariableLayout& layout = problem.layout;
  for (size_t a = 0; a < e.neighbours.size(); ++a) {
    const int rows = layout.nodeSize(e.neighbours[a]);
    const double* B = &coupling[e.couplingStart[a]];
    const double* kept = &step[freeOffset[e.neighbours[a]]];
    for (int r = 0; r < rows; ++r) {
      for (int j = 0; j < e.size; ++j) u[j] += B[r * e.size + j] * kept[r];
    }
  }
  const Eigen::Map<const Block> inverse(&inverses[e.blockStart], e.size, e.size);
  step.segment(e.freeBase, e.size) = -(inverse * u);
}

Vector ConstrainedGaussNewton::Impl::solveStep(const Vector& gradient, bool single) const {
  auto solveKept = [&](const Vector& rhs) {
    return single ? cholesky->solveSingle(rhs) : cholesky->solve(rhs);
  };
  if (eliminated.empty()) return numKept > 0 ? solveKept(-gradient) : Vector(Vector::Zero(0));
  // Reduced right-hand side -g_k + N_ke N_ee^-1 g_e, then back-substitution for the e's;
  // fixed-size kernels for the deviations' 2 and 4 reals (dynamic ones cost as much as the
  // triangular solves on planar meshes).
  Vector reduced = -gradient.head(numKept);
  for (const EliminatedNode& e : eliminated) {
    if (e.size == 2) {
      reduceNode<2>(e, gradient, reduced);
    } else if (e.size == 4) {
      reduceNode<4>(e, gradient, reduced);
    } else {
      reduceNode<Eigen::Dynamic>(e, gradient, reduced);
    }
  }
  Vector step(numFree);
  if (numKept > 0) step.head(numKept) = solveKept(reduced);
  for (const EliminatedNode& e : eliminated) {
    if (e.size == 2) {
      backSubstituteNode<2>(e, gradient, step);
    } else if (e.size == 4) {
      backSubstituteNode<4>(e, gradient, step);
    } else {
      backSubstituteNode<Eigen::Dynamic>(e, gradient, step);
    }
  }
  return step;
}

Vector ConstrainedGaussNewton::Impl::chordSolve(const Vector& rhs, bool single, int size,
                                                double tolerance, bool& reused) {
  reused = false;
  if (subspaceFactorization != factorizations) {
    subspaceRhs.clear();
    subspaceSolves.clear();
    subspaceFactorization = factorizations;
  }
  if (size <= 0) {
    std::vector<Vector>().swap(subspaceRhs);
    std::vector<Vector>().swap(subspaceSolves);
  }
  const double norm = rhs.norm();
  if (size <= 0 || !(norm > 0.0)) return solveStep(rhs, single);
  Vector rest = rhs;
  Vector step = Vector::Zero(rhs.size());
  auto project = [&] {
    for (size_t k = 0; k < subspaceRhs.size(); ++k) {
      const double c = subspaceRhs[k].dot(rest);
      rest -= c * subspaceRhs[k];
      step += c * subspaceSolves[k];
    }
  };
  project();
  if (rest.norm() <= tolerance * norm) {
    reused = true;
    return step;
  }
  // Once more, so that the part that joins the span is orthogonal to it to round-off.
  project();
  const double left = rest.norm();
  const Vector solve = solveStep(rest, single);
  step += solve;
  if (left > 0.0 && solve.allFinite()) {
    while (static_cast<int>(subspaceRhs.size()) >= size) {
      subspaceRhs.erase(subspaceRhs.begin());
      subspaceSolves.erase(subspaceSolves.begin());
    }
    subspaceRhs.push_back(rest / left);
    subspaceSolves.push_back(solve / left);
  }
  return step;
}

template <int R, int K>
void ConstrainedGaussNewton::Impl::applySet(const SetLayout& s, double weight, const Vector& v,
                                            Vector& out) const {
  const VariableLayout& layout = problem.layout;
  using Jacobian = Eigen::Matrix<double, R, K, Eigen::RowMajor>;
  Eigen::Matrix<double, K, 1> gathered(s.columns), back(s.columns);
  Eigen::Matrix<double, R, 1> image(s.residuals);
  const Index blockValues = static_cast<Index>(s.residuals) * s.columns;
  for (Index b = 0; b < s.set->numBlocks(); ++b) {
    const Index* nodes = &s.blockNodes[b * s.nodes];
    // A fixed node's entries are 0, as are its columns of the stored Jacobian (assemble).
    int column = 0;
    for (int p = 0; p < s.nodes; ++p) {
      const int size = layout.nodeSize(nodes[p]);
      const Index base = freeOffset[nodes[p]];
      if (base >= 0) {
        gathered.segment(column, size) = v.segment(base, size);
      } else {
        gathered.segment(column, size).setZero();
      }
      column += size;
    }
    const Eigen::Map<const Jacobian> jacobian(&s.jacobians[b * blockValues], s.residuals,
                                              s.columns);
    image.noalias() = jacobian * gathered;
    back.noalias() = jacobian.transpose() * image;
    column = 0;
    for (int p = 0; p < s.nodes; ++p) {
      const int size = layout.nodeSize(nodes[p]);
      const Index base = freeOffset[nodes[p]];
      if (base >= 0) out.segment(base, size) += weight * back.segment(column, size);
      column += size;
    }
  }
}

void ConstrainedGaussNewton::Impl::applyNormal(double alpha, double shift, const Vector& v,
                                               Vector& out) const {
  out = (gaugeDiagonal.array() + shift) * v.array();
  for (const SetLayout& s : sets) {
    const double weight = s.isConstraint ? 1.0 : alpha * alpha;
    withBlockSizes(s.residuals, s.columns, [&](auto r, auto k) {
      applySet<decltype(r)::value, decltype(k)::value>(s, weight, v, out);
    });
  }
}

Vector ConstrainedGaussNewton::Impl::krylovStep(double alpha, double shift, const Vector& gradient,
                                                const Vector& chordStep, int maxIterations,
                                                double tolerance, bool single, int& iterations,
                                                bool& solved) const {
  // The kept factorisation M solves M z = r as z = -solveStep(r); the chord step is M^-1 (-g).
  Vector step = Vector::Zero(numFree);
  Vector residual = -gradient;
  Vector z = chordStep;
  Vector direction = z, product;
  double rz = residual.dot(z);
  const double residualNorm0 = residual.norm();
  iterations = 0;
  solved = residualNorm0 == 0.0;
  while (iterations < maxIterations && rz > 0.0 && std::isfinite(rz)) {
    applyNormal(alpha, shift, direction, product);
    const double curvature = direction.dot(product);
    if (!(curvature > 0.0)) break;
    const double length = rz / curvature;
    step += length * direction;
    residual -= length * product;
    ++iterations;
    // The plain residual decides, so a step that stops costs no further solve.
    if (!(residual.norm() > tolerance * residualNorm0)) {
      solved = true;
      break;
    }
    z = -solveStep(residual, single);
    const double next = residual.dot(z);
    direction = z + (next / rz) * direction;
    rz = next;
  }
  if (iterations == 0) return z;
  return step;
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

bool ConstrainedGaussNewton::Impl::kktStep(const Vector& x, double shift, double weightRatio,
                                           Vector& step) {
  Vector gradient, all;
  if (kkt.alpha == 0.0) {
    // The weight from the Jacobians' sizes, so that it is the same at any scale of the input.
    assemble(x, 1.0, gradient, false, true);
    double energySquares, constraintSquares;
    jacobianNorms(energySquares, constraintSquares);
    kkt.alpha = std::sqrt(weightRatio * constraintSquares / energySquares);
    if (!(kkt.alpha > 0.0) || !std::isfinite(kkt.alpha)) kkt.alpha = kkt.startAlpha;
  }
  if (kkt.multipliers.size() != numRows) kkt.multipliers.setZero(numRows);
  const double a2 = kkt.alpha * kkt.alpha;
  residuals(x, all);
  // Constraint rows of the residuals; the Lagrangian's residual weights. The constraints'
  // curvature is weighted by the multipliers alone: the penalty's own term C Hess C, which
  // vanishes at the KKT point, made curved matrices away from it fail to factorise (spot_pull's
  // exact MC: 10 SQP steps -> 6, a disc's MC 7 -> 5 and IAP 8 -> 5, the same end points).
  Vector constraints = Vector::Zero(numRows), weights(numRows);
  for (const SetLayout& s : sets) {
    const Index rows = s.set->numBlocks() * s.residuals;
    if (s.isConstraint) {
      constraints.segment(s.firstRow, rows) = all.segment(s.firstRow, rows);
      weights.segment(s.firstRow, rows) = kkt.multipliers.segment(s.firstRow, rows);
    } else {
      weights.segment(s.firstRow, rows) = a2 * all.segment(s.firstRow, rows);
    }
  }
  // The first step has no multipliers yet, and with zero ones the curvature makes the matrix
  // indefinite: a Gauss-Newton model gives them. Damping relative to the matrix's size (it
  // changes the rate, not the KKT point) where the curvature is not definite or the last step
  // was rejected; a Gauss-Newton model where even the largest damping does not help.
  // After a curved matrix that did not factorise, the next step is a Gauss-Newton one: its
  // multipliers are still off, and each failed attempt costs most of a factorisation.
  const bool curved = kkt.acceptedSteps > 0 && !kkt.curvedFailed;
  bool factorized = false;
  bool usedCurvature = false;
  for (int model = curved ? 0 : 1; model < 2 && !factorized; ++model) {
    usedCurvature = model == 0;
    assemble(x, kkt.alpha, gradient, true, true, model == 0 ? &weights : nullptr);
    double largest = 0.0;
    for (Index c = 0; c < numKept; ++c) {
      largest = std::max(largest, std::abs(normal.valuePtr()[diagonalIndex[c]]));
    }
    // A curved matrix gets one try (each costs a factorisation); the Gauss-Newton one more
    // damping until it factorises.
    for (;;) {
      factorized = factorize(shift + kkt.damping * largest);
      if (factorized || model == 0 || kkt.damping >= kKktDampingEnd) break;
      kkt.damping = kkt.damping > 0.0 ? kkt.damping * 100.0 : kKktDampingStart;
    }
  }
  factorizationValid = false;
  kkt.curvedFailed = curved && !usedCurvature;
  if (!factorized) return false;
  // The model's step meets the linearised constraints C + J_C d = 0 with the multipliers mu
  // of the model's KKT point (up to the proximal term below, which vanishes as the phase
  // converges).
  Vector base = gradient;
  addConstraintTransposed(kkt.multipliers, base);
  {
    const double pull =
        std::max(gradient.lpNorm<Eigen::Infinity>(), (base - gradient).lpNorm<Eigen::Infinity>());
    kkt.stationarity = pull > 0.0 ? base.lpNorm<Eigen::Infinity>() / pull : 0.0;
    kkt.damped = kkt.damping > 0.0 || (curved && !usedCurvature);
    kkt.newton = usedCurvature && kkt.damping == 0.0;
  }
  // With them the step is d(mu) = -M^-1 (g + J_C^T mu), and the model's multipliers solve
  // S mu = C - J_C M^-1 g for the Schur complement S = J_C M^-1 J_C^T. Conjugate gradients on
  // the proximal change (S + eps I) (mu - mu0) = C + J_C d(mu0), one solve an iteration; at the
  // KKT point the change is 0 and the constraints' linearisation is met. On a Gauss-Newton M
  // (which holds the penalty J_C^T J_C) S's spectrum lies in [0, 1), clustered near 1 with a few
  // small eigenvalues for the weakly determined constraint directions (a curved M can push some
  // above 1): Uzawa's fixed step (Richardson on S) took hundreds of solves on those (woody),
  // conjugate gradients 1 to 6.
  step = solveStep(base);
  if (!step.allFinite()) return false;
  // Changes of the step below the iterate's round-off do not move it; a damped or Gauss-Newton
  // model's end is judged by its multipliers (kkt.stationarity), which have to converge.
  const double roundOff = kkt.damped ? 0.0 : kKktRoundOff * x.lpNorm<Eigen::Infinity>();
  Vector residual, direction, transposed, change, image;
  constraintProduct(step, residual);
  residual += constraints;  // C + J_C d(mu0) = (C - J_C M^-1 g) - S mu0
  direction = residual;
  double squares = residual.squaredNorm();
  for (int update = 0; update < kKktMultiplierUpdates && squares > 0.0; ++update) {
    transposed.setZero(numFree);
    addConstraintTransposed(direction, transposed);
    change = solveStep(transposed);  // -M^-1 J_C^T p
    if (!change.allFinite()) return false;
    constraintProduct(change, image);
    image -= kKktMultiplierProximity * direction;  // -(S + eps I) p
    const double curvature = -direction.dot(image);
    // M factorised, so S + eps I is definite: only round-off or a NaN stops here, at the last
    // good step.
    if (!(curvature > 0.0)) break;
    const double length = squares / curvature;
    kkt.multipliers += length * direction;
    step += length * change;
    residual += length * image;
    if (length * change.lpNorm<Eigen::Infinity>() <=
        std::max(kKktMultiplierTolerance * step.lpNorm<Eigen::Infinity>(), roundOff)) {
      break;
    }
    const double next = residual.squaredNorm();
    direction = residual + (next / squares) * direction;
    squares = next;
  }
  return true;
}

void ConstrainedGaussNewton::Impl::residuals(const Vector& x, Vector& out) const {
  out.resize(numRows);
  for (const SetLayout& s : sets) {
    for (Index b = 0; b < s.set->numBlocks(); ++b) {
      s.set->evaluate(b, x, out.data() + s.firstRow + b * s.residuals, nullptr);
    }
  }
}

void ConstrainedGaussNewton::Impl::constraintProduct(const Vector& v, Vector& out) const {
  const VariableLayout& layout = problem.layout;
  out.setZero(numRows);
  for (const SetLayout& s : sets) {
    if (!s.isConstraint) continue;
    const Index blockValues = static_cast<Index>(s.residuals) * s.columns;
    for (Index b = 0; b < s.set->numBlocks(); ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      const double* jacobian = &s.jacobians[b * blockValues];
      double* image = out.data() + s.firstRow + b * s.residuals;
      int column = 0;
      for (int p = 0; p < s.nodes; ++p) {
        const int size = layout.nodeSize(nodes[p]);
        const Index base = freeOffset[nodes[p]];
        if (base >= 0) {
          for (int k = 0; k < s.residuals; ++k) {
            for (int r = 0; r < size; ++r) {
              image[k] += jacobian[k * s.columns + column + r] * v[base + r];
            }
          }
        }
        column += size;
      }
    }
  }
}

void ConstrainedGaussNewton::Impl::addConstraintTransposed(const Vector& c, Vector& out) const {
  const VariableLayout& layout = problem.layout;
  for (const SetLayout& s : sets) {
    if (!s.isConstraint) continue;
    const Index blockValues = static_cast<Index>(s.residuals) * s.columns;
    for (Index b = 0; b < s.set->numBlocks(); ++b) {
      const Index* nodes = &s.blockNodes[b * s.nodes];
      const double* jacobian = &s.jacobians[b * blockValues];
      const double* weights = c.data() + s.firstRow + b * s.residuals;
      int column = 0;
      for (int p = 0; p < s.nodes; ++p) {
        const int size = layout.nodeSize(nodes[p]);
        const Index base = freeOffset[nodes[p]];
        if (base >= 0) {
          for (int r = 0; r < size; ++r) {
            double sum = 0.0;
            for (int k = 0; k < s.residuals; ++k) {
              sum += jacobian[k * s.columns + column + r] * weights[k];
            }
            out[base + r] += sum;
          }
        }
        column += size;
      }
    }
  }
}

void ConstrainedGaussNewton::Impl::jacobianNorms(double& energySquares,
                                                 double& constraintSquares) const {
  energySquares = 0.0;
  constraintSquares = 0.0;
  for (const SetLayout& s : sets) {
    double sum = 0.0;
    for (double value : s.jacobians) sum += value * value;
    (s.isConstraint ? constraintSquares : energySquares) += sum;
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

double ConstrainedGaussNewton::fastestFactorizationSeconds() const {
  return impl_->fastestFactorizationSeconds;
}

void ConstrainedGaussNewton::releaseFactorization() {
  std::unique_ptr<SparseCholesky> empty = impl_->cholesky->emptyCopy();
  if (!empty) return;
  impl_->cholesky = std::move(empty);
  impl_->analysed = false;
  impl_->factorizationValid = false;
  for (SetLayout& s : impl_->sets) std::vector<double>().swap(s.jacobians);
  std::vector<Vector>().swap(impl_->subspaceRhs);
  std::vector<Vector>().swap(impl_->subspaceSolves);
}

IterationReport ConstrainedGaussNewton::evaluate(const Vector& x) const {
  IterationReport report;
  double constraintSquares = 0.0;
  impl_->norms(x, report.energy, report.energyLInf, report.constraintLInf, constraintSquares);
  return report;
}

SolveReport ConstrainedGaussNewton::solve(Vector& x, const ProgressCallback& progress,
                                          bool resume) {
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

  const bool tracking = options_.chordSteps && options_.trackingAlphaFloor > 0.0;
  // Tracked weights end the path elsewhere than alpha0's (5e-7 of the size on a circular quad
  // band): a solve that stops tracking (a drag's release) restarts the weight from the iterate.
  const bool resuming = resume && impl_->resumable && (tracking || !impl_->tracked);
  auto& kkt = impl_->kkt;
  if (resuming && kkt.active && kkt.stoppedAt.size() > 0 && x == kkt.start) x.swap(kkt.stoppedAt);
  kkt.stoppedAt.resize(0);
  double energy, energyLInf, constraintLInf, constraintSquares;
  impl_->norms(x, energy, energyLInf, constraintLInf, constraintSquares);
  impl_->tracked = tracking;
  double alpha = resuming ? impl_->resumeAlpha : options_.alpha0;
  if (tracking && !resuming && impl_->trackable) {
    alpha = std::clamp(impl_->resumeAlpha, options_.trackingAlphaFloor, options_.alpha0);
  }
  auto merit = [&](double eLInf, double cLInf) { return std::max(alpha * eLInf, cLInf); };
  auto objective = [&](double e, double cSquares) { return alpha * alpha * e + cSquares; };

  // Scatter between the full vector and the free unknowns.
  std::vector<Index> freeToFull(impl_->numFree);
  for (Index n = 0; n < layout.numNodes(); ++n) {
    const Index base = impl_->freeOffset[n];
    if (base < 0) continue;
    for (int r = 0; r < layout.nodeSize(n); ++r) freeToFull[base + r] = layout.offset(n) + r;
  }

  Vector gradient, trial, chordStep;
  // The last iteration's plain chord step failed: redo it by conjugate gradients (same x).
  bool retryByKrylov = false;
  // A chord step from earlier solves failed: the iteration again with the plain chord step
  // solved in full, before conjugate gradients or a refactorisation blame the kept matrix.
  bool retryInFull = false;
  const double beta2 = options_.beta * options_.beta;
  // Extra damping, Levenberg-Marquardt style: grows when the line search had to cut the step
  // hard (the linear model was poor) and shrinks back when full steps work again.
  double damping = resuming ? impl_->resumeDamping : 0.0;
  double previousStep = resuming ? impl_->resumeStep : std::numeric_limits<double>::infinity();
  auto& recent = impl_->recent;
  if (!resuming) {
    recent.clear();
    impl_->tailStep.resize(0);
    impl_->tailRatioHeld = false;
    kkt = {};
  }
  const bool kktAllowed = options_.kktEndPoint && !options_.chordSteps && constrained && hasEnergy;
  // x back where the end phase began, with its norms.
  auto toPhaseStart = [&] {
    x = kkt.start;
    impl_->norms(x, energy, energyLInf, constraintLInf, constraintSquares);
  };
  // As if the phase had never begun: the path's state is as it left it there.
  auto leavePhase = [&] {
    toPhaseStart();
    alpha = kkt.startAlpha;
    kkt.active = false;
  };
  // Resumed without the end phase (a preview, SolveBudget::exactStage false): the path goes on
  // from where the phase began, which a later solve with it may begin again.
  if (kkt.active && !kktAllowed) leavePhase();
  // Completes `it` with the iterate's norms at energy weight `weight`, records it and asks
  // `progress` whether to go on.
  auto record = [&](IterationReport& it, double weight) {
    it.energy = energy;
    it.energyLInf = energyLInf;
    it.constraintLInf = constraintLInf;
    it.merit = std::max(weight * energyLInf, constraintLInf);
    it.objective = weight * weight * energy + constraintSquares;
    report.history.push_back(it);
    report.iterations = it.iteration;
    const bool goOn = !progress || progress(it);
    report.cancelled = !goOn;
    return goOn;
  };
  // The path's tail: once the iterates follow the penalty minimiser, which moves with alpha^2,
  // each step is rho times the last one and what is left of the path sums to rho / (1 - rho)
  // times the last step.
  const double rho = options_.alphaDecay * options_.alphaDecay;
  const bool tailIsGeometric = options_.sumTail && constrained && rho > 0.0 && rho < 1.0;
  for (int iteration = 1; iteration <= options_.maxIterations; ++iteration) {
    if (impl_->numFree == 0) {
      report.converged = constraintLInf <= tolerance;
      break;
    }
    if (constraintLInf <= tolerance && !hasEnergy) {
      report.converged = true;
      break;
    }
    if (kkt.active) {
      IterationReport it;
      it.iteration = iteration;
      it.kkt = true;
      it.factorized = true;
      Vector step;
      const Vector multipliers = kkt.multipliers;
      bool abandon = !impl_->kktStep(x, beta2, options_.kktWeightRatio, step);
      bool rejected = false;
      double dn = 0.0;
      if (!abandon) {
        trial = x;
        for (Index c = 0; c < impl_->numFree; ++c) trial[freeToFull[c]] += step[c];
        double tE, tEL, tC, tCS;
        impl_->norms(trial, tE, tEL, tC, tCS);
        // A full step or none: one that leaves the constraints far went along a flat direction
        // of the model that the constraints' curvature does not allow (woody's head pins):
        // again with more damping, which shortens it.
        const double bound = std::min(kKktConstraintGrowth * options_.kktStart, kKktConstraintCap);
        rejected = !std::isfinite(tE) || !(tC <= bound);
        if (rejected) {
          kkt.multipliers = multipliers;
          kkt.damping = std::max(kkt.damping * 100.0, kKktDampingStart);
          abandon = ++kkt.rejections >= kKktRejections;
        } else {
          x.swap(trial);
          energy = tE;
          energyLInf = tEL;
          constraintLInf = tC;
          constraintSquares = tCS;
          dn = step.lpNorm<Eigen::Infinity>();
          ++kkt.acceptedSteps;
          kkt.damping = 0.0;
        }
      }
      ++kkt.steps;
      bool converged = false;
      if (!abandon && !rejected) {
        if (kkt.firstStep == 0.0) kkt.firstStep = dn;
        const double size = x.lpNorm<Eigen::Infinity>();
        // At the KKT point the steps fall quadratically to round-off, then stop shrinking.
        // A damped or Gauss-Newton model's steps are short for the damping's or the linear
        // rate's sake: the point must also be stationary. So must steps that stopped halving
        // (a linear rate between 0.5 and 0.9 also passes that test).
        const bool stationary = kkt.stationarity <= kKktStationarity;
        const bool stalled =
            dn >= 0.5 * kkt.previousStep && dn <= kKktStepTolerance * kkt.firstStep && stationary;
        const double ratio = dn / kkt.previousStep;
        const bool quadratic = kkt.newton && ratio <= kKktQuadraticRatio;
        const bool nextBelowRoundOff =
            quadratic && kkt.previousQuadratic && dn * ratio * ratio <= kKktRoundOff * size;
        converged = (!kkt.damped || stationary) && constraintLInf <= tolerance &&
                    (dn <= kKktRoundOff * size || stalled || nextBelowRoundOff);
        kkt.previousQuadratic = quadratic;
        kkt.slowSteps = dn > kKktSlowRatio * kkt.previousStep ? kkt.slowSteps + 1 : 0;
        kkt.stepsSinceShortest = dn < kkt.shortestStep ? 0 : kkt.stepsSinceShortest + 1;
        kkt.shortestStep = std::min(kkt.shortestStep, dn);
        kkt.previousStep = dn;
        abandon =
            !converged && (kkt.slowSteps >= kKktSlowSteps ||
                           kkt.stepsSinceShortest >= kKktWanderSteps || kkt.steps >= kKktSteps);
      }
      if (abandon) {
        leavePhase();
        kkt.abandoned = true;
        it.kktAbandoned = true;
        converged = kkt.startConverged;
      }
      it.alpha = kkt.alpha;
      it.eta = abandon || rejected ? 0.0 : 1.0;
      it.stepLInf = dn;
      const bool goOn = record(it, kkt.alpha);
      if (converged) {
        report.converged = true;
        report.endedAtKktPoint = kkt.active;
        kkt.active = false;
        break;
      }
      if (!goOn) break;
      continue;
    }
    // Conjugate gradients come next on this factorisation: a plain chord step on it failed or
    // contracted too slowly, so no plain chord step reads its factor again.
    const bool krylovPending = options_.chordKrylovIterations > 0 && !impl_->krylovSuspended &&
                               (retryByKrylov || impl_->krylovNext);
    const bool single =
        options_.singlePrecisionChords || (options_.singlePrecisionKrylov && krylovPending);
    const bool chord = options_.chordSteps && impl_->factorizationValid &&
                       // A factor rounded for single-precision chords serves no solve in double.
                       (single || !impl_->cholesky->isRounded()) &&
                       (!tracking || (impl_->factorizedAlpha * options_.alphaDecay <= alpha &&
                                      alpha * options_.alphaDecay <= impl_->factorizedAlpha));
    Vector step;
    int krylovIterations = 0;
    bool krylovSolved = true;
    // Plain chord steps first (one solve); conjugate gradients once one failed (the failed
    // iteration redone from its chord step) or contracted too slowly, before a refactorisation.
    const bool krylovAllowed =
        chord && options_.chordKrylovIterations > 0 && !impl_->krylovSuspended;
    const bool krylov = chord && krylovPending;
    // Conjugate gradients start from the plain chord step solved in full: they stop at a
    // fraction of their first residual, which a start from earlier solves would loosen
    // (cheburashka's preview lag 1.6e-4 -> 2.2e-3 of the size).
    const int subspace = chord && !krylov && !retryInFull ? options_.chordSubspaceSize : 0;
    bool fromEarlierSolves = false;
    if (chord) {
      // The Jacobians only for conjugate gradients: the same gradient, bit for bit, either way.
      // A retry evaluates the blocks again to keep them: retries are rare, and keeping them on
      // every update would cost a copy of all Jacobians where the plain step serves. A retry in
      // full has the gradient already: same x, weight and (no conjugate gradients) blocks.
      if (!retryInFull) impl_->assemble(x, alpha, gradient, false, krylov);
      if (!retryByKrylov) {
        chordStep = impl_->chordSolve(gradient, single, subspace, options_.chordSubspaceTolerance,
                                      fromEarlierSolves);
      }
      if (krylov) {
        step = impl_->krylovStep(alpha, beta2 + damping, gradient, chordStep,
                                 options_.chordKrylovIterations, options_.chordKrylovTolerance,
                                 single, krylovIterations, krylovSolved);
      } else {
        step = chordStep;
      }
    } else {
      impl_->assemble(x, alpha, gradient);
      // Round-off can make a barely definite normal matrix fail, or factorise yet solve to inf
      // or NaN (never a step, nor a failed line search to take for a stationary point); more
      // damping makes it definite.
      auto factorizeAndSolve = [&] {
        // Not timed as a factorisation: PreviewTracking decides on the numeric one's cost.
        if (!impl_->analysed) impl_->analyse();
        const auto factorizationStart = std::chrono::steady_clock::now();
        const bool definite = impl_->factorize(beta2 + damping);
        const double seconds = secondsSince(factorizationStart);
        impl_->fastestFactorizationSeconds =
            impl_->fastestFactorizationSeconds > 0.0
                ? std::min(impl_->fastestFactorizationSeconds, seconds)
                : seconds;
        if (!definite) return false;
        step = impl_->solveStep(gradient);
        return step.allFinite();
      };
      bool factorized = factorizeAndSolve();
      for (int retry = 0; !factorized && retry < kFactorizationRetries; ++retry) {
        damping += std::max(damping * 9.0, options_.dampingStart * 1e4);
        factorized = factorizeAndSolve();
      }
      impl_->factorizationValid = factorized;
      impl_->krylovSolves = 0;
      impl_->chordsAccepted = 0;
      impl_->krylovNext = false;
      impl_->factorizedAlpha = alpha;
      if (!factorized) {
        report.factorizationFailed = true;
        break;
      }
    }
    retryByKrylov = false;
    retryInFull = false;
    if (!step.allFinite()) {
      // The kept factorisation solves to inf or NaN: redo the iteration with a fresh one.
      impl_->factorizationValid = false;
      --iteration;
      continue;
    }
    if (krylov && !krylovSolved) {
      // Conjugate gradients that stop short of their tolerance give a step the model test may
      // pass that still leads the iterates astray: the kept matrix is too far off, a fresh one.
      impl_->factorizationValid = false;
      if (impl_->chordsAccepted == 0) impl_->krylovSuspended = true;
      --iteration;
      continue;
    }

    IterationReport it;
    it.iteration = iteration;
    it.alpha = alpha;
    it.factorized = !chord;
    it.krylovIterations = krylovIterations;
    it.fromEarlierSolves = fromEarlierSolves;
    const double merit0 = merit(energyLInf, constraintLInf);
    const double objective0 = objective(energy, constraintSquares);
    double eta = 1.0;
    bool accepted = false;
    bool usedCorrection = false;
    double trialEnergy = 0, trialELInf = 0, trialCLInf = 0, trialCSquares = 0;
    // The paper's L-infinity test alone rejects every descent step while the largest residual
    // cannot move (next to a pin, say), so a drop of the Gauss-Newton objective also counts.
    // A chord step must also deliver what the kept matrix's model promises (-g.D): once that
    // matrix is stale the L-infinity test alone takes steps that raise the objective, and the
    // iterate jumps off the constraints until two or three refactorisations bring it back.
    const double predicted = chord ? -gradient.dot(step) : 0.0;
    auto improves = [&] {
      impl_->norms(trial, trialEnergy, trialELInf, trialCLInf, trialCSquares);
      const double trialObjective = objective(trialEnergy, trialCSquares);
      if (chord && predicted > kChordRoundOff * objective0 &&
          !(objective0 - trialObjective >= kChordAgreement * predicted)) {
        return false;
      }
      // A contracting chord step whose promise the objective cannot resolve is taken unless it
      // raises the objective beyond round-off: otherwise round-off rejects it, and the fresh
      // factorisation that follows cuts its own step as short (a release's last factorisation
      // in 4 iterations). Steps that do not contract take the tests below: a nearly singular
      // mode (slivers) grows unseen by the objective.
      if (chord && predicted <= kChordRoundOff * objective0) {
        // From earlier solves the step is exact only up to their span's tolerance, and a small
        // prediction may be that error's: the full solve decides.
        if (fromEarlierSolves) return false;
        if (std::isfinite(previousStep) &&
            step.lpNorm<Eigen::Infinity>() <= kChordContraction * previousStep) {
          return trialObjective <= objective0 * (1.0 + kObjectiveRoundOff);
        }
      }
      return merit(trialELInf, trialCLInf) < merit0 || trialObjective < objective0;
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
        bool reused = false;
        const Vector back = impl_->chordSolve(correction, chord && single, subspace,
                                              options_.chordSubspaceTolerance, reused);
        for (Index c = 0; c < impl_->numFree; ++c) trial[freeToFull[c]] += back[c];
        if (improves()) {
          accepted = true;
          usedCorrection = true;
          break;
        }
      }
      // A chord step is full or none: a failed one refactorises below, which would throw
      // shorter trials away (up to 27 residual evaluations on a large mesh).
      if (chord) break;
      eta *= 0.5;
    }
    if (chord && !accepted) {
      --iteration;
      if (fromEarlierSolves) {
        retryInFull = true;
        continue;
      }
      if (krylovAllowed && !krylov) {
        retryByKrylov = true;
        impl_->krylovNext = true;
        continue;
      }
      // The old matrix no longer models the problem here: redo the iteration with a fresh one.
      impl_->factorizationValid = false;
      if (krylov && impl_->chordsAccepted == 0) impl_->krylovSuspended = true;
      continue;
    }
    const double stepLength = eta * step.lpNorm<Eigen::Infinity>();
    if (chord) {
      // A full chord step: the damping stays as it was. Plain steps that do not shrink fast
      // enough mean the old matrix models the problem poorly: conjugate gradients next time, or
      // without them a fresh matrix. Conjugate-gradient steps solve the current model to their
      // tolerance (a slow contraction is the problem's); their extra solves adding up to about
      // two factorisations refactorise.
      ++impl_->chordsAccepted;
      if (krylov) {
        impl_->krylovSolves += std::max(krylovIterations - 1, 0);
        if (impl_->krylovSolves >= kKrylovSolvesPerFactorization) {
          impl_->factorizationValid = false;
        }
      } else {
        impl_->krylovSuspended = false;
        if (stepLength > kChordContraction * previousStep) {
          if (krylovAllowed) {
            impl_->krylovNext = true;
          } else {
            impl_->factorizationValid = false;
          }
        }
      }
    } else if (!accepted || eta < options_.dampingTrigger ||
               (constrained && alpha <= options_.alphaMin && eta < 1.0)) {
      // At the floor weight only the constraints drive the steps, and a cut one there means
      // their model overshoots along weakly determined directions: damping shortens them
      // (suzanne's CV MC cut every step to 1/4 for 120 iterations before it stalled).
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
    bool tailSummed = false;
    if (tailIsGeometric && accepted && eta == 1.0 && !usedCorrection && !chord) {
      Vector delta = x - trial;
      const double length = delta.lpNorm<Eigen::Infinity>();
      double deviation = std::numeric_limits<double>::infinity();
      if (impl_->tailStep.size() == delta.size()) {
        deviation = (delta - rho * impl_->tailStep).lpNorm<Eigen::Infinity>() / (1.0 - rho);
      }
      const bool ratioHeld = deviation <= kTailDeviation * length;
      // Two steps on the tail, and the sum's error (the deviation, summed over the rest of the
      // tail) below what the step test leaves of the tail undone: the same end, sooner.
      if (ratioHeld && impl_->tailRatioHeld && constraintLInf <= tolerance &&
          deviation <= options_.stepTolerance * rho / (1.0 - rho)) {
        trial = x + (rho / (1.0 - rho)) * delta;
        double sumEnergy, sumELInf, sumCLInf, sumCSquares;
        impl_->norms(trial, sumEnergy, sumELInf, sumCLInf, sumCSquares);
        if (sumCLInf <= tolerance && std::isfinite(sumEnergy)) {
          x.swap(trial);
          energy = sumEnergy;
          energyLInf = sumELInf;
          constraintLInf = sumCLInf;
          constraintSquares = sumCSquares;
          it.stepLInf = length / (1.0 - rho);
          tailSummed = true;
        }
      }
      impl_->tailStep = std::move(delta);
      impl_->tailRatioHeld = ratioHeld;
    } else {
      impl_->tailStep.resize(0);
      impl_->tailRatioHeld = false;
    }
    it.tailSummed = tailSummed;
    recent.emplace_back(alpha, constraintLInf);
    if (recent.size() > kStallWindow + 1) recent.pop_front();
    // A cancel stops before the next iteration: this one still converges, stalls or lowers
    // alpha, so a run that resumes after it goes on as an uninterrupted run would.
    const bool goOn = record(it, alpha);
    // Without constraints the energy change alone stops too early on flat minima: the step
    // decides, so warm and cold starts end at the same minimiser.
    const bool pathEnds =
        constraintLInf <= tolerance &&
        (!accepted || tailSummed || it.stepLInf <= options_.stepTolerance ||
         (constrained && std::abs(previousEnergy - energy) <=
                             options_.energyTolerance * std::max(previousEnergy, 1e-300)) ||
         (constrained && alpha <= kFrozenEnergyWeight * options_.beta));
    if (kktAllowed && !kkt.abandoned && accepted && constraintLInf <= options_.kktStart) {
      // Near enough the constraints for the SQP steps: they take over from the next iteration,
      // and an abandoned phase gives back this iterate with the path's next weight. A phase
      // begins afresh: one that a solve without it left (kktAllowed false) keeps no steps or
      // multipliers.
      kkt = {};
      kkt.active = true;
      kkt.start = x;
      kkt.startAlpha = std::max(alpha * options_.alphaDecay, options_.alphaMin);
      kkt.startConstraintError = constraintLInf;
      kkt.startConverged = pathEnds;
      if (!goOn) break;
      continue;
    }
    if (pathEnds) {
      report.converged = true;
      break;
    }
    if (constraintLInf > tolerance && alpha <= options_.alphaMin) {
      // At the smallest energy weight only the constraints drive the steps: no step, or no
      // real progress over a stretch of iterations, means they cannot be met from here.
      const auto& [pastAlpha, pastError] = recent.front();
      const bool stalled = recent.size() > kStallWindow && pastAlpha <= options_.alphaMin &&
                           constraintLInf > 0.99 * pastError;
      if (!accepted || stalled) {
        report.stalled = true;
        break;
      }
    }
    // The weight falls so that the iterates settle on the constraints; without constraints it
    // stays, so the iterates converge to the energy's minimiser whatever the start.
    // A step the line search cut to eta went that fraction of the way to the penalty minimiser:
    // the weight falls by decay^eta, so that it waits for the iterate where the model is poor
    // (a full halving after each cut step lost the energy on a circular quad band's exact MC,
    // ending at 60 times the energy it now ends at, wherever round-off led). Near the
    // constraints (GaussNewtonOptions::cutStepWaitError) and in previews' chord steps, whose
    // tracking assumes the fixed schedule, it halves.
    double decay = options_.alphaDecay;
    if (accepted && !options_.chordSteps &&
        constraintLInf > std::max(tolerance, options_.cutStepWaitError)) {
      decay = std::pow(decay, it.eta);
    }
    if (constrained) alpha = std::max(alpha * decay, options_.alphaMin);
    if (!goOn) break;
  }
  if (kkt.active && !report.converged && constraintLInf > kkt.startConstraintError) {
    // Stopped (budget, cancel) while the SQP steps are farther from the constraints than where
    // they began: the start is the best iterate so far.
    kkt.stoppedAt = x;
    toPhaseStart();
  }
  impl_->resumable = !report.converged && !report.factorizationFailed;
  impl_->trackable = !report.factorizationFailed;
  impl_->resumeAlpha = alpha;
  impl_->resumeDamping = damping;
  impl_->resumeStep = previousStep;
  report.energy = energy;
  report.maxConstraintError = constraintLInf;
  report.solveSeconds = secondsSince(start);
  return report;
}

namespace {

// The entries of x behind block b's Jacobian columns, in blockNodes order.
std::vector<Index> blockColumns(const ResidualSet& set, const VariableLayout& layout, Index b) {
  std::vector<Index> nodes(set.nodesPerBlock()), columns;
  set.blockNodes(b, nodes.data());
  for (Index node : nodes) {
    for (int r = 0; r < layout.nodeSize(node); ++r) columns.push_back(layout.offset(node) + r);
  }
  return columns;
}

// Evaluates block b at probe +- h along entry `at` (probe holds x and gets it back): residuals
// into plus / minus, Jacobians into the others unless null.
void evaluateAround(const ResidualSet& set, Index b, Vector& probe, Index at, double h,
                    double* plus, double* plusJacobian, double* minus, double* minusJacobian) {
  const double value = probe[at];
  probe[at] = value + h;
  set.evaluate(b, probe, plus, plusJacobian);
  probe[at] = value - h;
  set.evaluate(b, probe, minus, minusJacobian);
  probe[at] = value;
}

}  // namespace

double curvatureError(const ResidualSet& set, const VariableLayout& layout, const Vector& x,
                      const Vector& weights, double h, Index* provided) {
  const int R = set.residualsPerBlock();
  double worst = 0.0;
  Index count = 0;
  Vector probe = x;
  for (Index b = 0; b < set.numBlocks(); ++b) {
    const std::vector<Index> columns = blockColumns(set, layout, b);
    const int K = static_cast<int>(columns.size());
    const double* w = weights.data() + b * R;
    std::vector<double> hessian(static_cast<size_t>(K) * K, 0.0);
    if (!set.addCurvature(b, x, w, hessian.data())) continue;
    ++count;
    std::vector<double> residual(R), plus(R * K), minus(R * K);
    for (int column = 0; column < K; ++column) {
      evaluateAround(set, b, probe, columns[column], h, residual.data(), plus.data(),
                     residual.data(), minus.data());
      for (int row = 0; row < K; ++row) {
        double numeric = 0.0;
        for (int k = 0; k < R; ++k) {
          numeric += w[k] * (plus[k * K + row] - minus[k * K + row]) / (2.0 * h);
        }
        worst = std::max(worst, std::abs(numeric - hessian[row * K + column]));
      }
    }
  }
  if (provided) *provided = count;
  return worst;
}

double jacobianError(const ResidualSet& set, const VariableLayout& layout, const Vector& x,
                     double h) {
  const int R = set.residualsPerBlock();
  double worst = 0.0;
  Vector probe = x;
  for (Index b = 0; b < set.numBlocks(); ++b) {
    const std::vector<Index> columns = blockColumns(set, layout, b);
    const int K = static_cast<int>(columns.size());
    std::vector<double> residual(R), plus(R), minus(R), jacobian(R * K);
    set.evaluate(b, x, residual.data(), jacobian.data());
    for (int column = 0; column < K; ++column) {
      evaluateAround(set, b, probe, columns[column], h, plus.data(), nullptr, minus.data(),
                     nullptr);
      for (int k = 0; k < R; ++k) {
        const double numeric = (plus[k] - minus[k]) / (2.0 * h);
        worst = std::max(worst, std::abs(numeric - jacobian[k * K + column]));
      }
    }
  }
  return worst;
}

}  // namespace moebius
