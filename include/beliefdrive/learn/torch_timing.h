// Timing of the LibTorch model for the runtime benchmark, declared without LibTorch headers so the
// CLI's bench command compiles without them (defined in src/learn/hybrid_model.cc).
#pragma once

#include <cstdint>
#include <optional>
#include <span>


#include "beliefdrive/learn_data/model_file.h"
#include "beliefdrive/vehicle/jacobians.h"
#include "beliefdrive/vehicle/state.h"

namespace beliefdrive::learn {

/// A terrain map as runtime::TerrainView stores it, without the runtime's headers: (z, nx, ny, nz)
/// per cell, column-major (cell (i, j) at i + j * size_x).
struct TerrainCells {
  std::span<const float> cells;  ///< [size_x * size_y * 4]
  int64_t size_x = 0, size_y = 0;
  double top_x = 0.0, top_y = 0.0;  ///< the map's +x, +y corner [m]
  double resolution = 1.0;          ///< [m]
};

/// The work of one benchmark rollout, as `beliefdrive bench model` gives the runtime
/// (runtime::BenchmarkModel): N samples from one x0 and history, controls [N][T][3], optionally on a
/// map and with closed-loop gains. The spans must outlive the call.
struct TorchRolloutWork {
  int samples = 0, horizon = 0;
  std::span<const float> controls;   ///< [samples][horizon][3]
  vehicle::State<double> x0{};
  std::span<const double> history;   ///< [H][22] (learn's history channels), H = the model's history frames
  std::optional<TerrainCells> terrain;  ///< none: flat ground at the body height, normal up
  std::optional<vehicle::FeedbackGains> gains;  ///< none: open loop
};

/// Median wall time [s] of one rollout of `file`'s model doing `work` as batched LibTorch tensor ops
/// (HybridBeliefModel::forward with a RolloutEnvironment and fused_physics off, without autograd,
/// float32, `threads`
/// intra-op threads): the baseline `beliefdrive bench model` compares the runtime with.
/// @throws std::invalid_argument for inconsistent sizes.
double TimeTorchRollout(const ModelFile& file, const TorchRolloutWork& work, int threads, int repeats);

}  // namespace beliefdrive::learn
