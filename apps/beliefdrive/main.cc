// beliefdrive: one CLI for the whole pipeline. Exit codes: 0 success, 1 runtime failure (bad input
// file, failed write), 2 usage error (unknown option or subcommand, missing argument).
#include <cstdio>
#include <exception>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "commands.h"

int main(int argc, char** argv) {
  CLI::App app{"beliefdrive: risk-aware off-road MPC with learned belief-space dynamics"};
  app.set_version_flag("--version", std::string("beliefdrive ") + BELIEFDRIVE_VERSION);
  // A missing subcommand is checked after parsing so that an unknown option or word is reported
  // as such ("not expected: --bogus") rather than as a missing subcommand.
  app.require_subcommand(0, 1);
  beliefdrive::app::RegisterVehicleCommands(app);
  beliefdrive::app::RegisterDemoCommand(app);
  beliefdrive::app::RegisterWorldCommands(app);
  beliefdrive::app::RegisterGenerateCommand(app);
  beliefdrive::app::RegisterBenchCommands(app);
  beliefdrive::app::RegisterDriveCommand(app);
  beliefdrive::app::RegisterCompareCommand(app);
#ifdef BELIEFDRIVE_HAVE_LEARN
  beliefdrive::app::RegisterTrainCommand(app);
  beliefdrive::app::RegisterEvalCommand(app);
  beliefdrive::app::RegisterAblateCommand(app);
#endif
  try {
    app.parse(argc, argv);
    if (app.get_subcommands().empty()) {
      std::fprintf(stderr, "beliefdrive: usage error: a subcommand is required\n%s", app.help().c_str());
      return 2;
    }
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    std::fprintf(stderr, "beliefdrive: usage error: %s\nRun 'beliefdrive --help' for usage.\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "beliefdrive: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
