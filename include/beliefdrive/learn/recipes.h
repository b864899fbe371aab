// The learning recipes: train, eval and ablate as library functions with option structs, so that
// the CLI (apps/beliefdrive), the distributed ranks, the tests and later bindings run one
// implementation of the episode split, the delay-model fit and its sharing, the noise
// calibration, the adaptation of a config to logs without engine RPM, and the reports
// (docs/learning.md, "Pipeline" and "Ablation").
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "beliefdrive/learn/ablation.h"
#include "beliefdrive/learn/distributed.h"
#include "beliefdrive/learn/pipeline.h"
#include "beliefdrive/learn/trainer.h"

namespace beliefdrive::learn {

/// Receives a recipe's progress lines (no trailing newline); empty: the lines are dropped.
using LogSink = std::function<void(const std::string&)>;

/// What every recipe does to a config for the logs it trains or evaluates on: with no engine
/// speed in the logs (the mapping declares rpm absent) a vehicle model's engine delay is turned off
/// (delay.engine: none; the throttle drives F_x through P(e_ref) P(u_t)). Returns a note saying
/// what changed, empty when nothing did.
std::string AdaptConfigToData(const Dataset& data, ModelConfig* config);

// ---- train ------------------------------------------------------------------------------------

struct TrainRecipeOptions {
  std::vector<std::string> data;   ///< dataset directories or CSV logs
  std::string model_config;        ///< model variant YAML
  std::string out;                 ///< model file to write (rank 0 only), plus OUT.train.txt
  std::string mapping;             ///< column mapping YAML; empty: the simulator format
  std::string vehicle;             ///< initial fit constants YAML; empty: the built-in RZR constants
  std::string checkpoint;          ///< checkpoint directory; empty: none
  int epochs = 0, batch = 0;       ///< 0: the config's
  int groups = 0;                  ///< minibatches per pass (training.groups); 0: the config's
  double lr = 0.0;                 ///< 0: the config's
  std::string schedule;            ///< "constant", "step" or "cosine"; empty: the config's
  int64_t seed = -1;               ///< < 0: the config's (also the episode split)
  double horizon_s = 5.0, stride_s = 0.5, val_fraction = 0.2;
  int64_t max_trajectories = 0;    ///< 0: all training trajectories
  int delay_epochs = 20;           ///< FitDelayModels epochs before training (0: skip)
  int threads = 2;                 ///< LibTorch intra-op threads
  int workers = 1;                 ///< > 1: threads that split every minibatch (TrainOptions::threads)
  bool resume = false, calibrate = true;
  bool float32 = false, float64 = false;  ///< set training.float32 true / false; neither: the config's
  /// After training: CalibrateCoverage to this coverage_95 on the validation trajectories (at
  /// most kCoverageCalibrationTrajectories of them); 0 skips it.
  double coverage_target = 0.95;
  DistributedOptions distributed;  ///< world_size > 1: data-parallel (every rank runs this recipe)
  LogSink log;
  /// Passed to Train() (progress display).
  std::function<void(const EpochSummary&)> on_epoch;
  std::function<void(int epoch, int64_t done, int64_t total, double running_loss)> on_batch;
};

struct TrainRecipeResult {
  ModelConfig config;               ///< after the flags' overrides and AdaptConfigToData
  TrainSummary summary;
  int64_t train_trajectories = 0, val_trajectories = 0;
  bool wrote_model = false;         ///< rank 0 writes; the other ranks do not
  CoverageCalibration coverage;     ///< rank 0's post-training calibration (applied = false when skipped)
};

/// Loads and splits the logs by episode, fits the delay models, calibrates the noise, trains and
/// (rank 0) writes the model file with its provenance and OUT.train.txt.
/// @throws io::InputError for bad logs or configs, std::invalid_argument for bad options,
///         std::runtime_error for a diverged training or a failed rendezvous.
TrainRecipeResult RunTrainRecipe(const TrainRecipeOptions& options);

/// The equivalent `beliefdrive train` command line, with the config's values after the overrides
/// (recorded in the model file's provenance).
std::string TrainCommandLine(const TrainRecipeOptions& options, const ModelConfig& config);

// ---- calibrate --------------------------------------------------------------------------------

/// Validation trajectories (at most, evenly spaced) the coverage calibration of train and
/// calibrate evaluates: ~15 s a forward pass for bline on one thread.
inline constexpr int64_t kCoverageCalibrationTrajectories = 512;

struct CalibrateRecipeOptions {
  std::string model;                ///< model file to calibrate
  std::vector<std::string> data;    ///< the logs it was trained on (their validation episodes are used)
  std::string out;                  ///< model file to write (may equal `model`)
  std::string mapping;
  /// `data` are held-out logs (worlds the model was not trained in): every episode calibrates,
  /// no split. Validation episodes of the training worlds overstate the coverage on new worlds
  /// (docs/learning.md, "Coverage calibration").
  bool held_out = false;
  double target = 0.95;             ///< coverage_95 to reach
  /// First set the side-slope inflation of Q (CalibrateRollNoise), then the common level.
  bool roll_noise = false;
  double horizon_s = 5.0, stride_s = 0.5, val_fraction = 0.2;
  int64_t seed = -1;                ///< episode split; < 0: the model's training seed (train's split)
  int64_t max_trajectories = kCoverageCalibrationTrajectories;  ///< evenly spaced validation trajectories (0: all)
  int threads = 2;
  LogSink log;
};

struct CalibrateRecipeResult {
  RollNoiseCalibration roll;  ///< when roll_noise
  CoverageCalibration calibration;
  int64_t trajectories = 0;
};

/// Post-hoc coverage calibration of a trained model file (CalibrateCoverage) on the validation
/// episodes of its training logs (the split `train` made, unless seed / val_fraction say
/// otherwise), or on every episode of held-out logs (held_out); writes the model with the offset
/// applied and lines appended to its provenance.
CalibrateRecipeResult RunCalibrateRecipe(const CalibrateRecipeOptions& options);

// ---- eval -------------------------------------------------------------------------------------

struct EvalRecipeOptions {
  std::vector<std::string> models;  ///< model files
  std::vector<std::string> data;
  std::string out;                  ///< report directory
  std::string mapping;
  double horizon_s = 5.0, stride_s = 0.5;
  int64_t max_trajectories = 0;     ///< 0: all (else evenly spaced)
  int threads = 2;
  bool plots = true;
  LogSink log;
};

/// Evaluates every model on the same trajectories and writes the report (WriteEvalReport).
/// Report names are the config names, made unique with a counter.
std::vector<EvalResult> RunEvalRecipe(const EvalRecipeOptions& options);

// ---- ablate -----------------------------------------------------------------------------------

struct AblateRecipeOptions {
  std::string suite;                ///< AblationSuiteNames()
  std::string out;
  std::string preset = "small";     ///< AblationPresetNames()
  std::string mapping;
  std::string baseline;             ///< baseline model YAML the variants modify
  std::vector<std::string> data, test_data;  ///< test_data empty: 15 % of the data's episodes
  int64_t seed = 0;
  int threads = 2;
  int epochs = 0;                   ///< 0: the preset's
  double horizon_s = 0.0;           ///< 0: the preset's
  int delay_epochs = 20;            ///< shared delay-model fit (0: keep the initial delay models)
  bool plots = true;
  LogSink log;
};

/// What ablation.json records of one variant.
struct AblationRecord {
  std::string label, name, error;
  int epochs = 0, best_epoch = -1;
  double best_val_loss = 0.0;       ///< NLL + c_pi term (the selection metric)
  double train_seconds = 0.0, eval_seconds = 0.0;
  double median_nll = 0.0, mean_nll = 0.0;    ///< test set, NLL alone
  double median_loss = 0.0, mean_loss = 0.0;  ///< test set, NLL + c_pi term (the paper's)
  double noise_offset = 0.0;        ///< CalibrateNoiseScale's log-scale offset
  std::string note;                 ///< AdaptConfigToData's note, if any
};

struct AblationSplit {
  size_t train_logs = 0, val_logs = 0, test_logs = 0;
  int64_t train = 0, val = 0, test = 0;
};

struct AblateRecipeResult {
  AblationPreset preset;
  bool float32 = false;  ///< what the variants trained with (the preset's, else the baseline's)
  std::string schedule;  ///< the same for the learning-rate schedule
  AblationSplit split;
  std::vector<AblationRecord> records;
  std::vector<EvalResult> results;  ///< the variants that trained, on the test set
};

/// Trains and evaluates every variant of a suite on one episode split (70 / 15 / 15 %, or
/// 85 / 15 % with test_data); OUT/<name>/model.bdm per variant, the evaluation report and
/// OUT/ablation.json (rewritten after every variant). A variant whose training diverges is
/// recorded with its error and the others continue.
/// @throws std::runtime_error when the split fails, and after the suite when a variant failed.
AblateRecipeResult RunAblateRecipe(const AblateRecipeOptions& options);

/// ablation.json text.
std::string AblationJson(const AblateRecipeOptions& options, const AblateRecipeResult& result);

}  // namespace beliefdrive::learn
