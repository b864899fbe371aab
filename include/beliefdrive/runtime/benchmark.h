// The runtime benchmark recipe behind `beliefdrive bench model` (docs/runtime.md, "Benchmark"):
// rollouts of a model on a built-in hilly map, timed, with the counted flops of one sample-step and
// the FMA peak of the same ISA and thread count measured in the same run.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "beliefdrive/runtime/belief_model.h"

namespace beliefdrive::runtime {

/// std::thread::hardware_concurrency(), at least 1.
int DefaultThreads();

struct ModelBenchOptions {
  int samples = 2048;
  int horizon = 250;
  int threads = DefaultThreads();  ///< worker threads (default: the machine's hardware threads)
  Isa isa = Isa::kAuto;
  int repeats = 5;          ///< timed rollouts (after one warm-up); the median is reported
  bool closed_loop = true;  ///< closed-loop gains (the controller's configuration)
  bool terrain = true;      ///< the built-in map (false: flat ground)
  uint64_t seed = 1;        ///< controls
  bool compiled_structures = true;  ///< RolloutOptions::compiled_structures (false: the generic kernel)
};

struct ModelBenchResult {
  int samples = 0, horizon = 0, threads = 0;
  std::string isa;
  std::string kernel;  ///< RolloutEngine::float_kernel(): "bline", "bline_plus" or "generic"
  uint64_t seed = 0;
  double ms_per_rollout = 0.0;        ///< median
  double sample_steps_per_s = 0.0;
  double ms_per_rollout_flat = 0.0;   ///< the same without terrain queries (flat ground)
  StepFlops flops;                    ///< per sample-step
  StepFlops network_flops, jacobian_flops;  ///< the networks' and A/G's share of `flops`
  double gflops = 0.0;                ///< arithmetic flops x sample-steps/s
  double peak_gflops = 0.0;           ///< FMA peak, same ISA and threads, same run
  /// The run's inputs, so another implementation can time the same work: controls
  /// [samples][horizon][3], x0, the init network's history (RolloutRequest::history), the map
  /// (null: flat ground) and the gains (none: open loop).
  std::vector<float> controls;
  vehicle::State<double> x0{};
  std::vector<double> history;
  std::shared_ptr<const TerrainView> terrain;
  std::optional<vehicle::FeedbackGains> gains;
};

/// @throws std::invalid_argument for sizes < 1 or an ISA the CPU lacks.
ModelBenchResult BenchmarkModel(const BeliefModel& model, const ModelBenchOptions& options);

/// Network and Jacobian flops of one sample-step (subsets of CountStepFlops).
void CountStepFlopShares(const BeliefModel& model, bool with_gains, StepFlops* networks, StepFlops* jacobians);

/// N smooth random control sequences [N][T][3]: a random walk per channel from (0.4, 0, 0),
/// clamped to the control limits, with a slight brake release; sample n draws from stream n of
/// `seed` (math/rng.h), so the sequences do not depend on N.
std::vector<double> RandomWalkControls(int N, int T, uint64_t seed);

/// The built-in benchmark map: 200 m x 200 m at 0.2 m of rolling hills, normals computed.
terrain::GridMap BenchmarkMap();

}  // namespace beliefdrive::runtime
