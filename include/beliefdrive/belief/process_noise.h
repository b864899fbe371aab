// Structured process noise of the paper (section "Process Noise Learning", eq. "specific_unc_update"):
//
//   Q = G diag(sigmoid(q) .* noise_scale) G^T  +  kappa(Q') .* kappa_scale          (NoiseForm::kPaper)
//
// G (N x M) = d h(f(.)) / d pi maps the M independent noise inputs pi (states outside x~ and force-space
// outputs) into the N belief states; q (M) and Q' (packed upper triangle, N (N + 1) / 2, see matrix.h)
// are network outputs; noise_scale (M, the paper's c_sigma) and kappa_scale (N x N, c_kappa) are fit
// constants. kappa maps the packed Q' to a symmetric matrix: sigmoid on the diagonal, tanh off it.
// Units: Q is a rate, state units squared per second (Propagate multiplies it by dt).
//
// kappa(Q') .* kappa_scale is not positive semi-definite in general (a symmetric matrix with unit
// diagonal bound and off-diagonals up to 1 in magnitude can be indefinite, e.g. [[0.1, 0.9], [0.9, 0.1]]).
// NoiseForm::kPsd replaces that term with one that is PSD by construction:
//
//   L lower triangular, L_ii = sigmoid(Q'_ii), L_rc = tanh(Q'_cr) for r > c  (same packed values, mirrored
//   into the lower triangle), D = diag(sqrt(|kappa_scale_ii|)),  Q'_psd = D (L L^T) D.
//
// Why PSD: L L^T is a Gram matrix, x^T L L^T x = |L^T x|^2 >= 0, and congruence by the diagonal D
// preserves this, x^T D L L^T D x = |L^T D x|^2 >= 0. Since sigmoid > 0, L is non-singular, so Q'_psd
// is even positive definite whenever every kappa_scale_ii != 0. The |.| keeps a trained scale that
// crossed zero from producing NaN; for the validated (non-negative) scales it is the identity. Only the
// diagonal of kappa_scale enters this form: an arbitrary symmetric Hadamard factor would destroy the
// PSD property (Schur's product theorem needs it PSD itself).
//
// The G term is PSD when noise_scale >= 0 (G diag(s) G^T = (G diag(sqrt s)) (G diag(sqrt s))^T).
// Either term can be disabled (the paper's ablation uses q only, Q' only, or both).
#pragma once

#include <cstddef>
#include <string>
#include <string_view>

#include "beliefdrive/belief/matrix.h"
#include "beliefdrive/math/scalar.h"

namespace beliefdrive::belief {

/// Which unstructured term kappa(Q') the process noise uses.
enum class NoiseForm {
  kPaper,  ///< kappa(Q') .* kappa_scale, as in the paper (not always PSD).
  kPsd,    ///< D (L L^T) D, PSD by construction (see the file comment).
};

/// "paper" or "psd".
std::string_view NoiseFormName(NoiseForm form);
/// Inverse of NoiseFormName. @throws std::invalid_argument naming the bad value.
NoiseForm ParseNoiseForm(std::string_view name);

/// Which terms of Q are assembled and how.
struct ProcessNoiseOptions {
  NoiseForm form = NoiseForm::kPaper;
  bool use_structured = true;    ///< the G diag(sigmoid(q) .* noise_scale) G^T term
  bool use_unstructured = true;  ///< the kappa(Q') term (in the chosen form)

  /// False (with a reason in *error when error != nullptr) if both terms are disabled: Q would be
  /// zero and the propagated covariance would stay singular (the NLL loss needs P^-1).
  bool IsValid(std::string* error) const;
};

/// kappa(Q') .* kappa_scale (the paper's unstructured term). Entry (r, c), r <= c, is
/// f(Q'[PackedIndex(r, c)]) * kappa_scale[r][c] with f = sigmoid on the diagonal and tanh off it, and
/// is mirrored to (c, r): the result is exactly symmetric and the lower triangle of kappa_scale is
/// not read.
template <class T, std::size_t N>
SquareMat<T, N> KappaPaper(const Packed<T, N>& q_prime, const SquareMat<T, N>& kappa_scale) {
  SquareMat<T, N> out;
  for (std::size_t r = 0; r < N; ++r) {
    out[r][r] = math::sigmoid(q_prime[PackedIndex<N>(r, r)]) * kappa_scale[r][r];
    for (std::size_t c = r + 1; c < N; ++c) {
      out[r][c] = math::tanh(q_prime[PackedIndex<N>(r, c)]) * kappa_scale[r][c];
      out[c][r] = out[r][c];
    }
  }
  return out;
}

/// The lower-triangular L of NoiseForm::kPsd: L[r][r] = sigmoid(Q'[PackedIndex(r, r)]),
/// L[r][c] = tanh(Q'[PackedIndex(c, r)]) for r > c, zero above the diagonal. N is explicit (it cannot
/// be deduced from the packed size): PsdNoiseFactor<4>(q_prime).
template <std::size_t N, class T>
SquareMat<T, N> PsdNoiseFactor(const Packed<T, N>& q_prime) {
  SquareMat<T, N> L = FilledMat<N, N>(q_prime[0], 0.0);
  for (std::size_t r = 0; r < N; ++r) {
    L[r][r] = math::sigmoid(q_prime[PackedIndex<N>(r, r)]);
    for (std::size_t c = 0; c < r; ++c) L[r][c] = math::tanh(q_prime[PackedIndex<N>(c, r)]);
  }
  return L;
}

/// D (L L^T) D with L = PsdNoiseFactor(q_prime) and D = diag(sqrt(|kappa_scale_ii|)); PSD by
/// construction (file comment). Only the diagonal of kappa_scale is read. Exactly symmetric.
template <class T, std::size_t N>
SquareMat<T, N> KappaPsd(const Packed<T, N>& q_prime, const SquareMat<T, N>& kappa_scale) {
  const SquareMat<T, N> L = PsdNoiseFactor<N>(q_prime);
  Vec<T, N> d;
  for (std::size_t i = 0; i < N; ++i) d[i] = math::sqrt(math::abs(kappa_scale[i][i]));
  SquareMat<T, N> out;
  for (std::size_t r = 0; r < N; ++r) {
    for (std::size_t c = r; c < N; ++c) {
      // (L L^T)[r][c] = sum_{k <= r} L[r][k] L[c][k]  (L[r][k] = 0 for k > r, and r <= c)
      T s = L[r][0] * L[c][0];
      for (std::size_t k = 1; k <= r; ++k) s = s + L[r][k] * L[c][k];
      out[r][c] = d[r] * s * d[c];
      out[c][r] = out[r][c];
    }
  }
  return out;
}

/// G diag(sigmoid(q) .* noise_scale) G^T (the structured term), N x N, exactly symmetric.
/// With M == 0 this is the zero matrix shaped like `like`.
template <class T, std::size_t N, std::size_t M>
SquareMat<T, N> StructuredNoiseTerm(const Mat<T, N, M>& G, const Vec<T, M>& q, const Vec<T, M>& noise_scale,
                                    const T& like) {
  SquareMat<T, N> out = FilledMat<N, N>(like, 0.0);
  if constexpr (M > 0) {
    Vec<T, M> w;
    for (std::size_t m = 0; m < M; ++m) w[m] = math::sigmoid(q[m]) * noise_scale[m];
    for (std::size_t r = 0; r < N; ++r) {
      for (std::size_t c = r; c < N; ++c) {
        T s = G[r][0] * w[0] * G[c][0];
        for (std::size_t m = 1; m < M; ++m) s = s + G[r][m] * w[m] * G[c][m];
        out[r][c] = s;
        out[c][r] = s;
      }
    }
  }
  return out;
}

/// The process-noise rate Q (N x N, state units squared per second) of the paper, eq.
/// "specific_unc_update", with the unstructured term in options.form.
///
/// @param G           N x M noise Jacobian d h(f(.)) / d pi (M may be 0: no structured inputs).
/// @param q           M structured network outputs (pre-sigmoid).
/// @param noise_scale M scales c_sigma (>= 0 keeps the term PSD).
/// @param q_prime     packed upper triangle of Q' (N (N + 1) / 2 pre-activation values, matrix.h).
/// @param kappa_scale N x N symmetric scale c_kappa (kPaper reads its upper triangle, kPsd its diagonal).
/// @param options     terms and form; a disabled term contributes zero (its inputs are not read,
///                    except q_prime[0] which gives the result its shape).
/// @returns Q, exactly symmetric.
template <class T, std::size_t N, std::size_t M>
SquareMat<T, N> StructuredProcessNoise(const Mat<T, N, M>& G, const Vec<T, M>& q, const Vec<T, M>& noise_scale,
                                       const Packed<T, N>& q_prime, const SquareMat<T, N>& kappa_scale,
                                       const ProcessNoiseOptions& options) {
  static_assert(N >= 1, "StructuredProcessNoise needs N >= 1");
  SquareMat<T, N> Q = FilledMat<N, N>(q_prime[0], 0.0);
  if (options.use_structured) Q = StructuredNoiseTerm(G, q, noise_scale, q_prime[0]);
  if (options.use_unstructured) {
    const SquareMat<T, N> K =
        options.form == NoiseForm::kPsd ? KappaPsd(q_prime, kappa_scale) : KappaPaper(q_prime, kappa_scale);
    for (std::size_t r = 0; r < N; ++r)
      for (std::size_t c = 0; c < N; ++c) Q[r][c] = Q[r][c] + K[r][c];
  }
  return Q;
}

}  // namespace beliefdrive::belief
