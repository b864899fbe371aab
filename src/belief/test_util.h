// Test helpers for the belief module: conversions to Eigen (double reference computations), random
// matrices, and lane access for xsimd batches. Test-only; not installed.
#pragma once

#include <array>
#include <cstddef>

#include <Eigen/Dense>
#include <xsimd/xsimd.hpp>

#include "beliefdrive/belief/matrix.h"
#include "beliefdrive/math/rng.h"

namespace beliefdrive::belief::testing {

using FloatBatch = xsimd::batch<float>;
inline constexpr std::size_t kLanes = FloatBatch::size;

template <std::size_t R, std::size_t C>
Eigen::Matrix<double, int(R), int(C)> ToEigen(const Mat<double, R, C>& m) {
  Eigen::Matrix<double, int(R), int(C)> e;
  for (std::size_t r = 0; r < R; ++r)
    for (std::size_t c = 0; c < C; ++c) e(int(r), int(c)) = m[r][c];
  return e;
}

template <std::size_t R, std::size_t C>
Mat<double, R, C> FromEigen(const Eigen::Matrix<double, int(R), int(C)>& e) {
  Mat<double, R, C> m;
  for (std::size_t r = 0; r < R; ++r)
    for (std::size_t c = 0; c < C; ++c) m[r][c] = e(int(r), int(c));
  return m;
}

template <std::size_t R, std::size_t C>
Mat<double, R, C> RandomMat(math::Rng& rng, double lo = -1.0, double hi = 1.0) {
  math::UniformDistribution<double> u(lo, hi);
  Mat<double, R, C> m;
  for (auto& row : m)
    for (double& v : row) v = u(rng);
  return m;
}

/// B B^T + eps I with B uniform in [-1, 1]: symmetric positive definite, condition number moderate.
template <std::size_t N>
Mat<double, N, N> RandomSpd(math::Rng& rng, double eps = 0.1) {
  const auto B = ToEigen(RandomMat<N, N>(rng));
  Eigen::Matrix<double, int(N), int(N)> P = B * B.transpose();
  P += eps * Eigen::Matrix<double, int(N), int(N)>::Identity();
  return FromEigen<N, N>(P);
}

/// Largest absolute entry of an Eigen expression (for relative tolerances).
template <class E>
double MaxAbs(const E& e) {
  return e.cwiseAbs().maxCoeff();
}

/// Lane `lane` of a batch.
inline float Lane(const FloatBatch& b, std::size_t lane) {
  alignas(64) std::array<float, kLanes> tmp;
  b.store_unaligned(tmp.data());
  return tmp[lane];
}

/// A batch from kLanes scalars.
inline FloatBatch MakeBatch(const std::array<float, kLanes>& v) { return FloatBatch::load_unaligned(v.data()); }

}  // namespace beliefdrive::belief::testing
