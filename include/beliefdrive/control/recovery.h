// Stall recovery: what the controller does when it has stood still too long.
//
// MPPI with a 5 s horizon and a cost-to-go lattice can sit in a local minimum: every plan that
// gets the vehicle away has to pay first. The case that needs it is a hill start facing up a slope
// the lattice will not climb (docs/closed-loop.md, known failure 10). The way out is to roll back
// in forward gear and turn, the manoeuvre the paper names ("roll backwards, while in forward gear,
// down a hill when the robot cannot proceed forward"). But the cost counts a backward speed
// negative_speed_factor (5) times, so rolling back at 0.6 m/s already costs as much as 3 m/s over
// a limit, and standing wins every plan.
//
// The other trap is a stand-off at the sigma points: on a slope among scattered risky brush
// (procedural seed 13740 after 60 m), every way on puts some sigma point into the brush, and
// standing costs nothing, so the vehicle stands. The same course costed on the mean only reaches
// its goal without a stall.
//
// StallRecovery watches the position estimate: less than min_progress_m [m] of displacement over
// window_s [s] is a stall. A stall starts a recovery of duration_s [s], during which the cost lets
// backward speeds up to reverse_allowance_mps [m/s] go free (RzrCost::set_reverse_allowance) and,
// with mean_only, costs the distributional terms on the mean (RzrCost::set_unscented). Lethal
// space, the map's risk, rollover and the safety limits all stay, on the mean. Then the detector
// re-arms from where the vehicle is. With `enabled` false the detector still counts stalls (the
// run summary's `stalls`) and the cost never changes.
#pragma once

#include <string>

#include <Eigen/Core>

#include "beliefdrive/control/rzr.h"

namespace beliefdrive::control {

struct StallRecoveryOptions {
  bool enabled = true;
  double window_s = 8.0;               ///< [s] without progress before a stall is declared
  double min_progress_m = 1.0;         ///< [m] of displacement that counts as progress
  double duration_s = 10.0;            ///< [s] of recovery per stall
  double reverse_allowance_mps = 2.5;  ///< [m/s] of backward speed free of the speed term meanwhile
  bool mean_only = true;               ///< cost the distributional terms on the mean meanwhile
  /// False with the field named (e.g. "recovery.window_s: must be finite and > 0") otherwise.
  bool IsValid(std::string* error) const;
};

class StallRecovery {
 public:
  /// @throws std::invalid_argument (IsValid's message) for invalid options.
  explicit StallRecovery(StallRecoveryOptions options);
  /// One observation at time t [s] (non-decreasing) of the position estimate p [m]. Returns
  /// whether a recovery is active after it (never while `enabled` is false).
  bool Update(double t, const Eigen::Vector2d& p);
  bool active() const { return options_.enabled && active_; }
  int stalls() const { return stalls_; }  ///< stalls declared so far
  /// Sets what a recovery changes in `cost` (reverse allowance, unscented): the recovery's values
  /// while active, else those of `configured` (the controller file's cost options).
  void ApplyTo(const RzrCostOptions& configured, RzrCost* cost) const;
  const StallRecoveryOptions& options() const { return options_; }

 private:
  StallRecoveryOptions options_;
  bool started_ = false, active_ = false;
  Eigen::Vector2d anchor_{0.0, 0.0};  ///< where the current no-progress window began
  double anchor_t_ = 0.0;             ///< [s] when it began
  double active_until_ = 0.0;         ///< [s] end of the current recovery
  int stalls_ = 0;
};

}  // namespace beliefdrive::control
