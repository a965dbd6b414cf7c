// Discrete conformal measures of a deformation (paper sections 4 and 5.2).
//
// Cross-ratios are quaternionic throughout: a point (x, y, z) is the imaginary quaternion
// (0, x, y, z). For planar points the quaternionic cross-ratio has the modulus and real part of
// the complex one, and a Möbius map of space acts on it by conjugation, so its modulus, real part
// and |vec| part are the invariants used below.
#include "moebius/measures.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "moebius/algebra.h"

namespace moebius {
namespace {

constexpr double kInfinity = std::numeric_limits<double>::infinity();
/// Referenced vertices within this fraction of the bounding-box diagonal of one plane are planar.
constexpr double kPlanarTolerance = 1e-9;
/// Unit normals closer than this (sine of the angle) span the same plane orientation.
constexpr double kParallelTolerance = 1e-6;

Vector3 point(const Positions& positions, Index vertex) {
  return positions.row(vertex).transpose();
}

Quaternion quaternionPoint(const Positions& positions, Index vertex) {
  return Quaternion::imaginary(point(positions, vertex));
}

/// NaN (0 / 0 of a collapsed element) becomes +infinity so a degenerate element reads as worst.
double infinityIfNaN(double value) { return std::isnan(value) ? kInfinity : value; }

/// Length cross-ratio |cr[i,j,k,l]| from distances: cheaper and more accurate than the product.
double lengthCrossRatio(const Positions& positions, Index i, Index j, Index k, Index l) {
  const Vector3 pi = point(positions, i), pj = point(positions, j);
  const Vector3 pk = point(positions, k), pl = point(positions, l);
  return ((pi - pj).norm() * (pk - pl).norm()) / ((pj - pk).norm() * (pl - pi).norm());
}

Quaternion crossRatioOf(const Positions& positions, Index i, Index j, Index k, Index l) {
  return crossRatio(quaternionPoint(positions, i), quaternionPoint(positions, j),
                    quaternionPoint(positions, k), quaternionPoint(positions, l));
}

/// atan2 instead of acos keeps full accuracy near 0 and pi.
double phaseOf(const Quaternion& crossRatioValue) {
  return std::atan2(crossRatioValue.vec().norm(), crossRatioValue.r());
}

/// Circumcircle intersection angle phi with cos(phi) = -Re(cr) / |cr|.
double intersectionAngleOf(const Quaternion& crossRatioValue) {
  return std::atan2(crossRatioValue.vec().norm(), -crossRatioValue.r());
}

/// Edge vectors of a triangle in an orthonormal frame of its own plane: e1 = (length, 0) and
/// e2 = (along, height) with height >= 0.
struct TriangleFrame {
  double length = 0.0;
  double along = 0.0;
  double height = 0.0;
};

TriangleFrame triangleFrame(const Positions& positions, Index a, Index b, Index c) {
  const Vector3 e1 = point(positions, b) - point(positions, a);
  const Vector3 e2 = point(positions, c) - point(positions, a);
  TriangleFrame frame;
  frame.length = e1.norm();
  if (frame.length > 0.0) {
    frame.along = e2.dot(e1) / frame.length;
    frame.height = e1.cross(e2).norm() / frame.length;
  }
  return frame;
}

/// sigma_max / sigma_min of the affine map taking triangle abc at rest to abc deformed.
double triangleQuasiconformal(const Positions& rest, const Positions& deformed, Index a, Index b,
                              Index c) {
  const TriangleFrame from = triangleFrame(rest, a, b, c);
  const TriangleFrame to = triangleFrame(deformed, a, b, c);
  // J = D R^-1 is proportional to D adj(R); the ratio ignores the factor 1 / det(R), and with
  // both frames upper triangular D adj(R) = [m00 m01; 0 m11].
  const double m00 = to.length * from.height;
  const double m01 = to.along * from.length - to.length * from.along;
  const double m11 = to.height * from.length;
  const double determinant = m00 * m11;
  if (!(determinant > 0.0)) return kInfinity;
  // Closed form of the 2x2 singular values: sigma_max = q + r, sigma_min = |q - r|, and
  // sigma_max / sigma_min = sigma_max^2 / det avoids the cancellation in q - r.
  const double q = std::hypot(0.5 * (m00 + m11), 0.5 * m01);
  const double r = std::hypot(0.5 * (m00 - m11), 0.5 * m01);
  return infinityIfNaN((q + r) * (q + r) / determinant);
}

double faceQuasiconformal(const PolygonMesh& mesh, const Positions& deformed, Index face) {
  const Positions& rest = mesh.positions();
  const Index apex = mesh.faceVertex(face, 0);
  double worst = 1.0;
  for (Index corner = 1; corner + 1 < mesh.faceDegree(face); ++corner) {
    worst =
        std::max(worst, triangleQuasiconformal(rest, deformed, apex, mesh.faceVertex(face, corner),
                                               mesh.faceVertex(face, corner + 1)));
  }
  return worst;
}

double faceConcyclicityOf(const PolygonMesh& mesh, const Positions& positions, Index face) {
  double worst = 0.0;
  const Index v0 = mesh.faceVertex(face, 0), v1 = mesh.faceVertex(face, 1);
  const Index v2 = mesh.faceVertex(face, 2);
  for (Index corner = 3; corner < mesh.faceDegree(face); ++corner) {
    const Quaternion value = crossRatioOf(positions, v0, v1, v2, mesh.faceVertex(face, corner));
    worst = std::max(worst, infinityIfNaN(value.vec().norm() / value.norm()));
  }
  return worst;
}

double facePolygonCrossRatio(const PolygonMesh& mesh, const Positions& deformed, Index face) {
  const Positions& rest = mesh.positions();
  double worst = 0.0;
  const Index v0 = mesh.faceVertex(face, 0), v1 = mesh.faceVertex(face, 1);
  const Index v2 = mesh.faceVertex(face, 2);
  for (Index corner = 3; corner < mesh.faceDegree(face); ++corner) {
    const Index vm = mesh.faceVertex(face, corner);
    const double lengthChange = std::abs(
        lengthCrossRatio(deformed, v0, v1, v2, vm) / lengthCrossRatio(rest, v0, v1, v2, vm) - 1.0);
    const double phaseChange = std::abs(phaseOf(crossRatioOf(deformed, v0, v1, v2, vm)) -
                                        phaseOf(crossRatioOf(rest, v0, v1, v2, vm)));
    worst = std::max({worst, infinityIfNaN(lengthChange), infinityIfNaN(phaseChange)});
  }
  return worst;
}

/// Best-fit plane of the referenced vertices and whether they all lie on it.
struct FittedPlane {
  Vector3 normal = Vector3::UnitZ();
  bool planar = false;
};

FittedPlane fitPlane(const PolygonMesh& mesh, const Positions& positions) {
  Vector3 lower = Vector3::Constant(kInfinity), upper = Vector3::Constant(-kInfinity);
  Vector3 centroid = Vector3::Zero();
  Index count = 0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v)) continue;
    const Vector3 p = point(positions, v);
    lower = lower.cwiseMin(p);
    upper = upper.cwiseMax(p);
    centroid += p;
    ++count;
  }
  centroid /= static_cast<double>(count);
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v)) continue;
    const Vector3 offset = point(positions, v) - centroid;
    covariance += offset * offset.transpose();
  }
  // The eigenvector of the smallest eigenvalue (sorted first) is the best-fit normal.
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver(covariance);
  FittedPlane plane;
  plane.normal = solver.eigenvectors().col(0).normalized();
  const double tolerance = kPlanarTolerance * (upper - lower).norm();
  plane.planar = true;
  for (Index v = 0; v < mesh.numVertices() && plane.planar; ++v) {
    if (!mesh.isReferenced(v)) continue;
    plane.planar = std::abs((point(positions, v) - centroid).dot(plane.normal)) <= tolerance;
  }
  return plane;
}

/// Signed area of a face along `normal` (shoelace formula with cross products).
double signedArea(const PolygonMesh& mesh, const Positions& positions, Index face,
                  const Vector3& normal) {
  const Index degree = mesh.faceDegree(face);
  const Vector3 origin = point(positions, mesh.faceVertex(face, 0));
  Vector3 areaVector = Vector3::Zero();
  for (Index corner = 1; corner + 1 < degree; ++corner) {
    areaVector += (point(positions, mesh.faceVertex(face, corner)) - origin)
                      .cross(point(positions, mesh.faceVertex(face, corner + 1)) - origin);
  }
  return 0.5 * areaVector.dot(normal);
}

Index countFlippedFaces(const PolygonMesh& mesh, const Positions& deformed) {
  const FittedPlane restPlane = fitPlane(mesh, mesh.positions());
  const FittedPlane deformedPlane = fitPlane(mesh, deformed);
  if (!restPlane.planar || !deformedPlane.planar) return -1;
  // Faces keeping (or reversing) their sign along the deformed plane's fitted normal.
  Index kept = 0, reversed = 0;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    const double restArea = signedArea(mesh, mesh.positions(), f, restPlane.normal);
    const double deformedArea = signedArea(mesh, deformed, f, deformedPlane.normal);
    // Signs, not the product, so tiny areas cannot underflow to zero.
    const int restSign = (restArea > 0.0) - (restArea < 0.0);
    const int deformedSign = (deformedArea > 0.0) - (deformedArea < 0.0);
    if (restSign * deformedSign > 0) ++kept;
    if (restSign * deformedSign < 0) ++reversed;
  }
  const bool samePlaneOrientation =
      restPlane.normal.cross(deformedPlane.normal).norm() <= kParallelTolerance;
  if (samePlaneOrientation) {
    // One shared plane orientation, so a mirror image within the plane flips every face.
    return restPlane.normal.dot(deformedPlane.normal) > 0.0 ? reversed : kept;
  }
  // Planes in different orientations have no shared up side: take the deformed normal that
  // keeps the majority of the faces.
  return std::min(kept, reversed);
}

void checkRowCount(const PolygonMesh& mesh, const Positions& positions, const char* what) {
  if (positions.rows() != mesh.numVertices()) {
    throw InvalidArgumentError(std::string(what) + " has " + std::to_string(positions.rows()) +
                               " rows but the mesh has " + std::to_string(mesh.numVertices()) +
                               " vertices");
  }
}

}  // namespace

DeformationMeasures measureDeformation(const PolygonMesh& mesh, const Positions& deformed) {
  checkRowCount(mesh, deformed, "deformed positions");
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (mesh.isReferenced(v) && !deformed.row(v).allFinite()) {
      throw InvalidArgumentError("deformed position of vertex " + std::to_string(v) +
                                 " is not finite");
    }
  }
  const Positions& rest = mesh.positions();
  DeformationMeasures measures;

  const Index numFaces = mesh.numFaces();
  measures.quasiconformal.resize(numFaces);
  measures.concyclicity.resize(numFaces);
  measures.polygonCrossRatio.resize(numFaces);
  for (Index f = 0; f < numFaces; ++f) {
    measures.quasiconformal[f] = faceQuasiconformal(mesh, deformed, f);
    measures.concyclicity[f] = faceConcyclicityOf(mesh, deformed, f);
    measures.polygonCrossRatio[f] = facePolygonCrossRatio(mesh, deformed, f);
  }

  const std::vector<Flap>& flaps = mesh.interiorFlaps();
  const Index numFlaps = static_cast<Index>(flaps.size());
  measures.metricConformal.resize(numFlaps);
  measures.intersectionAngle.resize(numFlaps);
  for (Index e = 0; e < numFlaps; ++e) {
    const Flap& flap = flaps[e];
    const double lcrRest = lengthCrossRatio(rest, flap.i, flap.j, flap.k, flap.l);
    const double lcrDeformed = lengthCrossRatio(deformed, flap.i, flap.j, flap.k, flap.l);
    measures.metricConformal[e] = infinityIfNaN(std::abs(lcrDeformed / lcrRest - 1.0));
    const double angleRest =
        intersectionAngleOf(crossRatioOf(rest, flap.i, flap.j, flap.k, flap.l));
    const double angleDeformed =
        intersectionAngleOf(crossRatioOf(deformed, flap.i, flap.j, flap.k, flap.l));
    measures.intersectionAngle[e] = infinityIfNaN(std::abs(angleDeformed - angleRest));
  }

  measures.flippedFaces = countFlippedFaces(mesh, deformed);
  return measures;
}

double maxPinError(const Positions& positions, const std::vector<Pin>& pins) {
  double largest = 0.0;
  for (std::size_t p = 0; p < pins.size(); ++p) {
    const Pin& pin = pins[p];
    if (pin.vertex < 0 || pin.vertex >= positions.rows()) {
      throw InvalidArgumentError("pin " + std::to_string(p) + " names vertex " +
                                 std::to_string(pin.vertex) + " outside [0, " +
                                 std::to_string(positions.rows()) + ")");
    }
    const double distance = (point(positions, pin.vertex) - pin.target).norm();
    // A non-finite position or target must show in the result, not vanish in std::max.
    if (std::isnan(distance)) return distance;
    largest = std::max(largest, distance);
  }
  return largest;
}

Vector faceConcyclicity(const PolygonMesh& mesh, const Positions& positions) {
  checkRowCount(mesh, positions, "positions");
  Vector concyclicity(mesh.numFaces());
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    concyclicity[f] = faceConcyclicityOf(mesh, positions, f);
  }
  return concyclicity;
}

}  // namespace moebius
