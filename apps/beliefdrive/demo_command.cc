// `beliefdrive demo`: runs the most complete pipeline that exists on embedded defaults and says
// what it ran. Today: the parametric vehicle model with belief propagation over a built-in
// manoeuvre, a procedural world driven by the MuJoCo plant and a data-collection driver (a small
// dataset), and the shipped learned model (models/bline.bdm) evaluated on that fresh data against
// the parametric and constant-velocity baselines, then the risk-aware controller driving the
// plant closed loop through a short scenario.
#include <cstdio>
#include <filesystem>

#include "beliefdrive/sim/dataset.h"
#include "beliefdrive/vehicle/params.h"
#include "beliefdrive/vehicle/rollout.h"
#include "commands.h"
#ifdef BELIEFDRIVE_HAVE_LEARN
#include "learn_common.h"
#endif

namespace beliefdrive::app {

void RegisterDemoCommand(CLI::App& app) {
  auto out_dir = std::make_shared<std::string>("out/demo");
  auto quick = std::make_shared<bool>(false);
  auto* demo = app.add_subcommand("demo", "Run the main job on embedded defaults");
  demo->add_option("--out", *out_dir, "Output directory")->capture_default_str();
  demo->add_flag("--quick", *quick,
                 "Closed loop with a small controller (256 samples x 100 steps; for the sanitizer tests)");
  demo->callback([out_dir, quick] {
    std::filesystem::create_directories(*out_dir);
    const auto params = vehicle::DefaultParams();
    const auto controls = vehicle::DemoManeuver(12.0);
    std::printf("beliefdrive demo: parametric RZR model (%d fit constants, defaults) with belief propagation\n",
                vehicle::ParamCount());
    std::printf("  manoeuvre: 12 s at 50 Hz: 3 s full throttle, 3 s left turn, 3 s right turn, 3 s full brake\n");
    for (const bool closed : {false, true}) {
      vehicle::RolloutOptions opt;
      if (closed) opt.gains = vehicle::FeedbackGains::SpeedAndSteer(1.0, 0.2, 1.0);
      const auto r = vehicle::RolloutParametric(params, controls, opt);
      const std::string path = *out_dir + (closed ? "/rollout_closed_loop.csv" : "/rollout_open_loop.csv");
      vehicle::WriteRolloutCsv(path, r);
      std::printf("  %s covariance -> %s\n    %s\n", closed ? "closed-loop" : "open-loop", path.c_str(),
                  vehicle::SummarizeRollout(r).c_str());
    }
    sim::GenerateOptions data;
    data.worlds = 1;
    data.minutes = 0.5;
    data.seed = 1;
    data.world_size_m = 80.0;
    data.out_dir = *out_dir + "/dataset";
    std::printf("  MuJoCo plant: one 80 m procedural world (seed 1), 30 s of human-like driving at 50 Hz\n");
    const auto summary = sim::GenerateDataset(data);
    std::printf("    %s -> %s\n", summary.Report().c_str(), data.out_dir.c_str());
#ifdef BELIEFDRIVE_HAVE_LEARN
    // The shipped models, trained by the pipeline on simulator data (docs/learning.md, "Shipped
    // models"), predicting 5 s ahead on data they have never seen.
    learn::EvalRecipeOptions eval;
    for (const char* m : {"bline", "parametric", "constant_velocity"})
      eval.models.push_back(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/" + m + ".bdm");
    eval.data = {data.out_dir};
    eval.out = *out_dir + "/eval";
    eval.horizon_s = 5.0;
    eval.stride_s = 1.0;
    std::printf("  learned belief dynamics: shipped models on this new data, 5 s horizons -> %s\n", eval.out.c_str());
    RunEval(eval);
#else
    std::printf("not in this build: the learned models' evaluation (build with LibTorch)\n");
#endif
    // The risk-aware controller driving the plant: Colored MPPI on the learned belief model with
    // the paper's cost on sigma points, through a short scenario (configs/scenarios/short.yaml).
    std::printf("  closed loop: risk-aware Colored MPPI (models/bline.bdm, configs/controllers/default.yaml) on the "
                "MuJoCo plant, scenario configs/scenarios/short.yaml\n");
    RunDriveCommand(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/short.yaml",
                    std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm",
                    std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/controllers/default.yaml", *out_dir + "/drive", -1,
                    *quick ? 256 : 0, *quick ? 100 : 0);
    std::printf("not in the demo (long): the paper's scenarios against the baselines, `make closed-loop` (docs/closed-loop.md)\n");
  });
}

}  // namespace beliefdrive::app
