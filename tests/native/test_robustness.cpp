// Robustness (issue 7): meshes as scanners and modellers leave them, numeric extremes and pin
// sets that ask too much, each checked against what the maths promises.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <random>
#include <set>

#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/io.h"
#include "moebius/measures.h"
#include "test_support.h"

namespace moebius {
namespace {

using testing::mapped;
using testing::maxDistance;
using testing::sizeOf;

// The defects of a raw scan such as the Stanford bunny: `loose` unreferenced vertices, and
// `slivers` triangles of area kSliverArea times the squared mesh size. A sliver replaces face
// (a, b, c) by (a, m, c), (m, b, c) and (a, b, m), m next to the middle of ab, towards c.
constexpr double kSliverArea = 1e-12;

GeneratedMesh withScanDefects(const GeneratedMesh& clean, int slivers, int loose) {
  const double size = sizeOf(clean.positions);
  std::vector<Vector3> points;
  for (Index v = 0; v < clean.positions.rows(); ++v) points.push_back(clean.positions.row(v));
  std::vector<std::vector<Index>> faces;
  for (Index f = 0; f < clean.faces.size(); ++f) {
    faces.push_back({clean.faces.vertex(f, 0), clean.faces.vertex(f, 1), clean.faces.vertex(f, 2)});
  }
  std::set<Index> touched;
  const Index stride = std::max<Index>(1, clean.faces.size() / (slivers + 1));
  int made = 0;
  for (Index f = stride / 2; f < clean.faces.size() && made < slivers; f += stride) {
    const Index a = faces[f][0], b = faces[f][1], c = faces[f][2];
    if (touched.count(a) || touched.count(b) || touched.count(c)) continue;
    touched.insert({a, b, c});
    const Vector3 middle = 0.5 * (points[a] + points[b]);
    const Vector3 along = (points[b] - points[a]).normalized();
    Vector3 towards = points[c] - middle;
    towards = (towards - towards.dot(along) * along).normalized();
    const double height = 2.0 * kSliverArea * size * size / (points[b] - points[a]).norm();
    const Index m = static_cast<Index>(points.size());
    points.push_back(middle + height * towards);
    faces[f] = {a, m, c};
    faces.push_back({m, b, c});
    faces.push_back({a, b, m});
    ++made;
  }
  std::mt19937 random(7);
  std::uniform_real_distribution<double> unit(-0.5, 0.5);
  for (int i = 0; i < loose; ++i) {
    points.push_back(size * Vector3(unit(random), unit(random), unit(random)));
  }
  GeneratedMesh out;
  out.positions.resize(static_cast<Index>(points.size()), 3);
  for (size_t v = 0; v < points.size(); ++v) out.positions.row(v) = points[v];
  for (const std::vector<Index>& face : faces) out.faces.add(face);
  return out;
}

// Planar defects stay in the plane: loose vertices too.
GeneratedMesh planarScanDefects(const GeneratedMesh& clean, int slivers, int loose) {
  GeneratedMesh out = withScanDefects(clean, slivers, loose);
  out.positions.col(2).setZero();
  return out;
}

double smallestFaceArea(const PolygonMesh& mesh) {
  double smallest = std::numeric_limits<double>::infinity();
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    const Vector3 a = mesh.positions().row(mesh.faceVertex(f, 0));
    const Vector3 b = mesh.positions().row(mesh.faceVertex(f, 1));
    const Vector3 c = mesh.positions().row(mesh.faceVertex(f, 2));
    smallest = std::min(smallest, 0.5 * (b - a).cross(c - a).norm());
  }
  return smallest;
}

std::vector<Pin> pinsAt(const std::vector<Index>& vertices, const Positions& targets) {
  std::vector<Pin> pins;
  for (Index v : vertices) pins.push_back({v, targets.row(v).transpose()});
  return pins;
}

DeformOptions options(DeformMode mode, SpaceSystem system = SpaceSystem::Auto,
                      double alphaInversion = -1.0) {
  DeformOptions o;
  o.mode = mode;
  o.system = system;
  o.alphaInversion = alphaInversion;
  return o;
}

// Referenced vertices follow `expected`; unreferenced ones stay bit for bit where they were.
void expectMapped(const PolygonMesh& mesh, const Positions& result, const Positions& expected,
                  double tolerance, const std::string& label) {
  double worst = 0.0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    if (mesh.isReferenced(v)) {
      worst = std::max(worst, (result.row(v) - expected.row(v)).norm());
    } else {
      EXPECT_EQ(result.row(v), mesh.positions().row(v)) << label << ": loose vertex " << v;
    }
  }
  EXPECT_LT(worst, tolerance) << label;
}

TEST(RobustnessTest, ScanDefectsBuildWithTheirTinyAreas) {
  const GeneratedMesh defective = withScanDefects(uvSphere(12, 18), 20, 1113);
  const PolygonMesh mesh(defective.positions, defective.faces);
  const double size = sizeOf(uvSphere(12, 18).positions);
  EXPECT_LT(smallestFaceArea(mesh), 2.0 * kSliverArea * size * size);
  Index unreferenced = 0;
  for (Index v = 0; v < mesh.numVertices(); ++v) unreferenced += !mesh.isReferenced(v);
  EXPECT_EQ(unreferenced, 1113);
}

TEST(RobustnessTest, ScanDefectsInSpaceStillGiveTheMoebiusMapOfMoebiusPins) {
  const GeneratedMesh defective = withScanDefects(uvSphere(12, 18), 20, 1113);
  const PolygonMesh mesh(defective.positions, defective.faces);
  const Positions expected = mapped(defective.positions, testing::spaceMoebius);
  const std::vector<Pin> pins = pinsAt({0, 9, 50, 111, 170}, expected);
  const double size = sizeOf(mapped(uvSphere(12, 18).positions, testing::spaceMoebius));
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    const DeformResult result = deform(mesh, pins, options(DeformMode::Amap, system, 0.0));
    ASSERT_TRUE(result.converged);
    EXPECT_TRUE(result.positions.allFinite());
    expectMapped(mesh, result.positions, expected, 1e-6 * size,
                 system == SpaceSystem::EdgeDeviation ? "ed" : "cv");
  }
}

TEST(RobustnessTest, ScanDefectsInSpaceKeepExactMetricConformality) {
  const GeneratedMesh defective = withScanDefects(uvSphere(12, 18), 20, 1113);
  const PolygonMesh mesh(defective.positions, defective.faces);
  const double size = sizeOf(uvSphere(12, 18).positions);
  std::vector<Pin> pins;
  for (Index v : {0, 1, 2, 3}) pins.push_back({v, mesh.positions().row(v).transpose()});
  pins.push_back({100, mesh.positions().row(100).transpose() + Vector3(0.2, 0.1, 0.3) * size});
  const DeformResult result = deform(mesh, pins, options(DeformMode::MetricConformal));
  ASSERT_TRUE(result.converged);
  EXPECT_FALSE(result.degenerate);
  const DeformationMeasures measures = measureDeformation(mesh, result.positions);
  EXPECT_LT(measures.metricConformal.maxCoeff(), 1e-7);
  EXPECT_LT(maxPinError(result.positions, pins), 1e-9 * size);
  expectMapped(mesh, result.positions, result.positions, 1.0, "mc");
}

TEST(RobustnessTest, PlanarScanDefectsKeepTheMoebiusMapAndExactModes) {
  const GeneratedMesh clean = triangleGrid(14, 14);
  const GeneratedMesh defective = planarScanDefects(clean, 16, 300);
  const PolygonMesh mesh(defective.positions, defective.faces);
  const double size = sizeOf(clean.positions);
  const Positions expected = mapped(defective.positions, testing::planarMoebius);
  const DeformResult moebius =
      deform(mesh, pinsAt({0, 14, 120, 224}, expected), options(DeformMode::Amap, {}, 0.0));
  ASSERT_TRUE(moebius.converged);
  expectMapped(mesh, moebius.positions, expected, 1e-6 * size, "amap");

  std::vector<Pin> pull;
  for (Index v : {0, 1, 2, 15, 16}) pull.push_back({v, mesh.positions().row(v).transpose()});
  pull.push_back({224, mesh.positions().row(224).transpose() + Vector3(0.15, 0.1, 0.0) * size});
  for (DeformMode mode : {DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    const DeformResult result = deform(mesh, pull, options(mode));
    ASSERT_TRUE(result.converged);
    const DeformationMeasures measures = measureDeformation(mesh, result.positions);
    const Vector& error =
        mode == DeformMode::MetricConformal ? measures.metricConformal : measures.intersectionAngle;
    EXPECT_LT(error.maxCoeff(), 1e-7);
    EXPECT_LT(maxPinError(result.positions, pull), 1e-9 * size);
    // Exact MC or IAP keeps cross-ratios, not orientations: every face but the slivers keeps
    // its side (slivers open up to about 1e-5 of the squared size, some inverted; see
    // bench/RESULTS.md, robustness).
    for (Index f = 0; f < mesh.numFaces(); ++f) {
      auto signedArea = [&](const Positions& p) {
        const Vector3 u = p.row(mesh.faceVertex(f, 1)) - p.row(mesh.faceVertex(f, 0));
        const Vector3 w = p.row(mesh.faceVertex(f, 2)) - p.row(mesh.faceVertex(f, 0));
        return 0.5 * (u.x() * w.y() - u.y() * w.x());
      };
      if (signedArea(mesh.positions()) > 10.0 * kSliverArea * size * size) {
        EXPECT_GT(signedArea(result.positions), 0.0) << "face " << f;
      }
    }
    expectMapped(mesh, result.positions, result.positions, 1.0, "exact");
  }
}

// A 12 x 12 grid with its middle column moved to `width` of a cell from its neighbour.
GeneratedMesh needleGrid(double width) {
  GeneratedMesh grid = triangleGrid(12, 12);
  const double cell = 1.0 / 12.0;
  for (Index v = 0; v < grid.positions.rows(); ++v) {
    if (std::abs(grid.positions(v, 0) - 6.0 * cell) < 1e-12) {
      grid.positions(v, 0) = 5.0 * cell + width * cell;
    }
  }
  return grid;
}

TEST(RobustnessTest, NeedleTrianglesKeepTheMoebiusMap) {
  for (double width : {1e-3, 1e-6}) {
    const GeneratedMesh grid = needleGrid(width);
    const PolygonMesh mesh(grid.positions, grid.faces);
    const Positions expected = mapped(grid.positions, testing::planarMoebius);
    const DeformResult result =
        deform(mesh, pinsAt({0, 12, 84, 168}, expected), options(DeformMode::Amap, {}, 0.0));
    ASSERT_TRUE(result.converged) << width;
    EXPECT_LT(maxDistance(result.positions, expected), 1e-6 * sizeOf(grid.positions)) << width;
  }
}

TEST(RobustnessTest, NeedleTrianglesInExactModeConvergeOrSayHowFarTheyAre) {
  for (double width : {1e-3, 1e-6}) {
    const GeneratedMesh grid = needleGrid(width);
    const PolygonMesh mesh(grid.positions, grid.faces);
    std::vector<Pin> pull;
    for (Index v : {0, 1, 13}) pull.push_back({v, grid.positions.row(v).transpose()});
    pull.push_back({168, grid.positions.row(168).transpose() + Vector3(0.1, 0.2, 0.0)});
    const DeformResult result = deform(mesh, pull, options(DeformMode::MetricConformal));
    EXPECT_TRUE(result.positions.allFinite());
    const double error = measureDeformation(mesh, result.positions).metricConformal.maxCoeff();
    if (width >= 1e-3) {
      ASSERT_TRUE(result.converged);
      EXPECT_LT(error, 1e-7);
    } else if (!result.converged) {
      // Aspect ratios of 1e6 stall the exact stage (measured at about 0.6 x the width): the
      // result says so, reports the constraint error it reached and names the worst edge,
      // one of the needles'.
      EXPECT_GT(result.maxConstraintError, DeformOptions().tolerance);
      ASSERT_GE(result.worstEdge[0], 0);
      EXPECT_EQ(result.worstError, error);
      const double needleX = (5.0 + width) / 12.0;
      bool inTheColumn = false;
      for (Index v : result.worstEdge) {
        inTheColumn = inTheColumn || std::abs(grid.positions(v, 0) - needleX) < 1e-12;
      }
      EXPECT_TRUE(inTheColumn) << result.worstEdge[0] << " " << result.worstEdge[1];
      const std::string message = failureMessage(result, DeformOptions().tolerance);
      EXPECT_NE(
          message.find("worst at the edge of vertices " + std::to_string(result.worstEdge[0]) +
                       " and " + std::to_string(result.worstEdge[1])),
          std::string::npos)
          << message;
    } else {
      EXPECT_LT(error, 1e-7);
    }
  }
}

TEST(RobustnessTest, ManyBoundaryLoopsKeepExactMetricConformality) {
  // A 24 x 24 grid with 16 square holes: 17 boundary loops.
  const GeneratedMesh grid = triangleGrid(24, 24);
  PolygonList faces;
  for (Index f = 0; f < grid.faces.size(); ++f) {
    Vector3 centre = Vector3::Zero();
    for (int k = 0; k < 3; ++k) {
      centre += grid.positions.row(grid.faces.vertex(f, k)).transpose() / 3.0;
    }
    // Cells 2 and 3 of every 6 in both directions: 2 x 2 cell holes, 4 cells apart.
    const int i = static_cast<int>(centre.x() * 24.0) % 6,
              j = static_cast<int>(centre.y() * 24.0) % 6;
    const bool hole = (i == 2 || i == 3) && (j == 2 || j == 3);
    if (!hole) {
      faces.add({grid.faces.vertex(f, 0), grid.faces.vertex(f, 1), grid.faces.vertex(f, 2)});
    }
  }
  const PolygonMesh mesh(grid.positions, faces);
  ASSERT_LT(mesh.numFaces(), grid.faces.size());
  std::vector<Pin> pull;
  for (Index v : {0, 1, 25}) pull.push_back({v, grid.positions.row(v).transpose()});
  pull.push_back({624, grid.positions.row(624).transpose() + Vector3(0.2, -0.1, 0.0)});
  const DeformResult result = deform(mesh, pull, options(DeformMode::MetricConformal));
  ASSERT_TRUE(result.converged);
  const DeformationMeasures measures = measureDeformation(mesh, result.positions);
  EXPECT_LT(measures.metricConformal.maxCoeff(), 1e-7);
  EXPECT_EQ(measures.flippedFaces, 0);
}

TEST(RobustnessTest, SinglePinTranslatesInEveryModeAndDimension) {
  const GeneratedMesh disc = moebius::disc(6);
  const GeneratedMesh sphere = uvSphere(8, 12);
  const Vector3 shift(0.3, -0.2, 0.0);
  for (const GeneratedMesh* shape : {&disc, &sphere}) {
    const PolygonMesh mesh(shape->positions, shape->faces);
    const bool planar = shape == &disc;
    for (DeformMode mode :
         {DeformMode::Amap, DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
      if (!planar && mode == DeformMode::IntersectionAngle) continue;
      const std::vector<Pin> pins{{5, shape->positions.row(5).transpose() + shift}};
      const DeformResult result = deform(mesh, pins, options(mode));
      ASSERT_TRUE(result.converged);
      const Positions expected = shape->positions.rowwise() + shift.transpose();
      EXPECT_LT(maxDistance(result.positions, expected), 1e-12 * sizeOf(shape->positions));
    }
  }
}

TEST(RobustnessTest, AllVerticesPinnedReturnTheTargetsAndReportTheErrors) {
  const GeneratedMesh disc = moebius::disc(5);
  const PolygonMesh mesh(disc.positions, disc.faces);
  std::mt19937 random(3);
  std::uniform_real_distribution<double> jitter(-0.01, 0.01);
  std::vector<Pin> similar, noisy;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    const Vector3 p = disc.positions.row(v).transpose();
    similar.push_back({v, Vector3(1.5 * p + Vector3(0.2, 0.1, 0.0))});
    noisy.push_back({v, p + Vector3(jitter(random), jitter(random), 0.0)});
  }
  for (DeformMode mode :
       {DeformMode::Amap, DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    const DeformResult exact = deform(mesh, similar, options(mode));
    EXPECT_TRUE(exact.converged);
    EXPECT_EQ(maxPinError(exact.positions, similar), 0.0);
    const DeformResult result = deform(mesh, noisy, options(mode));
    EXPECT_TRUE(result.positions.allFinite());
    EXPECT_EQ(maxPinError(result.positions, noisy), 0.0);
    // Random targets are not metric conformal: the failure is reported, not hidden.
    if (mode == DeformMode::MetricConformal) {
      EXPECT_FALSE(result.converged);
      EXPECT_GT(result.maxConstraintError, 1e-6);
    }
  }
}

TEST(RobustnessTest, CoincidentPinsEndFiniteAndUnconverged) {
  const GeneratedMesh sphere = uvSphere(8, 12);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  // The two ends of one edge at one point: the edge collapses, which is never a result. (Two
  // vertices far apart may meet in space: a surface can touch itself.)
  const Index a = mesh.faceVertex(40, 0), b = mesh.faceVertex(40, 1);
  const Vector3 point = sphere.positions.row(a).transpose();
  const std::vector<Pin> pins{{a, point}, {b, point}, {0, sphere.positions.row(0).transpose()}};
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    const DeformResult result = deform(mesh, pins, options(DeformMode::Amap, system));
    EXPECT_FALSE(result.converged);
    EXPECT_TRUE(result.degenerate);
    EXPECT_GE(result.collapsedVertices[0], 0);
    EXPECT_GE(result.collapsedVertices[1], 0);
    EXPECT_TRUE(result.positions.allFinite());
    EXPECT_LE(result.iterations, DeformOptions().maxIterations);
  }
}

TEST(RobustnessTest, ImpossiblePinsEndFiniteWithinTheIterationLimit) {
  const GeneratedMesh disc = moebius::disc(6);
  const GeneratedMesh sphere = uvSphere(8, 12);
  for (const GeneratedMesh* shape : {&disc, &sphere}) {
    const PolygonMesh mesh(shape->positions, shape->faces);
    const double size = sizeOf(shape->positions);
    // One pin a million sizes away, two others a millionth of a size apart.
    const std::vector<Pin> pins{{0, Vector3::Zero()},
                                {5, Vector3(1e6 * size, 0.0, 0.0)},
                                {17, Vector3(0.0, 1e-6 * size, 0.0)}};
    for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
      DeformOptions o = options(mode);
      o.maxIterations = 60;
      const DeformResult result = deform(mesh, pins, o);
      EXPECT_TRUE(result.positions.allFinite());
      EXPECT_LE(result.iterations, o.maxIterations);
      EXPECT_EQ(maxPinError(result.positions, pins), 0.0);
    }
  }
}

PolygonMesh scaledMesh(const PolygonMesh& mesh, double scale) {
  return PolygonMesh(mesh.positions() * scale, mesh.faces());
}

std::vector<Pin> scaledPins(std::vector<Pin> pins, double scale) {
  for (Pin& pin : pins) pin.target *= scale;
  return pins;
}

// A mesh and pin file of ../shared and the 3D system to solve them with.
struct SharedCase {
  std::string mesh, pins;
  SpaceSystem system;
};

TEST(RobustnessTest, TinyAndHugeCopiesGiveTheScaledResult) {
  MOEBIUS_REQUIRE_SHARED();
  using Case = SharedCase;
  for (const Case& c : {Case{"woody.obj", "woody_pull.csv", SpaceSystem::Auto},
                        Case{"spot.obj", "spot_pull.csv", SpaceSystem::EdgeDeviation},
                        Case{"spot.obj", "spot_pull.csv", SpaceSystem::CornerVariables}}) {
    const ObjMesh obj = readObj(testing::sharedMesh(c.mesh));
    const PolygonMesh mesh(obj.positions, obj.faces);
    const std::vector<Pin> pins = readPins(testing::sharedCase(c.pins));
    const DeformResult base = deform(mesh, pins, options(DeformMode::Amap, c.system));
    ASSERT_TRUE(base.converged);
    const double size = sizeOf(base.positions);
    for (double scale : {1e-6, 1e6}) {
      const DeformResult result = deform(scaledMesh(mesh, scale), scaledPins(pins, scale),
                                         options(DeformMode::Amap, c.system));
      ASSERT_TRUE(result.converged) << c.mesh << " at " << scale;
      EXPECT_LT(maxDistance(result.positions / scale, base.positions), 1e-8 * size)
          << c.mesh << " at " << scale;
    }
  }
}

// The exact stage's path ends where round-off leaves it along a flat mode of the energy (spot
// MC 2.9e-6, woody MC 3.7e-6 and IAP 9e-5 of the size apart between these copies); its
// constrained minimiser is a point of equations, and (woody MC: a third of the path's energy)
// a better one.
TEST(RobustnessTest, TinyAndHugeCopiesEndAtOneConstrainedMinimiser) {
  MOEBIUS_REQUIRE_SHARED();
  struct Case {
    SharedCase shared;
    DeformMode mode;
  };
  const DeformMode mc = DeformMode::MetricConformal, iap = DeformMode::IntersectionAngle;
  for (const Case& exact : {Case{{"spot.obj", "spot_pull.csv", SpaceSystem::EdgeDeviation}, mc},
                            Case{{"woody.obj", "woody_pull.csv", SpaceSystem::Auto}, mc},
                            Case{{"woody.obj", "woody_pull.csv", SpaceSystem::Auto}, iap}}) {
    const SharedCase& c = exact.shared;
    SCOPED_TRACE(exact.mode == mc ? "mc" : "iap");
    const ObjMesh obj = readObj(testing::sharedMesh(c.mesh));
    const PolygonMesh mesh(obj.positions, obj.faces);
    const std::vector<Pin> pins = readPins(testing::sharedCase(c.pins));
    DeformOptions minimiser = options(exact.mode, c.system);
    minimiser.endAtConstrainedMinimiser = true;
    const DeformResult base = deform(mesh, pins, minimiser);
    ASSERT_TRUE(base.converged) << c.mesh;
    const double size = sizeOf(base.positions);
    for (double scale : {1e-6, 1e6}) {
      const DeformResult result =
          deform(scaledMesh(mesh, scale), scaledPins(pins, scale), minimiser);
      ASSERT_TRUE(result.converged) << c.mesh << " at " << scale;
      EXPECT_LT(maxDistance(result.positions / scale, base.positions), 1e-8 * size)
          << c.mesh << " at " << scale;
    }
    // The path's exactness, at a lower energy: the path's end is not the minimiser.
    const DeformationMeasures measures = measureDeformation(mesh, base.positions);
    const Vector& error = exact.mode == mc ? measures.metricConformal : measures.intersectionAngle;
    EXPECT_LT(error.maxCoeff(), 1e-7) << c.mesh;
    EXPECT_LT(maxPinError(base.positions, pins), 1e-9 * size) << c.mesh;
    EXPECT_LE(measures.flippedFaces, 0) << c.mesh;  // -1: not measured (3D)
    DeformOptions pathEnd = minimiser;
    pathEnd.endAtConstrainedMinimiser = false;
    const DeformResult path = deform(mesh, pins, pathEnd);
    ASSERT_TRUE(path.converged) << c.mesh;
    EXPECT_LT(base.energy, path.energy) << c.mesh;
  }
}

// CV MC is one constrained stage (compatibility and MC together); its path's end on a pulled
// sphere moved by 6.4e-8 of the size between these copies.
TEST(RobustnessTest, TinyAndHugeCornerVariableCopiesEndAtOneConstrainedMinimiser) {
  const GeneratedMesh sphere = uvSphere(16, 32);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Index n = mesh.numVertices();
  std::vector<Pin> pins = pinsAt({n / 4, n / 2, 3 * n / 4, n / 3}, sphere.positions);
  pins[0].target *= 1.3;
  DeformOptions minimiser = options(DeformMode::MetricConformal, SpaceSystem::CornerVariables);
  minimiser.endAtConstrainedMinimiser = true;
  const DeformResult base = deform(mesh, pins, minimiser);
  ASSERT_TRUE(base.converged);
  const double size = sizeOf(base.positions);
  for (double scale : {1e-6, 1e6}) {
    const DeformResult result = deform(scaledMesh(mesh, scale), scaledPins(pins, scale), minimiser);
    ASSERT_TRUE(result.converged) << scale;
    EXPECT_LT(maxDistance(result.positions / scale, base.positions), 1e-8 * size) << scale;
  }
  const DeformationMeasures measures = measureDeformation(mesh, base.positions);
  EXPECT_LT(measures.metricConformal.maxCoeff(), 1e-7);
  EXPECT_LT(maxPinError(base.positions, pins), 1e-9 * size);
  DeformOptions pathEnd = minimiser;
  pathEnd.endAtConstrainedMinimiser = false;
  const DeformResult path = deform(mesh, pins, pathEnd);
  ASSERT_TRUE(path.converged);
  EXPECT_LE(base.energy, path.energy * (1.0 + 1e-12));
}

// Within `tolerance` of `expected` (the solve of `pins` with `options`): the same solve on copies
// scaled by 1e-6 and 1e6 (divided back), and a Deformer's warm solve after one from `near`.
void expectTheSameAtAnyScaleAndStart(const PolygonMesh& mesh, const std::vector<Pin>& pins,
                                     const std::vector<Pin>& near, const DeformOptions& options,
                                     const Positions& expected, double tolerance) {
  for (double scale : {1e-6, 1e6}) {
    const DeformResult result = deform(scaledMesh(mesh, scale), scaledPins(pins, scale), options);
    ASSERT_TRUE(result.converged) << scale;
    EXPECT_LT(maxDistance(result.positions / scale, expected), tolerance) << scale;
  }
  Deformer deformer(mesh, near, options);
  ASSERT_TRUE(deformer.solve().converged);
  std::vector<Vector3> targets;
  for (const Pin& pin : pins) targets.push_back(pin.target);
  const DeformResult warm = deformer.solve(targets);
  ASSERT_TRUE(warm.converged);
  EXPECT_LT(maxDistance(warm.positions, expected), tolerance);
}

// CV AMAP on a triangle mesh ends at its constrained minimiser as CV MC does: scaled copies and
// a warm start from nearby targets meet it to round-off. Its path's end (endAtConstrainedMinimiser
// off) left the copies 2.4e-7 and 1.3e-7 of the size apart and the warm start 9.3e-6, at a
// higher energy.
TEST(RobustnessTest, CornerVariableAmapOnTrianglesEndsAtOneConstrainedMinimiser) {
  const GeneratedMesh sphere = uvSphere(12, 16);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const double size = sizeOf(sphere.positions);
  // Spread pins (farthest points), the last one moved by a fifth of the size.
  std::vector<Pin> pins = pinsAt({89, 81, 29, 133}, sphere.positions);
  const Vector3 direction = Vector3(0.3, 0.5, 0.8).normalized();
  std::vector<Pin> near = pins;
  near[3].target += 0.15 * size * direction;
  pins[3].target += 0.2 * size * direction;
  const DeformOptions amap = options(DeformMode::Amap, SpaceSystem::CornerVariables);
  const DeformResult base = deform(mesh, pins, amap);
  ASSERT_TRUE(base.converged);
  EXPECT_LT(base.maxConstraintError, 1e-12);
  expectTheSameAtAnyScaleAndStart(mesh, pins, near, amap, base.positions, 1e-12 * size);
  DeformOptions pathEnd = amap;
  pathEnd.endAtConstrainedMinimiser = false;
  const DeformResult path = deform(mesh, pins, pathEnd);
  ASSERT_TRUE(path.converged);
  EXPECT_LT(base.energy, path.energy);
}

// ED MC on a circular quad band with two pins moved far (bench/scale_gaps.py's case): line
// searches cut most steps of the penalty path. Halving its weight after each of them lost the
// energy (60 times this end's) and ended where round-off led: 1.7e-3 of the size apart at the
// scales 1e-6 and 1e6, 4e-2 apart from a warm start. A weight that waits for cut steps ended
// within 3e-8 from all of them, where the end phase gave up; with the circle rows of constant
// rank it converges, to the minimiser at round-off.
TEST(RobustnessTest, ExactMcOnAStretchedQuadBandEndsAtOnePoint) {
  const GeneratedMesh band = circularQuadBand(6, 16);
  const PolygonMesh mesh(band.positions, band.faces);
  const double size = sizeOf(band.positions);
  std::vector<Pin> pins = pinsAt({40, 48, 36, 44}, band.positions);
  std::vector<Pin> near = pins;
  near[3].target += 0.1 * size * Vector3(0.3, 0.5, 0.8).normalized();
  pins[3].target += 0.2 * size * Vector3(0.3, 0.5, 0.8).normalized();
  pins[2].target += 0.3 * size * Vector3(-0.7, 0.2, -0.4).normalized();
  const DeformOptions mc = options(DeformMode::MetricConformal, SpaceSystem::EdgeDeviation);
  const DeformResult base = deform(mesh, pins, mc);
  ASSERT_TRUE(base.converged);
  const DeformationMeasures measures = measureDeformation(mesh, base.positions);
  EXPECT_LT(measures.metricConformal.maxCoeff(), 1e-7);
  EXPECT_LT(maxPinError(base.positions, pins), 1e-9 * size);
  expectTheSameAtAnyScaleAndStart(mesh, pins, near, mc, base.positions, 1e-12 * size);
}

TEST(RobustnessTest, TinyAndHugeCopiesKeepTheExactModes) {
  MOEBIUS_REQUIRE_SHARED();
  const ObjMesh obj = readObj(testing::sharedMesh("woody.obj"));
  const PolygonMesh mesh(obj.positions, obj.faces);
  const std::vector<Pin> pins = readPins(testing::sharedCase("woody_pull.csv"));
  const double size = sizeOf(obj.positions);
  for (double scale : {1e-6, 1e6}) {
    const PolygonMesh scaled = scaledMesh(mesh, scale);
    for (DeformMode mode : {DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
      const DeformResult result = deform(scaled, scaledPins(pins, scale), options(mode));
      ASSERT_TRUE(result.converged) << scale;
      const DeformationMeasures measures = measureDeformation(scaled, result.positions);
      const Vector& error = mode == DeformMode::MetricConformal ? measures.metricConformal
                                                                : measures.intersectionAngle;
      EXPECT_LT(error.maxCoeff(), 1e-7) << scale;
      EXPECT_LT(maxPinError(result.positions, scaledPins(pins, scale)), 1e-9 * size * scale);
      EXPECT_EQ(measures.flippedFaces, 0) << scale;
    }
  }
}

TEST(RobustnessTest, CoordinatesBeyondTheRangeGetAnErrorThatSaysScale) {
  const GeneratedMesh disc = moebius::disc(4);
  for (double scale : {1e-160, 1e160}) {
    const PolygonMesh mesh(disc.positions * scale, disc.faces);
    const std::vector<Pin> pins{{0, disc.positions.row(0).transpose() * scale},
                                {7, disc.positions.row(7).transpose() * scale}};
    try {
      deform(mesh, pins);
      ADD_FAILURE() << "no error at scale " << scale;
    } catch (const InvalidMeshError& error) {
      EXPECT_NE(std::string(error.what()).find("scale"), std::string::npos) << error.what();
    }
  }
  // Inside the range the result is the scaled one.
  const PolygonMesh mesh(disc.positions, disc.faces);
  const std::vector<Pin> pins{{0, disc.positions.row(0).transpose()},
                              {7, Vector3(disc.positions.row(7).transpose() + Vector3(0.1, 0, 0))},
                              {30, disc.positions.row(30).transpose()}};
  const DeformResult base = deform(mesh, pins);
  for (double scale : {1e-140, 1e140}) {
    const DeformResult result = deform(scaledMesh(mesh, scale), scaledPins(pins, scale));
    ASSERT_TRUE(result.converged);
    EXPECT_LT(maxDistance(result.positions / scale, base.positions), 1e-8 * sizeOf(base.positions));
  }
}

TEST(RobustnessTest, AnEdgeTooShortForItsMeshIsNamed) {
  // Found by the fuzzer: 1.5e-322 in a mesh 4e14 across passed validation and solved to inf.
  Positions points(4, 3);
  points << 0, 0, 0, 4e14, 0, 0, 0, 4e14, 0, 1.5e-322, 0, 0;
  PolygonList faces;
  faces.add({0, 1, 2});
  faces.add({0, 3, 1});
  // Either the mesh (its squared length underflows to zero) or the solve setup refuses it.
  try {
    const PolygonMesh mesh(points, faces);
    deform(mesh, {{1, points.row(1).transpose()}});
    ADD_FAILURE() << "no error";
  } catch (const InvalidMeshError& error) {
    EXPECT_NE(std::string(error.what()).find("vertices 0 and 3"), std::string::npos)
        << error.what();
  }
}

// One wording for the CLI's exit 3 and the Python exceptions, naming what went wrong.
TEST(RobustnessTest, FailureMessagesSayWhatWentWrong) {
  DeformResult result;
  result.converged = true;
  result.iterations = 7;
  EXPECT_EQ(failureMessage(result, 1e-10), "");
  result.converged = false;
  result.maxConstraintError = 3.25e-4;
  EXPECT_EQ(failureMessage(result, 1e-10),
            "the solver did not converge in 7 iterations (max constraint error 0.000325, "
            "tolerance 1e-10)");
  result.worstFace = 5;
  result.worstError = 0.25;
  EXPECT_NE(failureMessage(result, 1e-10).find("worst at face 5 (cross-ratio change 0.25)"),
            std::string::npos);
  result.degenerate = true;
  result.collapsedVertices[0] = 12;
  result.collapsedVertices[1] = 40;
  EXPECT_NE(failureMessage(result, 1e-10).find("vertices 12 and 40"), std::string::npos);
  result.iterations = 1;
  result.cancelled = true;
  EXPECT_EQ(failureMessage(result, 1e-10), "the solve was cancelled after 1 iteration");
}

}  // namespace
}  // namespace moebius
