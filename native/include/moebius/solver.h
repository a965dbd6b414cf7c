// Constrained Gauss-Newton optimiser (paper section 8, after Tang et al. 2014).
//
// Minimises E(x) = sum of squared energy residuals F(x) subject to C(x) = 0. Each iteration solves
// (alpha^2 J_F^T J_F + J_C^T J_C + beta^2 I) D = -(alpha^2 J_F^T F + J_C^T C) and steps x += eta D
// with eta found by bisection from 1: a step is taken when it lowers the L-infinity norm of [alpha
// F; C] (the paper's test) or the objective alpha^2 |F|^2 + |C|^2; a full step that fails gets one
// second-order correction. alpha starts at alpha0 and halves every iteration down to alphaMin, or
// falls by alphaDecay^eta after a step the line search cut to eta that leaves the constraint error
// above cutStepWaitError (the weight waits for the iterate where the model is poor; chord steps
// keep the plain halving), so the iterates converge to the constraints (a problem without
// constraints keeps alpha0: plain damped Gauss-Newton to the energy's minimiser); beta keeps the
// system definite (closeness to the previous iterate). As alpha shrinks the energy freezes and the
// last iterations project onto the constraints: the result meets them to the tolerance but is not
// an exact constrained minimiser. Converged: constraints met and the step or the relative energy
// change below its tolerance. On the path's tail the iterates follow the penalty minimiser, which
// moves with alpha^2, so each full step is alphaDecay^2 times the last; once two steps confirm that
// and the constraints are met, the rest of the tail is summed into one step (to the precision the
// step test leaves) and the solve ends there. Variables can be fixed (hard pins, region solves):
// they are eliminated.
//
// The sparsity pattern of the normal matrix is built once per problem and analysed at its first
// factorisation; each iteration only re-assembles its values and re-factorises. Nodes marked for
// elimination (each coupled to the rest only through its own blocks, like an edge's deviation e)
// leave the sparse system through a Schur complement: their normal-matrix block is small and block
// diagonal, so the factorised matrix keeps the pattern of the other unknowns and the step is the
// same.
#pragma once

#include <functional>
#include <memory>
#include <vector>

#include "moebius/types.h"

namespace moebius {

/// How the unknowns are grouped: node n owns the reals [offset(n), offset(n + 1)) of x.
/// Residual blocks reference nodes, so patterns are built per node, not per real.
class VariableLayout {
 public:
  /// Appends `count` nodes of `size` reals each; returns the first new node.
  Index addNodes(Index count, int size);
  Index numNodes() const { return static_cast<Index>(offsets_.size()) - 1; }
  Index numVariables() const { return offsets_.back(); }
  Index offset(Index node) const { return offsets_[node]; }
  int nodeSize(Index node) const { return static_cast<int>(offsets_[node + 1] - offsets_[node]); }
  /// Fixed nodes keep their value in x; the solver never changes them.
  void fix(Index node) { fixed_[node] = 1; }
  bool isFixed(Index node) const { return fixed_[node] != 0; }
  /// Eliminated nodes are solved for through a Schur complement instead of in the sparse
  /// factorisation. No residual block may depend on two eliminated nodes (checked when a solver
  /// is built); fixing takes precedence.
  void eliminate(Index node) { eliminated_[node] = 1; }
  bool isEliminated(Index node) const { return eliminated_[node] != 0; }
  /// A gauge node (one the residuals fix only up to a symmetry, like a polygon's conjugator)
  /// gets weight^2 on its diagonal in every step: that proximity to the last iterate keeps the
  /// steps out of its nearly null directions. The residuals and constraints stay as they are
  /// (a converged solve meets them), the path changes, and with it where the falling alpha
  /// freezes the energy. 0 (the default): the solver's beta alone.
  void damp(Index node, double weight);
  double damping(Index node) const { return damping_[node]; }

 private:
  std::vector<Index> offsets_{0};
  std::vector<char> fixed_;
  std::vector<char> eliminated_;
  std::vector<double> damping_;
};

/// A family of residual blocks of one shape: every block has residualsPerBlock() residuals and
/// depends on nodesPerBlock() nodes. Implementations provide analytic Jacobians.
class ResidualSet {
 public:
  virtual ~ResidualSet() = default;
  virtual Index numBlocks() const = 0;
  virtual int residualsPerBlock() const = 0;
  virtual int nodesPerBlock() const = 0;
  /// Writes the nodesPerBlock() nodes block b depends on.
  virtual void blockNodes(Index b, Index* nodes) const = 0;
  /// Writes the residuals of block b at x, and when `jacobian` is not null its row-major
  /// Jacobian (#R by the sum of the block's node sizes, columns in blockNodes order).
  virtual void evaluate(Index b, const Vector& x, double* residuals, double* jacobian) const = 0;
  /// Adds sum_k weights[k] Hess r_k of block b at x (#R weights) to `hessian` (row-major, K by K
  /// for the block's K columns, in blockNodes order) and returns true; false (the default)
  /// leaves it to the solver, which differences the Jacobian (K more evaluations of the block).
  /// For the Newton matrix of the SQP end phase.
  virtual bool addCurvature(Index b, const Vector& x, const double* weights,
                            double* hessian) const {
    (void)b, (void)x, (void)weights, (void)hessian;
    return false;
  }
};

/// Energy residual sets, constraint residual sets, and the variable layout they index.
struct LeastSquaresProblem {
  VariableLayout layout;
  std::vector<std::unique_ptr<ResidualSet>> energies;
  std::vector<std::unique_ptr<ResidualSet>> constraints;
};

/// Largest difference between the analytic Jacobian of `set` and central finite differences
/// (step h) at x, over every block; for tests of new residual sets.
double jacobianError(const ResidualSet& set, const VariableLayout& layout, const Vector& x,
                     double h = 1e-6);
/// Largest difference between ResidualSet::addCurvature of `set` and central differences (step
/// h) of its Jacobian weighted by `weights` (#R per block, in block order) at x, over the blocks
/// where it is provided; `provided` (optional) gets how many those are. For tests.
double curvatureError(const ResidualSet& set, const VariableLayout& layout, const Vector& x,
                      const Vector& weights, double h = 1e-6, Index* provided = nullptr);

/// Sparse symmetric positive definite solver back end, chosen once per problem.
class SparseCholesky {
 public:
  virtual ~SparseCholesky() = default;
  /// Symbolic analysis of the lower triangle's pattern; called once.
  virtual void analyzePattern(const SparseMatrix& lower) = 0;
  /// Numeric factorisation with the analysed pattern; false when not positive definite.
  virtual bool factorize(const SparseMatrix& lower) = 0;
  virtual Vector solve(const Vector& rhs) const = 0;
  /// solve() with the factor rounded to single precision, in place at the first such call after
  /// a factorisation (no extra memory); until the next factorisation solve() uses it too. Half
  /// the memory traffic of a double solve, which bounds a large factor's substitutions, at a
  /// relative error of about 1e-7 times the condition number: for steps that are approximate
  /// anyway (chord steps on a kept factorisation, preconditioning). Back ends without it (complex
  /// factors, Eigen's simplicial, CHOLMOD's own substitutions) solve in double.
  virtual Vector solveSingle(const Vector& rhs) const { return solve(rhs); }
  /// solveSingle rounded the factor since the last factorisation: solve() is in single
  /// precision until the next one. Never for a back end that solves in double only.
  virtual bool isRounded() const { return false; }
  virtual const char* name() const = 0;
  /// A back end of the same kind and settings, not analysed; null when it has none (then
  /// ConstrainedGaussNewton::releaseFactorization keeps the factor).
  virtual std::unique_ptr<SparseCholesky> emptyCopy() const { return nullptr; }
};

/// Eigen's simplicial LDL^T with AMD ordering.
std::unique_ptr<SparseCholesky> makeEigenCholesky();
/// CHOLMOD's supernodal LL^T, or null when the build has no CHOLMOD. Its forward and back
/// substitutions run on two threads from 2 MiB of factor, with the round-off of one.
std::unique_ptr<SparseCholesky> makeCholmodCholesky();
/// Factorises the half-size complex Hermitian matrix A when the normal matrix is its real form
/// (2 x 2 blocks [Re a, -Im a; Im a, Re a] on consecutive pairs of unknowns, as residuals
/// holomorphic in complex unknowns give: the planar AMAP stage), with half the flops; any other
/// matrix the real way. CHOLMOD when the build has it and `cholmod` is true, else Eigen's
/// simplicial LDL^T (what a build without CHOLMOD runs), in both cases.
std::unique_ptr<SparseCholesky> makeComplexStructuredCholesky(bool cholmod = true);
/// The fastest available back end on this build: the complex-structured one.
std::unique_ptr<SparseCholesky> makeDefaultCholesky();

struct GaussNewtonOptions {
  double alpha0 = 10.0;  ///< initial energy weight
  /// Factor applied to alpha after every iteration; to the power eta after a step the line
  /// search cut to eta that leaves the constraint error above cutStepWaitError.
  double alphaDecay = 0.5;
  /// Below this constraint error (L-infinity) cut steps halve alpha too: near the constraints the
  /// end phase or the path's tail settles the energy, and waiting there cost woody IAP 35 -> 62
  /// iterations (to the same minimiser); far from them a cut step means the penalty minimiser is
  /// far, and halving regardless lost the energy (bench/RESULTS.md, "The penalty weight waits").
  double cutStepWaitError = 1e-3;
  /// alpha stays at this floor; a step that fails there with unmet constraints ends the solve.
  double alphaMin = 1e-10;
  double beta = 1e-6;  ///< proximity weight
  int maxIterations = 200;
  double constraintTolerance = 1e-10;  ///< L-infinity bound on C(x) for convergence
  /// Convergence also needs the energy to be stationary: a relative decrease below this...
  double energyTolerance = 1e-10;
  /// ...or an L-infinity step below this, or (constrained) an alpha below beta / 10, where the
  /// energy is frozen: later steps move it by at most 1 % of a Newton step in all.
  double stepTolerance = 1e-9;
  double minStep = 1e-8;  ///< the line search gives up below this eta
  /// A step cut below this eta (or none; at alphaMin with constraints, any cut step) multiplies
  /// an extra diagonal damping by 10 for the next iterations, starting from dampingStart; full
  /// steps divide it by 10 until it vanishes.
  double dampingTrigger = 1.0 / 16.0;
  double dampingStart = 1e-8;
  /// Chord steps: reuse the last numeric factorisation (kept across solve calls) and only
  /// re-assemble the gradient, while full steps keep being accepted and lower the objective by
  /// at least half what the kept matrix's model predicts (a step shorter than half the last
  /// whose prediction is below 1e-10 of the objective, which round-off blurs, only must not
  /// raise it beyond round-off); a step that has to be cut, or falls short of that,
  /// refactorises and redoes the iteration. For interactive updates with small target moves.
  bool chordSteps = false;
  /// Where a chord step on the kept factorisation fails (or contracted too slowly), the
  /// iteration is redone by at most this many conjugate-gradient iterations on the current
  /// Gauss-Newton matrix (applied through the blocks' Jacobians, never formed), preconditioned by
  /// the kept factorisation and started from its step; later chord steps on that factorisation
  /// go to conjugate gradients at once. A refactorisation follows when they stop short of
  /// chordKrylovTolerance, their step fails, or their solves past each step's first add up to
  /// about two factorisations' cost. Conjugate gradients that fail on a factorisation no chord
  /// step has used pause until a plain chord step is taken. On a drag: a few more solves per
  /// update instead of a refactorisation every 20-30 updates (bench/RESULTS.md). 0: plain chord
  /// steps only.
  int chordKrylovIterations = 0;
  /// ...stopping once the residual falls to this fraction of its first norm.
  double chordKrylovTolerance = 0.1;
  /// Chord steps (their corrections and conjugate-gradient preconditioning too) solve with the
  /// kept factor rounded to single precision (SparseCholesky::solveSingle): their
  /// substitutions, most of a drag update, read half the bytes. The step on a fresh
  /// factorisation stays in double; a chord step the rounding spoils fails its tests as a stale
  /// one does; a later solve without this option factorises afresh instead of reusing the
  /// rounded factor.
  bool singlePrecisionChords = false;
  /// The same for conjugate-gradient chord steps alone (their first solve and the
  /// preconditioning): once a factorisation serves them, no plain chord step reads it again, so
  /// the plain steps stay in double while the conjugate-gradient updates read half the bytes.
  bool singlePrecisionKrylov = false;
  /// Plain chord steps (and their second-order corrections) on a kept factorisation first try
  /// the span of its last this-many solves: the solve is linear, so the right-hand side's
  /// orthogonal projection onto the earlier right-hand sides has as its solve the same
  /// combination of their solves, and when what is left is below chordSubspaceTolerance of the
  /// right-hand side (2-norms) that combination is the step, with no substitution; otherwise
  /// the rest is solved and joins the span (the step is then the plain chord step). A step
  /// from earlier solves that fails its tests, or whose predicted decrease is below round-off,
  /// is redone as the plain chord step before anything else is tried. A drag's
  /// gradients change little from one update to the next, so most of its updates skip the
  /// substitutions, which are most of an update (bench/RESULTS.md). 0: every chord step solves.
  int chordSubspaceSize = 0;
  double chordSubspaceTolerance = 0.03;
  /// A chord-step solve that does not resume (a drag's next targets, from the last iterate)
  /// starts at the energy weight this solver's last solve reached, raised to this floor, instead
  /// of alpha0; and a kept matrix more than one alphaDecay from the iteration's weight is not
  /// reused (it models another balance of energy and constraints). Over the updates of a drag
  /// the previews then settle on the constraints as one long solve would, while the energy still
  /// shapes the steps. The weights below about 1 refactorise nearly every update. A solve
  /// without tracking after a tracking one (the release) starts at alpha0 even when it resumes:
  /// the tracked weights end the path elsewhere. 0: alpha0.
  double trackingAlphaFloor = 0.0;
  /// Ends a constrained solve once two full steps confirm the path's geometric tail, its rest
  /// summed into one step (the end the step test would reach, iterations sooner).
  bool sumTail = true;
  /// Ends a constrained solve at the constrained minimiser (the KKT point of min |F|^2 s.t.
  /// C = 0) instead of where the falling alpha freezes the energy, which moves with round-off,
  /// the input's scale and the schedule (bench/RESULTS.md, "Exact-stage end point"). Once the
  /// constraints are met to kktStart, SQP steps follow, full steps at a fixed energy weight
  /// (alpha^2 |J_F|^2 = kktWeightRatio |J_C|^2): each solves the equality-constrained quadratic
  /// model on one factorisation of the Lagrangian's Newton matrix plus the penalty J_C^T J_C (its
  /// curvature sum w_k Hess r_k, w the energy residuals times alpha^2 and the multipliers, from
  /// ResidualSet::addCurvature, or by differences of the block Jacobians for a set without it,
  /// exact for bilinear residuals) by conjugate gradients on the multipliers'
  /// proximal Schur complement J_C M^-1 J_C^T + 1e-4 I (exact at the KKT point, where the
  /// multipliers stop changing); the first step, any whose curved matrix is not definite and the
  /// step after such a one use the Gauss-Newton matrix (they converge linearly: the end needs a
  /// stationary Lagrangian too). The phase ends at a step below round-off or, after two curved
  /// steps each below a tenth of the one before, where the next (about step^3 / previous^2) would
  /// be below round-off: one factorisation sooner. A step that takes the constraint error above
  /// 10^4 kktStart (at most 10) is rejected and retried with more damping; three rejections, 120
  /// steps or a stall give up: x goes back to where the phase began and the path goes on as if it
  /// had not (its own end, bit for bit). The state lives over resumed solves: one stopped (budget,
  /// cancel) while the phase's iterate is farther from the constraints than its start leaves the
  /// start in x, the best iterate so far, and resumed from that x the phase goes on from its own
  /// iterate. Not with chord steps (previews): a solve resumed with them, or with kktEndPoint
  /// false, goes on with the path from where the phase began.
  bool kktEndPoint = false;
  double kktStart = 1e-4;  ///< constraint error (L-infinity) where the SQP steps begin
  /// The SQP steps' energy weight, alpha^2 |J_F|^2 against |J_C|^2: small, so that the
  /// constraints' penalty dominates the model and clusters the multipliers' Schur complement at
  /// 1 (few conjugate gradients a step), but not so small that the curved matrix stops
  /// factorising (CV MC on a quad band at 1e-7 and 1e-8: Gauss-Newton steps whose multipliers
  /// lag, 90 and 141 iterations against 18 at 1e-6).
  double kktWeightRatio = 1e-4;
};

/// State after one iteration, passed to the progress callback.
struct IterationReport {
  int iteration = 0;
  double energy = 0.0;          ///< sum of squared energy residuals (unweighted)
  double energyLInf = 0.0;      ///< L-infinity of the energy residuals (unweighted)
  double constraintLInf = 0.0;  ///< L-infinity of the constraint residuals
  double merit = 0.0;           ///< L-infinity of [alpha F; C] with this iteration's alpha
  double objective = 0.0;       ///< alpha^2 |F|^2 + |C|^2 with this iteration's alpha
  double alpha = 0.0;           ///< energy weight used in this iteration
  double eta = 0.0;             ///< accepted step length, 0 when the line search failed
  double stepLInf = 0.0;        ///< L-infinity of the accepted step
  bool corrected = false;       ///< the full step took a second-order correction
  /// The rest of the path's geometric tail was summed into this iteration's step (converged).
  bool tailSummed = false;
  /// An SQP step of the end phase (GaussNewtonOptions::kktEndPoint); `alpha` is its fixed weight.
  bool kkt = false;
  /// The end phase gave up here (stalled or left the constraints): x went back to its start.
  bool kktAbandoned = false;
  double damping = 0.0;  ///< extra diagonal damping for the next iteration
  /// Factorised the normal matrix afresh (false: a chord step on the kept factorisation).
  bool factorized = false;
  /// Conjugate-gradient iterations of a chord step (GaussNewtonOptions::chordKrylovIterations).
  int krylovIterations = 0;
  /// The chord step came from earlier solves on the kept factorisation without a substitution
  /// (GaussNewtonOptions::chordSubspaceSize).
  bool fromEarlierSolves = false;
};

/// Called after every iteration; false stops the solve before the next one (the iteration
/// still counts: a solve can end converged and cancelled both).
using ProgressCallback = std::function<bool(const IterationReport&)>;

struct SolveReport {
  int iterations = 0;
  bool converged = false;
  bool cancelled = false;
  /// Stopped at the smallest alpha without a step or without progress (not by the budget).
  bool stalled = false;
  bool factorizationFailed = false;
  /// Ended at the constrained minimiser by the SQP end phase (GaussNewtonOptions::kktEndPoint).
  bool endedAtKktPoint = false;
  double energy = 0.0;
  double maxConstraintError = 0.0;
  double setupSeconds = 0.0;
  double solveSeconds = 0.0;
  std::vector<IterationReport> history;
};

/// Solves one LeastSquaresProblem, possibly many times (the pattern analysis is kept).
class ConstrainedGaussNewton {
 public:
  ConstrainedGaussNewton(const LeastSquaresProblem& problem, GaussNewtonOptions options = {},
                         std::unique_ptr<SparseCholesky> cholesky = nullptr);
  ~ConstrainedGaussNewton();
  ConstrainedGaussNewton(const ConstrainedGaussNewton&) = delete;
  ConstrainedGaussNewton& operator=(const ConstrainedGaussNewton&) = delete;

  /// Iterates from x (#numVariables, fixed entries kept) and leaves the best iterate in x.
  /// `resume`: go on where the last solve stopped short of convergence (iteration limit,
  /// cancellation), with its energy weight and damping, from x as that solve left it; a fresh
  /// solve (and any solve after a converged or failed one) starts at alpha0.
  SolveReport solve(Vector& x, const ProgressCallback& progress = {}, bool resume = false);

  /// Energy and constraint residual norms at x without stepping.
  IterationReport evaluate(const Vector& x) const;

  Index numFreeVariables() const;
  /// Seconds of the fastest numeric factorisation so far (0 before the first): what one costs
  /// on this machine, without the first one's cold caches or a busy moment.
  double fastestFactorizationSeconds() const;
  /// Frees the numeric factorisation, its analysis and the Jacobians kept for conjugate-gradient
  /// chord steps (the memory is another solve's meanwhile); the next iteration analyses the
  /// pattern again and factorises afresh, with no chord step on the old one. No-op for a back
  /// end without SparseCholesky::emptyCopy.
  void releaseFactorization();
  const GaussNewtonOptions& options() const { return options_; }
  GaussNewtonOptions& options() { return options_; }

 private:
  struct Impl;
  const LeastSquaresProblem& problem_;
  GaussNewtonOptions options_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace moebius
