# Benchmarks (make bench builds them in the `native` preset; see README "Benchmarks").
function(beliefdrive_add_bench name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} benchmark::benchmark benchmark::benchmark_main Threads::Threads)
endfunction()

beliefdrive_add_bench(vehicle_bench SOURCES vehicle_bench.cc DEPS beliefdrive_vehicle)
# MuJoCo plant speed: physics steps per CPU second (docs/simulator.md 1.10).
beliefdrive_add_bench(plant_bench SOURCES plant_bench.cc DEPS beliefdrive_sim)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/terrain_bench.cc)
  beliefdrive_add_bench(terrain_bench SOURCES terrain_bench.cc DEPS beliefdrive_terrain)
endif()
if(TARGET beliefdrive_learn)
  # Training throughput of the hybrid belief model (LibTorch, CPU); docs/performance.md "Training throughput".
  beliefdrive_add_bench(train_bench SOURCES train_bench.cc DEPS beliefdrive_learn)
  # beliefdrive_learn's precompiled torch/torch.h (saves ~20 s of compile); GCC uses it only with the
  # same macro definitions.
  target_precompile_headers(train_bench REUSE_FROM beliefdrive_learn)
  beliefdrive_link_allocator(train_bench)
  target_compile_definitions(train_bench PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
# Control sampling (colored noise through the FFT): sequences per second (docs/performance.md).
beliefdrive_add_bench(sampling_bench SOURCES sampling_bench.cc DEPS beliefdrive_control)
# Exact dynamic instruction counts of one function call by single-stepping (ptrace), for machines
# whose perf has no hardware counters (docs/performance.md, "2026-12-24 (5): instruction counts"); Linux x86-64.
if(CMAKE_SYSTEM_NAME STREQUAL "Linux" AND CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64")
  add_executable(icount icount.cc)
endif()
