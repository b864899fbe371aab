# The LibTorch part of the learn module (included from src/learn/CMakeLists.txt after
# find_package(Torch) at the top level). Only this part links LibTorch.
beliefdrive_add_test(learn_test
  SOURCES ${CMAKE_CURRENT_LIST_DIR}/torch_model_test.cc
  DEPS beliefdrive_vehicle beliefdrive_belief ${TORCH_LIBRARIES})
