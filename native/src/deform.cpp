#include "moebius/deform.h"

#include <Eigen/Eigenvalues>
#include <chrono>
#include <cmath>
#include <map>
#include <optional>
#include <sstream>

#include "deform_planar.h"

namespace moebius {
namespace {

constexpr double kPlanarTolerance = 1e-9;  // relative to the bounding-box diagonal

std::string formatPoint(const Vector3& p) {
  std::ostringstream out;
  out.precision(9);
  out << "(" << p.x() << ", " << p.y() << ", " << p.z() << ")";
  return out.str();
}

// An orthonormal frame of the mesh plane; points map to complex numbers (p - origin) / scale.
struct PlanarFrame {
  Vector3 origin, u, v, normal;
  double scale = 1.0;
  int exactAxis = -1;  // a coordinate constant over the mesh keeps its exact value on output
  double axisValue = 0.0;

  Complex toComplex(const Vector3& p) const {
    const Vector3 d = (p - origin) / scale;
    return {d.dot(u), d.dot(v)};
  }
  Vector3 toPoint(Complex w) const {
    Vector3 p = origin + scale * (w.real() * u + w.imag() * v);
    if (exactAxis >= 0) p[exactAxis] = axisValue;
    return p;
  }
  double distance(const Vector3& p) const { return std::abs((p - origin).dot(normal)); }
};

// The plane of the referenced vertices, or nothing with the farthest vertex when not planar.
std::optional<PlanarFrame> fitPlane(const PolygonMesh& mesh, Index* farthest = nullptr) {
  const Positions& P = mesh.positions();
  PlanarFrame frame;
  frame.scale = mesh.boundingBoxDiagonal();
  Vector3 centroid = Vector3::Zero();
  Index count = 0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v)) continue;
    centroid += P.row(v).transpose();
    ++count;
  }
  centroid /= static_cast<double>(count);
  frame.origin = centroid;

  // A mesh in a coordinate plane (the usual case) uses that plane exactly.
  for (int axis = 2; axis >= 0; --axis) {
    bool constant = true;
    double value = 0.0;
    bool first = true;
    for (Index v = 0; v < mesh.numVertices() && constant; ++v) {
      if (!mesh.isReferenced(v)) continue;
      if (first) {
        value = P(v, axis);
        first = false;
      } else if (P(v, axis) != value) {
        constant = false;
      }
    }
    if (constant) {
      frame.exactAxis = axis;
      frame.axisValue = value;
      frame.normal = Vector3::Unit(axis);
      frame.u = Vector3::Unit((axis + 1) % 3);
      frame.v = Vector3::Unit((axis + 2) % 3);
      frame.origin[axis] = value;
      break;
    }
  }
  if (frame.exactAxis < 0) {
    Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
    for (Index v = 0; v < mesh.numVertices(); ++v) {
      if (!mesh.isReferenced(v)) continue;
      const Vector3 d = P.row(v).transpose() - centroid;
      covariance += d * d.transpose();
    }
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eigen(covariance);
    frame.normal = eigen.eigenvectors().col(0);
    frame.u = eigen.eigenvectors().col(2);
    frame.v = frame.normal.cross(frame.u);
  }
  double worst = 0.0;
  Index worstVertex = -1;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v)) continue;
    const double d = frame.distance(P.row(v).transpose());
    if (d > worst) {
      worst = d;
      worstVertex = v;
    }
  }
  if (farthest) *farthest = worstVertex;
  if (worst > kPlanarTolerance * frame.scale) return std::nullopt;

  // Faces run counter-clockwise in the complex plane, so Möbius maps keep their orientation.
  double signedArea = 0.0;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    const Index degree = mesh.faceDegree(f);
    for (Index c = 0; c < degree; ++c) {
      const Complex a = frame.toComplex(P.row(mesh.faceVertex(f, c)).transpose());
      const Complex b = frame.toComplex(P.row(mesh.faceVertex(f, (c + 1) % degree)).transpose());
      signedArea += a.real() * b.imag() - a.imag() * b.real();
    }
  }
  if (signedArea < 0.0) {
    frame.v = -frame.v;
    frame.normal = -frame.normal;
  }
  return frame;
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
    if (!mesh.isReferenced(pin.vertex)) {
      throw InvalidPinsError(name + ": vertex " + std::to_string(pin.vertex) +
                             " is not used by any face, so pinning it has no effect");
    }
    const auto seen = first.find(pin.vertex);
    if (seen != first.end()) {
      const Pin& earlier = pins[seen->second];
      if (earlier.target != pin.target) {
        throw InvalidPinsError(name + ": vertex " + std::to_string(pin.vertex) +
                               " is pinned twice with different targets (pin " +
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
  if (!frame || options.dimension == Dimension::Space) {
    throw UnsupportedError("3D not supported yet: the mesh or a pin target is not planar");
  }
  if (options.mode == DeformMode::IntersectionAngle && !frame) {
    throw InvalidArgumentError("intersection-angle mode is planar only");
  }

  const Index V = mesh.numVertices();
  std::vector<Complex> z(V), targets(V);
  std::vector<char> isPinned(V, 0);
  for (Index v = 0; v < V; ++v) z[v] = frame->toComplex(mesh.positions().row(v).transpose());
  for (const Pin& pin : pins) {
    targets[pin.vertex] = frame->toComplex(pin.target);
    isPinned[pin.vertex] = 1;
  }
  // A component with no pin keeps its place and one with a single pin translates: any
  // similarity about that pin has zero energy, so the solve would pick one arbitrarily.
  std::vector<Index> componentPins(mesh.numComponents(), 0);
  std::vector<Complex> componentShift(mesh.numComponents(), 0.0);
  for (const Pin& pin : pins) {
    const Index c = mesh.vertexComponent(pin.vertex);
    ++componentPins[c];
    componentShift[c] = targets[pin.vertex] - z[pin.vertex];
  }
  for (Index v = 0; v < V; ++v) {
    const Index c = mesh.vertexComponent(v);
    if (c < 0 || componentPins[c] > 1 || isPinned[v]) continue;
    targets[v] = z[v] + componentShift[c];
    isPinned[v] = 1;
  }
  const double alphaInversion = options.alphaInversion >= 0.0 ? options.alphaInversion : 0.1;
  detail::PlanarSolve solve = detail::solvePlanar(mesh, z, targets, isPinned, options,
                                                  alphaInversion);

  DeformResult result;
  result.dimension = Dimension::Planar;
  result.positions = mesh.positions();
  for (Index v = 0; v < V; ++v) {
    if (mesh.isReferenced(v)) result.positions.row(v) = frame->toPoint(solve.positions[v]);
  }
  // A pinned vertex sits on its target exactly, not up to the frame's round-off.
  for (const Pin& pin : pins) result.positions.row(pin.vertex) = pin.target.transpose();
  const SolveReport& last = options.mode == DeformMode::Amap ? solve.amap : solve.exact;
  result.converged = solve.converged;
  result.cancelled = solve.cancelled;
  result.iterations = solve.amap.iterations + solve.exact.iterations;
  result.energy = last.energy;
  result.maxConstraintError = last.maxConstraintError;
  result.history = solve.amap.history;
  for (IterationReport it : solve.exact.history) {
    it.iteration += solve.amap.iterations;
    result.history.push_back(it);
  }
  double pinError = 0.0;
  for (const Pin& pin : pins) {
    pinError = std::max(pinError, (result.positions.row(pin.vertex).transpose() - pin.target).norm());
  }
  result.maxPinError = pinError;
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return result;
}

}  // namespace moebius
