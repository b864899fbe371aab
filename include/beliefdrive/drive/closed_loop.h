// The closed loop (docs/drive.md): the MuJoCo plant at its physics rate, the 50 Hz state estimate,
// perception at its rate with latency, the risk-aware controller at its rate with its computation
// time accounted for, GPS waypoints with an acceptance radius, and the plant's speed limiter.
//
// Timing: a control computed from the estimate at t acts from t + its compute time (rounded up to
// the 50 Hz control steps); until then the previous command stays applied. The compute time is
// either measured (the real wall time of the controller call) or a fixed model (deterministic:
// the same scenario and seed give the same run bit for bit).
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <limits>
#include <optional>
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

/// A named disc of the course whose speeds the summary reports separately (the narrow gap).
struct Zone {
  std::string name;
  Eigen::Vector2d center{0.0, 0.0};
  double radius_m = 5.0;
};

/// A course generated from the scenario seed (configs/scenarios/procedural.yaml): the world type
/// and seed and the waypoints are drawn, the route is kept clear of random objects
/// (keep_route_clear_m), so every seed gives a drivable course never seen before.
struct ProceduralCourse {
  std::vector<sim::WorldType> types{sim::WorldType::kDesert, sim::WorldType::kRanch, sim::WorldType::kSage};
  int waypoints = 4;
  double leg_min_m = 40.0, leg_max_m = 80.0;  ///< waypoint spacing [m]
  double max_turn_rad = 1.6;                  ///< heading change between legs [rad]
  /// Steepest base-terrain slope a leg may cross [rad] (sim::BaseElevation::SlopeAt over 3 m, the
  /// wheelbase, sampled every metre along the straight leg); a steeper leg is redrawn. 0: no check.
  double max_slope_rad = 0.0;
  /// Narrow passages on the route, the paper's narrow gap drawn anew on each leg that gets one
  /// (docs/closed-loop.md, "Gated courses"): across the leg, a line of trunks on one side and a
  /// vehicle-sized ditch (3 m wide, 1.5 m deep) on the other leave a gap of gap_m between the
  /// trunks' edge and the ditch's bank; a hill on the trunks' side puts the gap on a side slope
  /// with the ditch downhill. The world's random objects still keep clear of the route.
  struct Gates {
    double leg_fraction = 0.0;                  ///< chance that a leg gets a gate, [0, 1]; 0: none
    double gap_min_m = 3.4, gap_max_m = 4.6;    ///< trunk edge to ditch bank [m]
    double barrier_m = 20.0;                    ///< how far the trunks and the ditch each run to the side [m]
    double hill_min_m = 0.0, hill_max_m = 2.5;  ///< the side slope's hill height [m] (2.5: 0.31 rad at its steepest)
  } gates;
};

/// A scenario (configs/scenarios/*.yaml): the world, the start, the waypoints and the loop's
/// settings.
struct Scenario {
  std::string name = "scenario";
  sim::WorldOptions world;       ///< generated world (world_dir empty), with its designed features
  double keep_route_clear_m = 0.0;  ///< > 0: a corridor of this half width along start and waypoints (world.features)
  std::string world_dir;         ///< or a saved world (sim::LoadWorld)
  Eigen::Vector3d start{0.0, 0.0, 0.0};  ///< x [m], y [m], yaw [rad]
  std::vector<Eigen::Vector2d> waypoints;
  double acceptance_m = 1.0;     ///< a waypoint is reached within this distance [m]
  /// > 0: an intermediate waypoint that the vehicle misses but comes within this distance of
  /// counts as passed once the vehicle is 1 m farther from it than at its closest approach (a
  /// GPS follower's "passed" rule), and the route goes on; 0: only reached waypoints count [m].
  /// The last waypoint must always be reached.
  double pass_radius_m = 0.0;
  /// > 0 (with pass_radius_m): an intermediate waypoint within pass_radius_m whose closest approach
  /// has not improved by 0.5 m for this long is skipped and the route goes on: a waypoint that
  /// obstacles make unreachable (the controller stops as close as it can get, so the passed rule,
  /// which needs the vehicle to move on, never fires). 0: never skipped [s of simulated time].
  double stall_skip_s = 0.0;
  double waypoint_noise_m = 0.0; ///< std dev of the GPS error added to each waypoint [m] (degraded GPS)
  double time_limit_s = 60.0;
  double control_hz = 10.0;      ///< controller calls per second
  ComputeTimeModel compute_time = ComputeTimeModel::kFixed;
  double fixed_compute_s = 0.05; ///< the fixed model's compute time [s]
  PerceptionOptions perception;
  sim::SensorOptions sensors;
  uint64_t seed = 1;             ///< sensors, perception error, sampling, GPS error (and a procedural course)
  std::vector<Zone> zones;
  std::optional<ProceduralCourse> procedural;
  std::vector<double> prediction_times_s{2.0, 6.0, 12.0};  ///< controller calls whose prediction the report keeps [s]
  /// A close call: the vehicle's outline passing within this distance of a tree trunk (the
  /// world's truth, not the perceived map; a collision's approach counts too) [m], in (0, 5].
  double close_call_m = 0.5;
  /// A safety-limit violation: the true v_x above the cost's roll and pitch speed limit
  /// (control::SafetySpeedLimit at the true roll and pitch) by more than this [m/s], in (0, 5].
  double limit_margin_mps = 0.5;

  /// False with a reason naming the field ("waypoints: at least one", ...).
  bool IsValid(std::string* error) const;
};

/// The scenario as driven: a procedural course drawn from its seed (world type, world seed and
/// waypoints), and the route corridor added to the world's features. Deterministic in the seed.
Scenario ResolveScenario(const Scenario& scenario);

/// @throws io::InputError naming the file and field for unknown fields, wrong types and invalid
///         values.
Scenario LoadScenario(const std::string& path);
Scenario ParseScenario(std::string_view text, const std::string& source);
/// From a parsed document (io::LoadYamlFile / io::ParseYaml); `source` names it in errors.
Scenario ParseScenario(const io::YamlNode& root, const std::string& source);

struct ZoneSummary {
  std::string name;
  double mean_speed_mps = 0.0;  ///< mean v_x inside the zone (0 if never entered)
  double time_s = 0.0;          ///< time spent inside [s]
};

/// One incident of a run, where and when it happened (DriveSummary::incidents).
struct Incident {
  std::string kind;                    ///< collision | rollover | safe_stop | stall | close_call
  double t_s = 0.0;                    ///< simulated time [s]: a close call's closest point, a stall's detection
  Eigen::Vector2d position{0.0, 0.0};  ///< the true position then [m]
  /// A close call's least clearance between the outline and the trunk [m]; NaN (null) otherwise.
  double clearance_m = std::numeric_limits<double>::quiet_NaN();
};

struct DriveSummary {
  std::string scenario;
  std::string controller;  ///< the controller file's name (or "default")
  bool goal_reached = false;
  int waypoints_reached = 0;
  int waypoints_passed = 0;      ///< missed by more than acceptance_m but passed (pass_radius_m)
  int waypoints_skipped = 0;     ///< unreachable: stood near for stall_skip_s (pass_radius_m)
  int collisions = 0, rollovers = 0, safe_stops = 0;
  /// Stalls: less than recovery.min_progress_m of the estimate's displacement in recovery.window_s
  /// (control::StallRecovery); each starts a recovery when the controller's recovery is enabled.
  int stalls = 0;
  double recovery_s = 0.0;  ///< time with a recovery active [s] (its cost on the mean, reverse allowed)
  /// Episodes of the outline passing within Scenario::close_call_m of a trunk (EpisodeCounter).
  int close_calls = 0;
  /// Episodes of the true v_x above the safety speed limit by Scenario::limit_margin_mps
  /// (EpisodeCounter), the time above the limit at all [s] and the largest excess [m/s] (0: never).
  int limit_violations = 0;
  double limit_excess_s = 0.0, max_limit_excess_mps = 0.0;
  /// Least distance between the vehicle's outline and any trunk over the run [m] (0: touched);
  /// NaN (JSON null) in a world without trees.
  double min_tree_clearance_m = 0.0;
  double distance_m = 0.0, duration_s = 0.0;
  double mean_speed_mps = 0.0, median_speed_mps = 0.0, max_speed_mps = 0.0;
  double limiter_fraction = 0.0;  ///< time within the limiter band below the speed limit
  double max_abs_vy_mps = 0.0, max_roll_rad = 0.0, max_pitch_rad = 0.0;
  double mean_iteration_ms = 0.0;  ///< measured controller time per call
  double open_mean_speed_mps = 0.0;  ///< mean v_x outside every zone
  std::vector<ZoneSummary> zones;
  /// Every collision, rollover, safe stop (one per controller call that gave one), stall and
  /// close call, in the order they began (a close call where its approach began, with the time
  /// of its closest point): what the counts above count, with where and when.
  std::vector<Incident> incidents;
  std::string termination;         ///< goal | time_limit | crash | rollover | simulation_failure
  std::string detail;
  uint64_t seed = 0;
  std::string ToJson() const;
};

/// The controller's prediction at one call: the nominal trajectory's mean and the covariance of
/// x~ = (p_x, p_y, yaw, v_x) at every step, and the unscented sigma points' positions.
struct Prediction {
  double t_s = 0.0;
  double dt = 0.02;
  std::vector<Eigen::Vector4d> mean;             ///< per step: p_x, p_y, yaw, v_x
  std::vector<Eigen::Matrix4d> covariance;       ///< per step
  std::vector<std::array<Eigen::Vector2d, 9>> sigma_points;  ///< per step
  /// The plan's cost term by term, and that of stopping instead (the safe-stop action held over
  /// the horizon) from the same state: where `stop` is the cheaper, the vehicle stands
  /// (plan_costs.csv; docs/closed-loop.md, "Reading a stall").
  control::RzrPlanTerms plan, stop;
};

struct DriveResult {
  DriveSummary summary;
  std::vector<std::vector<double>> log;  ///< rows in sim::DatasetChannels() order, 50 Hz
  Scenario scenario;                     ///< as driven (ResolveScenario)
  std::string world_preview_png;         ///< sim::EncodePreviewPng of the world
  double world_half_size_m = 0.0;        ///< the world covers [-h, h]^2
  std::vector<Prediction> predictions;
  control::RzrCostOptions cost;          ///< the cost's limits, for the figures
  double speed_limit_mps = 0.0;          ///< the plant's speed limiter
};

/// The vehicle's outline in the ground plane, in the body frame from the CG (x forward, y left):
/// the wheels' footprint, which contains the chassis box (1.5 m x 0.75 m half sizes) [m].
struct VehicleOutline {
  double front_m = 0.0, rear_m = 0.0, half_width_m = 0.0;
  /// Front axle + wheel radius, rear axle + wheel radius, half track + half the tyre width.
  static VehicleOutline Of(const sim::PlantParams& p);
};

/// Distance from the outline at pose (x [m], y [m], yaw [rad]) to the trunk's surface [m]; 0 where
/// they overlap.
double TreeClearance(const VehicleOutline& outline, const Eigen::Vector3d& pose, const sim::Tree& tree);

/// Counts the episodes of a series that fall below `enter_below`; an episode ends once the value
/// exceeds `leave_above` (>= enter_below), so a value hovering about the threshold counts once.
/// Close calls: the clearance to trunks, entering below close_call_m and leaving 0.5 m above it.
/// Safety-limit violations: the speed margin (limit - v_x), entering below -limit_margin_mps and
/// leaving above 0 (back under the limit).
class EpisodeCounter {
 public:
  EpisodeCounter(double enter_below, double leave_above) : enter_below_(enter_below), leave_above_(leave_above) {}
  void Add(double value);
  int count() const { return count_; }
  bool inside() const { return inside_; }  ///< in an episode (entered, not yet left)

 private:
  double enter_below_, leave_above_;
  bool inside_ = false;
  int count_ = 0;
};

/// Which waypoint the route is at, from the position estimate: reached within acceptance_m, or
/// (pass_radius_m > 0, not the last) passed, or (stall_skip_s > 0 too) skipped as unreachable.
class WaypointTracker {
 public:
  enum class Event { kNone, kReached, kPassed, kSkipped };
  WaypointTracker(std::vector<Eigen::Vector2d> waypoints, double acceptance_m, double pass_radius_m,
                  double stall_skip_s = 0.0);
  /// Advances past every waypoint the estimate at time t [s] reaches, passes or skips; returns
  /// the last event.
  Event Update(const Eigen::Vector2d& estimate, double t = 0.0);
  std::size_t next() const { return next_; }  ///< index of the waypoint ahead; size() when done
  bool done() const { return next_ == waypoints_.size(); }
  int reached() const { return reached_; }
  int passed() const { return passed_; }
  int skipped() const { return skipped_; }

 private:
  std::vector<Eigen::Vector2d> waypoints_;
  double acceptance_m_, pass_radius_m_, stall_skip_s_;
  std::size_t next_ = 0;
  double closest_m_;        ///< closest approach to waypoint next_ so far [m]
  double progress_m_;       ///< closest approach when it last improved by the progress step [m]
  double progress_t_ = 0.0; ///< when it did [s]
  int reached_ = 0, passed_ = 0, skipped_ = 0;
};

/// Progress: simulated time and the distance to go along the route (to the next waypoint, then
/// the remaining legs) [m], called once per simulated second.
using DriveProgress = std::function<void(double t, double distance_to_go_m)>;

/// Drives the scenario with the belief RZR controller of `config` (its dynamics must be belief).
/// @throws std::invalid_argument for an invalid scenario or a bicycle controller.
DriveResult RunDrive(const Scenario& scenario, const runtime::BeliefModel& model, const control::ControllerConfig& config,
                     const DriveProgress& progress = {});

/// Writes RUN/summary.json (DriveSummary::ToJson), RUN/log.csv (the dataset format,
/// sim::DatasetChannels(), so a run can be trained on), RUN/report.json (world extent, route,
/// zones, limits), RUN/predictions.csv and RUN/world_preview.png: what tools/plots/drive_report.py
/// draws (docs/drive.md, "Run report"). Creates RUN; files are written atomically.
void WriteRunReport(const DriveResult& result, const std::string& dir);

/// Runs tools/plots/drive_report.py on RUN (Debian's /usr/bin/python3 with matplotlib). The
/// script is looked up in $BELIEFDRIVE_PLOTS_DIR, then the source tree this binary was built
/// from. Returns false with *error (the reason; nothing thrown) when python, matplotlib or the
/// script is missing or the script fails: the figures are optional, the run report is not.
bool DrawRunFigures(const std::string& dir, std::string* error);

/// The tools/plots directory (see DrawRunFigures), or empty if not found.
std::string PlotsDirectory();

/// Runs `script args...` with /usr/bin/python3; false with *error (its exit status and stderr's
/// last line) on failure.
bool RunPlotScript(const std::string& script, const std::vector<std::string>& args, std::string* error);

/// `beliefdrive compare`: reads RUN/summary.json of each run and writes DIR/compare.md and
/// DIR/compare.csv (one row per run: the summary's headline numbers) and, when python and
/// matplotlib are present, DIR/speed_profiles.png (tools/plots/compare_runs.py).
/// @throws io::InputError naming the run and field for a missing or malformed summary.
struct CompareResult {
  std::string markdown;
  bool figure = false;
  std::string figure_error;
};
CompareResult CompareRuns(const std::vector<std::string>& runs, const std::vector<std::string>& labels, const std::string& dir);

}  // namespace beliefdrive::drive
