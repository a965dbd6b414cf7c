// Soft pins and projection onto the piecewise-Möbius shapes (paper section 9).
#include <gtest/gtest.h>

#include <random>

#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/io.h"
#include "moebius/measures.h"
#include "test_support.h"

namespace moebius {
namespace {

using testing::mapped;
using testing::maxDistance;
using testing::planarMoebius;
using testing::sizeOf;
using testing::spaceMoebius;

DeformOptions withMode(DeformMode mode, SpaceSystem system = SpaceSystem::Auto) {
  DeformOptions options;
  options.mode = mode;
  options.system = system;
  return options;
}

TEST(ProjectTest, AMoebiusImageIsItsOwnProjection) {
  const GeneratedMesh d = disc(6);
  const PolygonMesh planar(d.positions, d.faces);
  const Positions planarImage = mapped(d.positions, planarMoebius);
  const DeformResult p2 = project(planar, planarImage, {});
  ASSERT_TRUE(p2.converged);
  EXPECT_LT(maxDistance(p2.positions, planarImage), 1e-8 * sizeOf(planarImage));

  const GeneratedMesh sphere = uvSphere(10, 16);
  const PolygonMesh space(sphere.positions, sphere.faces);
  const Positions spaceImage = mapped(sphere.positions, spaceMoebius);
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    const DeformResult p3 = project(space, spaceImage, {}, 1.0, withMode(DeformMode::Amap, system));
    ASSERT_TRUE(p3.converged);
    EXPECT_LT(maxDistance(p3.positions, spaceImage), 1e-8 * sizeOf(spaceImage));
  }
}

TEST(ProjectTest, StretchedShapeBecomesMetricConformal) {
  const GeneratedMesh sphere = uvSphere(10, 16);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Positions stretched =
      mapped(sphere.positions, [](const Vector3& p) { return Vector3(1.5 * p.x(), p.y(), p.z()); });
  const DeformationMeasures before = measureDeformation(mesh, stretched);
  const DeformResult mc = project(mesh, stretched, {}, 1.0, withMode(DeformMode::MetricConformal));
  ASSERT_TRUE(mc.converged);
  const DeformationMeasures after = measureDeformation(mesh, mc.positions);
  EXPECT_LT(after.metricConformal.maxCoeff(), 1e-7);
  EXPECT_LT(after.quasiconformal.maxCoeff(), before.quasiconformal.maxCoeff());
  EXPECT_GT(mc.maxSoftPinError, 0.0);
  EXPECT_GE(mc.maxSoftPinError, mc.rmsSoftPinError);
  const DeformResult amap = project(mesh, stretched, {});
  ASSERT_TRUE(amap.converged);
  EXPECT_LT(measureDeformation(mesh, amap.positions).quasiconformal.mean(),
            before.quasiconformal.mean());
}

TEST(ProjectTest, PlanarSmoothDeformationBecomesIapAndMc) {
  const GeneratedMesh d = disc(6);
  const PolygonMesh mesh(d.positions, d.faces);
  const Positions bent = mapped(d.positions, [](const Vector3& p) {
    return Vector3(p.x() + 0.2 * p.y() * p.y(), 0.8 * p.y() + 0.1 * p.x(), 0.0);
  });
  const DeformationMeasures before = measureDeformation(mesh, bent);
  for (DeformMode mode : {DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    const DeformResult r = project(mesh, bent, {}, 1.0, withMode(mode));
    ASSERT_TRUE(r.converged);
    const DeformationMeasures after = measureDeformation(mesh, r.positions);
    if (mode == DeformMode::MetricConformal) {
      EXPECT_LT(after.metricConformal.maxCoeff(), 1e-7);
    } else {
      EXPECT_LT(after.intersectionAngle.maxCoeff(), 1e-7);
    }
    EXPECT_LT(after.quasiconformal.maxCoeff(), before.quasiconformal.maxCoeff());
  }
}

TEST(ProjectTest, NoisyCircularQuadsBecomeCircularAgain) {
  const GeneratedMesh band = circularQuadBand(5, 16);
  const PolygonMesh mesh(band.positions, band.faces);
  std::mt19937 random(3);
  std::normal_distribution<double> noise(0.0, 0.01);
  Positions noisy = band.positions;
  for (Index v = 0; v < noisy.rows(); ++v) {
    for (int a = 0; a < 3; ++a) noisy(v, a) += noise(random);
  }
  EXPECT_GT(measureDeformation(mesh, noisy).concyclicity.maxCoeff(), 1e-3);
  const DeformResult r = project(mesh, noisy, {});
  ASSERT_TRUE(r.converged);
  EXPECT_LT(measureDeformation(mesh, r.positions).concyclicity.maxCoeff(), 1e-8);
  EXPECT_LT(r.maxSoftPinError, 0.1 * sizeOf(band.positions));
}

TEST(ProjectTest, HardPinsOnTopStayExact) {
  const GeneratedMesh sphere = uvSphere(8, 12);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  Positions shape = sphere.positions;
  shape.col(2) *= 1.3;
  const Vector3 target = shape.row(5).transpose() + Vector3(0.1, 0.0, 0.0);
  const DeformResult r = project(mesh, shape, {{5, target}});
  ASSERT_TRUE(r.converged);
  EXPECT_EQ(Vector3(r.positions.row(5).transpose()), target);
}

TEST(SoftPinTest, LargerWeightNeverMovesAPinFurtherFromItsTarget) {
  for (bool planar : {true, false}) {
    const GeneratedMesh m = planar ? disc(5) : uvSphere(8, 12);
    const PolygonMesh mesh(m.positions, m.faces);
    const Index V = m.positions.rows();
    const Vector3 shift = planar ? Vector3(0.4, 0.2, 0.0) : Vector3(0.3, 0.2, 0.4);
    double previous = std::numeric_limits<double>::infinity();
    for (double weight : {0.01, 0.1, 1.0, 10.0, 100.0, 1e4}) {
      const std::vector<Pin> pins{{0, m.positions.row(0).transpose(), kHardPin},
                                  {V / 2, m.positions.row(V / 2).transpose(), kHardPin},
                                  {V - 1, m.positions.row(V - 1).transpose() + shift, weight}};
      const DeformResult r = deform(mesh, pins);
      ASSERT_TRUE(r.converged) << weight;
      EXPECT_LE(r.maxSoftPinError, previous * (1.0 + 1e-9)) << weight;
      EXPECT_LT(r.maxPinError, 1e-12);
      previous = r.maxSoftPinError;
    }
    EXPECT_LT(previous, 0.05 * shift.norm());
  }
}

TEST(SoftPinTest, WeightMeansTheSameOnAFinerMesh) {
  // The same region pulled with the same weight on a coarse and a fine grid ends up about
  // equally far from its target.
  std::vector<double> distances;
  for (Index n : {8, 16}) {
    const GeneratedMesh grid = triangleGrid(n, n);
    const PolygonMesh mesh(grid.positions, grid.faces);
    std::vector<Pin> pins;
    for (Index v = 0; v < grid.positions.rows(); ++v) {
      const Vector3 p = grid.positions.row(v).transpose();
      if (p.x() < 1e-12) pins.push_back({v, p});
      if (p.x() > 1.0 - 1e-12) pins.push_back({v, p + Vector3(0.0, 0.3, 0.0), 1.0});
    }
    const DeformResult r = deform(mesh, pins);
    ASSERT_TRUE(r.converged);
    distances.push_back(r.rmsSoftPinError);
  }
  EXPECT_GT(distances[0], 1e-3);
  EXPECT_NEAR(distances[0], distances[1], 0.25 * distances[0])
      << distances[0] << " " << distances[1];
}

TEST(SoftPinTest, BadWeightsAndShapesGetTheirErrors) {
  const GeneratedMesh d = disc(3);
  const PolygonMesh mesh(d.positions, d.faces);
  EXPECT_THROW(deform(mesh, {{0, Vector3::Zero(), 0.0}}), InvalidPinsError);
  EXPECT_THROW(deform(mesh, {{0, Vector3::Zero(), -1.0}}), InvalidPinsError);
  EXPECT_THROW(deform(mesh, {{0, Vector3::Zero(), std::nan("")}}), InvalidPinsError);
  EXPECT_THROW(project(mesh, d.positions.topRows(3), {}), InvalidArgumentError);
  EXPECT_THROW(project(mesh, d.positions, {}, 0.0), InvalidArgumentError);
  Positions bad = d.positions;
  bad(2, 0) = std::nan("");
  EXPECT_THROW(project(mesh, bad, {}), InvalidArgumentError);
  EXPECT_THROW(parsePins("0 1 2 3 -2\n"), ParseError);
  EXPECT_EQ(parsePins("0 1 2 3 2.5\n1 0 0 0 hard\n")[0].weight, 2.5);
  EXPECT_TRUE(parsePins("1 0 0 0 hard\n")[0].hard());
}

}  // namespace
}  // namespace moebius
