// Reading quaternions from the unknowns and writing residuals, Jacobian and Hessian blocks,
// shared by the residual sets.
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

/// Adds `block` at (row, column) and its transpose at (column, row) to a row-major K by K
/// Hessian: a mixed second-derivative block of a symmetric matrix.
template <typename Block>
inline void addMixedBlock(double* hessian, int K, int row, int column, const Block& block) {
  for (int r = 0; r < block.rows(); ++r) {
    for (int c = 0; c < block.cols(); ++c) {
      hessian[(row + r) * K + column + c] += block(r, c);
      hessian[(column + c) * K + row + r] += block(r, c);
    }
  }
}
/// The Hessian of <w, conj(A) q B> in (A, B): its (B, A) block is leftMatrix(conj(q))
/// rightMatrix(w), since that is the derivative in A of the gradient in B, conj(q) A w.
inline Eigen::Matrix4d bilinearReciprocalBlock(const Quaternion& q, const Quaternion& w) {
  return q.conj().leftMatrix() * w.rightMatrix();
}

}  // namespace moebius::detail
