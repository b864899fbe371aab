// One step of the learned belief dynamics, written once for any scalar (DESIGN.md 6a): the
// LibTorch model (learn/hybrid_model.cc, T = torch::Tensor over a batch) and the runtime
// (runtime/, T = a SIMD batch of float or double, or a plain double) both call BeliefStep, so the
// network features and their scales, the force-space corrections, the learned delay terms, the
// constant-velocity model and its A, Q and P0 assembly exist in this file only. What differs is
// how the networks are evaluated and how the Jacobians are formed: the caller passes a `Nets`
// policy (below).
//
//   F'    = f^(x, u, eta)                                  vehicle::ParametricForces
//   F     = F' + zeta_mu(features(x, u, eta), F')          force space (or "D": d/dt corrected)
//   x+    = x + dt h(F)                                    vehicle::StateDerivative, Euler
//   Q     = G diag(sigmoid(q) c_sigma) G^T + kappa(Q')     ProcessNoise
//   P+    = A P A^T + Q dt    (A - B K E with closed-loop gains K: runtime only)
//
// No LibTorch.
#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <vector>

#include "beliefdrive/belief/process_noise.h"
#include "beliefdrive/belief/propagate.h"
#include "beliefdrive/learn_data/model_config.h"
#include "beliefdrive/math/dual.h"
#include "beliefdrive/vehicle/jacobians.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::learn {

// ---- feature layout and units of the networks -------------------------------------------------

/// Input scaling of the network features: RPM in kRPM (paper), steering (CAN deg) / 100, forces in
/// kN (F_r, a yaw rate in rad/s, unscaled).
inline constexpr double kRpmScale = 1e-3;
inline constexpr double kSteerScale = 1e-2;
inline constexpr double kForceScale = 1e-3;
/// Output units of the delay networks: zeta_e's net in kRPM/s, zeta_delta's in 1e3 deg/s^2.
inline constexpr double kEngineNetScale = 1e3;  ///< [RPM/s per output unit]
inline constexpr double kSteerNetScale = 1e3;   ///< [deg/s^2 per output unit]

/// Base features of zeta_mu, zeta_Q and the init network, in this order:
/// v_x, v_y, yaw_rate, b, e * kRpmScale, delta * kSteerScale, delta-dot * kSteerScale, u (3), eta (3).
inline constexpr int kBaseFeatures = 13;
/// With prior inputs the four forces (F_x, F_yf, F_yb in kN, F_r) follow: 17 features.
inline constexpr int kMaxStepFeatures = kBaseFeatures + vehicle::kForceSize;
/// Largest pi (Large Q): 12 states outside x~ and 4 forces.
inline constexpr int kMaxPi = 16;
/// Packed Q' / P0 (4 x 4 upper triangle).
inline constexpr int kPacked4 = static_cast<int>(belief::kPackedSize<4>);

template <class T>
using StepFeatures = std::array<T, kMaxStepFeatures>;

/// The 13 base features (the first kBaseFeatures entries of the returned array are set).
template <class T>
StepFeatures<T> BaseFeatures(const vehicle::State<T>& x, const vehicle::Controls<T>& u, const vehicle::Vec3<T>& eta) {
  using namespace vehicle;
  StepFeatures<T> f;
  f[0] = x[kVx];
  f[1] = x[kVy];
  f[2] = x[kYawRate];
  f[3] = x[kBrake];
  f[4] = x[kRpm] * math::constant(x[kRpm], kRpmScale);
  f[5] = x[kSteer] * math::constant(x[kSteer], kSteerScale);
  f[6] = x[kSteerRate] * math::constant(x[kSteerRate], kSteerScale);
  for (int k = 0; k < 3; ++k) f[7 + k] = u[k];
  for (int k = 0; k < 3; ++k) f[10 + k] = eta[k];
  return f;
}

/// Appends the force features (F_x, F_yf, F_yb in kN, F_r) at kBaseFeatures.
template <class T>
void AppendForceFeatures(const vehicle::Forces<T>& F, StepFeatures<T>* f) {
  using namespace vehicle;
  const T s = math::constant(F[kFx], kForceScale);
  (*f)[kBaseFeatures + kFx] = F[kFx] * s;
  (*f)[kBaseFeatures + kFyFront] = F[kFyFront] * s;
  (*f)[kBaseFeatures + kFyRear] = F[kFyRear] * s;
  (*f)[kBaseFeatures + kFr] = F[kFr];
}

/// Inputs of zeta_e: (v_x, u_t, e * kRpmScale).
template <class T>
std::array<T, 3> EngineNetInputs(const vehicle::State<T>& x, const vehicle::Controls<T>& u) {
  using namespace vehicle;
  return {x[kVx], u[kThrottle], x[kRpm] * math::constant(x[kRpm], kRpmScale)};
}

/// Inputs of zeta_delta: (v_x, delta * kSteerScale, delta-dot * kSteerScale, u_delta).
template <class T>
std::array<T, 4> SteerNetInputs(const vehicle::State<T>& x, const vehicle::Controls<T>& u) {
  using namespace vehicle;
  const T s = math::constant(x[kSteer], kSteerScale);
  return {x[kVx], x[kSteer] * s, x[kSteerRate] * s, u[kSteerCommand]};
}

/// zeta_e = (target(v_x, u_t) - e) / rpm_time_constant + kEngineNetScale net: the parametric lag
/// of vehicle::DelayDerivatives as the prior plus the network's correction [RPM/s].
template <class T>
T EngineRate(const vehicle::Params<T>& p, const vehicle::State<T>& x, const vehicle::Controls<T>& u, const T& net) {
  using namespace vehicle;
  const T zero = math::constant(x[kVx], 0.0);
  const T unclamped = math::max(x[kVx], zero) * p.rpm_speed_gain + (p.rpm_idle + p.rpm_throttle_gain * u[kThrottle]);
  const T target = math::min(unclamped, zero + p.rpm_max);
  return (target - x[kRpm]) / p.rpm_time_constant + net * math::constant(net, kEngineNetScale);
}

/// zeta_delta = -steer_damping delta-dot + kSteerNetScale net [deg/s^2].
template <class T>
T SteerAccel(const vehicle::Params<T>& p, const vehicle::State<T>& x, const T& net) {
  using namespace vehicle;
  return -x[kSteerRate] * p.steer_damping + net * math::constant(net, kSteerNetScale);
}

// ---- the step's static description ------------------------------------------------------------

/// Everything of a ModelConfig that one step reads, resolved once (no string or vector work in the
/// step).
struct StepSpec {
  Dynamics dynamics = Dynamics::kVehicle;
  bool force_space = true, parametric = true, use_A = true, use_G = true, use_Qprime = false;
  bool prior_inputs = true, combined = false;
  belief::NoiseForm noise_form = belief::NoiseForm::kPaper;
  EngineDelay engine = EngineDelay::kLearned;
  SteerDelay steer = SteerDelay::kLearned;
  bool has_mean_net = false, has_unc_net = false;
  int mean_out = 0;  ///< 4 (force space) or 6 (D) or 0 (no mean network)
  int unc_out = 0;   ///< q (M if use_G) + Q' (10 if use_Qprime) when an uncertainty output exists
  int pi_count = 0;  ///< M
  std::array<vehicle::PiVariable, kMaxPi> pi{};
  double dt = 0.02;
  vehicle::ModelOptions options;

  bool vehicle() const { return dynamics == Dynamics::kVehicle; }
  /// Width of the step features: 17 with prior inputs on the vehicle model, else 13.
  int feature_count() const { return kBaseFeatures + (prior_inputs && vehicle() ? vehicle::kForceSize : 0); }
  bool operator==(const StepSpec&) const = default;
};

/// The StepSpec of a valid config. @throws std::invalid_argument if pi has more than kMaxPi entries.
StepSpec MakeStepSpec(const ModelConfig& config);

/// Trained constants of Q and their shapes (exp of the stored logs already taken).
template <class T>
struct NoiseConstants {
  std::array<T, kMaxPi> c_sigma;           ///< M used
  belief::SquareMat<T, 4> c_kappa;         ///< symmetric
  std::array<T, kMaxPi> const_q;           ///< constant q (no uncertainty network), M used
  std::array<T, kPacked4> const_qprime;    ///< constant Q' (no uncertainty network)
  /// Side-slope inflation of Q, set post hoc by CalibrateRollNoise (learn/pipeline.h): Q is
  /// multiplied by 1 + roll_gain * eta_y^4, eta_y the lateral component of the step's terrain
  /// normal in the yaw-aligned frame (sin of the ground's roll). The fourth power leaves gentle
  /// slopes nearly alone (x 81 from eta_y = 0.1 to 0.3). 0 (off) unless the model file holds
  /// `noise_roll_gain`; a trained model learns too little spread on side slopes from the few
  /// windows that have them (docs/learning.md, "Side-slope noise").
  double roll_gain = 0.0;
};

/// The constants with every entry converted by `as` (double -> the kernel's scalar).
template <class T, class F>
NoiseConstants<T> NoiseConstantsAs(const NoiseConstants<double>& d, F as) {
  NoiseConstants<T> n;
  for (int m = 0; m < kMaxPi; ++m) {
    n.c_sigma[m] = as(d.c_sigma[m]);
    n.const_q[m] = as(d.const_q[m]);
  }
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) n.c_kappa[r][c] = as(d.c_kappa[r][c]);
  for (int i = 0; i < kPacked4; ++i) n.const_qprime[i] = as(d.const_qprime[i]);
  n.roll_gain = d.roll_gain;
  return n;
}

// ---- P0, Q, constant velocity -----------------------------------------------------------------

/// P0 = p0_fixed I (P0Mode::kFixed).
template <class T>
belief::SquareMat<T, 4> FixedP0(const T& like, double fixed) {
  belief::SquareMat<T, 4> P = belief::FilledMat<4, 4>(like, 0.0);
  for (int i = 0; i < 4; ++i) P[i][i] = math::constant(like, fixed);
  return P;
}

/// Learned P0 from pre-activation values v (4: diagonal, sigmoid(v_i) scale + fixed; 10: packed
/// full, the PSD form of belief::KappaPsd with scale on the diagonal, plus fixed on the diagonal).
template <class T>
belief::SquareMat<T, 4> LearnedP0(const std::array<T, kPacked4>& v, bool diagonal, double fixed, double scale,
                                  const T& like) {
  belief::SquareMat<T, 4> P = belief::FilledMat<4, 4>(like, 0.0);
  if (diagonal) {
    for (int i = 0; i < 4; ++i)
      P[i][i] = math::constant(like, 0.0) + math::constant(like, fixed) + math::sigmoid(v[i]) * math::constant(like, scale);
    return P;
  }
  belief::Packed<T, 4> packed;
  for (std::size_t i = 0; i < packed.size(); ++i) packed[i] = math::constant(like, 0.0) + v[i];
  belief::SquareMat<T, 4> kscale = belief::FilledMat<4, 4>(like, 0.0);
  for (int i = 0; i < 4; ++i) kscale[i][i] = math::constant(like, scale);
  P = belief::KappaPsd(packed, kscale);
  for (int i = 0; i < 4; ++i) P[i][i] = P[i][i] + math::constant(like, fixed);
  return P;
}

/// Q = G diag(sigmoid(q) c_sigma) G^T (use_G) + kappa(Q') c_kappa (use_Qprime, paper or PSD form);
/// G is 4 x M (M = spec.pi_count columns used). Exactly symmetric.
template <class T>
belief::SquareMat<T, 4> ProcessNoise(const StepSpec& spec, const std::array<std::array<T, kMaxPi>, 4>& G,
                                     const std::array<T, kMaxPi>& q, const std::array<T, kPacked4>& qprime,
                                     const NoiseConstants<T>& k, const T& like) {
  belief::SquareMat<T, 4> Q = belief::FilledMat<4, 4>(like, 0.0);
  if (spec.use_G && spec.pi_count > 0) {
    std::array<T, kMaxPi> w;
    for (int m = 0; m < spec.pi_count; ++m) w[m] = math::sigmoid(q[m]) * k.c_sigma[m];
    Q = belief::WeightedGram(G, w, spec.pi_count);
  }
  if (spec.use_Qprime) {
    belief::Packed<T, 4> packed;
    for (int i = 0; i < kPacked4; ++i) packed[i] = qprime[i];
    const belief::SquareMat<T, 4> K = spec.noise_form == belief::NoiseForm::kPsd ? belief::KappaPsd(packed, k.c_kappa)
                                                                                 : belief::KappaPaper(packed, k.c_kappa);
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) Q[r][c] = Q[r][c] + K[r][c];
  }
  return Q;
}

/// Constant velocity: v_x, v_y, yaw_rate and every other state held; p and yaw integrated.
template <class T>
vehicle::State<T> ConstantVelocityStep(const vehicle::State<T>& x, double dt, const vehicle::StateTrig<T>& trig) {
  using namespace vehicle;
  const T &cy = trig.cos_yaw, &sy = trig.sin_yaw;
  const T h = math::constant(x[kPx], dt);
  State<T> next = x;
  next[kPx] = x[kPx] + (cy * x[kVx] - sy * x[kVy]) * h;
  next[kPy] = x[kPy] + (sy * x[kVx] + cy * x[kVy]) * h;
  next[kYaw] = x[kYaw] + x[kYawRate] * h;
  return next;
}

/// A of the constant-velocity model over x~ (I plus the position rows' yaw and v_x terms).
template <class T>
belief::SquareMat<T, 4> ConstantVelocityA(const vehicle::State<T>& x, double dt, const vehicle::StateTrig<T>& trig) {
  using namespace vehicle;
  belief::SquareMat<T, 4> A = belief::IdentityMat<4>(x[kPx]);
  const T &cy = trig.cos_yaw, &sy = trig.sin_yaw;
  const T h = math::constant(x[kPx], dt);
  A[kBelPx][kBelYaw] = (-sy * x[kVx] - cy * x[kVy]) * h;
  A[kBelPx][kBelVx] = cy * h;
  A[kBelPy][kBelYaw] = (cy * x[kVx] - sy * x[kVy]) * h;
  A[kBelPy][kBelVx] = sy * h;
  return A;
}

/// A (4 x 4) and G (4 x M, M = spec.pi_count <= MaxPi) by forward-mode duals: the generic form of
/// vehicle::ComputeBeliefJacobians for a pi list known only at run time. The positions p_x, p_y
/// enter no rate (the terrain inputs are given, not functions of the state), so their columns of A
/// are the identity's and only yaw, v_x and the pi inputs are seeded: 2 + MaxPi directions instead
/// of 4 + MaxPi (directions of unused pi slots stay zero).
template <int MaxPi, class T>
void DualBeliefJacobians(const StepSpec& spec, const vehicle::Params<T>& p, const vehicle::State<T>& x,
                         const vehicle::Controls<T>& u, const vehicle::TerrainInputs<T>& terrain,
                         const vehicle::LearnedTerms<T>& learned, belief::SquareMat<T, 4>* A,
                         std::array<std::array<T, kMaxPi>, 4>* G) {
  using namespace vehicle;
  constexpr int kSeeded = 2;  // yaw, v_x: the belief states the rates depend on
  constexpr int kDirs = kSeeded + MaxPi;
  using D = math::Dual<T, kDirs>;
  State<D> xd;
  for (int k = 0; k < kStateSize; ++k) xd[k] = D(x[k]);
  xd[kYaw] = D::Seed(x[kYaw], 0);
  xd[kVx] = D::Seed(x[kVx], 1);
  for (int m = 0; m < spec.pi_count; ++m)
    if (spec.pi[m].kind == PiVariable::Kind::kState) xd[spec.pi[m].index] = D::Seed(x[spec.pi[m].index], kSeeded + m);
  const StateTrig<D> trig = StateTrigOf(p, xd);  // once, for f^ and the body transform
  Forces<D> f = ParametricForces(p, spec.options, xd, u, terrain, trig);
  for (int k = 0; k < kForceSize; ++k) f[k] = f[k] + D(learned.force[k]);
  for (int m = 0; m < spec.pi_count; ++m)
    if (spec.pi[m].kind == PiVariable::Kind::kForce)
      f[spec.pi[m].index] = f[spec.pi[m].index] + D::Seed(math::constant(x[0], 0.0), kSeeded + m);
  const std::array<D, 6> body = BodyTransform(p, xd, f, terrain, spec.dt, trig);
  const T dt = math::constant(x[0], spec.dt);
  const T zero = math::constant(x[0], 0.0);
  const T one = math::constant(x[0], 1.0);
  for (int r = 0; r < kBeliefSize; ++r) {
    const D& row = body[kBeliefStateIndex[r]];
    (*A)[r][kBelPx] = r == kBelPx ? one : zero;
    (*A)[r][kBelPy] = r == kBelPy ? one : zero;
    (*A)[r][kBelYaw] = r == kBelYaw ? row.d[0] * dt + one : row.d[0] * dt;
    (*A)[r][kBelVx] = r == kBelVx ? row.d[1] * dt + one : row.d[1] * dt;
    for (int m = 0; m < spec.pi_count; ++m) (*G)[r][m] = row.d[kSeeded + m] * dt;
  }
}

/// A and G as DualBeliefJacobians computes them, from the written-out chain rule
/// (vehicle::ComputeBeliefRatePartials) instead of a dual-number evaluation: what both the runtime
/// and the LibTorch model call. The tests hold the two to each other, values and (on tensors)
/// their gradients.
///
/// `terms` are the force model's terms at (x, y) (vehicle::ParametricForceTerms), which the step
/// has already evaluated for F'.
template <class T>
void AnalyticBeliefJacobians(const StepSpec& spec, const vehicle::Params<T>& p, const vehicle::State<T>& x,
                             const vehicle::Controls<T>& u, const vehicle::TerrainInputs<T>& terrain,
                             const vehicle::LearnedTerms<T>& learned, const vehicle::ForceModelTerms<T>& terms,
                             belief::SquareMat<T, 4>* A, std::array<std::array<T, kMaxPi>, 4>* G) {
  using namespace vehicle;
  const BeliefRatePartials<T> d = ComputeBeliefRatePartials(p, spec.options, x, u, terrain, learned.force, terms);
  const T dt = math::constant(x[0], spec.dt);
  const T zero = math::constant(x[0], 0.0);
  const T one = math::constant(x[0], 1.0);
  constexpr int cYaw = RatePartialColumn(kYaw), cVx = RatePartialColumn(kVx);
  for (int r = 0; r < kBeliefSize; ++r) {
    (*A)[r][kBelPx] = r == kBelPx ? one : zero;
    (*A)[r][kBelPy] = r == kBelPy ? one : zero;
    (*A)[r][kBelYaw] = r == kBelYaw ? d.state[r][cYaw] * dt + one : d.state[r][cYaw] * dt;
    (*A)[r][kBelVx] = r == kBelVx ? d.state[r][cVx] * dt + one : d.state[r][cVx] * dt;
    for (int m = 0; m < spec.pi_count; ++m) (*G)[r][m] = d.Wrt(r, spec.pi[m], zero) * dt;
  }
}

/// The same with the terms evaluated here.
template <class T>
void AnalyticBeliefJacobians(const StepSpec& spec, const vehicle::Params<T>& p, const vehicle::State<T>& x,
                             const vehicle::Controls<T>& u, const vehicle::TerrainInputs<T>& terrain,
                             const vehicle::LearnedTerms<T>& learned, belief::SquareMat<T, 4>* A,
                             std::array<std::array<T, kMaxPi>, 4>* G) {
  AnalyticBeliefJacobians(spec, p, x, u, terrain, learned, vehicle::ParametricForceTerms(p, x), A, G);
}

// ---- the step -----------------------------------------------------------------------------------

/// What one step produces besides the next state and covariance.
template <class T>
struct StepOutputs {
  vehicle::Forces<T> forces;  ///< F = F' + zeta_mu (vehicle dynamics; the CV model leaves it unset)
};

/// The forward-Euler step x + dt xdot (the paper integrates with forward Euler).
template <class T>
[[gnu::always_inline]] inline vehicle::State<T> EulerStep(const vehicle::State<T>& x, const vehicle::State<T>& xdot,
                                                         double dt) {
  const T h = math::constant(x[0], dt);
  vehicle::State<T> next;
  for (int k = 0; k < vehicle::kStateSize; ++k) next[k] = x[k] + xdot[k] * h;
  return next;
}

/// P+ = A P A^T + Q dt with Q from q, Q' (ProcessNoise) and the side-slope inflation at the
/// terrain normal's lateral component `lateral` (NoiseConstants::roll_gain).
template <class T>
[[gnu::always_inline]] inline belief::SquareMat<T, 4> CovarianceStep(const StepSpec& spec, const NoiseConstants<T>& noise,
                                                                     const std::array<std::array<T, kMaxPi>, 4>& G,
                                                                     const std::array<T, kMaxPi>& q,
                                                                     const std::array<T, kPacked4>& qprime, const T& lateral,
                                                                     const belief::SquareMat<T, 4>& A,
                                                                     const belief::SquareMat<T, 4>& P) {
  const T& like = lateral;
  belief::SquareMat<T, 4> Q = ProcessNoise(spec, G, q, qprime, noise, like);
  if (noise.roll_gain > 0.0) {
    const T lateral2 = lateral * lateral;
    const T inflation = math::constant(like, 1.0) + math::constant(like, noise.roll_gain) * lateral2 * lateral2;
    for (auto& row : Q)
      for (T& v : row) v = v * inflation;
  }
  return belief::Propagate(P, A, Q, spec.dt);
}

namespace detail {
template <class Nets, class T>
[[gnu::always_inline]] inline StepFeatures<T> StepBaseFeatures(Nets& nets, const StepSpec& spec,
                                                              const vehicle::State<T>& x, const vehicle::Controls<T>& u,
                                                              const vehicle::Vec3<T>& eta) {
  if constexpr (requires { nets.BaseFeatures(spec, x, u, eta); }) return nets.BaseFeatures(spec, x, u, eta);
  else return BaseFeatures(x, u, eta);
}
template <class Nets, class T>
[[gnu::always_inline]] inline void StepAppendForceFeatures(Nets& nets, const vehicle::Forces<T>& F, StepFeatures<T>* f) {
  if constexpr (requires { nets.AppendForceFeatures(F, f); }) nets.AppendForceFeatures(F, f);
  else AppendForceFeatures(F, f);
}
// The step's physics through the Nets policy's hooks where it has them (BeliefStep's comment),
// else the vehicle functions. Inlined, so that the hook-less runtime kernels compile as the
// direct calls.
template <class Nets, class T>
[[gnu::always_inline]] inline vehicle::ForceModelTerms<T> StepForceTerms(Nets& nets, const vehicle::Params<T>& p,
                                                                      const vehicle::State<T>& x,
                                                                      const vehicle::StateTrig<T>& trig) {
  if constexpr (requires { nets.ForceTerms(p, x, trig); }) return nets.ForceTerms(p, x, trig);
  else return vehicle::ParametricForceTerms(p, x, trig);
}
template <class Nets, class T>
[[gnu::always_inline]] inline vehicle::Forces<T> StepPriorForces(Nets& nets, const StepSpec& spec,
                                                              const vehicle::Params<T>& p, const vehicle::State<T>& x,
                                                              const vehicle::Controls<T>& u,
                                                              const vehicle::TerrainInputs<T>& terrain,
                                                              const vehicle::StateTrig<T>& trig,
                                                              const vehicle::ForceModelTerms<T>& terms) {
  if constexpr (requires { nets.PriorForces(spec, p, x, u, terrain, trig, terms); })
    return nets.PriorForces(spec, p, x, u, terrain, trig, terms);
  else
    return vehicle::ParametricForcesFromTerms(p, spec.options, x, u, terrain, terms);
}
template <class Nets, class T>
[[gnu::always_inline]] inline vehicle::Derivative<T> StepRates(Nets& nets, const StepSpec& spec,
                                                            const vehicle::Params<T>& p, const vehicle::State<T>& x,
                                                            const vehicle::Controls<T>& u,
                                                            const vehicle::TerrainInputs<T>& terrain,
                                                            const vehicle::LearnedTerms<T>& learned,
                                                            const vehicle::Forces<T>& fp,
                                                            const vehicle::StateTrig<T>& trig) {
  if constexpr (requires { nets.Rates(spec, p, x, u, terrain, learned, fp, trig); })
    return nets.Rates(spec, p, x, u, terrain, learned, fp, trig);
  else
    return vehicle::StateDerivativeFromForces(p, spec.options, x, u, terrain, learned, fp, trig);
}
}  // namespace detail

/// One belief step. The Nets policy provides (T the scalar, features a StepFeatures<T> of which
/// spec.feature_count() entries are set, outputs written to `out`):
///
///   void Mean(const StepFeatures<T>& features, T* out);   // mean_out (+ unc_out when combined) outputs; recurrent state kept by the policy
///   void Uncertainty(const StepFeatures<T>& features, T* out);   // unc_out outputs
///   T Engine(const std::array<T, 3>& in);                 // zeta_e's network (EngineDelay::kLearned)
///   T Steer(const std::array<T, 4>& in);                  // zeta_delta's network (SteerDelay::kLearned)
///   void Jacobians(const StepSpec&, const Params<T>&, const State<T>&, const Controls<T>&,
///                  const TerrainInputs<T>&, const LearnedTerms<T>&, const ForceModelTerms<T>& terms,
///                  SquareMat<T, 4>* A, std::array<std::array<T, kMaxPi>, 4>* G);
///       // e.g. AnalyticBeliefJacobians with the step's force-model terms, or DualBeliefJacobians
///   void ClosedLoop(const State<T>& x, const StateTrig<T>& trig, SquareMat<T, 4>* A);
///       // A -> A - B K E (e.g. ClosedLoopA with the step's trig), or nothing
///
/// and optionally, to evaluate the physics its own way (the torch model's fused autograd nodes,
/// learn/fused_physics.h); without them the step calls the vehicle functions named:
///
///   ForceModelTerms<T> ForceTerms(const Params<T>&, const State<T>&, const StateTrig<T>&);
///       // the terms handed to PriorForces and Jacobians (ParametricForceTerms)
///   Forces<T> PriorForces(const StepSpec&, const Params<T>&, const State<T>&, const Controls<T>&,
///                         const TerrainInputs<T>&, const StateTrig<T>&, const ForceModelTerms<T>&);
///       // F' (ParametricForcesFromTerms)
///   Derivative<T> Rates(const StepSpec&, const Params<T>&, const State<T>&, const Controls<T>&,
///                       const TerrainInputs<T>&, const LearnedTerms<T>&, const Forces<T>& fp,
///                       const StateTrig<T>&);
///       // StateDerivativeFromForces (xdot and total are what the step reads)
///   StepFeatures<T> BaseFeatures(const StepSpec&, const State<T>&, const Controls<T>&, const Vec3<T>& eta);
///   void AppendForceFeatures(const Forces<T>&, StepFeatures<T>*);
///       // the networks' features (BaseFeatures, AppendForceFeatures); a policy whose Mean and
///       // Uncertainty take their features elsewhere (the fused parts' rows) may leave them unset
///   void Euler(const State<T>& x, const Derivative<T>& d, double dt, State<T>* next);
///       // next = EulerStep(x, d.xdot, dt)
///   void Covariance(const StepSpec&, const NoiseConstants<T>&, const G&, const q&, const qprime&,
///                   const T& lateral, const SquareMat<T, 4>& A, SquareMat<T, 4>* P);
///       // *P = CovarianceStep(...)
///
/// The zeta_e / zeta_delta inputs are the state at t; A and G are evaluated with zeta_mu held
/// fixed (the paper linearises the parametric dynamics); the delay terms enter only the delay-state
/// rates, which A and G over x~ do not contain.
///
/// @param trig   StateTrigOf(p, x) at t: evaluated once by the caller, which needs it for the terrain
///               query too, and shared by every function of the step
/// @param x      state at t (16), replaced by the state at t + dt
/// @param P      covariance of x~ at t, replaced by P at t + dt
template <class T, class Nets>
StepOutputs<T> BeliefStep(const StepSpec& spec, const vehicle::Params<T>& p, const NoiseConstants<T>& noise, Nets& nets,
                          const vehicle::Controls<T>& u, const vehicle::TerrainInputs<T>& terrain,
                          const vehicle::StateTrig<T>& trig, vehicle::State<T>* x, belief::SquareMat<T, 4>* P) {
  using namespace vehicle;
  const State<T>& xt = *x;
  const T like = xt[kPx];
  const T zero = math::constant(like, 0.0);
  StepOutputs<T> out;
  StepFeatures<T> features = detail::StepBaseFeatures(nets, spec, xt, u, terrain.normal);
  std::array<T, 6 + kMaxPi + kPacked4> mean_raw;  // mean_out (+ unc_out when combined)
  std::array<T, kMaxPi + kPacked4> unc_raw;
  bool have_unc = false;
  State<T> next;
  belief::SquareMat<T, 4> A = belief::IdentityMat<4>(like);
  std::array<std::array<T, kMaxPi>, 4> G;
  for (auto& row : G) std::fill_n(row.begin(), spec.pi_count, zero);  // the columns Q reads

  if (spec.vehicle()) {
    // The force model's transcendental terms once: for F' (the networks' inputs) and for A and G.
    // Before the delay networks, which do not depend on them: the terms are long dependency
    // chains (atan, tanh, sin/cos), the networks throughput-bound multiply-adds that fill the
    // pipes while the chains complete.
    const ForceModelTerms<T> terms = detail::StepForceTerms(nets, p, xt, trig);
    const Forces<T> fp = detail::StepPriorForces(nets, spec, p, xt, u, terrain, trig, terms);
    LearnedTerms<T> learned = LearnedTerms<T>::Zero(like);
    switch (spec.engine) {
      case EngineDelay::kParametric: break;
      case EngineDelay::kNone: learned.rpm_rate = zero; break;
      case EngineDelay::kLearned: learned.rpm_rate = EngineRate(p, xt, u, nets.Engine(EngineNetInputs(xt, u))); break;
    }
    if (spec.steer == SteerDelay::kLearned) learned.steer_accel = SteerAccel(p, xt, nets.Steer(SteerNetInputs(xt, u)));
    if (spec.prior_inputs) detail::StepAppendForceFeatures(nets, fp, &features);
    if (spec.has_mean_net) {
      nets.Mean(features, mean_raw.data());
      if (spec.force_space) {
        const T inv = math::constant(like, 1.0 / kForceScale);
        for (int k = 0; k < kForceSize; ++k) learned.force[k] = k == kFr ? mean_raw[k] : mean_raw[k] * inv;
      } else {
        for (int k = 0; k < 6; ++k) learned.derivative[k] = mean_raw[k];
      }
      if (spec.combined && spec.unc_out > 0) {
        for (int k = 0; k < spec.unc_out; ++k) unc_raw[k] = mean_raw[spec.mean_out + k];
        have_unc = true;
      }
    }
    // "No P": F = zeta_mu only; StateDerivative adds f^, so subtract it (exact in the gradient).
    if (!spec.parametric)
      for (int k = 0; k < kForceSize; ++k) learned.force[k] = learned.force[k] - fp[k];
    const Derivative<T> deriv = detail::StepRates(nets, spec, p, xt, u, terrain, learned, fp, trig);
    out.forces = deriv.total;
    if (spec.has_unc_net) {
      if (spec.prior_inputs) detail::StepAppendForceFeatures(nets, deriv.total, &features);
      nets.Uncertainty(features, unc_raw.data());
      have_unc = true;
    }
    if constexpr (requires { nets.Euler(xt, deriv, spec.dt, &next); })
      nets.Euler(xt, deriv, spec.dt, &next);
    else
      next = EulerStep(xt, deriv.xdot, spec.dt);
    if (spec.use_A || spec.use_G) {
      belief::SquareMat<T, 4> J = A;
      nets.Jacobians(spec, p, xt, u, terrain, learned, terms, &J, &G);
      if (spec.use_A) A = J;
    }
  } else {
    next = ConstantVelocityStep(xt, spec.dt, trig);
    if (spec.has_unc_net) {
      nets.Uncertainty(features, unc_raw.data());
      have_unc = true;
    }
    if (spec.use_A) A = ConstantVelocityA(xt, spec.dt, trig);
  }
  nets.ClosedLoop(xt, trig, &A);

  std::array<T, kMaxPi> q;
  std::array<T, kPacked4> qprime;
  q.fill(zero);
  qprime.fill(zero);
  const int M = spec.use_G ? spec.pi_count : 0;
  for (int m = 0; m < M; ++m) q[m] = have_unc ? unc_raw[m] : noise.const_q[m] + zero;
  if (spec.use_Qprime)
    for (int i = 0; i < kPacked4; ++i) qprime[i] = have_unc ? unc_raw[M + i] : noise.const_qprime[i] + zero;
  if constexpr (requires { nets.Covariance(spec, noise, G, q, qprime, terrain.normal[1], A, P); })
    nets.Covariance(spec, noise, G, q, qprime, terrain.normal[1], A, P);
  else
    *P = CovarianceStep(spec, noise, G, q, qprime, terrain.normal[1], A, *P);
  *x = next;
  return out;
}

/// The step with the state's trigonometry evaluated here.
template <class T, class Nets>
StepOutputs<T> BeliefStep(const StepSpec& spec, const vehicle::Params<T>& p, const NoiseConstants<T>& noise, Nets& nets,
                          const vehicle::Controls<T>& u, const vehicle::TerrainInputs<T>& terrain, vehicle::State<T>* x,
                          belief::SquareMat<T, 4>* P) {
  return BeliefStep(spec, p, noise, nets, u, terrain, vehicle::StateTrigOf(p, *x), x, P);
}

}  // namespace beliefdrive::learn
