# The LibTorch-free half of learning (include/beliefdrive/learn_data/): column mappings, log
# loading, resampling, trajectory cutting, episode split and drop reports (docs/datasets.md), the
# model configs and the model file format. The runtime reads models through this library alone;
# the LibTorch model (src/learn/) builds on it.
beliefdrive_add_module(learn_data
  SOURCES column_mapping.cc dataset.cc model_config.cc model_file.cc belief_step.cc
  DEPS beliefdrive_io beliefdrive_vehicle beliefdrive_belief yaml-cpp fmt::fmt)

beliefdrive_add_test(learn_data_test SOURCES dataset_test.cc model_file_test.cc DEPS beliefdrive_learn_data)
if(TARGET learn_data_test)
  # The test checks configs/datasets/*.yaml against the built-in mapping and the documented format.
  target_compile_definitions(learn_data_test PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
