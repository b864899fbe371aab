// placeholder: `beliefdrive world generate|info` is being written
#include "commands.h"
namespace beliefdrive::app {
void RegisterWorldCommands(CLI::App& /*app*/) {}
}  // namespace beliefdrive::app
