// Benchmark inputs shared by bench_planar and profile_planar: woody_pull from the shared data
// and generated planar meshes with a handle pin set.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "moebius/generate.h"
#include "moebius/io.h"
#include "moebius/types.h"

namespace moebius_bench {

using moebius::Index;

struct CaseInput {
  moebius::Positions positions;
  moebius::PolygonList faces;
  std::vector<moebius::Pin> pins;
};

// The vertices nearest to the 4 corners of a square, one per corner and distinct.
inline std::vector<Index> nearestToCorners(const moebius::Positions& positions, double cx,
                                           double cy, double halfSide) {
  const double corners[4][2] = {{-1, -1}, {1, -1}, {1, 1}, {-1, 1}};
  std::vector<Index> chosen;
  for (const auto& corner : corners) {
    const double px = cx + corner[0] * halfSide, py = cy + corner[1] * halfSide;
    Index best = -1;
    double bestDistance = std::numeric_limits<double>::infinity();
    for (Index v = 0; v < positions.rows(); ++v) {
      if (std::find(chosen.begin(), chosen.end(), v) != chosen.end()) continue;
      const double d = std::hypot(positions(v, 0) - px, positions(v, 1) - py);
      if (d < bestDistance) {
        bestDistance = d;
        best = v;
      }
    }
    chosen.push_back(best);
  }
  return chosen;
}

// Anchors: 4 vertices around 10% of the width, kept. Handle: 4 vertices around 90% of the
// width, rotated by 20 degrees about their centre and moved up by 20% of the height. The groups
// span a fixed fraction of the size, so the deformation is the same at every resolution.
inline std::vector<moebius::Pin> handlePins(const moebius::Positions& positions) {
  const Eigen::Vector3d lo = positions.colwise().minCoeff(), hi = positions.colwise().maxCoeff();
  const double width = hi.x() - lo.x(), height = hi.y() - lo.y();
  const double halfSide = 0.03 * std::hypot(width, height);
  const double midY = lo.y() + 0.5 * height;
  std::vector<moebius::Pin> pins;
  for (Index v : nearestToCorners(positions, lo.x() + 0.1 * width, midY, halfSide)) {
    pins.push_back({v, positions.row(v).transpose()});
  }
  const std::vector<Index> handle =
      nearestToCorners(positions, lo.x() + 0.9 * width, midY, halfSide);
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (Index v : handle) centre += positions.row(v).transpose() / 4.0;
  const double angle = 20.0 * 3.14159265358979323846 / 180.0;
  const double c = std::cos(angle), s = std::sin(angle);
  for (Index v : handle) {
    const Eigen::Vector3d d = positions.row(v).transpose() - centre;
    const Eigen::Vector3d target(centre.x() + c * d.x() - s * d.y(),
                                 centre.y() + 0.2 * height + s * d.x() + c * d.y(),
                                 positions(v, 2));
    pins.push_back({v, target});
  }
  return pins;
}

// A generated planar mesh of about `faces` triangles: "disc" (concentric rings) or "delaunay"
// (random points in the unit square, fixed seed), with handlePins.
inline CaseInput generatedCase(const std::string& generator, Index faces) {
  moebius::GeneratedMesh mesh;
  if (generator == "disc") {
    // disc(R) has 6 R^2 triangles.
    const double rings = std::sqrt(static_cast<double>(faces) / 6.0);
    mesh = moebius::disc(std::max<Index>(2, std::llround(rings)));
  } else {
    // n interior points plus the 4 corners give 2 n + 2 triangles.
    mesh = moebius::randomDelaunay(std::max<Index>(1, (faces - 2) / 2), 2024);
  }
  CaseInput input;
  input.positions = std::move(mesh.positions);
  input.faces = std::move(mesh.faces);
  input.pins = handlePins(input.positions);
  return input;
}

inline CaseInput woodyCase(const std::string& shared) {
  moebius::ObjMesh obj = moebius::readObj(shared + "/meshes/woody.obj");
  CaseInput input;
  input.positions = std::move(obj.positions);
  input.faces = std::move(obj.faces);
  input.pins = moebius::readPins(shared + "/cases/woody_pull.csv");
  return input;
}

}  // namespace moebius_bench
