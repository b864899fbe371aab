// Shared parts of the train / eval commands (the command files only declare options).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace beliefdrive::app {

struct TrainCommandOptions {
  std::vector<std::string> data;
  std::string model_config, out, mapping, vehicle, checkpoint;
  int epochs = 0, batch = 0;        ///< 0: the config's
  double lr = 0.0;                  ///< 0: the config's
  int64_t seed = -1;                ///< < 0: the config's
  double horizon_s = 5.0, stride_s = 0.5, val_fraction = 0.2;
  int64_t max_trajectories = 0;     ///< 0: all
  int delay_epochs = 20;            ///< FitDelayModels epochs before training (0: skip)
  int threads = 2;
  bool resume = false, float32 = false;
  bool no_calibrate = false;
  std::string command_line;         ///< recorded in the model file's provenance        ///< skip CalibrateNoiseScale
};

struct EvalCommandOptions {
  std::vector<std::string> models, data;
  std::string out, mapping;
  double horizon_s = 5.0, stride_s = 0.5;
  int64_t max_trajectories = 0;
  int threads = 2;
  bool no_plots = false;
};

void RunTrain(const TrainCommandOptions& options);
void RunEval(const EvalCommandOptions& options);

}  // namespace beliefdrive::app
