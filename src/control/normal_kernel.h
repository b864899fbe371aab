// Standard normals for the control sampler (sampling.cc), compiled once per instruction set
// (kernels_sse2.cc, kernels_avx2.cc, kernels_avx512.cc) and chosen at run time.
//
// Pair p of stream values (u1, u2) gives z_{2p} = r cos(2 pi u2), z_{2p+1} = r sin(2 pi u2),
// r = sqrt(-2 log u1): both Box-Muller outputs, in float, with u1 = 1 - (top 24 bits) 2^-24 in
// (0, 1] and u2 = (top 24 bits) 2^-24 (so |z| <= sqrt(-2 log 2^-24) = 5.77). The log, sin and cos
// are xsimd's own code (no libm), vectorised over pairs.
#pragma once

#include <algorithm>
#include <cstdint>
#include <numbers>

#include <xsimd/xsimd.hpp>

#include "beliefdrive/math/rng.h"

namespace beliefdrive::control::detail {

/// z[0..n) from ceil(n/2) pairs of rng's stream values.
using NormalFillFn = void (*)(math::Rng& rng, double* z, int n);
NormalFillFn NormalsSse2();
NormalFillFn NormalsAvx2();
NormalFillFn NormalsAvx512();

namespace {

template <class Arch>
void FillNormals(math::Rng& rng, double* z, int n) {
  using B = xsimd::batch<float, Arch>;
  constexpr int W = static_cast<int>(B::size);
  constexpr float kUnit = 1.0f / 16777216.0f;  // 2^-24
  const int pairs = (n + 1) / 2;
  alignas(64) float u1[W], u2[W], c[W], s[W];
  const B two_pi(static_cast<float>(2.0 * std::numbers::pi)), minus_two(-2.0f);
  for (int p0 = 0; p0 < pairs; p0 += W) {
    const int m = std::min(W, pairs - p0);
    for (int l = 0; l < W; ++l) {
      if (l < m) {
        u1[l] = 1.0f - static_cast<float>(rng() >> 40) * kUnit;
        u2[l] = static_cast<float>(rng() >> 40) * kUnit;
      } else {
        u1[l] = 1.0f;
        u2[l] = 0.0f;
      }
    }
    const B r = xsimd::sqrt(minus_two * xsimd::log(B::load_aligned(u1)));
    const auto [sine, cosine] = xsimd::sincos(two_pi * B::load_aligned(u2));
    (r * cosine).store_aligned(c);
    (r * sine).store_aligned(s);
    for (int l = 0; l < m; ++l) {
      const int i = 2 * (p0 + l);
      z[i] = c[l];
      if (i + 1 < n) z[i + 1] = s[l];
    }
  }
}

}  // namespace
}  // namespace beliefdrive::control::detail
