#include "beliefdrive/control/recovery.h"

#include <cmath>
#include <stdexcept>
#include <utility>

namespace beliefdrive::control {

bool StallRecoveryOptions::IsValid(std::string* error) const {
  const std::pair<const char*, double> positive[] = {{"recovery.window_s", window_s},
                                                     {"recovery.min_progress_m", min_progress_m},
                                                     {"recovery.duration_s", duration_s}};
  for (const auto& [name, v] : positive)
    if (!std::isfinite(v) || v <= 0.0) {
      if (error != nullptr) *error = std::string(name) + ": must be finite and > 0";
      return false;
    }
  if (!std::isfinite(reverse_allowance_mps) || reverse_allowance_mps < 0.0) {
    if (error != nullptr) *error = "recovery.reverse_allowance_mps: must be finite and >= 0";
    return false;
  }
  return true;
}

StallRecovery::StallRecovery(StallRecoveryOptions options) : options_(std::move(options)) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
}

bool StallRecovery::Update(double t, const Eigen::Vector2d& p) {
  if (!started_) {
    started_ = true;
    anchor_ = p;
    anchor_t_ = t;
  }
  if (active_) {
    if (t < active_until_) return active();
    // The recovery is over: the next window starts here and now, whatever it achieved.
    active_ = false;
    anchor_ = p;
    anchor_t_ = t;
  }
  if ((p - anchor_).norm() > options_.min_progress_m) {
    anchor_ = p;
    anchor_t_ = t;
  } else if (t - anchor_t_ >= options_.window_s) {
    ++stalls_;
    active_ = true;
    active_until_ = t + options_.duration_s;
  }
  return active();
}

void StallRecovery::ApplyTo(const RzrCostOptions& configured, RzrCost* cost) const {
  const bool on = active();
  cost->set_reverse_allowance(on ? options_.reverse_allowance_mps : configured.reverse_allowance_mps);
  cost->set_unscented(configured.unscented && !(on && options_.mean_only));
}

}  // namespace beliefdrive::control
