#include "moebius/interpolate.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <functional>
#include <limits>
#include <map>
#include <mutex>
#include <numeric>

#include "interpolate_internal.h"
#include "moebius/algebra.h"
#include "plane_frame.h"

namespace moebius {
namespace detail {

EdgeIntegrator::EdgeIntegrator(const PolygonMesh& mesh) : mesh_(mesh) {
  const Index V = mesh.numVertices();
  std::vector<Eigen::Triplet<double>> entries;
  for (Index e = 0; e < mesh.numEdges(); ++e) {
    const VertexPair& p = mesh.extendedEdges()[e];
    entries.emplace_back(p.i, p.i, 1.0);
    entries.emplace_back(p.k, p.k, 1.0);
    entries.emplace_back(p.i, p.k, -1.0);
    entries.emplace_back(p.k, p.i, -1.0);
  }
  // One anchor per component, unreferenced vertices decoupled: the matrix is definite.
  std::vector<char> anchored(mesh.numComponents(), 0);
  for (Index v = 0; v < V; ++v) {
    const Index c = mesh.vertexComponent(v);
    if (c < 0) {
      entries.emplace_back(v, v, 1.0);
    } else if (!anchored[c]) {
      anchored[c] = 1;
      entries.emplace_back(v, v, 1.0);
    }
  }
  SparseMatrix laplacian(V, V);
  laplacian.setFromTriplets(entries.begin(), entries.end());
  laplacian_.compute(laplacian);
  if (laplacian_.info() != Eigen::Success) {
    throw InvalidMeshError("the edge graph of the mesh could not be factorised");
  }
}

Eigen::MatrixXd EdgeIntegrator::integrate(const Eigen::MatrixXd& edges) const {
  Eigen::MatrixXd divergence = Eigen::MatrixXd::Zero(mesh_.numVertices(), edges.cols());
  for (Index e = 0; e < mesh_.numEdges(); ++e) {
    const VertexPair& p = mesh_.extendedEdges()[e];
    divergence.row(p.k) += edges.row(e);
    divergence.row(p.i) -= edges.row(e);
  }
  return laplacian_.solve(divergence);
}

std::array<Index, 4> chooseAnchors(const PolygonMesh& mesh, Index component,
                                   const std::vector<Vector3>& from,
                                   const std::vector<Vector3>& to) {
  std::vector<Index> vertices;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (mesh.vertexComponent(v) == component) vertices.push_back(v);
  }
  // Scores are compared at 1e-9 of the (normalised, unit) size, ties going to the lower index, so
  // round-off (a scaled copy of the input, say) cannot pick other anchors.
  auto quantised = [](double value) { return static_cast<double>(std::llround(value * 1e9)); };
  auto moved = [&](Index v) { return quantised((to[v] - from[v]).norm()); };
  std::sort(vertices.begin(), vertices.end(), [&](Index a, Index b) {
    return moved(a) < moved(b) || (moved(a) == moved(b) && a < b);
  });
  // The less-moving half (at least four vertices when there are).
  const size_t count = std::min(vertices.size(), std::max<size_t>(4, (vertices.size() + 1) / 2));
  std::array<Index, 4> anchors{vertices[0], -1, -1, -1};
  auto best = [&](auto score) {
    Index chosen = -1;
    double top = -1.0;
    for (size_t n = 0; n < count; ++n) {
      const Index v = vertices[n];
      if (std::find(anchors.begin(), anchors.end(), v) != anchors.end()) continue;
      const double s = quantised(score(from[v]));
      if (s > top) {
        top = s;
        chosen = v;
      }
    }
    return chosen;
  };
  const Vector3 p0 = from[anchors[0]];
  anchors[1] = best([&](const Vector3& p) { return (p - p0).norm(); });
  if (anchors[1] < 0) return anchors;
  const Vector3 p1 = from[anchors[1]];
  anchors[2] = best([&](const Vector3& p) { return (p1 - p0).cross(p - p0).norm(); });
  if (anchors[2] < 0) return anchors;
  const Vector3 p2 = from[anchors[2]];
  // Farthest from the circle through the first three.
  const Vector3 a = p1 - p0, b = p2 - p0, n = a.cross(b);
  const Vector3 centre =
      p0 + (b.squaredNorm() * n.cross(a) + a.squaredNorm() * b.cross(n)) / (2.0 * n.squaredNorm());
  const double radius = (p0 - centre).norm();
  const Vector3 normal = n.normalized();
  anchors[3] = best([&](const Vector3& p) {
    const Vector3 d = p - centre;
    const double height = d.dot(normal);
    const double planar = (d - height * normal).norm() - radius;
    return std::sqrt(height * height + planar * planar);
  });
  return anchors;
}

std::vector<PeriodCycle> periodCycles(const PolygonMesh& mesh) {
  const Index V = mesh.numVertices(), F = mesh.numFaces(), E = mesh.numEdges();
  // Boundary loops, traced along boundary half-edges (head of one = tail of the next).
  std::multimap<Index, Index> outgoing;
  for (Index h = 0; h < mesh.numHalfedges(); ++h) {
    if (mesh.twin(h) < 0) outgoing.emplace(mesh.tail(h), h);
  }
  std::vector<std::vector<Index>> loops;
  std::vector<Index> loopOfEdge(E, -1);
  while (!outgoing.empty()) {
    std::vector<Index> loop;
    Index h = outgoing.begin()->second;
    outgoing.erase(outgoing.begin());
    const Index start = mesh.tail(h);
    while (true) {
      loop.push_back(h);
      loopOfEdge[mesh.halfedgeEdge(h)] = static_cast<Index>(loops.size());
      if (mesh.head(h) == start) break;
      const auto next = outgoing.find(mesh.head(h));
      if (next == outgoing.end()) break;  // cannot happen on a valid mesh
      h = next->second;
      outgoing.erase(next);
    }
    loops.push_back(std::move(loop));
  }
  // Primal spanning forest over the edges.
  std::vector<std::vector<std::pair<Index, Index>>> adjacent(V);  // (neighbour, edge)
  for (Index e = 0; e < E; ++e) {
    const VertexPair& p = mesh.extendedEdges()[e];
    adjacent[p.i].emplace_back(p.k, e);
    adjacent[p.k].emplace_back(p.i, e);
  }
  std::vector<Index> parentEdge(V, -1), parent(V, -1), depth(V, 0);
  std::vector<char> treeEdge(E, 0), visited(V, 0);
  for (Index root = 0; root < V; ++root) {
    if (visited[root] || !mesh.isReferenced(root)) continue;
    visited[root] = 1;
    std::deque<Index> queue{root};
    while (!queue.empty()) {
      const Index v = queue.front();
      queue.pop_front();
      for (const auto& [u, e] : adjacent[v]) {
        if (visited[u]) continue;
        visited[u] = 1;
        parent[u] = v;
        parentEdge[u] = e;
        depth[u] = depth[v] + 1;
        treeEdge[e] = 1;
        queue.push_back(u);
      }
    }
  }
  // Dual spanning forest (faces and one virtual face per boundary loop) over the other edges.
  std::vector<Index> root(F + static_cast<Index>(loops.size()));
  std::iota(root.begin(), root.end(), 0);
  std::function<Index(Index)> find = [&](Index a) {
    while (root[a] != a) a = root[a] = root[root[a]];
    return a;
  };
  std::vector<Index> generators;
  for (Index e = 0; e < E; ++e) {
    if (treeEdge[e]) continue;
    const Index h = mesh.edgeHalfedge(e);
    const Index a = mesh.halfedgeFace(h);
    const Index b = mesh.twin(h) >= 0 ? mesh.halfedgeFace(mesh.twin(h)) : F + loopOfEdge[e];
    const Index ra = find(a), rb = find(b);
    if (ra != rb) {
      root[ra] = rb;
    } else {
      generators.push_back(e);
    }
  }
  // The half-edge running from -> to along edge e, with its sign.
  auto directed = [&](Index e, Index from) -> std::pair<Index, double> {
    const Index h = mesh.edgeHalfedge(e);
    if (mesh.tail(h) == from) return {h, 1.0};
    if (mesh.twin(h) >= 0) return {mesh.twin(h), 1.0};
    return {h, -1.0};
  };
  std::vector<PeriodCycle> cycles;
  auto finish = [&](PeriodCycle& cycle) {
    std::vector<Index> faces;
    for (Index h : cycle.halfedges) faces.push_back(mesh.halfedgeFace(h));
    std::sort(faces.begin(), faces.end());
    faces.erase(std::unique(faces.begin(), faces.end()), faces.end());
    cycle.faces = std::move(faces);
    cycles.push_back(std::move(cycle));
  };
  for (Index e : generators) {
    PeriodCycle cycle;
    const VertexPair& p = mesh.extendedEdges()[e];
    // i -> k along e, then k back to i through the tree (up from k, down to i).
    const auto [h, sign] = directed(e, p.i);
    cycle.halfedges.push_back(h);
    cycle.signs.push_back(sign);
    Index a = p.k, b = p.i;
    std::vector<std::pair<Index, double>> down;
    while (a != b) {
      if (depth[a] >= depth[b]) {
        const auto step = directed(parentEdge[a], a);
        cycle.halfedges.push_back(step.first);
        cycle.signs.push_back(step.second);
        a = parent[a];
      } else {
        down.push_back(directed(parentEdge[b], parent[b]));
        b = parent[b];
      }
    }
    for (auto it = down.rbegin(); it != down.rend(); ++it) {
      cycle.halfedges.push_back(it->first);
      cycle.signs.push_back(it->second);
    }
    finish(cycle);
  }
  // All boundary loops of a component but one (the faces and that one close the rest).
  std::vector<char> skipped(mesh.numComponents(), 0);
  for (const std::vector<Index>& loop : loops) {
    const Index component = mesh.vertexComponent(mesh.tail(loop.front()));
    if (!skipped[component]) {
      skipped[component] = 1;
      continue;
    }
    PeriodCycle cycle;
    cycle.halfedges = loop;
    cycle.signs.assign(loop.size(), 1.0);
    finish(cycle);
  }
  return cycles;
}

std::vector<Index> gaugeFaces(const PolygonMesh& mesh) {
  std::vector<Index> faces(mesh.numComponents(), -1);
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    const Index c = mesh.vertexComponent(mesh.faceVertex(f, 0));
    if (faces[c] < 0) faces[c] = f;
  }
  return faces;
}

GaussNewtonOptions leastSquaresOptions(int maxIterations) {
  GaussNewtonOptions gn;
  gn.alpha0 = 1.0;
  gn.alphaDecay = 1.0;
  gn.alphaMin = 1.0;
  gn.maxIterations = maxIterations;
  gn.energyTolerance = 1e-14;
  gn.stepTolerance = 1e-12;
  return gn;
}

GaussNewtonOptions reconstructionOptions(const InterpolationOptions& options) {
  GaussNewtonOptions gn;
  gn.maxIterations = options.maxIterations;
  gn.constraintTolerance = options.tolerance;
  gn.alphaDecay = 0.1;
  return gn;
}

std::vector<std::vector<Index>> componentVertexLists(const PolygonMesh& mesh) {
  std::vector<std::vector<Index>> lists(mesh.numComponents());
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (mesh.vertexComponent(v) >= 0) lists[mesh.vertexComponent(v)].push_back(v);
  }
  return lists;
}

void checkBranch(const Flap& flap, double angle) {
  if (angle > kPi - kBranchMargin) {
    throw IncompatibleMeshesError(
        describeFlap(flap) +
        ": its Möbius error is within 0.1 rad of -1 (the corner reciprocals of the two faces "
        "disagree in sign), so Gamma^t has no continuous branch; the poses are too far apart "
        "or a face turns inside out");
  }
}

std::string describeFlap(const Flap& flap) {
  return "edge (" + std::to_string(flap.i) + ", " + std::to_string(flap.k) + ") between faces " +
         std::to_string(flap.f) + " and " + std::to_string(flap.g);
}

}  // namespace detail

namespace {

void validateOptions(const InterpolationOptions& options) {
  if (options.maxIterations < 1) {
    throw InvalidArgumentError("max iterations must be at least 1, got " +
                               std::to_string(options.maxIterations));
  }
  if (!(options.tolerance > 0.0) || !std::isfinite(options.tolerance)) {
    throw InvalidArgumentError("tolerance must be a positive number");
  }
}

}  // namespace

struct Interpolator::Impl {
  const PolygonMesh& mesh;
  Positions from, to;
  InterpolationOptions options;
  Dimension dimension = Dimension::Space;
  std::optional<detail::PlanarFrame> frame;
  Vector3 centre = Vector3::Zero();
  double scale = 1.0;
  std::unique_ptr<detail::InterpolationEngine> engine;
  double extractionSeconds = 0.0;
  std::mutex mutex;

  Impl(const PolygonMesh& m, const Positions& target, const InterpolationOptions& o)
      : mesh(m), from(m.positions()), to(target), options(o) {}
};

Interpolator::Interpolator(const PolygonMesh& mesh, const Positions& to,
                           const InterpolationOptions& options)
    : impl_(std::make_unique<Impl>(mesh, to, options)) {
  const auto start = std::chrono::steady_clock::now();
  validateOptions(options);
  const Index V = mesh.numVertices();
  if (to.rows() != V) {
    throw InvalidArgumentError("the two poses differ in size: the first has " + std::to_string(V) +
                               " vertices, the second " + std::to_string(to.rows()));
  }
  for (Index v = 0; v < V; ++v) {
    if (!to.row(v).allFinite()) {
      throw InvalidArgumentError("vertex " + std::to_string(v) +
                                 " of the second pose has a non-finite coordinate");
    }
  }
  if (options.metricConformal && !mesh.isTriangleMesh()) {
    Index face = 0;
    while (mesh.faceDegree(face) == 3) ++face;
    throw UnsupportedError(
        "exact MC interpolation needs a triangle mesh (face " + std::to_string(face) + " has " +
        std::to_string(mesh.faceDegree(face)) +
        " vertices): every larger face moves by one Möbius map, which over-determines the "
        "blended length cross-ratios; interpolate without MC or triangulate");
  }
  detail::checkCoordinateRange(mesh);
  if (const Index v = detail::firstOutOfRange(mesh, to); v >= 0) {
    throw InvalidArgumentError("vertex " + std::to_string(v) +
                               " of the second pose has a coordinate beyond 1e150; scale "
                               "both poses");
  }
  // Both poses share M0's normalisation, so the maps between them are unchanged.
  Index farthest = -1;
  impl_->frame = detail::fitPlane(mesh, &farthest);
  if (impl_->frame) {
    for (Index v = 0; v < V && impl_->frame; ++v) {
      if (!mesh.isReferenced(v)) continue;
      if (impl_->frame->distance(to.row(v).transpose()) >
          detail::kPlanarTolerance * impl_->frame->scale) {
        if (options.dimension == Dimension::Planar) {
          throw InvalidArgumentError("vertex " + std::to_string(v) +
                                     " of the second pose is off the plane of the first; a "
                                     "planar interpolation needs both poses in one plane");
        }
        impl_->frame.reset();
      }
    }
  } else if (options.dimension == Dimension::Planar) {
    throw InvalidArgumentError("the first pose is not planar (vertex " + std::to_string(farthest) +
                               " is off its best-fit plane); use dimension auto or 3");
  }
  const bool planar = impl_->frame.has_value() && options.dimension != Dimension::Space;
  impl_->dimension = planar ? Dimension::Planar : Dimension::Space;
  if (planar) {
    std::vector<Complex> z(V), w(V);
    for (Index v = 0; v < V; ++v) {
      z[v] = impl_->frame->toComplex(mesh.positions().row(v).transpose());
      w[v] = impl_->frame->toComplex(to.row(v).transpose());
    }
    impl_->engine = detail::makePlanarEngine(mesh, std::move(z), std::move(w), options);
  } else {
    impl_->scale = detail::invariantScale(mesh);
    impl_->centre = detail::referencedCentroid(mesh);
    std::vector<Vector3> q(V), w(V);
    for (Index v = 0; v < V; ++v) {
      q[v] = (mesh.positions().row(v).transpose() - impl_->centre) / impl_->scale;
      w[v] = (to.row(v).transpose() - impl_->centre) / impl_->scale;
    }
    impl_->engine = detail::makeSpaceEngine(mesh, std::move(q), std::move(w), options);
  }
  impl_->extractionSeconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

Interpolator::~Interpolator() = default;

InterpolationResult Interpolator::at(double t, const ProgressCallback& progress) {
  if (!std::isfinite(t)) throw InvalidArgumentError("t must be a finite number");
  std::lock_guard<std::mutex> lock(impl_->mutex);
  const auto start = std::chrono::steady_clock::now();
  const detail::PoseSolve pose = impl_->engine->solve(t, progress);
  const PolygonMesh& mesh = impl_->mesh;
  InterpolationResult result;
  result.t = t;
  result.positions.resize(mesh.numVertices(), 3);
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v)) {
      result.positions.row(v) = (1.0 - t) * impl_->from.row(v) + t * impl_->to.row(v);
    } else if (impl_->dimension == Dimension::Planar) {
      result.positions.row(v) =
          impl_->frame->toPoint({pose.positions(v, 0), pose.positions(v, 1)}).transpose();
    } else {
      result.positions.row(v) =
          (impl_->centre + impl_->scale * Vector3(pose.positions.row(v).transpose())).transpose();
    }
  }
  result.converged = pose.converged && !pose.cancelled && result.positions.allFinite();
  result.cancelled = pose.cancelled;
  result.iterations = pose.iterations;
  result.energy = pose.energy;
  result.maxConstraintError = pose.maxConstraintError;
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return result;
}

Dimension Interpolator::dimension() const { return impl_->dimension; }
Vector Interpolator::errorModulus() const { return impl_->engine->errorModulus(); }
Vector Interpolator::errorAngle() const { return impl_->engine->errorAngle(); }
double Interpolator::extractionSeconds() const { return impl_->extractionSeconds; }
int Interpolator::extractionIterations() const { return impl_->engine->extractionIterations(); }

std::string failureMessage(const InterpolationResult& result, double tolerance) {
  const std::string done =
      std::to_string(result.iterations) + (result.iterations == 1 ? " iteration" : " iterations");
  const std::string at = "at t = " + detail::formatNumber(result.t, 6);
  if (result.cancelled) return "the solve " + at + " was cancelled after " + done;
  if (result.converged) return {};
  return "the reconstruction " + at + " did not converge in " + done + " (max constraint error " +
         detail::formatNumber(result.maxConstraintError) + ", tolerance " +
         detail::formatNumber(tolerance, 6) + ")";
}

InterpolationResult interpolate(const PolygonMesh& from, const Positions& to, double t,
                                const InterpolationOptions& options) {
  Interpolator interpolator(from, to, options);
  return interpolator.at(t);
}

}  // namespace moebius
