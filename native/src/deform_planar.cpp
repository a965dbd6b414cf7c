#include <cmath>

#include "deform_internal.h"
#include "moebius/algebra.h"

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

 private:
  std::vector<VertexPair> pairs_;
  const std::vector<Complex>& z_;
  EdNodes n_;
};

// Exact MC: |e|^2 - 1 = 0; exact IAP: Im(e) = 0.
class DeviationShapeConstraints final : public ResidualSet {
 public:
  DeviationShapeConstraints(Index count, DeformMode mode, EdNodes n)
      : count_(count), metric_(mode == DeformMode::MetricConformal), n_(n) {}
  Index numBlocks() const override { return count_; }
  int residualsPerBlock() const override { return 1; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = n_.e(b); }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Complex e = complexAt(x, n_.e(b));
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

 private:
  Index count_;
  bool metric_;
  EdNodes n_;
};

// One Möbius map per polygon: each run (i, j, k, l) of consecutive vertices keeps its rest
// cross-ratio, (w_j - w_i)(w_l - w_k) - CR0 (w_i - w_l)(w_k - w_j) = 0, scaled to be relative.
class CrossRatioConstraints final : public ResidualSet {
 public:
  struct Run {
    Index v[4];
    Complex restCrossRatio;
    double inverseScale;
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
    putResidual(residual, (a * bb - cr * c * d) * s);
    if (!jacobian) return;
    putComplex(jacobian, 8, 0, (-bb - cr * d) * s);
    putComplex(jacobian, 8, 2, (bb + cr * c) * s);
    putComplex(jacobian, 8, 4, (-a - cr * c) * s);
    putComplex(jacobian, 8, 6, (a + cr * d) * s);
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
    Complex target;
  };
  PlanarSoftPins(std::vector<Pull> pulls, EdNodes n) : pulls_(std::move(pulls)), n_(n) {}
  Index numBlocks() const override { return static_cast<Index>(pulls_.size()); }
  int residualsPerBlock() const override { return 2; }
  int nodesPerBlock() const override { return 1; }
  void blockNodes(Index b, Index* nodes) const override { nodes[0] = n_.w(pulls_[b].vertex); }
  void evaluate(Index b, const Vector& x, double* residual, double* jacobian) const override {
    const Pull& p = pulls_[b];
    putResidual(residual, p.root * (complexAt(x, n_.w(p.vertex)) - p.target));
    if (!jacobian) return;
    jacobian[0] = p.root;
    jacobian[1] = 0.0;
    jacobian[2] = 0.0;
    jacobian[3] = p.root;
  }

 private:
  std::vector<Pull> pulls_;
  EdNodes n_;
};

std::vector<CrossRatioConstraints::Run> polygonRuns(const PolygonMesh& mesh,
                                                    const std::vector<Complex>& z,
                                                    const VertexRoles& roles) {
  std::vector<CrossRatioConstraints::Run> runs;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    const Index degree = mesh.faceDegree(f);
    if (faceFrozen(mesh, f, roles)) continue;
    // A polygon has degree - 3 independent cross-ratios beyond its Möbius map.
    for (Index start = 0; start + 3 < degree; ++start) {
      CrossRatioConstraints::Run run;
      for (int c = 0; c < 4; ++c) run.v[c] = mesh.faceVertex(f, start + c);
      const Complex zi = z[run.v[0]], zj = z[run.v[1]], zk = z[run.v[2]], zl = z[run.v[3]];
      const Complex denominator = (zi - zl) * (zk - zj);
      run.restCrossRatio = (zj - zi) * (zl - zk) / denominator;
      run.inverseScale = 1.0 / std::abs(denominator);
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

LeastSquaresProblem makePlanarProblem(const PolygonMesh& mesh, const std::vector<Complex>& z,
                                      const VertexRoles& roles, DeformMode exactMode,
                                      double alphaInversion, const std::vector<Complex>& targets) {
  const Index V = mesh.numVertices();
  const EdNodes nodes{V};
  const std::vector<VertexPair> pairs = activePairs(mesh, roles);
  const bool deviations = exactMode != DeformMode::Amap;
  LeastSquaresProblem problem;
  problem.layout.addNodes(2 * V + (deviations ? static_cast<Index>(pairs.size()) : 0), 2);
  fixNodes(problem.layout, mesh, roles, nodes);
  problem.energies.push_back(std::make_unique<AmapResiduals>(pairs, z, nodes));
  std::vector<PlanarSoftPins::Pull> pulls;
  for (Index v = 0; v < static_cast<Index>(roles.softWeight.size()); ++v) {
    if (roles.softWeight[v] > 0.0 && !roles.fixedPosition(v)) {
      pulls.push_back({v, std::sqrt(roles.softWeight[v]), targets[v]});
    }
  }
  if (!pulls.empty()) {
    problem.energies.push_back(std::make_unique<PlanarSoftPins>(std::move(pulls), nodes));
  }
  // The exact stages refine the AMAP result with the AMAP energy alone: inversion control works
  // against the scale changes MC needs and makes the constrained problem stall.
  if (alphaInversion > 0.0 && !deviations) {
    problem.energies.push_back(std::make_unique<InversionResiduals>(pairs, alphaInversion, nodes));
  }
  if (deviations) {
    problem.constraints.push_back(std::make_unique<DeviationConstraints>(pairs, z, nodes));
    problem.constraints.push_back(std::make_unique<DeviationShapeConstraints>(
        static_cast<Index>(pairs.size()), exactMode, nodes));
  }
  std::vector<CrossRatioConstraints::Run> runs = polygonRuns(mesh, z, roles);
  if (!runs.empty()) {
    problem.constraints.push_back(std::make_unique<CrossRatioConstraints>(std::move(runs), nodes));
  }
  return problem;
}

PlanarSolve solvePlanar(const PolygonMesh& mesh, const std::vector<Complex>& z,
                        const std::vector<Complex>& targets, const VertexRoles& roles,
                        const DeformOptions& options, double alphaInversion,
                        const std::vector<Complex>& start) {
  const Index V = mesh.numVertices();
  const EdNodes nodes{V};
  const std::vector<VertexPair> pairs = activePairs(mesh, roles);
  PlanarSolve result;

  // Stage 1: AMAP from the identity (Y = 1, w = rest, pins at their targets) or from a start
  // shape (w = start, Y fitted to it).
  const LeastSquaresProblem amap =
      makePlanarProblem(mesh, z, roles, DeformMode::Amap, alphaInversion, targets);
  Vector x(amap.layout.numVariables());
  std::vector<Complex> initial(V);
  for (Index v = 0; v < V; ++v) {
    initial[v] = roles.fixedPosition(v) ? targets[v] : (start.empty() ? z[v] : start[v]);
  }
  const std::vector<Complex> y =
      start.empty() ? std::vector<Complex>(V, 1.0) : planarReciprocalsFromShape(mesh, z, initial);
  for (Index v = 0; v < V; ++v) {
    const Complex w = initial[v];
    const Complex yv = roles.frozen[v] ? Complex(1.0) : y[v];
    x[2 * nodes.y(v)] = yv.real();
    x[2 * nodes.y(v) + 1] = yv.imag();
    x[2 * nodes.w(v)] = w.real();
    x[2 * nodes.w(v) + 1] = w.imag();
  }
  {
    ConstrainedGaussNewton solver(amap, solverOptions(options, options.maxIterations));
    result.first = solver.solve(x, options.progress);
  }
  result.converged = result.first.converged;
  result.cancelled = result.first.cancelled;

  if (options.mode != DeformMode::Amap && !result.cancelled) {
    // Stage 2: exact MC or IAP from the AMAP result, with e_ik = Y_i z_ik Y_k / (w_k - w_i).
    const LeastSquaresProblem exact =
        makePlanarProblem(mesh, z, roles, options.mode, alphaInversion, targets);
    Vector xe(exact.layout.numVariables());
    xe.head(x.size()) = x;
    for (size_t p = 0; p < pairs.size(); ++p) {
      const Index i = pairs[p].i, k = pairs[p].k;
      const Complex image = complexAt(x, nodes.y(i)) * (z[k] - z[i]) * complexAt(x, nodes.y(k));
      const Complex edge = complexAt(x, nodes.w(k)) - complexAt(x, nodes.w(i));
      const Complex e = std::abs(edge) > 0.0 ? image / edge : Complex(1.0, 0.0);
      xe[2 * nodes.e(static_cast<Index>(p))] = e.real();
      xe[2 * nodes.e(static_cast<Index>(p)) + 1] = e.imag();
    }
    solveSecondStage(exact, xe, options, result);
    if (options.mode == DeformMode::IntersectionAngle) {
      // A real but negative deviation turns an intersection angle into its supplement while
      // Im(e) = 0 still holds: such a solution keeps the constraints, not the angles.
      for (size_t p = 0; p < pairs.size(); ++p) {
        if (!(xe[2 * nodes.e(static_cast<Index>(p))] > 0.0)) result.converged = false;
      }
    }
    x = xe.head(x.size());
  }

  result.positions.resize(V);
  for (Index v = 0; v < V; ++v) result.positions[v] = complexAt(x, nodes.w(v));
  return result;
}

}  // namespace moebius::detail
