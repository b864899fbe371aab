// Delay-model training (paper, "Delay Models"): the brake, engine and steering delay systems are
// fitted by MSE on the CAN labels of the delay states, separately from the rest of the model and
// with the true forward velocity v_x from the state estimator in place of the prediction.
//
// Windows of `horizon` steps are cut from each trajectory of a TrajectoryBatch (non-overlapping,
// starting at t = 0, horizon, 2 horizon, ... while they fit in T). Each is rolled out by forward
// Euler over the delay states only, (b, e, delta, ddelta/dt), from the true values at the window
// start, with vehicle::DelayDerivatives and the model's delay networks (SetDelayTerms), reading
// v_x from targets at every step. Loss: the mean over windows and steps 1..horizon of
//   ( (b^ - b)^2 + ((e^ - e) 1e-3)^2 + ((delta^ - delta) 1e-2)^2 ) / channels
// (brake pressure in [0, 1], RPM in kRPM, steering in 100 CAN deg: each error of order 0.01-0.1,
// the network input scales; channels = 3, or 2 without the rpm term when delay.engine is none).
// delta-dot is rolled out but not in the loss (the CAN bus gives the angle).
//
// Trained: the brake rise/fall gamma constants, the steering gamma constants and steer_damping,
// zeta_delta's net (steer: learned) and zeta_e's net (engine: learned). The parametric engine lag
// constants stay fixed (they are zeta_e's prior). Each constant c is optimised as
// c = c_start + s z with z starting at 0 and s = max(|c_start|, a floor per constant), so one Adam
// learning rate is a relative step for every constant (they span 1e-2 .. 1.4e4); steer_damping
// is kept >= 0. The epoch with the lowest validation loss is kept (the start counts as epoch -1).
// Deterministic for a seed on one build (epoch e shuffles with torch::manual_seed(seed + e)).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "beliefdrive/learn/hybrid_model.h"

namespace beliefdrive::learn {

struct DelayFitOptions {
  int epochs = 50;
  int batch = 64;     ///< windows per minibatch
  double lr = 1e-2;   ///< Adam; relative step for the fit constants (see above)
  double clip = 1.0;  ///< global gradient-norm clip; <= 0 disables
  uint64_t seed = 0;
  int horizon = 50;  ///< window length [steps] (1 s at dt = 0.02); <= 0 or > T: the batch horizon T
};

/// Root-mean-square errors of the rolled-out delay states over every window step.
struct DelayRmse {
  double brake = 0.0;  ///< [normalised pressure]
  double rpm = 0.0;    ///< [RPM]; NaN when delay.engine is none (the log has no RPM)
  double steer = 0.0;  ///< [CAN deg]
};

struct DelayFitSummary {
  DelayRmse train_before, train_after, val_before, val_after;
  int64_t train_windows = 0, val_windows = 0, horizon = 0;
  std::vector<double> train_loss;  ///< per epoch: mean loss of the epoch's minibatches
  std::vector<double> val_loss;    ///< per epoch: validation loss after it
  double val_loss_before = 0.0;
  int best_epoch = -1;  ///< -1: no epoch improved on the start, which was kept
  /// A few lines: windows, best epoch, RMSE before/after per channel on train and val.
  std::string Report() const;
};

/// Fits the delay models of `model` (see the file comment) and leaves it at the best epoch.
/// @throws std::invalid_argument for invalid batches, a dtype/device other than the model's, or a
///         model without vehicle dynamics; std::runtime_error for a non-finite loss.
DelayFitSummary FitDelayModels(HybridBeliefModel& model, const TrajectoryBatch& train, const TrajectoryBatch& val,
                               const DelayFitOptions& options);

/// RMSE of the delay rollout over `batch` with the model's current delay models.
DelayRmse EvaluateDelayModels(HybridBeliefModel& model, const TrajectoryBatch& batch, int horizon);

/// Copies the delay models (delay networks and DelayFitConstantNames constants) from one model to
/// another, e.g. one fit shared by every variant (paper: "the same delay models for all comparisons").
/// @throws std::invalid_argument when the two configs' delay blocks differ.
void CopyDelayModels(HybridBeliefModel& from, HybridBeliefModel& to);

}  // namespace beliefdrive::learn
