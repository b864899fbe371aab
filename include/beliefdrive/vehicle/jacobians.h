// Discrete-time Jacobians of the belief dynamics (paper, "Process Noise Learning"):
//   A = d x~_{t+1} / d x~_t = I + dt d h(f^) / d x~,  x~ = (p_x, p_y, yaw, v_x)
//   G = d x~_{t+1} / d pi   = dt d h(f^) / d pi,     pi = (b, delta, v_y, F_x) in the baseline
// computed exactly by evaluating the same templated model with forward-mode dual numbers.
// Derivatives are total: a state in pi moves the forces it feeds (e.g. b moves F_x through P~);
// a force in pi is an additive perturbation of that force (the learned compensation zeta_mu is
// held fixed, as the paper linearises the parametric dynamics).
#pragma once

#include <array>

#include "beliefdrive/math/dual.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::vehicle {

/// One noise input of pi: a state outside x~ or an entry of the force vector.
struct PiVariable {
  enum class Kind { kState, kForce };
  Kind kind;
  int index;  ///< StateIndex (not in x~) or ForceIndex
  bool operator==(const PiVariable&) const = default;
};

/// The paper's baseline pi = [b, delta, v_y, F_x].
inline constexpr std::array<PiVariable, 4> kBaselinePi = {{{PiVariable::Kind::kState, kBrake},
                                                          {PiVariable::Kind::kState, kSteer},
                                                          {PiVariable::Kind::kState, kVy},
                                                          {PiVariable::Kind::kForce, kFx}}};

/// "Large Q": every state outside x~ and every force.
inline constexpr std::array<PiVariable, 16> kAllPi = {{
    {PiVariable::Kind::kState, kVy}, {PiVariable::Kind::kState, kYawRate}, {PiVariable::Kind::kState, kBrake},
    {PiVariable::Kind::kState, kRpm}, {PiVariable::Kind::kState, kSteer}, {PiVariable::Kind::kState, kSteerRate},
    {PiVariable::Kind::kState, kPz}, {PiVariable::Kind::kState, kRoll}, {PiVariable::Kind::kState, kPitch},
    {PiVariable::Kind::kState, kVz}, {PiVariable::Kind::kState, kRollRate}, {PiVariable::Kind::kState, kPitchRate},
    {PiVariable::Kind::kForce, kFx}, {PiVariable::Kind::kForce, kFyFront}, {PiVariable::Kind::kForce, kFyRear},
    {PiVariable::Kind::kForce, kFr}}};

template <class T, int N>
using Mat = belief::SquareMat<T, static_cast<std::size_t>(N)>;  ///< row-major, M[row][col]

/// A (4 x 4) and G (4 x M), row-major, for the belief state x~ in BeliefIndex order.
template <class T, int M>
struct BeliefJacobians {
  Mat<T, kBeliefSize> A;
  std::array<std::array<T, M>, kBeliefSize> G;
  std::array<T, kBeliefSize> xdot;  ///< d x~/dt at the linearisation point (mean dynamics)
};

/// Computes A and G at (x, u, terrain, learned). Works for any scalar P (double, float, SIMD batch,
/// Tensor); the cost is one model evaluation in Dual<P, 4 + M>.
template <int M, class P>
BeliefJacobians<P, M> ComputeBeliefJacobians(const Params<P>& p, const ModelOptions& opt, const State<P>& x,
                                             const Controls<P>& u, const TerrainInputs<P>& terrain,
                                             const LearnedTerms<P>& learned, const std::array<PiVariable, M>& pi) {
  constexpr int kDirs = kBeliefSize + M;
  using D = math::Dual<P, kDirs>;
  State<D> xd;
  for (int k = 0; k < kStateSize; ++k) xd[k] = D(x[k]);
  for (int b = 0; b < kBeliefSize; ++b) xd[kBeliefStateIndex[b]] = D::Seed(x[kBeliefStateIndex[b]], b);
  for (int m = 0; m < M; ++m)
    if (pi[m].kind == PiVariable::Kind::kState) xd[pi[m].index] = D::Seed(x[pi[m].index], kBeliefSize + m);

  const StateTrig<D> trig = StateTrigOf(p, xd);  // once, for f^ and the body transform
  Forces<D> f = ParametricForces(p, opt, xd, u, terrain, trig);
  for (int k = 0; k < kForceSize; ++k) f[k] = f[k] + learned.force[k];
  for (int m = 0; m < M; ++m)
    if (pi[m].kind == PiVariable::Kind::kForce) f[pi[m].index] = f[pi[m].index] + D::Seed(math::constant(x[0], 0.0), kBeliefSize + m);
  const std::array<D, 6> body = BodyTransform(p, xd, f, terrain, opt.dt, trig);

  BeliefJacobians<P, M> J;
  const P dt = math::constant(x[0], opt.dt);
  const P zero = math::constant(x[0], 0.0);
  const P one = math::constant(x[0], 1.0);
  for (int r = 0; r < kBeliefSize; ++r) {
    const D& row = body[kBeliefStateIndex[r]];  // kBeliefStateIndex[r] < 6: a body-transform output
    J.xdot[r] = row.v + learned.derivative[kBeliefStateIndex[r]];
    for (int c = 0; c < kBeliefSize; ++c) J.A[r][c] = (r == c ? one : zero) + row.d[c] * dt;
    for (int m = 0; m < M; ++m) J.G[r][m] = row.d[kBeliefSize + m] * dt;
  }
  return J;
}

/// The states the belief rates depend on (the columns of BeliefRatePartials::state): the other
/// states enter none of d/dt (p_x, p_y, yaw, v_x) while the terrain inputs are given.
inline constexpr std::array<int, 7> kRatePartialStates = {kYaw, kVx, kVy, kYawRate, kBrake, kRpm, kSteer};

/// Column of `state_index` in BeliefRatePartials::state, or -1 where the rates do not depend on it.
constexpr int RatePartialColumn(int state_index) {
  for (int k = 0; k < static_cast<int>(kRatePartialStates.size()); ++k)
    if (kRatePartialStates[k] == state_index) return k;
  return -1;
}

/// Partial derivatives of the belief rates, d/dt of x~ = (p_x, p_y, yaw, v_x) = h(f^(x) + zeta_mu)
/// (BodyTransform of ParametricForces plus a fixed compensation), by the chain rule written out:
/// with respect to the states of kRatePartialStates and to an additive perturbation of each force.
template <class S>
struct BeliefRatePartials {
  std::array<std::array<S, kRatePartialStates.size()>, kBeliefSize> state;  ///< [row][kRatePartialStates column]
  std::array<std::array<S, kForceSize>, kBeliefSize> force;                 ///< [row][ForceIndex]

  /// d(rate of row r)/d pi: a force's column, a state's, or `zero` for a state no rate reads.
  const S& Wrt(int r, const PiVariable& pi, const S& zero) const {
    if (pi.kind == PiVariable::Kind::kForce) return force[r][pi.index];
    const int column = RatePartialColumn(pi.index);
    return column < 0 ? zero : state[r][column];
  }
};

/// The partials at (x, u, terrain) with the compensation `learned_force` added to f^: the derivative
/// that DualBeliefJacobians (learn/belief_step.h) takes with dual numbers, at a fraction of its
/// arithmetic (no six-wide dual through the transcendental functions). Every branch of the model
/// (brake full force or damper, threshold clamp, slip speed floor) is differentiated as the dual
/// numbers do it: the branch taken, with select semantics at ties (math::max keeps its first
/// argument). Works for any scalar (double, float, SIMD batch, Tensor). The tests hold it to the
/// dual-number derivative. `terms` are ParametricForceTerms(p, x), which the belief step has
/// already evaluated for f^: the tanh, atan and sin/cos of the force model are not evaluated again.
template <class S>
BeliefRatePartials<S> ComputeBeliefRatePartials(const Params<S>& p, const ModelOptions& opt, const State<S>& x,
                                                const Controls<S>& u, const TerrainInputs<S>& terrain,
                                                const Forces<S>& learned_force, const ForceModelTerms<S>& terms) {
  const S& vx = x[kVx];
  const S& vy = x[kVy];
  const S& w = x[kYawRate];
  const S zero = math::constant(vx, 0.0), one = math::constant(vx, 1.0);
  const S& wheel_angle = terms.trig.wheel_angle;
  const S dwa = one / p.steer_can_per_rad;  // d(wheel angle)/d(delta)
  const S &s = terms.trig.sin_wheel, &c = terms.trig.cos_wheel;
  const S &sy = terms.trig.sin_yaw, &cy = terms.trig.cos_yaw;
  const S& eta_z = terrain.normal[2];

  // F_x = (P(e) P(u) - P~(b; v_x) - beta(v_x)) eta_z.
  const S kilo = math::constant(vx, 1e-3);
  const S e = x[kRpm] * kilo;
  const S poly_e = p.engine_poly_c0 + e * p.engine_poly_c1 + (e * e) * p.engine_poly_c2;
  const S poly_u = p.throttle_poly_c0 + u[kThrottle] * p.throttle_poly_c1 + (u[kThrottle] * u[kThrottle]) * p.throttle_poly_c2;
  const S dengine_drpm = (p.engine_poly_c1 + (e + e) * p.engine_poly_c2) * poly_u * kilo;
  const S& b = x[kBrake];
  const S magnitude = p.brake_poly_c0 + b * p.brake_poly_c1 + (b * b) * p.brake_poly_c2;
  const S dmagnitude = p.brake_poly_c1 + (b + b) * p.brake_poly_c2;
  const S step_gain = math::constant(p.mass, opt.dt) / p.mass * p.brake_stiffness;  // threshold per (1 + cos) B
  const S raw_threshold = (one + c) * magnitude * step_gain;
  const S threshold_floor = math::constant(vx, 1e-6);
  const auto clamped = math::less(raw_threshold, threshold_floor);
  const S threshold = math::select(clamped, threshold_floor, raw_threshold);
  const S dthreshold_db = math::select(clamped, zero, (one + c) * dmagnitude * step_gain);
  const S dthreshold_dwa = math::select(clamped, zero, -s * magnitude * step_gain);
  const auto full = math::less(threshold, math::abs(vx));
  const S ratio = vx / threshold;  // the damper branch: B v_x / threshold
  const S brake_value = math::select(full, math::sign(vx) * magnitude, magnitude * ratio);
  const S dbrake_dvx = math::select(full, zero, magnitude / threshold);
  const S dbrake_db = math::select(full, math::sign(vx) * dmagnitude, dmagnitude * ratio - magnitude * ratio * dthreshold_db / threshold);
  const S dbrake_dwa = math::select(full, zero, -(magnitude * ratio) * dthreshold_dwa / threshold);
  const S& rolling_t = terms.rolling_sign;
  const S rolling = rolling_t * p.rolling_coulomb + vx * p.rolling_viscous;
  const S drolling = (one - rolling_t * rolling_t) * p.rolling_coulomb / p.rolling_speed_scale + p.rolling_viscous;
  const S fx = (poly_e * poly_u - brake_value - rolling) * eta_z + learned_force[kFx];
  const S dfx_dvx = -(dbrake_dvx + drolling) * eta_z;
  const S dfx_db = -dbrake_db * eta_z;
  const S dfx_ddelta = -dbrake_dwa * dwa * eta_z;
  const S dfx_drpm = dengine_drpm * eta_z;

  // Lateral forces c_D sin(c_C tanh(c_B alpha)) eta_z on the slip angles.
  const S& speed = terms.slip_speed;
  const S dspeed = math::select(math::less(vx, zero + p.slip_min_speed), zero, one);
  // Only the front axle's force enters the belief rows (F_yb moves v_y alone).
  const S& q_front = terms.slip_ratio_front;
  const S g_front = one / ((one + q_front * q_front) * speed);
  const S tire_scale = p.tire_d * eta_z;
  // d F_y / d alpha = c_D cos(c_C t) c_C (1 - t^2) c_B eta_z, t = tanh(c_B alpha).
  const S& t_front = terms.saturation[0];
  const S& st_front = terms.sin_tire[0];
  const S& ct_front = terms.cos_tire_front;
  const S fyf = st_front * tire_scale + learned_force[kFyFront];
  const S kf = ct_front * p.tire_c * (one - t_front * t_front) * p.tire_b * tire_scale;
  const S dfyf_dvy = kf * g_front, dfyf_dw = kf * g_front * p.slip_arm_front;
  const S dfyf_dvx = -(kf * q_front * g_front) * dspeed, dfyf_ddelta = -kf * dwa;

  // F_r = (v_x / L) delta~ c_r,g - yaw_rate c_r,d.
  const S dfr_dvx = wheel_angle / p.wheel_base * p.yaw_gain;
  const S dfr_ddelta = (vx / p.wheel_base) * p.yaw_gain * dwa;
  const S dfr_dw = -p.yaw_damping;

  // The body transform's rows p_x, p_y, yaw, v_x.
  constexpr int cYaw = RatePartialColumn(kYaw), cVx = RatePartialColumn(kVx), cVy = RatePartialColumn(kVy);
  constexpr int cW = RatePartialColumn(kYawRate), cB = RatePartialColumn(kBrake), cE = RatePartialColumn(kRpm);
  constexpr int cD = RatePartialColumn(kSteer);
  BeliefRatePartials<S> out;
  for (auto& row : out.state) row.fill(zero);
  for (auto& row : out.force) row.fill(zero);
  out.state[kBelPx][cYaw] = -(sy * vx + cy * vy);
  out.state[kBelPx][cVx] = cy;
  out.state[kBelPx][cVy] = -sy;
  out.state[kBelPy][cYaw] = cy * vx - sy * vy;
  out.state[kBelPy][cVx] = sy;
  out.state[kBelPy][cVy] = cy;
  out.state[kBelYaw][cVx] = dfr_dvx;
  out.state[kBelYaw][cW] = dfr_dw;
  out.state[kBelYaw][cD] = dfr_ddelta;
  out.force[kBelYaw][kFr] = one;
  const S inv_mass = one / p.mass;
  const S front = (one + c) * inv_mass, side = s * inv_mass;  // d(v_x-dot)/d F_x, -d(v_x-dot)/d F_yf
  out.state[kBelVx][cVx] = front * dfx_dvx - side * dfyf_dvx - (math::abs(vx) + math::abs(vx)) * p.drag_x;
  out.state[kBelVx][cVy] = -side * dfyf_dvy + w;
  out.state[kBelVx][cW] = -side * dfyf_dw + vy;
  out.state[kBelVx][cB] = front * dfx_db;
  out.state[kBelVx][cE] = front * dfx_drpm;
  out.state[kBelVx][cD] = front * dfx_ddelta - side * dfyf_ddelta - (s * fx + c * fyf) * dwa * inv_mass;
  out.force[kBelVx][kFx] = front;
  out.force[kBelVx][kFyFront] = -side;
  return out;
}

/// The partials with the force model's terms evaluated here (ComputeBeliefRatePartials above reuses
/// those of the step's f^).
template <class S>
BeliefRatePartials<S> ComputeBeliefRatePartials(const Params<S>& p, const ModelOptions& opt, const State<S>& x,
                                                const Controls<S>& u, const TerrainInputs<S>& terrain,
                                                const Forces<S>& learned_force) {
  return ComputeBeliefRatePartials(p, opt, x, u, terrain, learned_force, ParametricForceTerms(p, x));
}

/// Closed-loop feedback gains (paper, "Closed Loop Uncertainty Approximation"), u~ = -K e with
/// u~ = (a_x [m/s^2], delta~ [rad]) and e the belief error in the heading frame
/// (e_longitudinal, e_lateral, e_yaw, e_vx). K is 2 x 4, row-major; zero gains give the open loop.
struct FeedbackGains {
  std::array<std::array<double, kBeliefSize>, 2> K{};

  /// A speed loop (k_speed on e_vx) and a lateral/heading loop on the steering.
  static FeedbackGains SpeedAndSteer(double k_speed, double k_lateral, double k_yaw) {
    FeedbackGains g;
    g.K[0][3] = k_speed;
    g.K[1][1] = k_lateral;
    g.K[1][2] = k_yaw;
    return g;
  }
};

/// A_cl = A - B K E(yaw): the runtime-only closed-loop state Jacobian. B = dt d f_au / d u~ is the
/// simple model the paper names (controls set d v_x/dt and the wheel angle directly; kinematic yaw
/// rate v_x tan(delta~) / L), and E rotates world position errors into the heading frame. The
/// paper writes K df/du; with K as 2 x 4 this is the usual A - B K order.
/// `trig` is StateTrigOf(p, x).
template <class T>
Mat<T, kBeliefSize> ClosedLoopA(const Params<T>& p, const ModelOptions& opt, const State<T>& x,
                                const Mat<T, kBeliefSize>& A, const FeedbackGains& gains, const StateTrig<T>& trig) {
  const T dt = math::constant(x[0], opt.dt);
  const T zero = math::constant(x[0], 0.0);
  const T& cw = trig.cos_wheel;
  // B (4 x 2): column 0 is a_x -> v_x; column 1 is delta~ -> yaw (through d yaw_rate / d delta~).
  std::array<std::array<T, 2>, kBeliefSize> B;
  for (auto& row : B) row = {zero, zero};
  B[kBelVx][0] = dt;
  B[kBelYaw][1] = dt * x[kVx] / (p.wheel_base * cw * cw);
  // E (4 x 4): heading-frame error from world-frame error.
  const T &sy = trig.sin_yaw, &cy = trig.cos_yaw;
  Mat<T, kBeliefSize> E;
  for (auto& row : E) row.fill(zero);
  E[0][0] = cy;
  E[0][1] = sy;
  E[1][0] = -sy;
  E[1][1] = cy;
  E[2][2] = math::constant(x[0], 1.0);
  E[3][3] = math::constant(x[0], 1.0);
  // KE (2 x 4), then A - B KE.
  std::array<std::array<T, kBeliefSize>, 2> KE;
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < kBeliefSize; ++c) {
      T acc = zero;
      for (int k = 0; k < kBeliefSize; ++k) acc = acc + math::constant(x[0], gains.K[r][k]) * E[k][c];
      KE[r][c] = acc;
    }
  Mat<T, kBeliefSize> out = A;
  for (int r = 0; r < kBeliefSize; ++r)
    for (int c = 0; c < kBeliefSize; ++c) out[r][c] = out[r][c] - (B[r][0] * KE[0][c] + B[r][1] * KE[1][c]);
  return out;
}

/// The same with the state's trigonometry evaluated here.
template <class T>
Mat<T, kBeliefSize> ClosedLoopA(const Params<T>& p, const ModelOptions& opt, const State<T>& x,
                                const Mat<T, kBeliefSize>& A, const FeedbackGains& gains) {
  return ClosedLoopA(p, opt, x, A, gains, StateTrigOf(p, x));
}

}  // namespace beliefdrive::vehicle
