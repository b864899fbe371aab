beliefdrive_add_module(vehicle SOURCES params.cc rollout.cc
  DEPS beliefdrive_math beliefdrive_io beliefdrive_belief fmt::fmt Eigen3::Eigen)
beliefdrive_add_test(vehicle_test SOURCES model_test.cc jacobians_test.cc params_test.cc rollout_test.cc
  DEPS beliefdrive_vehicle)
