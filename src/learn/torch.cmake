# The LibTorch part of the learn module (included from src/learn/CMakeLists.txt after
# find_package(Torch) at the top level): model configs, the hybrid belief model and its tests.
beliefdrive_add_module(learn
  SOURCES ${CMAKE_CURRENT_LIST_DIR}/hybrid_model.cc ${CMAKE_CURRENT_LIST_DIR}/fused_physics.cc
          ${CMAKE_CURRENT_LIST_DIR}/trainer.cc
          ${CMAKE_CURRENT_LIST_DIR}/pipeline.cc ${CMAKE_CURRENT_LIST_DIR}/ablation.cc
          ${CMAKE_CURRENT_LIST_DIR}/delay_training.cc ${CMAKE_CURRENT_LIST_DIR}/recipes.cc
          ${CMAKE_CURRENT_LIST_DIR}/distributed.cc
  DEPS beliefdrive_vehicle beliefdrive_belief beliefdrive_learn_data ${TORCH_LIBRARIES} yaml-cpp fmt::fmt)
# torch/torch.h dominates every LibTorch unit's compile time (30-80 s each); one precompiled header,
# reused by the LibTorch tests and CLI units (apps/beliefdrive), parses it once per build.
target_precompile_headers(beliefdrive_learn PRIVATE <torch/torch.h>)
# The training orchestration (trainer, recipes, process group, ablation suites) compiles as one
# unit: three LibTorch units fewer to build per configuration (CI builds two). The model and the
# pipeline stay separate units (their anonymous-namespace types cannot share one).
set_source_files_properties(${CMAKE_CURRENT_LIST_DIR}/trainer.cc ${CMAKE_CURRENT_LIST_DIR}/recipes.cc
                            ${CMAKE_CURRENT_LIST_DIR}/distributed.cc ${CMAKE_CURRENT_LIST_DIR}/ablation.cc
                            PROPERTIES UNITY_GROUP learn_orchestration)
set_target_properties(beliefdrive_learn PROPERTIES UNITY_BUILD ON UNITY_BUILD_MODE GROUP)
beliefdrive_add_test(learn_test ONE_PROCESS COST 300
  SOURCES ${CMAKE_CURRENT_LIST_DIR}/torch_model_test.cc ${CMAKE_CURRENT_LIST_DIR}/hybrid_model_test.cc
          ${CMAKE_CURRENT_LIST_DIR}/delay_training_test.cc ${CMAKE_CURRENT_LIST_DIR}/runtime_parity_test.cc
  DEPS beliefdrive_learn beliefdrive_runtime)
# The LibTorch test and CLI units are compiled as one unity source per target: their template
# instantiations of LibTorch are shared, which halves their compile time (measured: learn_test's
# four units 130 s of CPU apart, 58 s as one, ASan + UBSan build). The library itself stays one
# unit per file (its anonymous-namespace types cannot share a unit).
if(TARGET learn_test)
  set_target_properties(learn_test PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
  target_precompile_headers(learn_test REUSE_FROM beliefdrive_learn)
  target_compile_definitions(learn_test PRIVATE BELIEFDRIVE_MODEL_CONFIG_DIR="${PROJECT_SOURCE_DIR}/configs/models"
                             BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
# The report writer finds tools/plots/eval_boxplots.py here (BELIEFDRIVE_PLOT_SCRIPT overrides).
target_compile_definitions(beliefdrive_learn PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# Pipeline (batches, evaluation, reports) and ablation suites.
beliefdrive_add_test(learn_pipeline_test ONE_PROCESS COST 150
  SOURCES ${CMAKE_CURRENT_LIST_DIR}/pipeline_test.cc ${CMAKE_CURRENT_LIST_DIR}/ablation_test.cc
  DEPS beliefdrive_learn)
if(TARGET learn_pipeline_test)
  set_target_properties(learn_pipeline_test PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 0)
  target_precompile_headers(learn_pipeline_test REUSE_FROM beliefdrive_learn)
  target_compile_definitions(learn_pipeline_test PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
