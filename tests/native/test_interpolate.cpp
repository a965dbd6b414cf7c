// Interpolation (paper section 7) against the oracles of the implementation notes: end poses
// reproduced, Möbius-related pairs stay Möbius images, exact MC blends the length cross-ratios
// geometrically, the path is continuous, bad pairs get their errors.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "../../native/src/interpolate_internal.h"
#include "../../native/src/mobius_maps.h"
#include "moebius/algebra.h"
#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/interpolate.h"
#include "moebius/measures.h"
#include "test_support.h"

namespace moebius {
namespace {

using testing::mapped;
using testing::maxDistance;
using testing::planarMoebius;
using testing::sizeOf;
using testing::spaceMoebius;

using detail::SpaceMobius;

GeneratedMesh loadShared(const std::string& name) {
  const ObjMesh obj = readObj(testing::sharedMesh(name));
  return {obj.positions, obj.faces};
}

// A pose made by the project's own deformation.
Positions deformed(const PolygonMesh& mesh, const std::vector<Pin>& pins, DeformMode mode) {
  DeformOptions options;
  options.mode = mode;
  const DeformResult result = deform(mesh, pins, options);
  EXPECT_TRUE(result.converged);
  return result.positions;
}

std::vector<Pin> discPins(const GeneratedMesh& disc) {
  // Pull one rim vertex outwards and hold the opposite one and the centre.
  const Index V = disc.positions.rows();
  return {{0, disc.positions.row(0).transpose()},
          {V - 1, disc.positions.row(V - 1).transpose() + Vector3(0.35, 0.25, 0.0)},
          {V - 10, disc.positions.row(V - 10).transpose()}};
}

std::vector<Pin> spherePins(const GeneratedMesh& sphere) {
  const Index V = sphere.positions.rows();
  return {{0, sphere.positions.row(0).transpose()},
          {V - 1, sphere.positions.row(V - 1).transpose() + Vector3(0.3, 0.1, 0.4)},
          {V / 2, sphere.positions.row(V / 2).transpose()}};
}

InterpolationOptions mcOptions() {
  InterpolationOptions options;
  options.metricConformal = true;
  return options;
}

// ---- single Möbius maps ----

TEST(MobiusMapsTest, SpaceCornerReciprocalsWriteTheEdgeMap) {
  const SpaceMobius map = SpaceMobius::similarity(Quaternion(0.8, 0.1, -0.3, 0.2)) *
                          SpaceMobius::translation(Vector3(0.3, -0.2, 0.5)) *
                          SpaceMobius::reciprocal() *
                          SpaceMobius::translation(Vector3(-1.5, 0.4, 0.2));
  std::mt19937 random(4);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  for (int n = 0; n < 20; ++n) {
    const Vector3 qi(uniform(random), uniform(random), uniform(random));
    const Vector3 qk(uniform(random), uniform(random), uniform(random));
    const Quaternion edge =
        map.cornerReciprocal(qi).conj() * Quaternion::imaginary(qk - qi) * map.cornerReciprocal(qk);
    EXPECT_NEAR(edge.r(), 0.0, 1e-12);
    EXPECT_LT((edge.vec() - (map.apply(qk) - map.apply(qi))).norm(), 1e-12);
  }
}

TEST(MobiusMapsTest, SphereConstructionRecoversAMoebiusMapAndItsPowers) {
  const std::array<Vector3, 4> p{Vector3(0.1, 0.2, 0.0), Vector3(0.9, -0.1, 0.3),
                                 Vector3(0.2, 0.8, -0.2), Vector3(0.5, 0.4, 0.7)};
  std::array<Vector3, 4> w;
  for (int n = 0; n < 4; ++n) w[n] = spaceMoebius(p[n]);
  const std::optional<SpaceMobius> map = detail::fitSpaceMobius(p, w);
  ASSERT_TRUE(map);
  const Vector3 probe(0.3, -0.4, 0.25);
  EXPECT_LT((map->apply(probe) - spaceMoebius(probe)).norm(), 1e-10);
  const auto logarithm = detail::spaceLogarithm(*map);
  const SpaceMobius half = detail::spacePower(logarithm, 0.5);
  EXPECT_LT((half.apply(half.apply(probe)) - spaceMoebius(probe)).norm(), 1e-9);
  EXPECT_LT((detail::spacePower(logarithm, 1.0).apply(probe) - spaceMoebius(probe)).norm(), 1e-9);
  // Powers stay imaginary-preserving: the image of an imaginary quaternion is imaginary.
  for (double t : {-0.7, 0.3, 1.6}) {
    const SpaceMobius m = detail::spacePower(logarithm, t);
    const Quaternion q = Quaternion::imaginary(probe);
    EXPECT_NEAR(((m.a * q + m.b) * (m.c * q + m.d).inverse()).r(), 0.0, 1e-10) << t;
    // And their corner reciprocals still write their edge map.
    const Vector3 other(-0.2, 0.1, 0.6);
    const Quaternion edge = m.cornerReciprocal(probe).conj() *
                            Quaternion::imaginary(other - probe) * m.cornerReciprocal(other);
    EXPECT_LT((edge.vec() - (m.apply(other) - m.apply(probe))).norm(), 1e-9) << t;
  }
}

TEST(MobiusMapsTest, QuaternionPowerFollowsTheGeodesic) {
  const Quaternion q(0.6, 0.3, -0.5, 0.2);
  const Quaternion half = detail::quaternionPower(q, 0.5);
  EXPECT_LT((half * half - q).coeffs().norm(), 1e-14);
  EXPECT_LT((detail::quaternionPower(q, -1.0) - q.inverse()).coeffs().norm(), 1e-14);
  const Quaternion nearReal(2.0, 1e-9, 0.0, 0.0);
  EXPECT_LT((detail::quaternionPower(nearReal, 2.0) - nearReal * nearReal).coeffs().norm(), 1e-14);
}

// Every residual set of the reconstruction against central differences at a random state.
void expectAnalyticJacobians(detail::InterpolationEngine& engine, Index nodeSize) {
  engine.solve(0.4, {});
  const LeastSquaresProblem& problem = engine.reconstructionProblem();
  std::mt19937 random(11);
  std::uniform_real_distribution<double> uniform(-0.2, 0.2);
  Vector x(problem.layout.numVariables());
  for (Index n = 0; n < x.size(); ++n) x[n] = uniform(random) + (n % nodeSize == nodeSize / 2);
  int sets = 0;
  for (const auto* group : {&problem.energies, &problem.constraints}) {
    for (const auto& set : *group) {
      EXPECT_LT(jacobianError(*set, problem.layout, x), 1e-6) << "set " << sets;
      ++sets;
    }
  }
  EXPECT_GE(sets, 4);  // prescription, compatibility, the MC moduli and a period at least
}

TEST(InterpolateJacobianTest, PlanarAndSpaceResidualsMatchFiniteDifferences) {
  const GeneratedMesh grid = triangleGrid(6, 6);
  PolygonList faces;
  for (Index f = 0; f < grid.faces.size(); ++f) {
    const Index cell = f / 2, row = cell / 6, column = cell % 6;
    if (row >= 2 && row < 4 && column >= 2 && column < 4) continue;
    faces.add({grid.faces.vertex(f, 0), grid.faces.vertex(f, 1), grid.faces.vertex(f, 2)});
  }
  const PolygonMesh mesh(grid.positions, faces);
  std::vector<Complex> z, w;
  std::vector<Vector3> q, wq;
  for (Index v = 0; v < grid.positions.rows(); ++v) {
    const Vector3 p = grid.positions.row(v).transpose();
    z.emplace_back(p.x(), p.y());
    w.emplace_back(p.x() + 0.05 * p.y() * p.y(), p.y() + 0.03 * p.x());
    q.push_back(p);
    wq.push_back(p + Vector3(0.02 * p.y(), 0.0, 0.1 * p.x() * p.x()));
  }
  const InterpolationOptions options = mcOptions();
  auto planar = detail::makePlanarEngine(mesh, z, w, options);
  expectAnalyticJacobians(*planar, 4);
  auto space = detail::makeSpaceEngine(mesh, q, wq, options);
  expectAnalyticJacobians(*space, 8);
}

// ---- planar ----

TEST(InterpolatePlanarTest, EndPosesAreReproduced) {
  const GeneratedMesh d = disc(6);
  const PolygonMesh mesh(d.positions, d.faces);
  const Positions target = deformed(mesh, discPins(d), DeformMode::Amap);
  const double size = sizeOf(d.positions);
  for (bool mc : {false, true}) {
    InterpolationOptions options;
    options.metricConformal = mc;
    Interpolator interpolator(mesh, target, options);
    EXPECT_EQ(interpolator.dimension(), Dimension::Planar);
    const InterpolationResult start = interpolator.at(0.0);
    const InterpolationResult end = interpolator.at(1.0);
    ASSERT_TRUE(start.converged && end.converged) << mc;
    EXPECT_LT(maxDistance(start.positions, d.positions), 1e-8 * size) << mc;
    EXPECT_LT(maxDistance(end.positions, target), 1e-8 * size) << mc;
    EXPECT_TRUE((end.positions.col(2).array() == 0.0).all());
  }
}

// The command-line tool and Python word a failed pose with failureMessage.
TEST(InterpolatePlanarTest, FailuresSayWhatWentWrong) {
  const GeneratedMesh d = disc(6);
  const PolygonMesh mesh(d.positions, d.faces);
  InterpolationOptions options = mcOptions();
  options.maxIterations = 1;
  Interpolator interpolator(mesh, deformed(mesh, discPins(d), DeformMode::Amap), options);
  const InterpolationResult cut = interpolator.at(0.5);
  ASSERT_FALSE(cut.converged);
  EXPECT_FALSE(cut.cancelled);
  const std::string message = failureMessage(cut, options.tolerance);
  EXPECT_EQ(message.rfind("the reconstruction at t = 0.5 did not converge in 1 iteration (max "
                          "constraint error ",
                          0),
            0u)
      << message;
  EXPECT_NE(message.find(", tolerance 1e-10)"), std::string::npos) << message;
  const InterpolationResult stopped =
      interpolator.at(0.25, [](const IterationReport&) { return false; });
  EXPECT_TRUE(stopped.cancelled);
  EXPECT_FALSE(stopped.converged);
  EXPECT_EQ(failureMessage(stopped, options.tolerance),
            "the solve at t = 0.25 was cancelled after 1 iteration");
  interpolator.at(0.0);
  EXPECT_EQ(failureMessage(interpolator.at(0.0), options.tolerance), "");
}

TEST(InterpolatePlanarTest, MoebiusRelatedPosesStayMoebiusImages) {
  const GeneratedMesh d = disc(6);
  const PolygonMesh mesh(d.positions, d.faces);
  const Positions target = mapped(d.positions, planarMoebius);
  Interpolator interpolator(mesh, target);
  EXPECT_LT((interpolator.errorModulus().array() - 1.0).abs().maxCoeff(), 1e-12);
  for (double t : {-0.6, 0.25, 0.5, 0.8, 1.7}) {
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged) << t;
    const DeformationMeasures m = measureDeformation(mesh, r.positions);
    EXPECT_LT(m.metricConformal.maxCoeff(), 1e-7) << t;
    EXPECT_LT(m.intersectionAngle.maxCoeff(), 1e-7) << t;
  }
}

// Length cross-ratio lcr[i, j, k, l] = |ij| |kl| / (|jk| |li|) of every interior flap.
Vector lengthCrossRatios(const PolygonMesh& mesh, const Positions& p) {
  Vector lcr(static_cast<Index>(mesh.interiorFlaps().size()));
  for (size_t e = 0; e < mesh.interiorFlaps().size(); ++e) {
    const Flap& f = mesh.interiorFlaps()[e];
    auto length = [&](Index a, Index b) { return (p.row(a) - p.row(b)).norm(); };
    lcr[static_cast<Index>(e)] =
        length(f.i, f.j) * length(f.k, f.l) / (length(f.j, f.k) * length(f.l, f.i));
  }
  return lcr;
}

// Exact MC interpolation: lcr_t / lcr_0 = (lcr_1 / lcr_0)^t on every interior edge.
void expectGeometricLengthCrossRatios(const PolygonMesh& mesh, const Positions& target,
                                      Interpolator& interpolator) {
  const Vector rest = lengthCrossRatios(mesh, mesh.positions());
  const Vector end = lengthCrossRatios(mesh, target);
  for (double t : {-0.5, 0.3, 0.7, 1.5}) {
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged) << t;
    const Vector now = lengthCrossRatios(mesh, r.positions);
    double worst = 0.0;
    for (Index e = 0; e < now.size(); ++e) {
      const double expected = std::pow(end[e] / rest[e], t);
      worst = std::max(worst, std::abs((now[e] / rest[e]) / expected - 1.0));
    }
    EXPECT_LT(worst, 1e-7) << "t = " << t;
  }
}

TEST(InterpolatePlanarTest, ExactMcBlendsLengthCrossRatiosGeometrically) {
  const GeneratedMesh d = disc(6);
  const PolygonMesh mesh(d.positions, d.faces);
  const Positions target = deformed(mesh, discPins(d), DeformMode::Amap);
  Interpolator interpolator(mesh, target, mcOptions());
  expectGeometricLengthCrossRatios(mesh, target, interpolator);
}

TEST(InterpolatePlanarTest, McEquivalentPairStaysMcEquivalent) {
  const GeneratedMesh d = disc(6);
  const PolygonMesh mesh(d.positions, d.faces);
  const Positions target = deformed(mesh, discPins(d), DeformMode::MetricConformal);
  Interpolator interpolator(mesh, target, mcOptions());
  EXPECT_LT((interpolator.errorModulus().array() - 1.0).abs().maxCoeff(), 1e-7);
  for (double t : {-0.4, 0.5, 1.3}) {
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged) << t;
    EXPECT_LT(measureDeformation(mesh, r.positions).metricConformal.maxCoeff(), 1e-7) << t;
  }
}

TEST(InterpolatePlanarTest, QuadMeshFacesStayMoebiusImages) {
  const GeneratedMesh grid = quadGrid(6, 5);
  const PolygonMesh mesh(grid.positions, grid.faces);
  const std::vector<Pin> pins{{0, grid.positions.row(0).transpose()},
                              {6, grid.positions.row(6).transpose()},
                              {41, grid.positions.row(41).transpose() + Vector3(0.2, 0.3, 0.0)}};
  const Positions target = deformed(mesh, pins, DeformMode::Amap);
  Interpolator interpolator(mesh, target);
  const double size = sizeOf(grid.positions);
  EXPECT_LT(maxDistance(interpolator.at(1.0).positions, target), 1e-8 * size);
  // With larger faces the blended length cross-ratios are over-determined.
  EXPECT_THROW(Interpolator(mesh, target, mcOptions()), UnsupportedError);
  for (double t : {0.5, 1.4}) {
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged);
    EXPECT_LT(measureDeformation(mesh, r.positions).polygonCrossRatio.maxCoeff(), 1e-7) << t;
  }
}

// Continuity along t: no neighbouring samples jump apart.
void expectContinuousPath(const PolygonMesh& mesh, Interpolator& interpolator, int samples) {
  std::vector<double> quasiconformal;
  std::vector<double> steps;
  Positions previous;
  for (int n = 0; n <= samples; ++n) {
    const double t = -0.25 + 1.5 * n / samples;
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged) << t;
    quasiconformal.push_back(measureDeformation(mesh, r.positions).quasiconformal.maxCoeff());
    if (n > 0) steps.push_back(maxDistance(r.positions, previous));
    previous = r.positions;
  }
  std::vector<double> sorted = steps;
  std::sort(sorted.begin(), sorted.end());
  const double median = sorted[sorted.size() / 2];
  for (size_t n = 0; n < steps.size(); ++n) EXPECT_LT(steps[n], 3.0 * median) << n;
  std::vector<double> changes;
  for (size_t n = 1; n < quasiconformal.size(); ++n) {
    changes.push_back(std::abs(quasiconformal[n] - quasiconformal[n - 1]));
  }
  sorted = changes;
  std::sort(sorted.begin(), sorted.end());
  const double typical = sorted[sorted.size() / 2];
  for (size_t n = 0; n < changes.size(); ++n) {
    EXPECT_LT(changes[n], 4.0 * typical + 1e-3) << "quasiconformal error jumps at sample " << n;
  }
}

TEST(InterpolatePlanarTest, WoodyPathIsContinuousAndEndsReproduced) {
  MOEBIUS_REQUIRE_SHARED();
  const GeneratedMesh woody = loadShared("woody.obj");
  const PolygonMesh mesh(woody.positions, woody.faces);
  const Positions target =
      deformed(mesh, readPins(testing::sharedCase("woody_pull.csv")), DeformMode::Amap);
  const double size = sizeOf(woody.positions);
  for (bool mc : {false, true}) {
    InterpolationOptions options;
    options.metricConformal = mc;
    Interpolator interpolator(mesh, target, options);
    EXPECT_LT(maxDistance(interpolator.at(0.0).positions, woody.positions), 1e-8 * size);
    EXPECT_LT(maxDistance(interpolator.at(1.0).positions, target), 1e-8 * size);
    expectContinuousPath(mesh, interpolator, 20);
    if (mc) expectGeometricLengthCrossRatios(mesh, target, interpolator);
  }
}

TEST(InterpolatePlanarTest, BadPairsGetTheirErrors) {
  const GeneratedMesh grid = quadGrid(4, 4);
  const PolygonMesh mesh(grid.positions, grid.faces);
  Positions shorter = grid.positions.topRows(grid.positions.rows() - 1);
  EXPECT_THROW(Interpolator(mesh, shorter), InvalidArgumentError);
  Positions nan = grid.positions;
  nan(3, 1) = std::nan("");
  EXPECT_THROW(Interpolator(mesh, nan), InvalidArgumentError);
  // One vertex moved alone breaks the cross-ratios of its quads: no piecewise Möbius map.
  Positions bent = grid.positions;
  bent(7, 0) += 0.05;
  try {
    Interpolator interpolator(mesh, bent);
    FAIL() << "a non-Möbius quad was accepted";
  } catch (const IncompatibleMeshesError& error) {
    EXPECT_NE(std::string(error.what()).find("face"), std::string::npos) << error.what();
  }
  // A collapsed face.
  Positions collapsed = grid.positions;
  collapsed.row(6) = collapsed.row(5);
  EXPECT_THROW(Interpolator(mesh, collapsed), IncompatibleMeshesError);
  InterpolationOptions planar;
  planar.dimension = Dimension::Planar;
  Positions lifted = grid.positions;
  lifted(2, 2) = 0.3;
  EXPECT_THROW(Interpolator(mesh, lifted, planar), InvalidArgumentError);
  Interpolator fine(mesh, grid.positions);
  EXPECT_THROW(fine.at(std::nan("")), InvalidArgumentError);
}

TEST(InterpolatePlanarTest, BranchedPairIsRefusedNotJumped) {
  // w = z^2 doubles the angle around the centre: going once around it the corner reciprocals
  // 1 / sqrt(w') change sign, so one edge's Möbius error sits at -1 and Gamma^t would jump.
  const GeneratedMesh d = disc(3);
  const PolygonMesh mesh(d.positions, d.faces);
  const Positions target = mapped(d.positions, [](const Vector3& p) {
    const Complex w = std::pow(Complex(p.x(), p.y()) + Complex(0.01, 0.02), 2);
    return Vector3(w.real(), w.imag(), 0.0);
  });
  try {
    Interpolator interpolator(mesh, target);
    FAIL() << "a branched pair was accepted";
  } catch (const IncompatibleMeshesError& error) {
    EXPECT_NE(std::string(error.what()).find("-1"), std::string::npos) << error.what();
  }
}

// A grid with its middle cells cut out: an annulus.
PolygonMesh annulus(const GeneratedMesh& grid, Index cells, Index facesPerCell) {
  PolygonList faces;
  for (Index f = 0; f < grid.faces.size(); ++f) {
    const Index cell = f / facesPerCell;
    const Index row = cell / cells, column = cell % cells;
    if (row >= 2 && row < cells - 2 && column >= 2 && column < cells - 2) continue;
    std::vector<Index> polygon;
    for (Index c = 0; c < grid.faces.degree(f); ++c) polygon.push_back(grid.faces.vertex(f, c));
    faces.add(polygon);
  }
  return PolygonMesh(grid.positions, faces);
}

TEST(InterpolatePlanarTest, AnnulusPeriodsCloseSoFacesStayMoebiusImages) {
  // Compatible edge vectors integrate around the hole only when its period vanishes, which the
  // reconstruction constrains: quads keep their cross-ratios, triangles their exact MC blend.
  for (bool quads : {true, false}) {
    const GeneratedMesh grid = quads ? quadGrid(6, 6) : triangleGrid(6, 6);
    const PolygonMesh mesh = annulus(grid, 6, quads ? 1 : 2);
    const std::vector<Pin> pins{{0, grid.positions.row(0).transpose()},
                                {6, grid.positions.row(6).transpose()},
                                {45, grid.positions.row(45).transpose() + Vector3(0.3, 0.2, 0.0)}};
    const Positions target = deformed(mesh, pins, DeformMode::Amap);
    Interpolator interpolator(mesh, target);
    for (double t : {0.5, 1.5}) {
      const InterpolationResult r = interpolator.at(t);
      ASSERT_TRUE(r.converged) << t;
      EXPECT_LT(measureDeformation(mesh, r.positions).polygonCrossRatio.maxCoeff(), 1e-7) << t;
      EXPECT_LT(maxDistance(interpolator.at(1.0).positions, target), 1e-8 * sizeOf(target));
    }
    if (!quads) {
      Interpolator mc(mesh, target, mcOptions());
      expectGeometricLengthCrossRatios(mesh, target, mc);
    }
  }
}

// ---- space ----

TEST(InterpolateSpaceTest, EndPosesAreReproduced) {
  const GeneratedMesh sphere = uvSphere(10, 16);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Positions target = deformed(mesh, spherePins(sphere), DeformMode::Amap);
  const double size = sizeOf(sphere.positions);
  for (bool mc : {false, true}) {
    InterpolationOptions options;
    options.metricConformal = mc;
    Interpolator interpolator(mesh, target, options);
    EXPECT_EQ(interpolator.dimension(), Dimension::Space);
    const InterpolationResult start = interpolator.at(0.0);
    const InterpolationResult end = interpolator.at(1.0);
    ASSERT_TRUE(start.converged && end.converged) << mc;
    EXPECT_LT(maxDistance(start.positions, sphere.positions), 1e-8 * size) << mc;
    EXPECT_LT(maxDistance(end.positions, target), 1e-8 * size) << mc;
  }
}

TEST(InterpolateSpaceTest, MoebiusRelatedPosesStayMoebiusImages) {
  const GeneratedMesh sphere = uvSphere(10, 16);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Positions target = mapped(sphere.positions, spaceMoebius);
  Interpolator interpolator(mesh, target);
  EXPECT_LT((interpolator.errorModulus().array() - 1.0).abs().maxCoeff(), 1e-9);
  EXPECT_LT(interpolator.errorAngle().maxCoeff(), 1e-9);
  for (double t : {-0.6, 0.25, 0.5, 0.8, 1.7}) {
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged) << t;
    const DeformationMeasures m = measureDeformation(mesh, r.positions);
    EXPECT_LT(m.metricConformal.maxCoeff(), 1e-7) << t;
    EXPECT_LT(m.intersectionAngle.maxCoeff(), 1e-7) << t;
  }
}

TEST(InterpolateSpaceTest, ExactMcBlendsLengthCrossRatiosGeometrically) {
  const GeneratedMesh sphere = uvSphere(10, 16);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Positions target = deformed(mesh, spherePins(sphere), DeformMode::Amap);
  Interpolator interpolator(mesh, target, mcOptions());
  expectGeometricLengthCrossRatios(mesh, target, interpolator);
}

TEST(InterpolateSpaceTest, McEquivalentPairStaysMcEquivalent) {
  const GeneratedMesh sphere = uvSphere(10, 16);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Positions target = deformed(mesh, spherePins(sphere), DeformMode::MetricConformal);
  Interpolator interpolator(mesh, target, mcOptions());
  for (double t : {-0.4, 0.5, 1.3}) {
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged) << t;
    EXPECT_LT(measureDeformation(mesh, r.positions).metricConformal.maxCoeff(), 1e-7) << t;
  }
}

TEST(InterpolateSpaceTest, CircularQuadNetStaysCircular) {
  const GeneratedMesh band = circularQuadBand(5, 16);
  const PolygonMesh mesh(band.positions, band.faces);
  const Index V = band.positions.rows();
  const std::vector<Pin> pins{
      {0, band.positions.row(0).transpose()},
      {5, band.positions.row(5).transpose()},
      {V - 3, band.positions.row(V - 3).transpose() + Vector3(0.2, 0.1, 0.3)}};
  const Positions target = deformed(mesh, pins, DeformMode::Amap);
  Interpolator interpolator(mesh, target);
  const double size = sizeOf(band.positions);
  EXPECT_LT(maxDistance(interpolator.at(1.0).positions, target), 1e-8 * size);
  for (double t : {0.5, 1.3}) {
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged) << t;
    const DeformationMeasures m = measureDeformation(mesh, r.positions);
    EXPECT_LT(m.polygonCrossRatio.maxCoeff(), 1e-7) << t;
    EXPECT_LT(m.concyclicity.maxCoeff(), 1e-7) << t;
  }
}

TEST(InterpolateSpaceTest, NearlyPlanarQuadsUseTheirOwnMaps) {
  // Quads a hair off their plane (as in real quad meshes): the map in the plane sees only
  // projections, so each face must get the map through all its vertices.
  GeneratedMesh grid = quadGrid(7, 6);
  std::mt19937 random(5);
  std::uniform_real_distribution<double> jitter(-0.03, 0.03);
  for (Index v = 0; v < grid.positions.rows(); ++v) {
    grid.positions(v, 0) += jitter(random);
    grid.positions(v, 1) += jitter(random);
    grid.positions(v, 2) =
        1e-4 * std::sin(7.0 * grid.positions(v, 0)) * std::cos(5.0 * grid.positions(v, 1));
  }
  const PolygonMesh mesh(grid.positions, grid.faces);
  const Index V = grid.positions.rows();
  const std::vector<Pin> pins{
      {0, grid.positions.row(0).transpose()},
      {7, grid.positions.row(7).transpose()},
      {V - 1, grid.positions.row(V - 1).transpose() + Vector3(0.1, 0.2, 0.3)}};
  const Positions target = deformed(mesh, pins, DeformMode::Amap);
  Interpolator interpolator(mesh, target);
  const InterpolationResult end = interpolator.at(1.0);
  ASSERT_TRUE(end.converged);
  EXPECT_LT(maxDistance(end.positions, target), 1e-8 * sizeOf(target));
  EXPECT_LE(end.iterations, 3);  // the prescription at t = 1 is consistent: nothing to fix
  const InterpolationResult half = interpolator.at(0.5);
  ASSERT_TRUE(half.converged);
  EXPECT_LT(measureDeformation(mesh, half.positions).polygonCrossRatio.maxCoeff(), 1e-7);
}

TEST(InterpolateSpaceTest, SpotPathIsContinuousAndEndsReproduced) {
  MOEBIUS_REQUIRE_SHARED();
  const GeneratedMesh spot = loadShared("spot.obj");
  const PolygonMesh mesh(spot.positions, spot.faces);
  const Positions target =
      deformed(mesh, readPins(testing::sharedCase("spot_pull.csv")), DeformMode::Amap);
  const double size = sizeOf(spot.positions);
  Interpolator interpolator(mesh, target);
  EXPECT_LT(maxDistance(interpolator.at(0.0).positions, spot.positions), 1e-8 * size);
  EXPECT_LT(maxDistance(interpolator.at(1.0).positions, target), 1e-8 * size);
  expectContinuousPath(mesh, interpolator, 8);
}

TEST(InterpolateSpaceTest, SpotMoebiusPairStaysMoebius) {
  MOEBIUS_REQUIRE_SHARED();
  const GeneratedMesh spot = loadShared("spot.obj");
  const PolygonMesh mesh(spot.positions, spot.faces);
  const Positions target = mapped(spot.positions, spaceMoebius);
  Interpolator interpolator(mesh, target);
  for (double t : {0.5, 1.5}) {
    const InterpolationResult r = interpolator.at(t);
    ASSERT_TRUE(r.converged) << t;
    const DeformationMeasures m = measureDeformation(mesh, r.positions);
    EXPECT_LT(m.metricConformal.maxCoeff(), 1e-7) << t;
    EXPECT_LT(m.intersectionAngle.maxCoeff(), 1e-7) << t;
  }
}

TEST(InterpolateTest, ResultsFollowAGlobalScaleOfBothPoses) {
  // No absolute epsilon anywhere: the same pair scaled by 1e-6 and 1e6 gives the scaled result.
  for (bool planar : {true, false}) {
    const GeneratedMesh m = planar ? disc(5) : uvSphere(8, 12);
    const PolygonMesh mesh(m.positions, m.faces);
    const Index V = m.positions.rows();
    const Vector3 shift = planar ? Vector3(0.3, 0.2, 0.0) : Vector3(0.3, 0.1, 0.4);
    const std::vector<Pin> pins{{0, m.positions.row(0).transpose()},
                                {V / 2, m.positions.row(V / 2).transpose()},
                                {V - 1, m.positions.row(V - 1).transpose() + shift}};
    const Positions target = deformed(mesh, pins, DeformMode::Amap);
    Interpolator reference(mesh, target);
    const InterpolationResult expected = reference.at(0.6);
    ASSERT_TRUE(expected.converged);
    for (double scale : {1e-6, 1e6}) {
      const Positions rest = m.positions * scale;
      const PolygonMesh scaled(rest, m.faces);
      Interpolator interpolator(scaled, Positions(target * scale));
      const InterpolationResult r = interpolator.at(0.6);
      ASSERT_TRUE(r.converged) << scale;
      EXPECT_LT(maxDistance(Positions(r.positions / scale), expected.positions),
                1e-8 * sizeOf(expected.positions))
          << planar << " " << scale;
    }
  }
}

TEST(InterpolateSpaceTest, BadPairsGetTheirErrors) {
  const GeneratedMesh band = circularQuadBand(3, 10);
  const PolygonMesh mesh(band.positions, band.faces);
  Positions bent = band.positions;
  bent(4, 2) += 0.07;
  EXPECT_THROW(Interpolator(mesh, bent), IncompatibleMeshesError);
  Positions collapsed = band.positions;
  collapsed.row(1) = collapsed.row(0);
  EXPECT_THROW(Interpolator(mesh, collapsed), IncompatibleMeshesError);
  InterpolationOptions bad;
  bad.maxIterations = 0;
  EXPECT_THROW(Interpolator(mesh, band.positions, bad), InvalidArgumentError);
}

}  // namespace
}  // namespace moebius
