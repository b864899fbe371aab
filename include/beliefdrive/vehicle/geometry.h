// The RZR's geometry, mass and limits (DESIGN.md 4: a Polaris RZR S4 1000 with crew and
// sensors), defined once. Every other place takes its default from here: vehicle::Params
// (DefaultParams), the simulator's PlantParams, DriverOptions and SensorOptions, the world
// generator's open-terrain speed (kWorldSpeedLimit) and the built-in simulator column mapping
// (brake full scale). Changing a value here changes all of them together.
#pragma once

namespace beliefdrive::vehicle::geometry {

// --- mass and geometry ---
inline constexpr double kMass = 1450.0;        ///< total with crew and sensors [kg]
inline constexpr double kWheelBase = 2.981;    ///< front to rear axle [m]
inline constexpr double kCgToFront = 1.40;     ///< CG to front axle [m]
inline constexpr double kCgToRear = 1.581;     ///< CG to rear axle [m] (kWheelBase - kCgToFront)
inline constexpr double kHalfTrack = 0.737;    ///< lateral CG-to-wheel distance; track = 2 x this [m]
inline constexpr double kWheelRadius = 0.32;   ///< [m]
inline constexpr double kCgHeight = 0.60;      ///< CG above the contact plane at rest [m]

// --- steering ---
inline constexpr double kMaxSteerRad = 0.55;        ///< front wheel angle at |steering command| = 1 [rad]
inline constexpr double kSteerCommandCan = 360.0;   ///< CAN steering angle at |command| = 1 [steering-wheel deg]
inline constexpr double kSteerCanPerRad = kSteerCommandCan / kMaxSteerRad;  ///< CAN units per rad of wheel angle

// --- limits ---
inline constexpr double kSpeedLimit = 13.4;            ///< speed limiter [m/s]
inline constexpr double kBrakeFullScaleKpa = 8000.0;   ///< CAN brake line pressure at normalised brake 1 [kPa]

static_assert(kCgToFront + kCgToRear - kWheelBase < 1e-12 && kWheelBase - kCgToFront - kCgToRear < 1e-12,
              "the CG splits the wheel base");

}  // namespace beliefdrive::vehicle::geometry
