// Reading quaternions from the unknowns and writing residuals and Jacobian blocks, shared by
// the quaternionic residual sets.
#pragma once

#include "moebius/algebra.h"
#include "moebius/types.h"

namespace moebius::detail {

inline Quaternion quaternionAt(const Vector& x, Index offset) {
  return {x[offset], x[offset + 1], x[offset + 2], x[offset + 3]};
}
inline void putQuaternion(double* residual, const Quaternion& q) {
  residual[0] = q.r();
  residual[1] = q.x();
  residual[2] = q.y();
  residual[3] = q.z();
}
/// Writes `block` at (row, column) into a row-major Jacobian with K columns.
template <typename Block>
inline void putBlock(double* jacobian, int K, int row, int column, const Block& block) {
  for (int r = 0; r < block.rows(); ++r) {
    for (int c = 0; c < block.cols(); ++c) jacobian[(row + r) * K + column + c] = block(r, c);
  }
}

}  // namespace moebius::detail
