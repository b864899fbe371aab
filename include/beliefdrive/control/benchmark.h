// The controller benchmark recipe behind `beliefdrive bench control` (docs/control.md,
// "Benchmark"): full controller iterations (sampling, rollout, costing, update) on a built-in scene,
// timed per iteration, with the split into phases, and the FMA peak measured in the same run.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "beliefdrive/control/config.h"
#include "beliefdrive/runtime/belief_model.h"
#include "beliefdrive/terrain/grid_map.h"

namespace beliefdrive::control {

/// The built-in scene: 120 m x 80 m at 0.25 m, gentle hills (elevation and normals), a grove of
/// trees (lethal discs), bushes (risk), a max-speed layer; the vehicle starts at (-50, 0) heading
/// +x and the goal is at (50, 0). Deterministic for a seed.
terrain::GridMap BenchmarkScene(uint64_t seed);
inline constexpr double kSceneStartX = -50.0, kSceneGoalX = 50.0;

struct ControlBenchOptions {
  ControllerConfig config;  ///< mppi.samples / horizon / threads are overridden below when > 0
  std::string model_path;   ///< belief dynamics
  int samples = 0, horizon = 0, threads = 0;
  int iterations = 20;      ///< timed controller calls (after 2 warm-up calls)
  runtime::Isa isa = runtime::Isa::kAuto;
  uint64_t seed = 1;        ///< scene and sampling
};

struct ControlBenchReport {
  std::string dynamics, isa, model;
  int samples = 0, horizon = 0, threads = 0, iterations = 0;
  uint64_t seed = 0;
  double median_iteration_ms = 0.0, p99_iteration_ms = 0.0, mean_iteration_ms = 0.0;
  double sampling_ms = 0.0, rollout_ms = 0.0, cost_ms = 0.0, update_ms = 0.0;  ///< medians per iteration
  double sample_steps_per_s = 0.0;  ///< samples x horizon / median iteration
  uint64_t dynamics_flops_per_sample_step = 0;  ///< counted (belief: runtime::CountStepFlops)
  double dynamics_gflops = 0.0;     ///< counted dynamics flops / rollout time
  double peak_gflops = 0.0;         ///< FMA peak, same ISA and threads, same run
  int safe_stops = 0;
  bool fused = false;               ///< belief: rollout and costing fused (MppiOptions::fused); then
                                    ///< rollout_ms holds both, cost_ms is 0
  double final_speed_mps = 0.0;     ///< the nominal's speed at the end of the last plan (sanity)
};

/// @throws io::InputError for an unreadable model, std::invalid_argument for bad sizes.
ControlBenchReport RunControlBenchmark(const ControlBenchOptions& options);

}  // namespace beliefdrive::control
