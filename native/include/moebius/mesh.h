// Polygon mesh with half-edge topology and input validation.
#pragma once

#include <utility>
#include <vector>

#include "moebius/types.h"

namespace moebius {

/// A pair of vertices that belong to one face: a mesh edge or a polygon diagonal.
struct VertexPair {
  Index i;
  Index k;
};

/// Interior edge ik between faces f = (.., k, i, j, ..) and g = (.., i, k, l, ..) (paper Fig. 3):
/// f holds the half-edge k->i, g holds i->k, j = next(i) in f, l = next(k) in g.
/// i -> k is edgeHalfedge(edge), the orientation of extendedEdges()[edge].
struct Flap {
  Index edge;
  Index i, j, k, l;
  Index f, g;
};

/// Polygon mesh (triangles, quads and larger faces) with half-edges.
///
/// Built from #V by 3 positions and a face list; the constructor validates the input and throws
/// InvalidMeshError naming the offending face, edge or vertex: face indices out of range, faces
/// with fewer than 3 vertices or a repeated vertex, non-manifold edges, inconsistently oriented
/// neighbours, zero-length edges or diagonals, NaN or infinite coordinates, no faces. Unreferenced
/// vertices, several components and pinched vertices (several fans meeting at a point) are
/// accepted.
///
/// Half-edge h of face f and corner c is h = faceOffset(f) + c; it runs from the corner's vertex
/// to the next corner's vertex.
class PolygonMesh {
 public:
  PolygonMesh(const Positions& positions, const PolygonList& faces);

  Index numVertices() const { return static_cast<Index>(positions_.rows()); }
  Index numFaces() const { return faces_.size(); }
  Index numHalfedges() const { return static_cast<Index>(faces_.indices.size()); }
  Index numEdges() const { return static_cast<Index>(edgeHalfedge_.size()); }

  const Positions& positions() const { return positions_; }
  const PolygonList& faces() const { return faces_; }
  Index faceDegree(Index f) const { return faces_.degree(f); }
  Index faceVertex(Index f, Index corner) const { return faces_.vertex(f, corner); }
  bool isTriangleMesh() const { return maxDegree_ == 3; }
  Index maxFaceDegree() const { return maxDegree_; }

  Index halfedgeFace(Index h) const { return halfedgeFace_[h]; }
  Index tail(Index h) const { return faces_.indices[h]; }
  Index head(Index h) const { return faces_.indices[next(h)]; }
  Index next(Index h) const;
  Index prev(Index h) const;
  /// Opposite half-edge, or -1 on the boundary.
  Index twin(Index h) const { return twin_[h]; }
  Index halfedgeEdge(Index h) const { return halfedgeEdge_[h]; }

  /// One half-edge of edge e (the one whose twin may be -1 when e is a boundary edge).
  Index edgeHalfedge(Index e) const { return edgeHalfedge_[e]; }
  bool isBoundaryEdge(Index e) const { return twin_[edgeHalfedge_[e]] < 0; }
  bool isBoundaryVertex(Index v) const { return boundaryVertex_[v]; }
  /// Number of fans of faces (connected through edges) around v: 1 for a manifold vertex, more
  /// where surfaces touch at a point (pinched vertices are accepted: every solver works per
  /// face and edge), 0 for an unused vertex.
  Index vertexFans(Index v) const { return vertexFans_[v]; }
  /// False for vertices no face uses (they are left where they are by every algorithm).
  bool isReferenced(Index v) const { return referenced_[v]; }

  /// Edges and face diagonals, each unordered vertex pair once, edges first (pair e < numEdges()
  /// is edge e, oriented as edgeHalfedge(e)).
  const std::vector<VertexPair>& extendedEdges() const { return extendedEdges_; }
  /// The flap of every interior edge, in edge order.
  const std::vector<Flap>& interiorFlaps() const { return flaps_; }

  /// Connected components over faces: component id per vertex (-1 for unreferenced) and count.
  Index numComponents() const { return numComponents_; }
  Index vertexComponent(Index v) const { return vertexComponent_[v]; }

  /// Length of the bounding-box diagonal of the referenced vertices.
  double boundingBoxDiagonal() const { return bboxDiagonal_; }

 private:
  void validateInput();
  void buildEdges();
  void countVertexFans();
  void buildExtendedEdges();
  void buildFlaps();
  void buildComponents();

  Positions positions_;
  PolygonList faces_;
  Index maxDegree_ = 0;
  std::vector<Index> halfedgeFace_, twin_, halfedgeEdge_, edgeHalfedge_;
  std::vector<char> boundaryVertex_, referenced_;
  std::vector<Index> vertexFans_;
  std::vector<VertexPair> extendedEdges_;
  std::vector<Flap> flaps_;
  std::vector<Index> vertexComponent_;
  Index numComponents_ = 0;
  double bboxDiagonal_ = 0.0;
};

/// Converts an #F by D index array (D >= 3) to a PolygonList.
PolygonList polygonsFromArray(
    const Eigen::Ref<const Eigen::Matrix<Index, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>&
        faces);

}  // namespace moebius
