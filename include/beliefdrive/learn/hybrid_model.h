// The hybrid belief-space dynamics model of the paper ("Methods: Belief Dynamics Learning"),
// trained with LibTorch:
//
//   F'_t  = f^(x_t, u_t, y_t)                              parametric forces (vehicle/model.h)
//   F_t   = F'_t + zeta_mu(x_t, u_t, y_t, F'_t)            mean network (force space; or "D": d/dt)
//   x_t+1 = x_t + dt h(F_t)                                forward Euler (vehicle::StateDerivative)
//   P_t+1 = A_t P_t A_t^T + Q_t dt                         belief::Propagate, A from dual numbers
//   Q_t   = G_t diag(sigmoid(q_t) c_sigma) G_t^T + kappa(Q'_t) c_kappa     belief::StructuredProcessNoise
//   [q_t, Q'_t] = zeta_Q(x_t, u_t, y_t, F_t)               uncertainty network
//
// and the trajectory loss (eq. loss_function)
//
//   L = sum_{t=0..T} 0.5 e_t^T P_t^-1 e_t + 0.5 ln|P_t| + || c_pi (pi_t - pi^_t) ||_2,   e_t = x~_t - x~^_t
//
// (no 0.5 n ln(2 pi) constant; pi here are the regularised states outside x~: (v_y, yaw_rate) in
// the baseline, all 12 in the "Full" loss modes; the norm is sqrt(sum^2 + 1e-12) so its gradient
// is finite at zero error). Every ablation variant is a ModelConfig (model_config.h).
//
// Tensors: float64 or float32, CPU or CUDA; the model takes the dtype/device of its parameters
// (Module::to) and the batch must match.
#pragma once

#include <array>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <torch/torch.h>

#include "beliefdrive/learn/torch_timing.h"
#include "beliefdrive/learn_data/belief_step.h"
#include "beliefdrive/learn_data/model_config.h"
#include "beliefdrive/learn_data/model_file.h"
#include "beliefdrive/vehicle/jacobians.h"
#include "beliefdrive/vehicle/model.h"
#include "beliefdrive/vehicle/params.h"

namespace beliefdrive::learn {

/// Channels of one history frame, in this order: the 16 states (vehicle::StateIndex), the 3
/// controls (vehicle::ControlIndex) and the terrain normal eta (x, y, z; yaw-aligned body frame).
inline constexpr int kHistoryChannels = int{vehicle::kStateSize} + int{vehicle::kControlSize} + 3;
inline constexpr int kHistControl = vehicle::kStateSize;          ///< first control channel
inline constexpr int kHistNormal = int{vehicle::kStateSize} + int{vehicle::kControlSize};  ///< first normal channel

/// A batch of B trajectories with horizon T steps (training and evaluation input).
///
///   history  [B, H, kHistoryChannels]  the H = round(tau / dt) frames before t0 (oldest first);
///                                      H may be 0. The init network runs over these H frames
///                                      followed by the frame at t0 (x0, controls[:,0], normal[:,0]),
///                                      so tau = 0 still initialises from the current state.
///                                      With an init network H must equal round(tau / dt);
///                                      without one the history is not read.
///   x0       [B, 16]                   state at t0 (vehicle::StateIndex layout, units of state.h)
///   controls [B, T, 3]                 u_t applied from step t to t+1 (throttle, brake, steer)
///   normal   [B, T, 3]                 eta_t seen at the TRUE state x_t (paper: y_t is logged data
///                                      during training); ground under the wheels is taken flat at
///                                      p_z (the suspension states are not in the loss)
///   targets  [B, T+1, 16]              true states x_0..x_T (targets[:,0] is normally x0)
///
/// All tensors share one dtype (float32 or float64) and device.
struct TrajectoryBatch {
  torch::Tensor history, x0, controls, normal, targets;
  /// False when the logs have no engine RPM (the rpm columns are a placeholder): evaluation then
  /// reports no rpm error. Slice/Index/To keep it.
  bool rpm_measured = true;

  int64_t batch() const { return x0.size(0); }
  int64_t horizon() const { return controls.size(1); }
  /// Shapes, dtypes and finiteness; false with the first problem in *error.
  bool IsValid(std::string* error) const;
  TrajectoryBatch To(torch::Device device, torch::Dtype dtype) const;
  /// Rows [begin, end) of every tensor.
  TrajectoryBatch Slice(int64_t begin, int64_t end) const;
  /// Rows by index (an int64 tensor), e.g. a shuffled minibatch.
  TrajectoryBatch Index(const torch::Tensor& rows) const;
};

/// What one forward pass over a batch produces.
struct ForwardResult {
  torch::Tensor loss;        ///< [B] per-trajectory loss: nll + reg (eq. loss_function)
  torch::Tensor nll;         ///< [B] sum over t = 0..T of 0.5 e^T P^-1 e + 0.5 ln|P|
  torch::Tensor reg;         ///< [B] sum over t of || c_pi (pi - pi^) ||_2 (zero in loss mode "less")
  torch::Tensor nll_steps;   ///< [B, T+1] the NLL term per step
  torch::Tensor means;       ///< [B, T+1, 16] predicted states (means[:,0] = x0)
  torch::Tensor covariances; ///< [B, T+1, 4, 4] predicted P over x~ = (p_x, p_y, yaw, v_x)
  int64_t jittered = 0;      ///< number of (trajectory, step) covariances that needed a diagonal jitter
  double max_jitter = 0.0;   ///< the largest jitter added (0 when none)
};

/// The NLL terms 0.5 e^T P^-1 e + 0.5 ln|P| of eq. loss_function for a batch of covariances
/// P [..., n, n] and errors e [..., n] (no 0.5 n ln 2pi). A P that is not positive definite (a
/// Cholesky failure) gets s * jitter, s * 10 jitter, ... (up to s * 1e12 jitter) added to its
/// diagonal, s = n max_ij |P_ij| (which bounds |lambda_min|), until it factors; the number of such
/// matrices and the largest absolute jitter are written to *jittered / *max_jitter (may be null).
/// Returns [...]. Non-finite P or e give non-finite results (callers check).
torch::Tensor GaussianNll(const torch::Tensor& P, const torch::Tensor& e, double jitter, int64_t* jittered,
                          double* max_jitter);

/// Names of the fit constants that are trainable for a config: the force-model and transform
/// constants when training.train_fit_constants, plus the delay-model constants in loss modes TA and
/// TA Full. Geometry, suspension and engine-lag constants stay fixed.
std::vector<std::string> TrainableFitConstants(const ModelConfig& config);

class HybridBeliefModelImpl;
struct ParameterGroups;  // hybrid_model.cc: the leaves of BeginGroups

/// Names of the delay-model fit constants of vehicle::Params: brake rise/fall gamma (c0..c2),
/// steering gamma (c0..c2) and steer_damping (the parametric steering term, also the prior of
/// zeta_delta). Trained by Train() only in TA / TA Full, and always by FitDelayModels
/// (delay_training.h).
std::vector<std::string> DelayFitConstantNames();


/// What the runtime's map rollout adds to the training-time forward pass
/// (runtime::RolloutRequest::terrain and ::gains), for a LibTorch rollout that does the same work:
/// the terrain under the wheels is read from a map at each step's predicted state (per-wheel
/// elevation and normals, bilinear, rotated into the yaw-aligned body frame, their normalised mean;
/// unknown or off-map wheels flat at p_z, as runtime::TerrainAt) instead of the batch's logged
/// normals, and the covariance propagates with A - B K E. Training never sets it; the benchmark's
/// LibTorch baseline and the parity test of the terrain coupling do.
struct RolloutEnvironment {
  /// (z, nx, ny, nz) per cell, [size_x * size_y, 4], column-major (cell (i, j) at i + j * size_x)
  /// as runtime::TerrainView, in the model's dtype. Undefined: the batch's normals.
  torch::Tensor cells;
  int64_t size_x = 0, size_y = 0;
  double top_x = 0.0, top_y = 0.0;  ///< the map's +x, +y corner [m]
  double resolution = 1.0;          ///< [m]
  std::optional<vehicle::FeedbackGains> gains;  ///< none: open loop

  /// The map of `terrain` (copied into a tensor of `dtype`) and `gains`.
  /// @throws std::invalid_argument if the cell count does not match the sizes.
  static RolloutEnvironment On(const TerrainCells& terrain, torch::Dtype dtype,
                               std::optional<vehicle::FeedbackGains> gains = std::nullopt);
};

/// The model. Parameters are named: "fit_<field>" (vehicle::Params fields, see
/// TrainableFitConstants; the fixed ones are buffers), "noise_*" (c_sigma, c_kappa, constant q/Q'
/// when architecture.uncertainty is none, meta P0), and the submodules "init", "mean", "unc"
/// (networks) and "delay" (zeta_e as "delay.engine.l<i>.*", zeta_delta as "delay.steer.l<i>.*",
/// present with ModelConfig::HasDelayNetworks()). The delay networks' parameters have
/// requires_grad false unless config.TrainDelayModels() (Train() then leaves them unchanged);
/// FitDelayModels trains them. A model without mean/uncertainty/init networks and with parametric
/// delay models has only "fit_" and "noise_" parameters.
class HybridBeliefModelImpl : public torch::nn::Module {
 public:
  /// @throws std::invalid_argument when !config.IsValid().
  HybridBeliefModelImpl(const ModelConfig& config, const vehicle::Params<double>& params);

  /// Rolls out the mean and covariance over the batch horizon and evaluates the loss. With
  /// delay.engine none the rpm columns of x0, history and targets are replaced by
  /// delay.rpm_reference (the batch's rpm values are ignored).
  ForwardResult forward(const TrajectoryBatch& batch);
  /// The same with a map and closed-loop gains (RolloutEnvironment); null: forward(batch). With a
  /// map the batch's normals are not read (the init network's t0 frame sees the map at x0).
  ForwardResult forward(const TrajectoryBatch& batch, const RolloutEnvironment* environment);

  const ModelConfig& config() const { return config_; }
  /// Current fit constants (detached, as doubles).
  vehicle::Params<double> FitConstants() const;
  /// Clamps every trainable fit constant into its vehicle::ParamBound (projected gradient descent:
  /// Train() calls it after each optimiser step, so the exported constants pass the loader).
  /// Returns how many constants it moved.
  int ProjectFitConstants();
  /// Number of scalar entries in network (non-"fit_", non-"noise_") parameters.
  int64_t NetworkParameterCount() const;
  /// The trained model as an export file (model_file.h): config, fit constants, every other
  /// parameter as a float64 array.
  ModelFile Export();
  /// The side-slope inflation of Q (learn_data/belief_step.h, NoiseConstants::roll_gain): 0
  /// unless set post hoc (CalibrateRollNoise); not a trained parameter. Exported as
  /// kRollGainArray when not 0.
  double roll_gain() const { return roll_gain_; }
  /// @throws std::invalid_argument unless gain is finite and >= 0.
  void set_roll_gain(double gain);
  /// Whether forward evaluates the step's physics (F', the rates, A and G) as fused autograd
  /// nodes (learn/fused_physics.h: one node per part and step instead of one per scalar
  /// operation; the same functions, so the same values and gradients to rounding) or as tensor
  /// operations. On by default; the fused parts run on CPU tensors (others take the tensor path).
  /// `bench model` turns it off for its LibTorch baseline, which measures tensor operations.
  bool fused_physics() const { return fused_physics_; }
  void set_fused_physics(bool on) { fused_physics_ = on; }
  /// The pi list in use (config.EffectivePi()).
  const std::vector<vehicle::PiVariable>& pi() const { return pi_; }
  /// The fit constants as 0-d tensors (the module's "fit_" parameters and buffers).
  const vehicle::Params<torch::Tensor>& params() const { return params_; }

  /// ModelOptions of the mean dynamics: dt, learned_engine (engine learned or none), learned_steer.
  vehicle::ModelOptions DynamicsOptions() const;
  /// Sets learned->rpm_rate and learned->steer_accel from the delay models at the state x (reads
  /// kVx, kRpm, kSteer, kSteerRate; [B] each) and controls u ([B] each), with the constants p
  /// (params(), or a copy holding other delay constants as FitDelayModels uses):
  ///   engine learned: zeta_e = (target(v_x, u_t) - e) / rpm_time_constant + kEngineNetScale net(v_x, u_t, e 1e-3)
  ///   engine none:    0 (the rpm state is frozen);  parametric: left unchanged (unused)
  ///   steer learned:  zeta_delta = -steer_damping d(delta)/dt + kSteerNetScale net(v_x, delta/100, ddelta/100, u_delta)
  ///   steer parametric: left unchanged (unused).
  void SetDelayTerms(const vehicle::Params<torch::Tensor>& p, const vehicle::State<torch::Tensor>& x,
                     const vehicle::Controls<torch::Tensor>& u, vehicle::LearnedTerms<torch::Tensor>* learned);
  /// The parameters of the delay networks (empty without them).
  std::vector<torch::Tensor> DelayNetworkParameters();

  /// Grouped evaluation (training.groups; docs/learning.md, "Grouped minibatches"): until
  /// EndGroups, forward takes a batch of `groups` equal minibatches stacked by rows (group g =
  /// rows [g n, (g + 1) n)) and evaluates group g with its own copy of every trainable parameter.
  /// The copies are returned, in parameters() order of the trainable ones: leaves of shape
  /// [groups, <the parameter's shape>] holding the parameter's value, so that one backward pass
  /// of the groups' summed losses leaves group g's gradient in leaf.grad()[g]. Fixed parameters
  /// and buffers are shared. The mean and covariance equal `groups` separate passes to rounding.
  /// `step` (optional; empty or one tensor per trainable parameter, undefined for none): group g
  /// evaluates at the parameter + g step instead, each trainable fit constant projected into its
  /// bound (the trainer's prediction of where its next steps take the parameters).
  /// @throws std::invalid_argument if groups < 1 or `step` has the wrong length or a wrong shape.
  std::vector<torch::Tensor> BeginGroups(int64_t groups, const std::vector<torch::Tensor>& step = {});
  /// Back to one set of parameters for every row.
  void EndGroups();

 private:
  struct Nets;
  ModelConfig config_;
  StepSpec spec_;  ///< config_ resolved for the shared belief step
  std::vector<vehicle::PiVariable> pi_;
  vehicle::Params<torch::Tensor> params_;
  std::shared_ptr<Nets> nets_;
  torch::Tensor log_noise_scale_;   ///< [M] log c_sigma
  torch::Tensor log_kappa_scale_;   ///< [10] log c_kappa (packed upper triangle)
  torch::Tensor const_q_, const_qprime_;  ///< constant q [M] / Q' [10] when there is no uncertainty net
  torch::Tensor meta_p0_;           ///< [4] or [10] for init.p0 = meta
  double roll_gain_ = 0.0;
  bool fused_physics_ = true;
  /// Grouped evaluation (BeginGroups): the group count and each trainable parameter's leaf by
  /// the parameter's TensorImpl; null when off.
  std::shared_ptr<ParameterGroups> groups_;
};
TORCH_MODULE(HybridBeliefModel);

/// A model rebuilt from an export file (float64, CPU).
/// @throws std::invalid_argument when an array is missing, extra or of the wrong shape.
HybridBeliefModel ImportModel(const ModelFile& file);

}  // namespace beliefdrive::learn
