#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <set>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "moebius/generate.h"
#include "moebius/mesh.h"

namespace moebius {
namespace {

Positions makePositions(const std::vector<std::vector<double>>& rows) {
  Positions positions(static_cast<Index>(rows.size()), 3);
  for (std::size_t v = 0; v < rows.size(); ++v) {
    positions.row(static_cast<Index>(v)) << rows[v][0], rows[v][1], rows[v][2];
  }
  return positions;
}

PolygonList makeFaces(const std::vector<std::vector<Index>>& polygons) {
  PolygonList faces;
  for (const auto& polygon : polygons) faces.add(polygon);
  return faces;
}

// Builds the mesh and returns the InvalidMeshError message, or "" when the mesh was accepted.
std::string meshError(const Positions& positions, const PolygonList& faces) {
  try {
    PolygonMesh mesh(positions, faces);
  } catch (const InvalidMeshError& error) {
    return error.what();
  }
  return "";
}

// A 3 by 3 vertex grid in z = 0: vertex x + 3 y sits at (x, y, 0).
Positions gridPositions3x3() {
  Positions positions(9, 3);
  for (Index v = 0; v < 9; ++v) positions.row(v) << v % 3, v / 3, 0.0;
  return positions;
}

PolygonMesh build(const GeneratedMesh& generated) {
  return PolygonMesh(generated.positions, generated.faces);
}

Index eulerCharacteristic(const PolygonMesh& mesh) {
  Index referenced = 0;
  for (Index v = 0; v < mesh.numVertices(); ++v) referenced += mesh.isReferenced(v) ? 1 : 0;
  return referenced - mesh.numEdges() + mesh.numFaces();
}

bool faceHasVertex(const PolygonMesh& mesh, Index f, Index v) {
  for (Index c = 0; c < mesh.faceDegree(f); ++c) {
    if (mesh.faceVertex(f, c) == v) return true;
  }
  return false;
}

// Corner of v in face f, or -1.
Index cornerOf(const PolygonMesh& mesh, Index f, Index v) {
  for (Index c = 0; c < mesh.faceDegree(f); ++c) {
    if (mesh.faceVertex(f, c) == v) return c;
  }
  return -1;
}

Index nextInFace(const PolygonMesh& mesh, Index f, Index v) {
  return mesh.faceVertex(f, (cornerOf(mesh, f, v) + 1) % mesh.faceDegree(f));
}

// Checks every half-edge, edge, flap and extended-edge invariant of a valid mesh.
void expectConsistentTopology(const PolygonMesh& mesh) {
  std::vector<int> edgeSides(mesh.numEdges(), 0);
  for (Index h = 0; h < mesh.numHalfedges(); ++h) {
    const Index f = mesh.halfedgeFace(h);
    ASSERT_GE(h, mesh.faces().offsets[f]);
    ASSERT_LT(h, mesh.faces().offsets[f + 1]);
    EXPECT_EQ(mesh.prev(mesh.next(h)), h);
    EXPECT_EQ(mesh.next(mesh.prev(h)), h);
    EXPECT_EQ(mesh.halfedgeFace(mesh.next(h)), f);
    EXPECT_EQ(mesh.head(h), mesh.tail(mesh.next(h)));
    const Index t = mesh.twin(h);
    if (t >= 0) {
      EXPECT_EQ(mesh.twin(t), h);
      EXPECT_NE(t, h);
      EXPECT_EQ(mesh.tail(t), mesh.head(h));
      EXPECT_EQ(mesh.head(t), mesh.tail(h));
      EXPECT_EQ(mesh.halfedgeEdge(t), mesh.halfedgeEdge(h));
    } else {
      EXPECT_TRUE(mesh.isBoundaryVertex(mesh.tail(h)));
      EXPECT_TRUE(mesh.isBoundaryVertex(mesh.head(h)));
    }
    const Index e = mesh.halfedgeEdge(h);
    ASSERT_GE(e, 0);
    ASSERT_LT(e, mesh.numEdges());
    ++edgeSides[e];
    EXPECT_TRUE(mesh.isReferenced(mesh.tail(h)));
  }
  Index interiorEdges = 0;
  for (Index e = 0; e < mesh.numEdges(); ++e) {
    const Index h = mesh.edgeHalfedge(e);
    EXPECT_EQ(mesh.halfedgeEdge(h), e);
    EXPECT_EQ(edgeSides[e], mesh.isBoundaryEdge(e) ? 1 : 2);
    interiorEdges += mesh.isBoundaryEdge(e) ? 0 : 1;
    const VertexPair& pair = mesh.extendedEdges()[e];
    EXPECT_EQ(pair.i, mesh.tail(h));
    EXPECT_EQ(pair.k, mesh.head(h));
  }

  ASSERT_EQ(static_cast<Index>(mesh.interiorFlaps().size()), interiorEdges);
  Index previousEdge = -1;
  for (const Flap& flap : mesh.interiorFlaps()) {
    EXPECT_GT(flap.edge, previousEdge);
    previousEdge = flap.edge;
    EXPECT_FALSE(mesh.isBoundaryEdge(flap.edge));
    EXPECT_NE(flap.f, flap.g);
    for (Index v : {flap.i, flap.j, flap.k}) EXPECT_TRUE(faceHasVertex(mesh, flap.f, v));
    for (Index v : {flap.i, flap.k, flap.l}) EXPECT_TRUE(faceHasVertex(mesh, flap.g, v));
    EXPECT_EQ(nextInFace(mesh, flap.f, flap.k), flap.i);
    EXPECT_EQ(nextInFace(mesh, flap.f, flap.i), flap.j);
    EXPECT_EQ(nextInFace(mesh, flap.g, flap.i), flap.k);
    EXPECT_EQ(nextInFace(mesh, flap.g, flap.k), flap.l);
    const Index h = mesh.edgeHalfedge(flap.edge);
    EXPECT_EQ(flap.i, mesh.tail(h));
    EXPECT_EQ(flap.k, mesh.head(h));
  }

  std::set<std::pair<Index, Index>> pairs;
  for (const VertexPair& pair : mesh.extendedEdges()) {
    EXPECT_NE(pair.i, pair.k);
    EXPECT_TRUE(pairs.insert({std::min(pair.i, pair.k), std::max(pair.i, pair.k)}).second)
        << "pair (" << pair.i << ", " << pair.k << ") appears twice";
  }
  std::set<std::pair<Index, Index>> facePairs;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    for (Index c = 0; c < mesh.faceDegree(f); ++c) {
      for (Index d = c + 1; d < mesh.faceDegree(f); ++d) {
        const Index a = mesh.faceVertex(f, c), b = mesh.faceVertex(f, d);
        facePairs.insert({std::min(a, b), std::max(a, b)});
      }
    }
  }
  EXPECT_EQ(mesh.extendedEdges().size(), facePairs.size());
}

// Reads `v` and `f` lines of an OBJ file (f entries may be a, a/b, a//c or a/b/c).
bool readObj(const std::string& path, Positions& positions, PolygonList& faces) {
  std::ifstream in(path);
  if (!in) return false;
  std::vector<double> coordinates;
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream tokens(line);
    std::string tag;
    tokens >> tag;
    if (tag == "v") {
      double x = 0, y = 0, z = 0;
      tokens >> x >> y >> z;
      coordinates.insert(coordinates.end(), {x, y, z});
    } else if (tag == "f") {
      std::vector<Index> polygon;
      std::string entry;
      while (tokens >> entry) {
        const Index index = std::stoll(entry.substr(0, entry.find('/')));
        const Index numSoFar = static_cast<Index>(coordinates.size() / 3);
        polygon.push_back(index < 0 ? numSoFar + index : index - 1);
      }
      faces.add(polygon);
    }
  }
  positions.resize(static_cast<Index>(coordinates.size() / 3), 3);
  for (Index v = 0; v < positions.rows(); ++v) {
    positions.row(v) << coordinates[3 * v], coordinates[3 * v + 1], coordinates[3 * v + 2];
  }
  return true;
}

TEST(MeshTest, RejectsNanCoordinate) {
  Positions positions = gridPositions3x3();
  positions(6, 1) = std::numeric_limits<double>::quiet_NaN();
  const PolygonList faces = makeFaces({{0, 1, 4}});
  EXPECT_THROW(PolygonMesh(positions, faces), InvalidMeshError);
  EXPECT_NE(meshError(positions, faces).find("vertex 6 has a non-finite coordinate (nan)"),
            std::string::npos)
      << meshError(positions, faces);
}

TEST(MeshTest, RejectsInfiniteCoordinateEvenOnUnreferencedVertex) {
  Positions positions = gridPositions3x3();
  positions(8, 2) = -std::numeric_limits<double>::infinity();
  const PolygonList faces = makeFaces({{0, 1, 4}});
  EXPECT_THROW(PolygonMesh(positions, faces), InvalidMeshError);
  EXPECT_NE(meshError(positions, faces).find("vertex 8 has a non-finite coordinate (-inf)"),
            std::string::npos)
      << meshError(positions, faces);
}

TEST(MeshTest, RejectsMeshWithoutFaces) {
  const PolygonList faces;
  EXPECT_THROW(PolygonMesh(gridPositions3x3(), faces), InvalidMeshError);
  EXPECT_EQ(meshError(gridPositions3x3(), faces), "the mesh has no faces");
}

TEST(MeshTest, RejectsMalformedFaceList) {
  PolygonList faces;
  faces.offsets = {0, 3, 7};
  faces.indices = {0, 1, 4, 3};
  EXPECT_THROW(PolygonMesh(gridPositions3x3(), faces), InvalidMeshError);
  EXPECT_NE(meshError(gridPositions3x3(), faces).find("the face list is malformed"),
            std::string::npos);
}

TEST(MeshTest, RejectsFaceIndexOutOfRange) {
  const PolygonList faces = makeFaces({{0, 1, 4}, {1, 2, 5}, {0, 4, 800}});
  EXPECT_THROW(PolygonMesh(gridPositions3x3(), faces), InvalidMeshError);
  EXPECT_EQ(meshError(gridPositions3x3(), faces),
            "face 2 refers to vertex 800, but the mesh has 9 vertices");
}

TEST(MeshTest, RejectsNegativeFaceIndex) {
  const PolygonList faces = makeFaces({{0, 1, 4}, {0, -1, 1}});
  EXPECT_THROW(PolygonMesh(gridPositions3x3(), faces), InvalidMeshError);
  EXPECT_EQ(meshError(gridPositions3x3(), faces),
            "face 1 refers to vertex -1, but the mesh has 9 vertices");
}

TEST(MeshTest, RejectsFaceWithTwoVertices) {
  const PolygonList faces = makeFaces({{0, 1, 4}, {1, 2, 5}, {4, 5, 8}, {3, 4}});
  EXPECT_THROW(PolygonMesh(gridPositions3x3(), faces), InvalidMeshError);
  EXPECT_EQ(meshError(gridPositions3x3(), faces), "face 3 has 2 vertices; a face needs at least 3");
}

TEST(MeshTest, RejectsRepeatedVertexInFace) {
  const PolygonList faces = makeFaces({{0, 1, 4}, {1, 2, 5, 2}});
  EXPECT_THROW(PolygonMesh(gridPositions3x3(), faces), InvalidMeshError);
  EXPECT_EQ(meshError(gridPositions3x3(), faces), "face 1 repeats vertex 2");
}

TEST(MeshTest, RejectsEdgeSharedByThreeFaces) {
  // Three triangles hinge on edge (0, 1); vertex 3 and 4 lie off the plane.
  const Positions positions =
      makePositions({{0, 0, 0}, {1, 0, 0}, {0.5, 1, 0}, {0.5, -1, 0}, {0.5, 0, 1}});
  const PolygonList faces = makeFaces({{0, 1, 2}, {1, 0, 3}, {0, 1, 4}});
  EXPECT_THROW(PolygonMesh(positions, faces), InvalidMeshError);
  EXPECT_EQ(meshError(positions, faces),
            "edge (0, 1) is shared by 3 faces (0, 1, 2); the mesh is non-manifold");
}

TEST(MeshTest, RejectsHalfedgeUsedByThreeFacesInOneDirection) {
  const Positions positions =
      makePositions({{0, 0, 0}, {1, 0, 0}, {0.5, 1, 0}, {0.5, -1, 0}, {0.5, 0, 1}});
  const PolygonList faces = makeFaces({{0, 1, 2}, {0, 1, 3}, {0, 1, 4}});
  EXPECT_THROW(PolygonMesh(positions, faces), InvalidMeshError);
  EXPECT_NE(meshError(positions, faces).find("edge (0, 1) is shared by 3 faces"),
            std::string::npos);
}

TEST(MeshTest, RejectsInconsistentOrientation) {
  // Face 2 runs 5 -> 4 like face 1 does, so it is flipped relative to it.
  const PolygonList faces = makeFaces({{0, 1, 4, 3}, {1, 2, 5, 4}, {4, 7, 8, 5}});
  EXPECT_NO_THROW(PolygonMesh(gridPositions3x3(), makeFaces({{0, 1, 4, 3}, {1, 2, 5, 4}})));
  EXPECT_THROW(PolygonMesh(gridPositions3x3(), faces), InvalidMeshError);
  EXPECT_EQ(meshError(gridPositions3x3(), faces),
            "faces 1 and 2 have opposite orientations across edge (4, 5)");
}

TEST(MeshTest, RejectsADuplicateFaceByName) {
  // The same quad twice (its corners rotated): not two orientations but one face too many, alone
  // on its edge or beside a neighbour (three faces on edge (1, 4)).
  EXPECT_EQ(meshError(gridPositions3x3(), makeFaces({{0, 1, 4, 3}, {4, 3, 0, 1}})),
            "faces 0 and 1 are the same face (a duplicate); remove one");
  EXPECT_EQ(meshError(gridPositions3x3(), makeFaces({{0, 1, 4, 3}, {1, 2, 5, 4}, {4, 3, 0, 1}})),
            "faces 0 and 2 are the same face (a duplicate); remove one");
  // The same vertices in another order are another polygon: a flipped neighbour here.
  EXPECT_EQ(meshError(gridPositions3x3(), makeFaces({{0, 1, 4, 3}, {0, 1, 3, 4}})),
            "faces 0 and 1 have opposite orientations across edge (0, 1)");
}

TEST(MeshTest, AcceptsBowtieVertexAndCountsItsFans) {
  // Two triangles touching only at vertex 4 (the grid centre).
  const PolygonMesh mesh(gridPositions3x3(), makeFaces({{0, 1, 4}, {4, 7, 8}}));
  EXPECT_EQ(mesh.vertexFans(4), 2);
  EXPECT_EQ(mesh.vertexFans(0), 1);
  EXPECT_EQ(mesh.vertexFans(2), 0);
  expectConsistentTopology(mesh);
}

TEST(MeshTest, CountsThreeFansAtAVertex) {
  const PolygonMesh mesh(gridPositions3x3(), makeFaces({{0, 1, 4}, {4, 5, 8}, {4, 7, 6}}));
  EXPECT_EQ(mesh.vertexFans(4), 3);
}

TEST(MeshTest, RejectsZeroLengthEdge) {
  Positions positions = gridPositions3x3();
  positions.row(4) = positions.row(3);
  const PolygonList faces = makeFaces({{0, 1, 4}, {3, 4, 7}});
  EXPECT_THROW(PolygonMesh(positions, faces), InvalidMeshError);
  EXPECT_EQ(meshError(positions, faces),
            "edge (3, 4) of face 1 has zero length (vertices 3 and 4 coincide)");
}

TEST(MeshTest, AcceptsTinyButNonZeroEdge) {
  Positions positions = gridPositions3x3();
  positions.row(1) = positions.row(0);
  positions(1, 0) = 1e-200;
  const PolygonMesh mesh(positions, makeFaces({{0, 1, 4}}));
  EXPECT_EQ(mesh.numEdges(), 3);
}

TEST(MeshTest, AcceptsUnreferencedVertices) {
  const PolygonMesh mesh(gridPositions3x3(), makeFaces({{0, 1, 4, 3}}));
  EXPECT_EQ(mesh.numVertices(), 9);
  EXPECT_EQ(mesh.numFaces(), 1);
  EXPECT_EQ(mesh.numComponents(), 1);
  for (Index v : {0, 1, 3, 4}) {
    EXPECT_TRUE(mesh.isReferenced(v));
    EXPECT_EQ(mesh.vertexComponent(v), 0);
    EXPECT_TRUE(mesh.isBoundaryVertex(v));
  }
  for (Index v : {2, 5, 6, 7, 8}) {
    EXPECT_FALSE(mesh.isReferenced(v));
    EXPECT_EQ(mesh.vertexComponent(v), -1);
    EXPECT_FALSE(mesh.isBoundaryVertex(v));
  }
  // Only the referenced unit square counts for the bounding box.
  EXPECT_DOUBLE_EQ(mesh.boundingBoxDiagonal(), std::sqrt(2.0));
}

TEST(MeshTest, AcceptsSeveralComponents) {
  GeneratedMesh sphere = uvSphere(4, 6);
  const GeneratedMesh grid = quadGrid(2, 2);
  const Index offset = sphere.positions.rows();
  Positions positions(offset + grid.positions.rows(), 3);
  positions << sphere.positions, grid.positions.rowwise() + Eigen::RowVector3d(3.0, 0.0, 0.0);
  PolygonList faces = grid.faces;
  for (Index& v : faces.indices) v += offset;
  for (Index f = 0; f < sphere.faces.size(); ++f) {
    std::vector<Index> polygon;
    for (Index c = 0; c < sphere.faces.degree(f); ++c) polygon.push_back(sphere.faces.vertex(f, c));
    faces.add(polygon);
  }
  const PolygonMesh mesh(positions, faces);
  EXPECT_EQ(mesh.numComponents(), 2);
  EXPECT_EQ(mesh.vertexComponent(0), 0);
  EXPECT_EQ(mesh.vertexComponent(offset - 1), 0);
  EXPECT_EQ(mesh.vertexComponent(offset), 1);
  EXPECT_EQ(mesh.vertexComponent(positions.rows() - 1), 1);
  EXPECT_EQ(eulerCharacteristic(mesh), 2 + 1);
  expectConsistentTopology(mesh);
}

TEST(MeshTest, AcceptsBoundaryWithSeveralLoops) {
  // A 5 by 5 quad grid with two separate cells removed has an outer boundary and two holes.
  const GeneratedMesh grid = quadGrid(5, 5);
  PolygonList faces;
  for (Index f = 0; f < grid.faces.size(); ++f) {
    if (f == 6 || f == 18) continue;
    std::vector<Index> polygon;
    for (Index c = 0; c < 4; ++c) polygon.push_back(grid.faces.vertex(f, c));
    faces.add(polygon);
  }
  const PolygonMesh mesh(grid.positions, faces);
  EXPECT_EQ(mesh.numComponents(), 1);
  EXPECT_EQ(eulerCharacteristic(mesh), 1 - 2);
  Index boundaryEdges = 0;
  for (Index e = 0; e < mesh.numEdges(); ++e) boundaryEdges += mesh.isBoundaryEdge(e) ? 1 : 0;
  EXPECT_EQ(boundaryEdges, 20 + 4 + 4);
  // Vertex 7 is a corner of the removed cell 6 = (1, 1), so it is on a hole.
  EXPECT_TRUE(mesh.isBoundaryVertex(7));
  EXPECT_FALSE(mesh.isBoundaryVertex(15));
  expectConsistentTopology(mesh);
}

TEST(MeshTest, AcceptsMixedPolygons) {
  // Two triangles, a quad and a pentagon around vertex 4; vertex 6 is left unused.
  const Positions positions = makePositions({{0, 0, 0},
                                             {1, 0, 0},
                                             {2, 0, 0},
                                             {0, 1, 0},
                                             {1, 1, 0},
                                             {2, 1, 0},
                                             {0, 2, 0},
                                             {1, 2, 0},
                                             {2, 2, 0},
                                             {1.5, 2.5, 0}});
  const PolygonList faces = makeFaces({{0, 1, 4}, {0, 4, 3}, {1, 2, 5, 4}, {4, 5, 8, 9, 7}});
  const PolygonMesh mesh(positions, faces);
  EXPECT_FALSE(mesh.isTriangleMesh());
  EXPECT_EQ(mesh.maxFaceDegree(), 5);
  EXPECT_EQ(mesh.numEdges(), 12);
  // Diagonals: 2 of the quad and 5 of the pentagon.
  EXPECT_EQ(static_cast<Index>(mesh.extendedEdges().size()), 12 + 2 + 5);
  EXPECT_FALSE(mesh.isReferenced(6));
  expectConsistentTopology(mesh);
}

TEST(MeshTest, DiagonalSharedByTwoFacesAppearsOnce) {
  // Quads (0, 2, 1, 3) and (0, 4, 1, 5) both have the diagonal (0, 1); two triangles join them.
  const Positions positions =
      makePositions({{0, 0, 0}, {2, 0, 0}, {1, 1, 0}, {1, -1, 0}, {1, 0, 1}, {1, 0, -1}});
  const PolygonMesh mesh(positions, makeFaces({{0, 2, 1, 3}, {0, 4, 1, 5}, {0, 5, 2}, {1, 4, 3}}));
  EXPECT_EQ(mesh.numEdges(), 10);
  EXPECT_EQ(static_cast<Index>(mesh.extendedEdges().size()), 10 + 3);
  expectConsistentTopology(mesh);
}

TEST(MeshTest, DiagonalThatIsAlsoAnEdgeIsSkipped) {
  // Quad (0, 1, 2, 3) has the diagonal (0, 2), which triangle (0, 2, 4) uses as an edge.
  const Positions positions =
      makePositions({{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}, {0.5, 0.5, 1}});
  const PolygonMesh mesh(positions, makeFaces({{0, 1, 2, 3}, {0, 2, 4}, {1, 0, 4}, {2, 1, 4}}));
  EXPECT_EQ(mesh.numEdges(), 8);
  ASSERT_EQ(static_cast<Index>(mesh.extendedEdges().size()), 8 + 1);
  const VertexPair& diagonal = mesh.extendedEdges().back();
  EXPECT_EQ(std::minmax(diagonal.i, diagonal.k), std::minmax(Index{1}, Index{3}));
  expectConsistentTopology(mesh);
}

TEST(MeshTest, HalfedgeNumberingFollowsFaceCorners) {
  const PolygonMesh mesh(gridPositions3x3(), makeFaces({{0, 1, 4, 3}, {1, 2, 5, 4}}));
  EXPECT_EQ(mesh.numHalfedges(), 8);
  EXPECT_EQ(mesh.tail(5), 2);
  EXPECT_EQ(mesh.head(5), 5);
  EXPECT_EQ(mesh.next(3), 0);
  EXPECT_EQ(mesh.prev(4), 7);
  EXPECT_EQ(mesh.halfedgeFace(6), 1);
  // Half-edge 1 (1 -> 4) and half-edge 7 (4 -> 1) form the one interior edge.
  EXPECT_EQ(mesh.twin(1), 7);
  EXPECT_EQ(mesh.twin(7), 1);
  EXPECT_EQ(mesh.twin(0), -1);
  EXPECT_EQ(mesh.numEdges(), 7);
  ASSERT_EQ(mesh.interiorFlaps().size(), 1u);
  const Flap& flap = mesh.interiorFlaps()[0];
  EXPECT_EQ(flap.edge, mesh.halfedgeEdge(1));
  // edgeHalfedge is 1 -> 4, so i = 1, k = 4, g = face 0 (holds i->k), f = face 1 (holds k->i).
  EXPECT_EQ(flap.i, 1);
  EXPECT_EQ(flap.k, 4);
  EXPECT_EQ(flap.g, 0);
  EXPECT_EQ(flap.f, 1);
  EXPECT_EQ(flap.j, 2);
  EXPECT_EQ(flap.l, 3);
}

TEST(MeshTest, TriangleGridTopology) {
  const PolygonMesh mesh = build(triangleGrid(6, 4));
  EXPECT_TRUE(mesh.isTriangleMesh());
  EXPECT_EQ(mesh.numEdges(), 7 * 4 + 6 * 5 + 6 * 4);
  EXPECT_EQ(static_cast<Index>(mesh.extendedEdges().size()), mesh.numEdges());
  EXPECT_EQ(eulerCharacteristic(mesh), 1);
  EXPECT_EQ(mesh.numComponents(), 1);
  EXPECT_DOUBLE_EQ(mesh.boundingBoxDiagonal(), std::sqrt(2.0));
  expectConsistentTopology(mesh);
}

TEST(MeshTest, QuadGridExtendedEdgesAreEdgesPlusTwoDiagonalsPerFace) {
  const PolygonMesh mesh = build(quadGrid(5, 3));
  EXPECT_EQ(mesh.numFaces(), 15);
  EXPECT_EQ(mesh.numEdges(), 6 * 3 + 5 * 4);
  EXPECT_EQ(static_cast<Index>(mesh.extendedEdges().size()), mesh.numEdges() + 2 * mesh.numFaces());
  EXPECT_EQ(static_cast<Index>(mesh.interiorFlaps().size()), 5 * 2 + 4 * 3);
  EXPECT_EQ(eulerCharacteristic(mesh), 1);
  expectConsistentTopology(mesh);
}

TEST(MeshTest, DiscTopology) {
  const PolygonMesh mesh = build(disc(5));
  EXPECT_EQ(eulerCharacteristic(mesh), 1);
  for (Index v = 0; v < mesh.numVertices(); ++v) {
    EXPECT_EQ(mesh.isBoundaryVertex(v), v >= mesh.numVertices() - 30) << "vertex " << v;
  }
  expectConsistentTopology(mesh);
}

TEST(MeshTest, SphereTopology) {
  const PolygonMesh mesh = build(uvSphere(8, 12));
  EXPECT_EQ(eulerCharacteristic(mesh), 2);
  for (Index e = 0; e < mesh.numEdges(); ++e) EXPECT_FALSE(mesh.isBoundaryEdge(e));
  EXPECT_EQ(static_cast<Index>(mesh.interiorFlaps().size()), mesh.numEdges());
  expectConsistentTopology(mesh);
}

TEST(MeshTest, RandomDelaunayAndBandTopology) {
  expectConsistentTopology(build(randomDelaunay(300, 7)));
  const PolygonMesh band = build(circularQuadBand(6, 10));
  EXPECT_EQ(eulerCharacteristic(band), 0);
  expectConsistentTopology(band);
}

TEST(MeshTest, PolygonsFromArray) {
  Eigen::Matrix<Index, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> quads(2, 4);
  quads << 0, 1, 4, 3, 1, 2, 5, 4;
  const PolygonList faces = polygonsFromArray(quads);
  ASSERT_EQ(faces.size(), 2);
  EXPECT_EQ(faces.degree(1), 4);
  EXPECT_EQ(faces.vertex(1, 2), 5);
  EXPECT_EQ(faces.offsets, (std::vector<Index>{0, 4, 8}));
  const PolygonMesh mesh(gridPositions3x3(), faces);
  EXPECT_EQ(mesh.numEdges(), 7);

  Eigen::Matrix<Index, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> pairs(1, 2);
  pairs << 0, 1;
  EXPECT_THROW(polygonsFromArray(pairs), InvalidMeshError);
}

// Reads ../shared/meshes/NAME and checks that it builds into a valid mesh of that many vertices.
void expectSharedMeshBuilds(const std::string& name, Index numVertices) {
  const std::filesystem::path shared(MOEBIUS_SHARED_DIR);
  if (!std::filesystem::is_directory(shared)) GTEST_SKIP() << "../shared not found";
  const std::string path = (shared / "meshes" / name).string();
  Positions positions;
  PolygonList faces;
  ASSERT_TRUE(readObj(path, positions, faces)) << "cannot read " << path;
  EXPECT_EQ(positions.rows(), numVertices);
  const PolygonMesh mesh(positions, faces);
  EXPECT_EQ(mesh.numVertices(), numVertices);
  EXPECT_GT(mesh.boundingBoxDiagonal(), 0.0);
  expectConsistentTopology(mesh);
}

TEST(MeshTest, BuildsSharedWoody) { expectSharedMeshBuilds("woody.obj", 694); }
TEST(MeshTest, BuildsSharedSpot) { expectSharedMeshBuilds("spot.obj", 2930); }
// cow.obj is pinched at vertex 253: two closed fans (faces 327-329, 742, 743, 748 and faces
// 1664-1666, 1725) meet only there; the mesh is accepted and the pinch is counted.
TEST(MeshTest, BuildsSharedCowWithItsPinchedVertex) {
  const std::filesystem::path shared(MOEBIUS_SHARED_DIR);
  if (!std::filesystem::is_directory(shared)) GTEST_SKIP() << "../shared not found";
  Positions positions;
  PolygonList faces;
  ASSERT_TRUE(readObj((shared / "meshes" / "cow.obj").string(), positions, faces));
  EXPECT_EQ(positions.rows(), 2903);
  const PolygonMesh mesh(positions, faces);
  EXPECT_EQ(mesh.vertexFans(253), 2);
  Index pinched = 0;
  for (Index v = 0; v < mesh.numVertices(); ++v) pinched += mesh.vertexFans(v) > 1;
  EXPECT_EQ(pinched, 1);
}
TEST(MeshTest, BuildsSharedCheburashka) { expectSharedMeshBuilds("cheburashka.obj", 6669); }
TEST(MeshTest, BuildsSharedBeast) { expectSharedMeshBuilds("beast.obj", 32311); }
TEST(MeshTest, BuildsSharedSuzanne) { expectSharedMeshBuilds("suzanne.obj", 507); }

}  // namespace
}  // namespace moebius
