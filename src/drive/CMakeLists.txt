# The closed loop (include/beliefdrive/drive/, docs/drive.md): perception, the MuJoCo plant driven
# by the risk-aware controller, scenarios. Uses sim and control; nothing uses it but the CLI.
beliefdrive_add_module(drive
  SOURCES perception.cc closed_loop.cc scenario.cc report.cc
  DEPS beliefdrive_sim beliefdrive_control beliefdrive_runtime beliefdrive_io fmt::fmt)
# The figures' scripts (tools/plots) are found in the source tree unless BELIEFDRIVE_PLOTS_DIR says otherwise.
target_compile_definitions(beliefdrive_drive PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

beliefdrive_add_test(drive_test SOURCES drive_test.cc DEPS beliefdrive_drive)
if(TARGET drive_test)
  target_compile_definitions(drive_test PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
