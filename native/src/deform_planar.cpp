#include <algorithm>
#include <cmath>

#include "deform_internal.h"
#include "moebius/algebra.h"
#include "residual_blocks.h"

namespace moebius::detail {
namespace {

// Node numbering of the ED system: Y of vertex v is node v, w is node V + v, and the edge
// deviation of extended edge p is node 2V + p. Every node is one complex number.
struct EdNodes {
  Index numVertices;
  Index y(Index v) const { return v; }
  Index w(Index v) const { return numVertices + v; }
  Index e(Index pair) const { return 2 * numVertices + pair; }
};

inline Complex complexAt(const Vector& x, Index node) { return {x[2 * node], x[2 * node + 1]}; }

// Writes the 2x2 real block of multiplication by a into a row-major Jacobian with K columns.
inline void putComplex(double* jacobian, int K, int column, Complex a) {
  jacobian[column] = a.real();
  jacobian[column + 1] = -a.imag();
  jacobian[K + column] = a.imag();
  jacobian[K + column + 1] = a.real();
}

// The Hessian block of Re(conj(W) a u v) in the complex unknowns u and v (W: the residual
// pair's weights as one complex number): [Re c, Im c; Im c, -Re c] with c = W conj(a),
// symmetric, so it serves both (u, v) and (v, u).
inline Eigen::Matrix2d bilinearComplexBlock(Complex a, Complex W) {
  const Complex c = W * std::conj(a);
  Eigen::Matrix2d m;
  m << c.real(), c.imag(), c.imag(), -c.real();
  return m;
}

inline void putResidual(double* residual, Complex r) {
  residual[0] = r.real();
  residual[1] = r.imag();
}

// AMAP energy per extended edge: Y_i z_ik Y_k - (w_k - w_i).
class AmapResiduals final : public ResidualSet {
 public:
  AmapResiduals(std::vector<VertexPair> pairs, const std::vector<Complex>& z, EdNodes n)
      : pairs_(std::move(pairs)), z_(z), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pairs_.size()); }
  int residualsPerBlock() const override { return 2; }
  int nodesPerBlock() const override { return 4; }
  void blockNodes(Index b, Index* nodes) const override {
    const VertexPair& p = pairs_[b];
    nodes[0] = n_.y(p.i);
    nodes[1] = n_.y(p.k);
    nodes[2] = n_.w(p.i);
    nodes[3] = n_.w(p.k);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const VertexPair& p = pairs_[b];
    const Complex zik = z_[p.k] - z_[p.i];
    const Complex yi = complexAt(x, n_.y(p.i)), yk = complexAt(x, n_.y(p.k));
    const Complex wi = complexAt(x, n_.w(p.i)), wk = complexAt(x, n_.w(p.k));
    putResidual(residual, yi * zik * yk - (wk - wi));
    if (!jacobian) return;
    putComplex(jacobian, 8, 0, zik * yk);
    putComplex(jacobian, 8, 2, yi * zik);
    putComplex(jacobian, 8, 4, 1.0);
    putComplex(jacobian, 8, 6, -1.0);
  }
  bool addCurvature(Index b, const Vector&, const double* weights, double* hessian) const override {
    const VertexPair& p = pairs_[b];
    const Complex zik = z_[p.k] - z_[p.i];
    addMixedBlock(hessian, 8, 2, 0, bilinearComplexBlock(zik, {weights[0], weights[1]}));
    return true;
  }

 private:
  std::vector<VertexPair> pairs_;
  const std::vector<Complex>& z_;
  EdNodes n_;
};

// Inversion control per extended edge: alpha_inv (Y_k - Y_i), zero when the face's map has c = 0.
class InversionResiduals final : public ResidualSet {
 public:
  InversionResiduals(std::vector<VertexPair> pairs, double weight, EdNodes n)
      : pairs_(std::move(pairs)), weight_(weight), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pairs_.size()); }
  int residualsPerBlock() const override { return 2; }
  int nodesPerBlock() const override { return 2; }
  void blockNodes(Index b, Index* nodes) const override {
    nodes[0] = n_.y(pairs_[b].i);
    nodes[1] = n_.y(pairs_[b].k);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Complex yi = complexAt(x, n_.y(pairs_[b].i)), yk = complexAt(x, n_.y(pairs_[b].k));
    putResidual(residual, weight_ * (yk - yi));
    if (!jacobian) return;
    putComplex(jacobian, 4, 0, -weight_);
    putComplex(jacobian, 4, 2, weight_);
  }
  // Linear: no curvature.
  bool addCurvature(Index, const Vector&, const double*, double*) const override { return true; }

 private:
  std::vector<VertexPair> pairs_;
  double weight_;
  EdNodes n_;
};

// Edge-deviation compatibility, hard: (Y_i z_ik Y_k - e_ik (w_k - w_i)) / |z_ik| = 0.
class DeviationConstraints final : public ResidualSet {
 public:
  DeviationConstraints(std::vector<VertexPair> pairs, const std::vector<Complex>& z, EdNodes n)
      : pairs_(std::move(pairs)), z_(z), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pairs_.size()); }
  int residualsPerBlock() const override { return 2; }
  int nodesPerBlock() const override { return 5; }
  void blockNodes(Index b, Index* nodes) const override {
    const VertexPair& p = pairs_[b];
    nodes[0] = n_.y(p.i);
    nodes[1] = n_.y(p.k);
    nodes[2] = n_.w(p.i);
    nodes[3] = n_.w(p.k);
    nodes[4] = n_.e(b);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const VertexPair& p = pairs_[b];
    const Complex zik = z_[p.k] - z_[p.i];
    const double inverseLength = 1.0 / std::abs(zik);
    const Complex yi = complexAt(x, n_.y(p.i)), yk = complexAt(x, n_.y(p.k));
    const Complex wi = complexAt(x, n_.w(p.i)), wk = complexAt(x, n_.w(p.k));
    const Complex e = complexAt(x, n_.e(b));
    putResidual(residual, (yi * zik * yk - e * (wk - wi)) * inverseLength);
    if (!jacobian) return;
    putComplex(jacobian, 10, 0, zik * yk * inverseLength);
    putComplex(jacobian, 10, 2, yi * zik * inverseLength);
    putComplex(jacobian, 10, 4, e * inverseLength);
    putComplex(jacobian, 10, 6, -e * inverseLength);
    putComplex(jacobian, 10, 8, -(wk - wi) * inverseLength);
  }
  bool addCurvature(Index b, const Vector&, const double* weights, double* hessian) const override {
    const VertexPair& p = pairs_[b];
    const Complex zik = z_[p.k] - z_[p.i];
    const double inverseLength = 1.0 / std::abs(zik);
    const Complex W(weights[0], weights[1]);
    addMixedBlock(hessian, 10, 2, 0, bilinearComplexBlock(zik * inverseLength, W));
    addMixedBlock(hessian, 10, 6, 8, bilinearComplexBlock(-inverseLength, W));
    addMixedBlock(hessian, 10, 4, 8, bilinearComplexBlock(inverseLength, W));
    return true;
  }

 private:
  std::vector<VertexPair> pairs_;
  const std::vector<Complex>& z_;
  EdNodes n_;
};

// Exact MC: |e|^2 - 1 = 0; exact IAP: Im(e) = 0; for the listed extended edges.
class DeviationShapeConstraints final : public ResidualSet {
 public:
  DeviationShapeConstraints(std::vector<Index> edges, DeformMode mode, EdNodes n)
      : edges_(std::move(edges)), metric_(mode == DeformMode::MetricConformal), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(edges_.size()); }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = n_.e(edges_[b]); }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Complex e = complexAt(x, n_.e(edges_[b]));
    if (metric_) {
      residual[0] = std::norm(e) - 1.0;
      if (jacobian) {
        jacobian[0] = 2.0 * e.real();
        jacobian[1] = 2.0 * e.imag();
      }
    } else {
      residual[0] = e.imag();
      if (jacobian) {
        jacobian[0] = 0.0;
        jacobian[1] = 1.0;
      }
    }
  }
  bool addCurvature(Index, const Vector&, const double* weights, double* hessian) const override {
    if (metric_) {
      hessian[0] += 2.0 * weights[0];
      hessian[3] += 2.0 * weights[0];
    }
    return true;
  }

 private:
  std::vector<Index> edges_;
  bool metric_;
  EdNodes n_;
};

// One Möbius map per polygon: each run (i, j, k, l) of consecutive vertices keeps its rest
// cross-ratio, (w_j - w_i)(w_l - w_k) - CR0 (w_i - w_l)(w_k - w_j) = 0, scaled to be relative.
// A run of four pinned vertices has no unknown: the targets alone meet it or not, and within
// kPinnedRoundOff (targets rounded to float32 or in a file) it counts as met.
class CrossRatioConstraints final : public ResidualSet {
 public:
  struct Run {
    Index v[4];
    Complex restCrossRatio;
    double inverseScale;
    bool pinned;  // all four positions fixed
  };
  CrossRatioConstraints(std::vector<Run> runs, EdNodes n) : runs_(std::move(runs)), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(runs_.size()); }
  int residualsPerBlock() const override { return 2; }
  int nodesPerBlock() const override { return 4; }
  void blockNodes(Index b, Index* nodes) const override {
    for (int c = 0; c < 4; ++c) nodes[c] = n_.w(runs_[b].v[c]);
  }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Run& run = runs_[b];
    const Complex wi = complexAt(x, n_.w(run.v[0])), wj = complexAt(x, n_.w(run.v[1]));
    const Complex wk = complexAt(x, n_.w(run.v[2])), wl = complexAt(x, n_.w(run.v[3]));
    const Complex a = wj - wi, bb = wl - wk, c = wi - wl, d = wk - wj;
    const Complex cr = run.restCrossRatio;
    const double s = run.inverseScale;
    const Complex mismatch = a * bb - cr * c * d;
    const bool roundOff =
        run.pinned &&
        std::abs(mismatch) <= kPinnedRoundOff * std::max(1.0, std::abs(cr)) * std::abs(c * d);
    putResidual(residual, roundOff ? Complex(0.0) : mismatch * s);
    if (!jacobian) return;
    putComplex(jacobian, 8, 0, (-bb - cr * d) * s);
    putComplex(jacobian, 8, 2, (bb + cr * c) * s);
    putComplex(jacobian, 8, 4, (-a - cr * c) * s);
    putComplex(jacobian, 8, 6, (a + cr * d) * s);
  }
  // The mismatch is a sum of products of differences: (w_j - w_i)(w_l - w_k) and
  // -cr (w_i - w_l)(w_k - w_j), each term of which is bilinear (a pinned run: nothing free).
  bool addCurvature(Index b, const Vector&, const double* weights, double* hessian) const override {
    const Run& run = runs_[b];
    const Complex W(weights[0], weights[1]);
    // Coefficients of the four positions (i, j, k, l) in each factor.
    const double a[4] = {-1, 1, 0, 0}, bb[4] = {0, 0, -1, 1};
    const double c[4] = {1, 0, 0, -1}, d[4] = {0, -1, 1, 0};
    const Eigen::Matrix2d first = bilinearComplexBlock(run.inverseScale, W);
    const Eigen::Matrix2d second = bilinearComplexBlock(-run.restCrossRatio * run.inverseScale, W);
    for (int u = 0; u < 4; ++u) {
      for (int v = 0; v < 4; ++v) {
        const double pq = a[u] * bb[v], cd = c[u] * d[v];
        if (pq == 0.0 && cd == 0.0) continue;
        addMixedBlock(hessian, 8, 2 * v, 2 * u, pq * first + cd * second);
      }
    }
    return true;
  }

 private:
  std::vector<Run> runs_;
  EdNodes n_;
};

// Soft pins: sqrt(weight) (w_v - target_v).
class PlanarSoftPins final : public ResidualSet {
 public:
  struct Pull {
    Index vertex;
    double root;  // sqrt of the scaled weight
  };
  // `targets` is read at every evaluation, so a persistent solve can move the soft targets.
  PlanarSoftPins(std::vector<Pull> pulls, const std::vector<Complex>& targets, EdNodes n)
      : pulls_(std::move(pulls)), targets_(targets), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pulls_.size()); }
  int residualsPerBlock() const override { return 2; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = n_.w(pulls_[b].vertex); }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Pull& p = pulls_[b];
    putResidual(residual, p.root * (complexAt(x, n_.w(p.vertex)) - targets_[p.vertex]));
    if (!jacobian) return;
    jacobian[0] = p.root;
    jacobian[1] = 0.0;
    jacobian[2] = 0.0;
    jacobian[3] = p.root;
  }
  // Linear: no curvature.
  bool addCurvature(Index, const Vector&, const double*, double*) const override { return true; }

 private:
  std::vector<Pull> pulls_;
  const std::vector<Complex>& targets_;
  EdNodes n_;
};

std::vector<CrossRatioConstraints::Run> polygonRuns(const PolygonMesh& mesh,
                                                    const std::vector<Complex>& z,
                                                    const VertexRoles& roles) {
  std::vector<CrossRatioConstraints::Run> runs;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    if (!constrainedPolygon(mesh, f, roles)) continue;
    const Index degree = mesh.faceDegree(f);
    // A polygon has degree - 3 independent cross-ratios beyond its Möbius map.
    for (Index start = 0; start + 3 < degree; ++start) {
      CrossRatioConstraints::Run run;
      for (int c = 0; c < 4; ++c) run.v[c] = mesh.faceVertex(f, start + c);
      const Complex zi = z[run.v[0]], zj = z[run.v[1]], zk = z[run.v[2]], zl = z[run.v[3]];
      const Complex denominator = (zi - zl) * (zk - zj);
      run.restCrossRatio = (zj - zi) * (zl - zk) / denominator;
      run.inverseScale = 1.0 / std::abs(denominator);
      run.pinned = roles.fixedPositions(run.v);
      runs.push_back(run);
    }
  }
  return runs;
}

void fixNodes(VariableLayout& layout, const PolygonMesh& mesh, const VertexRoles& roles,
              EdNodes n) {
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (roles.fixedPosition(v)) layout.fix(n.w(v));
    if (roles.frozen[v]) layout.fix(n.y(v));
  }
}

}  // namespace

std::vector<Index> exactShapedEdges(const std::vector<VertexPair>& pairs,
                                    const std::vector<Complex>& z, const VertexRoles& roles,
                                    DeformMode mode, const std::vector<Complex>& targets) {
  const bool metric = mode == DeformMode::MetricConformal;
  // Without targets nothing is known to hold: no value, every condition stays.
  std::function<double(size_t)> value;
  if (targets.size() == z.size()) {
    value = [&](size_t p) {
      const Index i = pairs[p].i, k = pairs[p].k;
      const Complex ratio = (targets[k] - targets[i]) / (z[k] - z[i]);
      return metric ? std::log(std::abs(ratio)) : std::arg(ratio);
    };
  }
  return keptPinnedConditions(pairs, roles, value, metric ? 0.0 : kPi, kPinnedRoundOff);
}

LeastSquaresProblem makePlanarProblem(const PolygonMesh& mesh, const std::vector<Complex>& z,
                                      const VertexRoles& roles, DeformMode exactMode,
                                      double alphaInversion, const std::vector<Complex>& targets) {
  const Index V = mesh.numVertices();
  const EdNodes nodes{V};
  const std::vector<VertexPair> pairs = activePairs(mesh, roles);
  const bool deviations = exactMode != DeformMode::Amap;
  LeastSquaresProblem problem;
  problem.layout.addNodes(2 * V + (deviations ? static_cast<Index>(pairs.size()) : 0), 2);
  // An edge's deviation only meets its own edge's unknowns: the solver eliminates it.
  for (Index p = 0; deviations && p < static_cast<Index>(pairs.size()); ++p) {
    problem.layout.eliminate(nodes.e(p));
  }
  fixNodes(problem.layout, mesh, roles, nodes);
  problem.energies.push_back(std::make_unique<AmapResiduals>(pairs, z, nodes));
  std::vector<PlanarSoftPins::Pull> pulls;
  for (Index v = 0; v < static_cast<Index>(roles.softWeight.size()); ++v) {
    if (roles.softWeight[v] > 0.0 && !roles.fixedPosition(v)) {
      pulls.push_back({v, std::sqrt(roles.softWeight[v])});
    }
  }
  if (!pulls.empty()) {
    problem.energies.push_back(std::make_unique<PlanarSoftPins>(std::move(pulls), targets, nodes));
  }
  // The exact stages refine the AMAP result with the AMAP energy alone: inversion control works
  // against the scale changes MC needs and makes the constrained problem stall.
  if (alphaInversion > 0.0 && !deviations) {
    problem.energies.push_back(std::make_unique<InversionResiduals>(pairs, alphaInversion, nodes));
  }
  if (deviations) {
    problem.constraints.push_back(std::make_unique<DeviationConstraints>(pairs, z, nodes));
    problem.constraints.push_back(std::make_unique<DeviationShapeConstraints>(
        exactShapedEdges(pairs, z, roles, exactMode, targets), exactMode, nodes));
  }
  std::vector<CrossRatioConstraints::Run> runs = polygonRuns(mesh, z, roles);
  if (!runs.empty()) {
    problem.constraints.push_back(std::make_unique<CrossRatioConstraints>(std::move(runs), nodes));
  }
  return problem;
}

namespace {

// The planar ED solve kept between calls: both stages' problems and solvers (patterns analysed
// once) and the last AMAP iterate, from which the next call starts.
class PlanarSession final : public SolveSession {
 public:
  PlanarSession(const PolygonMesh& mesh, std::vector<Complex> z, VertexRoles roles,
                const DeformOptions& options, double alphaInversion,
                const std::vector<Vector3>& targets, const std::vector<Vector3>& start)
      : mesh_(mesh),
        z_(std::move(z)),
        roles_(std::move(roles)),
        mode_(options.mode),
        alphaInversion_(alphaInversion),
        nodes_{mesh.numVertices()},
        pairs_(activePairs(mesh, roles_)),
        targets_(toComplex(targets)),
        amap_(makePlanarProblem(mesh, z_, roles_, DeformMode::Amap, alphaInversion, targets_)),
        amapSolver_(amap_, solverOptions(options, options.maxIterations)) {
    const Index V = mesh.numVertices();
    // From the identity (Y = 1, w = rest) or from a start shape (w = start, Y fitted to it).
    x_ = Vector(amap_.layout.numVariables());
    std::vector<Complex> initial(V);
    const std::vector<Complex> startShape = toComplex(start);
    for (Index v = 0; v < V; ++v) {
      initial[v] = roles_.fixedPosition(v) ? targets_[v] : (start.empty() ? z_[v] : startShape[v]);
    }
    const std::vector<Complex> y = start.empty() ? std::vector<Complex>(V, 1.0)
                                                 : planarReciprocalsFromShape(mesh, z_, initial);
    for (Index v = 0; v < V; ++v) {
      const Complex yv = roles_.frozen[v] ? Complex(1.0) : y[v];
      x_[2 * nodes_.y(v)] = yv.real();
      x_[2 * nodes_.y(v) + 1] = yv.imag();
      x_[2 * nodes_.w(v)] = initial[v].real();
      x_[2 * nodes_.w(v) + 1] = initial[v].imag();
    }
    positions_ = x_;
  }

  void setTargets(const std::vector<Vector3>& targets) override {
    std::vector<Complex> moved = toComplex(targets);
    // Other targets start both stages afresh; the same ones continue where the last call stopped.
    stages_.setTargets(moved == targets_);
    targets_ = std::move(moved);
    for (Index v = 0; v < mesh_.numVertices(); ++v) {
      if (!roles_.fixedPosition(v)) continue;
      x_[2 * nodes_.w(v)] = targets_[v].real();
      x_[2 * nodes_.w(v) + 1] = targets_[v].imag();
    }
  }

  // Planar polygons preview with their own constraints: their updates are cheap (PreviewProblem).
  StagedSolve solve(const DeformOptions& options, int iterations, bool exact, bool chord,
                    bool releaseFirst, PreviewProblem, const ProgressCallback& progress) override {
    StagedSolve result;
    const bool exactStage = mode_ != DeformMode::Amap && exact;
    // A budget that ended in the exact stage: go on with it, the AMAP stage is done; one that
    // ended as the AMAP stage converged: start the exact stage.
    const bool resumeExact = stages_.resumesExact(exactStage);
    if (!resumeExact && !stages_.startsExact(exactStage)) {
      amapSolver_.options().maxIterations = iterations;
      // Without constraints (triangle meshes) chord steps reach the AMAP minimiser (to the step
      // tolerance) at about half the cost; the cross-ratio constraints of larger faces and a
      // falling alpha suit them only for the small moves of a drag.
      amapSolver_.options().chordSteps = chord || mesh_.isTriangleMesh();
      amapSolver_.options().chordKrylovIterations = chord ? kPreviewKrylovIterations : 0;
      amapSolver_.options().chordSubspaceSize = chord ? kPreviewSubspaceSize : 0;
      amapSolver_.options().trackingAlphaFloor = chord ? tracking_.floor(amapSolver_) : 0.0;
      result.first = amapSolver_.solve(x_, progress, stages_.continuing());
      stages_.firstStageEnded(result.first.converged);
      result.converged = result.first.converged;
      result.cancelled = result.first.cancelled;
      positions_ = x_;
    }
    // Without the exact stage (a preview) the result reports the AMAP stage.
    if (!exactStage) return result;
    if (result.cancelled) {
      result.converged = false;  // the exact stage is still to run
      return result;
    }
    // Stage 2: exact MC or IAP from the AMAP result, with e_ik = Y_i z_ik Y_k / (w_k - w_i).
    // Targets that move a closed loop of pins by more than round-off change which pinned edges
    // keep their condition: a new problem then.
    std::vector<Index> shaped = exactShapedEdges(pairs_, z_, roles_, mode_, targets_);
    if (!exact_ || shaped != shapedEdges_) {
      shapedEdges_ = std::move(shaped);
      exactProblem_ = makePlanarProblem(mesh_, z_, roles_, mode_, alphaInversion_, targets_);
      exact_ = std::make_unique<ConstrainedGaussNewton>(
          exactProblem_, exactSolverOptions(options, options.maxIterations,
                                            constrainedPolygons(mesh_, roles_) > 0));
    }
    if (resumeExact)
      return solveExact(stages_.exactIterate(), iterations, 0, true, progress, result);
    Vector xe(exactProblem_.layout.numVariables());
    xe.head(x_.size()) = x_;
    for (size_t p = 0; p < pairs_.size(); ++p) {
      const Index i = pairs_[p].i, k = pairs_[p].k;
      const Complex image =
          complexAt(x_, nodes_.y(i)) * (z_[k] - z_[i]) * complexAt(x_, nodes_.y(k));
      const Complex edge = complexAt(x_, nodes_.w(k)) - complexAt(x_, nodes_.w(i));
      const Complex e = std::abs(edge) > 0.0 ? image / edge : Complex(1.0, 0.0);
      xe[2 * nodes_.e(static_cast<Index>(p))] = e.real();
      xe[2 * nodes_.e(static_cast<Index>(p)) + 1] = e.imag();
    }
    result.converged = false;
    if (iterations - result.first.iterations <= 0) return result;
    // The exact stage starts: the AMAP stage is done until new targets restart it.
    if (releaseFirst) amapSolver_.releaseFactorization();
    return solveExact(xe, iterations - result.first.iterations, result.first.iterations, false,
                      progress, result);
  }

  // The exact stage from xe for `iterations`, numbered after `done` (see StageProgress).
  StagedSolve solveExact(const Vector& xe, int iterations, int done, bool resume,
                         const ProgressCallback& progress, StagedSolve result) {
    stages_.solveExact(*exact_, xe, iterations, done, resume, progress, result);
    const Vector& solved = stages_.exactIterate();
    if (mode_ == DeformMode::IntersectionAngle) {
      // A real but negative deviation turns an intersection angle into its supplement while
      // Im(e) = 0 still holds: such a solution keeps the constraints, not the angles.
      for (size_t p = 0; p < pairs_.size(); ++p) {
        if (!(solved[2 * nodes_.e(static_cast<Index>(p))] > 0.0)) result.converged = false;
      }
    }
    positions_ = solved.head(x_.size());
    return result;
  }

  std::vector<Vector3> positions() const override {
    std::vector<Vector3> p(mesh_.numVertices());
    for (Index v = 0; v < mesh_.numVertices(); ++v) {
      const Complex w = complexAt(positions_, nodes_.w(v));
      p[v] = Vector3(w.real(), w.imag(), 0.0);
    }
    return p;
  }

 private:
  static std::vector<Complex> toComplex(const std::vector<Vector3>& points) {
    std::vector<Complex> z(points.size());
    for (size_t v = 0; v < points.size(); ++v) z[v] = {points[v].x(), points[v].y()};
    return z;
  }

  const PolygonMesh& mesh_;
  std::vector<Complex> z_;
  VertexRoles roles_;
  DeformMode mode_;
  double alphaInversion_;
  EdNodes nodes_;
  std::vector<VertexPair> pairs_;
  std::vector<Complex> targets_;
  std::vector<Index> shapedEdges_;  // the exact problem's (exactShapedEdges)
  LeastSquaresProblem amap_;
  ConstrainedGaussNewton amapSolver_;
  PreviewTracking tracking_;
  LeastSquaresProblem exactProblem_;
  std::unique_ptr<ConstrainedGaussNewton> exact_;
  Vector x_;          // the AMAP iterate the next call starts from
  Vector positions_;  // the last result (AMAP or exact stage)
  StageProgress stages_;
};

}  // namespace

std::unique_ptr<SolveSession> makePlanarSession(const PolygonMesh& mesh, std::vector<Complex> z,
                                                VertexRoles roles, const DeformOptions& options,
                                                double alphaInversion,
                                                const std::vector<Vector3>& targets,
                                                const std::vector<Vector3>& start) {
  return std::make_unique<PlanarSession>(mesh, std::move(z), std::move(roles), options,
                                         alphaInversion, targets, start);
}

}  // namespace moebius::detail
