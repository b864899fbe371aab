// `beliefdrive eval`: evaluates one or more model files on held-out logs and writes a report
// (per-trajectory CSV, summary.json, box plots; docs/learning.md, "Pipeline").
#include <cstdio>

#include <fmt/format.h>

#include "beliefdrive/learn/pipeline.h"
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
}

}  // namespace beliefdrive::app
