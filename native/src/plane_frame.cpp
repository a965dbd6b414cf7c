#include "plane_frame.h"

#include <Eigen/Eigenvalues>
#include <sstream>
#include <string>

namespace moebius::detail {

std::string formatNumber(double value, int digits) {
  std::ostringstream out;
  out.precision(digits);
  out << value;
  return out.str();
}

Vector3 referencedCentroid(const PolygonMesh& mesh) {
  Vector3 centroid = Vector3::Zero();
  Index count = 0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v)) continue;
    centroid += mesh.positions().row(v).transpose();
    ++count;
  }
  return centroid / static_cast<double>(count);
}

// Twice the RMS distance of the referenced vertices to their centroid: a size that, unlike the
// bounding box, follows rotations, so results are invariant to any similarity of the input.
double invariantScale(const PolygonMesh& mesh) {
  const Vector3 centroid = referencedCentroid(mesh);
  // Squares of the offsets divided by the largest one: no overflow near 1e154, no underflow
  // near 1e-160.
  double largest = 0.0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v)) continue;
    largest = std::max(largest,
                       (mesh.positions().row(v).transpose() - centroid).lpNorm<Eigen::Infinity>());
  }
  if (largest == 0.0) return 0.0;
  double sum = 0.0;
  Index count = 0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (!mesh.isReferenced(v)) continue;
    sum += ((mesh.positions().row(v).transpose() - centroid) / largest).squaredNorm();
    ++count;
  }
  return 2.0 * largest * std::sqrt(sum / static_cast<double>(count));
}

Index firstOutOfRange(const PolygonMesh& mesh, const Positions& positions) {
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (mesh.isReferenced(v) && positions.row(v).lpNorm<Eigen::Infinity>() > kLargestCoordinate) {
      return v;
    }
  }
  return -1;
}

void checkCoordinateRange(const PolygonMesh& mesh, const std::vector<Pin>& pins) {
  const std::string advice = "; scale the input into the range (1e-150, 1e150)";
  if (const Index v = firstOutOfRange(mesh, mesh.positions()); v >= 0) {
    throw InvalidMeshError("vertex " + std::to_string(v) + " has a coordinate of magnitude " +
                           formatNumber(mesh.positions().row(v).lpNorm<Eigen::Infinity>()) +
                           advice);
  }
  const double size = invariantScale(mesh);
  if (size < kSmallestSize) {
    throw InvalidMeshError("the mesh is " + formatNumber(size) + " across" + advice);
  }
  // Relative to the size, squared lengths of the faces' vertex pairs must stay representable.
  for (const VertexPair& pair : mesh.extendedEdges()) {
    const double length = (mesh.positions().row(pair.k) - mesh.positions().row(pair.i)).norm();
    if (length < kSmallestSize * size) {
      throw InvalidMeshError("vertices " + std::to_string(pair.i) + " and " +
                             std::to_string(pair.k) + " of one face are " + formatNumber(length) +
                             " apart in a mesh " + formatNumber(size) +
                             " across; merge them or remesh that face");
    }
  }
  for (size_t p = 0; p < pins.size(); ++p) {
    const double largest = pins[p].target.lpNorm<Eigen::Infinity>();
    if (largest > kLargestCoordinate) {
      throw InvalidPinsError("pin " + std::to_string(p) + ": the target of vertex " +
                             std::to_string(pins[p].vertex) + " has a coordinate of magnitude " +
                             formatNumber(largest) + advice);
    }
  }
}

// The plane of the referenced vertices, or nothing with the farthest vertex when not planar.
std::optional<PlanarFrame> fitPlane(const PolygonMesh& mesh, Index* farthest) {
  const Positions& P = mesh.positions();
  PlanarFrame frame;
  frame.scale = invariantScale(mesh);
  const Vector3 centroid = referencedCentroid(mesh);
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

}  // namespace moebius::detail
