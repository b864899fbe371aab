// The paper's parametric RZR model ("Specific Hybrid Dynamics"): delay models, force model f^,
// body transform h and suspension, written once for any scalar (DESIGN.md 2.1).
//
// Two scalar parameters: S for quantities that may carry derivatives (the state and everything
// computed from it) and P for inputs that never do (fit constants, controls, terrain, learned
// terms). For plain evaluation S = P (double, float, xsimd batch, torch::Tensor); for Jacobians
// S = math::Dual<P, N> (see jacobians.h). Value branches use math::select, never `if`.
// Equation-to-function map and every interpretation: docs/vehicle-model.md.
#pragma once

#include <array>
#include <tuple>

#include "beliefdrive/math/scalar.h"
#include "beliefdrive/vehicle/params.h"
#include "beliefdrive/vehicle/state.h"

namespace beliefdrive::vehicle {

/// Run-time switches of the model (not fit constants).
struct ModelOptions {
  double dt = 0.02;             ///< Euler step [s]; also sets the brake damper threshold
  bool learned_engine = false;  ///< de/dt from LearnedTerms::rpm_rate instead of the parametric lag
  bool learned_steer = false;   ///< steering term from LearnedTerms::steer_accel instead of -c d(delta)/dt
  bool operator==(const ModelOptions&) const = default;
};

/// What the vehicle sees of the terrain at this state (from the perceived map at run time, from the
/// logged map during training). Normals are unit vectors rotated into the yaw-aligned body frame
/// (x forward, y left, z up; roll and pitch are not removed: an uphill ahead has eta_x < 0).
template <class P>
struct TerrainInputs {
  Vec3<P> normal;                              ///< eta: the four wheels' normals averaged
  std::array<P, kWheelCount> ground_z;         ///< z~_w: map elevation under each wheel [m]
  std::array<Vec3<P>, kWheelCount> wheel_normal;  ///< per-wheel normals, same frame

  /// Flat ground at height z.
  static TerrainInputs Flat(const P& like, double z = 0.0) {
    TerrainInputs t;
    t.normal = {math::constant(like, 0.0), math::constant(like, 0.0), math::constant(like, 1.0)};
    for (int w = 0; w < kWheelCount; ++w) {
      t.ground_z[w] = math::constant(like, z);
      t.wheel_normal[w] = t.normal;
    }
    return t;
  }
};

/// Outputs of the learned networks that enter the dynamics (all zero for the parametric model).
template <class P>
struct LearnedTerms {
  Forces<P> force;              ///< zeta_mu in force space, added to f^ (eq. general_hybrid_mean_update)
  std::array<P, 6> derivative;  ///< direct compensation of d/dt (p_x, p_y, yaw, v_x, v_y, yaw_rate) ("D" variant)
  P rpm_rate;                   ///< zeta_e [RPM/s], used when ModelOptions::learned_engine
  P steer_accel;                ///< zeta_delta [deg/s^2], used when ModelOptions::learned_steer

  static LearnedTerms Zero(const P& like) {
    LearnedTerms l;
    const P z = math::constant(like, 0.0);
    l.force.fill(z);
    l.derivative.fill(z);
    l.rpm_rate = z;
    l.steer_accel = z;
    return l;
  }
};

/// gamma(a; c) = tanh(c0 a + c1 a^2) c2: a smooth maximum rate (brake and steering delays).
template <class S, class P>
S Gamma(const S& a, const P& c0, const P& c1, const P& c2) {
  return math::tanh(c0 * a + c1 * (a * a)) * c2;
}

/// delta~ = delta / c_delta: CAN steering units to wheel angle [rad].
template <class S, class P>
S WheelAngle(const Params<P>& p, const S& steer_can) {
  return steer_can / p.steer_can_per_rad;
}

/// sin and cos of the state's angles, which the model's functions take. The belief step evaluates
/// them once per step and hands the same values to the terrain query, f^, the body transform, the
/// suspension, the partials and the closed-loop A: evaluated by each function, they were repeated
/// 17 times a step for 6 angles, since GCC merges them only within one inlined body
/// (docs/performance.md, "2026-12-24 (4)").
template <class S>
struct StateTrig {
  S sin_yaw, cos_yaw;
  S sin_roll, cos_roll;
  S sin_pitch, cos_pitch;
  S wheel_angle;           ///< delta~ = delta / c_delta [rad]
  S sin_wheel, cos_wheel;  ///< of wheel_angle
};

/// The trigonometry of x.
template <class S, class P>
inline StateTrig<S> StateTrigOf(const Params<P>& p, const State<S>& x) {
  StateTrig<S> t;
  std::tie(t.sin_yaw, t.cos_yaw) = math::sincos(x[kYaw]);
  std::tie(t.sin_roll, t.cos_roll) = math::sincos(x[kRoll]);
  std::tie(t.sin_pitch, t.cos_pitch) = math::sincos(x[kPitch]);
  t.wheel_angle = WheelAngle(p, x[kSteer]);
  std::tie(t.sin_wheel, t.cos_wheel) = math::sincos(t.wheel_angle);
  return t;
}

/// Rates of the delay states: db/dt, de/dt, d^2 delta/dt^2.
template <class S>
struct DelayRates {
  S brake_rate;   ///< [1/s]
  S rpm_rate;     ///< [RPM/s]
  S steer_accel;  ///< [deg/s^2]
};

/// Delay models. Brake: gamma with separate rise (b <= u_b) and fall constants. Steering: the
/// paper's second-order system, gamma(delta - u_can) plus the learned term, whose parametric default
/// is viscous damping. Engine: the learned zeta_e(v_x, u_t) or, by default, a first-order lag to a
/// target RPM that rises with throttle and forward speed (CVT), capped at rpm_max.
template <class S, class P>
DelayRates<S> DelayDerivatives(const Params<P>& p, const ModelOptions& opt, const State<S>& x, const Controls<P>& u,
                               const LearnedTerms<P>& learned) {
  DelayRates<S> r;
  const S brake_error = x[kBrake] - u[kBrakeCommand];
  const S zero = math::constant(brake_error, 0.0);
  r.brake_rate = math::select(math::less_equal(brake_error, zero),
                              Gamma(brake_error, p.brake_rise_c0, p.brake_rise_c1, p.brake_rise_c2),
                              Gamma(brake_error, p.brake_fall_c0, p.brake_fall_c1, p.brake_fall_c2));
  if (opt.learned_engine) {
    r.rpm_rate = zero + learned.rpm_rate;
  } else {
    const S target = math::min(math::max(x[kVx], zero) * p.rpm_speed_gain + (p.rpm_idle + p.rpm_throttle_gain * u[kThrottle]),
                               zero + p.rpm_max);
    r.rpm_rate = (target - x[kRpm]) / p.rpm_time_constant;
  }
  const S steer_error = x[kSteer] - u[kSteerCommand] * p.steer_command_can;
  const S restoring = Gamma(steer_error, p.steer_gamma_c0, p.steer_gamma_c1, p.steer_gamma_c2);
  r.steer_accel = opt.learned_steer ? restoring + learned.steer_accel : restoring - x[kSteerRate] * p.steer_damping;
  return r;
}

/// P(e) P(u_t): engine torque surface, e in kRPM [N].
template <class S, class P>
S EngineForce(const Params<P>& p, const S& rpm, const P& throttle) {
  const S e = rpm * math::constant(p.mass, 1e-3);
  const S poly_e = p.engine_poly_c0 + e * p.engine_poly_c1 + (e * e) * p.engine_poly_c2;
  const P poly_u = p.throttle_poly_c0 + throttle * p.throttle_poly_c1 + (throttle * throttle) * p.throttle_poly_c2;
  return poly_e * poly_u;
}

/// P~(b; v_x): brake force with the sign of v_x [N]. Above the speed that one Euler step at this
/// brake force would remove (times brake_stiffness >= 1) it is the full force sign(v_x) B(b); below,
/// it is the linear damper B v_x / v_threshold, which meets the full force continuously and brings
/// v_x towards zero without changing its sign within one step (the paper's "damps instead of
/// reversing v_x").
template <class S, class P>
S BrakeForce(const Params<P>& p, const ModelOptions& opt, const S& brake, const S& vx, const S& cos_wheel_angle) {
  const S magnitude = p.brake_poly_c0 + brake * p.brake_poly_c1 + (brake * brake) * p.brake_poly_c2;
  const S one = math::constant(vx, 1.0);
  // Speed change of one step at full brake force: (1 + cos delta~) B dt / m (transform h).
  const S step_speed = (one + cos_wheel_angle) * magnitude * (math::constant(p.mass, opt.dt) / p.mass);
  const S threshold = math::max(step_speed * p.brake_stiffness, math::constant(vx, 1e-6));
  return math::select(math::less(threshold, math::abs(vx)), math::sign(vx) * magnitude, magnitude * (vx / threshold));
}

/// The transcendental terms of the force model at x: what f^ is built from and what its
/// written-out linearisation (vehicle/jacobians.h) reuses, so that the belief step evaluates each
/// of them once (evaluated twice, they cost the rollout ~3 %: docs/performance.md, "2026-12-24 (3)").
template <class S>
struct ForceModelTerms {
  S rolling_sign;               ///< tanh(v_x / v_scale): the rolling resistance's smooth Coulomb sign
  S slip_speed;                 ///< max(v_x, v_min) [m/s], what the slip ratios divide by
  S slip_ratio_front;           ///< (v_y + yaw_rate c_F) / slip_speed
  std::array<S, 2> saturation;  ///< tanh(c_B alpha) of the slip angles alpha_F, alpha_R
  std::array<S, 2> sin_tire;    ///< sin(c_C tanh(c_B alpha)), front and rear
  S cos_tire_front;             ///< cos(c_C tanh(c_B alpha_F))
  StateTrig<S> trig;            ///< of x (with the wheel angle delta~), as given to ParametricForceTerms
};

/// The terms at x. Slip angles (DESIGN.md 4): alpha_F with the front lever arm c_F and the steering
/// angle, alpha_R with the rear lever arm c_R, over v_x floored at slip_min_speed. (Declared inline,
/// like BodyTransform, Suspension and WheelQueryPoints, the functions that take sin/cos of the
/// state's angles: GCC's limit for inline functions then lets it inline them into the rollout
/// kernel, where it evaluates each angle's sin/cos once.)
template <class S, class P>
inline ForceModelTerms<S> ParametricForceTerms(const Params<P>& p, const State<S>& x, const StateTrig<S>& trig) {
  ForceModelTerms<S> t;
  t.trig = trig;
  t.rolling_sign = math::tanh(x[kVx] / p.rolling_speed_scale);
  t.slip_speed = math::max(x[kVx], math::constant(x[kVx], 0.0) + p.slip_min_speed);
  t.slip_ratio_front = (x[kVy] + x[kYawRate] * p.slip_arm_front) / t.slip_speed;
  const std::array<S, 2> slip = {math::atan(t.slip_ratio_front) - trig.wheel_angle,
                                 math::atan((x[kVy] - x[kYawRate] * p.slip_arm_rear) / t.slip_speed)};
  for (int a = 0; a < 2; ++a) t.saturation[a] = math::tanh(slip[a] * p.tire_b);
  const auto [sf, cf] = math::sincos(t.saturation[0] * p.tire_c);
  t.sin_tire = {sf, math::sin(t.saturation[1] * p.tire_c)};
  t.cos_tire_front = cf;
  return t;
}

/// The same with the state's trigonometry evaluated here.
template <class S, class P>
inline ForceModelTerms<S> ParametricForceTerms(const Params<P>& p, const State<S>& x) {
  return ParametricForceTerms(p, x, StateTrigOf(p, x));
}

/// f^ from its terms: F_x = (P(e) P(u_t) - P~(b; v_x) - beta(v_x)) eta_z with the rolling
/// resistance beta = tanh(v_x / v_scale) c_coulomb + v_x c_viscous; the Pacejka-like lateral force
/// c_D sin(c_C tanh(c_B alpha)) eta_z of each axle; F_r = (v_x / L) delta~ c_r,g - yaw_rate c_r,d.
template <class S, class P>
inline Forces<S> ParametricForcesFromTerms(const Params<P>& p, const ModelOptions& opt, const State<S>& x,
                                           const Controls<P>& u, const TerrainInputs<P>& terrain,
                                           const ForceModelTerms<S>& t) {
  const P eta_z = terrain.normal[2];
  Forces<S> f;
  f[kFx] = (EngineForce(p, x[kRpm], u[kThrottle]) - BrakeForce(p, opt, x[kBrake], x[kVx], t.trig.cos_wheel) -
            (t.rolling_sign * p.rolling_coulomb + x[kVx] * p.rolling_viscous)) * eta_z;
  f[kFyFront] = t.sin_tire[0] * (p.tire_d * eta_z);
  f[kFyRear] = t.sin_tire[1] * (p.tire_d * eta_z);
  f[kFr] = (x[kVx] / p.wheel_base) * t.trig.wheel_angle * p.yaw_gain - x[kYawRate] * p.yaw_damping;
  return f;
}

/// The parametric force model f^ = [F_x, F_yf, F_yb, F_r] (eqs. x_front_force .. yaw_rate_force),
/// with x's trigonometry already evaluated (`trig` is StateTrigOf(p, x)).
template <class S, class P>
Forces<S> ParametricForces(const Params<P>& p, const ModelOptions& opt, const State<S>& x, const Controls<P>& u,
                           const TerrainInputs<P>& terrain, const StateTrig<S>& trig) {
  return ParametricForcesFromTerms(p, opt, x, u, terrain, ParametricForceTerms(p, x, trig));
}
template <class S, class P>
Forces<S> ParametricForces(const Params<P>& p, const ModelOptions& opt, const State<S>& x, const Controls<P>& u,
                           const TerrainInputs<P>& terrain) {
  return ParametricForces(p, opt, x, u, terrain, StateTrigOf(p, x));
}

/// The body transform h (eq. hybrid_transform): d/dt of (p_x, p_y, yaw, v_x, v_y, yaw_rate) from
/// the forces. Drag uses v |v| so that it opposes motion in reverse too. Yaw follows the paper's
/// psi-dot = F_r: the yaw rate over the step is F_r (which feeds back the previous yaw rate through
/// c_r,d), so d(yaw)/dt = F_r and the yaw-rate state is set to F_r by the Euler step
/// (d(yaw_rate)/dt = (F_r - yaw_rate) / dt). This keeps yaw's dependence on v_x and delta in A and
/// G (docs/vehicle-model.md, decision 4).
template <class S, class P>
inline std::array<S, 6> BodyTransform(const Params<P>& p, const State<S>& x, const Forces<S>& f,
                                      const TerrainInputs<P>& terrain, double dt, const StateTrig<S>& trig) {
  const S &s = trig.sin_wheel, &c = trig.cos_wheel;
  const S &sy = trig.sin_yaw, &cy = trig.cos_yaw;
  const S one = math::constant(c, 1.0);
  std::array<S, 6> d;
  d[kPx] = cy * x[kVx] - sy * x[kVy];
  d[kPy] = sy * x[kVx] + cy * x[kVy];
  d[kYaw] = f[kFr];
  d[kVx] = ((one + c) * f[kFx] - f[kFyFront] * s) / p.mass - math::signed_square(x[kVx]) * p.drag_x -
           p.gravity_x * terrain.normal[0] + x[kVy] * x[kYawRate];
  d[kVy] = (f[kFyRear] + c * f[kFyFront] + f[kFx] * s) / p.mass - math::signed_square(x[kVy]) * p.drag_y -
           p.gravity_y * terrain.normal[1] - x[kVx] * x[kYawRate];
  d[kYawRate] = (f[kFr] - x[kYawRate]) * math::constant(p.mass, 1.0 / dt);
  return d;
}

template <class S, class P>
std::array<S, 6> BodyTransform(const Params<P>& p, const State<S>& x, const Forces<S>& f,
                               const TerrainInputs<P>& terrain, double dt) {
  return BodyTransform(p, x, f, terrain, dt, StateTrigOf(p, x));
}

/// Wheel contact points in the body frame: (x_w, y_w) = (+/-cg_to_front|rear, +/-half_track).
template <class P>
std::array<std::array<P, 2>, kWheelCount> WheelOffsets(const Params<P>& p) {
  return {{{p.cg_to_front, p.half_track}, {p.cg_to_front, -p.half_track},
           {-p.cg_to_rear, p.half_track}, {-p.cg_to_rear, -p.half_track}}};
}

/// Suspension quantities per wheel.
template <class S>
struct SuspensionState {
  std::array<S, kWheelCount> contact_z;   ///< z_w: world height of the wheel bottom [m]
  std::array<S, kWheelCount> contact_vz;  ///< dz_w/dt [m/s]
  std::array<S, kWheelCount> ground_rate; ///< h-dot: rate of the ground under the wheel [m/s]
  std::array<S, kWheelCount> force_up;    ///< F_w,u (eq. suspension_spring) [N]
};

/// The spring-damper of each wheel on the elevation map (eq. suspension_spring). The body point
/// (x_w, y_w, 0) is rotated by pitch and roll (R_y(theta) R_x(phi)) to get z_w.
template <class S, class P>
inline SuspensionState<S> Suspension(const Params<P>& p, const State<S>& x, const TerrainInputs<P>& terrain,
                                     const StateTrig<S>& trig) {
  SuspensionState<S> out;
  const S &sr = trig.sin_roll, &cr = trig.cos_roll;
  const S &sp = trig.sin_pitch, &cp = trig.cos_pitch;
  const S &sw = trig.sin_wheel, &cw = trig.cos_wheel;
  const auto offsets = WheelOffsets(p);
  for (int w = 0; w < kWheelCount; ++w) {
    const P xw = offsets[w][0], yw = offsets[w][1];
    out.contact_z[w] = x[kPz] - sp * xw + (cp * sr) * yw;
    out.contact_vz[w] = x[kVz] - (cp * x[kPitchRate]) * xw + (cp * cr * x[kRollRate] - sp * sr * x[kPitchRate]) * yw;
    const Vec3<P>& n = terrain.wheel_normal[w];
    const bool front = w == kFrontLeft || w == kFrontRight;
    // h-dot = -v_x cos(delta~) eta_x - v_x sin(delta~) eta_y (front wheels steer; rear: delta~ = 0).
    out.ground_rate[w] = front ? -(x[kVx] * cw) * n[0] - (x[kVx] * sw) * n[1] : -x[kVx] * n[0];
    out.force_up[w] = -(out.contact_z[w] - terrain.ground_z[w]) * p.spring_k -
                      (out.contact_vz[w] - out.ground_rate[w]) * p.damper_c;
  }
  return out;
}

template <class S, class P>
SuspensionState<S> Suspension(const Params<P>& p, const State<S>& x, const TerrainInputs<P>& terrain) {
  return Suspension(p, x, terrain, StateTrigOf(p, x));
}

/// Wheel-frame forces for the cost function: up (F_w,u), front (F_w,f) and side (F_w,s) [N].
template <class S>
struct WheelForces {
  std::array<S, kWheelCount> up, front, side;
};

template <class S, class P>
WheelForces<S> ComputeWheelForces(const Params<P>& /*p*/, const State<S>& x, const TerrainInputs<P>& terrain,
                                  const SuspensionState<S>& susp, const StateTrig<S>& trig) {
  WheelForces<S> out;
  // The front wheels at the wheel angle, the rear ones straight (cos 0 = 1, sin 0 = 0 exactly).
  const S &s_front = trig.sin_wheel, &c_front = trig.cos_wheel;
  const S zero = math::constant(s_front, 0.0), one = math::constant(s_front, 1.0);
  for (int w = 0; w < kWheelCount; ++w) {
    const bool front = w == kFrontLeft || w == kFrontRight;
    const S& c = front ? c_front : one;
    const S& s = front ? s_front : zero;
    const Vec3<P>& n = terrain.wheel_normal[w];
    const S scale = susp.force_up[w] / n[2];
    out.up[w] = susp.force_up[w];
    out.front[w] = scale * (c * n[0] + s * n[1] - x[kPitch] * n[2]);
    out.side[w] = scale * (-s * n[0] + c * n[1] + x[kRoll] * n[2]);
  }
  return out;
}

template <class S, class P>
WheelForces<S> ComputeWheelForces(const Params<P>& p, const State<S>& x, const TerrainInputs<P>& terrain,
                                  const SuspensionState<S>& susp) {
  return ComputeWheelForces(p, x, terrain, susp, StateTrigOf(p, x));
}

/// d/dt of (p_z, roll, pitch, v_z, roll_rate, pitch_rate): wheel forces averaged over the wheels,
/// second order, no gravity (DESIGN.md 4).
template <class S, class P>
std::array<S, 6> SuspensionDerivative(const Params<P>& p, const State<S>& x, const SuspensionState<S>& susp) {
  const auto offsets = WheelOffsets(p);
  S heave = susp.force_up[0], roll = susp.force_up[0] * offsets[0][1], pitch = -susp.force_up[0] * offsets[0][0];
  for (int w = 1; w < kWheelCount; ++w) {
    heave = heave + susp.force_up[w];
    roll = roll + susp.force_up[w] * offsets[w][1];
    pitch = pitch - susp.force_up[w] * offsets[w][0];
  }
  const P quarter = math::constant(p.mass, 0.25);
  return {x[kVz], x[kRollRate], x[kPitchRate], heave * (quarter / p.sprung_mass), roll * (quarter / p.roll_inertia),
          pitch * (quarter / p.pitch_inertia)};
}

/// Rollover metric of the cost section: the smaller normalised side load [g]; 1 on flat ground at
/// rest, 0 at the tip-over point, negative beyond.
template <class S, class P>
S Rollover(const Params<P>& p, const State<S>& x) {
  const S wheel_angle = WheelAngle(p, x[kSteer]);
  const S lateral_accel = (x[kVx] * x[kVx]) * math::tan(wheel_angle) / p.wheel_base;
  const S cp = math::cos(x[kPitch]);
  const auto [sr, cr] = math::sincos(x[kRoll]);
  const S shift = (lateral_accel / p.gravity + cp * sr) * (p.cg_height / p.half_track);
  const S level = cp * cr;
  return math::min(level + shift, level - shift);
}

/// Everything one model evaluation produces.
template <class S>
struct Derivative {
  State<S> xdot;          ///< d/dt of the 16 states
  Forces<S> parametric;   ///< f^ (F'_t)
  Forces<S> total;        ///< F_t = F'_t + zeta_mu
  SuspensionState<S> suspension;
};

/// StateDerivative with the parametric forces f^(x, u, y) already evaluated (the learned step
/// needs them first, as network inputs): d/dt x = h(parametric + zeta_mu) plus delay and suspension.
template <class S, class P>
Derivative<S> StateDerivativeFromForces(const Params<P>& p, const ModelOptions& opt, const State<S>& x,
                                        const Controls<P>& u, const TerrainInputs<P>& terrain,
                                        const LearnedTerms<P>& learned, const Forces<S>& parametric,
                                        const StateTrig<S>& trig) {
  Derivative<S> out;
  out.parametric = parametric;
  for (int k = 0; k < kForceSize; ++k) out.total[k] = out.parametric[k] + learned.force[k];
  const auto body = BodyTransform(p, x, out.total, terrain, opt.dt, trig);
  for (int k = 0; k < 6; ++k) out.xdot[k] = body[k] + learned.derivative[k];
  const auto delay = DelayDerivatives(p, opt, x, u, learned);
  out.xdot[kBrake] = delay.brake_rate;
  out.xdot[kRpm] = delay.rpm_rate;
  out.xdot[kSteer] = x[kSteerRate];
  out.xdot[kSteerRate] = delay.steer_accel;
  out.suspension = Suspension(p, x, terrain, trig);
  const auto susp = SuspensionDerivative(p, x, out.suspension);
  for (int k = 0; k < 6; ++k) out.xdot[kPz + k] = susp[k];
  return out;
}

/// The full hybrid model: d/dt x = h(f^(x, u, y) + zeta_mu) plus delay and suspension models.
template <class S, class P>
Derivative<S> StateDerivative(const Params<P>& p, const ModelOptions& opt, const State<S>& x, const Controls<P>& u,
                              const TerrainInputs<P>& terrain, const LearnedTerms<P>& learned) {
  const StateTrig<S> trig = StateTrigOf(p, x);
  const ForceModelTerms<S> terms = ParametricForceTerms(p, x, trig);
  return StateDerivativeFromForces(p, opt, x, u, terrain, learned, ParametricForcesFromTerms(p, opt, x, u, terrain, terms),
                                   trig);
}

/// One forward-Euler step x+ = x + dt dx/dt (the paper integrates with forward Euler).
template <class S, class P>
State<S> Step(const Params<P>& p, const ModelOptions& opt, const State<S>& x, const Controls<P>& u,
              const TerrainInputs<P>& terrain, const LearnedTerms<P>& learned) {
  const auto d = StateDerivative(p, opt, x, u, terrain, learned);
  State<S> next;
  const S dt = math::constant(x[0], opt.dt);
  for (int k = 0; k < kStateSize; ++k) next[k] = x[k] + d.xdot[k] * dt;
  return next;
}

/// World positions (x, y, z) of the wheels' map query points: the contact point moved `ahead` metres
/// along the wheel's heading (the paper queries wheel maps at the front of the wheel; pass
/// p.wheel_radius), through the full 6-DOF pose from the suspension states.
template <class S, class P>
inline std::array<Vec3<S>, kWheelCount> WheelQueryPoints(const Params<P>& p, const State<S>& x, const P& ahead,
                                                         const StateTrig<S>& trig) {
  std::array<Vec3<S>, kWheelCount> out;
  const S &sy = trig.sin_yaw, &cy = trig.cos_yaw;
  const S &sr = trig.sin_roll, &cr = trig.cos_roll;
  const S &sp = trig.sin_pitch, &cp = trig.cos_pitch;
  const S &sw = trig.sin_wheel, &cw = trig.cos_wheel;
  const auto offsets = WheelOffsets(p);
  for (int w = 0; w < kWheelCount; ++w) {
    const bool front = w == kFrontLeft || w == kFrontRight;
    const S bx = offsets[w][0] + (front ? cw * ahead : math::constant(cy, 0.0) + ahead);
    const S by = offsets[w][1] + (front ? sw * ahead : math::constant(cy, 0.0));
    // R = R_z(yaw) R_y(pitch) R_x(roll) applied to (bx, by, 0).
    const S rx = cp * bx + (sp * sr) * by;
    const S ry = cr * by;
    const S rz = -sp * bx + (cp * sr) * by;
    out[w] = {x[kPx] + cy * rx - sy * ry, x[kPy] + sy * rx + cy * ry, x[kPz] + rz};
  }
  return out;
}

template <class S, class P>
std::array<Vec3<S>, kWheelCount> WheelQueryPoints(const Params<P>& p, const State<S>& x, const P& ahead) {
  return WheelQueryPoints(p, x, ahead, StateTrigOf(p, x));
}

}  // namespace beliefdrive::vehicle
