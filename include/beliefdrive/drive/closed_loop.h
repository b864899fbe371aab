// The closed loop (docs/drive.md): the MuJoCo plant at its physics rate, the 50 Hz state estimate,
// perception at its rate with latency, the risk-aware controller at its rate with its computation
// time accounted for, GPS waypoints with an acceptance radius, and the plant's speed limiter.
//
// Timing: a control computed from the estimate at t acts from t + its compute time (rounded up to
// the 50 Hz control steps); until then the previous command stays applied. The compute time is
// either measured (the real wall time of the controller call) or a fixed model (deterministic:
// the same scenario and seed give the same run bit for bit).
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "beliefdrive/control/config.h"
#include "beliefdrive/drive/perception.h"
#include "beliefdrive/io/yaml.h"
#include "beliefdrive/runtime/belief_model.h"
#include "beliefdrive/sim/plant.h"
#include "beliefdrive/sim/sensors.h"
#include "beliefdrive/sim/world.h"

namespace beliefdrive::drive {

enum class ComputeTimeModel { kFixed, kMeasured };

/// A scenario (configs/scenarios/*.yaml): the world, the start, the waypoints and the loop's
/// settings.
struct Scenario {
  std::string name = "scenario";
  sim::WorldOptions world;       ///< generated world (world_dir empty)
  std::string world_dir;         ///< or a saved world (sim::LoadWorld)
  Eigen::Vector3d start{0.0, 0.0, 0.0};  ///< x [m], y [m], yaw [rad]
  std::vector<Eigen::Vector2d> waypoints;
  double acceptance_m = 1.0;     ///< a waypoint is reached within this distance [m]
  double waypoint_noise_m = 0.0; ///< std dev of the GPS error added to each waypoint [m] (degraded GPS)
  double time_limit_s = 60.0;
  double control_hz = 10.0;      ///< controller calls per second
  ComputeTimeModel compute_time = ComputeTimeModel::kFixed;
  double fixed_compute_s = 0.05; ///< the fixed model's compute time [s]
  PerceptionOptions perception;
  sim::SensorOptions sensors;
  uint64_t seed = 1;             ///< sensors, perception error, sampling, GPS error

  /// False with a reason naming the field ("waypoints: at least one", ...).
  bool IsValid(std::string* error) const;
};

/// @throws io::InputError naming the file and field for unknown fields, wrong types and invalid
///         values.
Scenario LoadScenario(const std::string& path);
Scenario ParseScenario(std::string_view text, const std::string& source);
/// From a parsed document (io::LoadYamlFile / io::ParseYaml); `source` names it in errors.
Scenario ParseScenario(const io::YamlNode& root, const std::string& source);

struct DriveSummary {
  std::string scenario;
  bool goal_reached = false;
  int waypoints_reached = 0;
  int collisions = 0, rollovers = 0, safe_stops = 0;
  double distance_m = 0.0, duration_s = 0.0;
  double mean_speed_mps = 0.0, median_speed_mps = 0.0, max_speed_mps = 0.0;
  double limiter_fraction = 0.0;  ///< time within the limiter band below the speed limit
  double max_abs_vy_mps = 0.0, max_roll_rad = 0.0, max_pitch_rad = 0.0;
  double mean_iteration_ms = 0.0;  ///< measured controller time per call
  std::string termination;         ///< goal | time_limit | crash | rollover | simulation_failure
  std::string detail;
  uint64_t seed = 0;
  std::string ToJson() const;
};

struct DriveResult {
  DriveSummary summary;
  std::vector<std::vector<double>> log;  ///< rows in sim::DatasetChannels() order, 50 Hz
};

/// Progress: simulated time and distance to the goal [m], called once per simulated second.
using DriveProgress = std::function<void(double t, double distance_to_go_m)>;

/// Drives the scenario with the belief RZR controller of `config` (its dynamics must be belief).
/// @throws std::invalid_argument for an invalid scenario or a bicycle controller.
DriveResult RunDrive(const Scenario& scenario, const runtime::BeliefModel& model, const control::ControllerConfig& config,
                     const DriveProgress& progress = {});

/// Writes RUN/summary.json (DriveSummary::ToJson) and RUN/log.csv (the dataset format,
/// sim::DatasetChannels(), so a run can be trained on). Creates RUN; files are written atomically.
void WriteRunReport(const DriveResult& result, const std::string& dir);

}  // namespace beliefdrive::drive
