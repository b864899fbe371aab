beliefdrive_add_module(terrain
  SOURCES layers.cc grid_map.cc normals.cc grid_map_io.cc
  DEPS beliefdrive_io Eigen3::Eigen)
target_link_libraries(beliefdrive_terrain PRIVATE fmt::fmt ZLIB::ZLIB xsimd)
# The scalar and SIMD query kernels must round identically (no FMA contraction with -march=native).
set_source_files_properties(grid_map.cc PROPERTIES COMPILE_OPTIONS -ffp-contract=off)

beliefdrive_add_test(terrain_test
  SOURCES grid_map_test.cc normals_test.cc grid_map_io_test.cc
  DEPS beliefdrive_terrain)
