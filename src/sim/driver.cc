#include "beliefdrive/sim/driver.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::sim {
namespace {

constexpr uint64_t kDriverStream = 1;  // routes, manoeuvres and control noise (math/rng.h)

}  // namespace

using vehicle::kPx;
using vehicle::kPy;
using vehicle::kVx;
using vehicle::kYaw;

const char* ManeuverName(Maneuver m) {
  switch (m) {
    case Maneuver::kCruise: return "cruise";
    case Maneuver::kSprintAndBrake: return "sprint_and_brake";
    case Maneuver::kSharpTurn: return "sharp_turn";
    case Maneuver::kSlalom: return "slalom";
    case Maneuver::kStopAndGo: return "stop_and_go";
  }
  return "unknown";
}

bool DriverOptions::IsValid(std::string* error) const {
  auto fail = [&](const char* m) {
    if (error) *error = m;
    return false;
  };
  if (!(aggressiveness >= 0.0 && aggressiveness <= 1.0)) return fail("aggressiveness must be in [0, 1]");
  if (!(max_steer_rad > 0.0) || !(wheel_base > 0.0) || !(speed_limit > 0.0) || !(map_margin_m >= 0.0))
    return fail("max_steer_rad, wheel_base, speed_limit must be > 0 and map_margin_m >= 0");
  return true;
}

Driver::Driver(const World& world, const DriverOptions& options, uint64_t seed)
    : world_(world), options_(options), rng_(seed, kDriverStream) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("driver options: " + error);
}

bool Driver::SegmentClear(const Eigen::Vector2d& a, const Eigen::Vector2d& b, double clearance) const {
  const auto lethal = world_.map.Sampler(terrain::layers::kLethal);
  const Eigen::Vector2d d = b - a;
  const double length = d.norm();
  if (length < 1e-6) return true;
  const Eigen::Vector2d side(-d.y() / length, d.x() / length);
  const double step = std::max(0.5, world_.map.resolution());
  for (double s = 0.0; s <= length; s += step)
    for (double o : {-clearance, 0.0, clearance}) {
      const Eigen::Vector2d p = a + d * (s / length) + side * o;
      const float v = lethal.Nearest(p.x(), p.y());
      if (!(v <= 0.0f)) return false;  // trees, or outside the map (NaN)
    }
  return true;
}

void Driver::PlanRoute(const Eigen::Vector2d& from, double heading) {
  // A chain of waypoints 15-50 m apart, each reachable in a straight line with 2 m clearance
  // from trees and inside the margin; biased ahead of the vehicle so routes flow.
  route_.clear();
  route_.push_back(from);
  const Eigen::Vector2d half = world_.map.length() / 2.0 - Eigen::Vector2d::Constant(options_.map_margin_m);
  const Eigen::Vector2d centre = world_.map.position();
  Eigen::Vector2d p = from;
  double h = heading;
  const auto terrain_class = world_.map.Sampler(terrain::layers::kTerrainClass);
  for (int k = 0; k < 6; ++k) {
    bool found = false;
    // Humans collecting data seek out low-friction ground: most waypoints go to mud if
    // there is mud within reach (slides on mud are what the learned model must see).
    if (rng_.Uniform() < 0.6) {
      for (int attempt = 0; attempt < 400 && !found; ++attempt) {
        const double angle = 2.0 * std::numbers::pi * rng_.Uniform();
        const double dist = 15.0 + 65.0 * rng_.Uniform();
        const Eigen::Vector2d q = p + dist * Eigen::Vector2d(std::cos(angle), std::sin(angle));
        const Eigen::Vector2d rel = q - centre;
        if (std::abs(rel.x()) > half.x() || std::abs(rel.y()) > half.y()) continue;
        if (terrain_class.Nearest(q.x(), q.y()) != static_cast<float>(TerrainClass::kMud)) continue;
        if (!SegmentClear(p, q, 2.0)) continue;
        route_.push_back(q);
        h = angle;
        p = q;
        found = true;
      }
    }
    for (int attempt = 0; attempt < 40 && !found; ++attempt) {
      const double spread = attempt < 20 ? 1.2 : std::numbers::pi;
      const double angle = h + spread * (2.0 * rng_.Uniform() - 1.0);
      const double dist = 15.0 + 35.0 * rng_.Uniform();
      const Eigen::Vector2d q = p + dist * Eigen::Vector2d(std::cos(angle), std::sin(angle));
      const Eigen::Vector2d rel = q - centre;
      if (std::abs(rel.x()) > half.x() || std::abs(rel.y()) > half.y()) continue;
      if (!SegmentClear(p, q, 2.0)) continue;
      route_.push_back(q);
      h = angle;
      p = q;
      found = true;
    }
    if (!found) {
      // Boxed in: head back towards the centre (the start area is kept free of trees).
      route_.push_back(centre);
      p = centre;
    }
  }
  target_ = 1;
}

void Driver::StartManeuver(double t) {
  const double a = options_.aggressiveness;
  // Gentle drivers mostly cruise; aggressive ones sprint, brake hard and throw the car into turns.
  const double weights[5] = {3.0 - 2.0 * a, 0.3 + 1.5 * a, 0.2 + 1.2 * a, 0.5 + 0.5 * a, 0.6};
  double total = 0.0;
  for (double w : weights) total += w;
  double pick = rng_.Uniform() * total;
  int chosen = 0;
  while (chosen < 4 && pick > weights[chosen]) pick -= weights[chosen++];
  maneuver_ = static_cast<Maneuver>(chosen);
  ++counts_[chosen];
  phase_start_ = t;
  stopped_ = false;
  cruise_speed_ = (2.0 + (4.0 + 7.0 * a) * rng_.Uniform());
  switch (maneuver_) {
    case Maneuver::kCruise: maneuver_end_ = t + 5.0 + 10.0 * rng_.Uniform(); break;
    case Maneuver::kSprintAndBrake: maneuver_end_ = t + 4.0 + 4.0 * rng_.Uniform(); break;
    case Maneuver::kSharpTurn:
      sharp_turn_sign_ = rng_.Uniform() < 0.5 ? -1.0 : 1.0;
      cruise_speed_ = 4.0 + 6.0 * a * rng_.Uniform() + 2.0 * rng_.Uniform();
      maneuver_end_ = t + 1.5 + 2.0 * rng_.Uniform();
      break;
    case Maneuver::kSlalom:
      slalom_amplitude_ = 0.2 + 0.6 * a * rng_.Uniform();
      slalom_period_ = 2.0 + 2.0 * rng_.Uniform();
      maneuver_end_ = t + 2.0 * slalom_period_;
      break;
    case Maneuver::kStopAndGo: maneuver_end_ = t + 4.0 + 3.0 * rng_.Uniform(); break;
  }
}

vehicle::Controls<double> Driver::Act(const Measurement& m, double dt) {
  const auto& x = m.estimate;
  const Eigen::Vector2d pos(x[kPx], x[kPy]);
  const double t = m.t;
  if (route_.empty()) PlanRoute(pos, x[kYaw]);
  if (t >= maneuver_end_) StartManeuver(t);
  // On mud at speed, provoke a slide now and then (sharp turn) instead of waiting for the schedule.
  const float under = world_.map.Sampler(terrain::layers::kTerrainClass).Nearest(x[kPx], x[kPy]);
  if (under == static_cast<float>(TerrainClass::kMud) && x[kVx] > 3.5 && maneuver_ != Maneuver::kSharpTurn &&
      maneuver_ != Maneuver::kStopAndGo) {
      if (rng_.Uniform() < 2.0 * dt) {
      StartManeuver(t);
      --counts_[static_cast<int>(maneuver_)];  // re-labelled as the sharp turn it becomes
      ++counts_[static_cast<int>(Maneuver::kSharpTurn)];
      maneuver_ = Maneuver::kSharpTurn;
      sharp_turn_sign_ = rng_.Uniform() < 0.5 ? -1.0 : 1.0;
      cruise_speed_ = std::max(cruise_speed_, x[kVx]);
      maneuver_end_ = t + 1.0 + rng_.Uniform();
    }
  }
  // Near the map edge: head back towards the centre (beyond the edge the ground ends).
  const Eigen::Vector2d rel = pos - world_.map.position();
  const Eigen::Vector2d edge = world_.map.length() / 2.0 - Eigen::Vector2d::Constant(options_.map_margin_m);
  const bool near_edge = std::abs(rel.x()) > edge.x() || std::abs(rel.y()) > edge.y();
  if (near_edge && (route_.back() - world_.map.position()).norm() > 1.0) {
    route_ = {pos, world_.map.position()};
    target_ = 1;
  }
  // Look ahead along the heading for trees within stopping distance: brake and replan.
  const Eigen::Vector2d heading(std::cos(x[kYaw]), std::sin(x[kYaw]));
  const double look = std::max(4.0, 1.2 * x[kVx] + x[kVx] * x[kVx] / 8.0);
  bool blocked = false;
  if (!SegmentClear(pos + 2.0 * heading, pos + (2.0 + look) * heading, 1.2)) {
    blocked = true;
    if (t - last_replan_ > 1.0) {
      PlanRoute(pos, x[kYaw] + std::numbers::pi * (route_.size() % 2 ? 0.5 : -0.5));
      last_replan_ = t;
    }
  }
  // Advance along the route; replan near its end.
  while (target_ < route_.size() && (route_[target_] - pos).norm() < 6.0) ++target_;
  if (target_ >= route_.size()) PlanRoute(pos, x[kYaw]);

  // Pure pursuit towards the current waypoint.
  const double v = x[kVx];
  const Eigen::Vector2d d = route_[target_] - pos;
  const double c = std::cos(x[kYaw]), s = std::sin(x[kYaw]);
  const double ahead = c * d.x() + s * d.y(), left = -s * d.x() + c * d.y();
  const double dist = std::max(1.0, std::hypot(ahead, left));
  const double curvature = 2.0 * left / (dist * dist);
  double wheel_angle = std::atan(curvature * options_.wheel_base);
  // A target behind the vehicle: pure pursuit degenerates, so turn at full lock towards it.
  if (ahead < 0.0) wheel_angle = (left >= 0.0 ? 1.0 : -1.0) * options_.max_steer_rad;

  // Target speed of the manoeuvre, limited in curves by a lateral-acceleration budget.
  const double a = options_.aggressiveness;
  double target_speed = cruise_speed_;
  double throttle_override = -1.0, brake_override = -1.0;
  const double tau = t - phase_start_;
  switch (maneuver_) {
    case Maneuver::kCruise: break;
    case Maneuver::kSprintAndBrake:
      if (tau < (maneuver_end_ - phase_start_) * 0.6) {
        throttle_override = 0.7 + 0.3 * a;
      } else {
        brake_override = 0.6 + 0.4 * a;
      }
      break;
    case Maneuver::kSharpTurn:
      wheel_angle = sharp_turn_sign_ * options_.max_steer_rad;
      throttle_override = 0.3 + 0.6 * a;  // power through the turn: slides on low friction
      break;
    case Maneuver::kSlalom:
      wheel_angle += slalom_amplitude_ * options_.max_steer_rad * std::sin(2.0 * std::numbers::pi * tau / slalom_period_);
      break;
    case Maneuver::kStopAndGo:
      if (tau < 2.5 && !stopped_) {
        brake_override = 0.5 + 0.5 * a;
        if (std::abs(v) < 0.1) stopped_ = true;
      } else if (tau < 2.5 + 1.5) {
        brake_override = 0.8;
      } else {
        throttle_override = 0.4 + 0.6 * a;
      }
      break;
  }
  const double lateral_budget = 2.0 + 4.0 * a;  // [m/s^2]
  if (std::abs(curvature) > 1e-3 && maneuver_ != Maneuver::kSharpTurn)
    target_speed = std::min(target_speed, std::sqrt(lateral_budget / std::abs(curvature)));
  target_speed = std::min(target_speed, options_.speed_limit);
  if (near_edge) {  // turn back slowly instead of sliding off the edge of the world
    target_speed = std::min(target_speed, 4.0);
    throttle_override = -1.0;
    if (maneuver_ == Maneuver::kSharpTurn || maneuver_ == Maneuver::kSlalom)
      wheel_angle = ahead < 0.0 ? (left >= 0.0 ? 1.0 : -1.0) * options_.max_steer_rad
                                : std::atan(curvature * options_.wheel_base);
  }

  // Human-like noise: low-pass filtered (1 s) random walk on steering and throttle.
  const double alpha = std::min(1.0, dt / 1.0);
  steer_noise_ += alpha * (0.05 * rng_.Normal() * std::sqrt(1.0 / alpha) - steer_noise_);
  throttle_noise_ += alpha * (0.05 * rng_.Normal() * std::sqrt(1.0 / alpha) - throttle_noise_);

  // Speed loop: PI on throttle, proportional braking when well above the target.
  const double error = target_speed - v;
  speed_integral_ = std::clamp(speed_integral_ + error * dt, -2.0, 4.0);
  double throttle = std::clamp((0.15 + 0.1 * a) * error + 0.05 * speed_integral_ + throttle_noise_, 0.0, 1.0);
  double brake = error < -1.0 ? std::clamp(-(0.2 + 0.3 * a) * (error + 1.0), 0.0, 1.0) : 0.0;
  if (throttle_override >= 0.0) throttle = throttle_override, brake = 0.0;
  if (brake_override >= 0.0) brake = brake_override, throttle = 0.0, speed_integral_ = 0.0;
  if (blocked && v > 1.0) brake = 1.0, speed_integral_ = 0.0;
  if (brake > 0.0) throttle = 0.0;
  const double steering = std::clamp(wheel_angle / options_.max_steer_rad + steer_noise_, -1.0, 1.0);
  return {throttle, brake, steering};
}

}  // namespace beliefdrive::sim
