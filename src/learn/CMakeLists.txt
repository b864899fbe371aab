# The LibTorch half of learning (include/beliefdrive/learn/): the hybrid belief model, training,
# evaluation and ablation. Only this module links LibTorch; it builds on beliefdrive_learn_data.
if(BELIEFDRIVE_WITH_TORCH)
  include(${CMAKE_CURRENT_SOURCE_DIR}/torch.cmake)
endif()
