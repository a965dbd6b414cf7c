// Inputs the fuzz targets (fuzz/) found mishandled, each reduced to a readable case.
#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "moebius/deform.h"
#include "moebius/io.h"
#include "moebius/mesh.h"

namespace moebius {
namespace {

/// The message of the InvalidMeshError that building the mesh throws, or "" when it throws none.
std::string meshErrorMessage(const Positions& positions, const PolygonList& faces) {
  try {
    const PolygonMesh mesh(positions, faces);
  } catch (const InvalidMeshError& error) {
    return error.what();
  }
  return "";
}

// fuzz_mesh_solve: a planar quad strip whose quad 0 has corners 0 and 4 (not neighbours) at one
// point passed validation; every MC solve then divided by its zero diagonal (constraint error
// inf, no convergence) instead of rejecting the mesh.
TEST(FuzzRegressionTest, PlanarQuadWithCoincidingOppositeCornersIsAnInvalidMesh) {
  Positions positions(6, 3);
  positions << 0, 0, 0, 0, 2, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 2, 1, 0;
  PolygonList faces;
  faces.add({0, 1, 4, 3});
  faces.add({1, 2, 5, 4});
  EXPECT_EQ(meshErrorMessage(positions, faces),
            "face 0 has vertices 0 and 4 at the same point (a diagonal of zero length)");
}

// fuzz_mesh_solve: the same in space (CV system), corners 1 and 5 of quad 0 at the origin.
TEST(FuzzRegressionTest, SpaceQuadWithCoincidingOppositeCornersIsAnInvalidMesh) {
  Positions positions(8, 3);
  positions << 0, 0.25, -5.5, 0, 0, 0, 11.625, 11.625, 11.625, 11.625, 11.625, 0, 5.625, 0.75, 0.5,
      0, 0, 0, 0, 0, 0.375, 2, 1, 0.125;
  PolygonList faces;
  faces.add({0, 1, 6, 5});
  faces.add({2, 3, 4});
  faces.add({2, 7, 3});
  EXPECT_EQ(meshErrorMessage(positions, faces),
            "face 0 has vertices 1 and 5 at the same point (a diagonal of zero length)");
}

// The same defect read from an OBJ file, as the CLI sees it: a pentagon whose corners 1 and 4
// (OBJ 2 and 5) coincide.
TEST(FuzzRegressionTest, ObjPentagonWithCoincidingCornersIsAnInvalidMesh) {
  const ObjMesh obj = parseObj("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 1 0 0\nf 1 2 3 4 5\n");
  EXPECT_EQ(meshErrorMessage(obj.positions, obj.faces),
            "face 0 has vertices 1 and 4 at the same point (a diagonal of zero length)");
}

// Neighbouring corners at one point still name the zero-length edge, checked first.
TEST(FuzzRegressionTest, CoincidingNeighboursStillNameTheEdge) {
  Positions positions(5, 3);
  positions << 0, 0, 0, 1, 0, 0, 1, 0, 0, 0, 1, 0, 1, 0, 0;
  PolygonList faces;
  faces.add({0, 1, 2, 3, 4});
  EXPECT_EQ(meshErrorMessage(positions, faces),
            "edge (1, 2) of face 0 has zero length (vertices 1 and 2 coincide)");
}

// A quad with distinct corners and a pinch elsewhere (another face touching it at a point) stays
// valid and solves: the check is per face.
TEST(FuzzRegressionTest, CoincidingVerticesOfDifferentFacesAreStillAccepted) {
  Positions positions(7, 3);
  positions << 0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0, 2, 1, 0, 2, 2, 0, 1, 1, 0;
  PolygonList faces;
  faces.add({0, 1, 2, 3});
  faces.add({6, 4, 5});
  const PolygonMesh mesh(positions, faces);
  const std::vector<Pin> pins{{0, Vector3(0, 0, 0)}, {1, Vector3(1.1, 0, 0)}};
  DeformOptions options;
  options.maxIterations = 3;
  const DeformResult result = deform(mesh, pins, options);
  EXPECT_TRUE(result.positions.allFinite());
}

}  // namespace
}  // namespace moebius
