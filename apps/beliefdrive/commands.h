// Subcommand registration for the beliefdrive CLI. Each Register* adds a CLI11 subcommand whose
// callback runs library code; the app holds no model logic (DESIGN.md 1, "app").
#pragma once

#include <cstdint>
#include <string>

#include <CLI/CLI.hpp>

namespace beliefdrive::app {

void RegisterVehicleCommands(CLI::App& app);
void RegisterDemoCommand(CLI::App& app);
void RegisterWorldCommands(CLI::App& app);
void RegisterGenerateCommand(CLI::App& app);
void RegisterBenchCommands(CLI::App& app);
void RegisterDriveCommand(CLI::App& app);
void RegisterCompareCommand(CLI::App& app);
/// One closed-loop run with a report (the drive command and the demo); samples / horizon > 0
/// override the controller file's.
void RunDriveCommand(const std::string& scenario_path, const std::string& model_path, const std::string& controller_path,
                     const std::string& out, int64_t seed, int samples = 0, int horizon = 0, bool figures = true);
#ifdef BELIEFDRIVE_HAVE_LEARN
void RegisterTrainCommand(CLI::App& app);
void RegisterEvalCommand(CLI::App& app);
void RegisterAblateCommand(CLI::App& app);
#endif

}  // namespace beliefdrive::app
