// Forward-mode automatic differentiation for small residual blocks whose closed-form second
// derivatives would run to pages (normalised frames, quotients of quaternion products).
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <type_traits>

namespace moebius::detail {

/// A function of N variables at a point: its value, its gradient (N), and with `kHessian` its
/// Hessian (N by N). Arithmetic applies the chain rule, so a formula written for a template
/// scalar gives exact derivatives (to round-off) when evaluated on jets.
template <int N, bool kHessian>
struct Jet {
  using Gradient = Eigen::Matrix<double, N, 1>;
  using Hessian = Eigen::Matrix<double, kHessian ? N : 0, kHessian ? N : 0>;

  double value = 0.0;
  Gradient gradient = Gradient::Zero();
  Hessian hessian = Hessian::Zero();

  Jet() = default;
  explicit Jet(double constant) : value(constant) {}
  /// Variable i of the N, at `at`.
  static Jet variable(int i, double at) {
    Jet x(at);
    x.gradient[i] = 1.0;
    return x;
  }

  /// g(this) for a scalar function g with g(value) = g0, g'(value) = g1, g''(value) = g2.
  Jet chain(double g0, double g1, double g2) const {
    Jet result(g0);
    result.gradient = g1 * gradient;
    if constexpr (kHessian) result.hessian = g1 * hessian + g2 * gradient * gradient.transpose();
    return result;
  }

  Jet operator-() const {
    Jet result = *this;
    return result *= -1.0;
  }
  Jet& operator+=(const Jet& o) {
    value += o.value;
    gradient += o.gradient;
    if constexpr (kHessian) hessian += o.hessian;
    return *this;
  }
  Jet& operator-=(const Jet& o) {
    value -= o.value;
    gradient -= o.gradient;
    if constexpr (kHessian) hessian -= o.hessian;
    return *this;
  }
  Jet& operator*=(const Jet& o) {
    if constexpr (kHessian) {
      const Hessian mixed = gradient * o.gradient.transpose();
      hessian = o.value * hessian + value * o.hessian + mixed + mixed.transpose();
    }
    gradient = o.value * gradient + value * o.gradient;
    value *= o.value;
    return *this;
  }
  Jet& operator/=(const Jet& o) { return *this *= o.reciprocal(); }
  Jet reciprocal() const {
    const double r = 1.0 / value;
    return chain(r, -r * r, 2.0 * r * r * r);
  }
  // By a constant: no product of derivatives.
  Jet& operator*=(double s) {
    value *= s;
    gradient *= s;
    if constexpr (kHessian) hessian *= s;
    return *this;
  }

  friend Jet operator+(Jet a, const Jet& b) { return a += b; }
  friend Jet operator-(Jet a, const Jet& b) { return a -= b; }
  friend Jet operator*(Jet a, const Jet& b) { return a *= b; }
  friend Jet operator/(Jet a, const Jet& b) { return a /= b; }
  friend Jet operator*(Jet a, double s) { return a *= s; }
  friend Jet operator*(double s, Jet a) { return a *= s; }
};

template <int N, bool kHessian>
Jet<N, kHessian> sqrt(const Jet<N, kHessian>& x) {
  const double root = std::sqrt(x.value);
  return x.chain(root, 0.5 / root, -0.25 / (root * x.value));
}

/// Variable i at `at` as a jet, or the plain value for double: one formula serves both.
template <typename S>
S variable(int i, double at) {
  if constexpr (std::is_same_v<S, double>) {
    (void)i;
    return at;
  } else {
    return S::variable(i, at);
  }
}
inline double valueOf(double x) { return x; }
template <int N, bool kHessian>
double valueOf(const Jet<N, kHessian>& x) {
  return x.value;
}

/// 1 / x for plain scalars and jets alike, so one formula serves both.
inline double reciprocal(double x) { return 1.0 / x; }
template <int N, bool kHessian>
Jet<N, kHessian> reciprocal(const Jet<N, kHessian>& x) {
  return x.reciprocal();
}

}  // namespace moebius::detail
