// Helpers shared by the native tests: the ../shared data and small oracles.
#pragma once

#include <gtest/gtest.h>

#include <complex>
#include <filesystem>
#include <string>

#include "moebius/io.h"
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

#define MOEBIUS_REQUIRE_SHARED()                                                          \
  if (!::moebius::testing::haveShared())                                                  \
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

}  // namespace moebius::testing
