#include "mobius_maps.h"

#include <Eigen/Geometry>
#include <cmath>
#include <unsupported/Eigen/MatrixFunctions>

namespace moebius::detail {
namespace {

// The map taking z0, z1, z2 to 0, 1, infinity.
Eigen::Matrix2cd toZeroOneInfinity(const std::array<Complex, 3>& z) {
  Eigen::Matrix2cd s;
  s << z[1] - z[2], -z[0] * (z[1] - z[2]), z[1] - z[0], -z[2] * (z[1] - z[0]);
  return s;
}

bool distinct(const std::array<Complex, 3>& z) {
  const double size = std::abs(z[0]) + std::abs(z[1]) + std::abs(z[2]);
  const double eps = 1e-14 * (size > 0.0 ? size : 1.0);
  return std::abs(z[0] - z[1]) > eps && std::abs(z[1] - z[2]) > eps && std::abs(z[0] - z[2]) > eps;
}

Eigen::Matrix2cd adjugate(const Eigen::Matrix2cd& m) {
  Eigen::Matrix2cd a;
  a << m(1, 1), -m(0, 1), -m(1, 0), m(0, 0);
  return a;
}

Quaternion fromEigen(const Eigen::Quaterniond& q) { return {q.w(), q.x(), q.y(), q.z()}; }

// The normalising map of a quadruple: p0 to infinity, p1 to 0, p2 to (1, 0, 0), and the sphere
// through all four to the plane z = 0 with p3 at y > 0.
std::optional<SpaceMobius> normalisingMap(const std::array<Vector3, 4>& p) {
  std::array<Vector3, 4> a;
  for (int v = 1; v < 4; ++v) {
    const Vector3 u = p[v] - p[0];
    const double n2 = u.squaredNorm();
    if (!(n2 > 0.0)) return std::nullopt;
    a[v] = -u / n2;  // the imaginary quaternion u^-1
  }
  const Vector3 e1 = a[2] - a[1];
  const double length = e1.norm();
  if (!(length > 0.0)) return std::nullopt;
  const Vector3 x = e1 / length;
  Vector3 y = (a[3] - a[1]) - (a[3] - a[1]).dot(x) * x;
  // p3 on the circle through p0..p2: its image lies on the line through a1 and a2.
  if (!(y.norm() > 1e-12 * std::max((a[3] - a[1]).norm(), length))) return std::nullopt;
  y.normalize();
  Eigen::Matrix3d frame;
  frame.row(0) = x.transpose();
  frame.row(1) = y.transpose();
  frame.row(2) = x.cross(y).transpose();
  // conj(s) q s = frame q / length with s = conj(rotation) / sqrt(length).
  const Quaternion s = fromEigen(Eigen::Quaterniond(frame)).conj() * (1.0 / std::sqrt(length));
  return SpaceMobius::similarity(s) * SpaceMobius::translation(-a[1]) * SpaceMobius::reciprocal() *
         SpaceMobius::translation(-p[0]);
}

}  // namespace

std::optional<PlanarMobius> fitPlanarMobius(const std::array<Complex, 3>& z,
                                            const std::array<Complex, 3>& w) {
  if (!distinct(z) || !distinct(w)) return std::nullopt;
  PlanarMobius m = adjugate(toZeroOneInfinity(w)) * toZeroOneInfinity(z);
  const Complex det = m.determinant();
  if (!(std::abs(det) > 0.0) || !std::isfinite(std::abs(det))) return std::nullopt;
  m /= std::sqrt(det);
  return m;
}

Complex applyPlanar(const PlanarMobius& m, Complex z) {
  return (m(0, 0) * z + m(0, 1)) / (m(1, 0) * z + m(1, 1));
}

PlanarMobius planarLogarithm(const PlanarMobius& m) {
  const PlanarMobius signed_ = (m.trace().real() >= 0.0) ? m : PlanarMobius(-m);
  return signed_.log();
}

PlanarMobius planarPower(const PlanarMobius& logarithm, double t) {
  return PlanarMobius(t * logarithm).exp();
}

SpaceMobius SpaceMobius::translation(const Vector3& v) {
  SpaceMobius m;
  m.b = Quaternion::imaginary(v);
  return m;
}

SpaceMobius SpaceMobius::similarity(const Quaternion& s) {
  SpaceMobius m;
  m.a = s.conj();
  m.d = s.inverse();
  return m;
}

SpaceMobius SpaceMobius::reciprocal() {
  SpaceMobius m;
  m.a = Quaternion();
  m.b = Quaternion::identity();
  m.c = Quaternion::identity();
  m.d = Quaternion();
  return m;
}

Vector3 SpaceMobius::apply(const Vector3& p) const {
  const Quaternion q = Quaternion::imaginary(p);
  return ((a * q + b) * (c * q + d).inverse()).vec();
}

Quaternion SpaceMobius::cornerReciprocal(const Vector3& p) const {
  return (c * Quaternion::imaginary(p) + d).inverse();
}

SpaceMobius SpaceMobius::operator*(const SpaceMobius& o) const {
  SpaceMobius m;
  m.a = a * o.a + b * o.c;
  m.b = a * o.b + b * o.d;
  m.c = c * o.a + d * o.c;
  m.d = c * o.b + d * o.d;
  return m;
}

Eigen::Matrix<double, 8, 8> SpaceMobius::realMatrix() const {
  Eigen::Matrix<double, 8, 8> m;
  m.block<4, 4>(0, 0) = a.leftMatrix();
  m.block<4, 4>(0, 4) = b.leftMatrix();
  m.block<4, 4>(4, 0) = c.leftMatrix();
  m.block<4, 4>(4, 4) = d.leftMatrix();
  return m;
}

SpaceMobius SpaceMobius::fromRealMatrix(const Eigen::Matrix<double, 8, 8>& m) {
  SpaceMobius s;
  s.a = Quaternion::fromVector(m.block<4, 1>(0, 0));
  s.b = Quaternion::fromVector(m.block<4, 1>(0, 4));
  s.c = Quaternion::fromVector(m.block<4, 1>(4, 0));
  s.d = Quaternion::fromVector(m.block<4, 1>(4, 4));
  return s;
}

SpaceMobius SpaceMobius::inverse() const {
  // The inverse matrix composes to the identity, whose corner reciprocal is 1: it is normalised.
  return fromRealMatrix(realMatrix().inverse());
}

std::optional<SpaceMobius> fitSpaceMobius(const std::array<Vector3, 4>& p,
                                          const std::array<Vector3, 4>& w) {
  const std::optional<SpaceMobius> from = normalisingMap(p);
  const std::optional<SpaceMobius> to = normalisingMap(w);
  if (!from || !to) return std::nullopt;
  return to->inverse() * *from;
}

Eigen::Matrix<double, 8, 8> spaceLogarithm(const SpaceMobius& m) {
  Eigen::Matrix<double, 8, 8> real = m.realMatrix();
  if (m.a.r() + m.d.r() < 0.0) real = -real;
  return real.log();
}

SpaceMobius spacePower(const Eigen::Matrix<double, 8, 8>& logarithm, double t) {
  const Eigen::Matrix<double, 8, 8> scaled = t * logarithm;
  return SpaceMobius::fromRealMatrix(scaled.exp());
}

double quaternionAngle(const Quaternion& q) { return std::atan2(q.vec().norm(), q.r()); }

Quaternion quaternionPower(const Quaternion& q, double t) {
  const double modulus = q.norm();
  const double theta = quaternionAngle(q);
  const double sinTheta = std::sin(theta);
  // sin(t theta) / sin(theta), which tends to t for a near-real q.
  const double ratio = theta < 1e-6 ? t * (1.0 - (t * t - 1.0) * theta * theta / 6.0)
                                    : std::sin(t * theta) / sinTheta;
  const double scale = std::pow(modulus, t);
  const Vector3 axisPart = q.vec() / modulus * ratio * scale;
  return {scale * std::cos(t * theta), axisPart.x(), axisPart.y(), axisPart.z()};
}

}  // namespace moebius::detail
