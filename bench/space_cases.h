// Pins of benchmark cases that have no case file under shared/cases.
#pragma once

#include <algorithm>
#include <vector>

#include "moebius/types.h"

namespace moebius_bench {

using moebius::Index;

// Cheburashka has no case file. Anchors: the 4 lowest vertices (smallest y, the feet), kept.
// Handle: the 4 highest vertices (largest y, top of the head/ears), moved sideways (+x) by 10%
// of the bounding-box diagonal. 8 pins in all, not a patch.
inline std::vector<moebius::Pin> cheburashkaPins(const moebius::Positions& positions) {
  std::vector<Index> order(static_cast<size_t>(positions.rows()));
  for (Index v = 0; v < positions.rows(); ++v) order[static_cast<size_t>(v)] = v;
  std::sort(order.begin(), order.end(), [&](Index a, Index b) {
    return positions(a, 1) != positions(b, 1) ? positions(a, 1) < positions(b, 1) : a < b;
  });
  const Eigen::Vector3d lo = positions.colwise().minCoeff(), hi = positions.colwise().maxCoeff();
  const double shift = 0.1 * (hi - lo).norm();
  std::vector<moebius::Pin> pins;
  for (size_t n = 0; n < 4; ++n) {
    const Index v = order[n];
    pins.push_back({v, positions.row(v).transpose()});
  }
  for (size_t n = 0; n < 4; ++n) {
    const Index v = order[order.size() - 1 - n];
    pins.push_back({v, positions.row(v).transpose() + Eigen::Vector3d(shift, 0.0, 0.0)});
  }
  return pins;
}

}  // namespace moebius_bench
