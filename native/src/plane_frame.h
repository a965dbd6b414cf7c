// The plane of a planar mesh and the similarity-invariant size used to normalise inputs.
#pragma once

#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include "moebius/mesh.h"
#include "moebius/types.h"

namespace moebius::detail {

constexpr double kPlanarTolerance = 1e-9;  // relative to the mesh size

/// `value` with `digits` significant digits, as printf's %.<digits>g, for error messages.
std::string formatNumber(double value, int digits = 3);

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

Vector3 referencedCentroid(const PolygonMesh& mesh);

/// Twice the RMS distance of the referenced vertices to their centroid.
double invariantScale(const PolygonMesh& mesh);

/// Coordinates the solvers handle without overflow or underflow in squared quantities.
constexpr double kLargestCoordinate = 1e150;
constexpr double kSmallestSize = 1e-150;

/// The first referenced vertex of `mesh` whose row of `positions` (#V by 3) has a coordinate
/// beyond kLargestCoordinate, or -1.
Index firstOutOfRange(const PolygonMesh& mesh, const Positions& positions);

/// Throws InvalidMeshError when a referenced coordinate exceeds kLargestCoordinate, the mesh
/// is smaller than kSmallestSize or two vertices of a face are closer than kSmallestSize times
/// its size, and InvalidPinsError for a pin target beyond kLargestCoordinate.
void checkCoordinateRange(const PolygonMesh& mesh, const std::vector<Pin>& pins = {});

/// The plane of the referenced vertices (faces counter-clockwise in it), or nothing with the
/// farthest vertex from the best-fit plane when the mesh is not planar.
std::optional<PlanarFrame> fitPlane(const PolygonMesh& mesh, Index* farthest = nullptr);

}  // namespace moebius::detail
