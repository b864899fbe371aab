// Training loop for HybridBeliefModel (paper: Adam, 50 epochs, the epoch with the lowest mean
// validation loss is kept). Deterministic for a seed on one build: epoch e shuffles with
// torch::manual_seed(seed + e), so a resumed run repeats the uninterrupted one.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "beliefdrive/learn/distributed.h"
#include "beliefdrive/learn/hybrid_model.h"

namespace beliefdrive::learn {

struct EpochSummary {
  int epoch = 0;            ///< 0-based
  double lr = 0.0;
  double train_loss = 0.0;  ///< mean per-trajectory loss over the epoch's minibatches
  /// Mean per-trajectory validation loss, NLL + the c_pi regularisation (eq. loss_function; the
  /// paper reports this for every variant "for consistency"): the selection metric.
  double val_loss = 0.0;
  double val_median = 0.0;  ///< median per-trajectory validation loss (NLL + c_pi term)
  double val_nll = 0.0;     ///< mean per-trajectory validation NLL alone
  int64_t jittered = 0;     ///< covariances that needed jitter in this epoch's training batches
  double seconds = 0.0;
};

struct TrainOptions {
  /// When non-empty: after every epoch the model, the optimiser and the progress are written to
  /// <checkpoint_dir>/{model.pt, optimizer.pt, best.pt (best epoch's parameters), progress.txt,
  /// ema.pt (the parameter average, with training.ema_decay > 0)} (the directory must exist).
  std::string checkpoint_dir;
  /// Continue from the checkpoint in checkpoint_dir (fails when none is there).
  bool resume = false;
  /// Called after every epoch (progress output); may be empty.
  std::function<void(const EpochSummary&)> on_epoch;
  /// Called after every minibatch with the trajectories done so far in the epoch, the epoch's
  /// size and the running mean training loss (a progress bar); may be empty.
  std::function<void(int epoch, int64_t done, int64_t total, double running_loss)> on_batch;
  /// Data-parallel training (distributed.h): every rank passes the same model, batches and
  /// options; each evaluates its share of every global minibatch (rows [r n / W, (r+1) n / W) of
  /// the shuffled minibatch of n), the gradients of the global mean loss are summed across ranks
  /// and every rank takes the same step. Validation is shared the same way. Only rank 0 writes
  /// checkpoints. nullptr: one process.
  std::shared_ptr<Communicator> communicator;
  /// Worker threads in one process (ignored with a communicator): each evaluates a contiguous
  /// share of every minibatch, forward and backward, and of the validation set; the gradients of
  /// the shares are summed in share order, so a run is deterministic for a thread count (the
  /// sums differ from one thread's loss.mean() in the last bits). The step is bound by operator
  /// dispatch, which LibTorch's intra-op threads do not spread; set torch::set_num_threads(1)
  /// (as RunTrainRecipe does) so the workers do not also fork OpenMP teams.
  int threads = 1;
};

struct TrainSummary {
  std::vector<EpochSummary> epochs;  ///< every epoch run (including those before a resume)
  int best_epoch = -1;
  double best_val_loss = 0.0;  ///< the best epoch's val_loss (NLL + c_pi term)
  /// One line: epochs, best epoch and its validation loss.
  std::string BriefReport() const;
  /// One line per epoch.
  std::string FullReport() const;
};

/// Trains with the model's config().training (Adam, batch, lr, schedule, clip, seed, epochs) and
/// leaves the model at the best epoch's parameters. With training.float32 a float64 model and
/// float64 batches are trained in float32 and the model is float64 again on return (the
/// checkpoints then hold float32 tensors; resume with the same setting).
/// @throws std::invalid_argument for invalid batches, std::runtime_error for a non-finite loss
///         or a missing/corrupt checkpoint when resuming.
TrainSummary Train(HybridBeliefModel& model, const TrajectoryBatch& train, const TrajectoryBatch& val,
                   const TrainOptions& options);

/// One minibatch's gradients of its mean loss, written to the trainable parameters' grad (one
/// thread: loss.mean().backward(), accumulating into what is there; threads > 1: contiguous row
/// shares on their own threads, their gradients summed in share order and set as grad). Returns
/// the mean loss; a non-finite loss computes no gradient. *jittered (may be null): covariances
/// that needed jitter. What Train runs per step; exposed for bench/train_bench.
double MinibatchGradients(HybridBeliefModel& model, const TrajectoryBatch& minibatch, int threads, int64_t* jittered);

/// The gradients of `groups` minibatches at the same parameters in one pass (training.groups):
/// `minibatches` holds them stacked by rows (minibatch g = rows [g n, (g + 1) n)). Returns each
/// minibatch's mean loss; (*grads)[g][i] is minibatch g's gradient of the i-th trainable parameter
/// (parameters() order, those with requires_grad; undefined where the loss does not reach it). No
/// gradient is computed when a loss is non-finite. `step`: minibatch g is evaluated at the
/// parameters + g step (HybridBeliefModel::BeginGroups); empty: all at the parameters.
/// `normaliser` > 0: a minibatch's loss is its rows' summed loss / normaliser instead of their mean
/// (a rank's share of a global minibatch of that size). What Train runs per group; exposed for
/// bench/train_bench and the tests.
/// @throws std::invalid_argument unless the rows split into `groups` equal minibatches.
std::vector<double> GroupedMinibatchGradients(HybridBeliefModel& model, const TrajectoryBatch& minibatches, int64_t groups,
                                              std::vector<std::vector<torch::Tensor>>* grads, int64_t* jittered,
                                              const std::vector<torch::Tensor>& step = {}, double normaliser = 0.0);

/// Adam's next update of each parameter in `params` if its gradient were its current first-moment
/// estimate (lr m^ / (sqrt(v^) + eps), negated, with the bias corrections of the step count so far):
/// the lookahead of training.group_lookahead. Undefined for a parameter without optimiser state.
std::vector<torch::Tensor> AdamLookaheadStep(torch::optim::Adam& optimizer, const std::vector<torch::Tensor>& params);

/// The learning rate of an epoch under a config's schedule.
double ScheduledLr(const ModelConfig::Training& t, int epoch);

}  // namespace beliefdrive::learn
