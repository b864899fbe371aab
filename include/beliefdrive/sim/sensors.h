// Sensors as the vehicle computer sees them: a 50 Hz state estimate with noise and drift, CAN
// channels, and the perceived elevation map (smoothed, noisy) from which the normals and ground
// heights under the wheels are queried, exactly as the learned model sees them at run time.
#pragma once

#include <array>
#include <cstdint>
#include <string>

#include "beliefdrive/math/rng.h"
#include "beliefdrive/sim/plant.h"
#include "beliefdrive/sim/world.h"
#include "beliefdrive/terrain/grid_map.h"
#include "beliefdrive/vehicle/geometry.h"
#include "beliefdrive/vehicle/params.h"

namespace beliefdrive::sim {

struct SensorOptions {
  // State estimate: white noise per sample plus a slowly drifting position bias (random walk).
  double position_noise_m = 0.02;         ///< std dev per sample [m]
  double position_drift_m_per_sqrt_s = 0.01;  ///< random-walk intensity of the position bias [m/sqrt(s)]
  double yaw_noise_rad = 0.002;           ///< [rad]
  double attitude_noise_rad = 0.002;      ///< roll and pitch [rad]
  double velocity_noise_m_s = 0.03;       ///< body and vertical velocities [m/s]
  double rate_noise_rad_s = 0.005;        ///< yaw, roll, pitch rates [rad/s]
  double height_noise_m = 0.02;           ///< p_z [m]
  // CAN channels.
  double steer_noise_can = 0.5;           ///< [CAN steering units]
  double brake_noise_kpa = 15.0;          ///< [kPa]
  double rpm_noise = 15.0;                ///< [RPM]
  double brake_full_scale_kpa = vehicle::geometry::kBrakeFullScaleKpa;  ///< CAN pressure of normalised brake 1 (PlantParams::max_brake_pressure_kpa)
  // Perception: the perceived elevation is the true one plus smooth noise, smoothed again.
  double elevation_noise_m = 0.04;        ///< std dev of the perception error [m]
  double elevation_noise_length_m = 1.5;  ///< correlation length of that error [m]
  double normal_smoothing_m = 0.5;        ///< radius for normals of the perceived map [m]
  bool IsValid(std::string* error) const;
};

/// One 50 Hz sample of what the vehicle computer has.
struct Measurement {
  double t = 0.0;
  vehicle::State<double> estimate{};  ///< noisy state in the vehicle model's layout (CAN-derived entries too)
  double steer_can = 0.0;             ///< CAN steering angle [steering-wheel deg]
  double brake_pressure_kpa = 0.0;    ///< CAN brake pressure [kPa]
  double rpm = 0.0;                   ///< CAN engine speed [RPM]
  /// Normal of the perceived map averaged over the four wheels, rotated into the yaw frame.
  vehicle::Vec3<double> normal{0.0, 0.0, 1.0};
  std::array<vehicle::Vec3<double>, vehicle::kWheelCount> wheel_normal{};  ///< per wheel, yaw frame
  std::array<double, vehicle::kWheelCount> wheel_ground_z{};  ///< perceived elevation under each wheel [m]
  bool map_known = true;  ///< false when a wheel query fell outside the map or on unknown cells
};

/// Builds the perceived map once per world; Measure() is called once per control step.
class Sensors {
 public:
  /// @param seed seeds both the perception error and the measurement noise (streams 1 and 2 of
  ///        `seed`, math::StreamSeed).
  Sensors(const World& world, const SensorOptions& options, uint64_t seed);

  Measurement Measure(const PlantState& truth);
  const terrain::GridMap& perceived_map() const { return perceived_; }

  /// The perceived map for a world (deterministic for the seed), with elevation and normals.
  static terrain::GridMap PerceiveMap(const World& world, const SensorOptions& options, uint64_t seed);
  /// Queries a map's normals and elevation at the wheels of state x (vehicle model geometry), as
  /// the learned model does at run time. Sets map_known false where a query is unknown, and then
  /// falls back to a flat normal and the body height.
  static void QueryTerrain(const terrain::GridMap& map, const vehicle::Params<double>& geometry,
                           const vehicle::State<double>& x, Measurement* m);

 private:
  SensorOptions options_;
  terrain::GridMap perceived_;
  vehicle::Params<double> geometry_;
  math::Rng rng_;
  std::array<double, 2> drift_{0.0, 0.0};
  double last_t_ = 0.0;
};

}  // namespace beliefdrive::sim
