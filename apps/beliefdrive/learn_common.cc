#include "learn_common.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <stdexcept>

#include <fmt/format.h>
#include <torch/torch.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/learn/delay_training.h"
#include "beliefdrive/learn_data/model_file.h"
#include "beliefdrive/learn/pipeline.h"
#include "beliefdrive/learn/trainer.h"
#include "beliefdrive/vehicle/params.h"
#include "progress.h"

namespace beliefdrive::app {

namespace fs = std::filesystem;

namespace {

learn::DatasetOptions DataOptions(const learn::ModelConfig& config, double horizon_s, double stride_s,
                                  double history_s) {
  learn::DatasetOptions d = learn::DatasetOptionsFor(config, horizon_s, history_s);
  d.stride_steps = std::max(1, static_cast<int>(std::lround(stride_s / config.dt)));
  return d;
}

/// The equivalent command line (recorded as provenance; config values after the flags' overrides).
std::string TrainCommandLine(const TrainCommandOptions& o, const learn::ModelConfig& c) {
  std::string cmd = "beliefdrive train";
  for (const auto& d : o.data) cmd += " --data " + d;
  cmd += fmt::format(" --model {} --out {} --epochs {} --batch {} --lr {} --seed {} --horizon {} --stride {}"
                     " --val-fraction {} --delay-epochs {}",
                     o.model_config, o.out, c.training.epochs, c.training.batch, c.training.lr, c.training.seed,
                     o.horizon_s, o.stride_s, o.val_fraction, o.delay_epochs);
  if (o.max_trajectories > 0) cmd += fmt::format(" --max-trajectories {}", o.max_trajectories);
  if (!o.mapping.empty()) cmd += " --mapping " + o.mapping;
  if (!o.vehicle.empty()) cmd += " --vehicle " + o.vehicle;
  if (o.no_calibrate) cmd += " --no-calibrate";
  if (o.float32) cmd += " --float32";
  return cmd;
}

double HistorySeconds(const learn::ModelConfig& c) { return c.HasInitNetwork() ? c.init.tau : 0.0; }

}  // namespace

void RunTrain(const TrainCommandOptions& o) {
  torch::set_num_threads(o.threads);
  learn::ModelConfig config = learn::LoadModelConfigYaml(o.model_config);
  if (o.epochs > 0) config.training.epochs = o.epochs;
  if (o.batch > 0) config.training.batch = o.batch;
  if (o.lr > 0) config.training.lr = o.lr;
  if (o.seed >= 0) config.training.seed = static_cast<uint64_t>(o.seed);
  const vehicle::Params<double> params = o.vehicle.empty() ? vehicle::DefaultParams() : vehicle::LoadParamsYaml(o.vehicle);

  const learn::Dataset data = learn::LoadModelDataset(
      o.data, o.mapping, config, DataOptions(config, o.horizon_s, o.stride_s, HistorySeconds(config)));
  std::fprintf(stderr, "data: %s\n", data.report.BriefReport().c_str());
  if (!data.Has(learn::kChRpm) && config.structure.dynamics == learn::Dynamics::kVehicle &&
      config.delay.engine != learn::EngineDelay::kNone) {
    // The mapping declares rpm absent (e.g. a car logged without engine speed): paper's engine
    // delay model off, throttle drives F_x through P(e_ref) P(u_t) (delay.engine: none).
    std::fprintf(stderr, "note: the logs have no engine RPM: delay.engine set to none (throttle drives F_x)\n");
    config.delay.engine = learn::EngineDelay::kNone;
  }
  auto [train_set, val_set] = data.Split(o.val_fraction, config.training.seed);
  if (train_set.logs.empty()) throw std::invalid_argument("train: no log left for training (lower --val-fraction)");
  if (val_set.logs.empty()) {
    std::fprintf(stderr, "warning: no validation episode (one log or --val-fraction 0): the best epoch is chosen "
                         "on the training set\n");
    val_set = train_set;
  }
  std::vector<learn::TrajectoryOrigin> train_origins, val_origins;
  learn::TrajectoryBatch train = learn::MakeBatch(train_set, config, 0, &train_origins);
  learn::TrajectoryBatch val = learn::MakeBatch(val_set, config, 0, &val_origins);
  train = learn::SubsetBatch(train, &train_origins, o.max_trajectories, config.training.seed, false);
  std::fprintf(stderr, "train: %lld trajectories from %zu logs; validation: %lld from %zu logs; horizon %lld steps\n",
               static_cast<long long>(train.batch()), train_set.logs.size(), static_cast<long long>(val.batch()),
               val_set.logs.size(), static_cast<long long>(train.horizon()));

  torch::manual_seed(config.training.seed);
  learn::HybridBeliefModel model(config, params);
  if (o.delay_epochs > 0 && config.structure.dynamics == learn::Dynamics::kVehicle) {
    // The delay models first, by MSE on their CAN labels (paper: fixed while the rest trains).
    learn::DelayFitOptions d;
    d.epochs = o.delay_epochs;
    d.seed = config.training.seed;
    const learn::DelayFitSummary s = learn::FitDelayModels(model, train, val, d);
    std::fprintf(stderr, "delay models: %s\n", s.Report().c_str());
  }
  double noise_offset = 0.0;
  if (!o.no_calibrate) {
    noise_offset =
        learn::CalibrateNoiseScale(model, learn::SubsetBatch(train, nullptr, 64, config.training.seed, false));
    std::fprintf(stderr, "noise calibration: process noise scaled by exp(%.2f)\n", noise_offset);
  }
  if (o.float32) {
    model->to(torch::kFloat32);
    train = train.To(torch::kCPU, torch::kFloat32);
    val = val.To(torch::kCPU, torch::kFloat32);
  }
  learn::TrainOptions topt;
  topt.checkpoint_dir = o.checkpoint;
  topt.resume = o.resume;
  if (!o.checkpoint.empty()) fs::create_directories(o.checkpoint);
  ProgressBar bar;
  const int epochs = config.training.epochs;
  topt.on_batch = [&](int epoch, int64_t done, int64_t total, double running) {
    bar.Update(epoch + static_cast<double>(done) / static_cast<double>(total), epochs,
               fmt::format("epoch {}/{}  {}/{} trajectories  running loss {:.3f}", epoch + 1, epochs, done, total,
                           running));
  };
  topt.on_epoch = [&](const learn::EpochSummary& e) {
    // One permanent line per epoch (the bar above is redrawn in place on a terminal).
    bar.Finish();
    std::fprintf(stderr, "epoch %d/%d  lr %.3g  train loss %.3f  validation loss mean %.3f median %.3f (NLL alone %.3f)  %.1f s\n",
                 e.epoch + 1, epochs, e.lr, e.train_loss, e.val_loss, e.val_median, e.val_nll, e.seconds);
  };
  const learn::TrainSummary summary = learn::Train(model, train, val, topt);
  bar.Finish();
  std::fprintf(stderr, "%s\n", summary.BriefReport().c_str());

  if (o.float32) model->to(torch::kFloat64);
  learn::ModelFile file = model->Export();
  std::string data_list;
  for (const auto& d : o.data) data_list += (data_list.empty() ? "" : ", ") + fmt::format("\"{}\"", d);
  file.provenance = fmt::format(
      "trainer: beliefdrive {}\ncommand: \"{}\"\ndata: [{}]\nmapping: \"{}\"\nseed: {}\nepochs: {}\nbest_epoch: {}\n"
      "best_validation_mean_loss: {}\nfinal_train_loss: {}\ntrain_trajectories: {}\nvalidation_trajectories: {}\n"
      "horizon_steps: {}\ndata_kept_s: {}\nnoise_calibration_offset: {}\n",
      BELIEFDRIVE_VERSION, TrainCommandLine(o, config), data_list, o.mapping.empty() ? "built-in simulator mapping" : o.mapping,
      config.training.seed, summary.epochs.size(), summary.best_epoch, summary.best_val_loss,
      summary.epochs.empty() ? 0.0 : summary.epochs.back().train_loss, train.batch(), val.batch(), train.horizon(),
      data.KeptSeconds(), noise_offset);
  const fs::path out(o.out);
  if (out.has_parent_path()) fs::create_directories(out.parent_path());
  learn::SaveModelFile(file, o.out);
  io::WriteFileAtomically(o.out + ".train.txt",
                          fmt::format("data: {}\ntrain trajectories {}, validation {}\nseed {}\n{}\n{}", 
                                      data.report.BriefReport(), train.batch(), val.batch(), config.training.seed,
                                      summary.FullReport(), data.report.FullReport(20)));
  std::printf("wrote %s (%s; %s)\n", o.out.c_str(), config.name.c_str(), summary.BriefReport().c_str());
}

void RunEval(const EvalCommandOptions& o) {
  torch::set_num_threads(o.threads);
  std::vector<learn::HybridBeliefModel> models;
  std::vector<std::string> names;
  std::map<std::string, int> seen;
  for (const auto& path : o.models) {
    models.push_back(learn::ImportModel(learn::LoadModelFile(path)));
    // Report names are the config names, made unique with a counter (a directory per model).
    const std::string& base = models.back()->config().name;
    const int k = seen[base]++;
    names.push_back(k == 0 ? base : fmt::format("{}_{}", base, k + 1));
  }
  std::vector<learn::ModelConfig> configs;
  for (const auto& m : models) configs.push_back(m->config());
  double history_s = 0.0;
  const learn::ModelConfig loader = learn::SharedLoaderConfig(configs, &history_s);
  const learn::Dataset data =
      learn::LoadModelDataset(o.data, o.mapping, loader, DataOptions(loader, o.horizon_s, o.stride_s, history_s));
  std::fprintf(stderr, "data: %s\n", data.report.BriefReport().c_str());
  std::vector<learn::EvalResult> results;
  for (size_t i = 0; i < models.size(); ++i) {
    std::vector<learn::TrajectoryOrigin> origins;
    learn::TrajectoryBatch batch = learn::MakeBatch(data, models[i]->config(), 0, &origins);
    batch = learn::SubsetBatch(batch, &origins, o.max_trajectories, 0, true);
    ProgressBar bar;
    results.push_back(learn::Evaluate(models[i], batch, origins));
    results.back().summary.model = names[i];
    const auto& s = results.back().summary;
    std::printf("%-20s %zu trajectories  median NLL %.2f  mean %.2f  p75 %.2f  coverage 68%% %.3f  95%% %.3f  "
                "median final distance error %.2f m  (%.1f s)\n",
                names[i].c_str(), s.trajectories, s.median_nll, s.mean_nll, s.p75_nll, s.coverage_68, s.coverage_95,
                s.median_final_error[0], bar.Elapsed());
  }
  const auto files = learn::WriteEvalReport(o.out, results, !o.no_plots);
  std::printf("wrote %zu files to %s\n", files.size(), o.out.c_str());
}

}  // namespace beliefdrive::app
