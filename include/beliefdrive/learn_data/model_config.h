// One YAML file describes one learned-model variant (DESIGN.md 3): every switch of the paper's
// ablation study ("Multistep Belief Space Dynamics Learning", section "Ablation Studies") is a field
// here, not a copy of the model code. docs/learning.md maps each paper key (D, No P, No A, No G,
// HQ, Large Q, No Prior, C, M FNN, U LSTM, All FNN, All LSTM, Meta/Pred, D/ND, Less, Full, TA,
// TA Full, tau) to the fields below and describes the presets in configs/models/.
//
// This header does not depend on LibTorch.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "beliefdrive/belief/process_noise.h"
#include "beliefdrive/vehicle/jacobians.h"

namespace beliefdrive::learn {

/// Which mean dynamics the model integrates.
enum class Dynamics {
  kVehicle,           ///< the parametric RZR model (vehicle/model.h) plus learned compensation
  kConstantVelocity,  ///< v_x, v_y, yaw_rate held at x0; positions and yaw integrated (a baseline)
};

/// Network kind of zeta_mu / zeta_Q.
enum class NetKind {
  kILstm,  ///< initialised LSTM: h0, c0 from the init network (paper's I-LSTM)
  kLstm,   ///< LSTM started from h0 = c0 = 0 ("U LSTM", "M LSTM", tau = None)
  kFnn,    ///< feed-forward network on the current inputs only ("M FNN", "All FNN")
  kNone,   ///< no network: zero compensation (mean) or constant trainable outputs (uncertainty)
};

/// How P0 (4 x 4 over x~) is obtained.
enum class P0Mode {
  kFixed,      ///< p0_fixed * I (paper: 1e-5; ours 1e-3, see p0_fixed)
  kMeta,       ///< one trainable matrix shared by all trajectories ("Meta")
  kPredicted,  ///< an output head of the init network ("Pred")
};

/// Loss variants of the paper's "loss structure" ablation.
enum class LossMode {
  kBaseline,  ///< NLL on x~ + c_pi L2 on (v_y, yaw_rate); delay models fixed
  kLess,      ///< NLL on x~ only ("Less")
  kFull,      ///< NLL on x~ + c_pi L2 on every state outside x~ ("Full")
  kTrainAll,  ///< as kBaseline but the delay-model constants are trained ("TA"), no loss on delay states
  kTrainAllFull,  ///< as kFull with the delay-model constants trained ("TA Full")
};

/// Learning-rate schedule.
enum class Schedule { kConstant, kStep, kCosine };
/// "constant", "step" or "cosine" (the YAML spelling).
std::string_view ScheduleName(Schedule s);

/// Engine delay model (paper, "Delay Models": de/dt = zeta_e).
enum class EngineDelay {
  kParametric,  ///< the first-order lag of vehicle/model.h (rpm_* fit constants)
  kLearned,     ///< zeta_e: the lag as a prior plus an FNN on (v_x, u_t, e * 1e-3) [RPM/s]
  kNone,        ///< the log has no RPM: e frozen at delay.rpm_reference (de/dt = 0)
};

/// Steering delay model: d^2 delta/dt^2 = gamma(delta - u_delta; c_delta) + this term.
enum class SteerDelay {
  kParametric,  ///< viscous damping -steer_damping * d(delta)/dt
  kLearned,     ///< zeta_delta: the damping as a prior plus an FNN on (v_x, delta/100, ddelta/100, u_delta)
};

struct ModelConfig {
  std::string name = "bline";  ///< free text, written into exported models

  struct Structure {
    Dynamics dynamics = Dynamics::kVehicle;
    bool force_space = true;   ///< false: "D" (zeta_mu corrects d/dt of the 6 force-model states directly)
    bool parametric = true;    ///< false: "No P" (parametric forces f^ replaced by 0; needs use_A = use_G = false)
    bool use_A = true;         ///< false: "No A" (A = I in P+ = A P A^T + Q dt)
    bool use_G = true;         ///< the structured term G diag(sigmoid(q) c_sigma) G^T (baseline: q only)
    bool use_Qprime = false;   ///< the unstructured term kappa(Q') ("No G": Q' only; "HQ": both)
    belief::NoiseForm noise_form = belief::NoiseForm::kPaper;  ///< kappa: paper (sigmoid/tanh) or psd
    bool large_q = false;      ///< "Large Q": pi = every state outside x~ and every force
    /// pi when !large_q; the paper's baseline is (brake, steer, v_y, F_x).
    std::vector<vehicle::PiVariable> pi = {vehicle::kBaselinePi.begin(), vehicle::kBaselinePi.end()};
    bool prior_inputs = true;  ///< false: "No Prior" (F' and F are not network inputs)
    bool combined = false;     ///< "C": one network produces mean and uncertainty outputs
  } structure;

  struct Architecture {
    NetKind mean = NetKind::kILstm;
    NetKind uncertainty = NetKind::kILstm;
  } architecture;

  struct Init {
    P0Mode p0 = P0Mode::kFixed;
    bool p0_diagonal = true;   ///< "D" (diagonal) vs "ND" (full, PSD form) for meta / predicted P0
    /// The fixed diagonal of P0 (m², rad², (m/s)²), and the floor added to learned P0. It is the
    /// state estimator's error variance: the paper's 1e-5 suits its 400 Hz LIO odometry; our
    /// simulator's estimator has 2 cm / 3 cm/s white noise (sim/sensors.h), so x0 and every target
    /// carry ~1e-3 of error variance, and 1e-5 left the first steps far outside the ellipsoids
    /// (docs/learning.md, "Shipped models").
    double p0_fixed = 1e-3;
    double p0_scale = 1e-2;    ///< learned P0 entries are sigmoid(.) * p0_scale (+ p0_fixed on the diagonal)
    double tau = 0.2;          ///< history length for the init network [s]; < 0 means "None" (no init network)
  } init;

  struct Loss {
    LossMode mode = LossMode::kBaseline;
    double c_pi = 0.2;          ///< regularisation weight on the states outside x~
    double jitter = 1e-9;       ///< first diagonal jitter tried when a P is not positive definite
  } loss;

  struct Sizes {
    int predictor_hidden = 4;   ///< LSTM hidden/cell size of zeta_mu and zeta_Q
    int output_width = 20;      ///< width of the output network's hidden layers
    int output_depth = 1;       ///< number of hidden layers in the output network (0: linear)
    int init_hidden = 20;       ///< init LSTM hidden size
    int init_output = 100;      ///< width of the init output layer (0: linear map to h0, c0, P0)
    std::vector<int> fnn_widths = {128, 64};  ///< hidden widths of an FNN zeta
  } sizes;

  struct Training {
    int epochs = 50;
    int batch = 64;
    double lr = 1e-3;
    Schedule schedule = Schedule::kConstant;
    int step_epochs = 10;       ///< kStep: multiply lr by step_gamma every step_epochs
    double step_gamma = 0.5;
    double clip = 1.0;          ///< global gradient-norm clip; <= 0 disables
    /// Polyak (exponential moving) average of the parameters, updated after every step with this
    /// decay: validation, the best-epoch selection and the exported model use the average, which
    /// smooths the epoch-to-epoch jumps of the validation loss. 0: off; else in (0, 1).
    double ema_decay = 0.0;
    /// Minibatches per pass (docs/learning.md, "Grouped minibatches"): `groups` consecutive
    /// minibatches of the epoch are evaluated in one batched forward + backward pass at the same
    /// parameters, each with its own copy of them, and then take their `groups` optimiser steps in
    /// order. The step count and each step's minibatch are those of groups = 1; a step's gradient
    /// is up to groups - 1 steps old. 1: off. One worker thread per process; data-parallel ranks
    /// each evaluate their share of every minibatch of a group in one pass.
    int groups = 1;
    /// With groups > 1: minibatch g of a group is evaluated at the parameters extrapolated g
    /// optimiser steps ahead along Adam's current update (weight prediction, as SpecTrain's for
    /// pipelined training), so that its gradient is taken near where its step applies it. false:
    /// every minibatch of a group at the group's parameters.
    bool group_lookahead = true;
    /// Train in float32 (validation too); the model returns to float64 afterwards, so the exported
    /// file and the caller see float64. ~3x faster at large batches (docs/performance.md).
    bool float32 = false;
    uint64_t seed = 0;
    bool train_fit_constants = true;  ///< force-model and transform constants are trainable
  } training;

  /// Delay models (docs/learning.md, "Delay models"). Ignored by constant_velocity dynamics.
  struct Delay {
    EngineDelay engine = EngineDelay::kLearned;
    SteerDelay steer = SteerDelay::kLearned;
    double rpm_reference = 3000.0;   ///< e_ref [RPM] of engine: none (F_x = P(e_ref) P(u_t))
    std::vector<int> widths = {16};  ///< tanh hidden widths of zeta_e and zeta_delta (empty: linear)
  } delay;

  double dt = 0.02;  ///< Euler step [s] (DESIGN.md 3)

  /// The pi list actually used (kAllPi when large_q).
  std::vector<vehicle::PiVariable> EffectivePi() const;
  /// Whether an init network exists (some I-LSTM, or a predicted P0, and tau >= 0).
  bool HasInitNetwork() const;
  /// Delay-model constants are trainable (TA, TA Full).
  bool TrainDelayModels() const { return loss.mode == LossMode::kTrainAll || loss.mode == LossMode::kTrainAllFull; }
  /// The vehicle dynamics has a delay network ("delay" submodule: zeta_e and/or zeta_delta).
  bool HasDelayNetworks() const {
    return structure.dynamics == Dynamics::kVehicle &&
           (delay.engine == EngineDelay::kLearned || delay.steer == SteerDelay::kLearned);
  }
  /// Full-state regularisation (Full, TA Full).
  bool FullRegularisation() const { return loss.mode == LossMode::kFull || loss.mode == LossMode::kTrainAllFull; }

  /// False with the first problem in *error (when non-null) for inconsistent switches.
  bool IsValid(std::string* error) const;
};

/// Parses a model YAML (docs/learning.md lists every key). Missing keys keep their defaults;
/// unknown keys, wrong types and an invalid combination throw io::InputError naming the source and field.
ModelConfig ParseModelConfigYaml(const std::string& text, const std::string& source);
ModelConfig LoadModelConfigYaml(const std::string& path);
/// Every field, loadable by ParseModelConfigYaml (round trip).
std::string ModelConfigToYaml(const ModelConfig& config);

std::string_view NetKindName(NetKind k);
std::string_view LossModeName(LossMode m);
std::string_view EngineDelayName(EngineDelay e);
std::string_view SteerDelayName(SteerDelay s);
/// Name of a pi entry: a state name (vehicle::kStateNames) or a force name (vehicle::kForceNames).
std::string PiName(const vehicle::PiVariable& v);

}  // namespace beliefdrive::learn
