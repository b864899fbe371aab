// `beliefdrive drive`: one closed-loop run of the risk-aware controller on the MuJoCo plant
// (docs/drive.md): a scenario, a model and a controller in, a run report out.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "beliefdrive/drive/closed_loop.h"
#include "commands.h"
#include "progress.h"

namespace beliefdrive::app {
namespace {

struct DriveOptions {
  std::string scenario = std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/short.yaml";
  std::string model = std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm";
  std::string controller = std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/controllers/default.yaml";
  std::string out = "out/drive";
  int64_t seed = -1;  ///< -1: the scenario's
  int samples = 0, horizon = 0;  ///< 0: the controller's
  bool no_figures = false;
};

}  // namespace

void RunDriveCommand(const std::string& scenario_path, const std::string& model_path, const std::string& controller_path,
                     const std::string& out, int64_t seed, int samples, int horizon, bool figures) {
  drive::Scenario scenario = drive::LoadScenario(scenario_path);
  if (seed >= 0) scenario.seed = static_cast<uint64_t>(seed);
  const runtime::BeliefModel model = runtime::BeliefModel::Load(model_path);
  control::ControllerConfig controller = control::LoadControllerConfig(controller_path);
  if (samples > 0) controller.mppi.samples = samples;
  if (horizon > 0) controller.mppi.horizon = horizon;
  const std::string controller_name = std::filesystem::path(controller_path).stem().string();
  std::printf("drive: scenario %s (seed %llu), model %s, controller %s (%d samples x %d steps)\n", scenario.name.c_str(),
              static_cast<unsigned long long>(scenario.seed), model_path.c_str(), controller_path.c_str(),
              controller.mppi.samples, controller.mppi.horizon);
  ProgressBar bar;
  double start_distance = -1.0;
  drive::DriveResult r = drive::RunDrive(scenario, model, controller, [&](double t, double to_go) {
    if (start_distance < 0.0) start_distance = std::max(to_go, 1e-3);
    bar.Update(std::max(0.0, start_distance - to_go), start_distance, fmt::format("t {:.0f} s, {:.1f} m to go", t, to_go));
  });
  bar.Finish();
  r.summary.controller = controller_name;
  drive::WriteRunReport(r, out);
  const drive::DriveSummary& s = r.summary;
  std::printf("  %s after %.1f s: %.1f m at %.2f m/s mean (%.2f median, %.2f max), %d collision(s), %d rollover(s), "
              "%d safe stop(s), controller %.1f ms per call\n",
              s.goal_reached ? "goal reached" : ("ended: " + s.termination).c_str(), s.duration_s, s.distance_m,
              s.mean_speed_mps, s.median_speed_mps, s.max_speed_mps, s.collisions, s.rollovers, s.safe_stops,
              s.mean_iteration_ms);
  if (s.stalls > 0)
    std::printf("  %d stall(s) (under %.1f m in %.0f s), %.1f s in recovery\n", s.stalls,
                controller.recovery.min_progress_m, controller.recovery.window_s, s.recovery_s);
  if (std::isfinite(s.min_tree_clearance_m))
    std::printf("  %d close call(s) (a trunk within %.2f m), nearest trunk %.2f m from the vehicle\n", s.close_calls,
                r.scenario.close_call_m, s.min_tree_clearance_m);
  // Where the incidents were (all of them in summary.json), the first few here; a safe stop lasting
  // several controller calls is one line.
  constexpr int kIncidentLines = 8;
  int lines = 0;
  for (std::size_t k = 0; k < s.incidents.size() && lines < kIncidentLines; ++k) {
    const drive::Incident& e = s.incidents[k];
    if (k > 0 && e.kind == "safe_stop" && s.incidents[k - 1].kind == "safe_stop") continue;
    std::printf("  %s at t %.1f s, (%.1f, %.1f)", e.kind.c_str(), e.t_s, e.position.x(), e.position.y());
    if (std::isfinite(e.clearance_m)) std::printf(", %.2f m from the trunk", e.clearance_m);
    std::printf("\n");
    ++lines;
  }
  if (lines == kIncidentLines) std::printf("  ... (every incident: summary.json \"incidents\")\n");
  std::printf(
      "  %d safety-limit violation(s) (v_x above the roll/pitch speed limit by %.2f m/s), %.1f s above it, at most "
      "%.2f m/s\n",
      s.limit_violations, r.scenario.limit_margin_mps, s.limit_excess_s, s.max_limit_excess_mps);
  if (!s.zones.empty()) {
    std::printf("  mean speed: %.2f m/s in the open", s.open_mean_speed_mps);
    for (const drive::ZoneSummary& z : s.zones) std::printf(", %.2f m/s in %s (%.1f s)", z.mean_speed_mps, z.name.c_str(), z.time_s);
    std::printf("\n");
  }
  std::printf("  report: %s/ (summary.json, log.csv, report.json, predictions.csv, plan_costs.csv, world_preview.png)\n", out.c_str());
  if (figures) {
    std::string error;
    if (drive::DrawRunFigures(out, &error))
      std::printf("  figures: %s/speed_vx.png, speed_vy.png, uncertainty.png, profiles.png\n", out.c_str());
    else
      std::printf("  figures: not drawn (%s)\n", error.c_str());
  }
}

void RegisterDriveCommand(CLI::App& app) {
  auto o = std::make_shared<DriveOptions>();
  auto* cmd = app.add_subcommand("drive", "Drive a scenario closed loop with the risk-aware controller on the MuJoCo plant");
  cmd->add_option("--scenario", o->scenario, "Scenario YAML (configs/scenarios/)")->capture_default_str();
  cmd->add_option("--model", o->model, "Model file (.bdm)")->capture_default_str();
  cmd->add_option("--controller", o->controller, "Controller YAML (configs/controllers/)")->capture_default_str();
  cmd->add_option("--seed", o->seed, "Seed (default: the scenario's)");
  cmd->add_option("--out", o->out, "Run report directory")->capture_default_str();
  cmd->add_option("--samples", o->samples, "Override the controller's sample count");
  cmd->add_option("--horizon", o->horizon, "Override the controller's horizon [steps]");
  cmd->add_flag("--no-figures", o->no_figures, "Skip the PNG figures (tools/plots/drive_report.py)");
  cmd->callback([o] {
    RunDriveCommand(o->scenario, o->model, o->controller, o->out, o->seed, o->samples, o->horizon, !o->no_figures);
  });
}

void RegisterCompareCommand(CLI::App& app) {
  struct CompareOptions {
    std::vector<std::string> runs, labels;
    std::string out = "out/compare";
  };
  auto o = std::make_shared<CompareOptions>();
  auto* cmd = app.add_subcommand("compare", "Tabulate closed-loop runs side by side (Markdown, CSV) and draw their speed profiles");
  cmd->add_option("runs", o->runs, "Run directories written by `beliefdrive drive`")->required();
  cmd->add_option("--labels", o->labels, "One label per run (default: the directory names)")->delimiter(',');
  cmd->add_option("--out", o->out, "Output directory")->capture_default_str();
  cmd->callback([o] {
    const drive::CompareResult r = drive::CompareRuns(o->runs, o->labels, o->out);
    std::printf("%s", r.markdown.c_str());
    std::printf("compare: %s/compare.md, %s/compare.csv", o->out.c_str(), o->out.c_str());
    if (r.figure)
      std::printf(", %s/speed_profiles.png\n", o->out.c_str());
    else
      std::printf("\n  speed profiles not drawn (%s)\n", r.figure_error.c_str());
  });
}

}  // namespace beliefdrive::app
