// Gathers for the per-ISA control kernels.
#pragma once

#include <type_traits>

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

}  // namespace
}  // namespace beliefdrive::control::detail
