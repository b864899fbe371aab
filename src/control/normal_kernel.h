// Standard normals for the control sampler (sampling.cc), compiled once per instruction set
// (kernels_sse2.cc, kernels_avx2.cc, kernels_avx512.cc) through colored_kernel.h.
//
// Lane-major: lane l of a register draws from its own stream (math::Rng with key keys[l]; one
// sample per lane). Pair p of stream values (u1, u2) gives z_{2p} = r cos(2 pi u2), z_{2p+1} =
// r sin(2 pi u2), r = sqrt(-2 log u1): both Box-Muller outputs, in float, with u1 = 1 - (top 24
// bits) 2^-24 in (0, 1] and u2 = (top 24 bits) 2^-24 (so |z| <= sqrt(-2 log 2^-24) = 5.77). The
// log is xsimd's, the sin and cos Cephes' polynomials after an exact quadrant split
// (SinCosTwoPi); no libm. The stream values themselves (math::Rng: SplitMix64 of key + k gamma,
// counter-based) are computed 16 lanes at a time on AVX-512 (64-bit multiplies in AVX-512DQ);
// the other ISAs draw them lane by lane. Either way the values, and so the normals, are those of
// the scalar stream.
#pragma once

#include <cstdint>
#include <numbers>
#include <utility>

#include <xsimd/xsimd.hpp>

#include "beliefdrive/math/hash.h"
#include "beliefdrive/math/rng.h"

namespace beliefdrive::control::detail {

namespace {

/// (sin 2 pi u, cos 2 pi u) for u in [0, 1) (a multiple of 2^-24). The quadrant q = round(4 u) is
/// split off exactly (u - q/4 is exact in float), leaving 2 pi (u - q/4) in [-pi/4, pi/4] for
/// Cephes' sinf/cosf polynomials (the ones xsimd evaluates); the quadrant then swaps and signs
/// them. xsimd::sincos spends most of its time reducing an argument of unknown range.
template <class B>
inline std::pair<B, B> SinCosTwoPi(const B& u) {
  const B q = xsimd::nearbyint(u * B(4.0f));
  const B x = B(static_cast<float>(2.0 * std::numbers::pi)) * xsimd::fnma(q, B(0.25f), u);
  const B x2 = x * x;
  const B sine = xsimd::fma(
      x * x2, xsimd::fma(xsimd::fma(B(-1.9515295891e-4f), x2, B(8.3321608736e-3f)), x2, B(-1.6666654611e-1f)), x);
  const B cosine = xsimd::fma(
      x2 * x2,
      xsimd::fma(xsimd::fma(B(2.443315711809948e-5f), x2, B(-1.388731625493765e-3f)), x2, B(4.166664568298827e-2f)),
      xsimd::fnma(B(0.5f), x2, B(1.0f)));
  // The quadrant q mod 4 in float (q = 4 is quadrant 0); the comparisons are exact.
  const B quadrant = xsimd::fnma(B(4.0f), xsimd::floor(q * B(0.25f)), q);
  const auto swap = (quadrant == B(1.0f)) || (quadrant == B(3.0f));
  const auto negate_sin = quadrant >= B(2.0f);
  const auto negate_cos = (quadrant == B(1.0f)) || (quadrant == B(2.0f));
  const B s = xsimd::select(swap, cosine, sine), c = xsimd::select(swap, sine, cosine);
  return {xsimd::select(negate_sin, -s, s), xsimd::select(negate_cos, -c, c)};
}

/// The top 24 bits of value `index` of the W streams keys[0..W) (value k of key K is
/// SplitMix64(K + k gamma), math::Rng), as floats (exact).
template <class Arch>
xsimd::batch<float, Arch> LaneTop24(const uint64_t* keys, uint64_t index) {
  using B = xsimd::batch<float, Arch>;
  constexpr int W = static_cast<int>(B::size);
#if defined(__AVX512F__) && defined(__AVX512DQ__)
  if constexpr (W == 16) {
    const __m512i step = _mm512_set1_epi64(static_cast<long long>(index * math::kGoldenGamma + math::kGoldenGamma));
    const __m512i m1 = _mm512_set1_epi64(static_cast<long long>(0xbf58476d1ce4e5b9ULL));
    const __m512i m2 = _mm512_set1_epi64(static_cast<long long>(0x94d049bb133111ebULL));
    __m256i half[2];
    for (int h = 0; h < 2; ++h) {
      // SplitMix64(key + k gamma) (math/hash.h), whose first step adds gamma once more.
      __m512i z = _mm512_add_epi64(_mm512_loadu_si512(keys + 8 * h), step);
      z = _mm512_mullo_epi64(_mm512_xor_si512(z, _mm512_srli_epi64(z, 30)), m1);
      z = _mm512_mullo_epi64(_mm512_xor_si512(z, _mm512_srli_epi64(z, 27)), m2);
      z = _mm512_xor_si512(z, _mm512_srli_epi64(z, 31));
      half[h] = _mm512_cvtepi64_epi32(_mm512_srli_epi64(z, 40));
    }
    return B(_mm512_cvtepi32_ps(_mm512_inserti64x4(_mm512_castsi256_si512(half[0]), half[1], 1)));
  }
#endif
  alignas(64) float bits[W];
  for (int l = 0; l < W; ++l)
    bits[l] = static_cast<float>(math::SplitMix64(keys[l] + math::kGoldenGamma * index) >> 40);
  return B::load_aligned(bits);
}

/// z[m * W + l] for m < 2 ceil(n / 2): the normals of stream values first + 1 .. of each lane's
/// stream, pair p from values first + 2p + 1 (u1) and first + 2p + 2 (u2), by the arithmetic of the
/// file comment.
template <class Arch>
void LaneNormals(const uint64_t* keys, uint64_t first, int n, float* z) {
  using B = xsimd::batch<float, Arch>;
  constexpr int W = static_cast<int>(B::size);
  const B minus_two(-2.0f), unit(1.0f / 16777216.0f), one(1.0f);
  const int pairs = (n + 1) / 2;
  for (int p = 0; p < pairs; ++p) {
    const B top1 = LaneTop24<Arch>(keys, first + 2 * static_cast<uint64_t>(p) + 1);
    const B top2 = LaneTop24<Arch>(keys, first + 2 * static_cast<uint64_t>(p) + 2);
    const B r = xsimd::sqrt(minus_two * xsimd::log(one - top1 * unit));
    const auto [sine, cosine] = SinCosTwoPi(top2 * unit);
    (r * cosine).store_aligned(z + static_cast<std::size_t>(2 * p) * W);
    (r * sine).store_aligned(z + static_cast<std::size_t>(2 * p + 1) * W);
  }
}

}  // namespace
}  // namespace beliefdrive::control::detail
