// Small fixed-size vectors and matrices over any scalar with math::ScalarOps (double, float,
// xsimd::batch<float>, math::Dual, torch::Tensor), and the named layout of the belief state.
//
// Layouts:
//   Vec<T, N>       std::array<T, N>
//   Mat<T, R, C>    std::array<std::array<T, C>, R>, row-major: M[r][c] is row r, column c.
//   SquareMat<T, N> Mat<T, N, N>
//   Packed<T, N>    the upper triangle INCLUDING the diagonal, N (N + 1) / 2 values, row-major over
//                   the upper triangle: (0,0), (0,1), ..., (0,N-1), (1,1), (1,2), ..., (N-1,N-1).
//                   PackedIndex<N>(r, c) (r <= c) gives the position of (r, c).
//
// All helpers build values with math::constant(like, v), never by value-initialising T, so they
// also work for scalar types whose default value is not a number (torch::Tensor).
#pragma once

#include <array>
#include <cstddef>

#include "beliefdrive/math/scalar.h"

namespace beliefdrive::belief {

template <class T, std::size_t N>
using Vec = std::array<T, N>;

template <class T, std::size_t R, std::size_t C>
using Mat = std::array<std::array<T, C>, R>;

template <class T, std::size_t N>
using SquareMat = Mat<T, N, N>;

/// Number of entries of the packed upper triangle (diagonal included) of an N x N matrix.
template <std::size_t N>
inline constexpr std::size_t kPackedSize = N * (N + 1) / 2;

template <class T, std::size_t N>
using Packed = std::array<T, kPackedSize<N>>;

/// Position of entry (r, c), r <= c, in the row-major packed upper triangle of an N x N matrix:
/// rows 0..r-1 contribute N, N-1, ..., N-r+1 entries, then c - r entries precede (r, c) in row r.
template <std::size_t N>
constexpr std::size_t PackedIndex(std::size_t r, std::size_t c) {
  return r * N - r * (r - 1) / 2 + (c - r);
}

/// The belief state x~ = (p_x, p_y, yaw, v_x) of the paper (DESIGN.md 1): positions in m (world
/// frame), yaw in rad (counter-clockwise from world x), body-frame forward speed v_x in m/s.
enum BeliefIndex : std::size_t { kPx = 0, kPy = 1, kYaw = 2, kVx = 3 };
inline constexpr std::size_t kBeliefDim = 4;

/// An R x C matrix with every entry math::constant(like, v).
template <std::size_t R, std::size_t C, class T>
Mat<T, R, C> FilledMat(const T& like, double v) {
  const T value = math::constant(like, v);
  Mat<T, R, C> m;
  for (auto& row : m) row.fill(value);
  return m;
}

/// The N x N identity, shaped like `like`.
template <std::size_t N, class T>
SquareMat<T, N> IdentityMat(const T& like) {
  SquareMat<T, N> m = FilledMat<N, N>(like, 0.0);
  const T one = math::constant(like, 1.0);
  for (std::size_t i = 0; i < N; ++i) m[i][i] = one;
  return m;
}

/// The transpose of an R x C matrix.
template <class T, std::size_t R, std::size_t C>
Mat<T, C, R> Transpose(const Mat<T, R, C>& a) {
  Mat<T, C, R> t;
  for (std::size_t r = 0; r < R; ++r)
    for (std::size_t c = 0; c < C; ++c) t[c][r] = a[r][c];
  return t;
}

/// The product A B of an R x K and a K x C matrix (K >= 1).
template <class T, std::size_t R, std::size_t K, std::size_t C>
Mat<T, R, C> Multiply(const Mat<T, R, K>& a, const Mat<T, K, C>& b) {
  static_assert(K >= 1, "Multiply needs an inner dimension of at least 1");
  Mat<T, R, C> p;
  for (std::size_t r = 0; r < R; ++r)
    for (std::size_t c = 0; c < C; ++c) {
      T s = a[r][0] * b[0][c];
      for (std::size_t k = 1; k < K; ++k) s = s + a[r][k] * b[k][c];
      p[r][c] = s;
    }
  return p;
}

/// G diag(w) G^T for an N x M matrix G and weights w over the first `used` columns
/// (1 <= used <= M): S[r][c] = sum_m G[r][m] w[m] G[c][m], computed for r <= c and mirrored, so the
/// result is exactly symmetric.
template <class T, std::size_t N, std::size_t M>
SquareMat<T, N> WeightedGram(const Mat<T, N, M>& G, const Vec<T, M>& w, int used) {
  SquareMat<T, N> S;
  for (std::size_t r = 0; r < N; ++r)
    for (std::size_t c = r; c < N; ++c) {
      T s = G[r][0] * w[0] * G[c][0];
      for (std::size_t m = 1; m < static_cast<std::size_t>(used); ++m) s = s + G[r][m] * w[m] * G[c][m];
      S[r][c] = s;
      S[c][r] = s;
    }
  return S;
}

}  // namespace beliefdrive::belief
