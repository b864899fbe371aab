// `beliefdrive world generate|info`: procedural worlds from the command line (docs/worlds.md).
#include <chrono>
#include <cstdio>
#include <memory>
#include <string>

#include <fmt/format.h>

#include "beliefdrive/sim/world.h"
#include "commands.h"

namespace beliefdrive::app {
namespace {

struct GenerateArgs {
  uint64_t seed = 0;
  std::string type;
  double size_m = sim::WorldOptions{}.size_m;
  double resolution_m = sim::WorldOptions{}.resolution_m;
  std::string out;
};

void RunGenerate(const GenerateArgs& a) {
  sim::WorldOptions o;
  o.seed = a.seed;
  o.type = sim::ParseWorldType(a.type);  // already checked by CLI11
  o.size_m = a.size_m;
  o.resolution_m = a.resolution_m;
  std::string why;
  if (!o.IsValid(&why)) throw CLI::ValidationError("world generate", why);  // usage error: exit 2
  const auto t0 = std::chrono::steady_clock::now();
  const sim::World world = sim::GenerateWorld(o);
  const auto t1 = std::chrono::steady_clock::now();
  sim::SaveWorld(world, a.out);
  const auto t2 = std::chrono::steady_clock::now();
  std::fputs(sim::Summarize(world).Report().c_str(), stdout);
  std::printf("wrote %s/{%s, %s, %s} (generated in %.2f s, saved in %.2f s)\n", a.out.c_str(),
              std::string(sim::kWorldMapFile).c_str(), std::string(sim::kWorldYamlFile).c_str(),
              std::string(sim::kWorldPreviewFile).c_str(), std::chrono::duration<double>(t1 - t0).count(),
              std::chrono::duration<double>(t2 - t1).count());
}

}  // namespace

void RegisterWorldCommands(CLI::App& app) {
  auto* cmd = app.add_subcommand("world", "Procedural off-road worlds (terrain layers, trees, bushes, ditches, trail)");
  cmd->require_subcommand(1);

  auto args = std::make_shared<GenerateArgs>();
  auto* gen = cmd->add_subcommand("generate", "Generate a world and write DIR/map.bdmap, world.yaml, preview.png");
  gen->add_option("--seed", args->seed, "Random seed (the same seed gives byte-identical files)")->required();
  gen->add_option("--type", args->type, "World type")->required()->check(CLI::IsMember({"desert", "ranch", "sage", "dunes"}));
  gen->add_option("--size", args->size_m, "Side of the square map [m]")->capture_default_str()->check(CLI::PositiveNumber);
  gen->add_option("--resolution", args->resolution_m, "Cell size [m]; must divide --size")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  gen->add_option("--out", args->out, "Output directory (created)")->required();
  gen->callback([args] { RunGenerate(*args); });

  auto dir = std::make_shared<std::string>();
  auto* info = cmd->add_subcommand("info", "Validate a world directory and print its summary");
  info->add_option("dir", *dir, "World directory (as written by world generate)")->required();
  info->callback([dir] {
    const sim::World world = sim::LoadWorld(*dir);
    std::fputs(sim::Summarize(world).Report().c_str(), stdout);
    std::printf("%s: valid world\n", dir->c_str());
  });
}

}  // namespace beliefdrive::app
