#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <string>

#include "moebius/generate.h"
#include "moebius/mesh.h"

namespace moebius {
namespace {

Vector3 vertexOf(const GeneratedMesh& mesh, Index f, Index corner) {
  return mesh.positions.row(mesh.faces.vertex(f, corner)).transpose();
}

// Shoelace area of face f projected to the xy-plane (positive when counter-clockwise from +z).
double signedArea(const GeneratedMesh& mesh, Index f) {
  double twiceArea = 0.0;
  const Index degree = mesh.faces.degree(f);
  for (Index c = 0; c < degree; ++c) {
    const Vector3 a = vertexOf(mesh, f, c);
    const Vector3 b = vertexOf(mesh, f, (c + 1) % degree);
    twiceArea += a.x() * b.y() - a.y() * b.x();
  }
  return 0.5 * twiceArea;
}

void expectPlanarCounterClockwise(const GeneratedMesh& mesh) {
  EXPECT_TRUE((mesh.positions.col(2).array() == 0.0).all());
  double total = 0.0;
  for (Index f = 0; f < mesh.faces.size(); ++f) {
    const double area = signedArea(mesh, f);
    EXPECT_GT(area, 0.0) << "face " << f;
    total += area;
  }
  EXPECT_GT(total, 0.0);
}

double totalArea(const GeneratedMesh& mesh) {
  double total = 0.0;
  for (Index f = 0; f < mesh.faces.size(); ++f) total += signedArea(mesh, f);
  return total;
}

// Builds the validated mesh; any InvalidMeshError fails the test.
void expectValidMesh(const GeneratedMesh& generated) {
  EXPECT_NO_THROW(PolygonMesh(generated.positions, generated.faces));
}

// Positive when d lies strictly inside the circumcircle of the counter-clockwise triangle abc.
double inCircle(const Vector3& a, const Vector3& b, const Vector3& c, const Vector3& d) {
  const Vector2 ad = (a - d).head<2>(), bd = (b - d).head<2>(), cd = (c - d).head<2>();
  return ad.x() * (bd.y() * cd.squaredNorm() - cd.y() * bd.squaredNorm()) -
         ad.y() * (bd.x() * cd.squaredNorm() - cd.x() * bd.squaredNorm()) +
         ad.squaredNorm() * (bd.x() * cd.y() - cd.x() * bd.y());
}

TEST(GenerateTest, TriangleGridCountsAndOrientation) {
  const GeneratedMesh mesh = triangleGrid(4, 3, 2.0, 1.5);
  EXPECT_EQ(mesh.positions.rows(), 5 * 4);
  EXPECT_EQ(mesh.faces.size(), 2 * 4 * 3);
  EXPECT_EQ(mesh.positions.col(0).maxCoeff(), 2.0);
  EXPECT_EQ(mesh.positions.col(1).maxCoeff(), 1.5);
  expectPlanarCounterClockwise(mesh);
  EXPECT_NEAR(totalArea(mesh), 3.0, 1e-12);
  expectValidMesh(mesh);
}

TEST(GenerateTest, TriangleGridAlternatesDiagonals) {
  const PolygonMesh mesh = [] {
    const GeneratedMesh generated = triangleGrid(2, 1);
    return PolygonMesh(generated.positions, generated.faces);
  }();
  // Vertices 0 1 2 run along the bottom and 3 4 5 along the top; the cells split along (0, 4)
  // and (2, 4).
  bool hasDiagonal04 = false, hasDiagonal24 = false;
  for (const VertexPair& pair : mesh.extendedEdges()) {
    const auto [low, high] = std::minmax(pair.i, pair.k);
    hasDiagonal04 = hasDiagonal04 || (low == 0 && high == 4);
    hasDiagonal24 = hasDiagonal24 || (low == 2 && high == 4);
  }
  EXPECT_TRUE(hasDiagonal04);
  EXPECT_TRUE(hasDiagonal24);
}

TEST(GenerateTest, QuadGridCountsAndOrientation) {
  const GeneratedMesh mesh = quadGrid(5, 2);
  EXPECT_EQ(mesh.positions.rows(), 6 * 3);
  EXPECT_EQ(mesh.faces.size(), 10);
  for (Index f = 0; f < mesh.faces.size(); ++f) EXPECT_EQ(mesh.faces.degree(f), 4);
  expectPlanarCounterClockwise(mesh);
  EXPECT_NEAR(totalArea(mesh), 1.0, 1e-12);
  expectValidMesh(mesh);
}

TEST(GenerateTest, DiscCountsAndOrientation) {
  for (Index rings : {1, 2, 3, 7, 20}) {
    const GeneratedMesh mesh = disc(rings);
    EXPECT_EQ(mesh.positions.rows(), 1 + 3 * rings * (rings + 1));
    EXPECT_EQ(mesh.faces.size(), 6 * rings * rings);
    const Vector radii = mesh.positions.leftCols<2>().rowwise().norm();
    EXPECT_NEAR(radii.maxCoeff(), 1.0, 1e-15);
    expectPlanarCounterClockwise(mesh);
    expectValidMesh(mesh);
  }
}

TEST(GenerateTest, RandomDelaunayCoversUnitSquare) {
  const GeneratedMesh mesh = randomDelaunay(500, 42);
  EXPECT_EQ(mesh.positions.rows(), 504);
  // Euler's formula for a triangulated square with 4 hull vertices: F = 2 V - 6.
  EXPECT_EQ(mesh.faces.size(), 2 * 504 - 6);
  EXPECT_TRUE((mesh.positions.leftCols<2>().array() >= 0.0).all());
  EXPECT_TRUE((mesh.positions.leftCols<2>().array() <= 1.0).all());
  for (const auto& corner : {Vector2(0, 0), Vector2(1, 0), Vector2(1, 1), Vector2(0, 1)}) {
    bool found = false;
    for (Index v = 0; v < mesh.positions.rows(); ++v) {
      found = found || (mesh.positions.row(v).head<2>().transpose() - corner).norm() == 0.0;
    }
    EXPECT_TRUE(found) << "corner " << corner.transpose();
  }
  expectPlanarCounterClockwise(mesh);
  EXPECT_NEAR(totalArea(mesh), 1.0, 1e-12);
  expectValidMesh(mesh);
}

TEST(GenerateTest, RandomDelaunayHasEmptyCircumcircles) {
  const GeneratedMesh mesh = randomDelaunay(200, 3);
  for (Index f = 0; f < mesh.faces.size(); ++f) {
    const Vector3 a = vertexOf(mesh, f, 0), b = vertexOf(mesh, f, 1), c = vertexOf(mesh, f, 2);
    for (Index v = 0; v < mesh.positions.rows(); ++v) {
      if (v == mesh.faces.vertex(f, 0) || v == mesh.faces.vertex(f, 1) ||
          v == mesh.faces.vertex(f, 2)) {
        continue;
      }
      EXPECT_LE(inCircle(a, b, c, mesh.positions.row(v).transpose()), 1e-12)
          << "vertex " << v << " is inside the circumcircle of face " << f;
    }
  }
}

TEST(GenerateTest, RandomDelaunayIsDeterministicPerSeed) {
  const GeneratedMesh first = randomDelaunay(100, 11);
  const GeneratedMesh second = randomDelaunay(100, 11);
  const GeneratedMesh other = randomDelaunay(100, 12);
  EXPECT_EQ(first.positions, second.positions);
  EXPECT_EQ(first.faces.indices, second.faces.indices);
  EXPECT_NE(first.positions, other.positions);
}

TEST(GenerateTest, RandomDelaunayWithoutPointsIsTheSquare) {
  const GeneratedMesh mesh = randomDelaunay(0, 1);
  EXPECT_EQ(mesh.positions.rows(), 4);
  EXPECT_EQ(mesh.faces.size(), 2);
  expectPlanarCounterClockwise(mesh);
}

TEST(GenerateTest, RandomDelaunayLargeIsValid) {
  const GeneratedMesh mesh = randomDelaunay(20000, 5);
  EXPECT_EQ(mesh.faces.size(), 2 * (20000 + 4) - 6);
  expectPlanarCounterClockwise(mesh);
  expectValidMesh(mesh);
}

TEST(GenerateTest, UvSphereIsClosedUnitAndOutward) {
  const GeneratedMesh generated = uvSphere(6, 9);
  EXPECT_EQ(generated.positions.rows(), 2 + 5 * 9);
  EXPECT_EQ(generated.faces.size(), 2 * 9 * 5);
  for (Index v = 0; v < generated.positions.rows(); ++v) {
    EXPECT_NEAR(generated.positions.row(v).norm(), 1.0, 1e-15);
  }
  const PolygonMesh mesh(generated.positions, generated.faces);
  EXPECT_TRUE(mesh.isTriangleMesh());
  for (Index e = 0; e < mesh.numEdges(); ++e) EXPECT_FALSE(mesh.isBoundaryEdge(e));
  // Poles are single vertices with a fan of `slices` triangles each.
  Index northDegree = 0, southDegree = 0;
  for (Index h = 0; h < mesh.numHalfedges(); ++h) {
    northDegree += mesh.tail(h) == 0 ? 1 : 0;
    southDegree += mesh.tail(h) == mesh.numVertices() - 1 ? 1 : 0;
  }
  EXPECT_EQ(northDegree, 9);
  EXPECT_EQ(southDegree, 9);
  // Outward orientation makes the enclosed signed volume positive.
  double volume = 0.0;
  for (Index f = 0; f < generated.faces.size(); ++f) {
    volume +=
        vertexOf(generated, f, 0).dot(vertexOf(generated, f, 1).cross(vertexOf(generated, f, 2))) /
        6.0;
  }
  EXPECT_GT(volume, 0.0);
  EXPECT_LT(volume, 4.0 / 3.0 * 3.14159265358979323846);
}

TEST(GenerateTest, CircularQuadBandFacesAreConcyclic) {
  const GeneratedMesh mesh = circularQuadBand(7, 12);
  EXPECT_EQ(mesh.positions.rows(), 7 * 12);
  EXPECT_EQ(mesh.faces.size(), 6 * 12);
  for (Index f = 0; f < mesh.faces.size(); ++f) {
    ASSERT_EQ(mesh.faces.degree(f), 4);
    const Vector3 a = vertexOf(mesh, f, 0), b = vertexOf(mesh, f, 1);
    const Vector3 c = vertexOf(mesh, f, 2), d = vertexOf(mesh, f, 3);
    const Vector3 u = b - a, v = c - a, normal = u.cross(v);
    const Vector3 center =
        a + (u.squaredNorm() * v.cross(normal) + v.squaredNorm() * normal.cross(u)) /
                (2.0 * normal.squaredNorm());
    const double radius = (a - center).norm();
    EXPECT_NEAR((b - center).norm(), radius, 1e-12) << "face " << f;
    EXPECT_NEAR((c - center).norm(), radius, 1e-12) << "face " << f;
    EXPECT_NEAR((d - center).norm(), radius, 1e-12) << "face " << f;
    EXPECT_NEAR(normal.normalized().dot(d - a), 0.0, 1e-12) << "face " << f;
  }
}

TEST(GenerateTest, CircularQuadBandIsOpenAndNonPlanar) {
  const GeneratedMesh generated = circularQuadBand(5, 8);
  const PolygonMesh mesh(generated.positions, generated.faces);
  Index boundaryEdges = 0;
  for (Index e = 0; e < mesh.numEdges(); ++e) boundaryEdges += mesh.isBoundaryEdge(e) ? 1 : 0;
  EXPECT_EQ(boundaryEdges, 2 * 8);
  EXPECT_EQ(mesh.numComponents(), 1);
  // The best-fitting plane leaves a clear residual.
  const Eigen::RowVector3d centroid = generated.positions.colwise().mean();
  const Eigen::MatrixXd centred = generated.positions.rowwise() - centroid;
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(centred);
  EXPECT_GT(svd.singularValues()(2), 0.1 * svd.singularValues()(0));
}

TEST(GenerateTest, RejectsInvalidArguments) {
  EXPECT_THROW(triangleGrid(0, 3), InvalidArgumentError);
  EXPECT_THROW(triangleGrid(2, 2, -1.0, 1.0), InvalidArgumentError);
  EXPECT_THROW(quadGrid(3, -1), InvalidArgumentError);
  EXPECT_THROW(quadGrid(3, 3, 1.0, std::nan("")), InvalidArgumentError);
  EXPECT_THROW(disc(0), InvalidArgumentError);
  EXPECT_THROW(randomDelaunay(-5, 1), InvalidArgumentError);
  EXPECT_THROW(uvSphere(1, 8), InvalidArgumentError);
  EXPECT_THROW(uvSphere(4, 2), InvalidArgumentError);
  EXPECT_THROW(circularQuadBand(1, 8), InvalidArgumentError);
  EXPECT_THROW(circularQuadBand(4, 2), InvalidArgumentError);
  try {
    disc(0);
  } catch (const InvalidArgumentError& error) {
    EXPECT_NE(std::string(error.what()).find("rings"), std::string::npos) << error.what();
  }
}

TEST(GenerateTest, GeneratedMeshesValidate) {
  expectValidMesh(triangleGrid(1, 1));
  expectValidMesh(quadGrid(1, 1));
  expectValidMesh(disc(1));
  expectValidMesh(uvSphere(2, 3));
  expectValidMesh(uvSphere(30, 40));
  expectValidMesh(circularQuadBand(2, 3));
  expectValidMesh(circularQuadBand(40, 60));
}

}  // namespace
}  // namespace moebius
