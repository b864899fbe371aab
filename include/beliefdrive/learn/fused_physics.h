// The physics of one belief step as single autograd nodes for training (LibTorch-free half).
//
// On torch tensors every scalar operation of the vehicle model is one operator call: the step's
// F', its rates and its written-out A and G cost ~1,100 calls forward and ~2,000 backward per
// horizon step, which at training batch sizes is dispatch, not arithmetic (docs/performance.md,
// "Fused physics"). Here the same templated functions (vehicle/model.h, belief_step.h's
// AnalyticBeliefJacobians) run on math::TapeVar, a batched reverse-mode scalar, over columns of
// plain memory; the torch model (src/learn/hybrid_model.cc) wraps Forward and Backward in one
// torch::autograd::Function per part. Nothing about the physics is written again: the parts call
// the functions BeliefStep calls, in the same order.
//
// Layouts. Inputs are columns: `rows` values of one scalar of the step (stride 0: one value for all
// rows), in the order of VisitPartInputs. Outputs are [OutputCount][rows], row-major:
//   kPriorForces: F' (4), then with a mean network its features (spec.feature_count(): BaseFeatures
//                 and, with prior inputs, F' as AppendForceFeatures scales it)
//   kRates:       F = F' + zeta_mu (4), x + dt dx/dt (16), then with Jacobians A (4 x 4, row-major) and
//                 G (4 x M, row-major, M = spec.pi_count), then with an uncertainty network its
//                 features (BaseFeatures and, with prior inputs, F)
//   kCovariance:  P+ (4 x 4, row-major)
#pragma once

#include <cstdint>
#include <vector>

#include "beliefdrive/learn_data/belief_step.h"

namespace beliefdrive::learn::fused {

enum class Part : uint8_t {
  kPriorForces,  ///< F' = f^(x, u, eta)
  kRates,        ///< F, dx/dt and (optionally) A, G from x, u, eta and the learned terms
  kCovariance,   ///< P+ from P, A, G, q, Q' and the noise constants (CovarianceStep)
};

/// The inputs of kCovariance, the same way: P (4 x 4, row-major), A (4 x 4), with use_G G (4 x M,
/// row-major), q (M) and c_sigma (M), with use_Qprime Q' (10) and c_kappa (4 x 4), and with a
/// side-slope gain the lateral normal component. `lateral` is read only with roll_gain > 0.
/// (Each argument may be const: the torch model lists its tensors, the tape fills its variables.)
template <class Mat4, class Gmat, class Qvec, class Qpvec, class Noise, class T, class F>
void VisitCovarianceInputs(const StepSpec& spec, bool roll_gain, Mat4& P, Mat4& A, Gmat& G, Qvec& q, Qpvec& qprime,
                           Noise& noise, T& lateral, F&& f) {
  for (auto& row : P)
    for (auto& v : row) f(v);
  for (auto& row : A)
    for (auto& v : row) f(v);
  if (spec.use_G) {
    for (auto& row : G)
      for (int m = 0; m < spec.pi_count; ++m) f(row[static_cast<std::size_t>(m)]);
    for (int m = 0; m < spec.pi_count; ++m) f(q[static_cast<std::size_t>(m)]);
    for (int m = 0; m < spec.pi_count; ++m) f(noise.c_sigma[static_cast<std::size_t>(m)]);
  }
  if (spec.use_Qprime) {
    for (auto& v : qprime) f(v);
    for (auto& row : noise.c_kappa)
      for (auto& v : row) f(v);
  }
  if (roll_gain) f(lateral);
}

/// How a part is evaluated (not input columns: none of it is trained).
struct PartOptions {
  bool jacobians = false;        ///< kRates: A and G too (use_A or use_G)
  double roll_gain = 0.0;        ///< kCovariance: NoiseConstants::roll_gain
  bool trig_from_state = false;  ///< kPriorForces, kRates: StateTrigOf(p, x) in the part (no trig columns)
};

/// Calls f(T&) for every input scalar of a part, in the column order: the params (ForEachParam
/// order), the state (16), the controls (3), the terrain (normal 3, ground_z 4, wheel normals
/// 4 x 3), the state's trigonometry (9, unless trig_from_state), and for kRates the learned terms
/// (force 4, derivative 6, rpm_rate, steer_accel).
/// (Each argument may be const, as for VisitCovarianceInputs; `with_params` false skips the
/// params, which the torch model passes as one matrix.)
template <class Params_, class State_, class Controls_, class Terrain_, class Trig_, class Learned_, class F>
void VisitPartInputs(Part part, bool trig_from_state, Params_& p, State_& x, Controls_& u, Terrain_& terrain,
                     Trig_& trig, Learned_& learned, F&& f, bool with_params = true) {
  if (with_params) vehicle::ForEachParam(p, [&](auto, auto& v) { f(v); });
  for (auto& v : x) f(v);
  for (auto& v : u) f(v);
  for (auto& v : terrain.normal) f(v);
  for (auto& v : terrain.ground_z) f(v);
  for (auto& n : terrain.wheel_normal)
    for (auto& v : n) f(v);
  if (!trig_from_state)
    for (auto* v : {&trig.sin_yaw, &trig.cos_yaw, &trig.sin_roll, &trig.cos_roll, &trig.sin_pitch, &trig.cos_pitch,
                    &trig.wheel_angle, &trig.sin_wheel, &trig.cos_wheel})
      f(*v);
  if (part != Part::kRates) return;
  for (auto& v : learned.force) f(v);
  for (auto& v : learned.derivative) f(v);
  f(learned.rpm_rate);
  f(learned.steer_accel);
}

/// Number of output rows of a part.
int OutputCount(const StepSpec& spec, Part part, const PartOptions& options);

/// One input column: element r at data + r * stride, float or double.
struct Column {
  const void* data = nullptr;
  int64_t stride = 0;
  bool is_double = true;
};

/// One input's gradient: `rows` values at data, or (reduce) their sum at data[0]; data null where
/// the input needs none.
template <class F>
struct GradColumn {
  F* data = nullptr;
  bool reduce = false;
};

/// The part's outputs for `rows` rows (outputs: OutputCount x rows).
template <class F>
void Forward(const StepSpec& spec, Part part, const PartOptions& options, int rows, const Column* inputs, F* outputs);

/// The vector-Jacobian product: output_grads (OutputCount x rows, row-major) times d(outputs) /
/// d(inputs), written to grads[i] for every input i with grads[i].data set. Re-evaluates the
/// part (the forward keeps nothing).
template <class F>
void Backward(const StepSpec& spec, Part part, const PartOptions& options, int rows, const Column* inputs,
              const F* output_grads, const GradColumn<F>* grads);

}  // namespace beliefdrive::learn::fused

// ---- the step's networks ------------------------------------------------------------------------
//
// zeta_mu, zeta_Q (an LSTM cell, PyTorch's gate order i, f, g, o, then a tanh MLP on [x, h']) and
// the delay networks (a tanh MLP) as single autograd nodes too: on tensors each is ~50 operator
// calls forward and as many backward per step. Row-major [rows, width] buffers; with groups G,
// rows [g n, (g + 1) n) (n = rows / G) use group g's copy of every grouped parameter.

namespace beliefdrive::learn::fused {

struct NetLayout {
  bool recurrent = false;
  bool x_feature_major = false;  ///< x (and dx) as [F, rows] instead of [rows, F]
  int in = 0;               ///< F: width of x
  int hidden = 0;           ///< H (recurrent)
  std::vector<int> widths;  ///< output width of each head layer (tanh on all but the last)
  int groups = 1;
  int head_in() const { return recurrent ? in + hidden : in; }
};

/// A parameter: [out, in] / [out] shared by all rows, or [G, out, in] / [G, out] (grouped).
template <class F>
struct NetParam {
  const F* data = nullptr;
  bool grouped = false;
};

template <class F>
struct NetParams {
  NetParam<F> w_ih, w_hh, b_ih, b_hh;  ///< [4H, F], [4H, H], [4H], [4H] (recurrent)
  std::vector<NetParam<F>> w, b;       ///< head layer l: [widths[l], width of its input], [widths[l]]
};

/// Gradient buffers of the parameters, shaped as they are; null where none is needed.
template <class F>
struct NetGrads {
  F *w_ih = nullptr, *w_hh = nullptr, *b_ih = nullptr, *b_hh = nullptr;
  std::vector<F*> w, b;
};

/// y [rows, widths.back()] and, recurrent, the new state h_out, c_out [rows, H] from x [rows, F]
/// and h, c [rows, H].
template <class F>
void NetForward(const NetLayout& layout, const NetParams<F>& params, int rows, const F* x, const F* h, const F* c, F* y,
                F* h_out, F* c_out);

/// The gradients of a loss with respect to x, h, c (each null where not needed) and the
/// parameters (grads), given its gradients dy, dh_out, dc_out with respect to the outputs.
/// Parameter gradients are written, not accumulated.
template <class F>
void NetBackward(const NetLayout& layout, const NetParams<F>& params, int rows, const F* x, const F* h, const F* c,
                 const F* dy, const F* dh_out, const F* dc_out, F* dx, F* dh, F* dc, const NetGrads<F>& grads);

}  // namespace beliefdrive::learn::fused
