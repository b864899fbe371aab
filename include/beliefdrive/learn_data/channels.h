// Canonical channels of a driving log, as the learning pipeline sees them (docs/datasets.md).
//
// Every log, whatever its source (our simulator's CSV, a user's own CSV through a column mapping),
// is converted into these channels, in these units. The first 16 are the vehicle state in the
// order and units of vehicle::StateIndex (include/beliefdrive/vehicle/state.h), so that
// `static_cast<ChannelId>(vehicle::kVx) == kChVx`; then the controls u, the averaged ground
// normal of the sensor inputs y, per-wheel map queries, and optional simulator ground truth.
#pragma once

#include <array>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "beliefdrive/vehicle/state.h"

namespace beliefdrive::learn {

/// Named index of a canonical channel. Time is not a channel: it is the sample grid.
enum ChannelId : int {
  // Vehicle state (vehicle::StateIndex order and units).
  kChPx = 0,      ///< world x (ENU east) [m]
  kChPy,          ///< world y (north) [m]
  kChYaw,         ///< yaw, counter-clockwise from world x, continuous [rad]
  kChVx,          ///< body forward velocity [m/s]
  kChVy,          ///< body lateral velocity, left positive [m/s]
  kChYawRate,     ///< [rad/s]
  kChBrake,       ///< brake line pressure, normalised to [0, 1] (state b, not the command)
  kChRpm,         ///< engine speed [RPM]
  kChSteer,       ///< steering angle in CAN units [steering-wheel deg]; wheel angle = steer / steer_can_per_rad
  kChSteerRate,   ///< [steering-wheel deg/s]
  kChPz,          ///< world z of the body reference point [m]
  kChRoll,        ///< [rad], left side up positive
  kChPitch,       ///< [rad], nose down positive
  kChVz,          ///< world vertical velocity [m/s]
  kChRollRate,    ///< [rad/s]
  kChPitchRate,   ///< [rad/s]
  // Controls u (vehicle::ControlIndex order).
  kChThrottle,    ///< throttle command [0, 1]
  kChBrakeCmd,    ///< brake command [0, 1]
  kChSteerCmd,    ///< steering command [-1, 1], positive left
  // Sensor inputs: ground normal averaged over the wheels, yaw-aligned body frame.
  kChEtaX,
  kChEtaY,
  kChEtaZ,
  // Per-wheel perceived map queries, wheels in vehicle::WheelIndex order (fl, fr, rl, rr).
  kChGroundZFl, kChGroundZFr, kChGroundZRl, kChGroundZRr,   ///< elevation under the wheel [m]
  kChNormalFlX, kChNormalFlY, kChNormalFlZ,                 ///< normal under the wheel, yaw frame [1]
  kChNormalFrX, kChNormalFrY, kChNormalFrZ,
  kChNormalRlX, kChNormalRlY, kChNormalRlZ,
  kChNormalRrX, kChNormalRrY, kChNormalRrZ,
  kChWheelSpeedFl, kChWheelSpeedFr, kChWheelSpeedRl, kChWheelSpeedRr,  ///< wheel spin [rad/s]
  // Ground truth (simulator logs).
  kChTruePx, kChTruePy, kChTruePz, kChTrueYaw, kChTrueRoll, kChTruePitch,
  kChTrueVx, kChTrueVy, kChTrueYawRate,
  kChTrueBrake,   ///< normalised [0, 1]
  kChTrueSteer,   ///< [steering-wheel deg]
  kChTrueRpm,     ///< [RPM]
  kChTerrainClass,  ///< categorical id (0 dirt, 1 sand, 2 grass, 3 mud, 4 rock, 5 water); never interpolated
  kChannelCount
};

/// Canonical channel of a state component / control.
constexpr ChannelId StateChannel(vehicle::StateIndex i) { return static_cast<ChannelId>(static_cast<int>(i)); }
constexpr ChannelId ControlChannel(vehicle::ControlIndex i) {
  return static_cast<ChannelId>(kChThrottle + static_cast<int>(i));
}
static_assert(StateChannel(vehicle::kSteer) == kChSteer && StateChannel(vehicle::kPitchRate) == kChPitchRate &&
                  static_cast<int>(kChPitchRate) + 1 == vehicle::kStateSize,
              "the state channels follow vehicle::StateIndex");
static_assert(ControlChannel(vehicle::kBrakeCommand) == kChBrakeCmd &&
                  ControlChannel(vehicle::kSteerCommand) == kChSteerCmd,
              "the control channels follow vehicle::ControlIndex");

/// Physical dimension of a channel or unit. Canonical units: s, m, rad, m/s, rad/s, 1 (SI), except
/// steer [deg], steer_rate [deg/s] and rpm [RPM], which keep the vehicle's CAN units.
enum class Dimension { kTime, kLength, kAngle, kVelocity, kAngularVelocity, kDimensionless, kPressure, kCategory };

/// How a channel is resampled: linear interpolation between the two neighbouring samples, the
/// previous sample (zero-order hold), or the nearest sample.
enum class Interpolation { kLinear, kPrevious, kNearest };

struct ChannelInfo {
  const char* name;         ///< canonical name (YAML key, report name)
  const char* unit;         ///< canonical unit
  Dimension dimension;
  Interpolation interpolation;  ///< default resampling
  const char* description;
};

/// The table, indexed by ChannelId.
const std::array<ChannelInfo, kChannelCount>& ChannelTable();
inline const ChannelInfo& Info(ChannelId c) { return ChannelTable()[static_cast<size_t>(c)]; }
inline const char* ChannelName(ChannelId c) { return Info(c).name; }
/// Channel of a canonical name ("v_x", "rpm", ...); nullopt if there is none.
std::optional<ChannelId> FindChannel(std::string_view name);
/// Parses a comma-separated list of channel names.
/// @throws std::invalid_argument naming the first unknown name.
std::vector<ChannelId> ParseChannelList(std::string_view names);

/// The channels the paper's hybrid model reads: the 16 states, the 3 controls and eta (22).
std::vector<ChannelId> ModelChannels();

/// A unit a column mapping may name. `to_si` converts a value in this unit to the dimension's SI
/// unit (rad, m, s, m/s, rad/s, Pa, 1): si = value * to_si.
struct Unit {
  const char* name;
  Dimension dimension;
  double to_si;
};
/// Looks a unit up by name, case-insensitively, with aliases ("km/h" = "kph", "%" = "percent",
/// "deg" = "degree", "RPM" = "rev/min", ...); nullopt if unknown. docs/datasets.md lists them.
std::optional<Unit> FindUnit(std::string_view name);
/// Every unit name FindUnit knows, for messages.
std::string KnownUnits();

}  // namespace beliefdrive::learn
