// Forward-mode dual numbers over any scalar with ScalarOps (double, float, SIMD batch, Tensor).
//
// Dual<T, N> carries a value and N directional derivatives. Evaluating the templated vehicle model
// with Dual<T, N> seeded on the belief state and noise inputs gives exact Jacobians (A, G) from the
// same source as the mean dynamics, so physics and Jacobians cannot diverge (DESIGN.md 2.1).
// Branches (select) take the derivative of the selected branch; max/min/abs take the derivative
// of the active argument; sign has derivative zero.
#pragma once

#include <array>
#include <utility>

#include "beliefdrive/math/scalar.h"

namespace beliefdrive::math {

template <class T, int N>
struct Dual {
  T v;                    ///< primal value
  std::array<T, N> d;     ///< d[k] = d v / d seed_k

  Dual() : v{}, d{} {}
  /// A constant (all derivatives zero, shaped like v).
  explicit Dual(const T& value) : v(value) { d.fill(ScalarOps<T>::constant(value, 0.0)); }
  /// A seed: derivative one along direction k.
  static Dual Seed(const T& value, int k) {
    Dual r(value);
    r.d[static_cast<size_t>(k)] = ScalarOps<T>::constant(value, 1.0);
    return r;
  }
};

template <class T, int N>
Dual<T, N> operator-(const Dual<T, N>& a) {
  Dual<T, N> r;
  r.v = -a.v;
  for (int k = 0; k < N; ++k) r.d[k] = -a.d[k];
  return r;
}
template <class T, int N>
Dual<T, N> operator+(const Dual<T, N>& a, const Dual<T, N>& b) {
  Dual<T, N> r;
  r.v = a.v + b.v;
  for (int k = 0; k < N; ++k) r.d[k] = a.d[k] + b.d[k];
  return r;
}
template <class T, int N>
Dual<T, N> operator-(const Dual<T, N>& a, const Dual<T, N>& b) {
  Dual<T, N> r;
  r.v = a.v - b.v;
  for (int k = 0; k < N; ++k) r.d[k] = a.d[k] - b.d[k];
  return r;
}
template <class T, int N>
Dual<T, N> operator*(const Dual<T, N>& a, const Dual<T, N>& b) {
  Dual<T, N> r;
  r.v = a.v * b.v;
  for (int k = 0; k < N; ++k) r.d[k] = a.d[k] * b.v + a.v * b.d[k];
  return r;
}
template <class T, int N>
Dual<T, N> operator/(const Dual<T, N>& a, const Dual<T, N>& b) {
  Dual<T, N> r;
  const T inv = ScalarOps<T>::constant(b.v, 1.0) / b.v;
  r.v = a.v * inv;
  for (int k = 0; k < N; ++k) r.d[k] = (a.d[k] - r.v * b.d[k]) * inv;
  return r;
}
template <class T, int N>
Dual<T, N>& operator+=(Dual<T, N>& a, const Dual<T, N>& b) { return a = a + b; }
template <class T, int N>
Dual<T, N>& operator-=(Dual<T, N>& a, const Dual<T, N>& b) { return a = a - b; }
template <class T, int N>
Dual<T, N>& operator*=(Dual<T, N>& a, const Dual<T, N>& b) { return a = a * b; }

// Mixed operations with an underived scalar (model constants, controls, terrain inputs): cheaper
// than lifting the constant to a Dual with zero derivatives.
template <class T, int N>
Dual<T, N> operator+(const Dual<T, N>& a, const T& b) {
  Dual<T, N> r = a;
  r.v = a.v + b;
  return r;
}
template <class T, int N>
Dual<T, N> operator+(const T& a, const Dual<T, N>& b) { return b + a; }
template <class T, int N>
Dual<T, N> operator-(const Dual<T, N>& a, const T& b) {
  Dual<T, N> r = a;
  r.v = a.v - b;
  return r;
}
template <class T, int N>
Dual<T, N> operator-(const T& a, const Dual<T, N>& b) {
  Dual<T, N> r;
  r.v = a - b.v;
  for (int k = 0; k < N; ++k) r.d[k] = -b.d[k];
  return r;
}
template <class T, int N>
Dual<T, N> operator*(const Dual<T, N>& a, const T& b) {
  Dual<T, N> r;
  r.v = a.v * b;
  for (int k = 0; k < N; ++k) r.d[k] = a.d[k] * b;
  return r;
}
template <class T, int N>
Dual<T, N> operator*(const T& a, const Dual<T, N>& b) { return b * a; }
template <class T, int N>
Dual<T, N> operator/(const Dual<T, N>& a, const T& b) {
  const T inv = ScalarOps<T>::constant(b, 1.0) / b;
  return a * inv;
}
template <class T, int N>
Dual<T, N> operator/(const T& a, const Dual<T, N>& b) { return Dual<T, N>(a) / b; }

namespace dual_detail {
/// f(a) with f'(a.v) = slope: the chain rule.
template <class T, int N>
Dual<T, N> Chain(const Dual<T, N>& a, const T& value, const T& slope) {
  Dual<T, N> r;
  r.v = value;
  for (int k = 0; k < N; ++k) r.d[k] = slope * a.d[k];
  return r;
}
}  // namespace dual_detail

template <class T, int N>
struct ScalarOps<Dual<T, N>> {
  using D = Dual<T, N>;
  using O = ScalarOps<T>;
  using Mask = typename O::Mask;
  static D constant(const D& like, double v) { return D(O::constant(like.v, v)); }
  static Mask less(const D& a, const D& b) { return O::less(a.v, b.v); }
  static Mask less_equal(const D& a, const D& b) { return O::less_equal(a.v, b.v); }
  static Mask logical_and(const Mask& a, const Mask& b) { return O::logical_and(a, b); }
  static Mask logical_or(const Mask& a, const Mask& b) { return O::logical_or(a, b); }
  static D select(const Mask& m, const D& a, const D& b) {
    D r;
    r.v = O::select(m, a.v, b.v);
    for (int k = 0; k < N; ++k) r.d[k] = O::select(m, a.d[k], b.d[k]);
    return r;
  }
  static D abs(const D& x) { return dual_detail::Chain(x, O::abs(x.v), O::sign(x.v)); }
  static D sign(const D& x) { return D(O::sign(x.v)); }
  static D sqrt(const D& x) {
    const T s = O::sqrt(x.v);
    return dual_detail::Chain(x, s, O::constant(s, 0.5) / s);
  }
  static D exp(const D& x) {
    const T e = O::exp(x.v);
    return dual_detail::Chain(x, e, e);
  }
  static D log(const D& x) { return dual_detail::Chain(x, O::log(x.v), O::constant(x.v, 1.0) / x.v); }
  static D sin(const D& x) { return dual_detail::Chain(x, O::sin(x.v), O::cos(x.v)); }
  static D cos(const D& x) { return dual_detail::Chain(x, O::cos(x.v), -O::sin(x.v)); }
  static std::pair<D, D> sincos(const D& x) {
    const auto [s, c] = math::sincos(x.v);
    return {dual_detail::Chain(x, s, c), dual_detail::Chain(x, c, -s)};
  }
  static D tan(const D& x) {
    const T t = O::tan(x.v);
    return dual_detail::Chain(x, t, O::constant(t, 1.0) + t * t);
  }
  static D tanh(const D& x) {
    const T t = O::tanh(x.v);
    return dual_detail::Chain(x, t, O::constant(t, 1.0) - t * t);
  }
  static D atan(const D& x) {
    return dual_detail::Chain(x, O::atan(x.v), O::constant(x.v, 1.0) / (O::constant(x.v, 1.0) + x.v * x.v));
  }
  static D atan2(const D& y, const D& x) {
    // d atan2(y, x) = (x dy - y dx) / (x^2 + y^2)
    D r;
    r.v = O::atan2(y.v, x.v);
    const T inv = O::constant(x.v, 1.0) / (x.v * x.v + y.v * y.v);
    for (int k = 0; k < N; ++k) r.d[k] = (x.v * y.d[k] - y.v * x.d[k]) * inv;
    return r;
  }
  static D max(const D& a, const D& b) { return select(O::less(a.v, b.v), b, a); }
  static D min(const D& a, const D& b) { return select(O::less(b.v, a.v), b, a); }
  static T value(const D& x) { return x.v; }
};

}  // namespace beliefdrive::math
