# Belief-space module: covariance propagation, structured process noise, Cholesky, sigma points, risk.
# The templates live in include/beliefdrive/belief/; the non-template parts (option validation, name
# parsing, the float/double risk entry points) here.
beliefdrive_add_module(belief
  SOURCES process_noise.cc risk.cc sigma_points.cc
  DEPS beliefdrive_math)

beliefdrive_add_test(belief_test
  SOURCES cholesky_test.cc process_noise_test.cc propagate_test.cc risk_test.cc sigma_points_test.cc
  DEPS beliefdrive_belief Eigen3::Eigen)
