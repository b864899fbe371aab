// Scalar abstraction for code written once and instantiated with double, float, a SIMD batch
// (xsimd::batch<float>) and, in the learn module, torch::Tensor (DESIGN.md 2.1).
//
// Model code never calls std:: math or uses `?:` on values. It calls the free functions of this
// namespace (math::sin, math::select, math::less, ...), which forward to ScalarOps<T>. A new
// scalar type is added by specialising ScalarOps<T>; because the lookup goes through a class
// template, a specialisation declared after the model templates (as the learn module does for
// torch::Tensor) is still found at instantiation.
//
// ScalarOps<T> contract (all static):
//   using Mask = ...;                       result of comparisons (bool, batch_bool, Tensor)
//   T constant(const T& like, double v)     v broadcast to the shape/device of `like`
//   Mask less(a, b), less_equal(a, b)       elementwise a < b, a <= b
//   Mask logical_and(m, n), logical_or(m, n)
//   T select(Mask m, a, b)                  elementwise m ? a : b (both branches evaluated)
//   T abs, sign (0 at 0), sqrt, exp, log, sin, cos, tan, tanh, atan, atan2(y, x), max, min
//   T value(x)                              the primal value (identity except for duals)
#pragma once

#include <cmath>
#include <type_traits>
#include <utility>

#include <Eigen/Core>
#include <xsimd/xsimd.hpp>

namespace beliefdrive::math {

template <class T, class Enable = void>
struct ScalarOps;

/// Built-in floating point types.
template <class T>
struct ScalarOps<T, std::enable_if_t<std::is_floating_point_v<T>>> {
  using Mask = bool;
  static T constant(const T& /*like*/, double v) { return static_cast<T>(v); }
  static Mask less(T a, T b) { return a < b; }
  static Mask less_equal(T a, T b) { return a <= b; }
  static Mask logical_and(Mask a, Mask b) { return a && b; }
  static Mask logical_or(Mask a, Mask b) { return a || b; }
  static T select(Mask m, T a, T b) { return m ? a : b; }
  static T abs(T x) { return std::abs(x); }
  static T sign(T x) { return static_cast<T>((T(0) < x) - (x < T(0))); }
  static T sqrt(T x) { return std::sqrt(x); }
  static T exp(T x) { return std::exp(x); }
  static T log(T x) { return std::log(x); }
  static T sin(T x) { return std::sin(x); }
  static T cos(T x) { return std::cos(x); }
  static T tan(T x) { return std::tan(x); }
  static T tanh(T x) { return std::tanh(x); }
  static T atan(T x) { return std::atan(x); }
  static T atan2(T y, T x) { return std::atan2(y, x); }
  static T max(T a, T b) { return a > b ? a : b; }
  static T min(T a, T b) { return a < b ? a : b; }
  static T value(T x) { return x; }
};

namespace detail {
/// Whether Eigen's float packet in this translation unit is exactly one xsimd register of
/// architecture A (so the kernels of each instruction set call the Eigen code compiled for it).
template <class A>
inline constexpr bool kEigenFloatPacketIs = sizeof(Eigen::internal::packet_traits<float>::type) == sizeof(xsimd::batch<float, A>);
}  // namespace detail

/// xsimd batches: one register holds one quantity for batch::size samples (DESIGN.md 2.3).
template <class T, class A>
struct ScalarOps<xsimd::batch<T, A>> {
  using B = xsimd::batch<T, A>;
  using Mask = xsimd::batch_bool<T, A>;
  static B constant(const B& /*like*/, double v) { return B(static_cast<T>(v)); }
  static Mask less(const B& a, const B& b) { return a < b; }
  static Mask less_equal(const B& a, const B& b) { return a <= b; }
  static Mask logical_and(const Mask& a, const Mask& b) { return a && b; }
  static Mask logical_or(const Mask& a, const Mask& b) { return a || b; }
  static B select(const Mask& m, const B& a, const B& b) { return xsimd::select(m, a, b); }
  static B abs(const B& x) { return xsimd::abs(x); }
  static B sign(const B& x) { return xsimd::sign(x); }
  static B sqrt(const B& x) { return xsimd::sqrt(x); }
  static B exp(const B& x) { return xsimd::exp(x); }
  static B log(const B& x) { return xsimd::log(x); }
  static B sin(const B& x) { return xsimd::sin(x); }
  static B cos(const B& x) { return xsimd::cos(x); }
  static std::pair<B, B> sincos(const B& x) { return xsimd::sincos(x); }
  static B tan(const B& x) { return xsimd::tan(x); }
  /// Float batches: Eigen's rational approximation (generic_fast_tanh_float: 13/6 on
  /// [-7.9988, 7.9988], clamped beyond, the identity below |x| < 4e-4; absolute error ~4e-7) on the
  /// packet of this translation unit's instruction set. About a third of the instructions of
  /// xsimd::tanh (exp, division, a select of two branches), which the networks and the tire and
  /// rolling-resistance terms pay on every lane (docs/performance.md, "2026-12-23").
  static B tanh(const B& x) {
    if constexpr (std::is_same_v<T, float> && detail::kEigenFloatPacketIs<A>) {
      using P = Eigen::internal::packet_traits<float>::type;
      return B(Eigen::internal::ptanh(static_cast<P>(x)));
    } else {
      return xsimd::tanh(x);
    }
  }
  static B atan(const B& x) { return xsimd::atan(x); }
  static B atan2(const B& y, const B& x) { return xsimd::atan2(y, x); }
  static B max(const B& a, const B& b) { return xsimd::max(a, b); }
  static B min(const B& a, const B& b) { return xsimd::min(a, b); }
  static B value(const B& x) { return x; }
};

template <class T>
using MaskOf = typename ScalarOps<T>::Mask;

// Free-function front end. Qualified calls (math::sin(x)) suppress ADL, so std:: and xsimd::
// overloads never compete with these.
template <class T> T constant(const T& like, double v) { return ScalarOps<T>::constant(like, v); }
template <class T> MaskOf<T> less(const T& a, const T& b) { return ScalarOps<T>::less(a, b); }
template <class T> MaskOf<T> less_equal(const T& a, const T& b) { return ScalarOps<T>::less_equal(a, b); }
template <class T> MaskOf<T> greater(const T& a, const T& b) { return ScalarOps<T>::less(b, a); }
template <class T> MaskOf<T> logical_and(const MaskOf<T>& a, const MaskOf<T>& b) {
  return ScalarOps<T>::logical_and(a, b);
}
template <class T> T select(const MaskOf<T>& m, const T& a, const T& b) { return ScalarOps<T>::select(m, a, b); }
template <class T> T abs(const T& x) { return ScalarOps<T>::abs(x); }
template <class T> T sign(const T& x) { return ScalarOps<T>::sign(x); }
template <class T> T sqrt(const T& x) { return ScalarOps<T>::sqrt(x); }
template <class T> T exp(const T& x) { return ScalarOps<T>::exp(x); }
template <class T> T log(const T& x) { return ScalarOps<T>::log(x); }
template <class T> T sin(const T& x) { return ScalarOps<T>::sin(x); }
template <class T> T cos(const T& x) { return ScalarOps<T>::cos(x); }
/// {sin x, cos x}: ScalarOps<T>::sincos where the type has one (xsimd batches: one shared range
/// reduction; duals: two evaluations of the value instead of four), sin and cos otherwise.
template <class T>
std::pair<T, T> sincos(const T& x) {
  if constexpr (requires { ScalarOps<T>::sincos(x); }) {
    return ScalarOps<T>::sincos(x);
  } else {
    return {ScalarOps<T>::sin(x), ScalarOps<T>::cos(x)};
  }
}
template <class T> T tan(const T& x) { return ScalarOps<T>::tan(x); }
template <class T> T tanh(const T& x) { return ScalarOps<T>::tanh(x); }
template <class T> T atan(const T& x) { return ScalarOps<T>::atan(x); }
template <class T> T atan2(const T& y, const T& x) { return ScalarOps<T>::atan2(y, x); }
template <class T> T max(const T& a, const T& b) { return ScalarOps<T>::max(a, b); }
template <class T> T min(const T& a, const T& b) { return ScalarOps<T>::min(a, b); }
/// x * |x|: a drag-like term that opposes motion in both directions.
template <class T> T signed_square(const T& x) { return x * ScalarOps<T>::abs(x); }
/// The logistic sigmoid 1 / (1 + exp(-x)).
template <class T> T sigmoid(const T& x) {
  const T one = constant(x, 1.0);
  return one / (one + ScalarOps<T>::exp(-x));
}

}  // namespace beliefdrive::math
