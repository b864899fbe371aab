// The learning pipeline behind `beliefdrive train | eval | ablate` (docs/learning.md, "Pipeline"):
// datasets -> TrajectoryBatch tensors, evaluation metrics of a trained model on held-out
// trajectories, and the evaluation report (per-trajectory CSV, summary.json, box plots).
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "beliefdrive/learn_data/dataset.h"
#include "beliefdrive/learn/hybrid_model.h"

namespace beliefdrive::learn {

// ---------------------------------------------------------------------------------------------
// Batches

/// Dataset options matching a model: its dt, a horizon, and the longest history any model may need.
DatasetOptions DatasetOptionsFor(const ModelConfig& config, double horizon_s, double history_s);

/// Where each trajectory of a batch comes from (for reports).
struct TrajectoryOrigin {
  std::string source;  ///< log file
  double t0 = 0.0;     ///< log time of x_0 [s]
};

/// Whether a model reads the engine speed (false for constant velocity and for delay.engine: none).
bool ModelReadsRpm(const ModelConfig& config);

/// For one dataset serving several models (eval, ablate): a config to load it with (one that
/// reads rpm when any model does) and, in *history_s, the longest history any model needs [s].
/// @throws std::invalid_argument when `configs` is empty or the models' dt differ.
ModelConfig SharedLoaderConfig(const std::vector<ModelConfig>& configs, double* history_s);

/// Tensors of every trajectory of `dataset` for a model: the 22 model channels (ModelChannels()),
/// x_0 at row `history_steps` of each window, the last round(tau / dt) history frames (0 for a
/// model without init network), horizon `horizon_steps` (<= the dataset's; 0: the dataset's).
/// A channel the model needs that the dataset lacks throws io::InputError naming the channel and
/// the first log without it, except rpm when the model's config says the engine is absent.
/// float64, CPU. `origins` (may be null) receives one entry per trajectory.
TrajectoryBatch MakeBatch(const Dataset& dataset, const ModelConfig& config, int horizon_steps,
                          std::vector<TrajectoryOrigin>* origins);

/// Loads a dataset for training or evaluation of `config` with the built-in simulator mapping or
/// the mapping file `mapping_path` (when non-empty), with `options` (from DatasetOptionsFor).
/// Channels the model needs are required (rpm only when ModelReadsRpm).
Dataset LoadModelDataset(const std::vector<std::string>& paths, const std::string& mapping_path,
                         const ModelConfig& config, const DatasetOptions& options);

/// At most `max_count` trajectories of a batch (and their origins): a random subset in original
/// order, deterministic in `seed`; `evenly_spaced` picks every k-th instead. max_count <= 0 or
/// >= the batch size returns the batch unchanged.
TrajectoryBatch SubsetBatch(const TrajectoryBatch& batch, std::vector<TrajectoryOrigin>* origins, int64_t max_count,
                            uint64_t seed, bool evenly_spaced);

// ---------------------------------------------------------------------------------------------
// Noise calibration

/// Adds one common offset to every log process-noise scale (noise_log_c_sigma, noise_log_c_kappa),
/// i.e. multiplies Q by exp(offset), choosing the offset in [-8, 20] that minimises the mean NLL on
/// `batch` (a grid of step 2, then golden-section search to 0.05). The NLL in the noise level is
/// unimodal, and Adam moves a log scale by ~lr per step, so starting at the right order of
/// magnitude saves hundreds of steps (our decision; the paper does not say how it initialises).
/// Returns the offset applied (0 for a model without such parameters).
double CalibrateNoiseScale(HybridBeliefModel& model, const TrajectoryBatch& batch);

/// What CalibrateCoverage did.
struct CoverageCalibration {
  double offset = 0.0;           ///< added to the log process-noise scales: Q multiplied by exp(offset)
  double coverage_before = 0.0;  ///< coverage_95 on the batch before
  double coverage_after = 0.0;   ///< and after
  int evaluations = 0;           ///< forward passes over the batch
  bool applied = false;          ///< false for a model without noise scales (offset 0)
};

/// Post-hoc variance calibration for the risk measure (our decision; the paper trains by NLL
/// only): the offset of CalibrateNoiseScale's log scales for which the 95 % ellipsoid of x~ holds
/// `target` of the (trajectory, step) errors on `batch` (Evaluate's coverage_95), found by
/// bracketing and bisection to |coverage - target| < tolerance. P_t is monotone in Q (P0 and A do
/// not depend on it), so the coverage is monotone in the offset. The NLL optimum fits the bulk of
/// the errors; the controller's sigma points and CVaR live in the tail, where heavy-tailed errors
/// (spins, slides) leave the NLL fit too narrow. Searches offsets in [-12, 12] and keeps the
/// original scales when the model has none or the target is not bracketed there.
CoverageCalibration CalibrateCoverage(HybridBeliefModel& model, const TrajectoryBatch& batch, double target = 0.95,
                                      double tolerance = 0.002);

/// What CalibrateRollNoise did.
struct RollNoiseCalibration {
  double gain = 0.0;                    ///< the model's roll_gain after (Q x (1 + gain eta_y^4))
  int64_t sloped = 0, level = 0;        ///< trajectories whose largest |eta_y| is above / at most the threshold
  double sloped_before = 0.0, level_before = 0.0;  ///< coverage_95 of each group before
  double sloped_after = 0.0, level_after = 0.0;    ///< and after
  int evaluations = 0;                  ///< forward passes over the batch
  bool applied = false;                 ///< false: the gain was left as it was
};

/// Post-hoc side-slope inflation of Q (our decision; docs/learning.md, "Side-slope noise"): the
/// trajectories of `batch` whose largest lateral normal component |eta_y| exceeds
/// `sloped_eta_y` (0.2955 = sin 0.3 rad of ground roll) are compared with the others, and the
/// model's roll_gain is chosen so that their coverage_95 equals the level trajectories' (to
/// `tolerance`), by doubling from 1 and bisection on a log scale (up to 1e7). The sloped group's coverage rises
/// with the gain; the level group moves little, since eta_y is small there. Run CalibrateCoverage
/// afterwards to set the level of both. Leaves the gain alone when the batch has fewer than
/// `min_sloped` sloped trajectories, the sloped ones are already covered as well as the level ones,
/// or no gain up to 1e7 reaches them; `applied` is then false (the counts and the `before`
/// coverages say which).
RollNoiseCalibration CalibrateRollNoise(HybridBeliefModel& model, const TrajectoryBatch& batch, double sloped_eta_y = 0.2955,
                                        double tolerance = 0.005, int64_t min_sloped = 20);

// ---------------------------------------------------------------------------------------------
// Evaluation

/// State variables whose end-of-horizon error is reported, in this order, with their units:
/// trajectories.csv column final_<variable>[_<unit>], summary.json key median_final_<variable>_error[_<unit>].
struct FinalErrorName {
  const char* variable;
  const char* unit;  ///< "" for rpm
};
inline constexpr std::array<FinalErrorName, 7> kFinalErrorNames = {{{"distance", "m"},
                                                                    {"yaw", "rad"},
                                                                    {"v_x", "mps"},
                                                                    {"v_y", "mps"},
                                                                    {"yaw_rate", "radps"},
                                                                    {"steer", "deg"},
                                                                    {"rpm", ""}}};
inline constexpr size_t kFinalRpm = 6;  ///< index of rpm

/// Metrics of one trajectory.
struct TrajectoryMetrics {
  TrajectoryOrigin origin;
  double nll = 0.0;                        ///< summed NLL over t = 0..T (eq. loss_function without reg)
  double loss = 0.0;                       ///< nll + the c_pi regularisation (the paper's reported value)
  std::array<double, 7> final_error{};     ///< |x_T - x^_T| per kFinalErrorNames (distance: Euclidean p_x, p_y)
  double inside_68 = 0.0, inside_95 = 0.0; ///< fraction of steps t = 1..T with x~ inside the 68 / 95 % ellipsoid
};

/// Aggregates over all trajectories of one model.
struct EvalSummary {
  std::string model;                       ///< model name (the report key)
  size_t trajectories = 0;
  int horizon_steps = 0;
  double median_nll = 0.0, mean_nll = 0.0, p25_nll = 0.0, p75_nll = 0.0;
  /// NLL + c_pi regularisation per trajectory (what the paper reports for every variant).
  double median_loss = 0.0, mean_loss = 0.0;
  /// Fraction of all (trajectory, step t = 1..T) pairs whose x~ lies inside the predicted
  /// Gaussian's 68 % / 95 % ellipsoid: Mahalanobis^2 <= chi^2_4 quantile (4.7189, 9.4877).
  double coverage_68 = 0.0, coverage_95 = 0.0;
  /// The same fractions per horizon step (entry t - 1 for t = 1..T, over the trajectories): where
  /// along the horizon the ellipsoids are too narrow or too wide (P0 dominates the first steps,
  /// the accumulated Q the last).
  std::vector<double> coverage_68_by_step, coverage_95_by_step;
  /// Per x~ variable (p_x, p_y, yaw, v_x): fraction with |e| <= 1 sigma / 2 sigma (marginals).
  std::array<double, 4> marginal_1sigma{}, marginal_2sigma{};
  /// NaN for a channel the batch does not measure (rpm when !TrajectoryBatch::rpm_measured).
  std::array<double, 7> median_final_error{}, mean_final_error{};
  int64_t jittered = 0;                    ///< covariances that needed a diagonal jitter
};

/// The chi^2 quantile with 4 degrees of freedom (CDF 1 - exp(-x/2)(1 + x/2)) for p in (0, 1).
double ChiSquare4Quantile(double p);

struct EvalResult {
  EvalSummary summary;
  std::vector<TrajectoryMetrics> trajectories;
};

/// Runs the model (no gradients) over `batch` in chunks of `chunk` trajectories and computes the
/// metrics. `origins` (same length as the batch, or empty) label the trajectories.
EvalResult Evaluate(HybridBeliefModel& model, const TrajectoryBatch& batch, const std::vector<TrajectoryOrigin>& origins,
                    int64_t chunk = 64);

/// Writes REPORT/: summary.json (one model: its summary at the top level; several: {"models":
/// [names], "<name>": summary, ...}), <name>/trajectories.csv per model, and the box plots
/// (tools/plots/eval_boxplots.py through /usr/bin/python3 when `plot`; a missing matplotlib is a
/// warning on stderr, not an error). Names must be unique. Returns the files written.
std::vector<std::string> WriteEvalReport(const std::string& dir, const std::vector<EvalResult>& results, bool plot);

/// <name>/trajectories.csv text: trajectory,source,t0_s,nll,loss,final_<kFinalErrorNames...>,inside_68,inside_95
/// (final_rpm is nan when the logs have no rpm).
std::string TrajectoryCsv(const EvalResult& result);

/// summary.json text for the results (as WriteEvalReport writes it).
std::string SummaryJson(const std::vector<EvalResult>& results);

}  // namespace beliefdrive::learn
