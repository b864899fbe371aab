// `beliefdrive vehicle rollout|params`: the parametric model from the command line.
#include <cstdio>
#include <fstream>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/vehicle/params.h"
#include "beliefdrive/vehicle/rollout.h"
#include "commands.h"

namespace beliefdrive::app {
namespace {

struct RolloutArgs {
  std::string controls, out, config;
  double initial_speed = 0.0;
  double dt = 0.02;
  std::vector<double> process_noise = {0.01, 0.01, 0.001, 0.05};
  std::vector<double> initial_variance = {1e-5, 1e-5, 1e-5, 1e-5};
  std::vector<double> gains = {0.0, 0.0, 0.0};
};

void RunRollout(const RolloutArgs& a) {
  const vehicle::Params<double> params =
      a.config.empty() ? vehicle::DefaultParams() : vehicle::LoadParamsYaml(a.config);
  const vehicle::ControlSequence controls = vehicle::LoadControlsCsv(a.controls);
  vehicle::RolloutOptions opt;
  opt.model.dt = a.dt;
  opt.initial_state[vehicle::kVx] = a.initial_speed;
  for (int i = 0; i < 4; ++i) {
    opt.process_noise[i] = a.process_noise[i];
    opt.initial_variance[i] = a.initial_variance[i];
  }
  opt.gains = vehicle::FeedbackGains::SpeedAndSteer(a.gains[0], a.gains[1], a.gains[2]);
  const vehicle::Rollout r = vehicle::RolloutParametric(params, controls, opt);
  vehicle::WriteRolloutCsv(a.out, r);
  std::printf("wrote %s: %s\n", a.out.c_str(), vehicle::SummarizeRollout(r).c_str());
}

}  // namespace

void RegisterVehicleCommands(CLI::App& app) {
  auto* vehicle = app.add_subcommand("vehicle", "The parametric vehicle model");
  vehicle->require_subcommand(1);

  auto args = std::make_shared<RolloutArgs>();
  auto* rollout = vehicle->add_subcommand(
      "rollout", "Roll the parametric model (mean and x~ covariance) over a controls CSV on flat ground");
  rollout->add_option("--controls", args->controls, "CSV with header t,throttle,brake,steering (s, [0,1], [0,1], [-1,1])")
      ->required();
  rollout->add_option("--out", args->out, "Output CSV: one row per model step")->required();
  rollout->add_option("--config", args->config, "Vehicle parameter YAML (defaults: beliefdrive vehicle params)");
  rollout->add_option("--initial-speed", args->initial_speed, "Initial forward speed v_x [m/s]")->capture_default_str();
  rollout->add_option("--dt", args->dt, "Model time step [s]")->capture_default_str()->check(CLI::PositiveNumber);
  rollout->add_option("--process-noise", args->process_noise,
                      "Constant diagonal Q for (p_x, p_y, yaw, v_x) [units^2/s]")
      ->expected(4)
      ->capture_default_str();
  rollout->add_option("--initial-variance", args->initial_variance, "Diagonal of P_0 for (p_x, p_y, yaw, v_x)")
      ->expected(4)
      ->capture_default_str();
  rollout->add_option("--gains", args->gains,
                      "Closed-loop covariance gains k_speed [1/s], k_lateral [rad/m], k_yaw [1] (0: open loop)")
      ->expected(3)
      ->capture_default_str();
  rollout->callback([args] { RunRollout(*args); });

  auto out_path = std::make_shared<std::string>();
  auto* params = vehicle->add_subcommand("params", "Print the default vehicle parameters as YAML");
  params->add_option("--out", *out_path, "Write to this file instead of stdout");
  params->callback([out_path] {
    const std::string yaml = vehicle::ParamsToYaml(vehicle::DefaultParams());
    if (out_path->empty()) {
      std::fputs(yaml.c_str(), stdout);
      return;
    }
    std::ofstream f(*out_path);
    f << yaml;
    if (!f) throw std::runtime_error(fmt::format("{}: cannot write", *out_path));
  });
}

}  // namespace beliefdrive::app
