// Planar deformation against the exact oracles of the implementation notes.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <random>

#include "../../native/src/deform_internal.h"
#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/measures.h"
#include "test_support.h"

namespace moebius {
namespace {

using testing::MoebiusMap;

Complex planar(const Positions& p, Index v) { return {p(v, 0), p(v, 1)}; }

struct NamedMesh {
  std::string name;
  GeneratedMesh mesh;
};

std::vector<NamedMesh> generatedPlanarMeshes() {
  return {{"grid", triangleGrid(8, 6, 2.0, 1.5)},
          {"disc", disc(6)},
          {"delaunay200", randomDelaunay(200, 1)},
          {"delaunay1500", randomDelaunay(1500, 2)},
          {"quads", quadGrid(7, 5)}};
}

// Three well-spread vertices: the extremes in x, and the one farthest from their line.
std::vector<Index> spreadVertices(const Positions& p) {
  Index a = 0, b = 0;
  for (Index v = 0; v < p.rows(); ++v) {
    if (p(v, 0) < p(a, 0)) a = v;
    if (p(v, 0) > p(b, 0)) b = v;
  }
  Index c = 0;
  double best = -1.0;
  for (Index v = 0; v < p.rows(); ++v) {
    const Complex d = (planar(p, v) - planar(p, a)) / (planar(p, b) - planar(p, a));
    if (std::abs(d.imag()) > best) {
      best = std::abs(d.imag());
      c = v;
    }
  }
  return {a, b, c};
}

double maxDistance(const Positions& a, const Positions& b) {
  return (a - b).rowwise().norm().maxCoeff();
}

DeformOptions withMode(DeformMode mode, double alphaInversion = -1.0) {
  DeformOptions options;
  options.mode = mode;
  options.alphaInversion = alphaInversion;
  return options;
}

// Woody-like pins: the vertices nearest two points by one corner stay, the two by the opposite
// corner rotate and move. Few pins on the boundary keep exact MC well posed (a whole pinned
// patch would over-constrain a conformal map).
std::vector<Pin> cornerPull(const Positions& p, Complex shift, Complex rotation) {
  auto nearest = [&](Complex at) {
    Index best = 0;
    for (Index v = 0; v < p.rows(); ++v) {
      if (std::abs(planar(p, v) - at) < std::abs(planar(p, best) - at)) best = v;
    }
    return best;
  };
  std::vector<Pin> pins;
  for (Complex at : {Complex(0.0, 0.0), Complex(0.2, 0.0)}) {
    const Index v = nearest(at);
    pins.push_back({v, p.row(v).transpose()});
  }
  for (Complex at : {Complex(1.0, 1.0), Complex(0.8, 1.0)}) {
    const Index v = nearest(at);
    const Complex w = Complex(1.0, 1.0) + rotation * (planar(p, v) - Complex(1.0, 1.0)) + shift;
    pins.push_back({v, Vector3(w.real(), w.imag(), p(v, 2))});
  }
  return pins;
}

// The Jacobians, and the curvatures (weighted Hessians) the sets provide for the SQP end phase;
// quads, so that the polygons' cross-ratio constraints are there too.
TEST(DeformPlanarTest, AnalyticJacobiansAndCurvaturesMatchFiniteDifferences) {
  const GeneratedMesh quads = quadGrid(3, 2);
  const PolygonMesh mesh(quads.positions, quads.faces);
  std::vector<Complex> z(mesh.numVertices());
  for (Index v = 0; v < mesh.numVertices(); ++v) z[v] = planar(quads.positions, v);
  detail::VertexRoles roles;
  roles.pinned.assign(mesh.numVertices(), 0);
  roles.frozen.assign(mesh.numVertices(), 0);
  std::mt19937 random(3);
  std::uniform_real_distribution<double> jitter(-0.5, 0.5);
  for (DeformMode mode :
       {DeformMode::Amap, DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    const LeastSquaresProblem problem = detail::makePlanarProblem(mesh, z, roles, mode, 0.3);
    Vector x(problem.layout.numVariables());
    for (Index i = 0; i < x.size(); ++i) x[i] = 1.0 + jitter(random);
    for (const auto* sets : {&problem.energies, &problem.constraints}) {
      for (const auto& set : *sets) {
        EXPECT_LT(jacobianError(*set, problem.layout, x), 1e-7);
        Vector weights(set->numBlocks() * set->residualsPerBlock());
        for (Index i = 0; i < weights.size(); ++i) weights[i] = jitter(random);
        Index provided = 0;
        EXPECT_LT(curvatureError(*set, problem.layout, x, weights, 1e-6, &provided), 1e-7);
        // Every planar set is linear, bilinear or quadratic: none is left to differences.
        EXPECT_EQ(provided, set->numBlocks());
      }
    }
  }
}

TEST(DeformPlanarTest, SimilarityPinsGiveTheSimilarityInEveryMode) {
  const Complex scale = std::polar(1.7, 0.9), shift(0.4, -2.0);
  for (const NamedMesh& named : generatedPlanarMeshes()) {
    const PolygonMesh mesh(named.mesh.positions, named.mesh.faces);
    Positions expected = mesh.positions();
    for (Index v = 0; v < mesh.numVertices(); ++v) {
      const Complex w = scale * planar(mesh.positions(), v) + shift;
      expected.row(v) = Vector3(w.real(), w.imag(), 0.0).transpose();
    }
    std::vector<Pin> pins;
    for (Index v : spreadVertices(mesh.positions())) {
      pins.push_back({v, expected.row(v).transpose()});
    }
    const double size = mesh.boundingBoxDiagonal() * std::abs(scale);
    for (DeformMode mode :
         {DeformMode::Amap, DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
      const DeformResult result = deform(mesh, pins, withMode(mode));
      ASSERT_TRUE(result.converged) << named.name;
      EXPECT_EQ(result.dimension, Dimension::Planar);
      EXPECT_LT(maxDistance(result.positions, expected), 1e-9 * size)
          << named.name << " mode " << static_cast<int>(mode);
    }
  }
}

TEST(DeformPlanarTest, WoodyMoebiusPinsGiveTheMoebiusMap) {
  MOEBIUS_REQUIRE_SHARED();
  const ObjMesh obj = readObj(testing::sharedMesh("woody.obj"));
  const PolygonMesh mesh(obj.positions, obj.faces);
  const std::vector<Pin> pins = readPins(testing::sharedCase("woody_moebius.csv"));
  ASSERT_EQ(pins.size(), 4u);
  const MoebiusMap map{
      planar(obj.positions, pins[0].vertex),    planar(obj.positions, pins[1].vertex),
      planar(obj.positions, pins[2].vertex),    {pins[0].target.x(), pins[0].target.y()},
      {pins[1].target.x(), pins[1].target.y()}, {pins[2].target.x(), pins[2].target.y()}};
  const Complex fourth = map(planar(obj.positions, pins[3].vertex));
  const double size = mesh.boundingBoxDiagonal();
  // The fourth pin confirms the file holds one Möbius map.
  ASSERT_LT(std::abs(fourth - Complex(pins[3].target.x(), pins[3].target.y())), 1e-6 * size);

  const DeformResult result = deform(mesh, pins, withMode(DeformMode::Amap, 0.0));
  ASSERT_TRUE(result.converged);
  double worst = 0.0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    worst = std::max(worst, std::abs(planar(result.positions, v) - map(planar(obj.positions, v))));
  }
  EXPECT_LT(worst, 1e-6 * size);
}

TEST(DeformPlanarTest, GeneratedMoebiusPinsGiveTheMoebiusMap) {
  const GeneratedMesh generated = randomDelaunay(800, 5);
  const PolygonMesh mesh(generated.positions, generated.faces);
  // z -> (a z + b) / (c z + d) with its pole well outside the unit square.
  const Complex a(1.0, 0.2), b(0.1, 0.0), c(0.35, -0.25), d(1.0, 0.1);
  auto map = [&](Complex z) { return (a * z + b) / (c * z + d); };
  std::vector<Pin> pins;
  for (Index v : {Index{0}, Index{1}, Index{2}, Index{3}}) {
    const Complex w = map(planar(generated.positions, v));
    pins.push_back({v, Vector3(w.real(), w.imag(), 0.0)});
  }
  const DeformResult result = deform(mesh, pins, withMode(DeformMode::Amap, 0.0));
  ASSERT_TRUE(result.converged);
  double worst = 0.0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    worst = std::max(worst,
                     std::abs(planar(result.positions, v) - map(planar(generated.positions, v))));
  }
  EXPECT_LT(worst, 1e-8 * mesh.boundingBoxDiagonal());
}

class WoodyPullTest : public ::testing::TestWithParam<DeformMode> {};

TEST_P(WoodyPullTest, PinsExactNoFlipsAndTheModeInvariantHolds) {
  MOEBIUS_REQUIRE_SHARED();
  const ObjMesh obj = readObj(testing::sharedMesh("woody.obj"));
  const PolygonMesh mesh(obj.positions, obj.faces);
  const std::vector<Pin> pins = readPins(testing::sharedCase("woody_pull.csv"));
  const DeformResult result = deform(mesh, pins, withMode(GetParam()));
  ASSERT_TRUE(result.converged);
  const double size = mesh.boundingBoxDiagonal();
  EXPECT_LT(maxPinError(result.positions, pins), 1e-9 * size);
  const DeformationMeasures measures = measureDeformation(mesh, result.positions);
  EXPECT_EQ(measures.flippedFaces, 0);
  if (GetParam() == DeformMode::MetricConformal) {
    EXPECT_LT(measures.metricConformal.maxCoeff(), 1e-7);
  }
  if (GetParam() == DeformMode::IntersectionAngle) {
    EXPECT_LT(measures.intersectionAngle.maxCoeff(), 1e-7);
  }
  // The pull is a real deformation, not a similarity.
  EXPECT_GT(measures.quasiconformal.maxCoeff(), 1.01);
}

TEST(DeformPlanarTest, ExactModesHoldOnGeneratedTriangleMeshes) {
  for (const GeneratedMesh& generated : {triangleGrid(12, 12), disc(8)}) {
    const PolygonMesh mesh(generated.positions, generated.faces);
    const std::vector<Pin> pins =
        cornerPull(generated.positions, Complex(0.2, 0.05), std::polar(1.0, 0.3));
    for (DeformMode mode : {DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
      const DeformResult result = deform(mesh, pins, withMode(mode));
      ASSERT_TRUE(result.converged);
      const DeformationMeasures measures = measureDeformation(mesh, result.positions);
      const double error = mode == DeformMode::MetricConformal
                               ? measures.metricConformal.maxCoeff()
                               : measures.intersectionAngle.maxCoeff();
      EXPECT_LT(error, 1e-7);
      EXPECT_EQ(measures.flippedFaces, 0);
    }
  }
}

// z -> (a z + b) / (c z + d) with its pole well outside the unit disc.
Complex moebiusImage(Complex z) {
  return (Complex(1.0, 0.2) * z + 0.1) / (Complex(0.35, -0.25) * z + Complex(1.0, 0.1));
}

// Pins on the four vertices of the flaps nearest (-0.6, 0) and (0.6, 0): two pinned triangles
// each, a closed loop of five pinned edges whose fifth MC and IAP condition the others imply.
// Targets: the Möbius image (which keeps every condition), rounded to float32 as Blender stores
// coordinates; `stretch` first scales the second flap along x about its centre (no Möbius image).
std::vector<Pin> pinnedFlaps(const PolygonMesh& mesh, double stretch = 1.0) {
  const Positions& p = mesh.positions();
  auto corners = [&](const Flap& f) { return std::array<Index, 4>{f.i, f.j, f.k, f.l}; };
  auto centre = [&](const Flap& f) {
    Complex sum = 0.0;
    for (Index v : corners(f)) sum += planar(p, v);
    return 0.25 * sum;
  };
  std::vector<Pin> pins;
  for (const Complex at : {Complex(-0.6, 0.0), Complex(0.6, 0.0)}) {
    const Flap* nearest = &mesh.interiorFlaps().front();
    for (const Flap& f : mesh.interiorFlaps()) {
      if (std::abs(centre(f) - at) < std::abs(centre(*nearest) - at)) nearest = &f;
    }
    const Complex middle = centre(*nearest);
    for (Index v : corners(*nearest)) {
      Complex z = planar(p, v);
      if (at.real() > 0.0) z = middle + Complex(stretch * (z - middle).real(), (z - middle).imag());
      const Complex w = moebiusImage(z);
      pins.push_back({v, Vector3(testing::toFloat32(w.real()), testing::toFloat32(w.imag()), 0.0)});
    }
  }
  return pins;
}

TEST(DeformPlanarTest, RoundedTargetsOfPinnedLoopsStillGiveExactModes) {
  const GeneratedMesh generated = disc(10);
  const PolygonMesh mesh(generated.positions, generated.faces);
  const std::vector<Pin> pins = pinnedFlaps(mesh);
  std::vector<char> pinned(mesh.numVertices(), 0);
  for (const Pin& pin : pins) pinned[pin.vertex] = 1;
  for (DeformMode mode : {DeformMode::MetricConformal, DeformMode::IntersectionAngle}) {
    const DeformResult result = deform(mesh, pins, withMode(mode));
    ASSERT_TRUE(result.converged) << failureMessage(result, 1e-10);
    EXPECT_LT(result.maxPinError, 1e-12);
    const DeformationMeasures measures = measureDeformation(mesh, result.positions);
    const Vector& error =
        mode == DeformMode::MetricConformal ? measures.metricConformal : measures.intersectionAngle;
    const auto& flaps = mesh.interiorFlaps();
    int free = 0;
    for (size_t e = 0; e < flaps.size(); ++e) {
      // Where two pins make a side, the error is the targets' round-off; elsewhere exact.
      const double bound = testing::hasPinnedSide(flaps[e], pinned) ? 1e-5 : 1e-9;
      free += bound < 1e-5;
      EXPECT_LT(error[static_cast<Index>(e)], bound) << "flap " << e;
    }
    EXPECT_GT(free, 100);
    double worst = 0.0;
    for (Index v = 0; v < mesh.numVertices(); ++v) {
      const Complex image = moebiusImage(planar(generated.positions, v));
      worst = std::max(worst, std::abs(planar(result.positions, v) - image));
    }
    EXPECT_LT(worst, 1e-4 * mesh.boundingBoxDiagonal());
  }
}

TEST(DeformPlanarTest, PinnedLoopsThatAreNoMoebiusImageStillFailExactMetric) {
  const GeneratedMesh generated = disc(6);
  const PolygonMesh mesh(generated.positions, generated.faces);
  DeformOptions options = withMode(DeformMode::MetricConformal);
  options.maxIterations = 80;
  const DeformResult result = deform(mesh, pinnedFlaps(mesh, 1.1), options);
  EXPECT_FALSE(result.converged);
  EXPECT_NE(failureMessage(result, options.tolerance).find("edge of vertices"), std::string::npos);
}

TEST(DeformPlanarTest, ADeformerKeepsTheConditionsItsCurrentTargetsNeed) {
  const GeneratedMesh generated = disc(6);
  const PolygonMesh mesh(generated.positions, generated.faces);
  const std::vector<Pin> rounded = pinnedFlaps(mesh);
  const std::vector<Pin> stretched = pinnedFlaps(mesh, 1.1);
  ASSERT_EQ(rounded.size(), stretched.size());
  DeformOptions options = withMode(DeformMode::MetricConformal);
  options.maxIterations = 80;
  auto targets = [](const std::vector<Pin>& pins) {
    std::vector<Vector3> t;
    for (const Pin& pin : pins) t.push_back(pin.target);
    return t;
  };
  Deformer deformer(mesh, rounded, options);
  EXPECT_TRUE(deformer.solve(targets(rounded)).converged);
  // Targets that are no Möbius image of the flap: its implied condition is kept again.
  EXPECT_FALSE(deformer.solve(targets(stretched)).converged);
  const DeformResult back = deformer.solve(targets(rounded));
  EXPECT_TRUE(back.converged);
  const DeformResult cold = deform(mesh, rounded, options);
  EXPECT_LT(maxDistance(back.positions, cold.positions), 1e-6 * mesh.boundingBoxDiagonal());
}

TEST(DeformPlanarTest, RoundedTargetsOfPinnedQuadsStillGiveOneMoebiusMapPerFace) {
  // Fully pinned quads moved rigidly: their cross-ratios are the targets' alone, off by the
  // float32 rounding, and count as kept; every other face keeps its cross-ratios exactly.
  const GeneratedMesh grid = quadGrid(12, 10, 1.2, 1.0);
  const PolygonMesh mesh(grid.positions, grid.faces);
  const std::vector<Pin> pins = testing::pinnedQuadBlocks(
      grid.positions, 0.1, Vector3(0.2, 0.5, 0.0), Vector3(1.0, 0.5, 0.0), 0.0);
  ASSERT_EQ(pins.size(), 18u);
  const DeformResult result = deform(mesh, pins, withMode(DeformMode::Amap));
  ASSERT_TRUE(result.converged) << failureMessage(result, 1e-10);
  const DeformationMeasures measures = measureDeformation(mesh, result.positions);
  testing::expectCrossRatiosKept(mesh, measures.polygonCrossRatio, pins, 1e-5, 1e-9);
}

// The right-hand sides of keptPinnedConditions read from a list.
std::function<double(size_t)> at(const std::vector<double>& values) {
  return [&values](size_t p) { return values[p]; };
}

// Conditions t_i + t_k = s on the edges of pinned vertices, as the exact stages see them.
TEST(KeptPinnedConditionsTest, OnlyClosedLoopsThatAlreadyHoldAreDropped) {
  detail::VertexRoles roles;
  roles.pinned.assign(6, 1);
  roles.frozen.assign(6, 0);
  roles.pinned[5] = 0;
  // Triangle 0-1-2 (an odd loop fixes t_0, t_1, t_2), then 1-3 and 2-3 close a second odd loop
  // (implied), 0-3 once more (implied), 3-5 has a free end.
  const std::vector<VertexPair> pairs = {{0, 1}, {1, 2}, {2, 0}, {1, 3}, {2, 3}, {0, 3}, {3, 5}};
  const std::vector<double> t = {0.1, -0.2, 0.3, 0.05};
  std::vector<double> values;
  for (const VertexPair& p : pairs) values.push_back(p.k == 5 ? 7.0 : t[p.i] + t[p.k]);
  EXPECT_EQ(detail::keptPinnedConditions(pairs, roles, at(values), 0.0, 1e-12),
            (std::vector<Index>{0, 1, 2, 3, 6}));
  // Contradicted beyond the tolerance: kept.
  values[5] += 1e-3;
  EXPECT_EQ(detail::keptPinnedConditions(pairs, roles, at(values), 0.0, 1e-4),
            (std::vector<Index>{0, 1, 2, 3, 5, 6}));
  // An even loop (square 0-1-3-2) implies its last side without fixing anything.
  const std::vector<VertexPair> square = {{0, 1}, {1, 3}, {3, 2}, {2, 0}};
  std::vector<double> squareValues;
  for (const VertexPair& p : square) squareValues.push_back(t[p.i] + t[p.k]);
  EXPECT_EQ(detail::keptPinnedConditions(square, roles, at(squareValues), 0.0, 1e-12),
            (std::vector<Index>{0, 1, 2}));
  // Angles count modulo the period: a condition off by pi holds.
  squareValues[3] += kPi;
  EXPECT_EQ(detail::keptPinnedConditions(square, roles, at(squareValues), kPi, 1e-12),
            (std::vector<Index>{0, 1, 2}));
  // A chain of pins as long as a big mesh, in the order that builds the deepest tree.
  const Index n = 2000001;
  detail::VertexRoles chainRoles;
  chainRoles.pinned.assign(n + 1, 1);
  chainRoles.frozen.assign(n + 1, 0);
  std::vector<VertexPair> chain;
  for (Index v = 0; v < n; ++v) chain.push_back({v + 1, v});
  chain.push_back({n, 0});  // closes an even loop: one condition follows from the others
  const std::vector<double> zeros(chain.size(), 0.0);
  EXPECT_EQ(detail::keptPinnedConditions(chain, chainRoles, at(zeros), 0.0, 1e-12).size(), n);
  // Without right-hand sides (no targets known) nothing is dropped.
  EXPECT_EQ(detail::keptPinnedConditions(square, roles, {}, 0.0, 1e-12),
            (std::vector<Index>{0, 1, 2, 3}));
  // A frozen end's reciprocal is fixed elsewhere: its edges are never dropped.
  roles.frozen[3] = 1;
  EXPECT_EQ(detail::keptPinnedConditions(square, roles, at(squareValues), kPi, 1e-12),
            (std::vector<Index>{0, 1, 2, 3}));
}

INSTANTIATE_TEST_SUITE_P(AllModes, WoodyPullTest,
                         ::testing::Values(DeformMode::Amap, DeformMode::MetricConformal,
                                           DeformMode::IntersectionAngle));

TEST(DeformPlanarTest, QuadFacesKeepEveryCrossRatio) {
  for (Index n : {4, 8, 12}) {
    const GeneratedMesh quads = quadGrid(n, n);
    const PolygonMesh mesh(quads.positions, quads.faces);
    const std::vector<Pin> pins =
        cornerPull(quads.positions, Complex(0.25, -0.1), std::polar(1.0, 0.4));
    const DeformResult result = deform(mesh, pins);
    ASSERT_TRUE(result.converged) << n;
    const DeformationMeasures measures = measureDeformation(mesh, result.positions);
    EXPECT_LT(measures.polygonCrossRatio.maxCoeff(), 1e-8) << n;
    EXPECT_GT(measures.quasiconformal.maxCoeff(), 1.01);
    EXPECT_LT(maxPinError(result.positions, pins), 1e-9);
  }
}

TEST(DeformPlanarTest, MixedPolygonsMoveOneMoebiusMapPerFace) {
  // A strip of a triangle, a quad, a pentagon and a hexagon sharing edges.
  Positions positions(11, 3);
  positions << 0, 0, 0, 1, 0, 0, 0.5, 1, 0,  //
      2, 0.1, 0, 1.6, 1.1, 0,                //
      3, 0, 0, 3.3, 0.8, 0, 2.6, 1.4, 0,     //
      4.2, 0.2, 0, 4.4, 1.2, 0, 3.6, 1.9, 0;
  PolygonList faces;
  faces.add({0, 1, 2});
  faces.add({1, 3, 4, 2});
  faces.add({3, 5, 6, 7, 4});
  faces.add({5, 8, 9, 10, 7, 6});
  const PolygonMesh mesh(positions, faces);
  std::vector<Pin> pins{{0, Vector3(0, 0, 0)}, {2, Vector3(0.5, 1, 0)}, {9, Vector3(4.9, 1.6, 0)}};
  const DeformResult result = deform(mesh, pins);
  ASSERT_TRUE(result.converged);
  const DeformationMeasures measures = measureDeformation(mesh, result.positions);
  EXPECT_LT(measures.polygonCrossRatio.maxCoeff(), 1e-8);
  EXPECT_LT(maxPinError(result.positions, pins), 1e-12);
}

TEST(DeformPlanarTest, UnpinnedComponentStaysAndSinglePinTranslates) {
  const GeneratedMesh a = triangleGrid(4, 4);
  Positions positions(3 * a.positions.rows() + 1, 3);
  PolygonList faces;
  const Index n = a.positions.rows();
  for (int copy = 0; copy < 3; ++copy) {
    positions.block(copy * n, 0, n, 3) = a.positions;
    positions.block(copy * n, 0, n, 1).array() += 2.0 * copy;
    for (Index f = 0; f < a.faces.size(); ++f) {
      std::vector<Index> polygon;
      for (Index c = 0; c < a.faces.degree(f); ++c)
        polygon.push_back(a.faces.vertex(f, c) + copy * n);
      faces.add(polygon);
    }
  }
  positions.row(3 * n) = Vector3(-5.0, 7.0, 0.0).transpose();  // used by no face
  const PolygonMesh mesh(positions, faces);
  ASSERT_EQ(mesh.numComponents(), 3);
  // Component 0 is deformed, component 1 has no pin, component 2 has one.
  std::vector<Pin> pins{{0, Vector3(0, 0, 0)}, {n - 1, Vector3(1.3, 1.2, 0)}};
  const Vector3 shift(0.2, -0.3, 0.0);
  pins.push_back({2 * n + 5, positions.row(2 * n + 5).transpose() + shift});
  for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
    const DeformResult result = deform(mesh, pins, withMode(mode));
    ASSERT_TRUE(result.converged);
    EXPECT_EQ(maxDistance(result.positions.middleRows(n, n), positions.middleRows(n, n)), 0.0);
    Positions moved = positions.middleRows(2 * n, n);
    moved.rowwise() += shift.transpose();
    EXPECT_LT(maxDistance(result.positions.middleRows(2 * n, n), moved), 1e-9);
    EXPECT_EQ(result.positions.row(3 * n), positions.row(3 * n));
  }
}

TEST(DeformPlanarTest, TiltedPlaneIsSolvedInItsOwnPlane) {
  const GeneratedMesh grid = triangleGrid(6, 6);
  const Eigen::Matrix3d rotation =
      (Eigen::AngleAxisd(0.7, Vector3(1, 2, 3).normalized())).toRotationMatrix();
  const Vector3 offset(3.0, -1.0, 2.0);
  Positions tilted = grid.positions;
  for (Index v = 0; v < tilted.rows(); ++v) {
    tilted.row(v) = (rotation * grid.positions.row(v).transpose() + offset).transpose();
  }
  const PolygonMesh mesh(tilted, grid.faces);
  // Rotate by 0.5 rad in the plane about vertex 0 and scale by 1.3: a similarity.
  auto image = [&](Index v) {
    const Complex z = Complex(grid.positions(v, 0), grid.positions(v, 1)) * std::polar(1.3, 0.5);
    return Vector3(rotation * Vector3(z.real(), z.imag(), 0.0) + offset);
  };
  std::vector<Pin> pins;
  for (Index v : spreadVertices(grid.positions)) pins.push_back({v, image(v)});
  const DeformResult result = deform(mesh, pins);
  ASSERT_TRUE(result.converged);
  double worst = 0.0;
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    worst = std::max(worst, (result.positions.row(v).transpose() - image(v)).norm());
  }
  EXPECT_LT(worst, 1e-9);
}

TEST(DeformPlanarTest, ScaledInputGivesTheScaledResult) {
  const GeneratedMesh grid = triangleGrid(10, 10);
  const std::vector<Pin> pins =
      cornerPull(grid.positions, Complex(0.2, 0.1), std::polar(1.0, -0.3));
  const PolygonMesh unit(grid.positions, grid.faces);
  for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
    const DeformResult reference = deform(unit, pins, withMode(mode));
    ASSERT_TRUE(reference.converged);
    for (double scale : {1e-6, 1e6}) {
      const PolygonMesh scaled(grid.positions * scale, grid.faces);
      std::vector<Pin> scaledPins = pins;
      for (Pin& pin : scaledPins) pin.target *= scale;
      const DeformResult result = deform(scaled, scaledPins, withMode(mode));
      ASSERT_TRUE(result.converged);
      EXPECT_LT(maxDistance(result.positions / scale, reference.positions),
                1e-8 * unit.boundingBoxDiagonal());
    }
  }
}

// Five pins of a disc moved at random: the exact MC stage's SQP end phase leaves the
// constraints (error above 1).
std::vector<Pin> randomDiscPull(const GeneratedMesh& generated) {
  const Index pinned[] = {34, 53, 33, 8, 59};
  const double offsets[][2] = {{0.3, -0.2}, {-0.25, 0.35}, {0.1, 0.4}, {-0.4, -0.1}, {0.2, 0.3}};
  std::vector<Pin> pins;
  for (int p = 0; p < 5; ++p) {
    Vector3 target = generated.positions.row(pinned[p]).transpose();
    target.x() += offsets[p][0];
    target.y() += offsets[p][1];
    pins.push_back({pinned[p], target});
  }
  return pins;
}

// The end phase of randomDiscPull gives up, and the path goes on from where the phase began,
// to its own end bit for bit, a few iterations later.
TEST(DeformPlanarTest, AnAbandonedEndPhaseLeavesThePathsEnd) {
  const GeneratedMesh generated = disc(4);
  const PolygonMesh mesh(generated.positions, generated.faces);
  const std::vector<Pin> pins = randomDiscPull(generated);
  DeformOptions options = withMode(DeformMode::MetricConformal);
  const DeformResult ended = deform(mesh, pins, options);
  options.endAtConstrainedMinimiser = false;
  const DeformResult path = deform(mesh, pins, options);
  ASSERT_TRUE(ended.converged && path.converged);
  EXPECT_TRUE(std::any_of(ended.history.begin(), ended.history.end(),
                          [](const IterationReport& it) { return it.kktAbandoned; }));
  EXPECT_GT(ended.iterations, path.iterations);
  EXPECT_EQ(ended.positions, path.positions);
}

// A budget that runs out while the end phase's steps are farther from the constraints than
// where it began gives back where it began (the best iterate so far); the next call goes on
// with the steps, to where one call without a budget ends, bit for bit.
TEST(DeformPlanarTest, ABudgetEndingInAWanderingEndPhaseGivesBackItsStart) {
  const GeneratedMesh generated = disc(4);
  const PolygonMesh mesh(generated.positions, generated.faces);
  const std::vector<Pin> pins = randomDiscPull(generated);
  DeformOptions options = withMode(DeformMode::MetricConformal);
  const DeformResult whole = deform(mesh, pins, options);
  ASSERT_TRUE(whole.converged);
  const auto& history = whole.history;
  const auto first = std::find_if(history.begin(), history.end(),
                                  [](const IterationReport& it) { return it.kkt; });
  ASSERT_NE(first, history.end());
  ASSERT_NE(first, history.begin());
  const double startError = std::prev(first)->constraintLInf;
  const auto wander = std::find_if(first, history.end(), [&](const IterationReport& it) {
    return it.kkt && !it.kktAbandoned && it.constraintLInf > 10.0 * startError;
  });
  ASSERT_NE(wander, history.end());

  options.maxIterations = std::prev(first)->iteration;
  const DeformResult start = deform(mesh, pins, options);
  Deformer deformer(mesh, pins, withMode(DeformMode::MetricConformal));
  SolveBudget budget;
  budget.maxIterations = wander->iteration;
  const DeformResult stopped = deformer.solve(budget);
  EXPECT_TRUE(stopped.budgetExhausted);
  EXPECT_FALSE(stopped.converged);
  EXPECT_EQ(stopped.positions, start.positions);
  EXPECT_EQ(stopped.maxConstraintError, start.maxConstraintError);
  EXPECT_GT(stopped.history.back().constraintLInf, 10.0 * stopped.maxConstraintError);

  const DeformResult resumed = deformer.solve();
  ASSERT_TRUE(resumed.converged);
  ASSERT_EQ(stopped.iterations + resumed.iterations, whole.iterations);
  EXPECT_EQ(resumed.positions, whole.positions);
  // The same steps, not only the same end (this phase gives up, which restores its start).
  for (size_t k = 0; k < resumed.history.size(); ++k) {
    const IterationReport& later = whole.history[k + stopped.iterations];
    EXPECT_EQ(resumed.history[k].constraintLInf, later.constraintLInf) << k;
    EXPECT_EQ(resumed.history[k].energy, later.energy) << k;
    EXPECT_EQ(resumed.history[k].stepLInf, later.stepLInf) << k;
  }
}

TEST(DeformPlanarTest, IterationLimitAndCancelReportHonestly) {
  const GeneratedMesh grid = triangleGrid(10, 10);
  const PolygonMesh mesh(grid.positions, grid.faces);
  const std::vector<Pin> pins =
      cornerPull(grid.positions, Complex(0.2, 0.1), std::polar(1.0, -0.3));
  DeformOptions options = withMode(DeformMode::MetricConformal);
  options.maxIterations = 2;
  const DeformResult limited = deform(mesh, pins, options);
  EXPECT_FALSE(limited.converged);
  EXPECT_LE(limited.iterations, 2);
  options.maxIterations = 200;
  int calls = 0;
  options.progress = [&](const IterationReport&) { return ++calls < 3; };
  const DeformResult cancelled = deform(mesh, pins, options);
  EXPECT_TRUE(cancelled.cancelled);
  EXPECT_FALSE(cancelled.converged);
  EXPECT_EQ(calls, 3);
}

TEST(DeformPlanarTest, CollapsedEdgesAreNeverReportedAsConverged) {
  // Two neighbours pinned to one point: every constraint can hold, but the shape is degenerate.
  const GeneratedMesh grid = triangleGrid(6, 6);
  const PolygonMesh mesh(grid.positions, grid.faces);
  const Vector3 point = grid.positions.row(15).transpose();
  const std::vector<Pin> pins{{15, point}, {16, point}, {0, grid.positions.row(0).transpose()}};
  for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
    const DeformResult result = deform(mesh, pins, withMode(mode));
    EXPECT_TRUE(result.degenerate);
    EXPECT_FALSE(result.converged);
    EXPECT_TRUE(result.positions.allFinite());
  }
}

std::string deformError(const PolygonMesh& mesh, const std::vector<Pin>& pins,
                        const DeformOptions& options = {}) {
  try {
    deform(mesh, pins, options);
  } catch (const Error& error) {
    return error.what();
  }
  return "";
}

TEST(DeformPlanarTest, BadPinsAndOptionsGetTheirOwnErrors) {
  const GeneratedMesh grid = triangleGrid(3, 3);
  Positions positions(grid.positions.rows() + 1, 3);
  positions << grid.positions, Eigen::RowVector3d(9, 9, 0);
  const PolygonMesh mesh(positions, grid.faces);
  const Index unused = positions.rows() - 1;
  const Vector3 here(0, 0, 0);
  EXPECT_THROW(deform(mesh, {{99, here}}), InvalidPinsError);
  EXPECT_EQ(deformError(mesh, {{99, here}}),
            "pin 0: vertex 99 is out of range (the mesh has 17 vertices)");
  EXPECT_EQ(deformError(mesh, {{-1, here}}),
            "pin 0: vertex -1 is out of range (the mesh has 17 vertices)");
  EXPECT_THROW(deform(mesh, {{1, Vector3(NAN, 0, 0)}}), InvalidPinsError);
  EXPECT_NE(deformError(mesh, {{0, here}, {1, Vector3(0, INFINITY, 0)}}).find("pin 1"),
            std::string::npos);
  EXPECT_NE(deformError(mesh, {{unused, here}}).find("not used by any face"), std::string::npos);
  EXPECT_NE(deformError(mesh, {{2, here}, {2, Vector3(1, 0, 0)}})
                .find("vertex 2 is pinned twice with different targets"),
            std::string::npos);
  EXPECT_EQ(validatePins(mesh, {{2, here}, {2, here}}).size(), 1u);

  DeformOptions planar;
  planar.dimension = Dimension::Planar;
  EXPECT_THROW(deform(mesh, {{0, Vector3(0, 0, 0.5)}}, planar), InvalidPinsError);
  // With dimension auto an off-plane target makes it a space solve: one pin translates.
  const DeformResult lifted = deform(mesh, {{0, Vector3(0, 0, 0.5)}});
  EXPECT_EQ(lifted.dimension, Dimension::Space);
  Positions expectedLift = positions;
  expectedLift.topRows(grid.positions.rows()).col(2).array() += 0.5;
  EXPECT_LT(maxDistance(lifted.positions, expectedLift), 1e-12);
  DeformOptions badIterations;
  badIterations.maxIterations = 0;
  EXPECT_THROW(deform(mesh, {{0, here}}, badIterations), InvalidArgumentError);
  DeformOptions badTolerance;
  badTolerance.tolerance = -1.0;
  EXPECT_THROW(deform(mesh, {{0, here}}, badTolerance), InvalidArgumentError);

  Positions bumped = grid.positions;
  bumped(5, 2) = 0.3;
  const PolygonMesh curved(bumped, grid.faces);
  EXPECT_THROW(deform(curved, {{0, here}}, planar), InvalidArgumentError);
  EXPECT_NE(deformError(curved, {{0, here}}, planar).find("vertex 5"), std::string::npos);
}

}  // namespace
}  // namespace moebius
