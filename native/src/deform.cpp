#include "moebius/deform.h"

#include <Eigen/Eigenvalues>
#include <chrono>
#include <cmath>
#include <initializer_list>
#include <limits>
#include <map>
#include <optional>
#include <sstream>

#include "deform_internal.h"
#include "moebius/measures.h"
#include "plane_frame.h"

namespace moebius {
namespace {

using detail::fitPlane;
using detail::invariantScale;
using detail::kPlanarTolerance;
using detail::PlanarFrame;

constexpr double kCollapsedEdge = 1e-10;  // relative to the edge's rest length

std::string formatPoint(const Vector3& p) {
  std::ostringstream out;
  out.precision(9);
  out << "(" << p.x() << ", " << p.y() << ", " << p.z() << ")";
  return out.str();
}

// The candidate that `nameOf` spells as `name`, into `value`; false, `value` untouched, if none.
template <typename Enum>
bool parseName(const std::string& name, std::initializer_list<Enum> candidates,
               const char* (*nameOf)(Enum), Enum& value) {
  for (Enum candidate : candidates) {
    if (name == nameOf(candidate)) {
      value = candidate;
      return true;
    }
  }
  return false;
}

}  // namespace

const char* spaceSystemName(SpaceSystem system) {
  switch (system) {
    case SpaceSystem::CornerVariables:
      return "cv";
    case SpaceSystem::EdgeDeviation:
      return "ed";
    case SpaceSystem::Auto:
      break;
  }
  return "auto";
}

bool parseSpaceSystem(const std::string& name, SpaceSystem& system) {
  return parseName(name,
                   {SpaceSystem::Auto, SpaceSystem::CornerVariables, SpaceSystem::EdgeDeviation},
                   spaceSystemName, system);
}

const char* previewProblemName(PreviewProblem preview) {
  switch (preview) {
    case PreviewProblem::Full:
      return "full";
    case PreviewProblem::Relaxed:
      return "relaxed";
    case PreviewProblem::Auto:
      break;
  }
  return "auto";
}

bool parsePreviewProblem(const std::string& name, PreviewProblem& preview) {
  return parseName(name, {PreviewProblem::Auto, PreviewProblem::Full, PreviewProblem::Relaxed},
                   previewProblemName, preview);
}

std::string failureMessage(const DeformResult& result, double tolerance) {
  const std::string done =
      std::to_string(result.iterations) + (result.iterations == 1 ? " iteration" : " iterations");
  if (result.cancelled) return "the solve was cancelled after " + done;
  if (result.degenerate) {
    return "the result is degenerate after " + done + ": vertices " +
           std::to_string(result.collapsedVertices[0]) + " and " +
           std::to_string(result.collapsedVertices[1]) +
           " (an edge or a face diagonal) collapsed to one point; pins that put two vertices of "
           "a face at one point, or pull the mesh through itself, ask for a shape no Möbius map "
           "gives";
  }
  if (result.converged) return {};
  std::string message = "the solver did not converge in " + done + " (max constraint error " +
                        detail::formatNumber(result.maxConstraintError) + ", tolerance " +
                        detail::formatNumber(tolerance, 6) + ")";
  const std::string error = detail::formatNumber(result.worstError);
  // In space the other system's constraints are conditioned differently: suzanne's polygons
  // stall CV's exact MC at 5e-10 where ED's converges, beast's pull the other way round.
  const std::string otherSystem = result.system == SpaceSystem::CornerVariables ? "ed"
                                  : result.system == SpaceSystem::EdgeDeviation ? "cv"
                                                                                : "";
  const std::string advice =
      ": faces there too thin for the mode, or pins asking for a shape it cannot give; remesh "
      "them, move the pins" +
      (otherSystem.empty() ? std::string(" or use amap")
                           : ", use amap or try system " + otherSystem);
  if (result.worstEdge[0] >= 0) {
    message += "; worst at the edge of vertices " + std::to_string(result.worstEdge[0]) + " and " +
               std::to_string(result.worstEdge[1]) + " (error " + error + ")" + advice;
  } else if (result.worstFace >= 0) {
    message += "; worst at face " + std::to_string(result.worstFace) + " (cross-ratio change " +
               error + ")" + advice;
  }
  return message;
}

namespace {

// Where a solve that did not converge is furthest from its exact condition (DeformResult).
void locateWorstElement(const PolygonMesh& mesh, DeformMode mode, DeformResult& result) {
  const DeformationMeasures measures = measureDeformation(mesh, result.positions);
  const bool edges = mode != DeformMode::Amap && measures.metricConformal.size() > 0;
  if (edges) {
    const Vector& error =
        mode == DeformMode::MetricConformal ? measures.metricConformal : measures.intersectionAngle;
    Index worst = 0;
    result.worstError = error.maxCoeff(&worst);
    const Flap& flap = mesh.interiorFlaps()[worst];
    result.worstEdge[0] = flap.i;
    result.worstEdge[1] = flap.k;
  } else if (!mesh.isTriangleMesh()) {
    result.worstError = measures.polygonCrossRatio.maxCoeff(&result.worstFace);
  }
}

}  // namespace

std::vector<Pin> validatePins(const PolygonMesh& mesh, const std::vector<Pin>& pins) {
  std::map<Index, size_t> first;
  std::vector<Pin> unique;
  for (size_t p = 0; p < pins.size(); ++p) {
    const Pin& pin = pins[p];
    const std::string name = "pin " + std::to_string(p);
    if (pin.vertex < 0 || pin.vertex >= mesh.numVertices()) {
      throw InvalidPinsError(name + ": vertex " + std::to_string(pin.vertex) +
                             " is out of range (the mesh has " +
                             std::to_string(mesh.numVertices()) + " vertices)");
    }
    if (!pin.target.allFinite()) {
      throw InvalidPinsError(name + ": the target of vertex " + std::to_string(pin.vertex) +
                             " is not finite " + formatPoint(pin.target));
    }
    if (!(pin.weight > 0.0)) {
      throw InvalidPinsError(name + ": the weight of vertex " + std::to_string(pin.vertex) +
                             " is not positive (" + std::to_string(pin.weight) +
                             "); use a positive weight, or an infinite one for a hard pin");
    }
    if (!mesh.isReferenced(pin.vertex)) {
      throw InvalidPinsError(name + ": vertex " + std::to_string(pin.vertex) +
                             " is not used by any face, so pinning it has no effect");
    }
    const auto seen = first.find(pin.vertex);
    if (seen != first.end()) {
      const Pin& earlier = pins[seen->second];
      if (earlier.target != pin.target || earlier.weight != pin.weight) {
        throw InvalidPinsError(name + ": vertex " + std::to_string(pin.vertex) +
                               " is pinned twice with different targets or weights (pin " +
                               std::to_string(seen->second) + " " + formatPoint(earlier.target) +
                               " and " + formatPoint(pin.target) + ")");
      }
      continue;
    }
    first.emplace(pin.vertex, p);
    unique.push_back(pin);
  }
  return unique;
}

bool isPlanar(const PolygonMesh& mesh) { return fitPlane(mesh).has_value(); }

namespace {

// Which vertices move: the region (rings around the pins and/or listed vertices), minus
// components with fewer than two pins, which move rigidly instead.
detail::VertexRoles vertexRoles(const PolygonMesh& mesh, const std::vector<Pin>& pins,
                                const DeformOptions& options) {
  const Index V = mesh.numVertices();
  detail::VertexRoles roles;
  roles.pinned.assign(V, 0);
  roles.frozen.assign(V, 0);
  roles.softWeight.assign(V, 0.0);
  for (const Pin& pin : pins) roles.pinned[pin.vertex] = pin.hard();
  for (Index v = 0; v < V; ++v) roles.frozen[v] = !mesh.isReferenced(v);

  const bool restricted = options.regionRings >= 0 || !options.regionVertices.empty();
  if (restricted) {
    std::vector<char> inside(V, 0);
    for (size_t r = 0; r < options.regionVertices.size(); ++r) {
      const Index v = options.regionVertices[r];
      if (v < 0 || v >= V) {
        throw InvalidArgumentError("region vertex " + std::to_string(r) + " (" + std::to_string(v) +
                                   ") is out of range (the mesh has " + std::to_string(V) +
                                   " vertices)");
      }
      inside[v] = 1;
    }
    if (options.regionRings >= 0) {
      // Breadth-first over extended edges (a polygon's vertices are one ring apart).
      std::vector<std::vector<Index>> adjacent(V);
      for (const VertexPair& p : mesh.extendedEdges()) {
        adjacent[p.i].push_back(p.k);
        adjacent[p.k].push_back(p.i);
      }
      std::vector<Index> frontier;
      std::vector<char> seen(V, 0);
      for (const Pin& pin : pins) {
        if (!seen[pin.vertex]) frontier.push_back(pin.vertex);
        seen[pin.vertex] = 1;
      }
      for (int ring = 0; ring <= options.regionRings && !frontier.empty(); ++ring) {
        std::vector<Index> next;
        for (Index v : frontier) {
          inside[v] = 1;
          for (Index u : adjacent[v]) {
            if (!seen[u]) {
              seen[u] = 1;
              next.push_back(u);
            }
          }
        }
        frontier.swap(next);
      }
    }
    for (size_t p = 0; p < pins.size(); ++p) {
      const Pin& pin = pins[p];
      if (!inside[pin.vertex] &&
          (pin.target - mesh.positions().row(pin.vertex).transpose()).norm() > 0.0) {
        throw InvalidPinsError("pin " + std::to_string(p) + ": vertex " +
                               std::to_string(pin.vertex) +
                               " is outside the region but has to move; add it to the region");
      }
    }
    for (Index v = 0; v < V; ++v) {
      if (!inside[v]) roles.frozen[v] = 1;
    }
  }
  return roles;
}

// Per vertex a third of the area of its triangles (polygons as fans), over the total area.
Vector vertexAreaShares(const PolygonMesh& mesh, const std::vector<Vector3>& p) {
  Vector share = Vector::Zero(mesh.numVertices());
  double total = 0.0;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    const Index degree = mesh.faceDegree(f);
    const Vector3& a = p[mesh.faceVertex(f, 0)];
    double area = 0.0;
    for (Index c = 1; c + 1 < degree; ++c) {
      area += 0.5 * (p[mesh.faceVertex(f, c)] - a).cross(p[mesh.faceVertex(f, c + 1)] - a).norm();
    }
    for (Index c = 0; c < degree; ++c) share[mesh.faceVertex(f, c)] += area / degree;
    total += area;
  }
  return total > 0.0 ? Vector(share / total) : share;
}

}  // namespace

DeformResult project(const PolygonMesh& mesh, const Positions& shape, const std::vector<Pin>& pins,
                     double weight, const DeformOptions& options) {
  const Index V = mesh.numVertices();
  if (shape.rows() != V) {
    throw InvalidArgumentError("the shape has " + std::to_string(shape.rows()) +
                               " vertices, the rest mesh " + std::to_string(V));
  }
  for (Index v = 0; v < V; ++v) {
    if (!shape.row(v).allFinite()) {
      throw InvalidArgumentError("vertex " + std::to_string(v) +
                                 " of the shape has a non-finite coordinate");
    }
  }
  if (!(weight > 0.0) || !std::isfinite(weight)) {
    throw InvalidArgumentError("the projection weight must be a positive finite number, got " +
                               std::to_string(weight));
  }
  std::vector<Pin> all = validatePins(mesh, pins);
  std::vector<char> given(V, 0);
  for (const Pin& pin : all) given[pin.vertex] = 1;
  for (Index v = 0; v < V; ++v) {
    if (mesh.isReferenced(v) && !given[v]) all.push_back({v, shape.row(v).transpose(), weight});
  }
  DeformOptions projection = options;
  projection.start = shape;
  if (projection.alphaInversion < 0.0) projection.alphaInversion = 0.0;
  return deform(mesh, all, projection);
}

struct Deformer::Impl {
  const PolygonMesh& mesh;
  DeformOptions options;
  std::vector<Pin> pins;             // validated, duplicates merged
  std::vector<Index> pinOfInput;     // per pin given to the constructor, its index in `pins`
  std::optional<PlanarFrame> frame;  // set when solving in the plane
  Vector3 centre = Vector3::Zero();
  double scale = 1.0;
  std::vector<Vector3> rest;  // normalised
  detail::VertexRoles roles;
  std::vector<Index> componentPins;
  std::unique_ptr<detail::SolveSession> session;

  explicit Impl(const PolygonMesh& m) : mesh(m) {}

  Vector3 normalised(const Vector3& p) const { return (p - centre) / scale; }
  // Normalised space coordinates, or (Re z, Im z, 0) of the plane, as the session reads them.
  Vector3 sessionPoint(const Vector3& normalisedPoint) const {
    if (!frame) return normalisedPoint;
    const Complex z = frame->toComplex(centre + scale * normalisedPoint);
    return {z.real(), z.imag(), 0.0};
  }
  Vector3 outputPoint(const Vector3& sessionValue) const {
    if (!frame) return centre + scale * sessionValue;
    return frame->toPoint({sessionValue.x(), sessionValue.y()});
  }

  // A session at the start a cold solve with the current targets takes (the options' start
  // shape, else the rest with the pins moved), its problems and patterns built afresh.
  std::unique_ptr<detail::SolveSession> buildSession() const {
    const Index V = mesh.numVertices();
    std::vector<Vector3> shift;
    const std::vector<Vector3> targets = targetsFor(shift);
    std::vector<Vector3> startShape;
    if (options.start.rows() > 0) {
      startShape.resize(V);
      for (Index v = 0; v < V; ++v) {
        startShape[v] = sessionPoint(
            roles.frozen[v] ? targets[v] : normalised(options.start.row(v).transpose()));
      }
    }
    std::vector<Vector3> sessionTargets(V), sessionRest(V);
    for (Index v = 0; v < V; ++v) {
      sessionTargets[v] = sessionPoint(targets[v]);
      sessionRest[v] = sessionPoint(rest[v]);
    }
    const double alphaInversion =
        options.alphaInversion >= 0.0 ? options.alphaInversion : (frame ? 0.1 : 0.5);
    if (frame) {
      std::vector<Complex> z(V);
      for (Index v = 0; v < V; ++v) z[v] = {sessionRest[v].x(), sessionRest[v].y()};
      return detail::makePlanarSession(mesh, std::move(z), roles, options, alphaInversion,
                                       sessionTargets, startShape);
    }
    return detail::makeSpaceSession(mesh, rest, roles, options, alphaInversion, sessionTargets,
                                    startShape);
  }

  // Normalised targets of every vertex (rest, pin targets, shifts of one-pin components).
  std::vector<Vector3> targetsFor(std::vector<Vector3>& componentShift) const {
    std::vector<Vector3> targets = rest;
    for (const Pin& pin : pins) targets[pin.vertex] = normalised(pin.target);
    componentShift.assign(mesh.numComponents(), Vector3::Zero());
    for (const Pin& pin : pins) {
      componentShift[mesh.vertexComponent(pin.vertex)] = targets[pin.vertex] - rest[pin.vertex];
    }
    for (Index v = 0; v < mesh.numVertices(); ++v) {
      const Index c = mesh.vertexComponent(v);
      if (c >= 0 && componentPins[c] <= 1) targets[v] = rest[v] + componentShift[c];
    }
    return targets;
  }

  void checkPlanarTargets() const {
    if (!frame) return;
    for (size_t p = 0; p < pins.size(); ++p) {
      if (frame->distance(pins[p].target) > kPlanarTolerance * frame->scale) {
        throw InvalidPinsError("pin " + std::to_string(p) + ": the target of vertex " +
                               std::to_string(pins[p].vertex) +
                               " is off the mesh plane; a planar solve needs every target "
                               "in that plane");
      }
    }
  }
};

Deformer::Deformer(const PolygonMesh& mesh, const std::vector<Pin>& rawPins,
                   const DeformOptions& options)
    : impl_(std::make_unique<Impl>(mesh)) {
  Impl& d = *impl_;
  d.options = options;
  if (options.maxIterations < 1) {
    throw InvalidArgumentError("max iterations must be at least 1, got " +
                               std::to_string(options.maxIterations));
  }
  if (!(options.tolerance > 0.0) || !std::isfinite(options.tolerance)) {
    throw InvalidArgumentError("tolerance must be a positive number");
  }
  if (!std::isfinite(options.alphaInversion)) {
    throw InvalidArgumentError("alpha_inv must be a finite number");
  }
  d.pins = validatePins(mesh, rawPins);
  detail::checkCoordinateRange(mesh, d.pins);
  std::map<Index, Index> slot;
  for (size_t p = 0; p < d.pins.size(); ++p) slot[d.pins[p].vertex] = static_cast<Index>(p);
  for (const Pin& pin : rawPins) d.pinOfInput.push_back(slot[pin.vertex]);

  Index farthest = -1;
  std::optional<PlanarFrame> frame = fitPlane(mesh, &farthest);
  if (frame) {
    for (size_t p = 0; p < d.pins.size() && frame; ++p) {
      if (frame->distance(d.pins[p].target) > kPlanarTolerance * frame->scale) {
        if (options.dimension == Dimension::Planar) {
          throw InvalidPinsError("pin " + std::to_string(p) + ": the target of vertex " +
                                 std::to_string(d.pins[p].vertex) +
                                 " is off the mesh plane; a planar solve needs every target "
                                 "in that plane");
        }
        frame.reset();
      }
    }
  } else if (options.dimension == Dimension::Planar) {
    throw InvalidArgumentError("the mesh is not planar (vertex " + std::to_string(farthest) +
                               " is off its best-fit plane); use dimension auto or 3");
  }
  const bool planar = frame.has_value() && options.dimension != Dimension::Space;
  if (!planar && options.mode == DeformMode::IntersectionAngle) {
    throw InvalidArgumentError(
        "intersection-angle mode is planar only: in space it leaves at most one degree of freedom "
        "per edge beyond a single Möbius map (paper section 5.2); use amap or mc");
  }
  if (planar) d.frame = frame;

  const Index V = mesh.numVertices();
  d.roles = vertexRoles(mesh, d.pins, options);
  // Normalised coordinates: centred on the bounding box, of unit size (invariantScale).
  d.scale = invariantScale(mesh);
  Vector3 lower = Vector3::Constant(std::numeric_limits<double>::infinity());
  Vector3 upper = -lower;
  for (Index v = 0; v < V; ++v) {
    if (!mesh.isReferenced(v)) continue;
    lower = lower.cwiseMin(mesh.positions().row(v).transpose());
    upper = upper.cwiseMax(mesh.positions().row(v).transpose());
  }
  d.centre = 0.5 * (lower + upper);
  d.rest.resize(V);
  for (Index v = 0; v < V; ++v) {
    d.rest[v] =
        mesh.isReferenced(v) ? d.normalised(mesh.positions().row(v).transpose()) : Vector3::Zero();
  }
  // A component with no pin keeps its place and one with a single pin translates: any
  // similarity about that pin has zero energy, so the solve would pick one arbitrarily.
  d.componentPins.assign(mesh.numComponents(), 0);
  for (const Pin& pin : d.pins) ++d.componentPins[mesh.vertexComponent(pin.vertex)];
  for (Index v = 0; v < V; ++v) {
    const Index c = mesh.vertexComponent(v);
    if (c >= 0 && d.componentPins[c] <= 1) d.roles.frozen[v] = 1;
  }
  // Soft pins pull with their weight times the vertex's share of the (normalised) area.
  const Vector areaShare = vertexAreaShares(mesh, d.rest);
  for (const Pin& pin : d.pins) {
    if (!pin.hard() && !d.roles.frozen[pin.vertex]) {
      d.roles.softWeight[pin.vertex] = pin.weight * areaShare[pin.vertex];
    }
  }
  if (options.start.rows() > 0) {
    if (options.start.rows() != V) {
      throw InvalidArgumentError("the start shape has " + std::to_string(options.start.rows()) +
                                 " vertices, the mesh " + std::to_string(V));
    }
    for (Index v = 0; v < V; ++v) {
      if (!options.start.row(v).allFinite()) {
        throw InvalidArgumentError("vertex " + std::to_string(v) +
                                   " of the start shape has a non-finite coordinate");
      }
    }
  }
  d.session = d.buildSession();
}

Deformer::~Deformer() = default;

const std::vector<Pin>& Deformer::pins() const { return impl_->pins; }

bool Deformer::relaxesPreviews(PreviewProblem preview) const {
  return impl_->session->relaxesPreviews(preview);
}

DeformResult Deformer::solve(const std::vector<Vector3>& targets, const SolveBudget& budget) {
  Impl& d = *impl_;
  if (targets.size() != d.pinOfInput.size()) {
    throw InvalidPinsError("expected " + std::to_string(d.pinOfInput.size()) +
                           " targets (one per pin), got " + std::to_string(targets.size()));
  }
  std::vector<Pin> moved = d.pins;
  for (size_t p = 0; p < targets.size(); ++p) {
    if (!targets[p].allFinite()) {
      throw InvalidPinsError("pin " + std::to_string(p) + ": the target of vertex " +
                             std::to_string(moved[d.pinOfInput[p]].vertex) + " is not finite " +
                             formatPoint(targets[p]));
    }
    moved[d.pinOfInput[p]].target = targets[p];
  }
  std::swap(moved, d.pins);
  try {
    d.checkPlanarTargets();
  } catch (...) {
    std::swap(moved, d.pins);
    throw;
  }
  return solve(budget);
}

DeformResult Deformer::solve(const SolveBudget& budget) {
  Impl& d = *impl_;
  const auto start = std::chrono::steady_clock::now();
  const PolygonMesh& mesh = d.mesh;
  const Index V = mesh.numVertices();
  // Built before the old one goes, so a failure (out of memory) there leaves the deformer as it
  // was; the analysis and the factorisations come later, in the solve.
  if (budget.cold) d.session = d.buildSession();
  std::vector<Vector3> shift;
  const std::vector<Vector3> targets = d.targetsFor(shift);
  std::vector<Vector3> sessionTargets(V);
  for (Index v = 0; v < V; ++v) sessionTargets[v] = d.sessionPoint(targets[v]);
  d.session->setTargets(sessionTargets);

  const int iterations = budget.maxIterations > 0
                             ? std::min(budget.maxIterations, d.options.maxIterations)
                             : d.options.maxIterations;
  // A time budget stops at the end of the iteration that passes it, keeping that iterate (in an
  // end phase farther from the constraints than its start, that start: solver.h), or
  // before one that would pass it if it took as long as the last (a drag's update of two
  // iterations then stays within its frame when the first took most of it).
  bool outOfTime = false;
  ProgressCallback progress = d.options.progress;
  if (budget.maxSeconds > 0.0) {
    const auto deadline = start + std::chrono::duration<double>(budget.maxSeconds);
    auto lastEnd = std::chrono::steady_clock::now();
    progress = [user = d.options.progress, deadline, lastEnd,
                &outOfTime](const IterationReport& report) mutable {
      if (user && !user(report)) return false;
      const auto now = std::chrono::steady_clock::now();
      const auto lastDuration = now - lastEnd;
      lastEnd = now;
      if (now + lastDuration >= deadline) {
        outOfTime = true;
        return false;
      }
      return true;
    };
  }
  const detail::StagedSolve stages =
      d.session->solve(d.options, iterations, budget.exactStage, budget.chordSteps,
                       budget.releaseFirstStage, budget.preview, progress);
  const std::vector<Vector3> solved = d.session->positions();

  DeformResult result;
  result.positions = mesh.positions();
  for (Index v = 0; v < V; ++v) {
    if (mesh.isReferenced(v)) result.positions.row(v) = d.outputPoint(solved[v]).transpose();
  }
  result.dimension = d.frame ? Dimension::Planar : Dimension::Space;
  result.system = d.frame ? SpaceSystem::Auto : d.session->system();
  // Frozen vertices sit exactly at rest (plus their component's shift), pins exactly on target,
  // not up to the round-off of the normalisation.
  for (Index v = 0; v < V; ++v) {
    if (mesh.isReferenced(v) && d.roles.frozen[v]) {
      const Index c = mesh.vertexComponent(v);
      result.positions.row(v) = mesh.positions().row(v);
      if (d.componentPins[c] == 1) result.positions.row(v) += (d.scale * shift[c]).transpose();
    }
  }
  for (const Pin& pin : d.pins) {
    if (pin.hard()) result.positions.row(pin.vertex) = pin.target.transpose();
  }
  const SolveReport& last = stages.second.iterations > 0 ? stages.second : stages.first;
  // A vertex reciprocal at zero collapses its edges yet satisfies every constraint; such a
  // shape must not be reported as a solution.
  for (const VertexPair& p : mesh.extendedEdges()) {
    const double restLength = (mesh.positions().row(p.k) - mesh.positions().row(p.i)).norm();
    const double now = (result.positions.row(p.k) - result.positions.row(p.i)).norm();
    if (!(now > kCollapsedEdge * restLength)) {
      result.degenerate = true;
      result.collapsedVertices[0] = p.i;
      result.collapsedVertices[1] = p.k;
      break;
    }
  }
  result.converged = stages.converged && !result.degenerate;
  result.relaxedPreview = stages.relaxedPreview;
  result.cancelled = stages.cancelled && !outOfTime;
  // A stage that stalled or failed is a result, not a budget to continue.
  const bool stopped = stages.first.stalled || stages.second.stalled ||
                       stages.first.factorizationFailed || stages.second.factorizationFailed;
  result.budgetExhausted = !result.converged && (outOfTime || (!stages.cancelled && !stopped));
  // Only a final answer names the worst element (a stall is one, in a budgeted call too); a
  // budgeted drag update is not one. A call that ran out of time was cancelled.
  const bool wholeAllowance =
      budget.endsAllowance || (budget.maxSeconds <= 0.0 && iterations == d.options.maxIterations);
  // A relaxed preview is not the mode's problem: its shape has no worst element to name.
  const bool finalAnswer =
      !stages.cancelled && !stages.relaxedPreview && (wholeAllowance || stopped);
  if (!result.converged && !result.degenerate && finalAnswer) {
    locateWorstElement(mesh, d.options.mode, result);
  }
  result.iterations = stages.first.iterations + stages.second.iterations;
  result.energy = last.energy;
  result.maxConstraintError = last.maxConstraintError;
  result.history = stages.first.history;
  for (IterationReport it : stages.second.history) {
    it.iteration += stages.first.iterations;
    result.history.push_back(it);
  }
  double pinError = 0.0, softMax = 0.0, softSquares = 0.0;
  Index softCount = 0;
  for (const Pin& pin : d.pins) {
    const double distance = (result.positions.row(pin.vertex).transpose() - pin.target).norm();
    if (pin.hard()) {
      pinError = std::max(pinError, distance);
    } else {
      softMax = std::max(softMax, distance);
      softSquares += distance * distance;
      ++softCount;
    }
  }
  result.maxPinError = pinError;
  result.maxSoftPinError = softMax;
  result.rmsSoftPinError =
      softCount ? std::sqrt(softSquares / static_cast<double>(softCount)) : 0.0;
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return result;
}

DeformResult deform(const PolygonMesh& mesh, const std::vector<Pin>& pins,
                    const DeformOptions& options) {
  const auto start = std::chrono::steady_clock::now();
  Deformer deformer(mesh, pins, options);
  SolveBudget once;
  once.releaseFirstStage = true;
  DeformResult result = deformer.solve(once);
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return result;
}

}  // namespace moebius
