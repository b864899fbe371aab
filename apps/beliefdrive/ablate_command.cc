// `beliefdrive ablate` (being written).
#include "commands.h"

namespace beliefdrive::app {
void RegisterAblateCommand(CLI::App&) {}
}  // namespace beliefdrive::app
