// Named layouts of the vehicle state, controls, sensor inputs and forces (DESIGN.md section 3).
#pragma once

#include <array>

#include "beliefdrive/belief/matrix.h"

namespace beliefdrive::vehicle {

/// The 16-dimensional state, in three groups predicted by the force model, the delay models and
/// the suspension model respectively. Units: m, rad, m/s, rad/s; brake is the normalised line
/// pressure in [0, 1]; RPM in revolutions per minute; steering in CAN units (steering-wheel
/// degrees, see Params::steer_can_per_rad). Yaw is continuous (not wrapped).
enum StateIndex : int {
  kPx = 0,      ///< world x (east) of the body reference point [m]
  kPy,          ///< world y (north) [m]
  kYaw,         ///< yaw, counter-clockwise from world x [rad]
  kVx,          ///< body forward velocity [m/s]
  kVy,          ///< body lateral velocity, left positive [m/s]
  kYawRate,     ///< [rad/s]
  kBrake,       ///< brake pressure, normalised [0, 1]
  kRpm,         ///< engine speed [RPM]
  kSteer,       ///< steering angle as on the CAN bus [steering-wheel deg]
  kSteerRate,   ///< [steering-wheel deg/s]
  kPz,          ///< world z of the body reference point at the wheels' contact plane [m]
  kRoll,        ///< [rad], positive: left side up
  kPitch,       ///< [rad], positive: nose down (right-handed about body y, left)
  kVz,          ///< world vertical velocity [m/s]
  kRollRate,    ///< [rad/s]
  kPitchRate,   ///< [rad/s]
  kStateSize
};

/// Controls u: throttle [0, 1], brake [0, 1], steering command [-1, 1] (positive turns left).
enum ControlIndex : int { kThrottle = 0, kBrakeCommand, kSteerCommand, kControlSize };

/// Parametric force vector f = [F_x, F_yf, F_yb, F_r] of the paper (eq. x_front_force..yaw_rate_force).
/// F_x, F_yf, F_yb are per-axle forces [N]; F_r is the predicted yaw rate [rad/s] (paper: psi-dot = F_r).
enum ForceIndex : int { kFx = 0, kFyFront, kFyRear, kFr, kForceSize };

/// Wheels, in this order everywhere (arrays of 4).
enum WheelIndex : int { kFrontLeft = 0, kFrontRight, kRearLeft, kRearRight, kWheelCount };

/// The belief state x~ = (p_x, p_y, yaw, v_x), whose layout belief/matrix.h defines; these are its
/// indices as ints, with the full-state index of each entry in kBeliefStateIndex.
inline constexpr int kBeliefSize = static_cast<int>(belief::kBeliefDim);
inline constexpr int kBelPx = belief::kPx;
inline constexpr int kBelPy = belief::kPy;
inline constexpr int kBelYaw = belief::kYaw;
inline constexpr int kBelVx = belief::kVx;
inline constexpr std::array<int, kBeliefSize> kBeliefStateIndex = {kPx, kPy, kYaw, kVx};

template <class T>
using State = std::array<T, kStateSize>;
template <class T>
using Controls = std::array<T, kControlSize>;
template <class T>
using Forces = std::array<T, kForceSize>;
template <class T>
using Vec3 = std::array<T, 3>;

/// Names for CSV headers and messages, indexed by StateIndex.
inline constexpr std::array<const char*, kStateSize> kStateNames = {
    "p_x", "p_y", "yaw", "v_x", "v_y", "yaw_rate", "brake", "rpm",
    "steer", "steer_rate", "p_z", "roll", "pitch", "v_z", "roll_rate", "pitch_rate"};
inline constexpr std::array<const char*, kForceSize> kForceNames = {"F_x", "F_yf", "F_yb", "F_r"};
inline constexpr std::array<const char*, kWheelCount> kWheelNames = {"fl", "fr", "rl", "rr"};

}  // namespace beliefdrive::vehicle
