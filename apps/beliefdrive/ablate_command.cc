// `beliefdrive ablate`: trains and evaluates every variant of one ablation suite of the paper on
// the same data split (docs/learning.md, "Ablation"). Output:
//   OUT/<name>/model.bdm          the trained model of each variant (name = config.name)
//   OUT/summary.json, OUT/<name>/trajectories.csv, OUT/*_boxplot.png   (WriteEvalReport, test set)
//   OUT/ablation.json             suite, preset, seed, data, per variant the training summary
#include <cstdio>
#include <memory>
#include <string>

#include "beliefdrive/learn/recipes.h"
#include "commands.h"

namespace beliefdrive::app {

void RegisterAblateCommand(CLI::App& app) {
  auto opt = std::make_shared<learn::AblateRecipeOptions>();
  opt->baseline = std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/models/bline.yaml";
  auto* cmd = app.add_subcommand("ablate", "Train and evaluate every variant of one of the paper's ablation suites");
  std::string suites;
  for (const auto& s : learn::AblationSuiteNames()) suites += (suites.empty() ? "" : ", ") + s;
  cmd->add_option("--suite", opt->suite, "Suite: " + suites)
      ->required()
      ->check(CLI::IsMember(learn::AblationSuiteNames()));
  cmd->add_option("--data", opt->data, "Dataset directory (from 'generate') or CSV log; repeatable")->required();
  cmd->add_option("--out", opt->out, "Output directory (models, report, ablation.json)")->required();
  cmd->add_option("--preset", opt->preset, "Training budget: small (< 45 min per suite on 2 cores), medium (T = 5 s, float32, ~3 min per variant) or paper")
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
  cmd->callback([opt] {
    learn::AblateRecipeOptions o = *opt;
    o.log = [](const std::string& line) {
      std::printf("%s\n", line.c_str());
      std::fflush(stdout);
    };
    learn::RunAblateRecipe(o);
  });
}

}  // namespace beliefdrive::app
