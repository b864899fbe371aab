// `beliefdrive eval`: evaluates one or more model files on held-out logs and writes a report
// (per-trajectory CSV, summary.json, box plots; docs/learning.md, "Pipeline").
#include <cstdio>

#include <fmt/format.h>

#include "beliefdrive/learn/pipeline.h"
#include "beliefdrive/learn/recipes.h"
#include "commands.h"
#include "learn_common.h"

namespace beliefdrive::app {

void RegisterEvalCommand(CLI::App& app) {
  struct Options : learn::EvalRecipeOptions {
    bool no_plots = false;
  };
  auto opt = std::make_shared<Options>();
  auto* cmd = app.add_subcommand("eval", "Evaluate model files on driving logs (NLL, errors, calibration)");
  cmd->add_option("--model", opt->models, "Model file (from 'train'); repeat to compare models side by side")->required();
  cmd->add_option("--data", opt->data, "Dataset directory or CSV log; repeatable")->required();
  cmd->add_option("--out", opt->out, "Report directory")->required();
  cmd->add_option("--mapping", opt->mapping, "Column mapping YAML for logs not in the simulator format");
  cmd->add_option("--horizon", opt->horizon_s, "Prediction horizon T [s]")->capture_default_str()->check(CLI::PositiveNumber);
  cmd->add_option("--stride", opt->stride_s, "Start-to-start distance of trajectories [s]")->capture_default_str()->check(CLI::PositiveNumber);
  cmd->add_option("--max-trajectories", opt->max_trajectories, "Evaluate at most this many trajectories (evenly spaced)");
  cmd->add_option("--threads", opt->threads, "LibTorch threads")->capture_default_str()->check(CLI::PositiveNumber);
  cmd->add_flag("--no-plots", opt->no_plots, "Skip the matplotlib box plots");
  cmd->callback([opt] {
    learn::EvalRecipeOptions o = *opt;
    o.plots = !opt->no_plots;
    RunEval(o);
  });

  auto cal = std::make_shared<learn::CalibrateRecipeOptions>();
  auto* c = app.add_subcommand("calibrate",
                               "Scale a trained model's process noise so that its 95 % ellipsoids hold 95 % of the "
                               "validation errors (docs/learning.md, \"Coverage calibration\")");
  c->add_option("--model", cal->model, "Model file to calibrate")->required();
  c->add_option("--data", cal->data,
                "The logs it was trained on (their validation episodes are used), or held-out logs with --held-out; "
                "repeatable")
      ->required();
  c->add_option("--out", cal->out, "Model file to write (may be --model)")->required();
  c->add_option("--mapping", cal->mapping, "Column mapping YAML for logs not in the simulator format");
  c->add_flag("--held-out", cal->held_out,
              "--data are held-out logs (worlds not trained in): calibrate on every episode, no split");
  c->add_option("--target", cal->target, "coverage_95 to reach, in (0, 1)")->capture_default_str();
  c->add_flag("--roll-noise", cal->roll_noise,
              "First widen Q on side slopes until sloped trajectories are covered like level ones "
              "(docs/learning.md, \"Side-slope noise\")");
  c->add_option("--horizon", cal->horizon_s, "Prediction horizon T [s]")->capture_default_str()->check(CLI::PositiveNumber);
  c->add_option("--stride", cal->stride_s, "Start-to-start distance of trajectories [s]")->capture_default_str()->check(CLI::PositiveNumber);
  c->add_option("--val-fraction", cal->val_fraction, "Validation share of the episodes (as in train)")->capture_default_str();
  c->add_option("--seed", cal->seed, "Episode split seed (default: the model's training seed, train's split)");
  c->add_option("--max-trajectories", cal->max_trajectories, "At most this many validation trajectories (0: all)")->capture_default_str();
  c->add_option("--threads", cal->threads, "LibTorch threads")->capture_default_str()->check(CLI::PositiveNumber);
  c->callback([cal] {
    learn::CalibrateRecipeOptions o = *cal;
    o.log = [](const std::string& line) { std::printf("%s\n", line.c_str()); };
    const learn::CalibrateRecipeResult r = learn::RunCalibrateRecipe(o);
    std::printf("wrote %s (coverage_95 %.3f -> %.3f)\n", o.out.c_str(), r.calibration.coverage_before,
                r.calibration.coverage_after);
  });
}

}  // namespace beliefdrive::app
