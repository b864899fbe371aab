// The entry points of one instruction set's rollout kernel (rollout_kernel.h), as plain function
// pointers, so the dispatcher (belief_model.cc, compiled for the baseline ISA) never inlines code
// compiled for a wider one.
#pragma once

#include <cstdint>

#include "beliefdrive/runtime/belief_model.h"

namespace beliefdrive::runtime::detail {

/// One thread's share of a rollout: blocks [begin, end) of one register of samples each.
template <class S>
struct KernelJob {
  const BeliefModel* model = nullptr;
  const RolloutRequest<S>* request = nullptr;
  RolloutResult<S>* result = nullptr;
  const BeliefModel::InitialBelief* init = nullptr;
  const vehicle::State<double>* x0 = nullptr;   ///< request x0 after model adjustments (frozen rpm)
  const double* param_values = nullptr;  ///< vehicle::Params fields in ForEachParam order
  void* scratch = nullptr;               ///< KernelScratchBytes(model, horizon), 64-byte aligned
  int64_t* unknown_terrain_queries = nullptr;  ///< this thread's counter
};

struct KernelTable {
  void (*run_float)(const KernelJob<float>&, int, int) = nullptr;
  void (*run_double)(const KernelJob<double>&, int, int) = nullptr;
  int float_lanes = 0;
  int double_lanes = 0;
  double (*peak_gflops_one_thread)() = nullptr;
};

KernelTable Sse2Kernels();
KernelTable Avx2Kernels();
KernelTable Avx512Kernels();

/// Registers of a sink's staging buffers (BlockSteps): kSinkChunkSteps + 1 slots of the 16 states
/// and 10 covariance entries, kSinkChunkSteps of the 4 forces and 12 wheel forces.
inline constexpr std::size_t kSinkStageLanes = (kSinkChunkSteps + 1) * (16 + 10) + kSinkChunkSteps * (4 + 12);

/// Scratch bytes one thread needs: registers (64 bytes, the widest) for the block's controls and
/// normals, the recurrent states, the network scratch and the sink's staging.
inline std::size_t KernelScratchBytes(int network_scratch_lanes, int horizon) {
  return 64u * (6u * static_cast<std::size_t>(horizon) + 4u * 16u + static_cast<std::size_t>(network_scratch_lanes) + 8u +
                kSinkStageLanes);
}

}  // namespace beliefdrive::runtime::detail
