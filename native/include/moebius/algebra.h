// Complex and quaternion algebra with the conventions of the whole library.
//
// Conventions (fixed once, used everywhere):
// - Complex numbers are std::complex<double>; a planar point (x, y) is z = x + i y.
// - A quaternion is q = (r, x, y, z) = r + x i + y j + z k with the Hamilton product
//   i^2 = j^2 = k^2 = ijk = -1. A 3D point (x, y, z) is the imaginary quaternion (0, x, y, z).
// - conj(q) = (r, -x, -y, -z); |q|^2 = q conj(q); q^-1 = conj(q) / |q|^2.
// - Real-block form: left multiplication by a is the 4x4 matrix leftMatrix(a) with
//   a * q = leftMatrix(a) * vec(q), right multiplication rightMatrix(a) with q * a =
//   rightMatrix(a) * vec(q); for complex numbers the 2x2 block is [Re -Im; Im Re].
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <complex>

#include "moebius/types.h"

namespace moebius {

inline constexpr double kPi = 3.14159265358979323846;

/// 2x2 real matrix of multiplication by the complex number a: vec(a z) = complexMatrix(a) vec(z).
inline Eigen::Matrix2d complexMatrix(Complex a) {
  Eigen::Matrix2d m;
  m << a.real(), -a.imag(), a.imag(), a.real();
  return m;
}

class Quaternion {
 public:
  Quaternion() = default;
  Quaternion(double r, double x, double y, double z) : r_(r), x_(x), y_(y), z_(z) {}
  /// The imaginary quaternion (0, v).
  static Quaternion imaginary(const Vector3& v) { return {0.0, v.x(), v.y(), v.z()}; }
  static Quaternion fromVector(const Vector4& v) { return {v[0], v[1], v[2], v[3]}; }
  static Quaternion identity() { return {1.0, 0.0, 0.0, 0.0}; }

  double r() const { return r_; }
  double x() const { return x_; }
  double y() const { return y_; }
  double z() const { return z_; }
  Vector3 vec() const { return {x_, y_, z_}; }
  Vector4 coeffs() const { return {r_, x_, y_, z_}; }

  Quaternion conj() const { return {r_, -x_, -y_, -z_}; }
  double squaredNorm() const { return r_ * r_ + x_ * x_ + y_ * y_ + z_ * z_; }
  double norm() const { return std::sqrt(squaredNorm()); }
  Quaternion inverse() const {
    const double n2 = squaredNorm();
    return {r_ / n2, -x_ / n2, -y_ / n2, -z_ / n2};
  }

  Quaternion operator+(const Quaternion& o) const {
    return {r_ + o.r_, x_ + o.x_, y_ + o.y_, z_ + o.z_};
  }
  Quaternion operator-(const Quaternion& o) const {
    return {r_ - o.r_, x_ - o.x_, y_ - o.y_, z_ - o.z_};
  }
  Quaternion operator-() const { return {-r_, -x_, -y_, -z_}; }
  Quaternion operator*(double s) const { return {r_ * s, x_ * s, y_ * s, z_ * s}; }
  /// Hamilton product.
  Quaternion operator*(const Quaternion& o) const {
    return {r_ * o.r_ - x_ * o.x_ - y_ * o.y_ - z_ * o.z_,
            r_ * o.x_ + x_ * o.r_ + y_ * o.z_ - z_ * o.y_,
            r_ * o.y_ - x_ * o.z_ + y_ * o.r_ + z_ * o.x_,
            r_ * o.z_ + x_ * o.y_ - y_ * o.x_ + z_ * o.r_};
  }

  /// vec(a * q) = leftMatrix(a) vec(q).
  Eigen::Matrix4d leftMatrix() const {
    Eigen::Matrix4d m;
    m << r_, -x_, -y_, -z_,  //
        x_, r_, -z_, y_,     //
        y_, z_, r_, -x_,     //
        z_, -y_, x_, r_;
    return m;
  }
  /// vec(q * a) = rightMatrix(a) vec(q).
  Eigen::Matrix4d rightMatrix() const {
    Eigen::Matrix4d m;
    m << r_, -x_, -y_, -z_,  //
        x_, r_, z_, -y_,     //
        y_, -z_, r_, x_,     //
        z_, y_, -x_, r_;
    return m;
  }

 private:
  double r_ = 0.0, x_ = 0.0, y_ = 0.0, z_ = 0.0;
};

inline Quaternion operator*(double s, const Quaternion& q) { return q * s; }

/// vec(conj(q)) = conjugationMatrix() vec(q).
inline Eigen::Matrix4d conjugationMatrix() {
  return Eigen::Vector4d(1.0, -1.0, -1.0, -1.0).asDiagonal();
}

/// Complex cross-ratio cr[i,j,k,l] = (zi - zj)(zj - zk)^-1 (zk - zl)(zl - zi)^-1.
inline Complex crossRatio(Complex zi, Complex zj, Complex zk, Complex zl) {
  return (zi - zj) * (zk - zl) / ((zj - zk) * (zl - zi));
}

/// Quaternionic cross-ratio with the factor order of the notes.
inline Quaternion crossRatio(const Quaternion& qi, const Quaternion& qj, const Quaternion& qk,
                             const Quaternion& ql) {
  return (qi - qj) * (qj - qk).inverse() * (qk - ql) * (ql - qi).inverse();
}

}  // namespace moebius
