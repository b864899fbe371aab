// Timing of the LibTorch model for the runtime benchmark, declared without LibTorch headers so the
// CLI's bench command compiles without them (defined in src/learn/hybrid_model.cc).
#pragma once

#include <vector>

#include "beliefdrive/learn_data/model_file.h"

namespace beliefdrive::learn {

/// Median wall time [s] of one rollout of `file`'s model as batched LibTorch tensor ops (forward()
/// without autograd, float32, `threads` intra-op threads): N samples from x0 = (v_x = 5 m/s, 3000
/// RPM) on flat ground, controls [N][T][3]. The baseline `beliefdrive bench model` compares the
/// runtime with, on the same work.
double TimeTorchRollout(const ModelFile& file, const std::vector<float>& controls, int samples, int horizon, int threads,
                        int repeats);

}  // namespace beliefdrive::learn
