# The LibTorch part of the learn module (included from src/learn/CMakeLists.txt after
# find_package(Torch) at the top level): model configs, the hybrid belief model and its tests.
beliefdrive_add_module(learn
  SOURCES ${CMAKE_CURRENT_LIST_DIR}/model_config.cc ${CMAKE_CURRENT_LIST_DIR}/hybrid_model.cc
          ${CMAKE_CURRENT_LIST_DIR}/trainer.cc ${CMAKE_CURRENT_LIST_DIR}/model_file.cc
  DEPS beliefdrive_vehicle beliefdrive_belief ${TORCH_LIBRARIES} yaml-cpp fmt::fmt)
beliefdrive_add_test(learn_test
  SOURCES ${CMAKE_CURRENT_LIST_DIR}/torch_model_test.cc ${CMAKE_CURRENT_LIST_DIR}/hybrid_model_test.cc
  DEPS beliefdrive_learn)
if(TARGET learn_test)
  target_compile_definitions(learn_test PRIVATE BELIEFDRIVE_MODEL_CONFIG_DIR="${PROJECT_SOURCE_DIR}/configs/models")
endif()
