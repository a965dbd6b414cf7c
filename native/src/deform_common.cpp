#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <cmath>
#include <deque>
#include <numeric>

#include "deform_internal.h"

namespace moebius::detail {

GaussNewtonOptions solverOptions(const DeformOptions& options, int maxIterations) {
  GaussNewtonOptions gn;
  gn.maxIterations = maxIterations;
  gn.constraintTolerance = options.tolerance;
  return gn;
}

GaussNewtonOptions exactSolverOptions(const DeformOptions& options, int maxIterations,
                                      bool polygons) {
  GaussNewtonOptions gn = solverOptions(options, maxIterations);
  gn.kktEndPoint = options.endAtConstrainedMinimiser;
  if (!polygons) gn.kktStart = kEdgeKktStart;
  return gn;
}

double PreviewTracking::floor(const ConstrainedGaussNewton& solver) {
  const double seconds = solver.fastestFactorizationSeconds();
  if (!decided_ && seconds > 0.0) {
    floor_ = seconds <= kTrackingFactorizationSeconds ? kTrackingAlphaFloor : 0.0;
    decided_ = true;
  }
  return floor_;
}

ProgressCallback offsetProgress(const ProgressCallback& progress, int offset) {
  if (!progress) return {};
  return [progress, offset](const IterationReport& report) {
    IterationReport shifted = report;
    shifted.iteration += offset;
    return progress(shifted);
  };
}

SolveReport chained(const SolveReport& earlier, const SolveReport& later) {
  SolveReport report = later;
  report.iterations = earlier.iterations + later.iterations;
  report.setupSeconds = earlier.setupSeconds + later.setupSeconds;
  report.solveSeconds = earlier.solveSeconds + later.solveSeconds;
  report.cancelled = earlier.cancelled || later.cancelled;
  report.factorizationFailed = earlier.factorizationFailed || later.factorizationFailed;
  report.history = earlier.history;
  for (IterationReport it : later.history) {
    it.iteration += earlier.iterations;
    report.history.push_back(it);
  }
  return report;
}

void StageProgress::solveExact(ConstrainedGaussNewton& solver, Vector xe, int iterations, int done,
                               bool resume, const ProgressCallback& progress, StagedSolve& result) {
  solver.options().maxIterations = iterations;
  result.second = solver.solve(xe, offsetProgress(progress, done), resume);
  result.converged = result.second.converged;
  result.cancelled = result.second.cancelled;
  exact_ = result.second.converged ? Exact::Converged : Exact::Stopped;
  exactIterate_ = std::move(xe);
}

std::vector<VertexPair> activePairs(const PolygonMesh& mesh, const VertexRoles& roles) {
  std::vector<VertexPair> pairs;
  pairs.reserve(mesh.extendedEdges().size());
  for (const VertexPair& pair : mesh.extendedEdges()) {
    if (!roles.frozen[pair.i] || !roles.frozen[pair.k]) pairs.push_back(pair);
  }
  return pairs;
}

namespace {

// Union-find over the pinned vertices' unknowns t_v (log-moduli or angles) with t_v = sign_v
// t_parent + offset_v; a root may be determined (an odd loop fixed it).
class PinnedConditions {
 public:
  PinnedConditions(Index numVertices, double period)
      : parent_(numVertices),
        sign_(numVertices, 1),
        offset_(numVertices, 0.0),
        determined_(numVertices, 0),
        value_(numVertices, 0.0),
        period_(period) {
    for (Index v = 0; v < numVertices; ++v) parent_[v] = v;
  }
  // Adds t_i + t_k = s; returns whether it follows from the earlier conditions, and if so by how
  // much the data contradicts them.
  bool add(Index i, Index k, double s, double& contradiction) {
    const Index ri = find(i), rk = find(k);
    const int si = sign_[i], sk = sign_[k];
    const double rest = s - offset_[i] - offset_[k];
    if (ri != rk) {
      if (determined_[ri] && determined_[rk]) {
        contradiction = wrap(si * value_[ri] + sk * value_[rk] - rest);
        return true;
      }
      // t_rk = -sk si t_ri + sk rest.
      parent_[rk] = ri;
      sign_[rk] = -sk * si;
      offset_[rk] = sk * rest;
      if (determined_[rk] && !determined_[ri]) {
        determined_[ri] = 1;
        value_[ri] = wrap(sign_[rk] * (value_[rk] - offset_[rk]));
      }
      return false;
    }
    const int coefficient = si + sk;
    if (coefficient == 0) {
      contradiction = wrap(rest);
      return true;
    }
    if (determined_[ri]) {
      contradiction = wrap(coefficient * value_[ri] - rest);
      return true;
    }
    determined_[ri] = 1;
    value_[ri] = wrap(rest / coefficient);
    return false;
  }

 private:
  // The root of v, every node on the way re-expressed against it (iterative: a chain of pins
  // can be as long as the mesh).
  Index find(Index v) {
    path_.clear();
    Index root = v;
    while (parent_[root] != root) {
      path_.push_back(root);
      root = parent_[root];
    }
    for (auto node = path_.rbegin(); node != path_.rend(); ++node) {
      const Index p = parent_[*node];
      if (p == root) continue;
      offset_[*node] = wrap(sign_[*node] * offset_[p] + offset_[*node]);
      sign_[*node] *= sign_[p];
      parent_[*node] = root;
    }
    return root;
  }
  // Angles count modulo the period; the representative nearest zero.
  double wrap(double t) const { return period_ > 0.0 ? t - period_ * std::round(t / period_) : t; }

  std::vector<Index> parent_;
  std::vector<int> sign_;
  std::vector<double> offset_;
  std::vector<char> determined_;
  std::vector<double> value_;
  double period_;
  std::vector<Index> path_;
};

}  // namespace

std::vector<Index> keptPinnedConditions(const std::vector<VertexPair>& pairs,
                                        const VertexRoles& roles,
                                        const std::function<double(size_t)>& value, double period,
                                        double tolerance) {
  std::vector<Index> kept;
  if (!value) {
    kept.resize(pairs.size());
    std::iota(kept.begin(), kept.end(), Index{0});
    return kept;
  }
  PinnedConditions conditions(static_cast<Index>(roles.pinned.size()), period);
  for (size_t p = 0; p < pairs.size(); ++p) {
    const Index i = pairs[p].i, k = pairs[p].k;
    double contradiction = 0.0;
    // A frozen end's reciprocal is fixed too, at a value this count does not know: kept.
    const bool implied = roles.pinned[i] && roles.pinned[k] && !roles.frozen[i] &&
                         !roles.frozen[k] && conditions.add(i, k, value(p), contradiction) &&
                         std::abs(contradiction) <= tolerance;
    if (!implied) kept.push_back(static_cast<Index>(p));
  }
  return kept;
}

bool faceFrozen(const PolygonMesh& mesh, Index f, const VertexRoles& roles) {
  for (Index c = 0; c < mesh.faceDegree(f); ++c) {
    if (!roles.frozen[mesh.faceVertex(f, c)]) return false;
  }
  return true;
}

bool constrainedPolygon(const PolygonMesh& mesh, Index f, const VertexRoles& roles) {
  return mesh.faceDegree(f) >= 4 && !faceFrozen(mesh, f, roles);
}

Index constrainedPolygons(const PolygonMesh& mesh, const VertexRoles& roles) {
  Index count = 0;
  for (Index f = 0; f < mesh.numFaces(); ++f) count += constrainedPolygon(mesh, f, roles);
  return count;
}

}  // namespace moebius::detail

namespace moebius::detail {
namespace {

// Neighbours over the extended edges (a polygon's vertices all see each other).
std::vector<std::vector<Index>> extendedNeighbours(const PolygonMesh& mesh) {
  std::vector<std::vector<Index>> adjacent(mesh.numVertices());
  for (const VertexPair& p : mesh.extendedEdges()) {
    adjacent[p.i].push_back(p.k);
    adjacent[p.k].push_back(p.i);
  }
  return adjacent;
}

// Breadth-first from every unvisited vertex: negate a reciprocal that points away from the one
// it is reached from (reciprocals are defined up to sign; neighbours should agree).
template <typename Reciprocal, typename Agreement>
void alignSigns(const std::vector<std::vector<Index>>& adjacent, std::vector<Reciprocal>& y,
                Agreement agreement) {
  std::vector<char> seen(y.size(), 0);
  for (size_t seed = 0; seed < y.size(); ++seed) {
    if (seen[seed]) continue;
    seen[seed] = 1;
    std::deque<Index> queue{static_cast<Index>(seed)};
    while (!queue.empty()) {
      const Index v = queue.front();
      queue.pop_front();
      for (Index u : adjacent[v]) {
        if (seen[u]) continue;
        seen[u] = 1;
        if (agreement(y[u], y[v]) < 0.0) y[u] = -y[u];
        queue.push_back(u);
      }
    }
  }
}

}  // namespace

std::vector<Complex> planarReciprocalsFromShape(const PolygonMesh& mesh,
                                                const std::vector<Complex>& z,
                                                const std::vector<Complex>& w) {
  const auto adjacent = extendedNeighbours(mesh);
  std::vector<Complex> y(mesh.numVertices(), 1.0);
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    Complex fit = 0.0;
    double norm = 0.0;
    for (Index u : adjacent[v]) {
      fit += std::conj(z[u] - z[v]) * (w[u] - w[v]);
      norm += std::norm(z[u] - z[v]);
    }
    // Y_v^2 is the similarity factor taking the rest star to the shape's star.
    if (norm > 0.0 && std::abs(fit) > 0.0) y[v] = std::sqrt(fit / norm);
  }
  alignSigns(adjacent, y, [](Complex a, Complex b) { return (a * std::conj(b)).real(); });
  return y;
}

std::vector<Quaternion> spaceReciprocalsFromShape(const PolygonMesh& mesh,
                                                  const std::vector<Vector3>& q,
                                                  const std::vector<Vector3>& w) {
  const auto adjacent = extendedNeighbours(mesh);
  std::vector<Quaternion> y(mesh.numVertices(), Quaternion::identity());
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (adjacent[v].empty()) continue;
    Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
    double restNorm = 0.0;
    for (Index u : adjacent[v]) {
      covariance += (w[u] - w[v]) * (q[u] - q[v]).transpose();
      restNorm += (q[u] - q[v]).squaredNorm();
    }
    // Kabsch: the rotation R nearest to the star's map, then the best scale s along it.
    Eigen::JacobiSVD<Eigen::Matrix3d> svd(covariance, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Eigen::Matrix3d flip = Eigen::Matrix3d::Identity();
    if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0.0) flip(2, 2) = -1.0;
    const Eigen::Matrix3d rotation = svd.matrixU() * flip * svd.matrixV().transpose();
    const double scale = (rotation.transpose() * covariance).trace() / restNorm;
    if (!(scale > 0.0) || !std::isfinite(scale)) continue;
    const Eigen::Quaterniond r(rotation);
    // conj(Y) q Y = s R q for Y = sqrt(s) conj(r).
    y[v] = Quaternion(r.w(), -r.x(), -r.y(), -r.z()) * std::sqrt(scale);
  }
  alignSigns(adjacent, y,
             [](const Quaternion& a, const Quaternion& b) { return a.coeffs().dot(b.coeffs()); });
  return y;
}

}  // namespace moebius::detail
