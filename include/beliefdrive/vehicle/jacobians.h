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

  Forces<D> f = ParametricForces(p, opt, xd, u, terrain);
  for (int k = 0; k < kForceSize; ++k) f[k] = f[k] + learned.force[k];
  for (int m = 0; m < M; ++m)
    if (pi[m].kind == PiVariable::Kind::kForce) f[pi[m].index] = f[pi[m].index] + D::Seed(math::constant(x[0], 0.0), kBeliefSize + m);
  const std::array<D, 6> body = BodyTransform(p, xd, f, terrain, opt.dt);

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
template <class T>
Mat<T, kBeliefSize> ClosedLoopA(const Params<T>& p, const ModelOptions& opt, const State<T>& x,
                                const Mat<T, kBeliefSize>& A, const FeedbackGains& gains) {
  const T dt = math::constant(x[0], opt.dt);
  const T zero = math::constant(x[0], 0.0);
  const T wheel_angle = WheelAngle(p, x[kSteer]);
  const T cw = math::cos(wheel_angle);
  // B (4 x 2): column 0 is a_x -> v_x; column 1 is delta~ -> yaw (through d yaw_rate / d delta~).
  std::array<std::array<T, 2>, kBeliefSize> B;
  for (auto& row : B) row = {zero, zero};
  B[kBelVx][0] = dt;
  B[kBelYaw][1] = dt * x[kVx] / (p.wheel_base * cw * cw);
  // E (4 x 4): heading-frame error from world-frame error.
  const auto [sy, cy] = math::sincos(x[kYaw]);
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

}  // namespace beliefdrive::vehicle
