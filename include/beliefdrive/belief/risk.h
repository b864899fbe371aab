// Empirical risk measures over the costs of one time step's sigma points (paper section "Empirical Risk
// Measure Computation"). n = costs.size() is 2N + 1 (9 for the baseline belief).
//
// Definitions, with l_(0) <= ... <= l_(n-1) the sorted costs:
//   kMean      (1/n) sum_i l_i
//   kMax/kMin  l_(n-1) / l_(0)
//   kMedian    l_(n/2) for odd n, (l_(n/2-1) + l_(n/2)) / 2 for even n (numpy.median)
//   kVaR       linear-interpolation quantile, numpy.percentile's default method 'linear':
//                h = (n-1) alpha, VaR = l_(floor h) + (h - floor h) (l_(floor h + 1) - l_(floor h))
//   kCVaR      the paper's formula CVaR = VaR + 1/(n (1-alpha)) sum_i (l_i - VaR)^+, and the maximum at
//              alpha = 1 (DESIGN.md 4: the formula divides by 1 - alpha).
//              Caveats (docs/belief.md): with interpolated VaR it is monotone in alpha at the knots
//              alpha = k/(n-1) but not between them (costs {0,1,1,1,1,1,1,1,1}: CVaR(0.12) = 1.000404 >
//              CVaR(0.125) = 1), and for alpha -> 1 it tends to max + (n-1)/n (l_(n-1) - l_(n-2)),
//              above the maximum it takes at alpha = 1.
//   kCVaRExact the exact CVaR of the empirical distribution (equal weights 1/n), Rockafellar-Uryasev:
//                min_v  v + E[(l - v)^+] / (1 - alpha),
//              attained at v = l_(k-1), k = max(1, ceil(n alpha)): the mean of the worst (1 - alpha)
//              fraction of the mass, the boundary atom weighted fractionally. Monotone in alpha,
//              the mean at alpha = 0, the maximum at alpha = 1.
// alpha is read by kVaR, kCVaR and kCVaRExact only.
//
// Hot-path contract: never throws, never allocates (the scratch overload; the float/double overloads
// use a stack buffer for n <= kRiskStackCapacity), and returns +infinity if any cost is NaN or
// infinite (the controller treats it as lethal; DESIGN.md 2.5), if n == 0, or if alpha is NaN.
// An alpha outside [0, 1] is clamped; validate configurations with RiskOptions::IsValid.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>

#include "beliefdrive/math/scalar.h"

namespace beliefdrive::belief {

enum class RiskMeasure { kMean, kMax, kMin, kMedian, kVaR, kCVaR, kCVaRExact };

/// "mean", "max", "min", "median", "var", "cvar", "cvar_exact".
std::string_view RiskMeasureName(RiskMeasure measure);
/// Inverse of RiskMeasureName (exact, lower case). @throws std::invalid_argument naming the bad value.
RiskMeasure ParseRiskMeasure(std::string_view name);

struct RiskOptions {
  RiskMeasure measure = RiskMeasure::kCVaR;
  double alpha = 1.0;  ///< quantile level in [0, 1] for kVaR, kCVaR, kCVaRExact (the paper uses 1)

  /// False (with a reason in *error when error != nullptr) unless alpha is finite and in [0, 1].
  bool IsValid(std::string* error) const;
};

/// Largest n for which the float/double EvaluateRisk overloads sort on the stack (2N + 1 for N <= 16).
inline constexpr std::size_t kRiskStackCapacity = 33;

/// The risk of `costs` (float or double) under `options`; see the file comment. Allocates only for
/// n > kRiskStackCapacity.
double EvaluateRisk(std::span<const double> costs, const RiskOptions& options) noexcept;
float EvaluateRisk(std::span<const float> costs, const RiskOptions& options) noexcept;

namespace risk_detail {

/// Sorts `v` ascending, per lane for SIMD batches (odd-even transposition network of min/max, n rounds).
/// Scalars must be finite (std::sort needs a strict weak order).
template <class T>
void SortAscending(std::span<T> v) {
  if constexpr (std::is_floating_point_v<T>) {
    std::sort(v.begin(), v.end());
  } else {
    const std::size_t n = v.size();
    for (std::size_t round = 0; round < n; ++round) {
      for (std::size_t i = round % 2; i + 1 < n; i += 2) {
        const T lo = math::min(v[i], v[i + 1]);
        v[i + 1] = math::max(v[i], v[i + 1]);
        v[i] = lo;
      }
    }
  }
}

/// VaR of sorted costs: the numpy 'linear' quantile at level alpha in [0, 1].
template <class T>
T QuantileSorted(std::span<const T> l, double alpha) {
  const std::size_t n = l.size();
  const double h = static_cast<double>(n - 1) * alpha;
  const std::size_t lo = std::min(static_cast<std::size_t>(std::floor(h)), n - 1);
  if (lo + 1 >= n) return l[n - 1];
  const T frac = math::constant(l[0], h - static_cast<double>(lo));
  return l[lo] + frac * (l[lo + 1] - l[lo]);
}

/// v + sum_i (l_i - v)^+ / (n (1 - alpha)), alpha < 1 (the objective of both CVaR forms).
template <class T>
T TailObjective(std::span<const T> l, const T& v, double alpha) {
  const T zero = math::constant(v, 0.0);
  T excess = zero;
  for (const T& li : l) excess = excess + math::max(li - v, zero);
  return v + excess / math::constant(v, static_cast<double>(l.size()) * (1.0 - alpha));
}

}  // namespace risk_detail

/// The risk of `costs` under `options`, for T = float, double or an xsimd batch (per lane).
///
/// @param costs   the n sigma-point costs of one time step (for batches: lane s holds sample s).
/// @param options measure and alpha (alpha clamped to [0, 1]).
/// @param scratch at least n elements of workspace (its contents are overwritten); no allocation.
/// @returns the risk; +infinity (per lane) where a cost is NaN or infinite, and for n == 0,
///          scratch.size() < n, or a NaN alpha.
template <class T>
T EvaluateRisk(std::span<const T> costs, const RiskOptions& options, std::span<T> scratch) noexcept {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  const std::size_t n = costs.size();
  if (n == 0 || scratch.size() < n || std::isnan(options.alpha)) return math::constant(T{}, kInf);
  const double alpha = std::clamp(options.alpha, 0.0, 1.0);
  const T inf = math::constant(costs[0], kInf);

  auto finite = math::less(math::abs(costs[0]), inf);  // false for NaN and +-inf
  for (std::size_t i = 1; i < n; ++i) finite = math::logical_and<T>(finite, math::less(math::abs(costs[i]), inf));
  if constexpr (std::is_floating_point_v<T>) {
    if (!finite) return inf;  // also keeps NaN away from std::sort
  }

  T r = costs[0];
  switch (options.measure) {
    case RiskMeasure::kMean: {
      for (std::size_t i = 1; i < n; ++i) r = r + costs[i];
      r = r / math::constant(r, static_cast<double>(n));
      break;
    }
    case RiskMeasure::kMax:
      for (std::size_t i = 1; i < n; ++i) r = math::max(r, costs[i]);
      break;
    case RiskMeasure::kMin:
      for (std::size_t i = 1; i < n; ++i) r = math::min(r, costs[i]);
      break;
    case RiskMeasure::kMedian:
    case RiskMeasure::kVaR:
    case RiskMeasure::kCVaR:
    case RiskMeasure::kCVaRExact: {
      if (alpha >= 1.0 && options.measure != RiskMeasure::kMedian) {
        // VaR and CVaR at alpha = 1 are the maximum (DESIGN.md 4): the last element of the sorted
        // costs, without the sort (the controller's default; 8 max instead of 72 min/max per step).
        for (std::size_t i = 1; i < n; ++i) r = math::max(r, costs[i]);
        break;
      }
      const std::span<T> l = scratch.first(n);
      std::copy(costs.begin(), costs.end(), l.begin());
      risk_detail::SortAscending(l);
      const std::span<const T> sorted(l.data(), n);
      if (options.measure == RiskMeasure::kMedian) {
        r = n % 2 == 1 ? sorted[n / 2] : (sorted[n / 2 - 1] + sorted[n / 2]) * math::constant(r, 0.5);
      } else if (options.measure == RiskMeasure::kVaR) {
        r = risk_detail::QuantileSorted(sorted, alpha);
      } else if (options.measure == RiskMeasure::kCVaR) {
        r = risk_detail::TailObjective(sorted, risk_detail::QuantileSorted(sorted, alpha), alpha);
      } else {
        // Exact: the minimiser of the Rockafellar-Uryasev objective is the lower alpha-quantile of the
        // empirical CDF, l_(k-1) with k = ceil(n alpha) clamped to [1, n] (k = 0 at alpha = 0 -> l_(0)).
        const double k = std::ceil(static_cast<double>(n) * alpha);
        const std::size_t idx = static_cast<std::size_t>(std::clamp(k, 1.0, static_cast<double>(n))) - 1;
        r = risk_detail::TailObjective(sorted, sorted[idx], alpha);
      }
      break;
    }
  }
  return math::select(finite, r, inf);
}

}  // namespace beliefdrive::belief
