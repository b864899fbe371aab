// Every fit constant of the parametric RZR model, in one struct (see docs/vehicle-model.md for the
// equation each one appears in). Params<T> is templated so the learn module can hold trainable
// tensors; DefaultParams() gives the documented defaults in double.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "beliefdrive/math/scalar.h"

namespace beliefdrive::vehicle {

template <class T>
struct Params {
  // --- geometry and mass (DESIGN.md 4) ---
  T mass;              ///< m [kg], vehicle with crew and sensors
  T wheel_base;        ///< c_L in F_r and c_l in the rollover metric [m]
  T cg_to_front;       ///< CG to front axle, used in alpha_F [m]
  T cg_to_rear;        ///< CG to rear axle (c_R), used in alpha_R [m]
  T half_track;        ///< lateral CG-to-wheel distance c_cg,y; track width c_w = 2 half_track [m]
  T cg_height;         ///< c_h, CG height above the contact plane [m]
  T wheel_radius;      ///< [m]; wheel maps are queried this far ahead of the wheel centre
  T gravity;           ///< c_g [m/s^2]
  // --- steering delay: ddelta = learned_or_damping + gamma(delta - u_can; c_delta) ---
  T steer_can_per_rad;  ///< c_delta: CAN steering units per rad of wheel angle (delta~ = delta / c_delta)
  T steer_command_can;  ///< CAN steering angle commanded by u_delta = 1 [deg]
  T steer_gamma_c0;     ///< gamma c[0] [1/deg]
  T steer_gamma_c1;     ///< gamma c[1] [1/deg^2]
  T steer_gamma_c2;     ///< gamma c[2]: maximum steering acceleration, negative (restoring) [deg/s^2]
  T steer_damping;      ///< parametric default of the learned term: -steer_damping * ddelta/dt [1/s]
  // --- brake delay: db/dt = gamma(b - u_b; c_b+) when b <= u_b (rising), else gamma(.; c_b-) ---
  T brake_rise_c0, brake_rise_c1, brake_rise_c2;  ///< c_b+ (c2 < 0: max rise rate) [1, 1, 1/s]
  T brake_fall_c0, brake_fall_c1, brake_fall_c2;  ///< c_b- (c2 < 0: max fall rate) [1, 1, 1/s]
  // --- engine delay, parametric default for zeta_e: de/dt = (e_target - e) / tau ---
  T rpm_idle;           ///< [RPM]
  T rpm_max;            ///< [RPM]
  T rpm_throttle_gain;  ///< target RPM added at full throttle [RPM]
  T rpm_speed_gain;     ///< target RPM added per m/s of forward speed (CVT) [RPM s/m]
  T rpm_time_constant;  ///< tau [s]
  // --- longitudinal force F_x = (P(e) P(u_t) - P~(b; v_x) - beta(v_x)) eta_z ---
  T engine_poly_c0, engine_poly_c1, engine_poly_c2;      ///< P(e), e in kRPM [1, 1/kRPM, 1/kRPM^2]
  T throttle_poly_c0, throttle_poly_c1, throttle_poly_c2;  ///< P(u_t) [N]
  T brake_poly_c0, brake_poly_c1, brake_poly_c2;         ///< P~ magnitude at pressure b [N]
  T brake_stiffness;     ///< >= 1: below |v_x| = brake_stiffness * (speed one step of full brake removes), P~ becomes a damper
  T rolling_coulomb;     ///< beta(v) = rolling_coulomb tanh(v / rolling_speed_scale) + rolling_viscous v [N]
  T rolling_speed_scale; ///< [m/s]
  T rolling_viscous;     ///< [N s/m]
  // --- lateral tyre forces F_y = c_D sin(c_C tanh(c_B alpha)) eta_z ---
  T tire_b;             ///< c_B [1/rad]
  T tire_c;             ///< c_C [1]
  T tire_d;             ///< c_D [N]; negative so that the force opposes the slip angle
  T slip_min_speed;     ///< c_max: slip angles use max(c_max, v_x) in the denominator [m/s]
  /// c_F, c_R: the lever arms of the yaw rate in the slip angles alpha_F, alpha_R [m]. Learned in
  /// the paper, so kept apart from the geometry (cg_to_front/rear place the wheels on the map);
  /// both default to the geometry's values.
  T slip_arm_front;
  T slip_arm_rear;
  // --- yaw: yaw rate psi-dot = F_r = (v_x / c_L) delta~ c_r - c_rd psi-dot_prev ---
  T yaw_gain;           ///< c_r [1]
  T yaw_damping;        ///< c_rd [1], |c_rd| < 1
  // --- body transform h ---
  T drag_x;             ///< c_x,d in -c_x,d v_x |v_x| [1/m]
  T drag_y;             ///< c_y,d [1/m]
  T gravity_x;          ///< c_x,g in -c_x,g eta_x [m/s^2]; -g: eta_x < 0 uphill decelerates
  T gravity_y;          ///< c_y,g [m/s^2]
  // --- suspension (per wheel spring-damper on the elevation map; no gravity) ---
  T spring_k;           ///< c_k [N/m]
  T damper_c;           ///< c_k-dot [N s/m]
  T sprung_mass;        ///< c_w,m [kg] (not the vehicle mass)
  T roll_inertia;       ///< c_I_xx [kg m^2] (hand-tuned, acts on wheel-averaged moments)
  T pitch_inertia;      ///< c_I_yy [kg m^2]
};

/// Calls f(name, field) for every field, in declaration order: the single list used by the YAML
/// loader/saver, conversions and (in the learn module) trainable-parameter registration.
template <class P, class F>
void ForEachParam(P& p, F&& f) {
  f("mass", p.mass); f("wheel_base", p.wheel_base); f("cg_to_front", p.cg_to_front);
  f("cg_to_rear", p.cg_to_rear); f("half_track", p.half_track); f("cg_height", p.cg_height);
  f("wheel_radius", p.wheel_radius); f("gravity", p.gravity);
  f("steer_can_per_rad", p.steer_can_per_rad); f("steer_command_can", p.steer_command_can);
  f("steer_gamma_c0", p.steer_gamma_c0); f("steer_gamma_c1", p.steer_gamma_c1);
  f("steer_gamma_c2", p.steer_gamma_c2); f("steer_damping", p.steer_damping);
  f("brake_rise_c0", p.brake_rise_c0); f("brake_rise_c1", p.brake_rise_c1); f("brake_rise_c2", p.brake_rise_c2);
  f("brake_fall_c0", p.brake_fall_c0); f("brake_fall_c1", p.brake_fall_c1); f("brake_fall_c2", p.brake_fall_c2);
  f("rpm_idle", p.rpm_idle); f("rpm_max", p.rpm_max); f("rpm_throttle_gain", p.rpm_throttle_gain);
  f("rpm_speed_gain", p.rpm_speed_gain); f("rpm_time_constant", p.rpm_time_constant);
  f("engine_poly_c0", p.engine_poly_c0); f("engine_poly_c1", p.engine_poly_c1); f("engine_poly_c2", p.engine_poly_c2);
  f("throttle_poly_c0", p.throttle_poly_c0); f("throttle_poly_c1", p.throttle_poly_c1);
  f("throttle_poly_c2", p.throttle_poly_c2);
  f("brake_poly_c0", p.brake_poly_c0); f("brake_poly_c1", p.brake_poly_c1); f("brake_poly_c2", p.brake_poly_c2);
  f("brake_stiffness", p.brake_stiffness); f("rolling_coulomb", p.rolling_coulomb);
  f("rolling_speed_scale", p.rolling_speed_scale); f("rolling_viscous", p.rolling_viscous);
  f("tire_b", p.tire_b); f("tire_c", p.tire_c); f("tire_d", p.tire_d); f("slip_min_speed", p.slip_min_speed);
  f("slip_arm_front", p.slip_arm_front); f("slip_arm_rear", p.slip_arm_rear);
  f("yaw_gain", p.yaw_gain); f("yaw_damping", p.yaw_damping);
  f("drag_x", p.drag_x); f("drag_y", p.drag_y); f("gravity_x", p.gravity_x); f("gravity_y", p.gravity_y);
  f("spring_k", p.spring_k); f("damper_c", p.damper_c); f("sprung_mass", p.sprung_mass);
  f("roll_inertia", p.roll_inertia); f("pitch_inertia", p.pitch_inertia);
}

/// The documented defaults (docs/vehicle-model.md, "Default constants").
Params<double> DefaultParams();

/// Params<double> converted to scalar T, each value broadcast like `like` (e.g. a SIMD batch).
template <class T>
Params<T> ParamsAs(const Params<double>& src, const T& like) {
  Params<T> dst;
  Params<double> copy = src;
  // Walk both structs in lock step: collect the source values, then assign in the same order.
  std::vector<double> values;
  ForEachParam(copy, [&](std::string_view, double& v) { values.push_back(v); });
  size_t n = 0;
  ForEachParam(dst, [&](std::string_view, T& v) { v = math::constant(like, values[n++]); });
  return dst;
}

/// Number of fields in Params.
int ParamCount();

/// The interval a constant must lie in: ParamsValid checks it (strict: lo < v < hi, else
/// lo <= v <= hi; infinite ends are open), and training keeps every trainable constant inside it by
/// projection after each optimiser step (ProjectIntoBound). Constants without a bound are not listed.
struct ParamBound {
  std::string_view name;
  double lo;
  double hi;
  bool strict;
};
const std::vector<ParamBound>& ParamBounds();
/// nullptr when the constant has no bound.
const ParamBound* FindParamBound(std::string_view name);
/// The nearest value to v that the bound accepts; a strict end is approached to within
/// 1e-3 max(1, |end|), so that the result passes ParamsValid.
double ProjectIntoBound(const ParamBound& bound, double v);

/// Checks physical sanity (positive masses, lengths, time constants; finite values; signs the
/// model relies on). Returns false and writes the first problem, naming the field, to *error.
bool ParamsValid(const Params<double>& p, std::string* error);

/// Loads a YAML mapping of field names to numbers. Missing fields keep their default; an unknown
/// field, a non-number, a non-finite value or a failed ParamsValid() throws io::InputError naming
/// the file and the field. A top-level key `vehicle:` holding the mapping is also accepted.
Params<double> LoadParamsYaml(const std::string& path);
Params<double> ParseParamsYaml(const std::string& text, const std::string& source);
/// Every field with full precision, loadable by LoadParamsYaml.
std::string ParamsToYaml(const Params<double>& p);

}  // namespace beliefdrive::vehicle
