#include "beliefdrive/drive/closed_loop.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <filesystem>
#include <limits>
#include <memory>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/belief/sigma_points.h"
#include "beliefdrive/control/mppi.h"
#include "beliefdrive/control/rzr.h"
#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/csv.h"
#include "beliefdrive/io/json.h"
#include "beliefdrive/math/rng.h"
#include "beliefdrive/sim/dataset.h"

namespace beliefdrive::drive {
namespace {

// Sub-streams of the scenario seed.
enum : uint64_t { kSensorStream = 1, kPerceptionStream = 2, kGpsStream = 3, kSamplingStream = 4 };
constexpr int kHistoryChannels = 22;  // learn's history frame: 16 states, 3 controls, 3 normal

// The nominal trajectory's belief over x~ = (p_x, p_y, yaw, v_x) and its sigma points.
Prediction MakePrediction(const runtime::RolloutResult<float>& r, double t, double dt, const control::RzrCostOptions& cost) {
  Prediction p;
  p.t_s = t;
  p.dt = dt;
  const int x_index[4] = {vehicle::kPx, vehicle::kPy, vehicle::kYaw, vehicle::kVx};
  for (int k = 0; k <= r.horizon; ++k) {
    Eigen::Vector4d mean;
    Eigen::Matrix4d cov;
    belief::Vec<double, 4> m4;
    belief::SquareMat<double, 4> P;
    for (int i = 0; i < 4; ++i) {
      mean[i] = m4[i] = r.Mean(k, x_index[i], 0);
      for (int j = 0; j < 4; ++j) cov(i, j) = P[i][j] = r.Cov(k, i, j, 0);
    }
    const auto pts = belief::ComputeSigmaPoints<double, 4>(m4, P, cost.sigma_points);
    std::array<Eigen::Vector2d, 9> xy;
    for (int i = 0; i < 9; ++i) xy[static_cast<std::size_t>(i)] = Eigen::Vector2d(pts.points[i][0], pts.points[i][1]);
    p.mean.push_back(mean);
    p.covariance.push_back(cov);
    p.sigma_points.push_back(xy);
  }
  return p;
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 == 1 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

}  // namespace

WaypointTracker::WaypointTracker(std::vector<Eigen::Vector2d> waypoints, double acceptance_m, double pass_radius_m,
                                 double stall_skip_s)
    : waypoints_(std::move(waypoints)), acceptance_m_(acceptance_m), pass_radius_m_(pass_radius_m),
      stall_skip_s_(stall_skip_s), closest_m_(std::numeric_limits<double>::infinity()),
      progress_m_(std::numeric_limits<double>::infinity()) {}

WaypointTracker::Event WaypointTracker::Update(const Eigen::Vector2d& estimate, double t) {
  // Hysteresis of the passed rule [m]: the closest approach must lie this far behind.
  constexpr double kPassHysteresisM = 1.0;
  // Progress towards a waypoint for the skip rule: the closest approach improving by this much [m].
  constexpr double kProgressStepM = 0.5;
  Event event = Event::kNone;
  while (next_ < waypoints_.size()) {
    const double d = (estimate - waypoints_[next_]).norm();
    if (d < acceptance_m_) {
      event = Event::kReached;
      ++reached_;
    } else {
      closest_m_ = std::min(closest_m_, d);
      if (closest_m_ < progress_m_ - kProgressStepM) {
        progress_m_ = closest_m_;
        progress_t_ = t;
      }
      const bool last = next_ + 1 == waypoints_.size();
      if (last || pass_radius_m_ <= 0.0 || !(closest_m_ < pass_radius_m_)) break;
      if (d > closest_m_ + kPassHysteresisM) {
        event = Event::kPassed;
        ++passed_;
      } else if (stall_skip_s_ > 0.0 && t - progress_t_ >= stall_skip_s_) {
        event = Event::kSkipped;
        ++skipped_;
      } else {
        break;
      }
    }
    ++next_;
    closest_m_ = progress_m_ = std::numeric_limits<double>::infinity();
    progress_t_ = t;
  }
  return event;
}

VehicleOutline VehicleOutline::Of(const sim::PlantParams& p) {
  VehicleOutline o;
  o.front_m = p.cg_to_front + p.wheel_radius;
  o.rear_m = (p.wheel_base - p.cg_to_front) + p.wheel_radius;
  o.half_width_m = p.half_track + 0.5 * p.wheel_width;
  return o;
}

double TreeClearance(const VehicleOutline& outline, const Eigen::Vector3d& pose, const sim::Tree& tree) {
  // The trunk's centre in the body frame, then its distance to the rectangle [-rear, front] x
  // [-half_width, half_width] (0 inside), less the trunk's radius.
  const double c = std::cos(pose.z()), s = std::sin(pose.z());
  const double dx = tree.position.x() - pose.x(), dy = tree.position.y() - pose.y();
  const double bx = c * dx + s * dy, by = -s * dx + c * dy;
  const double ox = std::max({bx - outline.front_m, -outline.rear_m - bx, 0.0});
  const double oy = std::max(std::abs(by) - outline.half_width_m, 0.0);
  return std::max(std::hypot(ox, oy) - tree.radius, 0.0);
}

void EpisodeCounter::Add(double value) {
  if (!inside_ && value < enter_below_) {
    inside_ = true;
    ++count_;
  } else if (inside_ && value > leave_above_) {
    inside_ = false;
  }
}

using io::JsonString;

std::string DriveSummary::ToJson() const {
  std::string zone_list, incident_list;
  for (const ZoneSummary& z : zones)
    zone_list += fmt::format("{}\n    {{\"name\": {}, \"mean_speed_mps\": {:.4f}, \"time_s\": {:.3f}}}",
                             zone_list.empty() ? "" : ",", JsonString(z.name), z.mean_speed_mps, z.time_s);
  for (const Incident& e : incidents)
    incident_list +=
        fmt::format("{}\n    {{\"kind\": {}, \"t_s\": {:.2f}, \"x\": {:.3f}, \"y\": {:.3f}, \"clearance_m\": {}}}",
                    incident_list.empty() ? "" : ",", JsonString(e.kind), e.t_s, e.position.x(), e.position.y(),
                    std::isfinite(e.clearance_m) ? fmt::format("{:.3f}", e.clearance_m) : std::string("null"));
  return fmt::format(
      "{{\n  \"scenario\": {},\n  \"controller\": {},\n  \"goal_reached\": {},\n  \"waypoints_reached\": {},\n  "
      "\"waypoints_passed\": {},\n  \"waypoints_skipped\": {},\n  \"collisions\": {},\n"
      "  \"rollovers\": {},\n  \"safe_stops\": {},\n  \"stalls\": {},\n  \"recovery_s\": {:.2f},\n"
      "  \"close_calls\": {},\n  \"min_tree_clearance_m\": {},\n"
      "  \"limit_violations\": {},\n  \"limit_excess_s\": {:.2f},\n  \"max_limit_excess_mps\": {:.3f},\n"
      "  \"distance_m\": {:.3f},\n  \"duration_s\": {:.3f},\n"
      "  \"mean_speed_mps\": {:.4f},\n  \"median_speed_mps\": {:.4f},\n  \"max_speed_mps\": {:.4f},\n"
      "  \"limiter_fraction\": {:.4f},\n  \"max_abs_vy_mps\": {:.4f},\n  \"max_roll_rad\": {:.4f},\n"
      "  \"max_pitch_rad\": {:.4f},\n  \"mean_iteration_ms\": {:.3f},\n  \"open_mean_speed_mps\": {:.4f},\n"
      "  \"zones\": [{}{}],\n  \"incidents\": [{}{}],\n  \"termination\": {},\n  \"detail\": {},\n  \"seed\": {}\n}}\n",
      JsonString(scenario), JsonString(controller), goal_reached, waypoints_reached, waypoints_passed,
      waypoints_skipped, collisions, rollovers, safe_stops, stalls, recovery_s, close_calls,
      std::isfinite(min_tree_clearance_m) ? fmt::format("{:.3f}", min_tree_clearance_m) : std::string("null"),
      limit_violations, limit_excess_s, max_limit_excess_mps, distance_m, duration_s, mean_speed_mps, median_speed_mps,
      max_speed_mps, limiter_fraction, max_abs_vy_mps, max_roll_rad, max_pitch_rad, mean_iteration_ms,
      open_mean_speed_mps, zone_list, zones.empty() ? "" : "\n  ", incident_list, incidents.empty() ? "" : "\n  ",
      JsonString(termination), JsonString(detail), seed);
}

DriveResult RunDrive(const Scenario& scenario, const runtime::BeliefModel& model, const control::ControllerConfig& config_in,
                     const DriveProgress& progress) {
  std::string error;
  if (!scenario.IsValid(&error)) throw std::invalid_argument(error);
  const Scenario sc = ResolveScenario(scenario);
  if (config_in.dynamics != control::DynamicsKind::kBelief)
    throw std::invalid_argument("controller: drive needs the belief dynamics (dynamics: belief)");
  using vehicle::kPx;
  using vehicle::kPy;
  const sim::World world = sc.world_dir.empty() ? sim::GenerateWorld(sc.world) : sim::LoadWorld(sc.world_dir);
  sim::PlantParams plant_params;
  sim::Plant plant(world, plant_params);
  plant.Reset(sc.start.x(), sc.start.y(), sc.start.z());
  sim::SensorOptions sensor_options = sc.sensors;
  sensor_options.brake_full_scale_kpa = plant_params.max_brake_pressure_kpa;
  sim::Sensors sensors(world, sensor_options, math::StreamSeed(sc.seed, kSensorStream));
  Perception perception(world, sc.perception, sensor_options, math::StreamSeed(sc.seed, kPerceptionStream));

  // Waypoints as the GPS gives them (optionally degraded).
  std::vector<Eigen::Vector2d> waypoints = sc.waypoints;
  math::Rng gps(sc.seed, kGpsStream);
  if (sc.waypoint_noise_m > 0.0)
    for (auto& w : waypoints) w += sc.waypoint_noise_m * Eigen::Vector2d(gps.Normal(), gps.Normal());

  control::ControllerConfig config = config_in;
  config.mppi.seed = math::StreamSeed(sc.seed, kSamplingStream);
  config.mppi.sampling.dt = model.config().dt;
  const vehicle::FeedbackGains gains = config.closed_loop.Gains();
  control::BeliefRzrDynamics dynamics(model, {config.mppi.threads, runtime::Isa::kAuto},
                                      config.closed_loop.enabled ? &gains : nullptr);
  control::RzrCost cost(model.params(), model.config().dt, config.cost, config.mppi.threads);
  control::Mppi<control::BeliefRzrDynamics, control::RzrCost> mppi(&dynamics, &cost, config.mppi);
  control::StallRecovery recovery(config.recovery);
  std::unique_ptr<runtime::TerrainView> view;

  const double dt = plant_params.control_dt;
  const int frames = model.history_frames();
  const int control_every = std::max(1, static_cast<int>(std::lround(1.0 / (sc.control_hz * dt))));
  const int map_every = std::max(1, static_cast<int>(std::lround(1.0 / (sc.perception.update_hz * dt))));
  const int latency_steps = static_cast<int>(std::lround(sc.perception.latency_s / dt));
  const int steps = static_cast<int>(std::lround(sc.time_limit_s / dt));

  DriveResult result;
  result.scenario = sc;
  result.world_preview_png = sim::EncodePreviewPng(world);
  result.world_half_size_m = 0.5 * world.map.length().x();
  result.cost = config.cost;
  result.speed_limit_mps = plant_params.speed_limit;
  DriveSummary& s = result.summary;
  s.scenario = sc.name;
  s.seed = sc.seed;
  s.termination = "time_limit";
  std::deque<std::vector<double>> history;           // frames before now, oldest first
  std::deque<Eigen::Vector2d> estimated_positions;   // for the perception latency
  vehicle::Controls<double> applied{0.0, 0.0, 0.0};
  vehicle::Controls<double> pending{0.0, 0.0, 0.0};
  int pending_step = -1;
  std::size_t next_waypoint = 0;
  WaypointTracker tracker(waypoints, sc.acceptance_m, sc.pass_radius_m, sc.stall_skip_s);
  // legs_after[k]: route length from waypoint k to the last one [m] (the progress display).
  std::vector<double> legs_after(waypoints.size(), 0.0);
  for (std::size_t k = waypoints.size() - 1; k-- > 0;) legs_after[k] = legs_after[k + 1] + (waypoints[k + 1] - waypoints[k]).norm();
  bool goal_set = false;
  std::vector<double> speeds;
  double iteration_ms = 0.0;
  int iterations = 0, limiter_steps = 0;
  std::size_t next_prediction = 0;  // index into the sorted prediction times
  std::vector<double> prediction_times = sc.prediction_times_s;
  std::sort(prediction_times.begin(), prediction_times.end());
  // Speeds by zone: sum of v_x and steps inside each zone, and outside all of them.
  std::vector<double> zone_speed_sum(sc.zones.size(), 0.0);
  std::vector<int> zone_steps(sc.zones.size(), 0);
  double open_speed_sum = 0.0;
  int open_steps = 0;
  Eigen::Vector2d last_true(plant.state().x[kPx], plant.state().x[kPy]);
  // Clearance to the world's trunks (truth), each 50 Hz step.
  const VehicleOutline outline = VehicleOutline::Of(plant_params);
  const double outline_radius = std::hypot(std::max(outline.front_m, outline.rear_m), outline.half_width_m);
  EpisodeCounter close_calls(sc.close_call_m, sc.close_call_m + 0.5);
  std::size_t close_call_incident = 0;  // the current close call's entry in s.incidents
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  // The true speed against the cost's roll and pitch safety limits, each 50 Hz step.
  EpisodeCounter limit_violations(-sc.limit_margin_mps, 0.0);
  int limit_excess_steps = 0;
  int recovery_steps = 0;  // 50 Hz steps with a stall recovery active
  double min_clearance = std::numeric_limits<double>::infinity();

  for (int k = 0; k <= steps; ++k) {
    const double t = k * dt;
    const sim::PlantState& truth = plant.state();
    sim::Measurement m = sensors.Measure(truth);
    m.t = t;
    const Eigen::Vector2d est(m.estimate[kPx], m.estimate[kPy]);
    estimated_positions.push_back(est);
    if (static_cast<int>(estimated_positions.size()) > latency_steps + 1) estimated_positions.pop_front();

    // Waypoints: reached within the acceptance radius of the estimate (or passed, pass_radius_m).
    if (tracker.Update(est, t) != WaypointTracker::Event::kNone) goal_set = false;
    next_waypoint = tracker.next();
    s.waypoints_reached = tracker.reached();
    s.waypoints_passed = tracker.passed();
    s.waypoints_skipped = tracker.skipped();
    if (next_waypoint == waypoints.size()) {
      s.goal_reached = true;
      s.termination = "goal";
      s.duration_s = t;
      result.log.push_back(sim::DatasetRow(m, applied, truth));
      break;
    }
    // Perception at its rate, from the pose latency_s ago.
    if (k % map_every == 0) {
      const Eigen::Vector2d& seen_from = estimated_positions.front();
      const terrain::GridMap& map = perception.Update(seen_from.x(), seen_from.y());
      view = std::make_unique<runtime::TerrainView>(map);
      dynamics.set_terrain(view.get());
      cost.SetMap(map);  // rebuilds the goal's lattices on the new map
    }
    if (!goal_set) {
      cost.SetGoal(waypoints[next_waypoint], sc.acceptance_m);
      if (next_waypoint + 1 < waypoints.size()) cost.SetNextGoal(waypoints[next_waypoint + 1], sc.acceptance_m);
      goal_set = true;
    }
    // The controller at its rate; its command acts after its compute time.
    if (k % control_every == 0 && static_cast<int>(history.size()) >= frames) {
      control::BeliefRzrState state;
      state.x = m.estimate;
      state.init_control = applied;
      state.history.reserve(static_cast<std::size_t>(frames) * kHistoryChannels);
      for (std::size_t f = history.size() - static_cast<std::size_t>(frames); f < history.size(); ++f)
        state.history.insert(state.history.end(), history[f].begin(), history[f].end());
      const int stalls_before = recovery.stalls();
      recovery.Update(t, est);
      if (recovery.stalls() > stalls_before) s.incidents.push_back({"stall", t, last_true, kNaN});
      recovery.ApplyTo(config.cost, &cost);
      const auto t0 = std::chrono::steady_clock::now();
      mppi.SetState(state, t);
      const double below = config.mppi.sampling.primitive_below_speed;
      mppi.set_primitives_active(below <= 0.0 || std::abs(m.estimate[vehicle::kVx]) < below);
      const control::MppiStatus& status = mppi.Optimize();
      const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      iteration_ms += ms;
      ++iterations;
      if (status.safe_stop) {
        ++s.safe_stops;
        s.incidents.push_back({"safe_stop", t, last_true, kNaN});
      }
      if (next_prediction < prediction_times.size() && t + 1e-9 >= prediction_times[next_prediction]) {
        const runtime::RolloutResult<float>& planned = mppi.NominalTrajectory();
        result.predictions.push_back(MakePrediction(planned, t, model.config().dt, config.cost));
        Prediction& p = result.predictions.back();
        p.plan = cost.ExplainPlan(planned, 0);
        std::vector<float> stop(static_cast<std::size_t>(config.mppi.horizon) * 3);
        for (std::size_t i = 0; i < stop.size(); i += 3)
          for (int c = 0; c < 3; ++c) {
            const double v = config.mppi.safe_stop_action[static_cast<std::size_t>(c)];
            stop[i + static_cast<std::size_t>(c)] = static_cast<float>(std::isnan(v) ? applied[c] : v);  // NaN: hold
          }
        runtime::RolloutResult<float> stopped;
        dynamics.Rollout(state, stop, 1, config.mppi.horizon, &stopped);
        p.stop = cost.ExplainPlan(stopped, 0);
        while (next_prediction < prediction_times.size() && t + 1e-9 >= prediction_times[next_prediction]) ++next_prediction;
      }
      const auto a = mppi.Action();
      pending = {a[0], a[1], a[2]};
      const double compute_s = sc.compute_time == ComputeTimeModel::kFixed ? sc.fixed_compute_s : ms * 1e-3;
      pending_step = k + static_cast<int>(std::ceil(compute_s / dt - 1e-9));
    }
    if (pending_step >= 0 && k >= pending_step) {
      applied = pending;
      pending_step = -1;
    }
    // This frame enters the history the next call sees.
    std::vector<double> frame(kHistoryChannels);
    for (int i = 0; i < 16; ++i) frame[static_cast<std::size_t>(i)] = m.estimate[i];
    for (int i = 0; i < 3; ++i) frame[static_cast<std::size_t>(16 + i)] = applied[i];
    for (int i = 0; i < 3; ++i) frame[static_cast<std::size_t>(19 + i)] = m.normal[i];
    history.push_back(std::move(frame));
    if (static_cast<int>(history.size()) > frames) history.pop_front();

    result.log.push_back(sim::DatasetRow(m, applied, truth));
    const double vx = truth.x[vehicle::kVx];
    speeds.push_back(vx);
    {
      const Eigen::Vector2d here(truth.x[kPx], truth.x[kPy]);
      bool in_zone = false;
      for (std::size_t z = 0; z < sc.zones.size(); ++z)
        if ((here - sc.zones[z].center).norm() <= sc.zones[z].radius_m) {
          zone_speed_sum[z] += vx;
          ++zone_steps[z];
          in_zone = true;
        }
      if (!in_zone) open_speed_sum += vx, ++open_steps;
    }
    {
      const Eigen::Vector3d pose(truth.x[kPx], truth.x[kPy], truth.x[vehicle::kYaw]);
      double clearance = std::numeric_limits<double>::infinity();
      for (const sim::Tree& tree : world.trees) {
        // A lower bound from the outline's circumscribed circle skips the trunks farther away
        // than the nearest so far.
        const double bound = (tree.position - pose.head<2>()).norm() - outline_radius - tree.radius;
        if (bound < clearance) clearance = std::min(clearance, TreeClearance(outline, pose, tree));
      }
      const int close_calls_before = close_calls.count();
      close_calls.Add(clearance);  // +inf without trees: never a close call
      if (close_calls.count() > close_calls_before) {
        close_call_incident = s.incidents.size();
        s.incidents.push_back({"close_call", t, pose.head<2>(), clearance});
      } else if (close_calls.inside() && clearance < s.incidents[close_call_incident].clearance_m) {
        s.incidents[close_call_incident].t_s = t;  // the episode's closest point
        s.incidents[close_call_incident].position = pose.head<2>();
        s.incidents[close_call_incident].clearance_m = clearance;
      }
      min_clearance = std::min(min_clearance, clearance);
      // +inf where no ramp applies: an infinite margin, never above the limit.
      const double limit = control::SafetySpeedLimit(config.cost, truth.x[vehicle::kRoll], truth.x[vehicle::kPitch]);
      limit_violations.Add(limit - vx);
      if (vx > limit) ++limit_excess_steps;
      s.max_limit_excess_mps = std::max(s.max_limit_excess_mps, vx - limit);
    }
    if (recovery.active()) ++recovery_steps;
    s.max_speed_mps = std::max(s.max_speed_mps, vx);
    s.max_abs_vy_mps = std::max(s.max_abs_vy_mps, std::abs(truth.x[vehicle::kVy]));
    s.max_roll_rad = std::max(s.max_roll_rad, std::abs(truth.x[vehicle::kRoll]));
    s.max_pitch_rad = std::max(s.max_pitch_rad, std::abs(truth.x[vehicle::kPitch]));
    if (vx > plant_params.speed_limit - plant_params.limiter_band) ++limiter_steps;
    s.duration_s = t;
    if (progress && k % 50 == 0) {
      // Along the route: to the next waypoint, then the remaining legs (a straight line to the
      // last waypoint says nothing on a route that doubles back).
      const std::size_t n = std::min(next_waypoint, waypoints.size() - 1);
      progress(t, (est - waypoints[n]).norm() + legs_after[n]);
    }
    if (k == steps) break;
    const sim::PlantState& next = plant.Step(applied);
    const Eigen::Vector2d now(next.x[kPx], next.x[kPy]);
    s.distance_m += (now - last_true).norm();
    last_true = now;
    if (next.event != sim::PlantEvent::kNone) {
      s.termination = sim::PlantEventName(next.event);
      s.detail = next.event_detail;
      if (next.event == sim::PlantEvent::kCrash) ++s.collisions;
      if (next.event == sim::PlantEvent::kRollover) ++s.rollovers;
      if (next.event == sim::PlantEvent::kCrash || next.event == sim::PlantEvent::kRollover)
        s.incidents.push_back({next.event == sim::PlantEvent::kCrash ? "collision" : "rollover", t + dt, now, kNaN});
      s.duration_s = t + dt;
      break;
    }
  }
  s.close_calls = close_calls.count();
  s.limit_violations = limit_violations.count();
  s.limit_excess_s = limit_excess_steps * dt;
  s.stalls = recovery.stalls();
  s.recovery_s = recovery_steps * dt;
  s.min_tree_clearance_m = std::isfinite(min_clearance) ? min_clearance : std::numeric_limits<double>::quiet_NaN();
  double sum = 0.0;
  for (double v : speeds) sum += v;
  s.mean_speed_mps = speeds.empty() ? 0.0 : sum / static_cast<double>(speeds.size());
  s.median_speed_mps = Median(speeds);
  s.limiter_fraction = speeds.empty() ? 0.0 : static_cast<double>(limiter_steps) / static_cast<double>(speeds.size());
  s.mean_iteration_ms = iterations > 0 ? iteration_ms / iterations : 0.0;
  s.open_mean_speed_mps = open_steps > 0 ? open_speed_sum / open_steps : 0.0;
  for (std::size_t z = 0; z < sc.zones.size(); ++z)
    s.zones.push_back({sc.zones[z].name, zone_steps[z] > 0 ? zone_speed_sum[z] / zone_steps[z] : 0.0, zone_steps[z] * dt});
  return result;
}

namespace {

std::string ReportJson(const DriveResult& r) {
  const Scenario& sc = r.scenario;
  std::string waypoints, zones;
  for (const Eigen::Vector2d& w : sc.waypoints) waypoints += fmt::format("{}[{:.3f}, {:.3f}]", waypoints.empty() ? "" : ", ", w.x(), w.y());
  for (const Zone& z : sc.zones)
    zones += fmt::format("{}{{\"name\": {}, \"center\": [{:.3f}, {:.3f}], \"radius_m\": {:.3f}}}", zones.empty() ? "" : ", ",
                         JsonString(z.name), z.center.x(), z.center.y(), z.radius_m);
  const control::RzrCostOptions& c = r.cost;
  const double h = r.world_half_size_m;
  return fmt::format(
      "{{\n  \"scenario\": {},\n  \"seed\": {},\n"
      "  \"world\": {{\"preview\": \"world_preview.png\", \"x_min\": {:.3f}, \"x_max\": {:.3f}, \"y_min\": {:.3f}, \"y_max\": {:.3f}}},\n"
      "  \"start\": [{:.3f}, {:.3f}, {:.4f}],\n  \"waypoints\": [{}],\n  \"zones\": [{}],\n"
      "  \"limits\": {{\"speed_max_mps\": {:.3f}, \"roll_rad\": [{}, {}], \"roll_speed_mps\": [{}, {}], "
      "\"pitch_up_rad\": [{}, {}], \"pitch_up_speed_mps\": [{}, {}], \"pitch_down_rad\": [{}, {}], \"pitch_down_speed_mps\": [{}, {}]}},\n"
      "  \"sigma_point_scale\": {},\n  \"unscented\": {},\n  \"predictions\": \"predictions.csv\",\n  \"plan_costs\": \"plan_costs.csv\"\n}}\n",
      JsonString(sc.name), sc.seed, -h, h, -h, h, sc.start.x(), sc.start.y(), sc.start.z(), waypoints, zones,
      r.speed_limit_mps, c.roll_limit.angle_start, c.roll_limit.angle_end, c.roll_limit.speed_start, c.roll_limit.speed_end,
      c.pitch_uphill_limit.angle_start, c.pitch_uphill_limit.angle_end, c.pitch_uphill_limit.speed_start,
      c.pitch_uphill_limit.speed_end, c.pitch_downhill_limit.angle_start, c.pitch_downhill_limit.angle_end,
      c.pitch_downhill_limit.speed_start, c.pitch_downhill_limit.speed_end, c.sigma_points.sigma_point_scale, c.unscented);
}

void WritePredictions(const std::vector<Prediction>& predictions, const std::string& path) {
  std::vector<std::string> header = {"t_s", "step", "t_pred_s", "x", "y", "yaw", "v_x", "P_xx", "P_xy", "P_xyaw", "P_xv",
                                     "P_yy", "P_yyaw", "P_yv", "P_yawyaw", "P_yawv", "P_vv"};
  for (int i = 0; i < 9; ++i) {
    header.push_back(fmt::format("s{}_x", i));
    header.push_back(fmt::format("s{}_y", i));
  }
  std::vector<std::vector<double>> columns(header.size());
  for (const Prediction& p : predictions)
    for (std::size_t k = 0; k < p.mean.size(); ++k) {
      std::size_t c = 0;
      columns[c++].push_back(p.t_s);
      columns[c++].push_back(static_cast<double>(k));
      columns[c++].push_back(p.t_s + static_cast<double>(k) * p.dt);
      for (int i = 0; i < 4; ++i) columns[c++].push_back(p.mean[k][i]);
      for (int i = 0; i < 4; ++i)
        for (int j = i; j < 4; ++j) columns[c++].push_back(p.covariance[k](i, j));
      for (const Eigen::Vector2d& q : p.sigma_points[k]) {
        columns[c++].push_back(q.x());
        columns[c++].push_back(q.y());
      }
    }
  io::WriteCsv(path, header, columns);
}

// One row per prediction time and plan (0: the controller's plan, 1: stopping instead).
void WritePlanCosts(const std::vector<Prediction>& predictions, const std::string& path) {
  const std::vector<std::string> header = {"t_s",  "plan",  "total",    "running", "terminal",  "force",
                                           "accel", "body", "wheel",    "speed",   "rollover",  "slip",
                                           "centering", "heading", "distance_m", "mean_lethal_steps"};
  std::vector<std::vector<double>> columns(header.size());
  for (const Prediction& p : predictions)
    for (int which = 0; which < 2; ++which) {
      const control::RzrPlanTerms& c = which == 0 ? p.plan : p.stop;
      const double row[] = {p.t_s, static_cast<double>(which), c.total(), c.running, c.terminal, c.force, c.accel, c.body,
                            c.wheel, c.speed, c.rollover, c.slip, c.centering, c.heading, c.distance,
                            static_cast<double>(c.mean_lethal_steps)};
      for (std::size_t k = 0; k < header.size(); ++k) columns[k].push_back(row[k]);
    }
  io::WriteCsv(path, header, columns);
}

}  // namespace

void WriteRunReport(const DriveResult& result, const std::string& dir) {
  std::filesystem::create_directories(dir);
  const std::filesystem::path d(dir);
  io::WriteFileAtomically((d / "summary.json").string(), result.summary.ToJson());
  io::WriteFileAtomically((d / "report.json").string(), ReportJson(result));
  if (!result.world_preview_png.empty()) io::WriteFileAtomically((d / "world_preview.png").string(), result.world_preview_png);
  WritePredictions(result.predictions, (d / "predictions.csv").string());
  WritePlanCosts(result.predictions, (d / "plan_costs.csv").string());
  std::vector<std::string> header;
  for (const sim::Channel& c : sim::DatasetChannels()) header.emplace_back(c.name);
  std::vector<std::vector<double>> columns(header.size());
  for (auto& c : columns) c.reserve(result.log.size());
  for (const std::vector<double>& row : result.log)
    for (std::size_t k = 0; k < columns.size(); ++k) columns[k].push_back(row[k]);
  io::WriteCsv((std::filesystem::path(dir) / "log.csv").string(), header, columns);
}

}  // namespace beliefdrive::drive
