// `beliefdrive generate`: driving datasets from the MuJoCo plant (docs/simulator.md).
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <mutex>

#include <fmt/format.h>

#include "beliefdrive/sim/dataset.h"
#include "commands.h"

namespace beliefdrive::app {
namespace {

// A progress bar on stderr: redrawn in place on a terminal, one line per 10 % otherwise.
class ProgressBar {
 public:
  ProgressBar() : tty_(isatty(STDERR_FILENO) != 0), start_(std::chrono::steady_clock::now()) {}
  void Update(double done, double total) {
    std::lock_guard<std::mutex> lock(mutex_);
    const double fraction = total > 0.0 ? std::min(1.0, done / total) : 1.0;
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
    const int width = 30;
    const int filled = static_cast<int>(fraction * width);
    const std::string bar = std::string(static_cast<size_t>(filled), '#') + std::string(static_cast<size_t>(width - filled), '.');
    const std::string line = fmt::format("[{}] {:5.1f}%  {:.0f}/{:.0f} s simulated  {:.1f}x real time", bar,
                                         100.0 * fraction, done, total, wall > 0 ? done / wall : 0.0);
    if (tty_) {
      std::fprintf(stderr, "\r%s", line.c_str());
    } else if (static_cast<int>(fraction * 10) > last_decile_) {
      last_decile_ = static_cast<int>(fraction * 10);
      std::fprintf(stderr, "%s\n", line.c_str());
    }
    std::fflush(stderr);
  }
  void Finish() {
    if (tty_) std::fprintf(stderr, "\n");
  }

 private:
  bool tty_;
  std::chrono::steady_clock::time_point start_;
  std::mutex mutex_;
  int last_decile_ = -1;
};

}  // namespace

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
  cmd->add_option("--threads", opt->threads, "Worker threads (output does not depend on it)")->capture_default_str();
  cmd->callback([opt, world_dir] {
    if (!world_dir->empty()) opt->world_dir = *world_dir;
    ProgressBar bar;
    const auto summary =
        sim::GenerateDataset(*opt, [&bar](double done, double total) { bar.Update(done, total); });
    bar.Finish();
    std::printf("wrote %s (seed %llu): %s\n", opt->out_dir.c_str(), static_cast<unsigned long long>(opt->seed),
                summary.Report().c_str());
  });
}

}  // namespace beliefdrive::app
