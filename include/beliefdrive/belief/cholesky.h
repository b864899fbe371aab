// Cholesky factorisation for the unscented transform (paper section "Unscented Transform"):
// Cholesky-Banachiewicz (row by row), a configurable variable order, and the paper's failure rule
// ("if P is not positive definite, we replace all L_j with a zero vector").
//
// Variable order: order[k] is the ORIGINAL index of the k-th variable factorised. With the
// permutation matrix Pi (Pi[k][order[k]] = 1) the permuted matrix is P_pi = Pi P Pi^T, i.e.
// P_pi[a][b] = P[order[a]][order[b]], and it is factorised as P_pi = L L^T (L lower triangular).
// The returned factor is expressed in the original coordinates: S = Pi^T L, S[order[a]][c] = L[a][c],
// so that S S^T = Pi^T L L^T Pi = P. S is lower triangular only for the identity order. The paper
// orders (p_x, p_y, yaw, v_x), which in beliefdrive's layout (matrix.h BeliefIndex) is the identity.
//
// Failure: every pivot d_i = P_pi[i][i] - sum_{k<i} L[i][k]^2 must satisfy 0 < d_i < +inf (NaN fails
// both comparisons). Every lower-triangle entry L[i][j] enters pivot i squared, so a NaN or infinite
// input anywhere in the lower triangle of P_pi (or an overflow) also fails some pivot. On failure the
// WHOLE factor is zero and `ok` is false; for SIMD batches both hold per lane (math::select).
// Only the lower triangle of P_pi is read: P is taken as symmetric.
#pragma once

#include <array>
#include <cstddef>
#include <limits>

#include "beliefdrive/belief/matrix.h"
#include "beliefdrive/math/scalar.h"

namespace beliefdrive::belief {

/// A variable order: a permutation of 0..N-1 (order[k] = original index of the k-th pivot).
template <std::size_t N>
using CholeskyOrder = std::array<std::size_t, N>;

/// The identity order 0, 1, ..., N-1.
template <std::size_t N>
constexpr CholeskyOrder<N> IdentityOrder() {
  CholeskyOrder<N> o{};
  for (std::size_t i = 0; i < N; ++i) o[i] = i;
  return o;
}

/// The paper's order (p_x, p_y, yaw, v_x) in beliefdrive's belief layout (the identity).
inline constexpr CholeskyOrder<kBeliefDim> kPaperCholeskyOrder = {kPx, kPy, kYaw, kVx};

/// True if `order` is a permutation of 0..N-1. Validate configurations with it: Cholesky() does not.
template <std::size_t N>
constexpr bool IsValidOrder(const CholeskyOrder<N>& order) {
  std::array<bool, N> seen{};
  for (std::size_t i = 0; i < N; ++i) {
    if (order[i] >= N || seen[order[i]]) return false;
    seen[order[i]] = true;
  }
  return true;
}

/// Result of Cholesky(): `factor` S with S S^T = P (zero where !ok), `ok` the per-lane success mask
/// (bool for float/double, xsimd::batch_bool for batches).
template <class T, std::size_t N>
struct CholeskyResult {
  SquareMat<T, N> factor;
  math::MaskOf<T> ok;
};

/// Cholesky-Banachiewicz factorisation of a symmetric positive-definite N x N matrix in a variable order.
///
/// @param P     N x N symmetric matrix (only the lower triangle of P[order][order] is read).
/// @param order variable order (file comment); must satisfy IsValidOrder (not checked here).
/// @returns {S, ok}: S = Pi^T L with L L^T = P[order][order], so S S^T = P; S = 0 and ok = false
///          (per lane) where some pivot is <= 0 or non-finite. Never throws, never branches on values.
template <class T, std::size_t N>
CholeskyResult<T, N> Cholesky(const SquareMat<T, N>& P, const CholeskyOrder<N>& order = IdentityOrder<N>()) {
  static_assert(N >= 1, "Cholesky needs N >= 1");
  const T& like = P[0][0];
  const T zero = math::constant(like, 0.0);
  const T one = math::constant(like, 1.0);
  const T inf = math::constant(like, std::numeric_limits<double>::infinity());
  math::MaskOf<T> ok = math::less_equal(zero, zero);  // all true, shaped like T

  SquareMat<T, N> L = FilledMat<N, N>(like, 0.0);
  for (std::size_t i = 0; i < N; ++i) {
    for (std::size_t j = 0; j <= i; ++j) {
      // s = P_pi[i][j] - sum_{k<j} L[i][k] L[j][k]
      T s = P[order[i]][order[j]];
      for (std::size_t k = 0; k < j; ++k) s = s - L[i][k] * L[j][k];
      if (i == j) {
        const auto pivot_ok = math::logical_and<T>(math::less(zero, s), math::less(s, inf));
        ok = math::logical_and<T>(ok, pivot_ok);
        // A failed lane takes sqrt(1) so that the remaining arithmetic stays finite; it is zeroed below.
        L[i][i] = math::sqrt(math::select(pivot_ok, s, one));
      } else {
        L[i][j] = s / L[j][j];
      }
    }
  }

  CholeskyResult<T, N> result{FilledMat<N, N>(like, 0.0), ok};
  for (std::size_t a = 0; a < N; ++a)
    for (std::size_t c = 0; c <= a; ++c) result.factor[order[a]][c] = math::select(ok, L[a][c], zero);
  return result;
}

}  // namespace beliefdrive::belief
