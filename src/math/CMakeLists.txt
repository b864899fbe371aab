add_library(beliefdrive_math INTERFACE)
target_include_directories(beliefdrive_math INTERFACE ${PROJECT_SOURCE_DIR}/include)
target_link_libraries(beliefdrive_math INTERFACE beliefdrive_options xsimd Eigen3::Eigen)

beliefdrive_add_test(math_test SOURCES dual_test.cc rng_test.cc scalar_test.cc tape_test.cc DEPS beliefdrive_math Threads::Threads)
