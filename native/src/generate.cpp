#include "moebius/generate.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <random>
#include <string>
#include <utility>

#include "moebius/algebra.h"

namespace moebius {
namespace {

void requireAtLeast(const char* function, const char* name, Index value, Index minimum) {
  if (value < minimum) {
    throw InvalidArgumentError(std::string(function) + ": " + name + " must be at least " +
                               std::to_string(minimum) + " (got " + std::to_string(value) + ")");
  }
}

void requirePositive(const char* function, const char* name, double value) {
  if (!(std::isfinite(value) && value > 0.0)) {
    throw InvalidArgumentError(std::string(function) + ": " + name +
                               " must be positive and finite (got " + std::to_string(value) + ")");
  }
}

Positions gridPositions(Index nx, Index ny, double width, double height) {
  Positions positions((nx + 1) * (ny + 1), 3);
  for (Index y = 0; y <= ny; ++y) {
    for (Index x = 0; x <= nx; ++x) {
      positions.row(y * (nx + 1) + x) << width * x / nx, height * y / ny, 0.0;
    }
  }
  return positions;
}

// Two's complement 128-bit integer with just the operations the in-circle test needs; portable
// where the compiler has no __int128.
class Int128 {
 public:
  static Int128 product(std::int64_t a, std::int64_t b) {
    const bool negative = (a < 0) != (b < 0);
    const std::uint64_t x = magnitude(a), y = magnitude(b);
    const std::uint64_t xLow = x & 0xffffffffu, xHigh = x >> 32;
    const std::uint64_t yLow = y & 0xffffffffu, yHigh = y >> 32;
    const std::uint64_t lowLow = xLow * yLow, lowHigh = xLow * yHigh;
    const std::uint64_t highLow = xHigh * yLow, highHigh = xHigh * yHigh;
    const std::uint64_t middle = (lowLow >> 32) + (lowHigh & 0xffffffffu) + (highLow & 0xffffffffu);
    Int128 result;
    result.low_ = (middle << 32) | (lowLow & 0xffffffffu);
    result.high_ = highHigh + (lowHigh >> 32) + (highLow >> 32) + (middle >> 32);
    return negative ? -result : result;
  }

  Int128 operator-() const {
    Int128 result;
    result.low_ = ~low_ + 1;
    result.high_ = ~high_ + (result.low_ == 0 ? 1 : 0);
    return result;
  }

  Int128 operator+(const Int128& other) const {
    Int128 result;
    result.low_ = low_ + other.low_;
    result.high_ = high_ + other.high_ + (result.low_ < low_ ? 1 : 0);
    return result;
  }

  int sign() const {
    if (high_ >> 63) return -1;
    return (high_ | low_) != 0 ? 1 : 0;
  }

 private:
  static std::uint64_t magnitude(std::int64_t value) {
    // Negating in unsigned arithmetic is defined even for the most negative value.
    return value < 0 ? ~static_cast<std::uint64_t>(value) + 1 : static_cast<std::uint64_t>(value);
  }

  std::uint64_t low_ = 0, high_ = 0;
};

// Incremental Delaunay triangulation of points on an integer lattice inside a square whose
// corners are the first four points. Lattice coordinates make orientation and in-circle tests
// exact in 64- and 128-bit integers, so no input can make the flips loop or the walk get lost.
class LatticeDelaunay {
 public:
  using Coordinate = std::int64_t;
  struct Point {
    Coordinate x, y;
  };

  explicit LatticeDelaunay(Coordinate size) {
    points_ = {{0, 0}, {size, 0}, {size, size}, {0, size}};
    triangles_.push_back({{0, 1, 2}, {-1, 1, -1}});
    triangles_.push_back({{0, 2, 3}, {-1, -1, 0}});
  }

  // Inserts p strictly inside the square; returns false (and changes nothing) when p lies on an
  // existing vertex or edge.
  bool insert(const Point& p) {
    Index t = lastTriangle_;
    for (;;) {
      const Triangle& tri = triangles_[t];
      int crossing = -1;
      bool onEdge = false;
      for (int side = 0; side < 3; ++side) {
        const auto sign =
            orientation(points_[tri.v[(side + 1) % 3]], points_[tri.v[(side + 2) % 3]], p);
        if (sign < 0) {
          crossing = side;
          break;
        }
        if (sign == 0) onEdge = true;
      }
      if (crossing < 0) {
        if (onEdge) return false;
        break;
      }
      t = tri.n[crossing];
    }
    splitTriangle(t, p);
    return true;
  }

  const std::vector<Point>& points() const { return points_; }

  PolygonList faces() const {
    PolygonList list;
    for (const Triangle& tri : triangles_) list.add({tri.v[0], tri.v[1], tri.v[2]});
    return list;
  }

 private:
  // Vertex v[s] is opposite the neighbour n[s] (-1 outside the square).
  struct Triangle {
    std::array<Index, 3> v;
    std::array<Index, 3> n;
  };

  // Exact: lattice differences have at most 31 bits, so both products fit in 64 bits.
  static int orientation(const Point& a, const Point& b, const Point& c) {
    const std::int64_t det = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
    return (det > 0) - (det < 0);
  }

  // Positive when d is strictly inside the circumcircle of the counter-clockwise triangle abc.
  // Each term is a 62-bit minor times a 62-bit lifted length, summed exactly in 128 bits.
  static int inCircle(const Point& a, const Point& b, const Point& c, const Point& d) {
    const std::int64_t adx = a.x - d.x, ady = a.y - d.y;
    const std::int64_t bdx = b.x - d.x, bdy = b.y - d.y;
    const std::int64_t cdx = c.x - d.x, cdy = c.y - d.y;
    const std::int64_t aLift = adx * adx + ady * ady;
    const std::int64_t bLift = bdx * bdx + bdy * bdy;
    const std::int64_t cLift = cdx * cdx + cdy * cdy;
    const Int128 det = Int128::product(adx * bdy - ady * bdx, cLift) +
                       Int128::product(bdx * cdy - bdy * cdx, aLift) +
                       Int128::product(cdx * ady - cdy * adx, bLift);
    return det.sign();
  }

  int sideFacing(Index t, Index neighbour) const {
    const Triangle& tri = triangles_[t];
    return tri.n[0] == neighbour ? 0 : (tri.n[1] == neighbour ? 1 : 2);
  }

  void replaceNeighbour(Index t, Index from, Index to) {
    if (t >= 0) triangles_[t].n[sideFacing(t, from)] = to;
  }

  void splitTriangle(Index t, const Point& p) {
    const Index v = static_cast<Index>(points_.size());
    points_.push_back(p);
    const Triangle old = triangles_[t];
    const Index t1 = static_cast<Index>(triangles_.size());
    const Index t2 = t1 + 1;
    const auto [a, b, c] = old.v;
    const auto [na, nb, nc] = old.n;
    // The new vertex sits at slot 0 of each child, so side 0 of each faces the old triangle edge.
    triangles_[t] = {{v, b, c}, {na, t1, t2}};
    triangles_.push_back({{v, c, a}, {nb, t2, t}});
    triangles_.push_back({{v, a, b}, {nc, t, t1}});
    replaceNeighbour(nb, t, t1);
    replaceNeighbour(nc, t, t2);
    lastTriangle_ = t;
    flipStack_ = {t, t1, t2};
    while (!flipStack_.empty()) {
      const Index s = flipStack_.back();
      flipStack_.pop_back();
      legalize(s);
    }
  }

  // Triangle s has the new vertex at slot 0; flips the opposite edge if it is not Delaunay.
  void legalize(Index s) {
    const Index u = triangles_[s].n[0];
    if (u < 0) return;
    const auto [p, b, c] = triangles_[s].v;
    const int side = sideFacing(u, s);
    const Index d = triangles_[u].v[side];
    if (inCircle(points_[p], points_[b], points_[c], points_[d]) <= 0) return;
    // u = (d, c, b) rotated so d is at `side`; its neighbours across (d, c) and (b, d) survive.
    const Index acrossDC = triangles_[u].n[(side + 2) % 3];
    const Index acrossBD = triangles_[u].n[(side + 1) % 3];
    const Index sAcrossPB = triangles_[s].n[2];
    const Index sAcrossCP = triangles_[s].n[1];
    triangles_[s] = {{p, b, d}, {acrossBD, u, sAcrossPB}};
    triangles_[u] = {{p, d, c}, {acrossDC, sAcrossCP, s}};
    replaceNeighbour(acrossBD, u, s);
    replaceNeighbour(sAcrossCP, s, u);
    flipStack_.push_back(s);
    flipStack_.push_back(u);
  }

  std::vector<Point> points_;
  std::vector<Triangle> triangles_;
  std::vector<Index> flipStack_;
  Index lastTriangle_ = 0;
};

// Position along a Hilbert curve, so consecutive insertions are neighbours and walks stay short.
std::uint64_t hilbertIndex(std::uint32_t x, std::uint32_t y, int bits) {
  std::uint64_t index = 0;
  for (std::uint32_t s = std::uint32_t{1} << (bits - 1); s > 0; s >>= 1) {
    const std::uint32_t rx = (x & s) ? 1 : 0;
    const std::uint32_t ry = (y & s) ? 1 : 0;
    index += static_cast<std::uint64_t>(s) * s * ((3 * rx) ^ ry);
    if (ry == 0) {
      if (rx == 1) {
        x = s - 1 - (x & (s - 1)) + (x & ~(s - 1));
        y = s - 1 - (y & (s - 1)) + (y & ~(s - 1));
      }
      std::swap(x, y);
    }
  }
  return index;
}

}  // namespace

GeneratedMesh triangleGrid(Index nx, Index ny, double width, double height) {
  requireAtLeast("triangleGrid", "nx", nx, 1);
  requireAtLeast("triangleGrid", "ny", ny, 1);
  requirePositive("triangleGrid", "width", width);
  requirePositive("triangleGrid", "height", height);
  GeneratedMesh mesh;
  mesh.positions = gridPositions(nx, ny, width, height);
  for (Index y = 0; y < ny; ++y) {
    for (Index x = 0; x < nx; ++x) {
      const Index v00 = y * (nx + 1) + x, v10 = v00 + 1;
      const Index v01 = v00 + nx + 1, v11 = v01 + 1;
      if ((x + y) % 2 == 0) {
        mesh.faces.add({v00, v10, v11});
        mesh.faces.add({v00, v11, v01});
      } else {
        mesh.faces.add({v00, v10, v01});
        mesh.faces.add({v10, v11, v01});
      }
    }
  }
  return mesh;
}

GeneratedMesh quadGrid(Index nx, Index ny, double width, double height) {
  requireAtLeast("quadGrid", "nx", nx, 1);
  requireAtLeast("quadGrid", "ny", ny, 1);
  requirePositive("quadGrid", "width", width);
  requirePositive("quadGrid", "height", height);
  GeneratedMesh mesh;
  mesh.positions = gridPositions(nx, ny, width, height);
  for (Index y = 0; y < ny; ++y) {
    for (Index x = 0; x < nx; ++x) {
      const Index v00 = y * (nx + 1) + x;
      mesh.faces.add({v00, v00 + 1, v00 + nx + 2, v00 + nx + 1});
    }
  }
  return mesh;
}

GeneratedMesh disc(Index rings) {
  requireAtLeast("disc", "rings", rings, 1);
  GeneratedMesh mesh;
  mesh.positions.resize(1 + 3 * rings * (rings + 1), 3);
  mesh.positions.row(0) << 0.0, 0.0, 0.0;
  // ringStart(r) is the index of the first vertex of ring r (ring 0 is the centre).
  const auto ringStart = [](Index r) { return r == 0 ? Index{0} : 1 + 3 * r * (r - 1); };
  for (Index r = 1; r <= rings; ++r) {
    const double radius = static_cast<double>(r) / rings;
    for (Index t = 0; t < 6 * r; ++t) {
      const double angle = 2.0 * kPi * t / (6 * r);
      mesh.positions.row(ringStart(r) + t) << radius * std::cos(angle), radius * std::sin(angle),
          0.0;
    }
  }
  for (Index t = 0; t < 6; ++t) mesh.faces.add({0, 1 + t, 1 + (t + 1) % 6});
  for (Index r = 2; r <= rings; ++r) {
    const Index inner = 6 * (r - 1), outer = 6 * r;
    const Index innerStart = ringStart(r - 1), outerStart = ringStart(r);
    // Zip the two rings by angle: advance whichever ring's next vertex comes first.
    Index a = 0, b = 0;
    while (a < inner || b < outer) {
      const Index va = innerStart + a % inner, vb = outerStart + b % outer;
      const bool advanceOuter = a == inner || (b < outer && (b + 1) * inner <= (a + 1) * outer);
      if (advanceOuter) {
        mesh.faces.add({va, vb, outerStart + (b + 1) % outer});
        ++b;
      } else {
        mesh.faces.add({va, vb, innerStart + (a + 1) % inner});
        ++a;
      }
    }
  }
  return mesh;
}

GeneratedMesh randomDelaunay(Index count, std::uint64_t seed) {
  requireAtLeast("randomDelaunay", "count", count, 0);
  constexpr int kBits = 30;
  constexpr LatticeDelaunay::Coordinate kSize = LatticeDelaunay::Coordinate{1} << kBits;
  std::mt19937_64 random(seed);
  std::uniform_int_distribution<LatticeDelaunay::Coordinate> interior(1, kSize - 1);
  const auto draw = [&]() {
    const LatticeDelaunay::Coordinate x = interior(random);
    return LatticeDelaunay::Point{x, interior(random)};
  };

  std::vector<LatticeDelaunay::Point> samples(count);
  for (auto& p : samples) p = draw();
  std::vector<std::pair<std::uint64_t, Index>> order(count);
  for (Index i = 0; i < count; ++i) {
    const auto hx = static_cast<std::uint32_t>(samples[i].x >> (kBits - 16));
    const auto hy = static_cast<std::uint32_t>(samples[i].y >> (kBits - 16));
    order[i] = {hilbertIndex(hx, hy, 16), i};
  }
  std::sort(order.begin(), order.end());

  LatticeDelaunay triangulation(kSize);
  for (const auto& entry : order) {
    // A sample on an existing vertex or edge is replaced by a fresh one; that is rare enough
    // to leave the distribution uniform and still deterministic for the seed.
    LatticeDelaunay::Point p = samples[entry.second];
    while (!triangulation.insert(p)) p = draw();
  }

  GeneratedMesh mesh;
  const auto& points = triangulation.points();
  mesh.positions.resize(static_cast<Index>(points.size()), 3);
  for (std::size_t v = 0; v < points.size(); ++v) {
    mesh.positions.row(static_cast<Index>(v)) << static_cast<double>(points[v].x) / kSize,
        static_cast<double>(points[v].y) / kSize, 0.0;
  }
  mesh.faces = triangulation.faces();
  return mesh;
}

GeneratedMesh uvSphere(Index stacks, Index slices) {
  requireAtLeast("uvSphere", "stacks", stacks, 2);
  requireAtLeast("uvSphere", "slices", slices, 3);
  GeneratedMesh mesh;
  const Index numV = 2 + (stacks - 1) * slices;
  const Index south = numV - 1;
  mesh.positions.resize(numV, 3);
  mesh.positions.row(0) << 0.0, 0.0, 1.0;
  mesh.positions.row(south) << 0.0, 0.0, -1.0;
  // Ring r = 1 .. stacks - 1 lies at polar angle pi r / stacks.
  const auto ringVertex = [&](Index r, Index s) { return 1 + (r - 1) * slices + s % slices; };
  for (Index r = 1; r < stacks; ++r) {
    const double polar = kPi * r / stacks;
    for (Index s = 0; s < slices; ++s) {
      const double azimuth = 2.0 * kPi * s / slices;
      mesh.positions.row(ringVertex(r, s)) << std::sin(polar) * std::cos(azimuth),
          std::sin(polar) * std::sin(azimuth), std::cos(polar);
    }
  }
  for (Index s = 0; s < slices; ++s) mesh.faces.add({0, ringVertex(1, s), ringVertex(1, s + 1)});
  for (Index r = 1; r + 1 < stacks; ++r) {
    for (Index s = 0; s < slices; ++s) {
      const Index a = ringVertex(r, s), b = ringVertex(r, s + 1);
      const Index c = ringVertex(r + 1, s), d = ringVertex(r + 1, s + 1);
      mesh.faces.add({a, c, d});
      mesh.faces.add({a, d, b});
    }
  }
  for (Index s = 0; s < slices; ++s) {
    mesh.faces.add({ringVertex(stacks - 1, s), south, ringVertex(stacks - 1, s + 1)});
  }
  return mesh;
}

GeneratedMesh circularQuadBand(Index rings, Index segments) {
  requireAtLeast("circularQuadBand", "rings", rings, 2);
  requireAtLeast("circularQuadBand", "segments", segments, 3);
  // Three quarters of the profile circle of a torus (major radius 2, minor radius 1), so the band
  // has both positive and negative curvature and is far from planar.
  constexpr double kMajorRadius = 2.0;
  constexpr double kProfileSpan = 1.5 * kPi;
  GeneratedMesh mesh;
  mesh.positions.resize(rings * segments, 3);
  for (Index r = 0; r < rings; ++r) {
    const double profile = kProfileSpan * (static_cast<double>(r) / (rings - 1) - 0.5);
    const double radius = kMajorRadius + std::cos(profile);
    const double height = std::sin(profile);
    for (Index s = 0; s < segments; ++s) {
      const double azimuth = 2.0 * kPi * s / segments;
      mesh.positions.row(r * segments + s) << radius * std::cos(azimuth),
          radius * std::sin(azimuth), height;
    }
  }
  for (Index r = 0; r + 1 < rings; ++r) {
    for (Index s = 0; s < segments; ++s) {
      const Index next = (s + 1) % segments;
      mesh.faces.add({r * segments + s, r * segments + next, (r + 1) * segments + next,
                      (r + 1) * segments + s});
    }
  }
  return mesh;
}

}  // namespace moebius
