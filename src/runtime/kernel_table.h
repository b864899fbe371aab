// The entry points of one instruction set's rollout kernel (rollout_kernel.h), as plain function
// pointers, so the dispatcher (belief_model.cc, compiled for the baseline ISA) never inlines code
// compiled for a wider one.
#pragma once

#include <cstdint>

#include "beliefdrive/learn_data/belief_step.h"
#include "beliefdrive/runtime/belief_model.h"

namespace beliefdrive::runtime::detail {

// The structures the float AVX-512 kernels are also compiled for, with the spec known at compile
// time: the step's branches on it fold, its loops over pi get fixed trip counts, G and q stay in
// registers (+10-11 % on bline: docs/runtime.md "Compiled structures", docs/performance.md
// "2026-12-24 (8)"). Any other structure runs the generic kernel, which reads the spec at run
// time; both run the same learn::BeliefStep (CompiledStructures tests).

/// bline: the paper's baseline (models/bline.bdm, the default model everywhere): vehicle dynamics
/// in force space, parametric, A and G, pi = [b, delta, v_y, F_x], I-LSTM mean and uncertainty
/// networks, learned delays.
inline constexpr learn::StepSpec kBlineSpec = [] {
  learn::StepSpec s;
  s.has_mean_net = s.has_unc_net = true;
  s.mean_out = vehicle::kForceSize;
  s.pi_count = 4;
  for (int m = 0; m < 4; ++m) s.pi[m] = vehicle::kBaselinePi[m];
  s.unc_out = s.pi_count;
  s.options.learned_engine = s.options.learned_steer = true;
  return s;
}();
/// bline+: the baseline with Q' (models/bline_plus.bdm).
inline constexpr learn::StepSpec kBlinePlusSpec = [] {
  learn::StepSpec s = kBlineSpec;
  s.use_Qprime = true;
  s.unc_out = s.pi_count + learn::kPacked4;
  return s;
}();

/// The kernel a float rollout runs: the generic one or a compiled structure.
enum class CompiledStructure { kGeneric, kBline, kBlinePlus };

/// Which compiled structure a spec is (kGeneric for any other).
inline CompiledStructure CompiledStructureOf(const learn::StepSpec& spec) {
  if (spec == kBlineSpec) return CompiledStructure::kBline;
  if (spec == kBlinePlusSpec) return CompiledStructure::kBlinePlus;
  return CompiledStructure::kGeneric;
}
inline const char* CompiledStructureName(CompiledStructure s) {
  switch (s) {
    case CompiledStructure::kBline:
      return "bline";
    case CompiledStructure::kBlinePlus:
      return "bline_plus";
    case CompiledStructure::kGeneric:
      break;
  }
  return "generic";
}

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
  CompiledStructure structure = CompiledStructure::kGeneric;  ///< RolloutEngine's choice (float, AVX-512)
};

struct KernelTable {
  void (*run_float)(const KernelJob<float>&, int, int) = nullptr;
  void (*run_double)(const KernelJob<double>&, int, int) = nullptr;
  int float_lanes = 0;
  int double_lanes = 0;
  double (*peak_gflops_one_thread)() = nullptr;
  /// The networks' float tanh and sigmoid as this ISA's kernels evaluate them, for n values (a
  /// multiple of float_lanes): what the tests hold to the double reference on every ISA.
  void (*activations)(const float* x, int n, float* tanh_out, float* sigmoid_out) = nullptr;
};

KernelTable Sse2Kernels();
KernelTable Avx2Kernels();
KernelTable Avx512Kernels();
/// The table of an ISA (kAuto: BestIsa()); the CPU must support it.
KernelTable KernelsFor(Isa isa);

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
