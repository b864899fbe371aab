beliefdrive_add_module(vehicle SOURCES params.cc DEPS beliefdrive_math beliefdrive_io yaml-cpp fmt::fmt)
beliefdrive_add_test(vehicle_test SOURCES model_test.cc jacobians_test.cc params_test.cc DEPS beliefdrive_vehicle)
