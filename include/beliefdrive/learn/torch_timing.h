// Timing of the LibTorch model for the runtime benchmark, declared without LibTorch headers so the
// CLI's bench command compiles without them (defined in src/learn/hybrid_model.cc).
#pragma once

#include <array>
#include <vector>

#include "beliefdrive/learn_data/model_file.h"

namespace beliefdrive::learn {

/// The work of one benchmark rollout, as `beliefdrive bench model` gives the runtime
/// (runtime::BenchmarkModel): N samples from one x0 and history, controls [N][T][3], optionally on a
/// map and with closed-loop gains.
struct TorchRolloutWork {
  int samples = 0, horizon = 0;
  std::vector<float> controls;        ///< [samples][horizon][3]
  std::array<double, 16> x0{};        ///< vehicle::StateIndex layout
  std::vector<double> history;        ///< [H][22] (learn's history channels), H = the model's history frames
  /// (z, nx, ny, nz) per cell, column-major (i + j * size_x) as runtime::TerrainView; empty: flat
  /// ground at the body height, normal up.
  std::vector<float> terrain_cells;
  int terrain_size_x = 0, terrain_size_y = 0;
  double terrain_top_x = 0.0, terrain_top_y = 0.0, terrain_resolution = 1.0;  ///< the +x,+y corner [m], cell [m]
  bool closed_loop = false;
  std::array<std::array<double, 4>, 2> gains{};  ///< vehicle::FeedbackGains::K when closed_loop
};

/// Median wall time [s] of one rollout of `file`'s model doing `work` as batched LibTorch tensor ops
/// (HybridBeliefModel::forward with a RolloutEnvironment, without autograd, float32, `threads`
/// intra-op threads): the baseline `beliefdrive bench model` compares the runtime with.
/// @throws std::invalid_argument for inconsistent sizes.
double TimeTorchRollout(const ModelFile& file, const TorchRolloutWork& work, int threads, int repeats);

}  // namespace beliefdrive::learn
