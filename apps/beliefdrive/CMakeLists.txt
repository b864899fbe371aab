add_executable(beliefdrive main.cc vehicle_command.cc world_command.cc generate_command.cc progress.cc
  bench_command.cc drive_command.cc)
target_link_libraries(beliefdrive PRIVATE beliefdrive_vehicle beliefdrive_sim beliefdrive_runtime beliefdrive_control beliefdrive_drive CLI11::CLI11 fmt::fmt)
target_compile_definitions(beliefdrive PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
if(TARGET beliefdrive_learn)
  # train / eval / ablate need LibTorch (BELIEFDRIVE_WITH_TORCH).
  # The LibTorch units of the CLI, compiled with beliefdrive_learn's precompiled torch/torch.h.
  # demo_command.cc runs the eval recipe, so it includes torch/torch.h too (30-40 s of compile without
  # the precompiled header).
  add_library(beliefdrive_app_learn OBJECT train_command.cc eval_command.cc ablate_command.cc learn_common.cc
              demo_command.cc)
  target_link_libraries(beliefdrive_app_learn PRIVATE beliefdrive_learn beliefdrive_sim beliefdrive_drive CLI11::CLI11
                        fmt::fmt)
  target_compile_definitions(beliefdrive_app_learn PRIVATE BELIEFDRIVE_HAVE_LEARN=1
                             BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  target_precompile_headers(beliefdrive_app_learn REUSE_FROM beliefdrive_learn)
  # One unity source (src/learn/torch.cmake says why).
  set_target_properties(beliefdrive_app_learn PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
  target_link_libraries(beliefdrive PRIVATE beliefdrive_app_learn beliefdrive_learn)
  target_compile_definitions(beliefdrive PRIVATE BELIEFDRIVE_HAVE_LEARN=1)
  beliefdrive_link_allocator(beliefdrive)
  if(BELIEFDRIVE_BUILD_TESTS)
    add_test(NAME learn_cli_test COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/learn_cli_test.sh $<TARGET_FILE:beliefdrive>
             ${CMAKE_CURRENT_BINARY_DIR}/learn_cli_test_work ${PROJECT_SOURCE_DIR})
  endif()
else()
  target_sources(beliefdrive PRIVATE demo_command.cc)
endif()

if(BELIEFDRIVE_BUILD_TESTS)
  # End-to-end checks of the CLI contract (exit codes, files, messages).
  add_test(NAME cli_test COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli_test.sh $<TARGET_FILE:beliefdrive>
           ${CMAKE_CURRENT_BINARY_DIR}/cli_test_work)
  # The allocator the CLI must report: the one beliefdrive_link_allocator recorded, else the default.
  add_test(NAME runtime_cli_test COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/runtime_cli_test.sh $<TARGET_FILE:beliefdrive>
           ${CMAKE_CURRENT_BINARY_DIR}/runtime_cli_test_work ${PROJECT_SOURCE_DIR}
           $<IF:$<BOOL:$<TARGET_PROPERTY:beliefdrive,BELIEFDRIVE_ALLOCATOR>>,$<TARGET_PROPERTY:beliefdrive,BELIEFDRIVE_ALLOCATOR>,default>)
  add_test(NAME control_cli_test COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/control_cli_test.sh $<TARGET_FILE:beliefdrive>
           ${CMAKE_CURRENT_BINARY_DIR}/control_cli_test_work ${PROJECT_SOURCE_DIR})
  add_test(NAME world_cli_test COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/world_cli_test.sh $<TARGET_FILE:beliefdrive>
           ${CMAKE_CURRENT_BINARY_DIR}/world_cli_test_work)
  # The longest tests first (ctest runs higher COST earlier; a fresh clone has no timing data), so
  # that `ctest -j 2` does not end on one of them alone. Relative run times of the sanitizer build.
  set_tests_properties(cli_test PROPERTIES COST 200)
  set_tests_properties(control_cli_test PROPERTIES COST 90)
  set_tests_properties(world_cli_test PROPERTIES COST 60)
  set_tests_properties(runtime_cli_test PROPERTIES COST 40)
  if(TEST learn_cli_test)
    set_tests_properties(learn_cli_test PROPERTIES COST 70)
  endif()
endif()
