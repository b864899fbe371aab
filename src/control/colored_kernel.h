// Control noise for several samples at once (sampling.cc), compiled once per instruction set
// (kernels_sse2.cc, kernels_avx2.cc, kernels_avx512.cc) and chosen at run time.
//
// One SIMD lane per sample: lane l of a group holds sample l's stream (math::Rng with key
// keys[l]); the normals come from normal_kernel.h, lane-major ([m][W]: draw m of every lane). The
// inverse DFT is kissfft's C++ template (kissfft.hh of Debian's libkissfft-dev, BSD-3-Clause)
// instantiated on a lane type: its mixed-radix butterflies then transform W sequences per
// instruction. (std::complex of a class type is left unspecified by the standard; libstdc++'s
// generic template, which kissfft.hh uses, is plain per-component arithmetic, and the tests hold
// the results to a double-precision DFT.) Two controls share one complex transform: for Hermitian
// spectra X and Y, IDFT(X + iY) = x + iy with x and y real, so the real part is control a's noise
// and the imaginary part control b's (exact in real arithmetic; in float the parts mix at rounding
// level).
#pragma once

#include <algorithm>
#include <complex>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <type_traits>
#include <vector>

#include <kissfft/kissfft.hh>
#include <xsimd/xsimd.hpp>

#include "beliefdrive/math/simd_transpose.h"
#include "normal_kernel.h"

namespace beliefdrive::control::detail {

/// The noise of up to width() samples (see the file comment); one per thread and horizon (the
/// kissfft plan keeps scratch space).
class LaneNoise {
 public:
  virtual ~LaneNoise() = default;
  /// Lanes per group (4 on SSE2, 8 on AVX2, 16 on AVX-512).
  virtual int width() const = 0;
  /// For streams keys[0..width()) (every lane needs a key; pad a partial group with any): the
  /// spectrum of control a from draws first_a + 1 .. first_a + 2 ceil(T/2) of each stream, times
  /// gain_a (sampling.cc's layout: [2 (T/2 + 1)] floats, Re and Im of each bin), and likewise for
  /// control b when gain_b is not null; inverse transformed (unscaled) into out_a[t * W + l] and
  /// out_b[t * W + l], t < T. out_b is not written without gain_b.
  virtual void Colored(const uint64_t* keys, uint64_t first_a, const float* gain_a, float* out_a, uint64_t first_b,
                       const float* gain_b, float* out_b) = 0;
  /// White noise: gain times the normals of draws first + 1 .. first + 2 ceil(T/2) of each lane's
  /// stream, into out[t * W + l], t < T.
  virtual void White(const uint64_t* keys, uint64_t first, float gain, float* out) = 0;
  /// The samples of a group: for lane l < lanes and i = t U + k,
  ///   raw_l[i] = mean_l[i] + (e_{k,t} - e_{k,0} decay_pow[t]),
  ///   out_l[i] = clamp(raw_l[i], lo[i], hi[i]) where mean_l[i] is finite, else raw_l[i]
  /// (a non-finite nominal entry stays non-finite; NaN stays NaN), e from noise [U][T][W]
  /// (Colored's layout), mean_l = means[l] (all equal when `shared`: then read once per i);
  /// out_l = out + l * stride, raw_l likewise when raw is not null. The means, lo, hi are [T][U].
  virtual void Finish(const float* noise, int U, const float* const* means, bool shared, const float* lo,
                      const float* hi, const float* decay_pow, int lanes, float* out, float* raw,
                      std::size_t stride) = 0;
};
using LaneNoiseFactory = std::unique_ptr<LaneNoise> (*)(int horizon);
LaneNoiseFactory LaneNoiseSse2();
LaneNoiseFactory LaneNoiseAvx2();
LaneNoiseFactory LaneNoiseAvx512();

namespace {

/// A SIMD register of floats as kissfft's scalar type: the arithmetic is per lane. kissfft.hh needs
/// construction from numbers (broadcast), the four operations, exp/cos/sin for its twiddles (found
/// by argument-dependent lookup from std::exp of a complex), and std::acos((scalar_t) -1), which
/// only exists for double: hence the conversion to double, which reads lane 0 and is meant for
/// that broadcast constant only. The mixed overloads keep `number op lane` from being ambiguous
/// between the lane operator and the built-in one on that conversion.
template <class Arch>
struct FftLane {
  using B = xsimd::batch<float, Arch>;
  B v;
  FftLane() : v(0.0f) {}
  FftLane(const B& b) : v(b) {}  // NOLINT(google-explicit-constructor): kissfft converts implicitly
  template <class A, std::enable_if_t<std::is_arithmetic_v<A>, int> = 0>
  FftLane(A a) : v(static_cast<float>(a)) {}                         // NOLINT(google-explicit-constructor)
  operator double() const { return static_cast<double>(v.get(0)); }  // NOLINT(google-explicit-constructor)

  friend FftLane operator+(const FftLane& a, const FftLane& b) { return FftLane(a.v + b.v); }
  friend FftLane operator-(const FftLane& a, const FftLane& b) { return FftLane(a.v - b.v); }
  friend FftLane operator*(const FftLane& a, const FftLane& b) { return FftLane(a.v * b.v); }
  friend FftLane operator/(const FftLane& a, const FftLane& b) { return FftLane(a.v / b.v); }
  friend FftLane operator-(const FftLane& a) { return FftLane(-a.v); }
  template <class A, std::enable_if_t<std::is_arithmetic_v<A>, int> = 0>
  friend FftLane operator*(const FftLane& a, A b) {
    return FftLane(a.v * B(static_cast<float>(b)));
  }
  template <class A, std::enable_if_t<std::is_arithmetic_v<A>, int> = 0>
  friend FftLane operator*(A a, const FftLane& b) {
    return FftLane(B(static_cast<float>(a)) * b.v);
  }
  template <class A, std::enable_if_t<std::is_arithmetic_v<A>, int> = 0>
  friend FftLane operator/(const FftLane& a, A b) {
    return FftLane(a.v / B(static_cast<float>(b)));
  }
  FftLane& operator+=(const FftLane& b) {
    v += b.v;
    return *this;
  }
  FftLane& operator-=(const FftLane& b) {
    v -= b.v;
    return *this;
  }
  FftLane& operator*=(const FftLane& b) {
    v *= b.v;
    return *this;
  }
  FftLane& operator/=(const FftLane& b) {
    v /= b.v;
    return *this;
  }
  friend FftLane exp(const FftLane& a) { return FftLane(xsimd::exp(a.v)); }
  friend FftLane cos(const FftLane& a) { return FftLane(xsimd::cos(a.v)); }
  friend FftLane sin(const FftLane& a) { return FftLane(xsimd::sin(a.v)); }
};

/// rows[r] (lane l: element r of lane l's run) as each lane's run of 16 consecutive floats at
/// dst + l * stride, for l < lanes: a register transpose on AVX-512, element by element elsewhere.
template <class Arch>
[[gnu::always_inline]] inline void StoreTransposed(const xsimd::batch<float, Arch>* rows, int lanes, float* dst,
                                                   std::size_t stride) {
  using B = xsimd::batch<float, Arch>;
  constexpr int W = static_cast<int>(B::size);
#if defined(__AVX512F__)
  if constexpr (W == 16) {
    __m512 r[16];
    for (int k = 0; k < 16; ++k) r[k] = rows[k];
    math::detail::Transpose16x16(r);
    for (int l = 0; l < lanes; ++l) _mm512_storeu_ps(dst + static_cast<std::size_t>(l) * stride, r[l]);
    return;
  }
#endif
  alignas(64) float tile[16 * W];
  for (int k = 0; k < 16; ++k) rows[k].store_aligned(tile + k * W);
  for (int l = 0; l < lanes; ++l)
    for (int k = 0; k < 16; ++k) dst[static_cast<std::size_t>(l) * stride + k] = tile[k * W + l];
}

template <class Arch>
class LaneNoiseOf final : public LaneNoise {
  using B = xsimd::batch<float, Arch>;
  using Lane = FftLane<Arch>;
  using Complex = std::complex<Lane>;
  static constexpr int W = static_cast<int>(B::size);

 public:
  explicit LaneNoiseOf(int horizon)
      : T_(horizon),
        fft_(static_cast<std::size_t>(horizon), /*inverse=*/true),
        spectrum_(static_cast<std::size_t>(horizon)),
        signal_(static_cast<std::size_t>(horizon)),
        // 2 ceil(T/2) draws and one more row, zero from here on (LaneNormals never writes it): the
        // Nyquist bin's imaginary part reads draw T with gain 0.
        za_(static_cast<std::size_t>(2 * ((horizon + 1) / 2) + 1) * W),
        zb_(za_.size()) {}

  int width() const override { return W; }

  void Colored(const uint64_t* keys, uint64_t first_a, const float* gain_a, float* out_a, uint64_t first_b,
               const float* gain_b, float* out_b) override {
    const int T = T_, bins = T / 2 + 1;
    LaneNormals<Arch>(keys, first_a, T, za_.data());
    const bool two = gain_b != nullptr;
    if (two) LaneNormals<Arch>(keys, first_b, T, zb_.data());
    // Bin j of a control: Re = g[2j] z[2j - 1] (z[0] for j = 0), Im = g[2j + 1] z[2j] (0 for j = 0).
    auto bin = [&](const float* g, const float* z, int j) {
      if (j == 0) return std::pair<B, B>(B(g[0]) * B::load_aligned(z), B(0.0f));
      return std::pair<B, B>(B(g[2 * j]) * B::load_aligned(z + static_cast<std::size_t>(2 * j - 1) * W),
                             B(g[2 * j + 1]) * B::load_aligned(z + static_cast<std::size_t>(2 * j) * W));
    };
    const B zero(0.0f);
    for (int j = 0; j < bins; ++j) {
      const auto [ar, ai] = bin(gain_a, za_.data(), j);
      const auto [br, bi] = two ? bin(gain_b, zb_.data(), j) : std::pair<B, B>(zero, zero);
      // X_j + i Y_j, and at T - j the conjugates' conj(X_j) + i conj(Y_j).
      spectrum_[static_cast<std::size_t>(j)] = Complex(Lane(ar - bi), Lane(ai + br));
      if (j > 0 && T - j >= bins) spectrum_[static_cast<std::size_t>(T - j)] = Complex(Lane(ar + bi), Lane(br - ai));
    }
    const Complex* x = spectrum_.data();
    if (T > 1) {
      fft_.transform(spectrum_.data(), signal_.data());
      x = signal_.data();
    }
    for (int t = 0; t < T; ++t) {
      x[t].real().v.store_unaligned(out_a + static_cast<std::size_t>(t) * W);
      if (two) x[t].imag().v.store_unaligned(out_b + static_cast<std::size_t>(t) * W);
    }
  }

  void White(const uint64_t* keys, uint64_t first, float gain, float* out) override {
    LaneNormals<Arch>(keys, first, T_, za_.data());
    const B g(gain);
    for (int t = 0; t < T_; ++t) {
      const std::size_t at = static_cast<std::size_t>(t) * W;
      (g * B::load_aligned(za_.data() + at)).store_unaligned(out + at);
    }
  }

  void Finish(const float* noise, int U, const float* const* means, bool shared, const float* lo, const float* hi,
              const float* decay_pow, int lanes, float* out, float* raw, std::size_t stride) override {
    const int T = T_;
    const std::size_t plane = static_cast<std::size_t>(T) * W;
    const int count = T * U;
    alignas(64) float m[W];
    // Mean i of every lane (padding lanes repeat the last one).
    auto mean = [&](int i) {
      if (shared) return B(means[0][i]);
      for (int l = 0; l < W; ++l) m[l] = means[std::min(l, lanes - 1)][i];
      return B::load_aligned(m);
    };
    // raw and out of value i = t U + k of every lane.
    auto value = [&](int i, int t, int k, B* clamped) {
      const float* e = noise + static_cast<std::size_t>(k) * plane;
      const B mu = mean(i);
      const B e0 = B::load_unaligned(e), et = B::load_unaligned(e + static_cast<std::size_t>(t) * W);
      const B v = mu + xsimd::fnma(e0, B(decay_pow[t]), et);
      // The limits in float, the type of the output, so that every output lies within
      // [float(u_min), float(u_max)]; NaN stays NaN (both comparisons are false).
      const B l(lo[i]), h(hi[i]);
      *clamped = xsimd::select(xsimd::isfinite(mu), xsimd::select(v < l, l, xsimd::select(v > h, h, v)), v);
      return v;
    };
    B rows[16], clamped[16];
    int i0 = 0;
    int t = 0, k = 0;  // of i0 + r, advanced with it
    for (; i0 + 16 <= count; i0 += 16) {
      for (int r = 0; r < 16; ++r) {
        rows[r] = value(i0 + r, t, k, &clamped[r]);
        if (++k == U) {
          k = 0;
          ++t;
        }
      }
      if (raw != nullptr) StoreTransposed<Arch>(rows, lanes, raw + i0, stride);
      StoreTransposed<Arch>(clamped, lanes, out + i0, stride);
    }
    alignas(64) float v[W];
    for (int i = i0; i < count; ++i) {
      B c;
      const B x = value(i, i / U, i % U, &c);
      if (raw != nullptr) {
        x.store_aligned(v);
        for (int l = 0; l < lanes; ++l) raw[static_cast<std::size_t>(l) * stride + i] = v[l];
      }
      c.store_aligned(v);
      for (int l = 0; l < lanes; ++l) out[static_cast<std::size_t>(l) * stride + i] = v[l];
    }
  }

 private:
  int T_;
  kissfft<Lane> fft_;
  std::vector<Complex> spectrum_, signal_;
  std::vector<float, xsimd::aligned_allocator<float, 64>> za_, zb_;
};

template <class Arch>
std::unique_ptr<LaneNoise> MakeLaneNoise(int horizon) {
  return std::make_unique<LaneNoiseOf<Arch>>(horizon);
}

}  // namespace
}  // namespace beliefdrive::control::detail
