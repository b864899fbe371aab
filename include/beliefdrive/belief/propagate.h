// Covariance propagation of the belief (paper eq. "general_unc_update"):
//   P_{t+1} = A_t P_t A_t^T + Q_t dt.
#pragma once

#include <cstddef>

#include "beliefdrive/belief/matrix.h"
#include "beliefdrive/math/scalar.h"

namespace beliefdrive::belief {

/// One step of covariance propagation, P+ = A P A^T + Q dt.
///
/// @param P  N x N covariance of the belief state at t (symmetric; units of the state squared).
/// @param A  N x N Jacobian d x~_{t+1} / d x~_t of the discrete-time mean dynamics.
/// @param Q  N x N process-noise rate (symmetric; state units squared per second).
/// @param dt time step in s.
/// @returns P+ (N x N). Only the upper triangle (r <= c) is computed and then mirrored, so the
///          result is exactly symmetric whatever the rounding (the Cholesky factorisation reads one
///          triangle only and relies on that). P and Q are taken as symmetric: the lower triangle
///          of Q is not read.
template <class T, std::size_t N>
SquareMat<T, N> Propagate(const SquareMat<T, N>& P, const SquareMat<T, N>& A, const SquareMat<T, N>& Q,
                          double dt) {
  static_assert(N >= 1, "Propagate needs N >= 1");
  const SquareMat<T, N> AP = Multiply(A, P);
  const T dt_t = math::constant(P[0][0], dt);
  SquareMat<T, N> out;
  for (std::size_t r = 0; r < N; ++r) {
    for (std::size_t c = r; c < N; ++c) {
      // (A P A^T)[r][c] = sum_k (A P)[r][k] A[c][k]
      T s = AP[r][0] * A[c][0];
      for (std::size_t k = 1; k < N; ++k) s = s + AP[r][k] * A[c][k];
      out[r][c] = s + Q[r][c] * dt_t;
      out[c][r] = out[r][c];
    }
  }
  return out;
}

}  // namespace beliefdrive::belief
