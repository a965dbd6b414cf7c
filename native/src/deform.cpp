#include "moebius/deform.h"

#include <Eigen/Eigenvalues>
#include <chrono>
#include <cmath>
#include <limits>
#include <map>
#include <optional>
#include <sstream>

#include "deform_internal.h"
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

DeformResult deform(const PolygonMesh& mesh, const std::vector<Pin>& rawPins,
                    const DeformOptions& options) {
  const auto start = std::chrono::steady_clock::now();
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
  const std::vector<Pin> pins = validatePins(mesh, rawPins);

  Index farthest = -1;
  std::optional<PlanarFrame> frame = fitPlane(mesh, &farthest);
  if (frame) {
    for (size_t p = 0; p < pins.size() && frame; ++p) {
      if (frame->distance(pins[p].target) > kPlanarTolerance * frame->scale) {
        if (options.dimension == Dimension::Planar) {
          throw InvalidPinsError("pin " + std::to_string(p) + ": the target of vertex " +
                                 std::to_string(pins[p].vertex) +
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

  const Index V = mesh.numVertices();
  detail::VertexRoles roles = vertexRoles(mesh, pins, options);
  // Normalised coordinates: centred on the bounding box, of unit size (invariantScale).
  const double scale = invariantScale(mesh);
  Vector3 lower = Vector3::Constant(std::numeric_limits<double>::infinity());
  Vector3 upper = -lower;
  for (Index v = 0; v < V; ++v) {
    if (!mesh.isReferenced(v)) continue;
    lower = lower.cwiseMin(mesh.positions().row(v).transpose());
    upper = upper.cwiseMax(mesh.positions().row(v).transpose());
  }
  const Vector3 centre = 0.5 * (lower + upper);
  std::vector<Vector3> rest(V), targets(V);
  for (Index v = 0; v < V; ++v) {
    rest[v] = mesh.isReferenced(v) ? Vector3((mesh.positions().row(v).transpose() - centre) / scale)
                                   : Vector3::Zero();
    targets[v] = rest[v];
  }
  for (const Pin& pin : pins) targets[pin.vertex] = (pin.target - centre) / scale;
  // A component with no pin keeps its place and one with a single pin translates: any
  // similarity about that pin has zero energy, so the solve would pick one arbitrarily.
  std::vector<Index> componentPins(mesh.numComponents(), 0);
  std::vector<Vector3> componentShift(mesh.numComponents(), Vector3::Zero());
  for (const Pin& pin : pins) {
    const Index c = mesh.vertexComponent(pin.vertex);
    ++componentPins[c];
    componentShift[c] = targets[pin.vertex] - rest[pin.vertex];
  }
  for (Index v = 0; v < V; ++v) {
    const Index c = mesh.vertexComponent(v);
    if (c < 0 || componentPins[c] > 1) continue;
    targets[v] = rest[v] + componentShift[c];
    roles.frozen[v] = 1;
  }

  // Soft pins pull with their weight times the vertex's share of the (normalised) area.
  const Vector areaShare = vertexAreaShares(mesh, rest);
  for (const Pin& pin : pins) {
    if (!pin.hard() && !roles.frozen[pin.vertex]) {
      roles.softWeight[pin.vertex] = pin.weight * areaShare[pin.vertex];
    }
  }
  std::vector<Vector3> startShape;
  if (options.start.rows() > 0) {
    if (options.start.rows() != V) {
      throw InvalidArgumentError("the start shape has " + std::to_string(options.start.rows()) +
                                 " vertices, the mesh " + std::to_string(V));
    }
    startShape.resize(V);
    for (Index v = 0; v < V; ++v) {
      if (!options.start.row(v).allFinite()) {
        throw InvalidArgumentError("vertex " + std::to_string(v) +
                                   " of the start shape has a non-finite coordinate");
      }
      startShape[v] = roles.frozen[v]
                          ? targets[v]
                          : Vector3((options.start.row(v).transpose() - centre) / scale);
    }
  }

  const double alphaInversion =
      options.alphaInversion >= 0.0 ? options.alphaInversion : (planar ? 0.1 : 0.5);
  DeformResult result;
  result.positions = mesh.positions();
  detail::StagedSolve stages;
  std::vector<Vector3> solved(V);
  if (planar) {
    std::vector<Complex> z(V), w(V), startPlanar;
    const PlanarFrame& f = *frame;
    auto toComplex = [&](const Vector3& normalised) {
      return f.toComplex(centre + scale * normalised);
    };
    for (Index v = 0; v < V; ++v) {
      z[v] = toComplex(rest[v]);
      w[v] = toComplex(targets[v]);
    }
    for (const Vector3& p : startShape) startPlanar.push_back(toComplex(p));
    detail::PlanarSolve solve =
        detail::solvePlanar(mesh, z, w, roles, options, alphaInversion, startPlanar);
    for (Index v = 0; v < V; ++v) {
      if (mesh.isReferenced(v)) result.positions.row(v) = f.toPoint(solve.positions[v]);
    }
    stages = solve;
    result.dimension = Dimension::Planar;
  } else {
    detail::SpaceSolve solve =
        detail::solveSpace(mesh, rest, targets, roles, options, alphaInversion, startShape);
    for (Index v = 0; v < V; ++v) {
      if (mesh.isReferenced(v))
        result.positions.row(v) = (centre + scale * solve.positions[v]).transpose();
    }
    stages = solve;
    result.dimension = Dimension::Space;
    result.system = solve.system;
  }
  // Frozen vertices sit exactly at rest (plus their component's shift), pins exactly on target,
  // not up to the round-off of the normalisation.
  for (Index v = 0; v < V; ++v) {
    if (mesh.isReferenced(v) && roles.frozen[v]) {
      const Index c = mesh.vertexComponent(v);
      const bool shifted = componentPins[c] == 1;
      result.positions.row(v) = mesh.positions().row(v);
      if (shifted) result.positions.row(v) += (scale * componentShift[c]).transpose();
    }
  }
  for (const Pin& pin : pins) {
    if (pin.hard()) result.positions.row(pin.vertex) = pin.target.transpose();
  }
  const SolveReport& last = stages.second.iterations > 0 ? stages.second : stages.first;
  // A vertex reciprocal at zero collapses its edges yet satisfies every constraint; such a
  // shape must not be reported as a solution.
  for (const VertexPair& p : mesh.extendedEdges()) {
    const double rest = (mesh.positions().row(p.k) - mesh.positions().row(p.i)).norm();
    const double now = (result.positions.row(p.k) - result.positions.row(p.i)).norm();
    if (!(now > kCollapsedEdge * rest)) {
      result.degenerate = true;
      break;
    }
  }
  result.converged = stages.converged && !result.degenerate;
  result.cancelled = stages.cancelled;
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
  for (const Pin& pin : pins) {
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

}  // namespace moebius
