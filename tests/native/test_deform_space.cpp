// Quaternionic (3D) deformation against the exact oracles of the implementation notes.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <limits>
#include <random>

#include "../../native/src/deform_internal.h"
#include "moebius/algebra.h"
#include "moebius/deform.h"
#include "moebius/generate.h"
#include "moebius/measures.h"
#include "test_support.h"

namespace moebius {
namespace {

double maxDistance(const Positions& a, const Positions& b) {
  return (a - b).rowwise().norm().maxCoeff();
}

DeformOptions spaceOptions(DeformMode mode, SpaceSystem system, double alphaInversion = -1.0) {
  DeformOptions options;
  options.mode = mode;
  options.system = system;
  options.alphaInversion = alphaInversion;
  return options;
}

std::string systemName(SpaceSystem system) {
  return system == SpaceSystem::CornerVariables ? "cv" : "ed";
}

// Applies f to every row.
template <typename Map>
Positions mapped(const Positions& p, Map f) {
  Positions out(p.rows(), 3);
  for (Index v = 0; v < p.rows(); ++v) out.row(v) = f(Vector3(p.row(v).transpose())).transpose();
  return out;
}

// Four well-spread vertices: extremes along x and y and the farthest from their midpoint.
std::vector<Index> spreadVertices(const Positions& p) {
  Index minX = 0, maxX = 0, minY = 0, maxZ = 0;
  for (Index v = 0; v < p.rows(); ++v) {
    if (p(v, 0) < p(minX, 0)) minX = v;
    if (p(v, 0) > p(maxX, 0)) maxX = v;
    if (p(v, 1) < p(minY, 1)) minY = v;
    if (p(v, 2) > p(maxZ, 2)) maxZ = v;
  }
  return {minX, maxX, minY, maxZ};
}

std::vector<Pin> pinsAt(const std::vector<Index>& vertices, const Positions& targets) {
  std::vector<Pin> pins;
  for (Index v : vertices) pins.push_back({v, targets.row(v).transpose()});
  return pins;
}

Vector3 invert(const Vector3& p, const Vector3& centre, double radius) {
  const Vector3 d = p - centre;
  return centre + radius * radius * d / d.squaredNorm();
}

GeneratedMesh loadOrGenerate(const std::string& name) {
  const ObjMesh obj = readObj(testing::sharedMesh(name));
  return {obj.positions, obj.faces};
}

// The Jacobians, and the curvatures (weighted Hessians) the sets provide for the SQP end phase.
TEST(DeformSpaceTest, AnalyticJacobiansAndCurvaturesMatchFiniteDifferences) {
  // A hexagon, whose quadruples (v0, v1, v3, vm) only faces of five or more corners have.
  GeneratedMesh hexagon;
  hexagon.positions.resize(6, 3);
  for (Index v = 0; v < 6; ++v) {
    const double angle = 2.0 * kPi * v / 6.0;
    hexagon.positions.row(v) << std::cos(angle), std::sin(angle), 0.2 * (v % 2);
  }
  hexagon.faces.add({0, 1, 2, 3, 4, 5});
  for (const GeneratedMesh& generated : {uvSphere(3, 5), circularQuadBand(3, 5), hexagon}) {
    const PolygonMesh mesh(generated.positions, generated.faces);
    std::vector<Vector3> q(mesh.numVertices());
    for (Index v = 0; v < mesh.numVertices(); ++v) q[v] = generated.positions.row(v).transpose();
    detail::VertexRoles roles;
    roles.pinned.assign(mesh.numVertices(), 0);
    roles.frozen.assign(mesh.numVertices(), 0);
    std::mt19937 random(11);
    std::uniform_real_distribution<double> jitter(-0.5, 0.5);
    for (SpaceSystem system : {SpaceSystem::CornerVariables, SpaceSystem::EdgeDeviation}) {
      for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
        const LeastSquaresProblem problem =
            detail::makeSpaceProblem(mesh, q, roles, system, mode, 0.4);
        Vector x(problem.layout.numVariables());
        for (Index i = 0; i < x.size(); ++i) x[i] = 1.0 + jitter(random);
        // Positions: the rest shape (of unit size) crumpled by up to 1/8, not random points,
        // whose nearly collinear corners make the circle frame so steep that differences of
        // step 1e-6 erred by 2e-7 (falling as the step squared: the analytic one held).
        const Index reciprocals =
            system == SpaceSystem::EdgeDeviation ? mesh.numVertices() : mesh.numHalfedges();
        for (Index v = 0; v < mesh.numVertices(); ++v) {
          for (int c = 0; c < 3; ++c) {
            x[problem.layout.offset(reciprocals + v) + c] = q[v][c] + 0.25 * jitter(random);
          }
        }
        Index blocks = 0, provided = 0;
        for (const auto* sets : {&problem.energies, &problem.constraints}) {
          for (const auto& set : *sets) {
            EXPECT_LT(jacobianError(*set, problem.layout, x), 1e-7) << systemName(system);
            Vector weights(set->numBlocks() * set->residualsPerBlock());
            for (Index i = 0; i < weights.size(); ++i) weights[i] = jitter(random);
            Index count = 0;
            EXPECT_LT(curvatureError(*set, problem.layout, x, weights, 1e-6, &count), 1e-7)
                << systemName(system);
            blocks += set->numBlocks();
            provided += count;
          }
        }
        // Every set provides its curvature, polygons' cross-ratio constraints included: none is
        // left to the solver's differences.
        EXPECT_EQ(provided, blocks) << systemName(system);
      }
    }
  }
}

// Numerical rank: singular values above 1e-9 of the largest.
Index numericalRank(const Eigen::MatrixXd& m) {
  if (m.size() == 0) return 0;
  const Eigen::VectorXd sigma = Eigen::JacobiSVD<Eigen::MatrixXd>(m).singularValues();
  Index rank = 0;
  while (rank < sigma.size() && sigma[rank] > 1e-9 * sigma[0]) ++rank;
  return rank;
}

// The Möbius orbit of n generic points of space has codimension 3n - 10: the ED cross-ratio
// constraints of one n-gon (with their conjugators eliminated) must pin down exactly that many
// directions of the positions at rest, and 3n - 9 for concyclic polygons.
TEST(DeformSpaceTest, PolygonCrossRatioConstraintsHaveTheRankOfTheMoebiusQuotient) {
  std::mt19937 random(5);
  std::uniform_real_distribution<double> coordinate(-1.0, 1.0);
  for (bool circular : {false, true}) {
    for (Index n = 4; n <= 7; ++n) {
      for (int trial = 0; trial < 5; ++trial) {
        GeneratedMesh polygon;
        polygon.positions.resize(n, 3);
        for (Index v = 0; v < n; ++v) {
          if (circular) {
            // Random angles on a unit circle, in order, in a random plane of space.
            const double angle = 2.0 * kPi * (v + 0.8 * (coordinate(random) + 1) / 2) / n;
            polygon.positions.row(v) = Vector3(std::cos(angle), std::sin(angle), 0.0).transpose();
          } else {
            for (int c = 0; c < 3; ++c) polygon.positions(v, c) = coordinate(random);
          }
        }
        if (circular) {
          const Eigen::Matrix3d turn =
              Eigen::AngleAxisd(coordinate(random) * 3.0,
                                Vector3(coordinate(random), coordinate(random), 1.0).normalized())
                  .toRotationMatrix();
          polygon.positions = (polygon.positions * turn.transpose()).eval();
        }
        std::vector<Index> face(n);
        for (Index v = 0; v < n; ++v) face[v] = v;
        polygon.faces.add(face);
        const PolygonMesh mesh(polygon.positions, polygon.faces);
        std::vector<Vector3> q(n);
        for (Index v = 0; v < n; ++v) q[v] = polygon.positions.row(v).transpose();
        detail::VertexRoles roles;
        roles.pinned.assign(n, 0);
        roles.frozen.assign(n, 0);
        const LeastSquaresProblem problem = detail::makeSpaceProblem(
            mesh, q, roles, SpaceSystem::EdgeDeviation, DeformMode::Amap, 0.5);
        const VariableLayout& layout = problem.layout;
        // The rest pose: Y = 1, w = q, conjugators u = 1.
        Vector x = Vector::Zero(layout.numVariables());
        for (Index node = 0; node < layout.numNodes(); ++node) {
          if (node >= n && node < 2 * n) {
            x.segment<3>(layout.offset(node)) = q[node - n];
          } else {
            x[layout.offset(node)] = 1.0;
          }
        }
        // Columns: the positions (3n), then the conjugators; rows: every constraint.
        Index rows = 0;
        for (const auto& set : problem.constraints) {
          rows += set->numBlocks() * set->residualsPerBlock();
        }
        const Index wColumns = 3 * n, uColumns = layout.numVariables() - layout.offset(2 * n);
        auto constraintJacobian = [&](const Vector& at, double residualBound) {
          Eigen::MatrixXd jacobian = Eigen::MatrixXd::Zero(rows, wColumns + uColumns);
          Index row = 0;
          for (const auto& set : problem.constraints) {
            const int R = set->residualsPerBlock(), N = set->nodesPerBlock();
            std::vector<Index> nodes(N);
            for (Index b = 0; b < set->numBlocks(); ++b, row += R) {
              set->blockNodes(b, nodes.data());
              int width = 0;
              for (int c = 0; c < N; ++c) width += layout.nodeSize(nodes[c]);
              std::vector<double> residual(R), block(R * width);
              set->evaluate(b, at, residual.data(), block.data());
              int column = 0;
              for (int c = 0; c < N; ++c) {
                const int size = layout.nodeSize(nodes[c]);
                EXPECT_GE(nodes[c], n);  // no reciprocal in a polygon constraint
                const Index first = layout.offset(nodes[c]) - layout.offset(n);
                for (int r = 0; r < R; ++r) {
                  EXPECT_LE(std::abs(residual[r]), residualBound) << n;
                  for (int k = 0; k < size; ++k) {
                    jacobian(row + r, first + k) += block[r * width + column + k];
                  }
                }
                column += size;
              }
            }
          }
          return jacobian;
        };
        const Eigen::MatrixXd jacobian = constraintJacobian(x, 1e-12);
        // Directions of the positions the constraints allow, conjugators free: the codimension
        // is rank(J) - rank(J restricted to the conjugators).
        const Index codimension =
            numericalRank(jacobian) - numericalRank(jacobian.rightCols(uColumns));
        // Concyclic points have a 1-dimensional stabiliser (rotations about their circle), so
        // their orbit is 9-dimensional.
        EXPECT_EQ(codimension, 3 * n - (circular ? 9 : 10))
            << "n = " << n << " trial " << trial << (circular ? " circular" : "");
        if (!circular) continue;
        // A circular polygon's rows are exactly its orbit's codimension, with no conjugator, and
        // keep that rank off the circle (conjugated rows of a concyclic quadruple gain one there,
        // whose multiplier no step determines), well-conditioned.
        EXPECT_EQ(rows, 3 * n - 9) << "n = " << n;
        EXPECT_EQ(uColumns, 0) << "n = " << n;
        Vector off = x;
        for (Index v = 0; v < n; ++v) {
          for (int c = 0; c < 3; ++c) off[layout.offset(n + v) + c] += 1e-3 * coordinate(random);
        }
        const Eigen::VectorXd sigma =
            Eigen::JacobiSVD<Eigen::MatrixXd>(constraintJacobian(off, 1e-1)).singularValues();
        EXPECT_GT(sigma[sigma.size() - 1], 1e-3 * sigma[0]) << "n = " << n << " trial " << trial;
      }
    }
  }
}

TEST(DeformSpaceTest, SimilarityPinsGiveTheSimilarity) {
  const Eigen::Matrix3d rotation =
      Eigen::AngleAxisd(0.8, Vector3(0.3, -1.0, 0.5).normalized()).toRotationMatrix();
  const double scale = 1.4;
  const Vector3 shift(0.3, -0.2, 1.1);
  std::vector<std::pair<std::string, GeneratedMesh>> meshes{{"sphere", uvSphere(8, 12)},
                                                            {"band", circularQuadBand(5, 12)}};
  if (testing::haveShared()) meshes.push_back({"suzanne", loadOrGenerate("suzanne.obj")});
  for (const auto& [name, generated] : meshes) {
    const PolygonMesh mesh(generated.positions, generated.faces);
    const Positions expected = mapped(generated.positions, [&](const Vector3& p) {
      return Vector3(scale * rotation * p + shift);
    });
    // Four spread pins on every component (Blender's Suzanne has separate eyes).
    std::vector<Pin> pins;
    for (Index c = 0; c < mesh.numComponents(); ++c) {
      std::vector<Index> members;
      for (Index v = 0; v < mesh.numVertices(); ++v) {
        if (mesh.vertexComponent(v) == c) members.push_back(v);
      }
      Positions part(members.size(), 3);
      for (size_t m = 0; m < members.size(); ++m) part.row(m) = generated.positions.row(members[m]);
      for (Index local : spreadVertices(part)) {
        pins.push_back({members[local], expected.row(members[local]).transpose()});
      }
    }
    for (SpaceSystem system : {SpaceSystem::CornerVariables, SpaceSystem::EdgeDeviation}) {
      for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
        const DeformResult result = deform(mesh, pins, spaceOptions(mode, system));
        ASSERT_TRUE(result.converged) << name << " " << systemName(system);
        EXPECT_EQ(result.dimension, Dimension::Space);
        EXPECT_EQ(result.system, system);
        EXPECT_LT(maxDistance(result.positions, expected),
                  1e-8 * scale * mesh.boundingBoxDiagonal())
            << name << " " << systemName(system) << " mode " << static_cast<int>(mode);
      }
    }
  }
}

// Two inversions in spheres and a similarity: an orientation-preserving Möbius map.
Vector3 orientationPreservingMoebius(const Vector3& p) {
  const Vector3 once = invert(p, Vector3(2.1, 0.4, -0.3), 1.7);
  const Vector3 twice = invert(once, Vector3(-0.5, 2.4, 0.9), 2.2);
  return 0.8 * twice + Vector3(0.1, 0.2, -0.4);
}

TEST(DeformSpaceTest, MoebiusPinsGiveTheMoebiusMapOnSpot) {
  MOEBIUS_REQUIRE_SHARED();
  const GeneratedMesh spot = loadOrGenerate("spot.obj");
  const PolygonMesh mesh(spot.positions, spot.faces);
  const Positions expected = mapped(spot.positions, orientationPreservingMoebius);
  std::vector<Index> vertices = spreadVertices(spot.positions);
  vertices.push_back(spot.positions.rows() / 2);
  const std::vector<Pin> pins = pinsAt(vertices, expected);
  Vector3 lower = expected.colwise().minCoeff(), upper = expected.colwise().maxCoeff();
  const double size = (upper - lower).norm();
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    const DeformResult result = deform(mesh, pins, spaceOptions(DeformMode::Amap, system, 0.0));
    ASSERT_TRUE(result.converged) << systemName(system);
    EXPECT_LT(maxDistance(result.positions, expected), 1e-6 * size) << systemName(system);
  }
}

TEST(DeformSpaceTest, GeneratedMoebiusPinsGiveTheMoebiusMap) {
  const GeneratedMesh sphere = uvSphere(10, 16);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Positions expected = mapped(sphere.positions, orientationPreservingMoebius);
  const std::vector<Pin> pins = pinsAt({0, 7, 40, 95, 130}, expected);
  const double size = (expected.colwise().maxCoeff() - expected.colwise().minCoeff()).norm();
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    const DeformResult result = deform(mesh, pins, spaceOptions(DeformMode::Amap, system, 0.0));
    ASSERT_TRUE(result.converged);
    EXPECT_LT(maxDistance(result.positions, expected), 1e-6 * size) << systemName(system);
  }
}

// A circular net's circle rows (ED) fix the direction of vec cr in the frame, which Möbius maps
// other than similarities turn: they must still take the map, also where faces are circular only
// to round-off. The map stretches the band 30-fold, which CV from the rest shape missed by 0.31
// of the size before its relaxed start. Pins on no common circle, which would leave the map free
// to turn about it.
TEST(DeformSpaceTest, MoebiusPinsGiveTheMoebiusMapOnCircularNets) {
  // Rough to 0, 1e-13, 1e-10 and 3e-9 of the size: the last two are too far from circular for the
  // circle rows (with the looser 1e-8 of an earlier threshold, 3e-9 missed the map by 4e-6 and
  // MC did not converge).
  for (double roughness : {0.0, 1e-13, 1e-10, 3e-9}) {
    GeneratedMesh band = circularQuadBand(6, 16);
    std::mt19937 random(3);
    std::uniform_real_distribution<double> offset(-1.0, 1.0);
    for (Index i = 0; i < band.positions.size(); ++i) {
      band.positions.data()[i] += roughness * offset(random);
    }
    const PolygonMesh mesh(band.positions, band.faces);
    const Positions expected = mapped(band.positions, orientationPreservingMoebius);
    const std::vector<Pin> pins = pinsAt({0, 17, 40, 48, 70, 95}, expected);
    const double size = (expected.colwise().maxCoeff() - expected.colwise().minCoeff()).norm();
    for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
      for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
        const DeformResult result = deform(mesh, pins, spaceOptions(mode, system, 0.0));
        SCOPED_TRACE(::testing::Message() << systemName(system) << " roughness " << roughness
                                          << " mode " << static_cast<int>(mode));
        ASSERT_TRUE(result.converged);
        EXPECT_LT(result.maxConstraintError, 1e-10);
        EXPECT_LT(maxDistance(result.positions, expected), 1e-6 * size);
      }
    }
  }
}

TEST(DeformSpaceTest, SingleInversionIsNotClaimedAsAMoebiusImage) {
  // One inversion reverses orientation: one reciprocal per vertex (or corner) cannot write it,
  // so AMAP meets the pins but keeps a clearly non-zero energy and does not return the image.
  // Not on a sphere's vertices: on a sphere S an inversion equals itself composed with the
  // inversion in S (the identity there), an orientation-preserving map, so an ellipsoid.
  GeneratedMesh sphere = uvSphere(10, 16);
  sphere.positions.col(1) *= 0.7;
  sphere.positions.col(2) *= 1.3;
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Positions inverted = mapped(
      sphere.positions, [](const Vector3& p) { return invert(p, Vector3(2.5, 0.3, 0.2), 2.0); });
  const std::vector<Pin> pins = pinsAt({0, 7, 40, 95, 130}, inverted);
  const double size = (inverted.colwise().maxCoeff() - inverted.colwise().minCoeff()).norm();
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    const DeformResult result = deform(mesh, pins, spaceOptions(DeformMode::Amap, system, 0.0));
    EXPECT_TRUE(result.positions.allFinite());
    EXPECT_LT(maxPinError(result.positions, pins), 1e-9 * size);
    EXPECT_GT(result.energy, 1e-6) << systemName(system);
    EXPECT_GT(maxDistance(result.positions, inverted), 1e-3 * size) << systemName(system);
  }
}

TEST(DeformSpaceTest, RoundedTargetsOfPinnedLoopsStillGiveExactMetric) {
  // An ellipsoid, and the four vertices of two far-apart flaps pinned to their image under a
  // Möbius map of space, rounded to float32: each flap is a closed loop of five pinned edges,
  // one of whose MC conditions the others imply (and the rounding contradicts). ED drops that
  // condition, CV scales the pinned pairs' targets to consistent moduli.
  GeneratedMesh sphere = uvSphere(12, 18);
  sphere.positions.col(1) *= 0.7;
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Positions expected = mapped(sphere.positions, testing::spaceMoebius);
  const auto& flaps = mesh.interiorFlaps();
  std::vector<char> pinned(mesh.numVertices(), 0);
  std::vector<Pin> pins;
  for (const Flap* f : {&flaps[flaps.size() / 3], &flaps[2 * flaps.size() / 3]}) {
    for (Index v : {f->i, f->j, f->k, f->l}) {
      const Vector3 t = expected.row(v).transpose();
      pins.push_back({v, Vector3(testing::toFloat32(t.x()), testing::toFloat32(t.y()),
                                 testing::toFloat32(t.z()))});
      pinned[v] = 1;
    }
  }
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    SCOPED_TRACE(systemName(system));
    const DeformResult result =
        deform(mesh, pins, spaceOptions(DeformMode::MetricConformal, system));
    ASSERT_TRUE(result.converged) << failureMessage(result, 1e-10);
    const DeformationMeasures measures = measureDeformation(mesh, result.positions);
    int free = 0;
    for (size_t e = 0; e < flaps.size(); ++e) {
      const bool pinnedSide = testing::hasPinnedSide(flaps[e], pinned);
      // Where two pins make a side, the error is the targets' round-off; elsewhere exact.
      EXPECT_LT(measures.metricConformal[static_cast<Index>(e)], pinnedSide ? 1e-5 : 1e-9)
          << "flap " << e;
      free += !pinnedSide;
    }
    EXPECT_GT(free, 100);
    EXPECT_EQ(maxPinError(result.positions, pins), 0.0);
    // ED finds the Möbius image; CV, from its identity start, another MC deformation of these
    // eight pins (also with exact targets and no inversion term).
    if (system == SpaceSystem::EdgeDeviation) {
      EXPECT_LT(maxDistance(result.positions, expected), 1e-4 * testing::sizeOf(expected));
    }
  }
  // One flap stretched by 1% along x (no Möbius image of the rest flap): a real contradiction of
  // the pinned lengths, which neither system may fit away.
  std::vector<Pin> stretched = pins;
  const Vector3 centre = stretched[0].target;
  for (size_t p = 0; p < 4; ++p) {
    stretched[p].target.x() = centre.x() + 1.01 * (stretched[p].target.x() - centre.x());
  }
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    DeformOptions options = spaceOptions(DeformMode::MetricConformal, system);
    options.maxIterations = 80;
    EXPECT_FALSE(deform(mesh, stretched, options).converged) << systemName(system);
  }
  // A CV deformer fits the pins of its current targets: rounded, stretched, rounded again.
  auto targets = [](const std::vector<Pin>& list) {
    std::vector<Vector3> t;
    for (const Pin& pin : list) t.push_back(pin.target);
    return t;
  };
  DeformOptions options = spaceOptions(DeformMode::MetricConformal, SpaceSystem::CornerVariables);
  options.maxIterations = 80;
  Deformer deformer(mesh, stretched, options);
  EXPECT_FALSE(deformer.solve(targets(stretched)).converged);
  const DeformResult back = deformer.solve(targets(pins));
  ASSERT_TRUE(back.converged) << failureMessage(back, 1e-10);
  EXPECT_EQ(maxPinError(back.positions, pins), 0.0);
  EXPECT_LT(measureDeformation(mesh, back.positions).metricConformal.maxCoeff(), 1e-5);
}

TEST(DeformSpaceTest, RoundedTargetsOfPinnedQuadsStillGiveOneMoebiusMapPerFace) {
  // A bumpy quad grid with two blocks of four fully pinned quads, the second turned and lifted
  // rigidly, targets rounded to float32: ED counts those quads' cross-ratios, which only the
  // targets decide, as kept to their round-off, CV fits their Möbius maps to the targets; every
  // other face keeps its cross-ratios.
  GeneratedMesh grid = quadGrid(12, 10, 1.2, 1.0);
  for (Index v = 0; v < grid.positions.rows(); ++v) {
    grid.positions(v, 2) =
        0.15 * std::sin(3.0 * grid.positions(v, 0)) * std::cos(2.0 * grid.positions(v, 1));
  }
  const PolygonMesh mesh(grid.positions, grid.faces);
  const Vector3 first = grid.positions.row(5 * 13 + 2).transpose();
  const Vector3 second = grid.positions.row(5 * 13 + 10).transpose();
  const std::vector<Pin> pins = testing::pinnedQuadBlocks(grid.positions, 0.1, first, second, 0.05);
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    const DeformResult result = deform(mesh, pins, spaceOptions(DeformMode::Amap, system));
    ASSERT_TRUE(result.converged) << systemName(system) << ": " << failureMessage(result, 1e-10);
    const DeformationMeasures measures = measureDeformation(mesh, result.positions);
    testing::expectCrossRatiosKept(mesh, measures.polygonCrossRatio, pins, 1e-5, 1e-9);
  }
  // Stretched along x (no Möbius image of the rest quads): a real contradiction, reported.
  std::vector<Pin> stretched = pins;
  const Vector3 centre = stretched.back().target;
  for (size_t p = stretched.size() / 2; p < stretched.size(); ++p) {
    stretched[p].target.x() = centre.x() + 1.1 * (stretched[p].target.x() - centre.x());
  }
  DeformOptions options = spaceOptions(DeformMode::Amap, SpaceSystem::CornerVariables);
  options.maxIterations = 60;
  EXPECT_FALSE(deform(mesh, stretched, options).converged);
}

class SharedMetricConformalTest
    : public ::testing::TestWithParam<std::tuple<std::string, std::string, SpaceSystem>> {};

TEST_P(SharedMetricConformalTest, EveryInteriorEdgeKeepsItsLengthCrossRatio) {
  MOEBIUS_REQUIRE_SHARED();
  const auto& [meshName, caseName, system] = GetParam();
  const GeneratedMesh loaded = loadOrGenerate(meshName);
  const PolygonMesh mesh(loaded.positions, loaded.faces);
  const std::vector<Pin> pins = readPins(testing::sharedCase(caseName));
  // The pins alone can break MC: targets rounded to 6 decimals change the length cross-ratio of
  // flaps whose four vertices are all pinned (cow_twist: 4.45e-8), the best any solver can reach
  // there. Closed loops of pinned edges make the rounding contradict the exact conditions: ED
  // drops the pinned edges' conditions the others imply (keptPinnedConditions), CV scales the
  // pinned pairs' targets to consistent moduli (pinnedPairScales). Both converge at the default
  // tolerance, exact on every flap without a side between two pins.
  std::vector<char> pinned(mesh.numVertices(), 0);
  for (const Pin& pin : pins) pinned[pin.vertex] = 1;
  const DeformResult result = deform(mesh, pins, spaceOptions(DeformMode::MetricConformal, system));
  ASSERT_TRUE(result.converged) << failureMessage(result, 1e-10);
  const DeformationMeasures measures = measureDeformation(mesh, result.positions);
  EXPECT_LT(measures.metricConformal.maxCoeff(), 1e-7);
  const auto& flaps = mesh.interiorFlaps();
  for (size_t e = 0; e < flaps.size(); ++e) {
    if (!testing::hasPinnedSide(flaps[e], pinned)) {
      EXPECT_LT(measures.metricConformal[static_cast<Index>(e)], 1e-9) << "flap " << e;
    }
  }
  EXPECT_LT(maxPinError(result.positions, pins), 1e-9 * mesh.boundingBoxDiagonal());
  EXPECT_GT(measures.quasiconformal.maxCoeff(), 1.01);  // a real deformation
  // It ends at the constrained minimiser by Newton steps on the Lagrangian: once the first
  // step (Gauss-Newton) has given the multipliers and the iterates are near the constraints (an
  // error below 1e-4 before the step that precedes), each step from the third on is below a
  // tenth of the one before (quadratic convergence) until round-off, which the phase's last step
  // no longer reaches (it ends where the next would be below round-off). Before the curvature
  // dropped the penalty's own term C Hess C the curved matrices of spot's ED MC did not factorise
  // and its steps fell by 0.65 to 0.8. ED's phase begins at 3e-2 (kEdgeKktStart), where its first
  // steps on spot do not shrink yet.
  std::vector<double> steps;
  // The first step taken from an iterate within 1e-4 of the constraints.
  size_t near = std::numeric_limits<size_t>::max();
  for (size_t i = 0; i < result.history.size(); ++i) {
    if (!result.history[i].kkt) continue;
    const bool fromNear = i > 0 && result.history[i - 1].constraintLInf <= 1e-4;
    if (fromNear && near > steps.size()) near = steps.size();
    steps.push_back(result.history[i].stepLInf);
  }
  ASSERT_FALSE(steps.empty());
  EXPECT_TRUE(result.history.back().kkt);
  ASSERT_LT(near, steps.size()) << "no end-phase step from near the constraints";
  // Round-off's floor relative to the first step from near the constraints: the phase's first
  // steps, 2e-2 away, are a hundred times longer on spot.
  int compared = 0;
  for (size_t k = std::max<size_t>(2, near + 1); k < steps.size(); ++k) {
    if (steps[k - 1] < 1e-8 * steps[near]) break;
    EXPECT_LT(steps[k], 0.1 * steps[k - 1]) << "end-phase step " << k;
    ++compared;
  }
  EXPECT_GE(compared, 2) << "too few end-phase steps near the minimiser to see their rate";
}

INSTANTIATE_TEST_SUITE_P(
    SpotAndCow, SharedMetricConformalTest,
    ::testing::Values(std::make_tuple("spot.obj", "spot_pull.csv", SpaceSystem::EdgeDeviation),
                      std::make_tuple("spot.obj", "spot_pull.csv", SpaceSystem::CornerVariables),
                      std::make_tuple("cow.obj", "cow_twist.csv", SpaceSystem::EdgeDeviation),
                      std::make_tuple("cow.obj", "cow_twist.csv", SpaceSystem::CornerVariables)));

// Pins: the vertices nearest two low points stay, the two nearest the top move sideways.
std::vector<Pin> bandPull(const Positions& p) {
  auto nearest = [&](const Vector3& at) {
    Index best = 0;
    for (Index v = 0; v < p.rows(); ++v) {
      if ((p.row(v).transpose() - at).norm() < (p.row(best).transpose() - at).norm()) best = v;
    }
    return best;
  };
  const Vector3 lower = p.colwise().minCoeff(), upper = p.colwise().maxCoeff();
  std::vector<Pin> pins;
  for (const Vector3& at : {lower, Vector3(upper.x(), lower.y(), lower.z())}) {
    const Index v = nearest(at);
    pins.push_back({v, p.row(v).transpose()});
  }
  const Vector3 move = 0.15 * (upper - lower).norm() * Vector3(0.6, 0.8, 0.0);
  for (const Vector3& at : {upper, Vector3(lower.x(), upper.y(), upper.z())}) {
    const Index v = nearest(at);
    pins.push_back({v, p.row(v).transpose() + move});
  }
  return pins;
}

// Both systems keep every quad of a circular net circular and one Möbius image, in AMAP and in
// exact MC.
TEST(DeformSpaceTest, CircularQuadMeshStaysCircular) {
  const GeneratedMesh band = circularQuadBand(8, 24);
  const PolygonMesh mesh(band.positions, band.faces);
  ASSERT_LT(faceConcyclicity(mesh, band.positions).maxCoeff(), 1e-12);
  const std::vector<Pin> pins = bandPull(band.positions);
  for (SpaceSystem system :
       {SpaceSystem::Auto, SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
      const std::string label =
          (system == SpaceSystem::Auto ? std::string("auto") : systemName(system)) + " mode " +
          std::to_string(static_cast<int>(mode));
      const DeformResult result = deform(mesh, pins, spaceOptions(mode, system));
      ASSERT_TRUE(result.converged) << label;
      // Auto keeps CV for polygon meshes: ED does not converge on beast_pull (see deform.h).
      EXPECT_EQ(result.system, system == SpaceSystem::Auto ? SpaceSystem::CornerVariables : system)
          << label;
      const DeformationMeasures measures = measureDeformation(mesh, result.positions);
      EXPECT_LT(measures.concyclicity.maxCoeff(), 1e-8) << label;
      EXPECT_LT(measures.polygonCrossRatio.maxCoeff(), 1e-7) << label;
      EXPECT_GT(measures.quasiconformal.maxCoeff(), 1.01) << label;
      EXPECT_LT(maxPinError(result.positions, pins), 1e-9 * mesh.boundingBoxDiagonal()) << label;
      if (mode == DeformMode::MetricConformal) {
        EXPECT_LT(measures.metricConformal.maxCoeff(), 1e-7) << label;
      }
    }
  }
}

// ED on a net whose quads are circular but those at a few vertices moved off their circles: the
// circle frame's rows and the conjugated ones side by side, every face one Möbius image.
TEST(DeformSpaceTest, CircularAndGeneralQuadsMixInTheEdgeSystem) {
  GeneratedMesh band = circularQuadBand(8, 24);
  const double edge = (band.positions.row(1) - band.positions.row(0)).norm();
  const std::vector<Index> moved{40, 99, 130};
  for (Index v : moved) band.positions.row(v) += 0.1 * edge * Vector3(0.3, -0.5, 0.8).transpose();
  const PolygonMesh mesh(band.positions, band.faces);
  const Vector rest = faceConcyclicity(mesh, band.positions);
  ASSERT_GT(rest.maxCoeff(), 1e-4);
  const std::vector<Pin> pins = bandPull(band.positions);
  for (DeformMode mode : {DeformMode::Amap, DeformMode::MetricConformal}) {
    const DeformResult result = deform(mesh, pins, spaceOptions(mode, SpaceSystem::EdgeDeviation));
    ASSERT_TRUE(result.converged) << static_cast<int>(mode);
    const DeformationMeasures measures = measureDeformation(mesh, result.positions);
    EXPECT_LT(measures.polygonCrossRatio.maxCoeff(), 1e-7) << static_cast<int>(mode);
    for (Index f = 0; f < mesh.numFaces(); ++f) {
      if (rest[f] < 1e-12) EXPECT_LT(measures.concyclicity[f], 1e-8) << f;
    }
    EXPECT_LT(maxPinError(result.positions, pins), 1e-9 * mesh.boundingBoxDiagonal());
  }
}

TEST(DeformSpaceTest, BeastPullKeepsEveryPolygonsCrossRatiosInARegion) {
  MOEBIUS_REQUIRE_SHARED();
  const GeneratedMesh beast = loadOrGenerate("beast.obj");
  const PolygonMesh mesh(beast.positions, beast.faces);
  const std::vector<Pin> pins = readPins(testing::sharedCase("beast_pull.csv"));
  // The head moves by 8 % of the size: the region must be wide enough to absorb that.
  for (DeformMode mode : {DeformMode::Amap}) {
    DeformOptions options = spaceOptions(mode, SpaceSystem::Auto);
    options.regionRings = 30;
    const DeformResult result = deform(mesh, pins, options);
    ASSERT_TRUE(result.converged);
    const DeformationMeasures measures = measureDeformation(mesh, result.positions);
    EXPECT_LT(measures.polygonCrossRatio.maxCoeff(), 1e-7);
    EXPECT_LT(maxPinError(result.positions, pins), 1e-9 * mesh.boundingBoxDiagonal());
    EXPECT_GT(maxDistance(result.positions, beast.positions), 1e-3 * mesh.boundingBoxDiagonal());
  }
}

// Suzanne (quads and triangles, three components, eye holes), CV exact MC with a small pull:
// its constraints are met from about iteration 45 at alpha 1e-10, where the energy no longer
// weighs and the steps only polish the constraints along ill-conditioned directions, 1 % shorter
// each: the solve used to run out of its 200 iterations there without counting as converged.
TEST(DeformSpaceTest, SuzanneMetricConformalConvergesOnceTheEnergyIsFrozen) {
  MOEBIUS_REQUIRE_SHARED();
  const GeneratedMesh suzanne = loadOrGenerate("suzanne.obj");
  const PolygonMesh mesh(suzanne.positions, suzanne.faces);
  const Positions& rest = suzanne.positions;
  Index lowest = 0, highest = 0, rightmost = 0;
  for (Index v = 1; v < rest.rows(); ++v) {
    if (rest(v, 2) < rest(lowest, 2)) lowest = v;
    if (rest(v, 2) > rest(highest, 2)) highest = v;
    if (rest(v, 0) > rest(rightmost, 0)) rightmost = v;
  }
  const double size = mesh.boundingBoxDiagonal();
  std::vector<Pin> pins = {
      {lowest, rest.row(lowest).transpose()},
      {highest, rest.row(highest).transpose() + Vector3(0.015 * size, 0.0, 0.01 * size)},
      {rightmost, rest.row(rightmost).transpose()}};
  const DeformResult result =
      deform(mesh, pins, spaceOptions(DeformMode::MetricConformal, SpaceSystem::Auto));
  ASSERT_TRUE(result.converged) << result.iterations << " iterations, constraint error "
                                << result.maxConstraintError;
  EXPECT_EQ(result.system, SpaceSystem::CornerVariables);
  EXPECT_LT(result.iterations, 100);
  const DeformationMeasures measures = measureDeformation(mesh, result.positions);
  EXPECT_LT(measures.metricConformal.maxCoeff(), 1e-7);
  EXPECT_LT(measures.polygonCrossRatio.maxCoeff(), 1e-7);
  EXPECT_LT(maxPinError(result.positions, pins), 1e-9 * size);
}

TEST(DeformSpaceTest, RegionSolveLeavesTheRestExactlyInPlace) {
  const GeneratedMesh sphere = uvSphere(16, 24);
  const PolygonMesh mesh(sphere.positions, sphere.faces);
  const Index handle = 100;
  const std::vector<Pin> pins{
      {handle, sphere.positions.row(handle).transpose() + Vector3(0.1, 0.05, 0.0)},
      {handle + 1, sphere.positions.row(handle + 1).transpose()},
      {handle + 24, sphere.positions.row(handle + 24).transpose()}};
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    DeformOptions options = spaceOptions(DeformMode::Amap, system);
    options.regionRings = 3;
    const DeformResult result = deform(mesh, pins, options);
    ASSERT_TRUE(result.converged);
    Index moved = 0, outside = 0;
    std::vector<char> inside(mesh.numVertices(), 0);
    // Vertices within 3 rings of a pin, recomputed here by breadth-first search over edges.
    std::vector<Index> frontier{handle, handle + 1, handle + 24};
    for (Index v : frontier) inside[v] = 1;
    for (int ring = 0; ring < 3; ++ring) {
      std::vector<Index> next;
      for (const VertexPair& p : mesh.extendedEdges()) {
        for (auto [a, b] : {std::pair{p.i, p.k}, std::pair{p.k, p.i}}) {
          if (inside[a] == ring + 1 && !inside[b]) {
            inside[b] = static_cast<char>(ring + 2);
            next.push_back(b);
          }
        }
      }
    }
    for (Index v = 0; v < mesh.numVertices(); ++v) {
      const bool same = result.positions.row(v) == sphere.positions.row(v);
      if (!inside[v]) {
        ++outside;
        EXPECT_TRUE(same) << "vertex " << v << " outside the region moved";
      } else if (!same) {
        ++moved;
      }
    }
    EXPECT_GT(outside, 0);
    EXPECT_GT(moved, 5);
  }
}

TEST(DeformSpaceTest, ResultsFollowAGlobalSimilarityOfTheInput) {
  MOEBIUS_REQUIRE_SHARED();
  const GeneratedMesh spot = loadOrGenerate("spot.obj");
  const std::vector<Pin> pins = readPins(testing::sharedCase("spot_pull.csv"));
  const Eigen::Matrix3d rotation =
      Eigen::AngleAxisd(-1.1, Vector3(1.0, 0.2, 0.4).normalized()).toRotationMatrix();
  auto similarity = [&](const Vector3& p) {
    return Vector3(250.0 * rotation * p + Vector3(3, 1, 2));
  };
  const PolygonMesh mesh(spot.positions, spot.faces);
  const PolygonMesh moved(mapped(spot.positions, similarity), spot.faces);
  std::vector<Pin> movedPins = pins;
  for (Pin& pin : movedPins) pin.target = similarity(pin.target);
  for (SpaceSystem system : {SpaceSystem::EdgeDeviation, SpaceSystem::CornerVariables}) {
    const DeformResult a = deform(mesh, pins, spaceOptions(DeformMode::Amap, system));
    const DeformResult b = deform(moved, movedPins, spaceOptions(DeformMode::Amap, system));
    ASSERT_TRUE(a.converged && b.converged);
    EXPECT_LT(maxDistance(mapped(a.positions, similarity), b.positions),
              1e-8 * moved.boundingBoxDiagonal())
        << systemName(system);
  }
}

// The CLI, Python and the benchmarks spell the systems through one mapping.
TEST(DeformSpaceTest, SystemNamesParseBackToTheirSystems) {
  for (SpaceSystem system :
       {SpaceSystem::Auto, SpaceSystem::CornerVariables, SpaceSystem::EdgeDeviation}) {
    SpaceSystem parsed =
        system == SpaceSystem::Auto ? SpaceSystem::EdgeDeviation : SpaceSystem::Auto;
    ASSERT_TRUE(parseSpaceSystem(spaceSystemName(system), parsed)) << spaceSystemName(system);
    EXPECT_EQ(parsed, system);
  }
  EXPECT_STREQ(spaceSystemName(SpaceSystem::CornerVariables), "cv");
  EXPECT_STREQ(spaceSystemName(SpaceSystem::EdgeDeviation), "ed");
  SpaceSystem untouched = SpaceSystem::CornerVariables;
  for (const char* other : {"CV", "", "ed ", "corner"}) {
    EXPECT_FALSE(parseSpaceSystem(other, untouched)) << other;
  }
  EXPECT_EQ(untouched, SpaceSystem::CornerVariables);
}

// Python's preview= and bench_drag's --preview spell the preview problems through one mapping.
TEST(DeformSpaceTest, PreviewProblemNamesParseBackToTheirProblems) {
  for (PreviewProblem preview :
       {PreviewProblem::Auto, PreviewProblem::Full, PreviewProblem::Relaxed}) {
    PreviewProblem parsed =
        preview == PreviewProblem::Auto ? PreviewProblem::Relaxed : PreviewProblem::Auto;
    ASSERT_TRUE(parsePreviewProblem(previewProblemName(preview), parsed))
        << previewProblemName(preview);
    EXPECT_EQ(parsed, preview);
  }
  EXPECT_STREQ(previewProblemName(PreviewProblem::Full), "full");
  EXPECT_STREQ(previewProblemName(PreviewProblem::Relaxed), "relaxed");
  PreviewProblem untouched = PreviewProblem::Full;
  for (const char* other : {"Relaxed", "", "auto ", "fast"}) {
    EXPECT_FALSE(parsePreviewProblem(other, untouched)) << other;
  }
  EXPECT_EQ(untouched, PreviewProblem::Full);
}

TEST(DeformSpaceTest, SpaceOnlyErrors) {
  const GeneratedMesh band = circularQuadBand(4, 8);
  const PolygonMesh mesh(band.positions, band.faces);
  const std::vector<Pin> pins{{0, band.positions.row(0).transpose()}};
  EXPECT_THROW(deform(mesh, pins, spaceOptions(DeformMode::IntersectionAngle, SpaceSystem::Auto)),
               InvalidArgumentError);
  DeformOptions region;
  region.regionVertices = {0, 1, 999};
  EXPECT_THROW(deform(mesh, pins, region), InvalidArgumentError);
  DeformOptions outside;
  outside.regionVertices = {5, 6};
  const std::vector<Pin> moving{{0, band.positions.row(0).transpose() + Vector3(0.1, 0, 0)}};
  EXPECT_THROW(deform(mesh, moving, outside), InvalidPinsError);
}

}  // namespace
}  // namespace moebius
