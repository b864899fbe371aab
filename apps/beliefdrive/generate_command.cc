// `beliefdrive generate`: driving datasets from the MuJoCo plant (docs/simulator.md).
#include <cstdio>

#include <fmt/format.h>

#include "beliefdrive/sim/dataset.h"
#include "commands.h"
#include "progress.h"

namespace beliefdrive::app {

void RegisterGenerateCommand(CLI::App& app) {
  auto opt = std::make_shared<sim::GenerateOptions>();
  auto world_dir = std::make_shared<std::string>();
  auto* cmd = app.add_subcommand("generate", "Generate a driving dataset with the MuJoCo plant");
  cmd->add_option("--worlds", opt->worlds, "Number of procedural worlds (mixture desert 60, ranch 30, sage 10, dunes 5)")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  cmd->add_option("--minutes", opt->minutes, "Total driving time [min]")->capture_default_str()->check(CLI::PositiveNumber);
  cmd->add_option("--seed", opt->seed, "Seed of every random stream (recorded in the outputs)")->capture_default_str();
  cmd->add_option("--out", opt->out_dir, "Output directory")->required();
  cmd->add_option("--world", *world_dir, "Drive in this world directory (from 'world generate') instead");
  cmd->add_option("--size", opt->world_size_m, "Side of generated worlds [m]")->capture_default_str();
  cmd->add_option("--episode-seconds", opt->episode_max_s, "Episode time limit [s]")->capture_default_str();
  cmd->add_option("--stuck-seconds", opt->stuck_s,
                  "End an episode when the vehicle is stuck this long (slower than --stuck-speed under throttle "
                  ">= 0.2); its log stops at the onset. 0: never")
      ->capture_default_str();
  cmd->add_option("--stuck-speed", opt->stuck_speed_mps, "Ground speed below which a throttled vehicle is stuck [m/s]")
      ->capture_default_str();
  cmd->add_option("--threads", opt->threads, "Worker threads (output does not depend on it)")->capture_default_str();
  cmd->callback([opt, world_dir] {
    if (!world_dir->empty()) opt->world_dir = *world_dir;
    ProgressBar bar;
    const auto summary =
        sim::GenerateDataset(*opt, [&bar](double done, double total) {
          bar.Update(done, total, fmt::format("{:.0f}/{:.0f} s simulated  {:.1f}x real time", done, total,
                                              bar.Elapsed() > 0 ? done / bar.Elapsed() : 0.0));
        });
    bar.Finish();
    std::printf("wrote %s (seed %llu): %s\n", opt->out_dir.c_str(), static_cast<unsigned long long>(opt->seed),
                summary.Report().c_str());
  });
}

}  // namespace beliefdrive::app
