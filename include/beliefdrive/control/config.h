// The controller configuration file (YAML; defaults in configs/controllers/, docs/control.md lists
// every field). One file describes one controller: the MPPI settings, the sampling distribution,
// smoothing, closed-loop gains, and the cost of the dynamics it drives (the paper's cost for the
// belief RZR, the simple map cost for the bicycle). Every field is optional; the defaults are
// those of the option structs. Unknown fields, wrong types and invalid values are rejected with an
// io::InputError naming the file and the field (e.g. "bad.yaml: mppi.lambda: must be finite and > 0").
#pragma once

#include <string>
#include <string_view>

#include "beliefdrive/control/bicycle.h"
#include "beliefdrive/control/mppi.h"
#include "beliefdrive/control/recovery.h"
#include "beliefdrive/control/rzr.h"
#include "beliefdrive/io/yaml.h"
#include "beliefdrive/vehicle/jacobians.h"

namespace beliefdrive::control {

enum class DynamicsKind { kBelief, kBicycle };
std::string_view DynamicsKindName(DynamicsKind kind);  ///< "belief", "bicycle"

struct ClosedLoopGains {
  bool enabled = true;
  double k_speed = 2.0;    ///< on the speed error [1/s]
  double k_lateral = 0.3;  ///< on the lateral error [rad/m of wheel angle]
  double k_yaw = 1.0;      ///< on the heading error [rad/rad]
  vehicle::FeedbackGains Gains() const { return vehicle::FeedbackGains::SpeedAndSteer(k_speed, k_lateral, k_yaw); }
};

struct ControllerConfig {
  DynamicsKind dynamics = DynamicsKind::kBelief;
  MppiOptions mppi;
  ClosedLoopGains closed_loop;
  RzrCostOptions cost;             ///< belief RZR
  StallRecoveryOptions recovery;   ///< what the closed loop does after a stall (recovery.h)
  BicycleParams bicycle;           ///< bicycle dynamics
  MapGoalCostOptions bicycle_cost; ///< bicycle cost

  /// Every option struct's IsValid, with the field named; false with *error otherwise.
  bool IsValid(std::string* error) const;
};

/// @throws io::InputError naming the file and field for unreadable files, malformed YAML, unknown
///         fields, wrong types and invalid values.
ControllerConfig LoadControllerConfig(const std::string& path);
/// @param source names the text in errors.
ControllerConfig ParseControllerConfig(std::string_view text, const std::string& source);
/// From a parsed document (io::LoadYamlFile / io::ParseYaml); `source` names it in errors.
ControllerConfig ParseControllerConfig(const io::YamlNode& root, const std::string& source);

}  // namespace beliefdrive::control
