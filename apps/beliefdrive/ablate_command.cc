// `beliefdrive ablate`: trains and evaluates every variant of one ablation suite of the paper on
// the same data split (docs/learning.md, "Ablation"). Output:
//   OUT/<name>/model.bdm          the trained model of each variant (name = config.name)
//   OUT/summary.json, OUT/<name>/trajectories.csv, OUT/*_boxplot.png   (WriteEvalReport, test set)
//   OUT/ablation.json             suite, preset, seed, data, per variant the training summary
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <torch/torch.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/learn/ablation.h"
#include "beliefdrive/learn/delay_training.h"
#include "beliefdrive/learn_data/model_file.h"
#include "beliefdrive/learn/pipeline.h"
#include "beliefdrive/learn/trainer.h"
#include "beliefdrive/vehicle/params.h"
#include "commands.h"

namespace beliefdrive::app {
namespace {

namespace fs = std::filesystem;

struct AblateOptions {
  std::string suite, out, preset = "small", mapping;
  std::string baseline = std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/models/bline.yaml";
  std::vector<std::string> data, test_data;
  int64_t seed = 0;
  int threads = 2;
  int epochs = 0;          ///< 0: the preset's
  double horizon_s = 0.0;  ///< 0: the preset's
  int delay_epochs = 20;   ///< FitDelayModels epochs (0: keep the initial delay models)
};

// What ablation.json records of one variant.
struct VariantRecord {
  std::string label, name, error;
  int epochs = 0, best_epoch = -1;
  double best_val_loss = 0.0, train_seconds = 0.0, eval_seconds = 0.0, median_nll = 0.0, mean_nll = 0.0;
  double noise_offset = 0.0;  ///< CalibrateNoiseScale: log-scale offset applied to the process noise
};

std::string JsonString(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\t':
        out += "\\t";
        break;
      default:
        if (static_cast<unsigned char>(c) < 0x20) {
          out += fmt::format("\\u{:04x}", static_cast<int>(c));
        } else {
          out += c;
        }
    }
  }
  return out + "\"";
}

std::string JsonStrings(const std::vector<std::string>& v) {
  std::string out = "[";
  for (size_t i = 0; i < v.size(); ++i) out += (i ? ", " : "") + JsonString(fs::absolute(v[i]).string());
  return out + "]";
}

// JSON number; non-finite values (a diverged loss) become null.
std::string JsonNumber(double x) { return std::isfinite(x) ? fmt::format("{}", x) : "null"; }

struct SplitCounts {
  size_t train_logs = 0, val_logs = 0, test_logs = 0;
  int64_t train = 0, val = 0, test = 0;
};

std::string AblationJson(const AblateOptions& o, const learn::AblationPreset& p, const SplitCounts& n,
                         const std::vector<VariantRecord>& records) {
  std::string s = "{\n";
  s += fmt::format("  \"suite\": {},\n", JsonString(o.suite));
  s += fmt::format(
      "  \"preset\": {{\"name\": {}, \"epochs\": {}, \"batch\": {}, \"lr\": {}, \"max_train_trajectories\": {}, "
      "\"max_eval_trajectories\": {}, \"horizon_s\": {}}},\n",
      JsonString(p.name), p.epochs, p.batch, p.lr, p.max_train_trajectories, p.max_eval_trajectories, p.horizon_s);
  s += fmt::format("  \"seed\": {},\n  \"threads\": {},\n", o.seed, o.threads);
  s += fmt::format("  \"baseline\": {},\n", JsonString(fs::absolute(o.baseline).string()));
  s += fmt::format("  \"data\": {},\n  \"test_data\": {},\n", JsonStrings(o.data), JsonStrings(o.test_data));
  s += fmt::format(
      "  \"split\": {{\"train_logs\": {}, \"validation_logs\": {}, \"test_logs\": {}, \"train_trajectories\": {}, "
      "\"validation_trajectories\": {}, \"test_trajectories\": {}}},\n",
      n.train_logs, n.val_logs, n.test_logs, n.train, n.val, n.test);
  s += "  \"variants\": [";
  for (size_t i = 0; i < records.size(); ++i) {
    const VariantRecord& r = records[i];
    s += fmt::format(
        "{}\n    {{\"label\": {}, \"name\": {}, \"epochs\": {}, \"best_epoch\": {}, \"best_val_loss\": {}, "
        "\"train_seconds\": {:.3f}, \"eval_seconds\": {:.3f}, \"noise_offset\": {}, \"test_median_nll\": {}, "
        "\"test_mean_nll\": {}",
        i ? "," : "", JsonString(r.label), JsonString(r.name), r.epochs, r.best_epoch, JsonNumber(r.best_val_loss),
        r.train_seconds, r.eval_seconds, JsonNumber(r.noise_offset), JsonNumber(r.median_nll), JsonNumber(r.mean_nll));
    if (!r.error.empty()) s += fmt::format(", \"error\": {}", JsonString(r.error));
    s += "}";
  }
  s += "\n  ]\n}\n";
  return s;
}

double Seconds(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
}

void RunAblate(const AblateOptions& o) {
  torch::set_num_threads(o.threads);
  learn::AblationPreset preset = learn::GetAblationPreset(o.preset);
  if (o.epochs > 0) preset.epochs = o.epochs;
  if (o.horizon_s > 0.0) preset.horizon_s = o.horizon_s;
  learn::ModelConfig baseline = learn::LoadModelConfigYaml(o.baseline);
  learn::ApplyPreset(preset, &baseline);
  baseline.training.seed = static_cast<uint64_t>(o.seed);
  const std::vector<learn::AblationVariant> variants = learn::AblationSuite(o.suite, baseline);

  // One dataset for the whole suite: the longest history any variant needs, the engine speed when any reads it.
  double history_s = 0.0;
  std::vector<learn::ModelConfig> configs;
  for (const auto& v : variants) configs.push_back(v.config);
  const learn::ModelConfig loader = learn::SharedLoaderConfig(configs, &history_s);
  const learn::DatasetOptions dopt = learn::DatasetOptionsFor(loader, preset.horizon_s, history_s);
  const learn::Dataset data = learn::LoadModelDataset(o.data, o.mapping, loader, dopt);
  std::fprintf(stderr, "data: %s\n", data.report.BriefReport().c_str());

  // Split by episode: 70 / 15 / 15 % (train / validation / test), or 85 / 15 % with --test-data.
  learn::Dataset train_set, val_set, test_set;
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
    test_set = learn::LoadModelDataset(o.test_data, o.mapping, loader, dopt);
    std::fprintf(stderr, "test data: %s\n", test_set.report.BriefReport().c_str());
  }
  if (train_set.logs.empty() || val_set.logs.empty() || test_set.logs.empty())
    throw std::runtime_error("ablate: the episode split left an empty train, validation or test set");

  fs::create_directories(o.out);
  SplitCounts counts{train_set.logs.size(), val_set.logs.size(), test_set.logs.size(), 0, 0, 0};
  std::vector<VariantRecord> records;
  std::vector<learn::HybridBeliefModel> delay_fits;  // one per distinct delay block
  std::vector<learn::EvalResult> results;
  const vehicle::Params<double> params = vehicle::DefaultParams();
  const auto suite_start = std::chrono::steady_clock::now();
  for (size_t k = 0; k < variants.size(); ++k) {
    const learn::AblationVariant& v = variants[k];
    const learn::ModelConfig& config = v.config;
    VariantRecord rec{v.label, config.name, {}, config.training.epochs};
    // The same trajectories for every variant: the windows come from the shared dataset, the
    // subsets depend only on the seed and the (equal) batch sizes.
    std::vector<learn::TrajectoryOrigin> train_origins, val_origins, test_origins;
    learn::TrajectoryBatch train = learn::MakeBatch(train_set, config, 0, &train_origins);
    learn::TrajectoryBatch val = learn::MakeBatch(val_set, config, 0, &val_origins);
    learn::TrajectoryBatch test = learn::MakeBatch(test_set, config, 0, &test_origins);
    train = learn::SubsetBatch(train, &train_origins, preset.max_train_trajectories, config.training.seed, false);
    val = learn::SubsetBatch(val, &val_origins, preset.max_eval_trajectories, config.training.seed, true);
    test = learn::SubsetBatch(test, &test_origins, preset.max_eval_trajectories, config.training.seed, true);
    counts.train = train.batch();
    counts.val = val.batch();
    counts.test = test.batch();
    if (train.batch() == 0 || val.batch() == 0 || test.batch() == 0)
      throw std::runtime_error(
          fmt::format("ablate: no trajectories of {:.2f} s in the train ({}), validation ({}) or test ({}) set",
                      preset.horizon_s, train.batch(), val.batch(), test.batch()));
    std::printf("[%zu/%zu] %s (%s): %lld train, %lld validation, %lld test trajectories of %lld steps\n", k + 1,
                variants.size(), v.label.c_str(), config.name.c_str(), static_cast<long long>(train.batch()),
                static_cast<long long>(val.batch()), static_cast<long long>(test.batch()),
                static_cast<long long>(train.horizon()));
    std::fflush(stdout);

    torch::manual_seed(config.training.seed);
    learn::HybridBeliefModel model(config, params);
    // The delay models: fitted once by MSE on their CAN labels, then shared by every variant with the
    // same delay block (paper: "the same delay models for all comparisons").
    if (config.structure.dynamics == learn::Dynamics::kVehicle) {
      const auto& d = config.delay;
      auto same = [&](const learn::HybridBeliefModel& m) {
        const auto& e = m->config().delay;
        return e.engine == d.engine && e.steer == d.steer && e.rpm_reference == d.rpm_reference && e.widths == d.widths;
      };
      auto it = std::find_if(delay_fits.begin(), delay_fits.end(), same);
      if (it != delay_fits.end()) {
        learn::CopyDelayModels(*it, model);
      } else {
        learn::DelayFitOptions dopt_fit;
        dopt_fit.epochs = o.delay_epochs;
        dopt_fit.seed = static_cast<uint64_t>(o.seed);
        if (o.delay_epochs > 0) {
          const learn::DelayFitSummary fit = learn::FitDelayModels(model, train, val, dopt_fit);
          std::printf("  delay models: %s\n", fit.Report().c_str());
        }
        delay_fits.push_back(model);
      }
    }
    learn::TrainOptions topt;
    topt.on_epoch = [&](const learn::EpochSummary& e) {
      std::printf("  %-12s epoch %2d/%d  lr %.2g  train %.3f  val %.3f (median %.3f)  jittered %lld  %.1f s\n",
                  v.label.c_str(), e.epoch + 1, config.training.epochs, e.lr, e.train_loss, e.val_loss, e.val_median,
                  static_cast<long long>(e.jittered), e.seconds);
      std::fflush(stdout);
    };
    const auto t_train = std::chrono::steady_clock::now();
    try {
      // As `beliefdrive train`: the process-noise scales set to the data's noise level first.
      rec.noise_offset =
          learn::CalibrateNoiseScale(model, learn::SubsetBatch(train, nullptr, 64, config.training.seed, false));
      const learn::TrainSummary summary = learn::Train(model, train, val, topt);
      rec.best_epoch = summary.best_epoch;
      rec.best_val_loss = summary.best_val_loss;
      rec.train_seconds = Seconds(t_train);
      const fs::path dir = fs::path(o.out) / config.name;
      fs::create_directories(dir);
      learn::SaveModelFile(model->Export(), (dir / "model.bdm").string());
      const auto t_eval = std::chrono::steady_clock::now();
      learn::EvalResult r = learn::Evaluate(model, test, test_origins);
      rec.eval_seconds = Seconds(t_eval);
      r.summary.model = config.name;
      rec.median_nll = r.summary.median_nll;
      rec.mean_nll = r.summary.mean_nll;
      std::printf(
          "  %-12s best epoch %d (val %.3f), %.1f s; test: median NLL %.2f, mean %.2f, p75 %.2f, "
          "coverage 68%% %.3f 95%% %.3f\n",
          v.label.c_str(), rec.best_epoch + 1, rec.best_val_loss, rec.train_seconds, r.summary.median_nll,
          r.summary.mean_nll, r.summary.p75_nll, r.summary.coverage_68, r.summary.coverage_95);
      results.push_back(std::move(r));
    } catch (const std::runtime_error& e) {  // a diverged variant does not stop the suite
      rec.train_seconds = Seconds(t_train);
      rec.error = e.what();
      std::fprintf(stderr, "ablate: variant %s failed: %s\n", v.label.c_str(), e.what());
    }
    records.push_back(rec);
    // Rewritten after every variant, so an interrupted run keeps a record.
    io::WriteFileAtomically((fs::path(o.out) / "ablation.json").string(), AblationJson(o, preset, counts, records));
  }

  std::vector<std::string> failed;
  for (const auto& r : records)
    if (!r.error.empty()) failed.push_back(r.label);
  if (!results.empty()) {
    const auto files = learn::WriteEvalReport(o.out, results, true);
    std::printf("suite %s: %zu variants in %.1f min; wrote %zu report files and ablation.json to %s\n", o.suite.c_str(),
                results.size(), Seconds(suite_start) / 60.0, files.size(), o.out.c_str());
  }
  if (!failed.empty())
    throw std::runtime_error(fmt::format("ablate: {} of {} variants failed ({}); see {}/ablation.json", failed.size(),
                                         records.size(), fmt::format("{}", fmt::join(failed, ", ")), o.out));
}

}  // namespace

void RegisterAblateCommand(CLI::App& app) {
  auto opt = std::make_shared<AblateOptions>();
  auto* cmd = app.add_subcommand("ablate", "Train and evaluate every variant of one of the paper's ablation suites");
  std::string suites;
  for (const auto& s : learn::AblationSuiteNames()) suites += (suites.empty() ? "" : ", ") + s;
  cmd->add_option("--suite", opt->suite, "Suite: " + suites)
      ->required()
      ->check(CLI::IsMember(learn::AblationSuiteNames()));
  cmd->add_option("--data", opt->data, "Dataset directory (from 'generate') or CSV log; repeatable")->required();
  cmd->add_option("--out", opt->out, "Output directory (models, report, ablation.json)")->required();
  cmd->add_option("--preset", opt->preset, "Training budget: small (< 45 min per suite on 2 cores) or paper")
      ->capture_default_str()
      ->check(CLI::IsMember(learn::AblationPresetNames()));
  cmd->add_option("--test-data", opt->test_data, "Held-out test logs (default: 15 % of the --data episodes)");
  cmd->add_option("--mapping", opt->mapping, "Column mapping YAML for logs not in the simulator format");
  cmd->add_option("--baseline", opt->baseline, "Baseline model YAML the variants modify")
      ->capture_default_str()
      ->check(CLI::ExistingFile);
  cmd->add_option("--seed", opt->seed, "Seed of the split, the subsets, the initialisation and the shuffles")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--threads", opt->threads, "LibTorch threads")->capture_default_str()->check(CLI::PositiveNumber);
  cmd->add_option("--epochs", opt->epochs, "Override the preset's epochs")->check(CLI::PositiveNumber);
  cmd->add_option("--delay-epochs", opt->delay_epochs, "Epochs of the shared delay-model MSE fit (0: skip)")
      ->capture_default_str();
  cmd->add_option("--horizon", opt->horizon_s, "Override the preset's horizon T [s]")->check(CLI::PositiveNumber);
  cmd->callback([opt] { RunAblate(*opt); });
}

}  // namespace beliefdrive::app
