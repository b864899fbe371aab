#include "beliefdrive/control/mppi.h"

#include <cmath>

namespace beliefdrive::control {

bool MppiOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error != nullptr) *error = m;
    return false;
  };
  if (samples < 1) return fail("mppi.samples: must be >= 1, got " + std::to_string(samples));
  if (horizon < 2) return fail("mppi.horizon: must be >= 2, got " + std::to_string(horizon));
  if (iterations < 1) return fail("mppi.iterations: must be >= 1, got " + std::to_string(iterations));
  if (!std::isfinite(lambda) || lambda <= 0.0) return fail("mppi.lambda: must be finite and > 0, got " + std::to_string(lambda));
  if (threads < 1) return fail("mppi.threads: must be >= 1, got " + std::to_string(threads));
  if (!sampling.IsValid(error)) return false;
  if (!smoothing.IsValid(error)) return false;
  const std::size_t U = sampling.std_dev.size();
  if (initial_control.size() != U)
    return fail("mppi.initial_control: needs " + std::to_string(U) + " entries, got " + std::to_string(initial_control.size()));
  for (std::size_t k = 0; k < U; ++k)
    if (!std::isfinite(initial_control[k])) return fail("mppi.initial_control[" + std::to_string(k) + "]: must be finite");
  if (safe_stop_action.size() != U)
    return fail("mppi.safe_stop_action: needs " + std::to_string(U) + " entries, got " + std::to_string(safe_stop_action.size()));
  for (std::size_t k = 0; k < U; ++k)
    if (std::isinf(safe_stop_action[k])) return fail("mppi.safe_stop_action[" + std::to_string(k) + "]: must be finite or NaN (hold)");
  return true;
}

namespace mppi_detail {

WeightSummary ComputeWeights(std::span<const float> costs, double lambda, std::span<double> weights) {
  WeightSummary s{0.0, 0.0, 0.0, 0.0, 0};
  double min_cost = std::numeric_limits<double>::infinity(), sum = 0.0;
  for (float c : costs)
    if (std::isfinite(c)) {
      min_cost = std::min(min_cost, static_cast<double>(c));
      sum += c;
      ++s.valid;
    }
  if (s.valid == 0) {
    std::fill(weights.begin(), weights.end(), 0.0);
    s.min_cost = s.mean_cost = s.free_energy = std::numeric_limits<double>::infinity();
    return s;
  }
  double eta = 0.0;
  for (std::size_t n = 0; n < costs.size(); ++n) {
    const double c = costs[n];
    weights[n] = std::isfinite(c) ? std::exp(-(c - min_cost) / lambda) : 0.0;
    eta += weights[n];
  }
  double sum_sq = 0.0;
  for (double& w : weights) {
    w /= eta;
    sum_sq += w * w;
  }
  s.min_cost = min_cost;
  s.mean_cost = sum / s.valid;
  // Over all N samples (an invalid sample contributes exp(-inf) = 0 to the mean).
  s.free_energy = min_cost - lambda * std::log(eta / static_cast<double>(costs.size()));
  s.effective_sample_size = 1.0 / sum_sq;
  return s;
}

}  // namespace mppi_detail
}  // namespace beliefdrive::control
