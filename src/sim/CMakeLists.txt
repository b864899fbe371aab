# Simulator: procedural worlds, the MuJoCo plant, sensors, drivers and dataset generation.
# The only module that links MuJoCo (DESIGN.md 1).
beliefdrive_add_module(sim
  SOURCES world.cc world_io.cc world_png.cc plant.cc sensors.cc driver.cc dataset.cc
  DEPS beliefdrive_terrain beliefdrive_vehicle Eigen3::Eigen)
target_link_libraries(beliefdrive_sim PRIVATE mujoco::mujoco PNG::PNG fmt::fmt)

beliefdrive_add_test(sim_world_test SOURCES world_test.cc DEPS beliefdrive_sim)
beliefdrive_add_test(sim_plant_test SOURCES plant_test.cc DEPS beliefdrive_sim)
beliefdrive_add_test(sim_dataset_test SOURCES sensors_test.cc dataset_test.cc DEPS beliefdrive_sim)
