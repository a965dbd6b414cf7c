// Helpers shared by the native tests: the ../shared data and small oracles.
#pragma once

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <complex>
#include <filesystem>
#include <string>

#include "moebius/io.h"
#include "moebius/mesh.h"
#include "moebius/types.h"

namespace moebius::testing {

inline std::filesystem::path sharedDir() { return std::filesystem::path(MOEBIUS_SHARED_DIR); }
inline bool haveShared() { return std::filesystem::is_directory(sharedDir() / "meshes"); }
inline std::string sharedMesh(const std::string& name) {
  return (sharedDir() / "meshes" / name).string();
}
inline std::string sharedCase(const std::string& name) {
  return (sharedDir() / "cases" / name).string();
}

#define MOEBIUS_REQUIRE_SHARED()         \
  if (!::moebius::testing::haveShared()) \
  GTEST_SKIP() << "../shared not found (the meshes and cases live beside the project)"

/// The Möbius map of the plane taking z1, z2, z3 to w1, w2, w3.
struct MoebiusMap {
  Complex z1, z2, z3, w1, w2, w3;
  Complex operator()(Complex z) const {
    // s = cross-ratio sending (z1, z2, z3) to (0, 1, infinity); then invert the same for w.
    const Complex s = ((z - z1) * (z2 - z3)) / ((z - z3) * (z2 - z1));
    const Complex a = w2 - w3, b = w2 - w1;
    return (w1 * a - s * w3 * b) / (a - s * b);
  }
};

/// Largest distance between corresponding rows.
inline double maxDistance(const Positions& a, const Positions& b) {
  return (a - b).rowwise().norm().maxCoeff();
}
/// Bounding-box diagonal.
inline double sizeOf(const Positions& p) {
  return (p.colwise().maxCoeff() - p.colwise().minCoeff()).norm();
}
/// Applies f to every row.
template <typename Map>
Positions mapped(const Positions& p, Map f) {
  Positions out(p.rows(), 3);
  for (Index v = 0; v < p.rows(); ++v) out.row(v) = f(Vector3(p.row(v).transpose())).transpose();
  return out;
}
inline Vector3 invert(const Vector3& p, const Vector3& centre, double radius) {
  const Vector3 d = p - centre;
  return centre + radius * radius * d / d.squaredNorm();
}
/// Two inversions and a similarity: an orientation-preserving Möbius map of space.
inline Vector3 spaceMoebius(const Vector3& p) {
  return 0.8 * invert(invert(p, Vector3(2.1, 0.4, -0.3), 1.7), Vector3(-0.5, 2.4, 0.9), 2.2) +
         Vector3(0.1, 0.2, -0.4);
}
/// x as float32 stores it (Blender's coordinates); through a volatile, as GCC 12 at -O3 dropped a
/// plain static_cast<float> round trip in a test.
inline double toFloat32(double x) {
  volatile float stored = static_cast<float>(x);
  return stored;
}
/// Pins on the vertices of a quad grid `p` with square cells of side `cell` within 1.05 cells
/// of two grid vertices: four quads each, fully pinned. The first block stays, the second turns
/// by 0.3 about z and moves by a cell along y and `lift` along z; targets rounded to float32 as
/// Blender stores them.
inline std::vector<Pin> pinnedQuadBlocks(const Positions& p, double cell, const Vector3& first,
                                         const Vector3& second, double lift) {
  const Eigen::Matrix3d turn = Eigen::AngleAxisd(0.3, Vector3::UnitZ()).toRotationMatrix();
  std::vector<Pin> pins;
  for (const Vector3* centre : {&first, &second}) {
    for (Index v = 0; v < p.rows(); ++v) {
      const Vector3 d = p.row(v).transpose() - *centre;
      if (std::abs(d.x()) > 1.05 * cell || std::abs(d.y()) > 1.05 * cell) continue;
      const Vector3 t = centre == &first ? Vector3(p.row(v).transpose())
                                         : Vector3(second + turn * d + Vector3(0.0, cell, lift));
      pins.push_back({v, Vector3(toFloat32(t.x()), toFloat32(t.y()), toFloat32(t.z()))});
    }
  }
  return pins;
}
/// Whether a side of flap f (ij, jk, kl, li: the edges its length cross-ratio uses) joins two
/// pinned vertices, so that the pins alone decide part of its cross-ratio.
inline bool hasPinnedSide(const Flap& f, const std::vector<char>& pinned) {
  const Index sides[4][2] = {{f.i, f.j}, {f.j, f.k}, {f.k, f.l}, {f.l, f.i}};
  for (const auto& side : sides) {
    if (pinned[side[0]] && pinned[side[1]]) return true;
  }
  return false;
}
/// Every face's largest cross-ratio change (`errors`, #F) below `freeBound`, or below
/// `pinnedBound` where all of its vertices are pinned (the targets alone decide those).
inline void expectCrossRatiosKept(const PolygonMesh& mesh, const Vector& errors,
                                  const std::vector<Pin>& pins, double pinnedBound,
                                  double freeBound) {
  std::vector<char> pinned(mesh.numVertices(), 0);
  for (const Pin& pin : pins) pinned[pin.vertex] = 1;
  for (Index f = 0; f < mesh.numFaces(); ++f) {
    bool allPinned = true;
    for (Index c = 0; c < mesh.faceDegree(f); ++c) {
      allPinned = allPinned && pinned[mesh.faceVertex(f, c)];
    }
    EXPECT_LT(errors[f], allPinned ? pinnedBound : freeBound) << "face " << f;
  }
}
/// A Möbius map of the plane z = const.
inline Vector3 planarMoebius(const Vector3& p) {
  const MoebiusMap map{{0, 0}, {1, 0}, {0, 1}, {0.1, -0.05}, {1.2, 0.1}, {-0.1, 0.9}};
  const Complex w = map({p.x(), p.y()});
  return {w.real(), w.imag(), p.z()};
}

}  // namespace moebius::testing
