// Open-loop rollouts of the parametric model with covariance propagation, used by
// `beliefdrive vehicle rollout` and the demo.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "beliefdrive/io/csv.h"
#include "beliefdrive/vehicle/jacobians.h"

namespace beliefdrive::vehicle {

/// A control log: strictly increasing times [s] and controls in their native ranges.
struct ControlSequence {
  std::string source;  ///< file name, for messages
  std::vector<double> t, throttle, brake, steering;
};

/// Reads a CSV with header `t,throttle,brake,steering` (other columns ignored).
/// @throws io::InputError naming the file and the row/column for: a missing column, a non-number or
///         non-finite value, non-increasing t, throttle or brake outside [0, 1], steering outside
///         [-1, 1] (the usual sign of wrong units, e.g. degrees), or fewer than 2 rows.
ControlSequence LoadControlsCsv(const std::string& path);
/// Same checks on a table already parsed; rows are named by their file line ("row N").
ControlSequence ControlsFromTable(const io::CsvTable& table);

struct RolloutOptions {
  ModelOptions model;
  State<double> initial_state{};                   ///< p, yaw, v, ... at t = t_0 (rpm set to idle if 0)
  std::array<double, kBeliefSize> initial_variance = {1e-5, 1e-5, 1e-5, 1e-5};  ///< diag P_0 (paper's fixed P_0)
  /// Constant process noise Q = diag(...) [state units^2 / s], for P+ = A P A^T + Q dt.
  std::array<double, kBeliefSize> process_noise = {0.01, 0.01, 0.001, 0.05};
  FeedbackGains gains;  ///< closed-loop covariance gains (zero: open loop)
  /// Checks dt > 0 and finite, non-negative variances. Returns false with a message naming the field.
  bool IsValid(std::string* error) const;
};

/// One row per model step, t_k = t_0 + k dt for t_k <= t_last (zero-order hold of the controls).
struct Rollout {
  std::vector<double> t;
  std::vector<State<double>> state;
  std::vector<Forces<double>> forces;
  std::vector<Mat<double, kBeliefSize>> covariance;
  std::vector<double> rollover;
  /// Smallest eigenvalue of any covariance over the rollout (>= 0 up to rounding when PSD).
  double min_covariance_eigenvalue = 0.0;
};

/// Rolls the parametric model (no networks) on flat ground.
Rollout RolloutParametric(const Params<double>& params, const ControlSequence& controls, const RolloutOptions& options);

/// Column names of WriteRolloutCsv: t, the 16 states by kStateNames, F_x..F_r, rollover, and the
/// upper triangle of the x~ covariance as cov_<a>_<b> (a, b in p_x, p_y, yaw, v_x).
std::vector<std::string> RolloutColumns();
/// Writes the rollout atomically (temp file + rename).
void WriteRolloutCsv(const std::string& path, const Rollout& rollout);

}  // namespace beliefdrive::vehicle

namespace beliefdrive::vehicle {

/// The demo's built-in manoeuvre at 50 Hz over `seconds`: launch at full throttle, cruise, a left
/// and a right turn, then a full stop.
ControlSequence DemoManeuver(double seconds = 12.0);

/// A one-paragraph summary of a rollout: final pose and speed, peak speed and yaw rate, minimum
/// rollover metric, final position standard deviations and the covariance's smallest eigenvalue.
std::string SummarizeRollout(const Rollout& rollout);

}  // namespace beliefdrive::vehicle
