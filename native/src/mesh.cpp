#include "moebius/mesh.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <sstream>
#include <string>
#include <unordered_set>

namespace moebius {
namespace {

// Disjoint sets with path halving and union by size, used for fans and components.
class UnionFind {
 public:
  explicit UnionFind(Index count) : parent_(count), size_(count, 1) {
    std::iota(parent_.begin(), parent_.end(), Index{0});
  }

  Index find(Index x) {
    while (parent_[x] != x) {
      parent_[x] = parent_[parent_[x]];
      x = parent_[x];
    }
    return x;
  }

  void unite(Index a, Index b) {
    a = find(a);
    b = find(b);
    if (a == b) return;
    if (size_[a] < size_[b]) std::swap(a, b);
    parent_[b] = a;
    size_[a] += size_[b];
  }

 private:
  std::vector<Index> parent_;
  std::vector<Index> size_;
};

// One half-edge keyed by its undirected vertex pair, so sorting groups the sides of each edge.
struct HalfedgeKey {
  Index low, high, halfedge;
  bool operator<(const HalfedgeKey& other) const {
    if (low != other.low) return low < other.low;
    if (high != other.high) return high < other.high;
    return halfedge < other.halfedge;
  }
};

std::uint64_t pairKey(Index a, Index b) {
  if (a > b) std::swap(a, b);
  return (static_cast<std::uint64_t>(a) << 32) | static_cast<std::uint64_t>(b);
}

std::string edgeName(Index a, Index b) {
  std::ostringstream out;
  out << "(" << std::min(a, b) << ", " << std::max(a, b) << ")";
  return out.str();
}

// Whether face g runs through face f's vertices in the same cyclic order (a duplicate of f).
bool sameCycle(const PolygonList& faces, Index f, Index g) {
  const Index n = faces.degree(f);
  if (faces.degree(g) != n) return false;
  for (Index shift = 0; shift < n; ++shift) {
    Index c = 0;
    while (c < n && faces.vertex(f, c) == faces.vertex(g, (c + shift) % n)) ++c;
    if (c == n) return true;
  }
  return false;
}

std::string duplicateFaceMessage(Index f, Index g) {
  return "faces " + std::to_string(f) + " and " + std::to_string(g) +
         " are the same face (a duplicate); remove one";
}

std::string nonFiniteName(double value) {
  if (std::isnan(value)) return "nan";
  return value > 0 ? "inf" : "-inf";
}

}  // namespace

Index PolygonMesh::next(Index h) const {
  const Index f = halfedgeFace_[h];
  return h + 1 == faces_.offsets[f + 1] ? faces_.offsets[f] : h + 1;
}

Index PolygonMesh::prev(Index h) const {
  const Index f = halfedgeFace_[h];
  return h == faces_.offsets[f] ? faces_.offsets[f + 1] - 1 : h - 1;
}

PolygonMesh::PolygonMesh(const Positions& positions, const PolygonList& faces)
    : positions_(positions), faces_(faces) {
  validateInput();
  buildEdges();
  countVertexFans();
  buildExtendedEdges();
  buildFlaps();
  buildComponents();
}

void PolygonMesh::validateInput() {
  const Index numV = numVertices();
  for (Index v = 0; v < numV; ++v) {
    for (int axis = 0; axis < 3; ++axis) {
      const double value = positions_(v, axis);
      if (!std::isfinite(value)) {
        throw InvalidMeshError("vertex " + std::to_string(v) + " has a non-finite coordinate (" +
                               nonFiniteName(value) + ")");
      }
    }
  }

  const std::vector<Index>& offsets = faces_.offsets;
  const Index numIndices = static_cast<Index>(faces_.indices.size());
  bool wellFormed = !offsets.empty() && offsets.front() == 0 && offsets.back() == numIndices;
  for (std::size_t f = 1; wellFormed && f < offsets.size(); ++f) {
    wellFormed = offsets[f] >= offsets[f - 1];
  }
  if (!wellFormed) {
    throw InvalidMeshError(
        "the face list is malformed: its offsets must start at 0, never decrease and end at the "
        "number of indices (" +
        std::to_string(numIndices) + ")");
  }
  if (numFaces() == 0) throw InvalidMeshError("the mesh has no faces");
  // Vertex ids must fit the 32-bit halves of the pair keys used for diagonals.
  if (numV >= (Index{1} << 32)) {
    throw InvalidMeshError("the mesh has " + std::to_string(numV) +
                           " vertices; at most 2^32 - 1 are supported");
  }

  halfedgeFace_.resize(numIndices);
  maxDegree_ = 0;
  std::vector<Index> sortedCorners;
  for (Index f = 0; f < numFaces(); ++f) {
    const Index degree = faces_.degree(f);
    const std::string face = "face " + std::to_string(f);
    if (degree < 3) {
      throw InvalidMeshError(face + " has " + std::to_string(degree) +
                             " vertices; a face needs at least 3");
    }
    maxDegree_ = std::max(maxDegree_, degree);
    for (Index c = 0; c < degree; ++c) {
      const Index v = faces_.vertex(f, c);
      if (v < 0 || v >= numV) {
        throw InvalidMeshError(face + " refers to vertex " + std::to_string(v) +
                               ", but the mesh has " + std::to_string(numV) + " vertices");
      }
      halfedgeFace_[faces_.offsets[f] + c] = f;
    }
    // Sorting a copy keeps huge polygons from making this check quadratic.
    sortedCorners.assign(faces_.indices.begin() + faces_.offsets[f],
                         faces_.indices.begin() + faces_.offsets[f + 1]);
    std::sort(sortedCorners.begin(), sortedCorners.end());
    const auto repeated = std::adjacent_find(sortedCorners.begin(), sortedCorners.end());
    if (repeated != sortedCorners.end()) {
      throw InvalidMeshError(face + " repeats vertex " + std::to_string(*repeated));
    }
    for (Index c = 0; c < degree; ++c) {
      const Index a = faces_.vertex(f, c);
      const Index b = faces_.vertex(f, (c + 1) % degree);
      if (positions_.row(a) == positions_.row(b)) {
        throw InvalidMeshError("edge (" + std::to_string(a) + ", " + std::to_string(b) + ") of " +
                               face + " has zero length (vertices " + std::to_string(a) + " and " +
                               std::to_string(b) + " coincide)");
      }
    }
    // Coinciding corners that are not neighbours give a zero-length diagonal, a zero that the
    // polygon's cross-ratios and compatibility conditions divide by.
    if (degree > 3) {
      const auto coordinatesOf = [&](Index v) {
        return std::array<double, 3>{positions_(v, 0), positions_(v, 1), positions_(v, 2)};
      };
      std::sort(sortedCorners.begin(), sortedCorners.end(),
                [&](Index a, Index b) { return coordinatesOf(a) < coordinatesOf(b); });
      const auto coinciding = std::adjacent_find(
          sortedCorners.begin(), sortedCorners.end(),
          [&](Index a, Index b) { return coordinatesOf(a) == coordinatesOf(b); });
      if (coinciding != sortedCorners.end()) {
        const Index a = std::min(coinciding[0], coinciding[1]);
        const Index b = std::max(coinciding[0], coinciding[1]);
        throw InvalidMeshError(face + " has vertices " + std::to_string(a) + " and " +
                               std::to_string(b) +
                               " at the same point (a diagonal of zero length)");
      }
    }
  }
}

void PolygonMesh::buildEdges() {
  const Index numH = numHalfedges();
  std::vector<HalfedgeKey> keys(numH);
  for (Index h = 0; h < numH; ++h) {
    const Index a = tail(h);
    const Index b = head(h);
    keys[h] = {std::min(a, b), std::max(a, b), h};
  }
  std::sort(keys.begin(), keys.end());

  // groupStart[g] .. groupStart[g + 1] - 1 are the sides of one undirected edge, smallest first.
  std::vector<Index> groupStart;
  std::vector<Index> halfedgeGroup(numH);
  for (Index s = 0; s < numH; ++s) {
    if (s == 0 || keys[s].low != keys[s - 1].low || keys[s].high != keys[s - 1].high) {
      groupStart.push_back(s);
    }
    halfedgeGroup[keys[s].halfedge] = static_cast<Index>(groupStart.size()) - 1;
  }
  groupStart.push_back(numH);

  twin_.assign(numH, -1);
  halfedgeEdge_.assign(numH, -1);
  edgeHalfedge_.clear();
  edgeHalfedge_.reserve(groupStart.size());
  // Edges are numbered by their first half-edge, so errors and edge order follow the face order.
  for (Index h = 0; h < numH; ++h) {
    const Index group = halfedgeGroup[h];
    const Index first = groupStart[group];
    if (keys[first].halfedge != h) continue;
    const Index count = groupStart[group + 1] - first;
    const std::string edge = edgeName(keys[first].low, keys[first].high);
    if (count > 2) {
      for (Index s = first; s < first + count; ++s) {
        for (Index t = s + 1; t < first + count; ++t) {
          const Index f = halfedgeFace_[keys[s].halfedge], g = halfedgeFace_[keys[t].halfedge];
          if (sameCycle(faces_, f, g)) throw InvalidMeshError(duplicateFaceMessage(f, g));
        }
      }
      std::string faceList;
      for (Index s = first; s < first + count; ++s) {
        if (!faceList.empty()) faceList += ", ";
        faceList += std::to_string(halfedgeFace_[keys[s].halfedge]);
      }
      throw InvalidMeshError("edge " + edge + " is shared by " + std::to_string(count) +
                             " faces (" + faceList + "); the mesh is non-manifold");
    }
    const Index e = numEdges();
    edgeHalfedge_.push_back(h);
    halfedgeEdge_[h] = e;
    if (count == 2) {
      const Index other = keys[first + 1].halfedge;
      if (tail(other) == tail(h)) {
        const Index f = halfedgeFace_[h], g = halfedgeFace_[other];
        if (sameCycle(faces_, f, g)) throw InvalidMeshError(duplicateFaceMessage(f, g));
        throw InvalidMeshError("faces " + std::to_string(f) + " and " + std::to_string(g) +
                               " have opposite orientations across edge " + edge);
      }
      twin_[h] = other;
      twin_[other] = h;
      halfedgeEdge_[other] = e;
    }
  }

  boundaryVertex_.assign(numVertices(), 0);
  referenced_.assign(numVertices(), 0);
  for (Index h = 0; h < numH; ++h) {
    referenced_[tail(h)] = 1;
    if (twin_[h] < 0) {
      boundaryVertex_[tail(h)] = 1;
      boundaryVertex_[head(h)] = 1;
    }
  }
}

void PolygonMesh::countVertexFans() {
  // Corners are identified with their outgoing half-edges; neighbours across an edge join a fan.
  const Index numH = numHalfedges();
  UnionFind fans(numH);
  for (Index h = 0; h < numH; ++h) {
    if (twin_[h] >= 0) fans.unite(h, next(twin_[h]));
  }
  vertexFans_.assign(numVertices(), 0);
  for (Index h = 0; h < numH; ++h) {
    if (fans.find(h) == h) ++vertexFans_[tail(h)];
  }
}

void PolygonMesh::buildExtendedEdges() {
  extendedEdges_.clear();
  extendedEdges_.reserve(numEdges());
  std::unordered_set<std::uint64_t> known;
  if (maxDegree_ > 3) known.reserve(2 * static_cast<std::size_t>(numEdges()));
  for (Index e = 0; e < numEdges(); ++e) {
    const Index h = edgeHalfedge_[e];
    extendedEdges_.push_back({tail(h), head(h)});
    if (maxDegree_ > 3) known.insert(pairKey(tail(h), head(h)));
  }
  if (maxDegree_ == 3) return;  // Triangles have no diagonals.
  for (Index f = 0; f < numFaces(); ++f) {
    const Index degree = faces_.degree(f);
    for (Index c = 0; c < degree; ++c) {
      // Corner pairs (c, d) with d > c + 1 and not wrapping round to c are the diagonals.
      const Index last = c == 0 ? degree - 2 : degree - 1;
      for (Index d = c + 2; d <= last; ++d) {
        const Index a = faces_.vertex(f, c);
        const Index b = faces_.vertex(f, d);
        if (known.insert(pairKey(a, b)).second) extendedEdges_.push_back({a, b});
      }
    }
  }
}

void PolygonMesh::buildFlaps() {
  flaps_.clear();
  for (Index e = 0; e < numEdges(); ++e) {
    const Index ik = edgeHalfedge_[e];
    const Index ki = twin_[ik];
    if (ki < 0) continue;
    Flap flap;
    flap.edge = e;
    flap.i = tail(ik);
    flap.k = head(ik);
    flap.j = head(next(ki));
    flap.l = head(next(ik));
    flap.f = halfedgeFace_[ki];
    flap.g = halfedgeFace_[ik];
    flaps_.push_back(flap);
  }
}

void PolygonMesh::buildComponents() {
  const Index numV = numVertices();
  UnionFind components(numV);
  for (Index h = 0; h < numHalfedges(); ++h) components.unite(tail(h), head(h));

  // Components are numbered by their smallest vertex so the ids do not depend on the union order.
  vertexComponent_.assign(numV, -1);
  std::vector<Index> rootComponent(numV, -1);
  numComponents_ = 0;
  Vector3 low = Vector3::Constant(std::numeric_limits<double>::infinity());
  Vector3 high = -low;
  for (Index v = 0; v < numV; ++v) {
    if (!referenced_[v]) continue;
    const Index root = components.find(v);
    if (rootComponent[root] < 0) rootComponent[root] = numComponents_++;
    vertexComponent_[v] = rootComponent[root];
    const Vector3 p = positions_.row(v).transpose();
    low = low.cwiseMin(p);
    high = high.cwiseMax(p);
  }
  bboxDiagonal_ = (high - low).norm();
}

PolygonList polygonsFromArray(
    const Eigen::Ref<const Eigen::Matrix<Index, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>&
        faces) {
  if (faces.cols() < 3) {
    throw InvalidMeshError("the face array has " + std::to_string(faces.cols()) +
                           " columns; a face needs at least 3 vertices");
  }
  PolygonList polygons;
  polygons.offsets.reserve(faces.rows() + 1);
  polygons.indices.reserve(faces.rows() * faces.cols());
  for (Index f = 0; f < faces.rows(); ++f) {
    for (Index c = 0; c < faces.cols(); ++c) polygons.indices.push_back(faces(f, c));
    polygons.offsets.push_back(static_cast<Index>(polygons.indices.size()));
  }
  return polygons;
}

}  // namespace moebius
