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

#include <array>
#include <cmath>
#include <type_traits>
#include <utility>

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
/// Whether xsimd::fma on architecture A is one fused instruction (one rounding).
template <class A>
inline constexpr bool kFusedFma = std::is_base_of_v<xsimd::avx512f, A> || std::is_same_v<A, xsimd::fma3<xsimd::avx2>>;

/// p(x) / q(x) at x = a clamped to [-c, c], p odd (coefficients of x, x^3, ... from the highest
/// power down) and q even (of 1, x^2, ... likewise), by Horner in x^2. NaN propagates (the clamps
/// return their second operand for NaN).
template <class A, std::size_t P, std::size_t Q>
inline xsimd::batch<float, A> ClampedOddOverEven(const xsimd::batch<float, A>& a, float c, const std::array<float, P>& p,
                                                 const std::array<float, Q>& q) {
  using B = xsimd::batch<float, A>;
  const B x = xsimd::max(B(-c), xsimd::min(B(c), a));
  const B x2 = x * x;
  B num(p[0]), den(q[0]);
  for (std::size_t i = 1; i < P; ++i) num = xsimd::fma(x2, num, B(p[i]));
  for (std::size_t i = 1; i < Q; ++i) den = xsimd::fma(x2, den, B(q[i]));
  return (x * num) / den;
}

/// tanh on float batches: a 7/6 odd rational, minimax in absolute error on [-6.9, 6.9] with
/// p(x) = x (1 + O(x^2)) and q(0) = 1 (so relative accuracy for tiny inputs, which the tire terms
/// at small slip want), clamped beyond; absolute error 1.2e-6, |tanh| < 1, odd to the bit, NaN in
/// gives NaN out. It replaced Eigen's 13/6 (4e-7), whose three more multiply-adds made ~7 % of the
/// rollout (the networks' ~110 activations a step: docs/performance.md, "2026-12-24 (6)"); a
/// network's next layer sums ~20 such values in float, and the rollout stays within 5e-5 of
/// LibTorch's float64 (RuntimeParity). Coefficients: tools/profiling/fit_float_tanh.py.
template <class A>
inline xsimd::batch<float, A> RationalTanh(const xsimd::batch<float, A>& a) {
  return ClampedOddOverEven(a, 6.9f,
                            std::array<float, 4>{4.0481699093503663e-06f, 0.002303842808526772f, 0.12333954767804967f, 1.0f},
                            std::array<float, 4>{0.00014516851798706935f, 0.021201305683175697f, 0.45666679089118467f, 1.0f});
}

/// The logistic sigmoid on float batches as 1/2 + tanh(x/2)/2 by RationalTanh's rational (its
/// coefficients rescaled to x), clamped at 13.8: absolute error 6e-7 everywhere, in
/// [4.8e-7, 1 - 4.8e-7] beyond the clamps; takes no branch. The relative accuracy of the tiny values
/// below -9 is given up, which a gate that scales a bounded value does not see.
template <class A>
inline xsimd::batch<float, A> RationalLogistic(const xsimd::batch<float, A>& a) {
  using B = xsimd::batch<float, A>;
  return ClampedOddOverEven(a, 13.8f,
                            std::array<float, 4>{1.5813163708399869e-08f, 3.5997543883230812e-05f, 0.0077087217298781041f, 0.25f},
                            std::array<float, 4>{2.2682580935479586e-06f, 0.001325081605198481f, 0.11416669772279617f, 1.0f}) +
         B(0.5f);
}

/// xsimd's sincos (its reduction for any argument), out of line and cold: the rare path of
/// CodyWaiteSinCos, kept out of the kernels that inline every sincos (it is ~5 KB each).
template <class A>
[[gnu::noinline, gnu::cold]] std::pair<xsimd::batch<float, A>, xsimd::batch<float, A>> LargeArgumentSinCos(
    const xsimd::batch<float, A>& x) {
  return xsimd::sincos(x);
}

/// {sin x, cos x} on float batches: one Cody-Waite reduction by pi/2 (three constants, exact
/// products for |k| < 2^13) and Cephes' sinf/cosf polynomials on [-pi/4, pi/4] (~1 ulp), the
/// quadrant applied by a blend and two sign flips. About a third of xsimd::sincos's cycles, whose
/// reduction tests three argument ranges; and inlined, so that GCC evaluates one angle's sincos
/// once however many functions of the step ask for it. Used on FMA instruction sets (AVX2,
/// AVX-512); on SSE2 xsimd's sincos measured faster (no rounding instruction). Arguments beyond
/// 8192 rad in any lane take xsimd's path (LargeArgumentSinCos); NaN and inf give NaN as there.
template <class A>
[[gnu::always_inline]] inline std::pair<xsimd::batch<float, A>, xsimd::batch<float, A>> CodyWaiteSinCos(const xsimd::batch<float, A>& x) {
  using B = xsimd::batch<float, A>;
  using I = xsimd::batch<int32_t, A>;
  if (xsimd::any(xsimd::abs(x) > B(8192.0f))) [[unlikely]] return LargeArgumentSinCos(x);
  const B k = xsimd::nearbyint(x * B(0.636619772367581343f));  // x / (pi / 2), rounded
  B r = xsimd::fnma(k, B(1.5703125f), x);  // pi/2 in three parts: 1.5703125 has 8 significant bits
  r = xsimd::fnma(k, B(4.837512969970703125e-4f), r);
  r = xsimd::fnma(k, B(7.54978995489188216e-8f), r);
  const B r2 = r * r;
  B sr = xsimd::fma(r2, B(-1.9515295891e-4f), B(8.3321608736e-3f));
  sr = xsimd::fma(r2, sr, B(-1.6666654611e-1f));
  sr = xsimd::fma(r * r2, sr, r);
  B cr = xsimd::fma(r2, B(2.443315711809948e-5f), B(-1.388731625493765e-3f));
  cr = xsimd::fma(r2, cr, B(4.166664568298827e-2f));
  cr = xsimd::fma(r2 * r2, cr, xsimd::fnma(B(0.5f), r2, B(1.0f)));
  // Quadrant q = k mod 4: sin x = s, c, -s, -c and cos x = c, -s, -c, s for q = 0, 1, 2, 3.
  const I q = xsimd::to_int(k);
  const auto odd = (q & I(1)) != I(0);
  const I si = xsimd::bitwise_cast<I>(sr), ci = xsimd::bitwise_cast<I>(cr);
  const I sin_bits = xsimd::select(odd, ci, si) ^ ((q & I(2)) << 30);
  const I cos_bits = xsimd::select(odd, si, ci) ^ (((q + I(1)) & I(2)) << 30);
  return {xsimd::bitwise_cast<B>(sin_bits), xsimd::bitwise_cast<B>(cos_bits)};
}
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
  /// Float batches on FMA instruction sets take sin and cos from detail::CodyWaiteSinCos.
  static constexpr bool kCodyWaiteTrig = std::is_same_v<T, float> && detail::kFusedFma<A>;
  [[gnu::always_inline]] static B sin(const B& x) {
    if constexpr (kCodyWaiteTrig) return detail::CodyWaiteSinCos(x).first;
    else return xsimd::sin(x);
  }
  [[gnu::always_inline]] static B cos(const B& x) {
    if constexpr (kCodyWaiteTrig) return detail::CodyWaiteSinCos(x).second;
    else return xsimd::cos(x);
  }
  [[gnu::always_inline]] static std::pair<B, B> sincos(const B& x) {
    if constexpr (kCodyWaiteTrig) return detail::CodyWaiteSinCos(x);
    else return xsimd::sincos(x);
  }
  /// Float batches: sin / cos of the shared reduction, so that GCC merges it with a sincos of the
  /// same angle nearby (the steering angle's).
  [[gnu::always_inline]] static B tan(const B& x) {
    if constexpr (kCodyWaiteTrig) {
      const auto [s, c] = detail::CodyWaiteSinCos(x);
      return s / c;
    } else {
      return xsimd::tan(x);
    }
  }
  /// Float batches: detail::RationalTanh (a 7/6 rational, clamped beyond |x| = 6.9; absolute error
  /// 1.2e-6). About a quarter of the instructions of xsimd::tanh (exp, division, a select of two
  /// branches), which the networks and the tire and rolling-resistance terms pay on every lane
  /// (docs/performance.md, "2026-12-23", "2026-12-24 (2)" and "(6)").
  static B tanh(const B& x) {
    if constexpr (std::is_same_v<T, float>) {
      return detail::RationalTanh(x);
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
template <class T> [[gnu::always_inline]] inline T sin(const T& x) { return ScalarOps<T>::sin(x); }
template <class T> [[gnu::always_inline]] inline T cos(const T& x) { return ScalarOps<T>::cos(x); }
/// {sin x, cos x}: ScalarOps<T>::sincos where the type has one (xsimd batches: one shared range
/// reduction; duals: two evaluations of the value instead of four), sin and cos otherwise.
template <class T>
[[gnu::always_inline]] inline std::pair<T, T> sincos(const T& x) {
  if constexpr (requires { ScalarOps<T>::sincos(x); }) {
    return ScalarOps<T>::sincos(x);
  } else {
    return {ScalarOps<T>::sin(x), ScalarOps<T>::cos(x)};
  }
}
template <class T> [[gnu::always_inline]] inline T tan(const T& x) { return ScalarOps<T>::tan(x); }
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
