// Human-like data-collection drivers: random routes through a world (avoiding trees), pure-pursuit
// steering, a speed loop, and a schedule of manoeuvres whose mix depends on the driver's
// aggressiveness: gentle cruising, hard throttle and braking, sharp turns (slides on low friction),
// slaloms, stops and restarts. Slopes up and down come from the terrain along the route.
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "beliefdrive/math/rng.h"
#include "beliefdrive/sim/sensors.h"
#include "beliefdrive/sim/world.h"
#include "beliefdrive/vehicle/geometry.h"
#include "beliefdrive/vehicle/state.h"

namespace beliefdrive::sim {

enum class Maneuver { kCruise = 0, kSprintAndBrake, kSharpTurn, kSlalom, kStopAndGo };
const char* ManeuverName(Maneuver m);

struct DriverOptions {
  double aggressiveness = 0.5;   ///< [0, 1]: 0 gentle, 1 hard throttle/braking and sharp turns
  double max_steer_rad = vehicle::geometry::kMaxSteerRad;  ///< wheel angle at |steering command| = 1 (the plant's)
  double wheel_base = vehicle::geometry::kWheelBase;        ///< [m]
  double speed_limit = vehicle::geometry::kSpeedLimit;      ///< [m/s]
  double map_margin_m = 12.0;    ///< routes stay this far inside the map edge
  bool IsValid(std::string* error) const;
};

class Driver {
 public:
  /// The route, manoeuvre schedule and control noise are drawn from stream 1 of `seed`
  /// (math::Rng(seed, 1)); the world must outlive the driver.
  Driver(const World& world, const DriverOptions& options, uint64_t seed);
  /// Controls for the next control step from what the vehicle computer measures.
  vehicle::Controls<double> Act(const Measurement& m, double dt);
  Maneuver maneuver() const { return maneuver_; }
  /// Number of manoeuvres started so far, per Maneuver value.
  const std::array<int, 5>& maneuver_counts() const { return counts_; }

 private:
  void PlanRoute(const Eigen::Vector2d& from, double heading);
  bool SegmentClear(const Eigen::Vector2d& a, const Eigen::Vector2d& b, double clearance) const;
  void StartManeuver(double t);

  const World& world_;
  DriverOptions options_;
  math::Rng rng_;
  std::vector<Eigen::Vector2d> route_;
  size_t target_ = 0;
  Maneuver maneuver_ = Maneuver::kCruise;
  std::array<int, 5> counts_{};
  double maneuver_end_ = 0.0;
  double phase_start_ = 0.0;
  double cruise_speed_ = 5.0;
  double slalom_amplitude_ = 0.0, slalom_period_ = 3.0;
  double sharp_turn_sign_ = 1.0;
  bool stopped_ = false;
  double last_replan_ = -1e9;
  double speed_integral_ = 0.0;
  double steer_noise_ = 0.0, throttle_noise_ = 0.0;
};

}  // namespace beliefdrive::sim
