// Tests of the discrete conformal measures against exact oracles: similarities and Möbius maps
// keep what they must keep, stretches and flips show up where they must.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <complex>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "moebius/algebra.h"
#include "moebius/generate.h"
#include "moebius/measures.h"
#include "moebius/mesh.h"

namespace moebius {
namespace {

using PointMap = std::function<Vector3(const Vector3&)>;

PolygonMesh makeMesh(const GeneratedMesh& generated) {
  return PolygonMesh(generated.positions, generated.faces);
}

Positions mapPositions(const Positions& positions, const PointMap& map) {
  Positions mapped(positions.rows(), 3);
  for (Index v = 0; v < positions.rows(); ++v) {
    mapped.row(v) = map(positions.row(v).transpose()).transpose();
  }
  return mapped;
}

Eigen::Matrix3d randomRotation(unsigned seed) {
  std::mt19937 generator(seed);
  std::normal_distribution<double> normal;
  const double w = normal(generator), x = normal(generator), y = normal(generator);
  const double z = normal(generator);
  return Eigen::Quaterniond(w, x, y, z).normalized().toRotationMatrix();
}

/// x -> scale * rotation * x + translation.
PointMap similarity(const Eigen::Matrix3d& rotation, double scale, const Vector3& translation) {
  return [rotation, scale, translation](const Vector3& p) -> Vector3 {
    return scale * (rotation * p) + translation;
  };
}

PointMap planarMoebius(Complex a, Complex b, Complex c, Complex d) {
  return [a, b, c, d](const Vector3& p) -> Vector3 {
    const Complex z(p.x(), p.y());
    const Complex w = (a * z + b) / (c * z + d);
    return {w.real(), w.imag(), p.z()};
  };
}

/// Inversion in the sphere of `center` and `radius`: an orientation-reversing Möbius map.
PointMap sphereInversion(const Vector3& center, double radius) {
  return [center, radius](const Vector3& p) -> Vector3 {
    const Vector3 offset = p - center;
    return center + radius * radius * offset / offset.squaredNorm();
  };
}

/// A smooth map that is neither conformal nor a similarity, to give every measure a value.
Vector3 smoothWarp(const Vector3& p) {
  return {p.x() + 0.1 * std::sin(3.0 * p.y()) + 0.05 * p.z(), p.y() + 0.2 * p.x() * p.x(),
          p.z() + 0.1 * p.x() * p.y()};
}

double maxAbs(const Vector& values) {
  return values.size() == 0 ? 0.0 : values.cwiseAbs().maxCoeff();
}

Index vertexInExactlyOneFace(const PolygonMesh& mesh, Index* faceOut) {
  std::vector<Index> faceCount(mesh.numVertices(), 0), lastFace(mesh.numVertices(), -1);
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    for (Index c = 0; c < mesh.faceDegree(f); ++c) {
      ++faceCount[mesh.faceVertex(f, c)];
      lastFace[mesh.faceVertex(f, c)] = f;
    }
  }
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (faceCount[v] == 1) {
      *faceOut = lastFace[v];
      return v;
    }
  }
  return -1;
}

/// Reflects a triangle corner that no other face uses across the line of the other two corners,
/// which flips exactly that triangle (triangleGrid with odd nx has such corners).
Positions flipLonelyCorner(const PolygonMesh& mesh) {
  Index face = -1;
  const Index vertex = vertexInExactlyOneFace(mesh, &face);
  EXPECT_GE(vertex, 0) << "the mesh has no corner used by a single face";
  if (vertex < 0) return mesh.positions();
  std::vector<Index> others;
  for (Index c = 0; c < mesh.faceDegree(face); ++c) {
    if (mesh.faceVertex(face, c) != vertex) others.push_back(mesh.faceVertex(face, c));
  }
  Positions positions = mesh.positions();
  const Vector3 a = positions.row(others[0]).transpose();
  const Vector3 direction = (positions.row(others[1]).transpose() - a).normalized();
  const Vector3 offset = positions.row(vertex).transpose() - a;
  const Vector3 foot = a + offset.dot(direction) * direction;
  positions.row(vertex) = (2.0 * foot - positions.row(vertex).transpose()).transpose();
  return positions;
}

void expectConformal(const DeformationMeasures& measures, double tolerance) {
  for (Index f = 0; f < measures.quasiconformal.size(); ++f) {
    EXPECT_NEAR(measures.quasiconformal[f], 1.0, tolerance) << "face " << f;
  }
  EXPECT_LT(maxAbs(measures.metricConformal), tolerance);
  EXPECT_LT(maxAbs(measures.intersectionAngle), tolerance);
  EXPECT_LT(maxAbs(measures.polygonCrossRatio), tolerance);
}

void expectVectorsMatch(const Vector& expected, const Vector& actual, const std::string& name) {
  ASSERT_EQ(expected.size(), actual.size()) << name;
  for (Index n = 0; n < expected.size(); ++n) {
    // Relative to the value, with a floor of 1 so values at round-off level compare absolutely.
    EXPECT_NEAR(expected[n], actual[n], 1e-9 * std::max(1.0, std::abs(expected[n])))
        << name << " " << n;
  }
}

TEST(MeasuresTest, SizesFollowFacesAndInteriorFlaps) {
  const PolygonMesh mesh = makeMesh(triangleGrid(3, 2));
  const DeformationMeasures measures = measureDeformation(mesh, mesh.positions());
  EXPECT_EQ(measures.quasiconformal.size(), mesh.numFaces());
  EXPECT_EQ(measures.concyclicity.size(), mesh.numFaces());
  EXPECT_EQ(measures.polygonCrossRatio.size(), mesh.numFaces());
  const Index numFlaps = static_cast<Index>(mesh.interiorFlaps().size());
  EXPECT_GT(numFlaps, 0);
  EXPECT_EQ(measures.metricConformal.size(), numFlaps);
  EXPECT_EQ(measures.intersectionAngle.size(), numFlaps);
}

TEST(MeasuresTest, IdentityIsConformalAndFlipsNothing) {
  for (const GeneratedMesh& generated : {triangleGrid(4, 3), quadGrid(3, 3), uvSphere(5, 7)}) {
    const PolygonMesh mesh = makeMesh(generated);
    const DeformationMeasures measures = measureDeformation(mesh, mesh.positions());
    expectConformal(measures, 1e-12);
    EXPECT_EQ(maxAbs(measures.metricConformal), 0.0);
    EXPECT_EQ(maxAbs(measures.intersectionAngle), 0.0);
  }
  const PolygonMesh grid = makeMesh(triangleGrid(4, 3));
  EXPECT_EQ(measureDeformation(grid, grid.positions()).flippedFaces, 0);
}

TEST(MeasuresTest, PlanarSimilarityIsConformal) {
  const PolygonMesh mesh = makeMesh(triangleGrid(6, 5, 2.0, 1.0));
  const Eigen::Matrix3d rotation = Eigen::AngleAxisd(0.7, Vector3::UnitZ()).toRotationMatrix();
  const Positions deformed =
      mapPositions(mesh.positions(), similarity(rotation, 2.3, Vector3(-1.0, 4.0, 0.0)));
  const DeformationMeasures measures = measureDeformation(mesh, deformed);
  expectConformal(measures, 1e-12);
  EXPECT_EQ(measures.flippedFaces, 0);
}

TEST(MeasuresTest, SpatialSimilarityIsConformal) {
  const PointMap map = similarity(randomRotation(7), 0.6, Vector3(0.3, -2.0, 5.0));
  for (const GeneratedMesh& generated : {uvSphere(6, 9), circularQuadBand(4, 10)}) {
    const PolygonMesh mesh = makeMesh(generated);
    const DeformationMeasures measures =
        measureDeformation(mesh, mapPositions(mesh.positions(), map));
    expectConformal(measures, 1e-12);
    EXPECT_EQ(measures.flippedFaces, -1);
  }
}

TEST(MeasuresTest, PlanarMoebiusMapKeepsCrossRatios) {
  const PolygonMesh mesh = makeMesh(triangleGrid(8, 8));
  // The pole -d / c lies far outside the unit square.
  const Positions deformed =
      mapPositions(mesh.positions(), planarMoebius({1.0, 0.5}, {0.2, 0.0}, {0.3, 0.2}, {1.0, 0.0}));
  const DeformationMeasures measures = measureDeformation(mesh, deformed);
  EXPECT_LT(maxAbs(measures.metricConformal), 1e-10);
  EXPECT_LT(maxAbs(measures.intersectionAngle), 1e-10);
  EXPECT_GT(measures.quasiconformal.maxCoeff(), 1.001);
  EXPECT_EQ(measures.flippedFaces, 0);
}

TEST(MeasuresTest, PlanarCrossRatioMeasuresAgreeWithComplexOnes) {
  const PolygonMesh mesh = makeMesh(triangleGrid(5, 4));
  const Positions deformed = mapPositions(mesh.positions(), [](const Vector3& p) -> Vector3 {
    return {p.x() + 0.3 * p.y() * p.y(), 0.8 * p.y() + 0.2 * std::sin(2.0 * p.x()), 0.0};
  });
  const DeformationMeasures measures = measureDeformation(mesh, deformed);
  const auto complexCrossRatio = [](const Positions& positions, const Flap& flap) {
    const auto z = [&positions](Index v) { return Complex(positions(v, 0), positions(v, 1)); };
    return crossRatio(z(flap.i), z(flap.j), z(flap.k), z(flap.l));
  };
  const auto angle = [](Complex cr) { return std::acos(-cr.real() / std::abs(cr)); };
  double largestMetricError = 0.0;
  for (std::size_t e = 0; e < mesh.interiorFlaps().size(); ++e) {
    const Flap& flap = mesh.interiorFlaps()[e];
    const Complex rest = complexCrossRatio(mesh.positions(), flap);
    const Complex moved = complexCrossRatio(deformed, flap);
    EXPECT_NEAR(measures.metricConformal[e], std::abs(std::abs(moved) / std::abs(rest) - 1.0),
                1e-12);
    // acos loses accuracy near 0, hence the looser tolerance of this reference.
    EXPECT_NEAR(measures.intersectionAngle[e], std::abs(angle(moved) - angle(rest)), 1e-7);
    largestMetricError = std::max(largestMetricError, measures.metricConformal[e]);
  }
  EXPECT_GT(largestMetricError, 1e-3);
}

TEST(MeasuresTest, SphereInversionKeepsCrossRatios) {
  const PolygonMesh mesh = makeMesh(uvSphere(8, 12));
  const Positions deformed =
      mapPositions(mesh.positions(), sphereInversion(Vector3(2.5, 0.3, -0.7), 1.7));
  const DeformationMeasures measures = measureDeformation(mesh, deformed);
  EXPECT_LT(maxAbs(measures.metricConformal), 1e-10);
  EXPECT_LT(maxAbs(measures.intersectionAngle), 1e-10);
  EXPECT_GT(measures.quasiconformal.maxCoeff(), 1.001);
}

TEST(MeasuresTest, SphereInversionKeepsCircularFacesCircular) {
  const PolygonMesh mesh = makeMesh(circularQuadBand(4, 12));
  const Positions& rest = mesh.positions();
  const Vector3 upper = rest.colwise().maxCoeff().transpose();
  const double size = mesh.boundingBoxDiagonal();
  const Positions deformed =
      mapPositions(rest, sphereInversion(upper + Vector3(0.5, 0.3, 0.2) * size, size));
  const DeformationMeasures measures = measureDeformation(mesh, deformed);
  EXPECT_LT(maxAbs(measures.concyclicity), 1e-10);
  EXPECT_LT(maxAbs(measures.polygonCrossRatio), 1e-10);
  EXPECT_LT(maxAbs(measures.metricConformal), 1e-10);
  EXPECT_LT(maxAbs(measures.intersectionAngle), 1e-10);
}

TEST(MeasuresTest, CircularQuadBandIsConcyclicUntilPerturbed) {
  const PolygonMesh mesh = makeMesh(circularQuadBand(4, 10));
  const Vector restConcyclicity = faceConcyclicity(mesh, mesh.positions());
  ASSERT_EQ(restConcyclicity.size(), mesh.numFaces());
  EXPECT_LT(maxAbs(restConcyclicity), 1e-12);
  expectVectorsMatch(restConcyclicity, measureDeformation(mesh, mesh.positions()).concyclicity,
                     "concyclicity");

  std::mt19937 generator(3);
  std::uniform_real_distribution<double> noise(-1.0, 1.0);
  Positions perturbed = mesh.positions();
  const double amplitude = 0.02 * mesh.boundingBoxDiagonal();
  for (Index v = 0; v < perturbed.rows(); ++v) {
    for (Index axis = 0; axis < 3; ++axis) perturbed(v, axis) += amplitude * noise(generator);
  }
  const Vector perturbedConcyclicity = faceConcyclicity(mesh, perturbed);
  EXPECT_GT(perturbedConcyclicity.minCoeff(), 1e-4);
  const DeformationMeasures measures = measureDeformation(mesh, perturbed);
  EXPECT_GT(measures.polygonCrossRatio.minCoeff(), 1e-4);
}

TEST(MeasuresTest, TrianglesAreAlwaysConcyclic) {
  const PolygonMesh mesh = makeMesh(uvSphere(4, 6));
  const Positions warped = mapPositions(mesh.positions(), smoothWarp);
  EXPECT_EQ(maxAbs(faceConcyclicity(mesh, warped)), 0.0);
  EXPECT_EQ(maxAbs(measureDeformation(mesh, warped).polygonCrossRatio), 0.0);
}

TEST(MeasuresTest, StretchHasTheStretchAsQuasiconformalError) {
  const PointMap stretch = [](const Vector3& p) -> Vector3 { return {1.5 * p.x(), p.y(), p.z()}; };
  const PolygonMesh triangles = makeMesh(triangleGrid(4, 3));
  const DeformationMeasures measures =
      measureDeformation(triangles, mapPositions(triangles.positions(), stretch));
  for (Index f = 0; f < triangles.numFaces(); ++f) {
    EXPECT_NEAR(measures.quasiconformal[f], 1.5, 1e-12) << "face " << f;
  }
  EXPECT_GT(maxAbs(measures.metricConformal), 1e-3);
  EXPECT_GT(maxAbs(measures.intersectionAngle), 1e-3);

  const PolygonMesh quads = makeMesh(quadGrid(3, 2));
  const DeformationMeasures quadMeasures =
      measureDeformation(quads, mapPositions(quads.positions(), stretch));
  for (Index f = 0; f < quads.numFaces(); ++f) {
    EXPECT_NEAR(quadMeasures.quasiconformal[f], 1.5, 1e-12) << "face " << f;
  }
  EXPECT_GT(maxAbs(quadMeasures.polygonCrossRatio), 1e-3);
}

TEST(MeasuresTest, PolygonTakesTheWorstTriangleOfItsFan) {
  Positions square(4, 3);
  square << 0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0;
  PolygonList faces;
  faces.add({0, 1, 2, 3});
  const PolygonMesh mesh(square, faces);
  Positions deformed = square;
  deformed.row(2) << 2, 1, 0;
  // Fan triangle (0, 1, 2) is sheared by [1 1; 0 1] (ratio golden^2), (0, 2, 3) stretched by 2.
  const double goldenSquared = (3.0 + std::sqrt(5.0)) / 2.0;
  EXPECT_NEAR(measureDeformation(mesh, deformed).quasiconformal[0], goldenSquared, 1e-12);
}

TEST(MeasuresTest, DegenerateTriangleHasInfiniteQuasiconformalError) {
  const PolygonMesh mesh = makeMesh(triangleGrid(2, 2));
  for (const bool ontoVertex : {false, true}) {
    Positions collapsed = mesh.positions();
    const Index a = mesh.faceVertex(0, 0), b = mesh.faceVertex(0, 1), c = mesh.faceVertex(0, 2);
    if (ontoVertex) {
      collapsed.row(c) = collapsed.row(a);
    } else {
      collapsed.row(c) = 0.5 * (collapsed.row(a) + collapsed.row(b));
    }
    const DeformationMeasures measures = measureDeformation(mesh, collapsed);
    EXPECT_EQ(measures.quasiconformal[0], std::numeric_limits<double>::infinity());
    EXPECT_FALSE(measures.metricConformal.hasNaN());
    EXPECT_FALSE(measures.intersectionAngle.hasNaN());
  }
}

TEST(MeasuresTest, SimilarityOfBothShapesLeavesMeasuresUnchanged) {
  const PointMap map = similarity(randomRotation(11), 3.7, Vector3(10.0, -4.0, 2.5));
  const PolygonMesh planarGrid = makeMesh(triangleGrid(5, 5));
  std::vector<std::pair<GeneratedMesh, Positions>> cases;
  cases.emplace_back(triangleGrid(5, 5), flipLonelyCorner(planarGrid));
  for (const GeneratedMesh& generated :
       {triangleGrid(5, 4), quadGrid(4, 3), uvSphere(6, 8), circularQuadBand(3, 9)}) {
    cases.emplace_back(generated, mapPositions(generated.positions, smoothWarp));
  }
  for (auto& [generated, deformed] : cases) {
    const PolygonMesh mesh = makeMesh(generated);
    const DeformationMeasures original = measureDeformation(mesh, deformed);
    GeneratedMesh moved = generated;
    moved.positions = mapPositions(generated.positions, map);
    const PolygonMesh movedMesh = makeMesh(moved);
    const DeformationMeasures transformed =
        measureDeformation(movedMesh, mapPositions(deformed, map));
    expectVectorsMatch(original.quasiconformal, transformed.quasiconformal, "quasiconformal");
    expectVectorsMatch(original.metricConformal, transformed.metricConformal, "metricConformal");
    expectVectorsMatch(original.intersectionAngle, transformed.intersectionAngle,
                       "intersectionAngle");
    expectVectorsMatch(original.concyclicity, transformed.concyclicity, "concyclicity");
    expectVectorsMatch(original.polygonCrossRatio, transformed.polygonCrossRatio,
                       "polygonCrossRatio");
    EXPECT_EQ(original.flippedFaces, transformed.flippedFaces);
    // Not a trivial case: some flap changed (a reflected corner keeps lcr but not phi).
    EXPECT_GT(maxAbs(original.intersectionAngle), 1e-3);
  }
  EXPECT_EQ(measureDeformation(planarGrid, flipLonelyCorner(planarGrid)).flippedFaces, 1);
}

TEST(MeasuresTest, FlippedFacesCountsReversedOrientation) {
  const PolygonMesh mesh = makeMesh(triangleGrid(5, 4));
  EXPECT_EQ(measureDeformation(mesh, flipLonelyCorner(mesh)).flippedFaces, 1);

  // A mirror image within the same plane reverses every face.
  const Positions mirrored = mapPositions(mesh.positions(), [](const Vector3& p) -> Vector3 {
    return {-p.x(), p.y(), p.z()};
  });
  EXPECT_EQ(measureDeformation(mesh, mirrored).flippedFaces, mesh.numFaces());

  // In a plane of another orientation there is no shared up side: nothing counts as flipped.
  const Positions tilted =
      mapPositions(mesh.positions(), similarity(randomRotation(5), 1.0, Vector3::Zero()));
  EXPECT_EQ(measureDeformation(mesh, tilted).flippedFaces, 0);

  const Positions lifted = mapPositions(mesh.positions(), [](const Vector3& p) -> Vector3 {
    return {p.x(), p.y(), 0.1 * p.x() * p.y()};
  });
  EXPECT_EQ(measureDeformation(mesh, lifted).flippedFaces, -1);
}

TEST(MeasuresTest, InvalidDeformedPositionsThrow) {
  const PolygonMesh mesh = makeMesh(triangleGrid(3, 3));
  const Positions tooShort = mesh.positions().topRows(mesh.numVertices() - 1);
  EXPECT_THROW(measureDeformation(mesh, tooShort), InvalidArgumentError);
  EXPECT_THROW(faceConcyclicity(mesh, tooShort), InvalidArgumentError);

  Positions withNaN = mesh.positions();
  withNaN(5, 1) = std::numeric_limits<double>::quiet_NaN();
  try {
    measureDeformation(mesh, withNaN);
    FAIL() << "expected InvalidArgumentError";
  } catch (const InvalidArgumentError& error) {
    EXPECT_NE(std::string(error.what()).find("vertex 5"), std::string::npos) << error.what();
  }
  Positions withInfinity = mesh.positions();
  withInfinity(2, 0) = std::numeric_limits<double>::infinity();
  EXPECT_THROW(measureDeformation(mesh, withInfinity), InvalidArgumentError);
}

TEST(MeasuresTest, UnreferencedVerticesAreIgnored) {
  const GeneratedMesh generated = triangleGrid(3, 3);
  Positions positions(generated.positions.rows() + 1, 3);
  positions << generated.positions, 100.0, -50.0, 7.0;
  const PolygonMesh mesh(positions, generated.faces);
  Positions deformed = positions;
  deformed.row(positions.rows() - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
  const DeformationMeasures measures = measureDeformation(mesh, deformed);
  expectConformal(measures, 1e-12);
  // The far unreferenced vertex must not make the planar grid look non-planar.
  EXPECT_EQ(measures.flippedFaces, 0);
}

TEST(MeasuresTest, MaxPinErrorIsTheLargestDistance) {
  Positions positions(3, 3);
  positions << 0, 0, 0, 1, 0, 0, 0, 2, 0;
  EXPECT_EQ(maxPinError(positions, {}), 0.0);
  EXPECT_NEAR(
      maxPinError(positions, {{0, Vector3(0, 0, 0)}, {2, Vector3(3, 6, 0)}, {1, Vector3(1, 0, 1)}}),
      5.0, 1e-15);
  try {
    maxPinError(positions, {{0, Vector3::Zero()}, {3, Vector3::Zero()}});
    FAIL() << "expected InvalidArgumentError";
  } catch (const InvalidArgumentError& error) {
    EXPECT_NE(std::string(error.what()).find("pin 1"), std::string::npos) << error.what();
  }
  EXPECT_THROW(maxPinError(positions, {{-1, Vector3::Zero()}}), InvalidArgumentError);
}

}  // namespace
}  // namespace moebius
