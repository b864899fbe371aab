// The MuJoCo plant: a four-wheel RZR-like vehicle on a height field built from a World's
// elevation. This is the only part of beliefdrive that links MuJoCo (DESIGN.md 1). Its dynamics
// come from contact physics (tyre-ground contact with per-class friction, independent
// suspension, 4WD torque from an engine model outside MuJoCo), which the parametric model only
// approximates. docs/simulator.md describes the model, every parameter and the state mapping.
#pragma once

#include <array>
#include <memory>
#include <string>
#include <vector>

#include "beliefdrive/sim/world.h"
#include "beliefdrive/vehicle/geometry.h"
#include "beliefdrive/vehicle/state.h"

namespace beliefdrive::sim {

/// Simulator constants (docs/simulator.md lists each with its source).
struct PlantParams {
  double physics_dt = 0.002;        ///< MuJoCo step [s]
  double control_dt = 0.02;         ///< control/sensor period [s] (50 Hz); a multiple of physics_dt
  // Geometry and limits default to the one definition in vehicle/geometry.h (as vehicle::Params).
  double mass = vehicle::geometry::kMass;  ///< total, chassis + 4 wheels [kg]
  double wheel_base = vehicle::geometry::kWheelBase, half_track = vehicle::geometry::kHalfTrack;  ///< [m]
  double wheel_radius = vehicle::geometry::kWheelRadius, cg_height = vehicle::geometry::kCgHeight;  ///< [m]
  double cg_to_front = vehicle::geometry::kCgToFront;  ///< CG to front axle [m]; rear = wheel_base - this
  double wheel_mass = 30.0;         ///< each wheel with hub and upright (unsprung) [kg]
  double wheel_width = 0.25;        ///< tyre width [m]
  double chassis_clearance = 0.30;  ///< collision box bottom above the ground at rest [m]
  double suspension_travel = 0.25;  ///< [m] each way
  double suspension_stiffness = 35000.0;  ///< per wheel [N/m]
  double suspension_damping = 3500.0;     ///< per wheel [N s/m]
  double max_steer_rad = vehicle::geometry::kMaxSteerRad;  ///< wheel angle at |command| = 1 [rad]
  double steer_rate_limit = 1.2;          ///< internal controller's max wheel-angle rate [rad/s]
  double steer_kp = 40000.0, steer_kd = 2000.0;  ///< steering servo per front wheel [N m/rad], [N m s/rad]
  double steer_can_per_rad = vehicle::geometry::kSteerCanPerRad;  ///< CAN steering units per rad (as the vehicle model)
  // Engine, CVT and driveline (outside MuJoCo, applied to the four spin hinges).
  double rpm_idle = 1200.0, rpm_max = 8000.0, rpm_clutch = 1800.0;  ///< clutch engages above rpm_clutch
  double clutch_band = 500.0;            ///< RPM over which the clutch goes from open to closed
  double rpm_full_throttle = 6500.0;     ///< RPM the CVT holds at full throttle while its ratio can
  double rpm_peak_torque = 5000.0;       ///< torque-curve peak [RPM]
  double engine_time_constant = 0.3;     ///< RPM lag [s]
  double max_engine_torque = 95.0;       ///< [N m] at the crank
  double cvt_ratio_low = 40.0, cvt_ratio_high = 9.0;  ///< total crank-to-wheel ratio range
  double engine_braking = 0.08;          ///< closed-throttle drag as a fraction of max torque
  double engine_inertia = 0.05;          ///< crank + flywheel + primary sheave [kg m^2], reflected as ratio^2 while clutched
  double driveline_inertia = 0.3;        ///< per wheel: axle, differential share, secondary sheave [kg m^2]
  double differential_coupling = 60.0;   ///< viscous limited slip between the 4 wheels [N m s/rad]; 0: open
  double speed_limit = vehicle::geometry::kSpeedLimit;  ///< limiter cuts throttle above this [m/s]
  double limiter_band = 0.5;             ///< throttle falls linearly to 0 over this below the limit [m/s]
  // Brakes.
  double brake_rise_rate = 2.5, brake_fall_rate = 6.0;  ///< normalised pressure per second
  double max_brake_torque = 2200.0;      ///< per wheel at full pressure [N m]
  double max_brake_pressure_kpa = vehicle::geometry::kBrakeFullScaleKpa;  ///< CAN pressure at normalised 1
  // Resistances.
  double rolling_resistance = 0.015;     ///< rolling-resistance coefficient (torque = c N r per wheel)
  double aero_drag = 1.8;                ///< F = aero_drag v |v| on the chassis [N s^2/m^2]
  double bush_drag = 900.0;              ///< [N] extra drag while a bush is under the chassis
  double water_drag = 1500.0;            ///< F = water_drag depth v [N per (m depth * m/s)]
  // Contact.
  double ground_friction = 0.05;         ///< height-field geom friction (MuJoCo takes the max of a pair)
  double default_friction = 0.8;         ///< tyre friction where the map has no friction/class value
  double chassis_friction = 0.6;         ///< chassis box friction (sliding on its side/roof)
  // Events.
  double rollover_tilt_rad = 1.3089969389957472;  ///< 75 deg: rollover when chassis up_z < cos(this)
  double rollover_roll_rad = 1.1344640137963142;  ///< 65 deg: |roll| limit
  double rollover_pitch_rad = 1.1344640137963142; ///< 65 deg: |pitch| limit
  double settle_time = 1.0;              ///< Reset: simulated settling with full brake [s]
  /// MuJoCo's PGS solver (30 iterations) instead of Newton: about 25 % more physics steps/s; wheel
  /// loads at rest within ~1.5 % and braking distances within ~1 % of Newton's (sim_plant_test).
  bool fast_solver = false;

  /// False (and a message naming the field) for non-finite values, non-positive masses, lengths,
  /// rates or time constants, control_dt not a positive multiple of physics_dt, cg_to_front outside
  /// (0, wheel_base), mass <= 4 wheel_mass, wheel_radius >= cg_height, rpm_idle >= rpm_clutch or
  /// rpm_clutch >= rpm_max, rpm_full_throttle outside (rpm_clutch, rpm_max], cvt_ratio_high >
  /// cvt_ratio_low, or physics_dt > 0.01 s.
  bool IsValid(std::string* error) const;
};

/// Events that end an episode. kSimulationFailure: MuJoCo found non-finite accelerations and
/// reset its data (the state is not meaningful any more).
enum class PlantEvent { kNone = 0, kCrash, kRollover, kSimulationFailure };
const char* PlantEventName(PlantEvent e);

/// What the plant reports each control step (ground truth; sensors add noise on top).
///
/// Reference point: the point a cg_height below the CG along the chassis z axis (on the wheels'
/// contact plane at rest), as in vehicle/state.h. x[kPx], x[kPy], x[kPz] are its world position;
/// x[kVx], x[kVy] its velocity in the yaw-aligned horizontal frame (so d(p_x, p_y)/dt = R(yaw) v
/// exactly, as in the parametric model); x[kVz] its world vertical velocity. Roll, pitch, yaw are
/// the Z-Y-X Euler angles of the chassis (R = Rz(yaw) Ry(pitch) Rx(roll); roll > 0 left side up,
/// pitch > 0 nose down), yaw unwrapped; the rates are Euler-angle rates.
struct PlantState {
  double t = 0.0;                            ///< [s] since Reset
  vehicle::State<double> x{};                ///< 16-state in the vehicle model's layout and units
  double brake_pressure_kpa = 0.0;           ///< CAN brake pressure
  double rpm = 0.0;                          ///< engine RPM
  double steer_can = 0.0;                    ///< CAN steering angle (mean front wheel angle * steer_can_per_rad)
  std::array<double, 4> wheel_speed{};       ///< spin rate [rad/s], FL FR RL RR, > 0 rolling forward
  std::array<double, 4> wheel_load{};        ///< normal contact force [N]
  std::array<double, 4> wheel_friction{};    ///< tyre-ground friction coefficient under each wheel
  Eigen::Vector3d position{0, 0, 0};         ///< world position of the body reference point [m]
  Eigen::Vector3d velocity_world{0, 0, 0};   ///< world velocity of the CG [m/s]
  Eigen::Vector3d acceleration_body{0, 0, 0};  ///< CG acceleration over the last control step, chassis frame, gravity excluded [m/s^2]
  int terrain_class_under = 0;               ///< class under the vehicle centre (TerrainClass id)
  PlantEvent event = PlantEvent::kNone;      ///< first event of the last control step
  std::string event_detail;                  ///< e.g. "chassis hit tree 12 at (x, y)"
};

/// One vehicle in one world. Not thread-safe; use one Plant per thread. Deterministic: the same
/// world, params, Reset and controls give bit-identical states on the same build.
class Plant {
 public:
  /// Builds the MJCF (height field from world.map elevation, tree cylinders) and the vehicle, and
  /// Resets at the map centre with yaw 0.
  /// @throws std::invalid_argument if params are not valid, the map has no elevation layer, is
  ///         smaller than 2 x 2 cells, or holds non-finite elevation.
  /// @throws std::runtime_error with MuJoCo's message if the model does not compile.
  Plant(const World& world, const PlantParams& params = {});
  ~Plant();
  Plant(const Plant&) = delete;
  Plant& operator=(const Plant&) = delete;

  /// Places the vehicle at rest on the ground at (x, y) with yaw (tilted to the plane through the
  /// four wheels' ground heights), and settles the suspension for settle_time with full brake.
  /// Afterwards t = 0, the brake pressure is still 1 (it falls once the brake is released), the
  /// engine idles and the steering is straight.
  void Reset(double x, double y, double yaw);
  /// Applies controls (throttle [0,1], brake [0,1], steering [-1,1]; clamped, NaN read as 0) for
  /// one control_dt (control_dt / physics_dt MuJoCo steps). Events are detected every physics
  /// step; the plant keeps stepping after one (the caller ends the episode).
  const PlantState& Step(const vehicle::Controls<double>& u);
  const PlantState& state() const;
  const PlantParams& params() const;
  /// The generated MJCF (the height-field data are set after compilation, not in the text).
  const std::string& mjcf() const;
  /// MuJoCo steps taken since construction.
  long physics_steps() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace beliefdrive::sim
