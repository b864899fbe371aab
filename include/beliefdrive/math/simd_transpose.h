// Register transposes for the per-ISA kernels (runtime's rollout, control's sampler). Internal
// linkage, so that the linker never hands a baseline caller a copy compiled for a wide ISA; only
// the AVX-512 translation units call the AVX-512 ones (their intrinsics need the ISA's flags).
#pragma once

#include <immintrin.h>

namespace beliefdrive::math::detail {
namespace {

/// Transposes 16 x 16 floats in registers: on return r[j] holds element j of each input row
/// (lane l from input r[l]). 64 shuffles: 4 x 4 transposes within each 128-bit block, then a 4 x 4
/// transpose of the blocks.
inline void Transpose16x16(__m512 r[16]) {
  __m512 t[16];
  // Within each 128-bit block: 4 x 4 transposes of rows 4m..4m+3 (t[4m + j], block g = column
  // 4 g + j of those rows).
  for (int k = 0; k < 8; ++k) {
    t[2 * k] = _mm512_unpacklo_ps(r[2 * k], r[2 * k + 1]);
    t[2 * k + 1] = _mm512_unpackhi_ps(r[2 * k], r[2 * k + 1]);
  }
  for (int m = 0; m < 4; ++m) {
    const __m512d a = _mm512_castps_pd(t[4 * m]), b = _mm512_castps_pd(t[4 * m + 1]);
    const __m512d c = _mm512_castps_pd(t[4 * m + 2]), d = _mm512_castps_pd(t[4 * m + 3]);
    t[4 * m] = _mm512_castpd_ps(_mm512_unpacklo_pd(a, c));
    t[4 * m + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(a, c));
    t[4 * m + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(b, d));
    t[4 * m + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(b, d));
  }
  // Then a 4 x 4 transpose of the 128-bit blocks of t[j], t[4 + j], t[8 + j], t[12 + j].
  for (int j = 0; j < 4; ++j) {
    const __m512 e0 = _mm512_shuffle_f32x4(t[j], t[4 + j], 0x44), e1 = _mm512_shuffle_f32x4(t[j], t[4 + j], 0xEE);
    const __m512 e2 = _mm512_shuffle_f32x4(t[8 + j], t[12 + j], 0x44),
                 e3 = _mm512_shuffle_f32x4(t[8 + j], t[12 + j], 0xEE);
    r[j] = _mm512_shuffle_f32x4(e0, e2, 0x88);
    r[4 + j] = _mm512_shuffle_f32x4(e0, e2, 0xDD);
    r[8 + j] = _mm512_shuffle_f32x4(e1, e3, 0x88);
    r[12 + j] = _mm512_shuffle_f32x4(e1, e3, 0xDD);
  }
}

}  // namespace
}  // namespace beliefdrive::math::detail
