// Single Möbius maps: planar ones as complex 2x2 matrices, spatial ones as quaternionic 2x2
// matrices, with fits from a few points and powers in the Möbius group (paper 3.1, 5.1, 7.3).
#pragma once

#include <Eigen/Core>
#include <array>
#include <optional>

#include "moebius/algebra.h"
#include "moebius/types.h"

namespace moebius::detail {

/// Planar Möbius map z -> (a z + b) / (c z + d) as [a b; c d] with det 1, so that its corner
/// reciprocal X(z) = 1 / (c z + d) gives m(z_k) - m(z_i) = X(z_i) (z_k - z_i) X(z_k).
using PlanarMobius = Eigen::Matrix2cd;

/// The map taking z[0..2] to w[0..2], det 1; nothing when two of either triple coincide.
std::optional<PlanarMobius> fitPlanarMobius(const std::array<Complex, 3>& z,
                                            const std::array<Complex, 3>& w);
Complex applyPlanar(const PlanarMobius& m, Complex z);
/// m^t on the principal branch, the sign of m chosen with Re(trace) >= 0.
PlanarMobius planarPower(const PlanarMobius& logarithm, double t);
/// Principal logarithm of +-m (the sign with Re(trace) >= 0).
PlanarMobius planarLogarithm(const PlanarMobius& m);

/// Orientation-preserving Möbius map of R^3, m(q) = (a q + b)(c q + d)^-1 on imaginary
/// quaternions, normalised so that its corner reciprocal X(q) = (c q + d)^-1 gives
/// m(q_k) - m(q_i) = conj(X(q_i)) (q_k - q_i) X(q_k). Composition is the matrix product, and
/// the corner reciprocal of m2 o m1 is X1(q) X2(m1(q)).
struct SpaceMobius {
  Quaternion a = Quaternion::identity(), b, c, d = Quaternion::identity();

  static SpaceMobius translation(const Vector3& v);
  /// q -> conj(s) q s: rotation and scaling by |s|^2, corner reciprocal s.
  static SpaceMobius similarity(const Quaternion& s);
  /// q -> q^-1 (inversion in the unit sphere and the point reflection), corner q^-1.
  static SpaceMobius reciprocal();

  Vector3 apply(const Vector3& p) const;
  /// X(p) = (c p + d)^-1.
  Quaternion cornerReciprocal(const Vector3& p) const;
  /// this o other.
  SpaceMobius operator*(const SpaceMobius& other) const;
  SpaceMobius inverse() const;
  /// The 8x8 real matrix of the map acting on quaternion pairs (left multiplication).
  Eigen::Matrix<double, 8, 8> realMatrix() const;
  static SpaceMobius fromRealMatrix(const Eigen::Matrix<double, 8, 8>& m);
};

/// The orientation-preserving map taking p[0..2] to w[0..2] and the sphere through p[0..3] to
/// the sphere through w[0..3], p[3] to the same side of the circle through p[0..2] as w[3]
/// (the sphere construction of paper 7.3). Exact when the two quadruples are related by such a
/// map. Nothing when points coincide or a quadruple is concyclic.
std::optional<SpaceMobius> fitSpaceMobius(const std::array<Vector3, 4>& p,
                                          const std::array<Vector3, 4>& w);

/// Principal logarithm of the real matrix of +-m (the sign with Re(a + d) >= 0).
Eigen::Matrix<double, 8, 8> spaceLogarithm(const SpaceMobius& m);
/// exp(t logarithm): the map m^t on the one-parameter subgroup through m.
SpaceMobius spacePower(const Eigen::Matrix<double, 8, 8>& logarithm, double t);

/// q^t = |q|^t (cos t theta + u sin t theta) for q = |q| (cos theta + u sin theta), theta in
/// [0, pi]; callers keep theta away from pi, where u is undefined.
Quaternion quaternionPower(const Quaternion& q, double t);
/// theta in [0, pi] of q = |q| (cos theta + u sin theta).
double quaternionAngle(const Quaternion& q);

}  // namespace moebius::detail
