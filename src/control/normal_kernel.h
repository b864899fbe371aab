// Standard normals for the control sampler (sampling.cc), compiled once per instruction set
// (kernels_sse2.cc, kernels_avx2.cc, kernels_avx512.cc) and chosen at run time.
//
// Pair p of stream values (u1, u2) gives z_{2p} = r cos(2 pi u2), z_{2p+1} = r sin(2 pi u2),
// r = sqrt(-2 log u1): both Box-Muller outputs, in float, with u1 = 1 - (top 24 bits) 2^-24 in
// (0, 1] and u2 = (top 24 bits) 2^-24 (so |z| <= sqrt(-2 log 2^-24) = 5.77). The log is xsimd's,
// the sin and cos Cephes' polynomials after an exact quadrant split (SinCosTwoPi); no libm,
// vectorised over pairs. The stream values themselves
// (math::Rng: SplitMix64 of key + k gamma, counter-based) are computed W at a time on AVX-512
// (64-bit multiplies in AVX-512DQ); the other ISAs draw them one by one. Either way the values,
// and so the normals, are those of the scalar stream.
#pragma once

#include <algorithm>
#include <cstdint>
#include <numbers>
#include <utility>

#include <xsimd/xsimd.hpp>

#include "beliefdrive/math/rng.h"
#include "simd_gather.h"

namespace beliefdrive::control::detail {

/// z[0..n) from ceil(n/2) pairs of rng's stream values (the rng advances by 2 ceil(n/2)).
using NormalFillFn = void (*)(math::Rng& rng, float* z, int n);
NormalFillFn NormalsSse2();
NormalFillFn NormalsAvx2();
NormalFillFn NormalsAvx512();

namespace {

#if defined(__AVX512F__) && defined(__AVX512DQ__)
/// The top 24 bits of stream values first + 1 .. first + 16 of the stream `key` (value k is
/// SplitMix64(key + k gamma), math::Rng), as 16 int32 lanes in order.
inline __m512i StreamTop24(uint64_t key, uint64_t first) {
  const __m512i lane = _mm512_setr_epi64(1, 2, 3, 4, 5, 6, 7, 8);
  const __m512i gamma = _mm512_set1_epi64(static_cast<long long>(math::kGoldenGamma));
  const __m512i m1 = _mm512_set1_epi64(static_cast<long long>(0xbf58476d1ce4e5b9ULL));
  const __m512i m2 = _mm512_set1_epi64(static_cast<long long>(0x94d049bb133111ebULL));
  __m256i half[2];
  for (int h = 0; h < 2; ++h) {
    const __m512i k = _mm512_add_epi64(_mm512_set1_epi64(static_cast<long long>(first + 8 * h)), lane);
    // SplitMix64(key + k gamma) (math/hash.h), whose first step adds gamma once more.
    __m512i z = _mm512_add_epi64(_mm512_set1_epi64(static_cast<long long>(key)), _mm512_mullo_epi64(k, gamma));
    z = _mm512_add_epi64(z, gamma);
    z = _mm512_mullo_epi64(_mm512_xor_si512(z, _mm512_srli_epi64(z, 30)), m1);
    z = _mm512_mullo_epi64(_mm512_xor_si512(z, _mm512_srli_epi64(z, 27)), m2);
    z = _mm512_xor_si512(z, _mm512_srli_epi64(z, 31));
    half[h] = _mm512_cvtepi64_epi32(_mm512_srli_epi64(z, 40));
  }
  return _mm512_inserti64x4(_mm512_castsi256_si512(half[0]), half[1], 1);
}
#endif

/// (sin 2 pi u, cos 2 pi u) for u in [0, 1) (a multiple of 2^-24). The quadrant q = round(4 u) is
/// split off exactly (u - q/4 is exact in float), leaving 2 pi (u - q/4) in [-pi/4, pi/4] for
/// Cephes' sinf/cosf polynomials (the ones xsimd evaluates); the quadrant then swaps and signs
/// them. xsimd::sincos spends most of its time reducing an argument of unknown range.
template <class B>
inline std::pair<B, B> SinCosTwoPi(const B& u) {
  const B q = xsimd::nearbyint(u * B(4.0f));
  const B x = B(static_cast<float>(2.0 * std::numbers::pi)) * xsimd::fnma(q, B(0.25f), u);
  const B x2 = x * x;
  const B sine = xsimd::fma(x * x2, xsimd::fma(xsimd::fma(B(-1.9515295891e-4f), x2, B(8.3321608736e-3f)), x2,
                                               B(-1.6666654611e-1f)),
                            x);
  const B cosine = xsimd::fma(
      x2 * x2, xsimd::fma(xsimd::fma(B(2.443315711809948e-5f), x2, B(-1.388731625493765e-3f)), x2,
                          B(4.166664568298827e-2f)),
      xsimd::fnma(B(0.5f), x2, B(1.0f)));
  // The quadrant q mod 4 in float (q = 4 is quadrant 0); the comparisons are exact.
  const B quadrant = xsimd::fnma(B(4.0f), xsimd::floor(q * B(0.25f)), q);
  const auto swap = (quadrant == B(1.0f)) || (quadrant == B(3.0f));
  const auto negate_sin = quadrant >= B(2.0f);
  const auto negate_cos = (quadrant == B(1.0f)) || (quadrant == B(2.0f));
  const B s = xsimd::select(swap, cosine, sine), c = xsimd::select(swap, sine, cosine);
  return {xsimd::select(negate_sin, -s, s), xsimd::select(negate_cos, -c, c)};
}

template <class Arch>
void FillNormals(math::Rng& rng, float* z, int n) {
  using B = xsimd::batch<float, Arch>;
  constexpr int W = static_cast<int>(B::size);
  const int pairs = (n + 1) / 2;
  alignas(64) float bits1[W], bits2[W], c[W], s[W];
  const B minus_two(-2.0f), unit(1.0f / 16777216.0f), one(1.0f);
  for (int p0 = 0; p0 < pairs; p0 += W) {
    const int m = std::min(W, pairs - p0);
    B top1, top2;  // the top 24 bits of each pair's two stream values, as floats (exact)
    bool drawn = false;
#if defined(__AVX512F__) && defined(__AVX512DQ__)
    if constexpr (W == 16) {
      if (m == W) {
        // Values count+1 .. count+32: pair l takes values 2l+1 (u1) and 2l+2 (u2).
        const __m512i a = StreamTop24(rng.key(), rng.count()), b = StreamTop24(rng.key(), rng.count() + 16);
        const auto [u1_bits, u2_bits] = Deinterleave(_mm512_castsi512_ps(a), _mm512_castsi512_ps(b));
        top1 = B(_mm512_cvtepi32_ps(_mm512_castps_si512(u1_bits)));
        top2 = B(_mm512_cvtepi32_ps(_mm512_castps_si512(u2_bits)));
        rng.Discard(2 * W);
        drawn = true;
      }
    }
#endif
    if (!drawn) {
      // Lanes past the last pair get u1 = 1, u2 = 0 (finite, discarded).
      for (int l = 0; l < W; ++l) {
        bits1[l] = l < m ? static_cast<float>(rng() >> 40) : 0.0f;
        bits2[l] = l < m ? static_cast<float>(rng() >> 40) : 0.0f;
      }
      top1 = B::load_aligned(bits1);
      top2 = B::load_aligned(bits2);
    }
    const B r = xsimd::sqrt(minus_two * xsimd::log(one - top1 * unit));
    const auto [sine, cosine] = SinCosTwoPi(top2 * unit);
    const B zc = r * cosine, zs = r * sine;
    float* out = z + 2 * p0;
#if defined(__AVX512F__)
    if constexpr (W == 16) {
      if (2 * (p0 + W) <= n) {  // interleave (c0, s0, c1, s1, ...) in registers
        const __m512i lo = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
        const __m512i hi = _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
        _mm512_storeu_ps(out, _mm512_permutex2var_ps(zc, lo, zs));
        _mm512_storeu_ps(out + W, _mm512_permutex2var_ps(zc, hi, zs));
        continue;
      }
    }
#endif
    zc.store_aligned(c);
    zs.store_aligned(s);
    for (int l = 0; l < m; ++l) {
      const int i = 2 * (p0 + l);
      out[2 * l] = c[l];
      if (i + 1 < n) out[2 * l + 1] = s[l];
    }
  }
}

}  // namespace
}  // namespace beliefdrive::control::detail
