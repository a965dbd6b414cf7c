// Constrained Gauss-Newton on small problems with known answers.
#include <gtest/gtest.h>

#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>
#include <tuple>

#include "../../native/src/deform_internal.h"
#include "moebius/generate.h"
#include "moebius/mesh.h"
#include "moebius/solver.h"

namespace moebius {
namespace {

// Residual x_n - target_n for each one-real node n.
class DistanceResiduals final : public ResidualSet {
 public:
  explicit DistanceResiduals(Vector targets) : targets_(std::move(targets)) {}
  Index numBlocks() const override { return targets_.size(); }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = b; }
  void evaluate(Index b, const Vector& x, double* r, double* j) const override {
    r[0] = x[b] - targets_[b];
    if (j) j[0] = 1.0;
  }

 private:
  Vector targets_;
};

// One constraint on the first two one-real nodes: x0^2 + x1^2 - 1 = 0.
class CircleConstraint final : public ResidualSet {
 public:
  Index numBlocks() const override { return 1; }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 2; }
  void blockNodes(Index, Index* nodes) const override {
    nodes[0] = 0;
    nodes[1] = 1;
  }
  void evaluate(Index, const Vector& x, double* r, double* j) const override {
    r[0] = x[0] * x[0] + x[1] * x[1] - 1.0;
    if (j) {
      j[0] = 2.0 * x[0];
      j[1] = 2.0 * x[1];
    }
  }
};

// A two-real node coupled to a three-real node: r = A [x_a; x_b] - c, for pattern checks.
class DenseCoupling final : public ResidualSet {
 public:
  DenseCoupling(Eigen::MatrixXd a, Vector c) : a_(std::move(a)), c_(std::move(c)) {}
  Index numBlocks() const override { return 1; }
  int residualsPerBlock() const override { return static_cast<int>(a_.rows()); }
  int nodesPerBlock() const override { return 2; }
  void blockNodes(Index, Index* nodes) const override {
    nodes[0] = 1;
    nodes[1] = 0;
  }
  void evaluate(Index, const Vector& x, double* r, double* j) const override {
    Vector v(5);
    v << x.segment(3, 2), x.segment(0, 3);  // node 1 (2 reals at 3) then node 0 (3 reals at 0)
    const Vector res = a_ * v - c_;
    for (Index k = 0; k < res.size(); ++k) r[k] = res[k];
    if (j) {
      for (Index k = 0; k < a_.rows(); ++k)
        for (Index c = 0; c < 5; ++c) j[k * 5 + c] = a_(k, c);
    }
  }

 private:
  Eigen::MatrixXd a_;
  Vector c_;
};

// Residual scale_n (x_n^power_n - target_n) per one-real node, the targets read at every
// evaluation (a drag moves them between solves).
class PowerResiduals final : public ResidualSet {
 public:
  PowerResiduals(Vector scales, Eigen::VectorXi powers, const Vector* targets)
      : scales_(std::move(scales)), powers_(std::move(powers)), targets_(targets) {}
  Index numBlocks() const override { return scales_.size(); }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = b; }
  void evaluate(Index b, const Vector& x, double* r, double* j) const override {
    r[0] = scales_[b] * (std::pow(x[b], powers_[b]) - (*targets_)[b]);
    if (j) j[0] = scales_[b] * powers_[b] * std::pow(x[b], powers_[b] - 1);
  }

 private:
  Vector scales_;
  Eigen::VectorXi powers_;
  const Vector* targets_;
};

// The point of the unit circle nearest to (2, 2): (1, 1) / sqrt(2).
LeastSquaresProblem nearestCirclePoint() {
  LeastSquaresProblem problem;
  problem.layout.addNodes(2, 1);
  problem.energies.push_back(std::make_unique<DistanceResiduals>(Vector::Constant(2, 2.0)));
  problem.constraints.push_back(std::make_unique<CircleConstraint>());
  return problem;
}

TEST(SolverTest, UnconstrainedLeastSquaresReachesTheTargets) {
  LeastSquaresProblem problem;
  problem.layout.addNodes(3, 1);
  problem.energies.push_back(std::make_unique<DistanceResiduals>(Vector::LinSpaced(3, 1, 3)));
  ConstrainedGaussNewton solver(problem);
  Vector x = Vector::Zero(3);
  const SolveReport report = solver.solve(x);
  EXPECT_TRUE(report.converged);
  EXPECT_NEAR((x - Vector::LinSpaced(3, 1, 3)).lpNorm<Eigen::Infinity>(), 0.0, 1e-10);
}

TEST(SolverTest, MultiRealNodesAssembleTheFullNormalMatrix) {
  // A random well-posed linear least-squares problem: one Gauss-Newton step is exact.
  LeastSquaresProblem problem;
  problem.layout.addNodes(1, 3);
  problem.layout.addNodes(1, 2);
  Eigen::MatrixXd a = Eigen::MatrixXd::Random(7, 5);
  Vector c = Vector::Random(7);
  problem.energies.push_back(std::make_unique<DenseCoupling>(a, c));
  ConstrainedGaussNewton solver(problem);
  Vector x = Vector::Zero(5);
  solver.solve(x);
  Vector v(5);
  v << x.segment(3, 2), x.segment(0, 3);
  const Vector expected = a.colPivHouseholderQr().solve(c);
  EXPECT_NEAR((v - expected).lpNorm<Eigen::Infinity>(), 0.0, 1e-8);
}

TEST(SolverTest, EverythingFixedSolvesWithoutAFactorisation) {
  LeastSquaresProblem problem;
  problem.layout.addNodes(2, 1);
  problem.layout.fix(0);
  problem.layout.fix(1);
  problem.energies.push_back(std::make_unique<DistanceResiduals>(Vector::Constant(2, 5.0)));
  ConstrainedGaussNewton solver(problem);
  Vector x = Vector::Constant(2, 1.0);
  const SolveReport report = solver.solve(x);
  EXPECT_TRUE(report.converged);
  EXPECT_EQ(x, Vector::Constant(2, 1.0));
}

TEST(SolverTest, FixedNodesAreNeverChanged) {
  LeastSquaresProblem problem;
  problem.layout.addNodes(3, 1);
  problem.layout.fix(1);
  problem.energies.push_back(std::make_unique<DistanceResiduals>(Vector::Constant(3, 5.0)));
  ConstrainedGaussNewton solver(problem);
  EXPECT_EQ(solver.numFreeVariables(), 2);
  Vector x = Vector::Constant(3, -1.0);
  solver.solve(x);
  EXPECT_EQ(x[1], -1.0);
  EXPECT_NEAR(x[0], 5.0, 1e-10);
  EXPECT_NEAR(x[2], 5.0, 1e-10);
}

TEST(SolverTest, QuadraticConstraintIsMetAndTheEnergyMinimised) {
  LeastSquaresProblem problem = nearestCirclePoint();
  ConstrainedGaussNewton solver(problem);
  Vector x(2);
  x << 0.3, 0.1;
  const SolveReport report = solver.solve(x);
  ASSERT_TRUE(report.converged);
  EXPECT_LT(report.maxConstraintError, 1e-10);
  EXPECT_LT(std::abs(x.squaredNorm() - 1.0), 1e-10);
  // The shrinking energy weight freezes the energy before the exact constrained minimum: the
  // method promises the constraints exactly and the minimiser only approximately.
  EXPECT_NEAR(x[0], std::sqrt(0.5), 1e-4);
  EXPECT_NEAR(x[1], std::sqrt(0.5), 1e-4);
}

TEST(SolverTest, IterationsBehaveAsDesigned) {
  LeastSquaresProblem problem = nearestCirclePoint();
  GaussNewtonOptions options;
  ConstrainedGaussNewton solver(problem, options);
  Vector x(2);
  x << 3.0, -0.5;
  const SolveReport report = solver.solve(x);
  ASSERT_TRUE(report.converged);
  ASSERT_GE(report.history.size(), 2u);
  double alpha = options.alpha0;
  for (size_t n = 0; n < report.history.size(); ++n) {
    const IterationReport& it = report.history[n];
    // alpha starts at alpha0 and halves after every iteration, down to its floor; after a step
    // the line search cut to eta far from the constraints it falls by decay^eta.
    EXPECT_DOUBLE_EQ(it.alpha, alpha);
    const bool cut = it.eta > 0.0 && it.constraintLInf > options.constraintTolerance &&
                     it.constraintLInf > options.cutStepWaitError;
    alpha = std::max(alpha * std::pow(options.alphaDecay, cut ? it.eta : 1.0), options.alphaMin);
    // An accepted step lowers the L-infinity merit or the objective, measured with that
    // iteration's alpha.
    if (n > 0 && it.eta > 0.0) {
      const IterationReport& before = report.history[n - 1];
      const double meritBefore = std::max(it.alpha * before.energyLInf, before.constraintLInf);
      const double constraintSquaresBefore =
          (before.objective - before.alpha * before.alpha * before.energy);
      const double objectiveBefore = it.alpha * it.alpha * before.energy + constraintSquaresBefore;
      EXPECT_TRUE(it.merit < meritBefore || it.objective < objectiveBefore) << "iteration " << n;
    }
    EXPECT_GE(it.eta, 0.0);
    EXPECT_LE(it.eta, 1.0);
  }
  EXPECT_LT(report.history.back().constraintLInf, options.constraintTolerance);
}

// At the floor weight only the constraints drive the steps: a cut step there means their model
// overshoots, and damping follows even for a mild cut (above dampingTrigger).
TEST(SolverTest, ACutStepAtTheFloorWeightDamps) {
  LeastSquaresProblem problem;
  problem.layout.addNodes(1, 1);
  problem.energies.push_back(std::make_unique<DistanceResiduals>(Vector::Zero(1)));
  const Vector one = Vector::Ones(1);
  problem.constraints.push_back(
      std::make_unique<PowerResiduals>(Vector::Ones(1), Eigen::VectorXi::Constant(1, 3), &one));
  GaussNewtonOptions options;
  options.alpha0 = options.alphaMin;
  ConstrainedGaussNewton solver(problem, options);
  Vector x = Vector::Constant(1, 0.5);
  const SolveReport report = solver.solve(x);
  ASSERT_TRUE(report.converged);
  // x^3 = 1 from 0.5: the Gauss-Newton step to 1.67 overshoots, half of it is taken.
  const IterationReport& first = report.history.front();
  EXPECT_EQ(first.eta, 0.5);
  EXPECT_GT(first.eta, options.dampingTrigger);
  EXPECT_GT(first.damping, 0.0);
  EXPECT_NEAR(x[0], 1.0, 1e-10);
}

TEST(SolverTest, CallbackCancels) {
  LeastSquaresProblem problem = nearestCirclePoint();
  ConstrainedGaussNewton solver(problem);
  Vector x = Vector::Constant(2, 0.5);
  int calls = 0;
  const SolveReport report = solver.solve(x, [&](const IterationReport&) { return ++calls < 2; });
  EXPECT_TRUE(report.cancelled);
  EXPECT_FALSE(report.converged);
  EXPECT_EQ(calls, 2);
  EXPECT_EQ(report.iterations, 2);
}

TEST(SolverTest, IterationLimitReportsNoConvergence) {
  LeastSquaresProblem problem = nearestCirclePoint();
  GaussNewtonOptions options;
  options.maxIterations = 1;
  ConstrainedGaussNewton solver(problem, options);
  Vector x = Vector::Constant(2, 0.1);
  const SolveReport report = solver.solve(x);
  EXPECT_FALSE(report.converged);
  EXPECT_EQ(report.iterations, 1);
}

TEST(SolverTest, JacobianCheckerFindsAWrongJacobian) {
  class Wrong final : public ResidualSet {
   public:
    Index numBlocks() const override { return 1; }
    int residualsPerBlock() const override { return 1; }
    int nodesPerBlock() const override { return 1; }
    void blockNodes(Index, Index* nodes) const override { nodes[0] = 0; }
    void evaluate(Index, const Vector& x, double* r, double* j) const override {
      r[0] = x[0] * x[0];
      if (j) j[0] = x[0];  // should be 2 x
    }
  };
  VariableLayout layout;
  layout.addNodes(1, 1);
  Vector x = Vector::Constant(1, 1.5);
  EXPECT_NEAR(jacobianError(Wrong(), layout, x), 1.5, 1e-6);
  EXPECT_LT(jacobianError(
                CircleConstraint(),
                [] {
                  VariableLayout l;
                  l.addNodes(2, 1);
                  return l;
                }(),
                Vector::Constant(2, 0.7)),
            1e-8);
}

// The same layout without eliminated nodes.
VariableLayout withoutElimination(const VariableLayout& layout) {
  VariableLayout plain;
  for (Index n = 0; n < layout.numNodes(); ++n) {
    plain.addNodes(1, layout.nodeSize(n));
    if (layout.isFixed(n)) plain.fix(n);
    plain.damp(n, layout.damping(n));
  }
  return plain;
}

// Solves `problem` as built and again with every node in the sparse factorisation: the Schur
// complement changes only the round-off, so both runs take the same steps (to convergence, or
// to the same iteration cap).
void expectEliminationChangesNothing(LeastSquaresProblem& problem, const Vector& start,
                                     int cap = 0) {
  GaussNewtonOptions options;
  if (cap > 0) options.maxIterations = cap;
  Index eliminated = 0;
  for (Index n = 0; n < problem.layout.numNodes(); ++n)
    eliminated += problem.layout.isEliminated(n);
  ASSERT_GT(eliminated, 0);
  Vector reduced = start;
  ConstrainedGaussNewton withSchur(problem, options);
  const SolveReport a = withSchur.solve(reduced);
  problem.layout = withoutElimination(problem.layout);
  Vector full = start;
  ConstrainedGaussNewton plain(problem, options);
  const SolveReport b = plain.solve(full);
  EXPECT_EQ(withSchur.numFreeVariables(), plain.numFreeVariables());
  if (cap == 0) {
    ASSERT_TRUE(a.converged);
    ASSERT_TRUE(b.converged);
  }
  EXPECT_EQ(a.iterations, b.iterations);
  EXPECT_LT((reduced - full).lpNorm<Eigen::Infinity>(), 1e-9);
}

detail::VertexRoles pinnedRoles(Index numVertices, const std::vector<Index>& pinned) {
  detail::VertexRoles roles;
  roles.pinned.assign(numVertices, 0);
  roles.frozen.assign(numVertices, 0);
  for (Index v : pinned) roles.pinned[v] = 1;
  return roles;
}

std::vector<Complex> planarRest(const GeneratedMesh& generated) {
  std::vector<Complex> z(generated.positions.rows());
  for (size_t v = 0; v < z.size(); ++v) {
    z[v] = {generated.positions(v, 0), generated.positions(v, 1)};
  }
  return z;
}

// A generated planar disc of `rings` rings and its rest positions as complex numbers.
struct PlanarDisc {
  explicit PlanarDisc(Index rings) : generated(disc(rings)) {}
  GeneratedMesh generated;
  PolygonMesh mesh{generated.positions, generated.faces};
  Index V = mesh.numVertices();
  std::vector<Complex> z = planarRest(generated);
};

// A pulled start for a planar problem (node order Y, w, then e): every node's first real 1
// (Y = 1, e = 1), w = z except the pins, at stretch * Re z + i (Im z + lift).
Vector pulledStart(const LeastSquaresProblem& problem, const std::vector<Complex>& z,
                   const detail::VertexRoles& roles, double stretch, double lift) {
  const Index V = static_cast<Index>(z.size());
  Vector start = Vector::Zero(problem.layout.numVariables());
  for (Index n = 0; n < problem.layout.numNodes(); ++n) start[problem.layout.offset(n)] = 1.0;
  for (Index v = 0; v < V; ++v) {
    const Index w = problem.layout.offset(V + v);
    start[w] = z[v].real() * (roles.pinned[v] ? stretch : 1.0);
    start[w + 1] = z[v].imag() + (roles.pinned[v] ? lift : 0.0);
  }
  return start;
}

TEST(SolverTest, EliminatedDeviationsGiveTheSameSolveInThePlane) {
  const PlanarDisc d(4);
  const detail::VertexRoles roles = pinnedRoles(d.V, {0, d.V / 2, d.V - 1});
  for (DeformMode mode : {DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    LeastSquaresProblem problem = detail::makePlanarProblem(d.mesh, d.z, roles, mode, 0.0);
    expectEliminationChangesNothing(problem, pulledStart(problem, d.z, roles, 1.3, 0.0));
  }
}

// On the tail of the alpha-halving path each step is alphaDecay^2 times the last; summing the
// rest of it ends where iterating on ends (to what the step test leaves), iterations sooner.
TEST(SolverTest, SummingThePathsTailEndsWhereIteratingEnds) {
  const PlanarDisc d(6);
  const Index V = d.V;
  // Five pins no Moebius map meets: the energy stays positive and the path has a tail.
  const detail::VertexRoles roles = pinnedRoles(V, {0, V / 4, V / 2, 3 * V / 4, V - 1});
  for (DeformMode mode : {DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    LeastSquaresProblem problem = detail::makePlanarProblem(d.mesh, d.z, roles, mode, 0.0);
    const Vector start = pulledStart(problem, d.z, roles, 1.3, 0.2);
    GaussNewtonOptions options;
    Vector summed = start, iterated = start;
    const SolveReport withSum = ConstrainedGaussNewton(problem, options).solve(summed);
    options.sumTail = false;
    const SolveReport without = ConstrainedGaussNewton(problem, options).solve(iterated);
    ASSERT_TRUE(withSum.converged && without.converged);
    ASSERT_TRUE(withSum.history.back().tailSummed);
    for (size_t n = 0; n + 1 < withSum.history.size(); ++n) {
      EXPECT_FALSE(withSum.history[n].tailSummed);
    }
    EXPECT_LT(withSum.iterations, without.iterations);
    EXPECT_LE(withSum.maxConstraintError, options.constraintTolerance);
    // Both ends are within the tail the step test leaves, stepTolerance rho / (1 - rho), and
    // the tail past the plain end (its last step times the same factor) of the path's limit.
    const double rho = options.alphaDecay * options.alphaDecay;
    const double left = (options.stepTolerance + without.history.back().stepLInf) * rho / (1 - rho);
    EXPECT_LE((summed - iterated).lpNorm<Eigen::Infinity>(), 2.0 * left) << static_cast<int>(mode);
    // The tail's state lives over resumed calls: one iteration a call sums the same tail and
    // ends bit for bit where one call ends.
    options.sumTail = true;
    options.maxIterations = 1;
    ConstrainedGaussNewton sliced(problem, options);
    Vector x = start;
    SolveReport slice = sliced.solve(x);
    int calls = 1;
    while (!slice.converged && calls < 200) {
      slice = sliced.solve(x, {}, true);
      ++calls;
    }
    EXPECT_EQ(calls, withSum.iterations);
    EXPECT_TRUE(slice.converged && slice.history.back().tailSummed);
    EXPECT_EQ(x, summed);
  }
}

// Records whether the wrapped back end factorised in complex form.
class SpyCholesky final : public SparseCholesky {
 public:
  SpyCholesky(std::unique_ptr<SparseCholesky> inner, int* complexCount, int* realCount)
      : inner_(std::move(inner)), complexCount_(complexCount), realCount_(realCount) {}
  void analyzePattern(const SparseMatrix& lower) override { inner_->analyzePattern(lower); }
  bool factorize(const SparseMatrix& lower) override {
    const bool ok = inner_->factorize(lower);
    const bool complexForm = std::string(inner_->name()).find("complex") != std::string::npos;
    ++*(complexForm ? complexCount_ : realCount_);
    return ok;
  }
  Vector solve(const Vector& rhs) const override { return inner_->solve(rhs); }
  const char* name() const override { return inner_->name(); }

 private:
  std::unique_ptr<SparseCholesky> inner_;
  int* complexCount_;
  int* realCount_;
};

// Planar AMAP residuals are holomorphic in (Y, w): its normal matrix is a real form, and the
// complex factorisation gives the real one's iterates. The exact stages' |e|^2 = 1 and
// Im e = 0 are not holomorphic: they take the real path.
TEST(SolverTest, PlanarAmapFactorisesInComplexFormWithTheSameIterates) {
  const PlanarDisc d(6);
  const detail::VertexRoles roles = pinnedRoles(d.V, {0, d.V / 3, d.V - 1});
  for (DeformMode mode :
       {DeformMode::Amap, DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    const LeastSquaresProblem problem = detail::makePlanarProblem(d.mesh, d.z, roles, mode, 0.1);
    const Vector start = pulledStart(problem, d.z, roles, 1.4, 0.2);
    for (bool cholmod : {true, false}) {
      int complexCount = 0, realCount = 0;
      Vector viaComplex = start, viaReal = start;
      ConstrainedGaussNewton complexSolver(
          problem, {},
          std::make_unique<SpyCholesky>(makeComplexStructuredCholesky(cholmod), &complexCount,
                                        &realCount));
      ConstrainedGaussNewton realSolver(problem, {}, makeEigenCholesky());
      const SolveReport a = complexSolver.solve(viaComplex);
      const SolveReport b = realSolver.solve(viaReal);
      ASSERT_TRUE(a.converged);
      ASSERT_TRUE(b.converged);
      EXPECT_EQ(a.iterations, b.iterations);
      EXPECT_LT((viaComplex - viaReal).lpNorm<Eigen::Infinity>(), 1e-9);
      if (mode == DeformMode::Amap) {
        EXPECT_GT(complexCount, 0);
        EXPECT_EQ(realCount, 0);
      } else {
        EXPECT_EQ(complexCount, 0);
        EXPECT_GT(realCount, 0);
      }
    }
  }
}

// An orientation-preserving Möbius map of space: inversions in two spheres.
Vector3 twoInversions(const Vector3& p) {
  auto invert = [](const Vector3& x, const Vector3& centre, double radius) {
    const Vector3 d = x - centre;
    return Vector3(centre + radius * radius * d / d.squaredNorm());
  };
  return invert(invert(p, Vector3(2.5, 0.3, -0.4), 2.0), Vector3(-0.7, 3.0, 0.2), 2.6);
}

// A start for a 3D ED problem (node order Y, w, e): Y = 1, w = q with the pins moved by
// twoInversions, e = 1.
Vector movedPinsStart(const LeastSquaresProblem& problem, const std::vector<Vector3>& q,
                      const detail::VertexRoles& roles) {
  const Index V = static_cast<Index>(q.size());
  Vector start = Vector::Zero(problem.layout.numVariables());
  for (Index n = 0; n < problem.layout.numNodes(); ++n) {
    if (problem.layout.nodeSize(n) == 4) start[problem.layout.offset(n)] = 1.0;
  }
  for (Index v = 0; v < V; ++v) {
    const Index w = problem.layout.offset(V + v);
    start.segment<3>(w) = roles.pinned[v] ? twoInversions(q[v]) : q[v];
  }
  return start;
}

// A UV sphere pinned at every 7th vertex, for 3D ED problems. Pins at the images of a Möbius map,
// not all on one circle (every 5th vertex would be: the maps fixing a circle leave the normal
// matrix singular and the steps at round-off's mercy).
struct PinnedSphere {
  GeneratedMesh generated = uvSphere(6, 10);
  PolygonMesh mesh{generated.positions, generated.faces};
  Index V = mesh.numVertices();
  std::vector<Vector3> q = restPositions(generated);
  std::vector<Index> pins = everySeventh(V);
  detail::VertexRoles roles = pinnedRoles(V, pins);

  LeastSquaresProblem problem(DeformMode mode) const {
    return detail::makeSpaceProblem(mesh, q, roles, SpaceSystem::EdgeDeviation, mode, 0.0);
  }
  // Damped conjugators and deviations: the nodes after Y and w.
  void dampConjugatorsAndDeviations(LeastSquaresProblem& problem) const {
    for (Index n = 2 * V; n < problem.layout.numNodes(); ++n) problem.layout.damp(n, 0.01);
  }
  Vector start(const LeastSquaresProblem& problem) const {
    return movedPinsStart(problem, q, roles);
  }

  static std::vector<Vector3> restPositions(const GeneratedMesh& generated) {
    std::vector<Vector3> q(generated.positions.rows());
    for (size_t v = 0; v < q.size(); ++v) q[v] = generated.positions.row(v).transpose();
    return q;
  }
  static std::vector<Index> everySeventh(Index V) {
    std::vector<Index> pins;
    for (Index v = 0; v < V; v += 7) pins.push_back(v);
    return pins;
  }
};

TEST(SolverTest, EliminatedDeviationsGiveTheSameSolveInSpace) {
  const PinnedSphere sphere;
  LeastSquaresProblem problem = sphere.problem(DeformMode::MetricConformal);
  const Vector start = sphere.start(problem);
  expectEliminationChangesNothing(problem, start);
  // An eliminated node takes its damping into the Schur complement. (Damped deviations slow the
  // exact stage: a cap.)
  LeastSquaresProblem damped = sphere.problem(DeformMode::MetricConformal);
  sphere.dampConjugatorsAndDeviations(damped);
  expectEliminationChangesNothing(damped, start, 30);
}

// A damped node's step is the Gauss-Newton step with weight^2 more on its diagonal: from 0 to
// the target 1 at alpha0 = 10, 100 / (100 + 10^2) = 1/2 of the way (1 undamped), beta aside.
TEST(SolverTest, DampingANodeAddsItsWeightSquaredToTheStepsDiagonal) {
  for (double weight : {0.0, 10.0}) {
    LeastSquaresProblem problem;
    problem.layout.addNodes(1, 1);
    problem.layout.damp(0, weight);
    problem.energies.push_back(std::make_unique<DistanceResiduals>(Vector::Constant(1, 1.0)));
    GaussNewtonOptions once;
    once.maxIterations = 1;
    ConstrainedGaussNewton solver(problem, once);
    Vector x = Vector::Zero(1);
    solver.solve(x);
    EXPECT_NEAR(x[0], 100.0 / (100.0 + weight * weight), 1e-12) << "weight " << weight;
  }
  VariableLayout layout;
  layout.addNodes(1, 1);
  EXPECT_THROW(layout.damp(0, -1.0), InvalidArgumentError);
  EXPECT_THROW(layout.damp(0, std::nan("")), InvalidArgumentError);
}

// Two one-real nodes in one block cannot both be eliminated.
TEST(SolverTest, ABlockWithTwoEliminatedNodesIsRejected) {
  LeastSquaresProblem problem;
  problem.layout.addNodes(2, 1);
  problem.layout.eliminate(0);
  problem.layout.eliminate(1);
  problem.constraints.push_back(std::make_unique<CircleConstraint>());
  EXPECT_THROW(ConstrainedGaussNewton solver(problem), InvalidArgumentError);
}

// A node eliminated from a problem with nothing else free still solves.
TEST(SolverTest, OnlyEliminatedNodesFree) {
  LeastSquaresProblem problem;
  problem.layout.addNodes(2, 1);
  problem.layout.fix(0);
  problem.layout.eliminate(1);
  problem.energies.push_back(std::make_unique<DistanceResiduals>(Vector2(0.0, 3.0)));
  Vector x = Vector2(0.5, 0.0);
  ConstrainedGaussNewton solver(problem);
  const SolveReport report = solver.solve(x);
  EXPECT_TRUE(report.converged);
  EXPECT_EQ(x[0], 0.5);
  EXPECT_NEAR(x[1], 3.0, 1e-6);
}

// Node 0 linear with scale 10, nodes 1..cubes cubes, all one-real, the targets read at every
// evaluation: a stale matrix's step overshoots the cubes where their slope changed.
LeastSquaresProblem linearAndCubes(Index cubes, const Vector* targets) {
  Vector scales = Vector::Ones(cubes + 1);
  scales[0] = 10.0;
  Eigen::VectorXi powers = Eigen::VectorXi::Constant(cubes + 1, 3);
  powers[0] = 1;
  LeastSquaresProblem problem;
  problem.layout.addNodes(cubes + 1, 1);
  problem.energies.push_back(std::make_unique<PowerResiduals>(scales, powers, targets));
  return problem;
}

// A chord step on a stale matrix that lowers the largest residual (the L-infinity test) but
// raises the objective is not taken: the iteration factorises afresh and takes a step that
// lowers both. Node 0 is linear and its target jumps; nodes 1..50 are cubes, factorised at
// x = 1 (slope 3) and now at x = sqrt 2 (slope 6), where the stale step overshoots 4x.
TEST(SolverTest, AChordStepThatRaisesTheObjectiveRefactorises) {
  constexpr Index kCubes = 50;
  Vector targets = Vector::Ones(kCubes + 1);
  const LeastSquaresProblem problem = linearAndCubes(kCubes, &targets);
  GaussNewtonOptions options;
  options.chordSteps = true;
  options.maxIterations = 1;
  ConstrainedGaussNewton solver(problem, options);
  Vector x = Vector::Ones(kCubes + 1);
  x[0] = 0.0;
  ASSERT_TRUE(solver.solve(x).history.at(0).factorized);

  const double moved = std::sqrt(2.0);
  x.tail(kCubes).setConstant(moved);
  targets[0] = 11.0;
  targets.tail(kCubes).setConstant(moved * moved * moved + 2.0);
  const double before = solver.evaluate(x).energy;
  const SolveReport report = solver.solve(x);
  ASSERT_EQ(report.history.size(), 1u);
  EXPECT_TRUE(report.history[0].factorized);
  EXPECT_EQ(report.history[0].eta, 1.0);
  // The fresh step: x^3 0.5 from its target, against 16 after the stale one.
  EXPECT_LT(solver.evaluate(x).energyLInf, 1.0);
  EXPECT_LT(solver.evaluate(x).energy, 0.01 * before);

  // Near the solution, a small move is a chord step again.
  solver.options().maxIterations = 50;
  ASSERT_TRUE(solver.solve(x).converged);
  targets.tail(kCubes).array() += 1e-3;
  solver.options().maxIterations = 1;
  EXPECT_FALSE(solver.solve(x).history.at(0).factorized);
}

// Residual x_{b+1} - x_b per pair of neighbouring one-real nodes: a chain.
class ChainDifferences final : public ResidualSet {
 public:
  explicit ChainDifferences(Index nodes) : nodes_(nodes) {}
  Index numBlocks() const override { return nodes_ - 1; }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 2; }
  void blockNodes(Index b, Index* nodes) const override {
    nodes[0] = b;
    nodes[1] = b + 1;
  }
  void evaluate(Index b, const Vector& x, double* r, double* j) const override {
    r[0] = x[b + 1] - x[b];
    if (j) {
      j[0] = -1.0;
      j[1] = 1.0;
    }
  }

 private:
  Index nodes_;
};

// Chord steps from earlier solves (GaussNewtonOptions::chordSubspaceSize) on a linear problem,
// a chain whose two ends are pulled to targets that move between solves: a move along an
// earlier one, or along a combination of earlier ones, takes no substitution and gives the
// plain chord step (the exact step here) to round-off; a move in a new direction solves; a new
// factorisation forgets the earlier solves.
TEST(SolverTest, ChordStepsFromEarlierSolvesAreThePlainChordSteps) {
  constexpr Index kNodes = 40;
  Vector targets = Vector::Zero(kNodes);
  Vector scales = Vector::Constant(kNodes, 0.1);
  scales[0] = scales[kNodes - 1] = 10.0;
  LeastSquaresProblem problem;
  problem.layout.addNodes(kNodes, 1);
  problem.energies.push_back(std::make_unique<ChainDifferences>(kNodes));
  problem.energies.push_back(
      std::make_unique<PowerResiduals>(scales, Eigen::VectorXi::Ones(kNodes), &targets));
  GaussNewtonOptions options;
  options.chordSteps = true;
  options.maxIterations = 1;
  ConstrainedGaussNewton spanning(problem, options), plain(problem, options);
  spanning.options().chordSubspaceSize = 4;
  Vector bySpan = Vector::Zero(kNodes), byPlain = bySpan;
  ASSERT_TRUE(spanning.solve(bySpan).history.at(0).factorized);
  ASSERT_TRUE(plain.solve(byPlain).history.at(0).factorized);

  // (targets moved at the first node, at the last; whether the step reuses earlier solves). The
  // fourth move's gradient lies 6.6 % off the span (node 0's 2 against node 39's 30): the step
  // is the span's part plus the solve of the rest.
  const std::vector<std::tuple<double, double, bool>> moves = {
      {0.0, 0.3, false}, {0.0, 0.3, true}, {0.0, -0.6, true}, {0.02, 0.3, false},
      {0.02, 0.3, true}, {0.2, 0.0, true}, {0.2, 0.3, true},  {-0.1, 0.7, true}};
  for (const auto& [first, last, reused] : moves) {
    targets[0] += first;
    targets[kNodes - 1] += last;
    const IterationReport bySpanStep = spanning.solve(bySpan).history.at(0);
    const IterationReport byPlainStep = plain.solve(byPlain).history.at(0);
    EXPECT_FALSE(bySpanStep.factorized || byPlainStep.factorized);
    EXPECT_EQ(bySpanStep.fromEarlierSolves, reused) << first << ", " << last;
    EXPECT_FALSE(byPlainStep.fromEarlierSolves);
    EXPECT_LT((bySpan - byPlain).lpNorm<Eigen::Infinity>(), 1e-12) << first << ", " << last;
  }
  // The problem is linear, so each chord step lands on the minimiser: a cold solve's.
  ConstrainedGaussNewton cold(problem, GaussNewtonOptions{});
  Vector minimiser = Vector::Zero(kNodes);
  ASSERT_TRUE(cold.solve(minimiser).converged);
  EXPECT_LT((bySpan - minimiser).lpNorm<Eigen::Infinity>(), 1e-9);

  spanning.releaseFactorization();
  ASSERT_TRUE(spanning.solve(bySpan).history.at(0).factorized);
  targets[kNodes - 1] += 0.3;
  EXPECT_FALSE(spanning.solve(bySpan).history.at(0).fromEarlierSolves);
}

// One residual of a fixed value that no variable changes (its Jacobian is 0), on node 0.
class ConstantResidual final : public ResidualSet {
 public:
  explicit ConstantResidual(double value) : value_(value) {}
  Index numBlocks() const override { return 1; }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index, Index* nodes) const override { nodes[0] = 0; }
  void evaluate(Index, const Vector&, double* r, double* j) const override {
    r[0] = value_;
    if (j) j[0] = 0.0;
  }

 private:
  double value_;
};

// Cubes x^3 = 2 beside a residual of 1e4 that nothing moves: once the cubes' part of the
// objective changes by less than its round-off (about 2e-6 of alpha0^2 1e8 = 1e10), contracting
// chord steps go on to the step tolerance instead of being rejected, refactorised and ended
// there by a line search that no step passes (6e-6 from the root).
TEST(SolverTest, ChordStepsBelowTheObjectivesRoundOffGoOnWhileTheyContract) {
  constexpr Index kCubes = 5;
  Vector targets = Vector::Constant(kCubes, 2.0);
  LeastSquaresProblem problem;
  problem.layout.addNodes(kCubes, 1);
  problem.energies.push_back(std::make_unique<PowerResiduals>(
      Vector::Ones(kCubes), Eigen::VectorXi::Constant(kCubes, 3), &targets));
  problem.energies.push_back(std::make_unique<ConstantResidual>(1e4));
  GaussNewtonOptions options;
  options.chordSteps = true;
  ConstrainedGaussNewton solver(problem, options);
  Vector x = Vector::Ones(kCubes);
  const SolveReport report = solver.solve(x);
  ASSERT_TRUE(report.converged);
  int factorisations = 0;
  for (const IterationReport& it : report.history) factorisations += it.factorized;
  EXPECT_LT((x.array() - std::cbrt(2.0)).abs().maxCoeff(), 1e-9);
  EXPECT_LE(factorisations, 3);
}

// The round-off rule's guards. The factor kept from the first solve makes the chord iteration
// scale node A's error by rhoA = 1 - (root / a)^4 a step (a: where it was factorised) and node
// B's by -1.5. A step that contracts while the objective rises beyond its round-off (B's growth,
// 9x the rule's 1e-13 of the objective), and one that does not contract (B's growth sets its
// length) while the rise is below that round-off, are both refused: the iteration refactorises.
TEST(SolverTest, TheRoundOffRuleRefusesRisingAndNonContractingChordSteps) {
  struct Case {
    const char* what;
    double errorA, errorB, rhoA, scaleB;
  };
  const Case cases[] = {{"contracting, rising", 3e-3, 6e-5, 0.3, 22.0},
                        {"not contracting", 3e-4, 6e-5, 0.0, 1.0}};
  const double root = std::cbrt(2.0);
  for (const Case& c : cases) {
    Vector targets = Vector::Constant(2, 2.0);
    Vector scales(2);
    scales << 1.0, c.scaleB;
    LeastSquaresProblem problem;
    problem.layout.addNodes(2, 1);
    problem.energies.push_back(
        std::make_unique<PowerResiduals>(scales, Eigen::VectorXi::Constant(2, 3), &targets));
    problem.energies.push_back(std::make_unique<ConstantResidual>(1e4));
    GaussNewtonOptions options;
    options.chordSteps = true;
    options.maxIterations = 1;
    ConstrainedGaussNewton solver(problem, options);
    Vector x(2);
    x << root / std::pow(1.0 - c.rhoA, 0.25), root / std::pow(2.5, 0.25);
    ASSERT_TRUE(solver.solve(x).history.at(0).factorized) << c.what;
    solver.options().maxIterations = 2;
    x << root + c.errorA, root + c.errorB;
    const SolveReport report = solver.solve(x);
    ASSERT_EQ(report.history.size(), 2u) << c.what;
    EXPECT_FALSE(report.history[0].factorized) << c.what;
    EXPECT_TRUE(report.history[1].factorized) << c.what;
  }
}

// The same stale matrix as above, with conjugate-gradient chord steps: the plain step fails,
// and M^-1 N has two eigenvalues (1 on the linear node, 36 / 9 = 4 on the cubes), so two
// iterations solve the current model exactly: the fresh factorisation's step, none made.
TEST(SolverTest, AConjugateGradientChordStepIsTheFreshStepWhereThePlainOneOvershoots) {
  constexpr Index kCubes = 50;
  Vector targets = Vector::Ones(kCubes + 1);
  const LeastSquaresProblem problem = linearAndCubes(kCubes, &targets);
  GaussNewtonOptions options;
  options.chordSteps = true;
  options.chordKrylovIterations = 4;
  options.maxIterations = 1;
  ConstrainedGaussNewton krylov(problem, options), plain(problem, options);
  plain.options().chordKrylovIterations = 0;
  Vector start = Vector::Ones(kCubes + 1);
  start[0] = 0.0;
  Vector x = start;
  ASSERT_TRUE(krylov.solve(x).history.at(0).factorized);
  x = start;
  ASSERT_TRUE(plain.solve(x).history.at(0).factorized);

  start.tail(kCubes).setConstant(std::sqrt(2.0));
  targets[0] = 11.0;
  targets.tail(kCubes).setConstant(2.0 * std::sqrt(2.0) + 2.0);
  Vector byKrylov = start, byPlain = start;
  const SolveReport a = krylov.solve(byKrylov);
  const SolveReport b = plain.solve(byPlain);
  ASSERT_EQ(a.history.size(), 1u);
  ASSERT_EQ(b.history.size(), 1u);
  EXPECT_FALSE(a.history[0].factorized);
  EXPECT_EQ(a.history[0].krylovIterations, 2);
  EXPECT_EQ(a.history[0].eta, 1.0);
  EXPECT_TRUE(b.history[0].factorized);  // the plain chord step overshot
  EXPECT_LT((byKrylov - byPlain).lpNorm<Eigen::Infinity>(),
            1e-12 * (byPlain - start).lpNorm<Eigen::Infinity>());
}

// With iterations to spare, a conjugate-gradient chord step on a kept factorisation is the step
// a fresh factorisation at the new iterate takes: the matrix it applies (blocks' Jacobians,
// eliminated nodes, layout damping, fixed nodes skipped) is the one that would be factorised.
// Preconditioned by the factor rounded to single precision too (`singleKrylov`): the rounding
// costs iterations, not accuracy.
void expectKrylovChordIsTheFreshStep(const LeastSquaresProblem& problem, const Vector& start,
                                     int warmIterations, bool singleKrylov) {
  GaussNewtonOptions options;
  options.chordSteps = true;
  options.singlePrecisionKrylov = singleKrylov;
  options.chordKrylovIterations = 1000;
  options.chordKrylovTolerance = 1e-11;
  // A proximity weight that keeps the matrix well conditioned: the comparison is of the linear
  // algebra, not of two solves' round-off along near-null directions.
  options.beta = 1e-3;
  options.alphaDecay = 1.0;  // every solve at alpha0, as a drag's previews without tracking
  options.maxIterations = 1;
  // The kept factorisation after `warmIterations`, the next step from there: a step of the size
  // a drag or a converging solve takes (from the start the first one is the mesh's size).
  GaussNewtonOptions freshOptions = options;
  freshOptions.chordSteps = false;
  ConstrainedGaussNewton chord(problem, freshOptions);
  Vector first = start;
  chord.options().maxIterations = warmIterations;
  ASSERT_EQ(chord.solve(first).iterations, warmIterations);
  chord.options() = options;
  ConstrainedGaussNewton fresh(problem, freshOptions);
  Vector byChord = first, byFresh = first;
  const SolveReport a = chord.solve(byChord);
  const SolveReport b = fresh.solve(byFresh);
  ASSERT_EQ(b.history.size(), 1u);
  // A step the line search cut (or corrected) is no test of the linear algebra.
  ASSERT_EQ(b.history[0].eta, 1.0);
  ASSERT_FALSE(b.history[0].corrected);
  ASSERT_EQ(a.history.size(), 1u);
  EXPECT_FALSE(a.history[0].factorized);
  EXPECT_GT(a.history[0].krylovIterations, 1);
  EXPECT_LT((byChord - byFresh).lpNorm<Eigen::Infinity>(),
            1e-8 * (byFresh - first).lpNorm<Eigen::Infinity>());
}

// The same chord iteration twice from the same point (the same gradient): the second takes its
// step from the first's solve (GaussNewtonOptions::chordSubspaceSize), with no substitution, and
// it is the plain chord step to round-off, through eliminated nodes and corrections too.
void expectSpanChordIsThePlainChordStep(const LeastSquaresProblem& problem, const Vector& start,
                                        int warmIterations, bool single) {
  GaussNewtonOptions options;
  options.chordSteps = true;
  options.singlePrecisionChords = single;
  options.beta = 1e-3;
  options.alphaDecay = 1.0;
  options.maxIterations = warmIterations;
  GaussNewtonOptions warm = options;
  warm.chordSteps = false;
  ConstrainedGaussNewton spanning(problem, warm), plain(problem, warm);
  Vector last = start, other = start;
  ASSERT_EQ(spanning.solve(last).iterations, warmIterations);
  ASSERT_EQ(plain.solve(other).iterations, warmIterations);
  ASSERT_EQ((last - other).lpNorm<Eigen::Infinity>(), 0.0);
  // The chord steps from where the kept factorisation was made: its fresh step's point.
  Vector first = start;
  if (warmIterations > 1) {
    ConstrainedGaussNewton lead(problem, warm);
    lead.options().maxIterations = warmIterations - 1;
    ASSERT_EQ(lead.solve(first).iterations, warmIterations - 1);
  }
  options.maxIterations = 1;
  spanning.options() = options;
  spanning.options().chordSubspaceSize = 4;
  plain.options() = options;
  Vector byPlain = first, once = first, twice = first;
  const IterationReport plainStep = plain.solve(byPlain).history.at(0);
  const IterationReport onceStep = spanning.solve(once).history.at(0);
  const IterationReport twiceStep = spanning.solve(twice).history.at(0);
  ASSERT_FALSE(plainStep.factorized || onceStep.factorized || twiceStep.factorized);
  ASSERT_EQ(plainStep.eta, 1.0);
  EXPECT_FALSE(onceStep.fromEarlierSolves);
  EXPECT_TRUE(twiceStep.fromEarlierSolves);
  const double step = (byPlain - first).lpNorm<Eigen::Infinity>();
  EXPECT_LT((once - byPlain).lpNorm<Eigen::Infinity>(), 1e-12 * step);
  EXPECT_LT((twice - byPlain).lpNorm<Eigen::Infinity>(), 1e-10 * step);
}

TEST(SolverTest, ChordStepVariantsAreTheirExactStepsOnDeformationProblems) {
  {
    // Planar AMAP (a complex factorisation) on a disc with three pins.
    const PlanarDisc d(6);
    const detail::VertexRoles roles = pinnedRoles(d.V, {0, d.V / 2, d.V - 1});
    const LeastSquaresProblem problem =
        detail::makePlanarProblem(d.mesh, d.z, roles, DeformMode::Amap, 0.5);
    SCOPED_TRACE("planar AMAP");
    for (const bool single : {false, true}) {
      const Vector start = pulledStart(problem, d.z, roles, 1.3, 0.2);
      expectKrylovChordIsTheFreshStep(problem, start, 1, single);
      expectSpanChordIsThePlainChordStep(problem, start, 1, single);
    }
  }
  {
    // 3D ED MC: eliminated deviations, constraints, damped conjugators and deviations.
    const PinnedSphere sphere;
    LeastSquaresProblem problem = sphere.problem(DeformMode::MetricConformal);
    sphere.dampConjugatorsAndDeviations(problem);
    SCOPED_TRACE("3D ED MC");
    for (const bool single : {false, true}) {
      expectKrylovChordIsTheFreshStep(problem, sphere.start(problem), 7, single);
      expectSpanChordIsThePlainChordStep(problem, sphere.start(problem), 7, single);
    }
  }
}

// Single-precision chord steps (a drag's previews) are the double chord step to single
// precision; a later solve in double does not take chord steps on a rounded factor but
// factorises afresh, and ends where the double path ends. A back end that solves in double only
// (Eigen's) leaves its factor to that solve's chord steps.
TEST(SolverTest, SinglePrecisionChordStepsLeaveTheFactorToASolveInDouble) {
  const PinnedSphere sphere;
  const LeastSquaresProblem problem = sphere.problem(DeformMode::Amap);
  const bool cholmod = makeCholmodCholesky() != nullptr;
  for (const bool rounds : {cholmod, false}) {
    SCOPED_TRACE(rounds ? "rounded factor" : "factor in double");
    auto backEnd = [&] { return rounds ? makeDefaultCholesky() : makeEigenCholesky(); };
    ConstrainedGaussNewton single(problem, {}, backEnd()), twice(problem, {}, backEnd());
    Vector warm = sphere.start(problem);
    Vector other = warm;
    ASSERT_TRUE(single.solve(warm).converged);
    ASSERT_TRUE(twice.solve(other).converged);
    ASSERT_EQ((warm - other).lpNorm<Eigen::Infinity>(), 0.0);
    // A drag's next targets: the pins move by 1 % of the size.
    for (Index v : sphere.pins) warm[problem.layout.offset(sphere.V + v) + 2] += 0.01;

    for (ConstrainedGaussNewton* solver : {&single, &twice}) {
      solver->options().chordSteps = true;
      solver->options().maxIterations = 1;
    }
    single.options().singlePrecisionChords = true;
    Vector bySingle = warm, byDouble = warm;
    const SolveReport a = single.solve(bySingle);
    const SolveReport b = twice.solve(byDouble);
    ASSERT_EQ(a.history.size(), 1u);
    ASSERT_EQ(b.history.size(), 1u);
    EXPECT_FALSE(a.history[0].factorized);
    EXPECT_FALSE(b.history[0].factorized);
    const double step = (byDouble - warm).lpNorm<Eigen::Infinity>();
    const double apart = (bySingle - byDouble).lpNorm<Eigen::Infinity>();
    EXPECT_LT(apart, 1e-4 * step);
    if (rounds) {
      EXPECT_GT(apart, 0.0);
    } else {
      EXPECT_EQ(apart, 0.0);
    }

    single.options().singlePrecisionChords = false;
    const SolveReport inDouble = single.solve(bySingle);
    ASSERT_EQ(inDouble.history.size(), 1u);
    EXPECT_EQ(inDouble.history[0].factorized, rounds);
    // Both end at the same minimiser.
    for (ConstrainedGaussNewton* solver : {&single, &twice}) solver->options().maxIterations = 50;
    ASSERT_TRUE(single.solve(bySingle).converged);
    ASSERT_TRUE(twice.solve(byDouble).converged);
    EXPECT_LT((bySingle - byDouble).lpNorm<Eigen::Infinity>(), 1e-8);
  }
}

// Single-precision conjugate gradients alone (constrained drag previews) leave the plain chord
// steps in double: bit for bit those of a solver without the option.
TEST(SolverTest, SinglePrecisionKrylovLeavesPlainChordStepsInDouble) {
  const PinnedSphere sphere;
  const LeastSquaresProblem problem = sphere.problem(DeformMode::Amap);
  GaussNewtonOptions options;
  options.chordKrylovIterations = 4;
  ConstrainedGaussNewton withOption(problem, options), without(problem, options);
  withOption.options().singlePrecisionKrylov = true;
  Vector x = sphere.start(problem);
  ASSERT_TRUE(withOption.solve(x).converged);
  Vector y = sphere.start(problem);
  ASSERT_TRUE(without.solve(y).converged);
  for (ConstrainedGaussNewton* solver : {&withOption, &without}) {
    solver->options().chordSteps = true;
    solver->options().maxIterations = 1;
  }
  for (int update = 0; update < 3; ++update) {
    for (Index v : sphere.pins) {
      x[problem.layout.offset(sphere.V + v) + 2] += 0.01;
      y[problem.layout.offset(sphere.V + v) + 2] += 0.01;
    }
    const SolveReport a = withOption.solve(x);
    const SolveReport b = without.solve(y);
    ASSERT_EQ(a.history.size(), 1u) << update;
    ASSERT_EQ(b.history.size(), 1u) << update;
    EXPECT_FALSE(a.history[0].factorized) << update;
    EXPECT_EQ(a.history[0].krylovIterations, 0) << update;
    EXPECT_EQ(0, std::memcmp(x.data(), y.data(), sizeof(double) * x.size())) << update;
  }
}

// Chord steps try the kept matrix's step first and turn to conjugate gradients when it fails.
// Conjugate gradients that fail on a factorisation no chord step has used (a jump even the fresh
// Gauss-Newton step overshoots) pause them until a plain chord step is taken again.
TEST(SolverTest, ConjugateGradientsPauseAfterFailingOnAFreshMatrixAndComeBack) {
  constexpr Index kCubes = 20;
  Vector targets = Vector::Ones(kCubes);
  LeastSquaresProblem problem;
  problem.layout.addNodes(kCubes, 1);
  problem.energies.push_back(std::make_unique<PowerResiduals>(
      Vector::Ones(kCubes), Eigen::VectorXi::Constant(kCubes, 3), &targets));
  GaussNewtonOptions options;
  options.chordSteps = true;
  options.chordKrylovIterations = 4;
  options.maxIterations = 1;
  ConstrainedGaussNewton solver(problem, options);
  Vector x = Vector::Ones(kCubes);
  ASSERT_TRUE(solver.solve(x).history.at(0).factorized);
  targets.setConstant(1000.0);  // the step 333 from x = 1 raises x^3 - 1000 to 3.7e7
  const SolveReport jump = solver.solve(x);
  ASSERT_EQ(jump.history.size(), 1u);
  EXPECT_TRUE(jump.history[0].factorized);
  EXPECT_LT(jump.history[0].eta, 1.0);
  solver.options().chordSteps = false;
  solver.options().maxIterations = 100;
  ASSERT_TRUE(solver.solve(x).converged);
  solver.options().chordSteps = true;
  solver.options().maxIterations = 1;

  targets.array() += 1e-3;
  const SolveReport small = solver.solve(x);
  ASSERT_EQ(small.history.size(), 1u);
  EXPECT_FALSE(small.history[0].factorized);
  EXPECT_EQ(small.history[0].krylovIterations, 0);  // the plain step, taken

  // At sqrt(2) times the kept matrix's x the plain step overshoots 4x; conjugate gradients
  // (back after the plain step above) give the fresh step without a refactorisation.
  const double moved = std::sqrt(2.0) * x[0];
  x.setConstant(moved);
  targets.setConstant(moved * moved * moved + 2.0);
  const SolveReport overshoot = solver.solve(x);
  ASSERT_EQ(overshoot.history.size(), 1u);
  EXPECT_FALSE(overshoot.history[0].factorized);
  EXPECT_EQ(overshoot.history[0].krylovIterations, 1);
  EXPECT_LT(solver.evaluate(x).energyLInf, 1e-3);
}

// releaseFactorization frees the factor: the next solve analyses and factorises afresh (no
// chord step on the old one) and takes the path of a solver that never factorised, bit for bit.
TEST(SolverTest, AReleasedFactorisationIsAnalysedAndFactorisedAfresh) {
  constexpr Index kCubes = 50;
  Vector scales = Vector::Ones(kCubes);
  Eigen::VectorXi powers = Eigen::VectorXi::Constant(kCubes, 3);
  Vector targets = Vector::Constant(kCubes, 8.0);
  LeastSquaresProblem problem;
  problem.layout.addNodes(kCubes, 1);
  problem.energies.push_back(std::make_unique<PowerResiduals>(scales, powers, &targets));
  GaussNewtonOptions options;
  options.chordSteps = true;
  ConstrainedGaussNewton kept(problem, options), released(problem, options);
  Vector x = Vector::Ones(kCubes);
  ASSERT_TRUE(kept.solve(x).converged);
  x.setOnes();
  ASSERT_TRUE(released.solve(x).converged);
  released.releaseFactorization();

  targets.array() += 1e-3;
  Vector fromKept = x, fromReleased = x, fromFresh = x;
  const SolveReport a = kept.solve(fromKept);
  const SolveReport b = released.solve(fromReleased);
  ConstrainedGaussNewton fresh(problem, options);
  const SolveReport c = fresh.solve(fromFresh);
  ASSERT_TRUE(a.converged && b.converged && c.converged);
  EXPECT_FALSE(a.history.at(0).factorized);  // the kept factor serves a chord step
  EXPECT_TRUE(b.history.at(0).factorized);
  EXPECT_EQ(b.iterations, c.iterations);
  EXPECT_EQ((fromReleased - fromFresh).lpNorm<Eigen::Infinity>(), 0.0);
  EXPECT_LT((fromReleased - fromKept).lpNorm<Eigen::Infinity>(), 1e-8);
}

// A chord solve with new data starts at the weight the last solve reached (not alpha0), but not
// below the floor; it does not reuse a matrix of a weight more than one alphaDecay away; and a
// solve that stops tracking (a release) restarts at alpha0 though it resumes.
TEST(SolverTest, TrackingSolvesStartAtTheLastWeightAboveTheFloor) {
  LeastSquaresProblem problem = nearestCirclePoint();
  GaussNewtonOptions options;
  options.chordSteps = true;
  options.trackingAlphaFloor = 0.01;
  options.maxIterations = 3;
  ConstrainedGaussNewton solver(problem, options);
  Vector x(2);
  x << 3.0, -0.5;
  const SolveReport first = solver.solve(x);
  ASSERT_EQ(first.history.size(), 3u);
  EXPECT_EQ(first.history[0].alpha, options.alpha0);  // nothing to track yet
  const double reached = options.alpha0 * std::pow(options.alphaDecay, 3);

  const SolveReport tracked = solver.solve(x);
  ASSERT_FALSE(tracked.history.empty());
  EXPECT_DOUBLE_EQ(tracked.history[0].alpha, reached);

  solver.options().maxIterations = 200;
  const SolveReport converged = solver.solve(x, {}, true);
  ASSERT_TRUE(converged.converged);
  const double lastFactorized = [&] {
    for (auto it = converged.history.rbegin(); it != converged.history.rend(); ++it) {
      if (it->factorized) return it->alpha;
    }
    return 0.0;
  }();
  ASSERT_LT(lastFactorized, options.trackingAlphaFloor * options.alphaDecay);
  solver.options().maxIterations = 1;
  const SolveReport floored = solver.solve(x);
  ASSERT_EQ(floored.history.size(), 1u);
  EXPECT_DOUBLE_EQ(floored.history[0].alpha, options.trackingAlphaFloor);
  // The kept matrix models a weight more than one halving below: a fresh one.
  EXPECT_TRUE(floored.history[0].factorized);

  // Resuming after a tracking solve, without tracking: the weight starts over.
  solver.options().trackingAlphaFloor = 0.0;
  const SolveReport release = solver.solve(x, {}, true);
  ASSERT_FALSE(release.history.empty());
  EXPECT_EQ(release.history[0].alpha, options.alpha0);

  // Without chord steps the floor does nothing: every fresh solve starts at alpha0.
  solver.options().chordSteps = false;
  solver.options().trackingAlphaFloor = 0.01;
  EXPECT_EQ(solver.solve(x).history.at(0).alpha, options.alpha0);
}

TEST(SolverTest, TheKktEndPointIsTheConstrainedMinimiser) {
  LeastSquaresProblem problem = nearestCirclePoint();
  GaussNewtonOptions options;
  options.kktEndPoint = true;
  ConstrainedGaussNewton solver(problem, options);
  Vector x(2);
  x << 0.3, 0.1;
  const SolveReport report = solver.solve(x);
  ASSERT_TRUE(report.converged);
  EXPECT_TRUE(report.endedAtKktPoint);
  EXPECT_TRUE(report.history.back().kkt);
  // Where the path alone stops 1e-4 short (QuadraticConstraintIsMetAndTheEnergyMinimised).
  EXPECT_NEAR(x[0], std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(x[1], std::sqrt(0.5), 1e-12);
}

// J (rows of `constraints` or energies, columns of the free unknowns) and the residuals at x.
void denseJacobian(const LeastSquaresProblem& problem, bool constraints, const Vector& x,
                   Eigen::MatrixXd& jacobian, Vector& residuals) {
  const VariableLayout& layout = problem.layout;
  std::vector<Index> column(layout.numVariables(), -1);
  Index free = 0;
  for (Index n = 0; n < layout.numNodes(); ++n) {
    if (layout.isFixed(n)) continue;
    for (int r = 0; r < layout.nodeSize(n); ++r) column[layout.offset(n) + r] = free++;
  }
  const auto& sets = constraints ? problem.constraints : problem.energies;
  Index rows = 0;
  for (const auto& set : sets) rows += set->numBlocks() * set->residualsPerBlock();
  jacobian.setZero(rows, free);
  residuals.resize(rows);
  Index row = 0;
  for (const auto& set : sets) {
    const int R = set->residualsPerBlock();
    std::vector<Index> nodes(set->nodesPerBlock());
    for (Index b = 0; b < set->numBlocks(); ++b) {
      set->blockNodes(b, nodes.data());
      int K = 0;
      for (Index n : nodes) K += layout.nodeSize(n);
      std::vector<double> r(R), j(static_cast<size_t>(R) * K);
      set->evaluate(b, x, r.data(), j.data());
      int c = 0;
      for (Index n : nodes) {
        for (int k = 0; k < layout.nodeSize(n); ++k, ++c) {
          const Index to = column[layout.offset(n) + k];
          if (to < 0) continue;
          for (int i = 0; i < R; ++i) jacobian(row + i, to) += j[i * K + c];
        }
      }
      for (int i = 0; i < R; ++i) residuals[row + i] = r[i];
      row += R;
    }
  }
}

// |J_F^T F + J_C^T lambda| / |J_F^T F| with the least-squares multipliers: 0 at a KKT point.
double stationarity(const LeastSquaresProblem& problem, const Vector& x) {
  Eigen::MatrixXd energyJacobian, constraintJacobian;
  Vector energyResiduals, constraintResiduals;
  denseJacobian(problem, false, x, energyJacobian, energyResiduals);
  denseJacobian(problem, true, x, constraintJacobian, constraintResiduals);
  const Vector gradient = energyJacobian.transpose() * energyResiduals;
  const Eigen::MatrixXd transposed = constraintJacobian.transpose();
  const Vector multipliers = transposed.completeOrthogonalDecomposition().solve(-gradient);
  return (gradient + transposed * multipliers).norm() / gradient.norm();
}

// On deformation problems (planar and 3D ED MC) the end phase ends where the gradient
// of the energy lies in the span of the constraints' gradients, a point of equations, which the
// path's round-off (the Schur complement of the deviations or not) no longer moves.
TEST(SolverTest, TheKktEndPointIsStationaryAndIndependentOfThePath) {
  const PlanarDisc d(5);
  const detail::VertexRoles planarRoles =
      pinnedRoles(d.V, {0, d.V / 4, d.V / 2, 3 * d.V / 4, d.V - 1});
  const PinnedSphere sphere;
  struct Case {
    std::string name;
    LeastSquaresProblem problem;
    Vector start;
  };
  std::vector<Case> cases;
  {
    LeastSquaresProblem problem =
        detail::makePlanarProblem(d.mesh, d.z, planarRoles, DeformMode::MetricConformal, 0.0);
    Vector start = pulledStart(problem, d.z, planarRoles, 1.3, 0.2);
    cases.push_back({"planar mc", std::move(problem), std::move(start)});
  }
  {
    LeastSquaresProblem problem = sphere.problem(DeformMode::MetricConformal);
    Vector start = sphere.start(problem);
    // One pin off the Moebius image, so that the minimiser keeps some energy.
    start[problem.layout.offset(sphere.V + sphere.pins[1])] += 0.05;
    cases.push_back({"space mc", std::move(problem), std::move(start)});
  }
  for (Case& c : cases) {
    GaussNewtonOptions options;
    options.kktEndPoint = true;
    Vector x = c.start;
    const SolveReport report = ConstrainedGaussNewton(c.problem, options).solve(x);
    ASSERT_TRUE(report.converged) << c.name;
    ASSERT_TRUE(report.endedAtKktPoint) << c.name;
    EXPECT_LE(report.maxConstraintError, options.constraintTolerance) << c.name;
    const double size = x.lpNorm<Eigen::Infinity>();
    Vector path = c.start;
    options.kktEndPoint = false;
    ASSERT_TRUE(ConstrainedGaussNewton(c.problem, options).solve(path).converged) << c.name;
    EXPECT_LE(report.energy, ConstrainedGaussNewton(c.problem, options).evaluate(path).energy)
        << c.name;
    const double kktStationarity = stationarity(c.problem, x);
    EXPECT_LT(kktStationarity, 1e-7) << c.name;
    EXPECT_LT(kktStationarity, 1e-3 * stationarity(c.problem, path)) << c.name;
    // The deviations in the sparse factorisation (other round-off along the path): the same
    // point.
    options.kktEndPoint = true;
    LeastSquaresProblem plain;
    plain.layout = withoutElimination(c.problem.layout);
    for (auto& set : c.problem.energies) plain.energies.push_back(std::move(set));
    for (auto& set : c.problem.constraints) plain.constraints.push_back(std::move(set));
    Vector full = c.start;
    ASSERT_TRUE(ConstrainedGaussNewton(plain, options).solve(full).endedAtKktPoint) << c.name;
    EXPECT_LT((full - x).lpNorm<Eigen::Infinity>(), 1e-10 * size) << c.name;
  }
}

// A budget of one iteration a call, resumed: the end phase goes on where it stopped and ends
// bit for bit where one call ends.
TEST(SolverTest, TheKktEndPhaseResumesOverSlices) {
  const PinnedSphere sphere;
  const LeastSquaresProblem problem = sphere.problem(DeformMode::MetricConformal);
  GaussNewtonOptions options;
  options.kktEndPoint = true;
  Vector whole = sphere.start(problem);
  const SolveReport once = ConstrainedGaussNewton(problem, options).solve(whole);
  ASSERT_TRUE(once.endedAtKktPoint);
  options.maxIterations = 1;
  ConstrainedGaussNewton sliced(problem, options);
  Vector x = sphere.start(problem);
  SolveReport slice = sliced.solve(x);
  int calls = 1;
  while (!slice.converged && calls < 300) {
    slice = sliced.solve(x, {}, true);
    ++calls;
  }
  EXPECT_TRUE(slice.endedAtKktPoint);
  EXPECT_EQ(calls, once.iterations);
  EXPECT_EQ(x, whole);
}

}  // namespace
}  // namespace moebius
