// Sigma points of the unscented transform (paper section "Unscented Transform").
//
// Layout of the 2N + 1 points (kNumSigmaPoints<N>):
//   index 0          the mean
//   index 1 + j      mean + c S_j   (j = 0..N-1)
//   index 1 + N + j  mean - c S_j
// where S_j is the j-th COLUMN of the factor S (S S^T = P, cholesky.h) and c = sigma_point_scale.
//
// Column, not row: the paper writes "L_j is a given row of L", but only columns reproduce the
// covariance, sum_j S_j S_j^T = S S^T = P (the rows give sum_j L^T e_j e_j^T L = L^T L != P in general).
// With the weights w0 = 1 - N / c^2 (mean) and wi = 1 / (2 c^2) (others) the weighted mean of the points
// is the mean and their weighted covariance is P, exactly (UnscentedWeights). With c = 2 and N = 4
// (the paper's nominal case) w0 = 0.
// When the factorisation fails (P not positive definite) S = 0 and every point equals the mean
// (the paper's rule).
#pragma once

#include <array>
#include <cstddef>
#include <string>

#include "beliefdrive/belief/cholesky.h"
#include "beliefdrive/belief/matrix.h"
#include "beliefdrive/math/scalar.h"

namespace beliefdrive::belief {

/// Number of sigma points, 2N + 1.
template <std::size_t N>
inline constexpr std::size_t kNumSigmaPoints = 2 * N + 1;

/// Index of the mean point and of the +/- points along column j (layout in the file comment).
inline constexpr std::size_t kSigmaMeanIndex = 0;
template <std::size_t N>
constexpr std::size_t SigmaPlusIndex(std::size_t j) { return 1 + j; }
template <std::size_t N>
constexpr std::size_t SigmaMinusIndex(std::size_t j) { return 1 + N + j; }

/// Unscented-transform settings.
struct SigmaPointOptions {
  /// c in mean +/- c S_j (DESIGN.md 4: `sigma_point_scale`, the paper's second c_sigma); nominal 2.0.
  double sigma_point_scale = 2.0;

  /// False (with a reason in *error when error != nullptr) unless sigma_point_scale is finite and > 0.
  bool IsValid(std::string* error) const;
};

/// The weights of the points: `mean` for index 0, `other` for each of the 2N others.
struct UnscentedWeights {
  double mean;   ///< w0 = 1 - N / c^2 (may be negative for c^2 < N)
  double other;  ///< wi = 1 / (2 c^2)
};

/// Weights with which sum_i w_i x_i = mean and sum_i w_i (x_i - mean)(x_i - mean)^T = P exactly.
/// @param n state dimension N; @param c sigma_point_scale (> 0).
constexpr UnscentedWeights MakeUnscentedWeights(std::size_t n, double c) {
  return UnscentedWeights{1.0 - static_cast<double>(n) / (c * c), 1.0 / (2.0 * c * c)};
}

/// The 2N + 1 sigma points, layout as in the file comment.
template <class T, std::size_t N>
using SigmaPointSet = std::array<Vec<T, N>, kNumSigmaPoints<N>>;

/// Sigma points from a factor S (S S^T = P): mean, mean + c S_j, mean - c S_j (columns S_j).
template <class T, std::size_t N>
SigmaPointSet<T, N> SigmaPointsFromFactor(const Vec<T, N>& mean, const SquareMat<T, N>& S, double c) {
  const T ct = math::constant(mean[0], c);
  SigmaPointSet<T, N> pts;
  pts[kSigmaMeanIndex] = mean;
  for (std::size_t j = 0; j < N; ++j) {
    for (std::size_t r = 0; r < N; ++r) {
      const T delta = ct * S[r][j];
      pts[SigmaPlusIndex<N>(j)][r] = mean[r] + delta;
      pts[SigmaMinusIndex<N>(j)][r] = mean[r] - delta;
    }
  }
  return pts;
}

/// Sigma points and the factorisation status of one belief (mean, P).
template <class T, std::size_t N>
struct SigmaPointResult {
  SigmaPointSet<T, N> points;
  math::MaskOf<T> ok;  ///< Cholesky success (per lane); where false all points equal the mean.
};

/// Factorises P in `order` (cholesky.h) and builds the sigma points with c = options.sigma_point_scale.
template <class T, std::size_t N>
SigmaPointResult<T, N> ComputeSigmaPoints(const Vec<T, N>& mean, const SquareMat<T, N>& P,
                                          const SigmaPointOptions& options = {},
                                          const CholeskyOrder<N>& order = IdentityOrder<N>()) {
  const CholeskyResult<T, N> chol = Cholesky(P, order);
  return SigmaPointResult<T, N>{SigmaPointsFromFactor(mean, chol.factor, options.sigma_point_scale), chol.ok};
}

}  // namespace beliefdrive::belief
