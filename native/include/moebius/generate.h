// Generated meshes for tests, benchmarks and the demo.
#pragma once

#include <cstdint>

#include "moebius/types.h"

namespace moebius {

struct GeneratedMesh {
  Positions positions;  ///< #V by 3
  PolygonList faces;    ///< counter-clockwise seen from +z for planar meshes
};

/// Triangulated rectangle [0, width] x [0, height] in z = 0 with nx by ny cells, each split
/// along alternating diagonals.
GeneratedMesh triangleGrid(Index nx, Index ny, double width = 1.0, double height = 1.0);
/// Quad grid [0, width] x [0, height] in z = 0 with nx by ny cells.
GeneratedMesh quadGrid(Index nx, Index ny, double width = 1.0, double height = 1.0);
/// Unit disc in z = 0 from `rings` concentric rings (ring r has 6 r vertices), triangulated.
GeneratedMesh disc(Index rings);
/// Delaunay triangulation of `count` uniform random points in the unit square plus its
/// corners, in z = 0 (deterministic for a seed).
GeneratedMesh randomDelaunay(Index count, std::uint64_t seed);
/// UV sphere of radius 1 with `stacks` by `slices` cells, triangulated, closed.
GeneratedMesh uvSphere(Index stacks, Index slices);
/// Circular quad net of a surface of revolution (parallels and meridians of a torus-like
/// band): every quad is an isosceles trapezoid, so concyclic. Open band, `rings` by `segments`.
GeneratedMesh circularQuadBand(Index rings, Index segments);

}  // namespace moebius
