#include "beliefdrive/learn/recipes.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <map>
#include <stdexcept>

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <torch/torch.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/json.h"
#include "beliefdrive/learn/delay_training.h"
#include "beliefdrive/learn_data/model_file.h"
#include "beliefdrive/vehicle/params.h"

namespace beliefdrive::learn {

namespace fs = std::filesystem;
using io::JsonNumber;
using io::JsonString;

namespace {

void Emit(const LogSink& log, const std::string& line) {
  if (log) log(line);
}

DatasetOptions DataOptions(const ModelConfig& config, double horizon_s, double stride_s, double history_s) {
  DatasetOptions d = DatasetOptionsFor(config, horizon_s, history_s);
  d.stride_steps = std::max(1, static_cast<int>(std::lround(stride_s / config.dt)));
  return d;
}

double HistorySeconds(const ModelConfig& c) { return c.HasInitNetwork() ? c.init.tau : 0.0; }

double Seconds(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
}

bool SameDelayBlock(const ModelConfig& a, const ModelConfig& b) {
  const auto &d = a.delay, &e = b.delay;
  return e.engine == d.engine && e.steer == d.steer && e.rpm_reference == d.rpm_reference && e.widths == d.widths;
}

/// The provenance lines of a coverage calibration (train and calibrate).
/// `set`: which trajectories calibrated (the validation split, or held-out logs).
std::string CoverageProvenance(const CoverageCalibration& c, double target, const std::string& set) {
  return fmt::format("coverage_calibration_offset: {}\ncoverage_calibration_target: {}\n"
                     "coverage_calibration_set: {}\n"
                     "validation_coverage_95_before: {}\nvalidation_coverage_95_after: {}\n",
                     c.offset, target, set, c.coverage_before, c.coverage_after);
}

}  // namespace

std::string AdaptConfigToData(const Dataset& data, ModelConfig* config) {
  if (!data.Has(kChRpm) && config->structure.dynamics == Dynamics::kVehicle &&
      config->delay.engine != EngineDelay::kNone) {
    config->delay.engine = EngineDelay::kNone;
    return "the logs have no engine RPM: delay.engine set to none (throttle drives F_x)";
  }
  return "";
}

// ---- train ------------------------------------------------------------------------------------

std::string TrainCommandLine(const TrainRecipeOptions& o, const ModelConfig& c) {
  std::string cmd = "beliefdrive train";
  for (const auto& d : o.data) cmd += " --data " + d;
  cmd += fmt::format(" --model {} --out {} --epochs {} --batch {} --lr {} --seed {} --horizon {} --stride {}"
                     " --val-fraction {} --delay-epochs {}",
                     o.model_config, o.out, c.training.epochs, c.training.batch, c.training.lr, c.training.seed,
                     o.horizon_s, o.stride_s, o.val_fraction, o.delay_epochs);
  if (!o.schedule.empty()) cmd += " --schedule " + o.schedule;
  if (o.workers > 1) cmd += fmt::format(" --workers {}", o.workers);
  cmd += fmt::format(" --groups {}", c.training.groups);
  if (o.max_trajectories > 0) cmd += fmt::format(" --max-trajectories {}", o.max_trajectories);
  if (!o.mapping.empty()) cmd += " --mapping " + o.mapping;
  if (!o.vehicle.empty()) cmd += " --vehicle " + o.vehicle;
  if (!o.calibrate) cmd += " --no-calibrate";
  cmd += fmt::format(" --coverage-target {}", o.coverage_target);
  cmd += c.training.float32 ? " --float32" : " --float64";
  if (o.distributed.enabled()) cmd += fmt::format(" --world-size {} --master {}", o.distributed.world_size, o.distributed.master);
  return cmd;
}

TrainRecipeResult RunTrainRecipe(const TrainRecipeOptions& o) {
  std::string error;
  if (!o.distributed.IsValid(&error)) throw std::invalid_argument("train: " + error);
  if (o.resume && o.checkpoint.empty()) throw std::invalid_argument("train: --resume needs --checkpoint");
  torch::set_num_threads(o.threads);
  ModelConfig config = LoadModelConfigYaml(o.model_config);
  if (o.epochs > 0) config.training.epochs = o.epochs;
  if (o.batch > 0) config.training.batch = o.batch;
  if (o.groups > 0) config.training.groups = o.groups;
  // Grouped minibatches run on one worker thread per process; a config's grouping gives way to
  // --workers (an explicit --groups with it is Train's error). Ranks group their shares.
  if (o.groups == 0 && config.training.groups > 1 && o.workers > 1) {
    Emit(o.log, fmt::format("note: training.groups {} -> 1 (grouped minibatches run without --workers)",
                            config.training.groups));
    config.training.groups = 1;
  }
  if (o.lr > 0) config.training.lr = o.lr;
  if (o.seed >= 0) config.training.seed = static_cast<uint64_t>(o.seed);
  if (o.float32 && o.float64) throw std::invalid_argument("train: --float32 and --float64 exclude each other");
  if (o.float32) config.training.float32 = true;
  if (o.float64) config.training.float32 = false;
  if (!o.schedule.empty()) {
    const std::map<std::string, Schedule> names = {
        {"constant", Schedule::kConstant}, {"step", Schedule::kStep}, {"cosine", Schedule::kCosine}};
    const auto it = names.find(o.schedule);
    if (it == names.end()) throw std::invalid_argument("train: --schedule must be constant, step or cosine (got '" + o.schedule + "')");
    config.training.schedule = it->second;
  }
  const vehicle::Params<double> params = o.vehicle.empty() ? vehicle::DefaultParams() : vehicle::LoadParamsYaml(o.vehicle);
  // Rendezvous first: a rank that cannot join fails before loading hours of logs.
  std::shared_ptr<Communicator> comm = o.distributed.enabled() ? Communicator::Connect(o.distributed) : nullptr;
  const bool writer = o.distributed.rank == 0;

  // Every rank loads the same logs and builds the same trajectory list; each then evaluates its
  // share of every minibatch (TrainOptions::communicator).
  const Dataset data =
      LoadModelDataset(o.data, o.mapping, config, DataOptions(config, o.horizon_s, o.stride_s, HistorySeconds(config)));
  Emit(o.log, "data: " + data.report.BriefReport());
  if (const std::string note = AdaptConfigToData(data, &config); !note.empty()) Emit(o.log, "note: " + note);
  auto [train_set, val_set] = data.Split(o.val_fraction, config.training.seed);
  if (train_set.logs.empty()) throw std::invalid_argument("train: no log left for training (lower --val-fraction)");
  if (val_set.logs.empty()) {
    Emit(o.log, "warning: no validation episode (one log or --val-fraction 0): the best epoch is chosen on the "
               "training set");
    val_set = train_set;
  }
  std::vector<TrajectoryOrigin> train_origins, val_origins;
  TrajectoryBatch train = MakeBatch(train_set, config, 0, &train_origins);
  TrajectoryBatch val = MakeBatch(val_set, config, 0, &val_origins);
  train = SubsetBatch(train, &train_origins, o.max_trajectories, config.training.seed, false);
  Emit(o.log, fmt::format("train: {} trajectories from {} logs; validation: {} from {} logs; horizon {} steps{}",
                         train.batch(), train_set.logs.size(), val.batch(), val_set.logs.size(), train.horizon(),
                         comm ? fmt::format("; rank {} of {}", comm->rank(), comm->world_size()) : std::string()));

  torch::manual_seed(config.training.seed);
  HybridBeliefModel model(config, params);
  if (o.delay_epochs > 0 && config.structure.dynamics == Dynamics::kVehicle) {
    // The delay models first, by MSE on their CAN labels (paper: fixed while the rest trains).
    // Deterministic, so every rank fits the same ones.
    DelayFitOptions d;
    d.epochs = o.delay_epochs;
    d.seed = config.training.seed;
    const DelayFitSummary s = FitDelayModels(model, train, val, d);
    Emit(o.log, "delay models: " + s.Report());
  }
  double noise_offset = 0.0;
  if (o.calibrate) {
    noise_offset = CalibrateNoiseScale(model, SubsetBatch(train, nullptr, 64, config.training.seed, false));
    Emit(o.log, fmt::format("noise calibration: process noise scaled by exp({:.2f})", noise_offset));
  }
  TrainOptions topt;
  topt.checkpoint_dir = o.checkpoint;
  topt.resume = o.resume;
  topt.on_epoch = o.on_epoch;
  topt.on_batch = o.on_batch;
  topt.communicator = comm;
  // --workers > 1: the minibatch split over threads (TrainOptions::threads), one intra-op thread
  // each (measured slower than intra-op threads on the 2-core machine; docs/performance.md).
  topt.threads = o.workers;
  if (o.workers > 1) torch::set_num_threads(1);
  if (!o.checkpoint.empty() && writer) fs::create_directories(o.checkpoint);
  if (comm) comm->Barrier();  // the checkpoint directory exists before any rank reads it
  TrainRecipeResult result;
  result.summary = Train(model, train, val, topt);
  result.config = config;
  result.train_trajectories = train.batch();
  result.val_trajectories = val.batch();
  Emit(o.log, result.summary.BriefReport());
  if (!writer) return result;
  if (o.coverage_target > 0.0) {
    result.coverage = CalibrateCoverage(model, SubsetBatch(val, nullptr, kCoverageCalibrationTrajectories, config.training.seed, true), o.coverage_target);
    Emit(o.log, fmt::format("coverage calibration: process noise scaled by exp({:.3f}); validation coverage_95 {:.3f} -> {:.3f}",
                           result.coverage.offset, result.coverage.coverage_before, result.coverage.coverage_after));
  }

  ModelFile file = model->Export();
  std::string data_list;
  for (const auto& d : o.data) data_list += (data_list.empty() ? "" : ", ") + JsonString(d);
  const TrainSummary& summary = result.summary;
  file.provenance = fmt::format(
      "trainer: beliefdrive {}\ncommand: {}\ndata: [{}]\nmapping: {}\nseed: {}\nepochs: {}\nbest_epoch: {}\n"
      "best_validation_mean_loss: {}\nfinal_train_loss: {}\ntrain_trajectories: {}\nvalidation_trajectories: {}\n"
      "horizon_steps: {}\ndata_kept_s: {}\nnoise_calibration_offset: {}\nworld_size: {}\n{}",
      BELIEFDRIVE_VERSION, JsonString(TrainCommandLine(o, config)), data_list,
      JsonString(o.mapping.empty() ? "built-in simulator mapping" : o.mapping), config.training.seed,
      summary.epochs.size(), summary.best_epoch, summary.best_val_loss,
      summary.epochs.empty() ? 0.0 : summary.epochs.back().train_loss, train.batch(), val.batch(), train.horizon(),
      data.KeptSeconds(), noise_offset, o.distributed.world_size,
      result.coverage.applied ? CoverageProvenance(result.coverage, o.coverage_target, "validation split")
                              : std::string());
  const fs::path out(o.out);
  if (out.has_parent_path()) fs::create_directories(out.parent_path());
  SaveModelFile(file, o.out);
  io::WriteFileAtomically(o.out + ".train.txt",
                          fmt::format("data: {}\ntrain trajectories {}, validation {}\nseed {}\nhorizon steps {}\n{}\n{}",
                                      data.report.BriefReport(), train.batch(), val.batch(), config.training.seed,
                                      train.horizon(),
                                      summary.FullReport(), data.report.FullReport(20)));
  result.wrote_model = true;
  return result;
}

// ---- calibrate --------------------------------------------------------------------------------

CalibrateRecipeResult RunCalibrateRecipe(const CalibrateRecipeOptions& o) {
  if (!(o.target > 0.0 && o.target < 1.0)) throw std::invalid_argument("calibrate: --target must be in (0, 1)");
  if (!o.held_out && !(o.val_fraction > 0.0 && o.val_fraction < 1.0))
    throw std::invalid_argument("calibrate: --val-fraction must be in (0, 1)");
  torch::set_num_threads(o.threads);
  ModelFile file = LoadModelFile(o.model);
  HybridBeliefModel model = ImportModel(file);
  const ModelConfig& config = model->config();
  const Dataset data =
      LoadModelDataset(o.data, o.mapping, config, DataOptions(config, o.horizon_s, o.stride_s, HistorySeconds(config)));
  Emit(o.log, "data: " + data.report.BriefReport());
  const uint64_t seed = o.seed >= 0 ? static_cast<uint64_t>(o.seed) : config.training.seed;
  Dataset val_set;
  if (o.held_out) {
    val_set = data;  // held-out logs: every episode
  } else {
    val_set = data.Split(o.val_fraction, seed).second;
    if (val_set.logs.empty()) throw std::invalid_argument("calibrate: no validation episode in the data (one log?)");
  }
  TrajectoryBatch val = MakeBatch(val_set, config, 0, nullptr);
  val = SubsetBatch(val, nullptr, o.max_trajectories, seed, true);
  CalibrateRecipeResult r;
  r.trajectories = val.batch();
  std::string roll_provenance;
  if (o.roll_noise) {
    r.roll = CalibrateRollNoise(model, val);
    const RollNoiseCalibration& g = r.roll;
    Emit(o.log, fmt::format("{}: side slopes (|eta_y| > sin 0.3): {} sloped and {} level trajectories; coverage_95 "
                           "{:.3f} / {:.3f} -> {:.3f} / {:.3f}; roll_gain {:.4g}{} ({} evaluations)",
                           config.name, g.sloped, g.level, g.sloped_before, g.level_before, g.sloped_after,
                           g.level_after, g.gain, g.applied ? "" : " (unchanged)", g.evaluations));
    roll_provenance = fmt::format("roll_noise_gain: {}\nroll_noise_sloped_trajectories: {}\n"
                                  "roll_noise_coverage_95_before: [{}, {}]  # sloped, level\n"
                                  "roll_noise_coverage_95_after: [{}, {}]\n",
                                  g.gain, g.sloped, g.sloped_before, g.level_before, g.sloped_after, g.level_after);
  }
  r.calibration = CalibrateCoverage(model, val, o.target);
  Emit(o.log, fmt::format("{}: {} {} trajectories from {} logs; process noise scaled by exp({:.3f}); "
                         "coverage_95 {:.3f} -> {:.3f} ({} evaluations)",
                         config.name, r.trajectories, o.held_out ? "held-out" : "validation", val_set.logs.size(),
                         r.calibration.offset,
                         r.calibration.coverage_before, r.calibration.coverage_after, r.calibration.evaluations));
  ModelFile calibrated = model->Export();
  const std::string set = o.held_out ? fmt::format("held-out logs ({} episodes, {} trajectories)", val_set.logs.size(),
                                                   r.trajectories)
                                     : fmt::format("validation split ({} episodes)", val_set.logs.size());
  calibrated.provenance = file.provenance + roll_provenance + CoverageProvenance(r.calibration, o.target, set);
  const fs::path out(o.out);
  if (out.has_parent_path()) fs::create_directories(out.parent_path());
  SaveModelFile(calibrated, o.out);
  return r;
}

// ---- eval -------------------------------------------------------------------------------------

std::vector<EvalResult> RunEvalRecipe(const EvalRecipeOptions& o) {
  torch::set_num_threads(o.threads);
  std::vector<HybridBeliefModel> models;
  std::vector<std::string> names;
  std::map<std::string, int> seen;
  for (const auto& path : o.models) {
    models.push_back(ImportModel(LoadModelFile(path)));
    const std::string& base = models.back()->config().name;
    const int k = seen[base]++;
    names.push_back(k == 0 ? base : fmt::format("{}_{}", base, k + 1));
  }
  std::vector<ModelConfig> configs;
  for (const auto& m : models) configs.push_back(m->config());
  double history_s = 0.0;
  const ModelConfig loader = SharedLoaderConfig(configs, &history_s);
  const Dataset data = LoadModelDataset(o.data, o.mapping, loader, DataOptions(loader, o.horizon_s, o.stride_s, history_s));
  Emit(o.log, "data: " + data.report.BriefReport());
  std::vector<EvalResult> results;
  for (size_t i = 0; i < models.size(); ++i) {
    const auto start = std::chrono::steady_clock::now();
    std::vector<TrajectoryOrigin> origins;
    TrajectoryBatch batch = MakeBatch(data, models[i]->config(), 0, &origins);
    batch = SubsetBatch(batch, &origins, o.max_trajectories, 0, true);
    results.push_back(Evaluate(models[i], batch, origins));
    results.back().summary.model = names[i];
    const auto& s = results.back().summary;
    Emit(o.log, fmt::format("{:<20} {} trajectories  median NLL {:.2f} (with c_pi term {:.2f})  mean {:.2f}  p75 {:.2f}  "
                           "coverage 68% {:.3f}  95% {:.3f}  median final distance error {:.2f} m  ({:.1f} s)",
                           names[i], s.trajectories, s.median_nll, s.median_loss, s.mean_nll, s.p75_nll, s.coverage_68,
                           s.coverage_95, s.median_final_error[0], Seconds(start)));
  }
  const auto files = WriteEvalReport(o.out, results, o.plots);
  Emit(o.log, fmt::format("wrote {} files to {}", files.size(), o.out));
  return results;
}

// ---- ablate -----------------------------------------------------------------------------------

std::string AblationJson(const AblateRecipeOptions& o, const AblateRecipeResult& r) {
  auto strings = [](const std::vector<std::string>& v) {
    std::string out = "[";
    for (size_t i = 0; i < v.size(); ++i) out += (i ? ", " : "") + JsonString(fs::absolute(v[i]).string());
    return out + "]";
  };
  const AblationPreset& p = r.preset;
  const AblationSplit& n = r.split;
  std::string s = "{\n";
  s += fmt::format("  \"suite\": {},\n", JsonString(o.suite));
  s += fmt::format(
      "  \"preset\": {{\"name\": {}, \"epochs\": {}, \"batch\": {}, \"lr\": {}, \"max_train_trajectories\": {}, "
      "\"max_eval_trajectories\": {}, \"horizon_s\": {}, \"float32\": {}, \"schedule\": {}}},\n",
      JsonString(p.name), p.epochs, p.batch, JsonNumber(p.lr), p.max_train_trajectories, p.max_eval_trajectories,
      JsonNumber(p.horizon_s), r.float32 ? "true" : "false", JsonString(r.schedule));
  s += fmt::format("  \"seed\": {},\n  \"threads\": {},\n", o.seed, o.threads);
  s += fmt::format("  \"baseline\": {},\n", JsonString(fs::absolute(o.baseline).string()));
  s += fmt::format("  \"data\": {},\n  \"test_data\": {},\n", strings(o.data), strings(o.test_data));
  s += fmt::format(
      "  \"split\": {{\"train_logs\": {}, \"validation_logs\": {}, \"test_logs\": {}, \"train_trajectories\": {}, "
      "\"validation_trajectories\": {}, \"test_trajectories\": {}}},\n",
      n.train_logs, n.val_logs, n.test_logs, n.train, n.val, n.test);
  s += "  \"variants\": [";
  for (size_t i = 0; i < r.records.size(); ++i) {
    const AblationRecord& v = r.records[i];
    s += fmt::format(
        "{}\n    {{\"label\": {}, \"name\": {}, \"epochs\": {}, \"best_epoch\": {}, \"best_val_loss\": {}, "
        "\"train_seconds\": {:.3f}, \"eval_seconds\": {:.3f}, \"noise_offset\": {}, \"test_median_nll\": {}, "
        "\"test_mean_nll\": {}, \"test_median_loss\": {}, \"test_mean_loss\": {}",
        i ? "," : "", JsonString(v.label), JsonString(v.name), v.epochs, v.best_epoch, JsonNumber(v.best_val_loss),
        v.train_seconds, v.eval_seconds, JsonNumber(v.noise_offset), JsonNumber(v.median_nll), JsonNumber(v.mean_nll),
        JsonNumber(v.median_loss), JsonNumber(v.mean_loss));
    if (!v.note.empty()) s += fmt::format(", \"note\": {}", JsonString(v.note));
    if (!v.error.empty()) s += fmt::format(", \"error\": {}", JsonString(v.error));
    s += "}";
  }
  s += "\n  ]\n}\n";
  return s;
}

AblateRecipeResult RunAblateRecipe(const AblateRecipeOptions& o) {
  torch::set_num_threads(o.threads);
  AblateRecipeResult result;
  AblationPreset& preset = result.preset;
  preset = GetAblationPreset(o.preset);
  if (o.epochs > 0) preset.epochs = o.epochs;
  if (o.horizon_s > 0.0) preset.horizon_s = o.horizon_s;
  ModelConfig baseline = LoadModelConfigYaml(o.baseline);
  ApplyPreset(preset, &baseline);
  baseline.training.seed = static_cast<uint64_t>(o.seed);
  result.float32 = baseline.training.float32;
  result.schedule = std::string(ScheduleName(baseline.training.schedule));
  const std::vector<AblationVariant> variants = AblationSuite(o.suite, baseline);

  // One dataset for the whole suite: the longest history any variant needs, the engine speed when any reads it.
  double history_s = 0.0;
  std::vector<ModelConfig> configs;
  for (const auto& v : variants) configs.push_back(v.config);
  const ModelConfig loader = SharedLoaderConfig(configs, &history_s);
  const DatasetOptions dopt = DatasetOptionsFor(loader, preset.horizon_s, history_s);
  const Dataset data = LoadModelDataset(o.data, o.mapping, loader, dopt);
  Emit(o.log, "data: " + data.report.BriefReport());

  // Split by episode: 70 / 15 / 15 % (train / validation / test), or 85 / 15 % with test_data.
  Dataset train_set, val_set, test_set;
  if (o.test_data.empty()) {
    if (data.logs.size() < 3)
      throw std::runtime_error(
          fmt::format("ablate: {} log(s) cannot be split by episode into train, validation and test sets (need >= 3); "
                      "add logs or pass --test-data",
                      data.logs.size()));
    auto [rest, test] = data.Split(0.15, static_cast<uint64_t>(o.seed));
    auto [train, val] = rest.Split(0.15 / 0.85, static_cast<uint64_t>(o.seed) + 1);
    train_set = std::move(train);
    val_set = std::move(val);
    test_set = std::move(test);
  } else {
    if (data.logs.size() < 2)
      throw std::runtime_error("ablate: one log cannot be split into train and validation sets (need >= 2)");
    auto [train, val] = data.Split(0.15, static_cast<uint64_t>(o.seed));
    train_set = std::move(train);
    val_set = std::move(val);
    test_set = LoadModelDataset(o.test_data, o.mapping, loader, dopt);
    Emit(o.log, "test data: " + test_set.report.BriefReport());
  }
  if (train_set.logs.empty() || val_set.logs.empty() || test_set.logs.empty())
    throw std::runtime_error("ablate: the episode split left an empty train, validation or test set");

  fs::create_directories(o.out);
  result.split = {train_set.logs.size(), val_set.logs.size(), test_set.logs.size(), 0, 0, 0};
  std::vector<HybridBeliefModel> delay_fits;  // one per distinct delay block
  const vehicle::Params<double> params = vehicle::DefaultParams();
  const auto suite_start = std::chrono::steady_clock::now();
  for (size_t k = 0; k < variants.size(); ++k) {
    const AblationVariant& v = variants[k];
    ModelConfig config = v.config;
    AblationRecord rec;
    rec.label = v.label;
    rec.name = config.name;
    rec.epochs = config.training.epochs;
    // As `train`: a log without engine speed turns the engine delay model off.
    rec.note = AdaptConfigToData(data, &config);
    if (!rec.note.empty()) Emit(o.log, fmt::format("  {}: {}", v.label, rec.note));
    // The same trajectories for every variant: the windows come from the shared dataset, the
    // subsets depend only on the seed and the (equal) batch sizes.
    std::vector<TrajectoryOrigin> train_origins, val_origins, test_origins;
    TrajectoryBatch train = MakeBatch(train_set, config, 0, &train_origins);
    TrajectoryBatch val = MakeBatch(val_set, config, 0, &val_origins);
    TrajectoryBatch test = MakeBatch(test_set, config, 0, &test_origins);
    train = SubsetBatch(train, &train_origins, preset.max_train_trajectories, config.training.seed, false);
    val = SubsetBatch(val, &val_origins, preset.max_eval_trajectories, config.training.seed, true);
    test = SubsetBatch(test, &test_origins, preset.max_eval_trajectories, config.training.seed, true);
    result.split.train = train.batch();
    result.split.val = val.batch();
    result.split.test = test.batch();
    if (train.batch() == 0 || val.batch() == 0 || test.batch() == 0)
      throw std::runtime_error(
          fmt::format("ablate: no trajectories of {:.2f} s in the train ({}), validation ({}) or test ({}) set",
                      preset.horizon_s, train.batch(), val.batch(), test.batch()));
    Emit(o.log, fmt::format("[{}/{}] {} ({}): {} train, {} validation, {} test trajectories of {} steps", k + 1,
                           variants.size(), v.label, config.name, train.batch(), val.batch(), test.batch(),
                           train.horizon()));

    torch::manual_seed(config.training.seed);
    HybridBeliefModel model(config, params);
    // The delay models: fitted once by MSE on their CAN labels, then shared by every variant with the
    // same delay block (paper: "the same delay models for all comparisons").
    if (config.structure.dynamics == Dynamics::kVehicle) {
      auto it = std::find_if(delay_fits.begin(), delay_fits.end(),
                             [&](const HybridBeliefModel& m) { return SameDelayBlock(m->config(), config); });
      if (it != delay_fits.end()) {
        CopyDelayModels(*it, model);
      } else {
        DelayFitOptions fit_options;
        fit_options.epochs = o.delay_epochs;
        fit_options.seed = static_cast<uint64_t>(o.seed);
        if (o.delay_epochs > 0) {
          const DelayFitSummary fit = FitDelayModels(model, train, val, fit_options);
          Emit(o.log, "  delay models: " + fit.Report());
        }
        delay_fits.push_back(model);
      }
    }
    TrainOptions topt;
    topt.on_epoch = [&](const EpochSummary& e) {
      Emit(o.log, fmt::format("  {:<12} epoch {:2}/{}  lr {:.2g}  train {:.3f}  val {:.3f} (median {:.3f}, NLL alone "
                             "{:.3f})  jittered {}  {:.1f} s",
                             v.label, e.epoch + 1, config.training.epochs, e.lr, e.train_loss, e.val_loss, e.val_median,
                             e.val_nll, e.jittered, e.seconds));
    };
    const auto t_train = std::chrono::steady_clock::now();
    try {
      // As `train`: the process-noise scales set to the data's noise level first.
      rec.noise_offset = CalibrateNoiseScale(model, SubsetBatch(train, nullptr, 64, config.training.seed, false));
      const TrainSummary summary = Train(model, train, val, topt);
      rec.best_epoch = summary.best_epoch;
      rec.best_val_loss = summary.best_val_loss;
      rec.train_seconds = Seconds(t_train);
      const fs::path dir = fs::path(o.out) / config.name;
      fs::create_directories(dir);
      SaveModelFile(model->Export(), (dir / "model.bdm").string());
      const auto t_eval = std::chrono::steady_clock::now();
      EvalResult r = Evaluate(model, test, test_origins);
      rec.eval_seconds = Seconds(t_eval);
      r.summary.model = config.name;
      rec.median_nll = r.summary.median_nll;
      rec.mean_nll = r.summary.mean_nll;
      rec.median_loss = r.summary.median_loss;
      rec.mean_loss = r.summary.mean_loss;
      Emit(o.log, fmt::format("  {:<12} best epoch {} (val {:.3f}), {:.1f} s; test: median NLL {:.2f} (with c_pi term "
                             "{:.2f}), mean {:.2f}, p75 {:.2f}, coverage 68% {:.3f} 95% {:.3f}",
                             v.label, rec.best_epoch + 1, rec.best_val_loss, rec.train_seconds, r.summary.median_nll,
                             r.summary.median_loss, r.summary.mean_nll, r.summary.p75_nll, r.summary.coverage_68,
                             r.summary.coverage_95));
      result.results.push_back(std::move(r));
    } catch (const std::runtime_error& e) {  // a diverged variant does not stop the suite
      rec.train_seconds = Seconds(t_train);
      rec.error = e.what();
      Emit(o.log, fmt::format("ablate: variant {} failed: {}", v.label, e.what()));
    }
    result.records.push_back(rec);
    // Rewritten after every variant, so an interrupted run keeps a record.
    io::WriteFileAtomically((fs::path(o.out) / "ablation.json").string(), AblationJson(o, result));
  }

  std::vector<std::string> failed;
  for (const auto& r : result.records)
    if (!r.error.empty()) failed.push_back(r.label);
  if (!result.results.empty()) {
    const auto files = WriteEvalReport(o.out, result.results, o.plots);
    Emit(o.log, fmt::format("suite {}: {} variants in {:.1f} min; wrote {} report files and ablation.json to {}", o.suite,
                           result.results.size(), Seconds(suite_start) / 60.0, files.size(), o.out));
  }
  if (!failed.empty())
    throw std::runtime_error(fmt::format("ablate: {} of {} variants failed ({}); see {}/ablation.json", failed.size(),
                                         result.records.size(), fmt::join(failed, ", "), o.out));
  return result;
}

}  // namespace beliefdrive::learn
