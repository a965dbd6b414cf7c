#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <cmath>
#include <deque>

#include "deform_internal.h"

namespace moebius::detail {

GaussNewtonOptions solverOptions(const DeformOptions& options, int maxIterations) {
  GaussNewtonOptions gn;
  gn.maxIterations = maxIterations;
  gn.constraintTolerance = options.tolerance;
  return gn;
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

bool faceFrozen(const PolygonMesh& mesh, Index f, const VertexRoles& roles) {
  for (Index c = 0; c < mesh.faceDegree(f); ++c) {
    if (!roles.frozen[mesh.faceVertex(f, c)]) return false;
  }
  return true;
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
