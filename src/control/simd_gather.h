// Gathers for the per-ISA control kernels.
#pragma once

#include <type_traits>
#include <utility>

#include <xsimd/xsimd.hpp>

namespace beliefdrive::control::detail {
namespace {

/// base[index] per lane: the native gathers of AVX2 and AVX-512 (xsimd 8 emulates them lane by
/// lane), xsimd's elsewhere.
template <class T>
T Gather(const float* base, const xsimd::as_integer_t<T>& index) {
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, xsimd::batch<float, xsimd::avx512f>>) return _mm512_i32gather_ps(index, base, 4);
#endif
#if defined(__AVX2__)
  if constexpr (std::is_same_v<T, xsimd::batch<float, xsimd::fma3<xsimd::avx2>>>) return _mm256_i32gather_ps(base, index, 4);
#endif
  return T::gather(base, index);
}

#if defined(__AVX512F__)
/// The even and the odd 32-bit lanes of the 32 lanes (a, b), in order: the pairs (x_2i, x_2i+1)
/// of an interleaved sequence split into {x_0, x_2, ...} and {x_1, x_3, ...}.
inline std::pair<xsimd::batch<float, xsimd::avx512f>, xsimd::batch<float, xsimd::avx512f>> Deinterleave(__m512 a, __m512 b) {
  const __m512i even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
  const __m512i odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
  return {_mm512_permutex2var_ps(a, even, b), _mm512_permutex2var_ps(a, odd, b)};
}
#endif

/// {base[index], base[index + 1]} per lane: two adjacent floats. On AVX-512 one 64-bit gather per
/// eight lanes (16 element loads instead of 32) and a permute that splits the pairs; elsewhere two
/// gathers.
template <class T>
std::pair<T, T> GatherPair(const float* base, const xsimd::as_integer_t<T>& index) {
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, xsimd::batch<float, xsimd::avx512f>>) {
    const __m512i idx = index;
    // Lanes 0-7 and 8-15: each 64-bit element holds (base[i], base[i + 1]) of one lane.
    const __m512d lo = _mm512_i32gather_pd(_mm512_castsi512_si256(idx), base, 4);
    const __m512d hi = _mm512_i32gather_pd(_mm512_extracti64x4_epi64(idx, 1), base, 4);
    return Deinterleave(_mm512_castpd_ps(lo), _mm512_castpd_ps(hi));
  }
#endif
  return {Gather<T>(base, index), Gather<T>(base + 1, index)};
}

}  // namespace
}  // namespace beliefdrive::control::detail
