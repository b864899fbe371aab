#include "beliefdrive/control/bicycle.h"

#include <algorithm>
#include <stdexcept>

#include <tbb/blocked_range.h>
#include <tbb/info.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "beliefdrive/runtime/belief_model.h"
#include "beliefdrive/terrain/layers.h"
#include "bicycle_kernel.h"
#include "kernel_choice.h"

namespace beliefdrive::control {
namespace {

// Samples per parallel task: whole registers of every ISA, large enough to amortise the task.
constexpr int kChunk = 256;

/// fn(n_begin, n_end) for the chunks of kChunk samples of [0, N), in the arena's threads.
template <class Fn>
void ForEachChunk(tbb::task_arena& arena, int N, const Fn& fn) {
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, (N + kChunk - 1) / kChunk), [&](const tbb::blocked_range<int>& r) {
      for (int c = r.begin(); c != r.end(); ++c) fn(c * kChunk, std::min(N, (c + 1) * kChunk));
    });
  });
}

bool Fail(std::string* error, const std::string& m) {
  if (error != nullptr) *error = m;
  return false;
}

}  // namespace

bool BicycleParams::IsValid(std::string* error) const {
  const std::pair<const char*, double> positive[] = {
      {"wheel_base", wheel_base}, {"max_steer", max_steer}, {"max_speed", max_speed}, {"dt", dt}};
  for (const auto& [name, v] : positive)
    if (!std::isfinite(v) || v <= 0.0) return Fail(error, std::string("bicycle.") + name + ": must be finite and > 0");
  const std::pair<const char*, double> nonneg[] = {{"max_accel", max_accel}, {"max_decel", max_decel}, {"drag", drag}};
  for (const auto& [name, v] : nonneg)
    if (!std::isfinite(v) || v < 0.0) return Fail(error, std::string("bicycle.") + name + ": must be finite and >= 0");
  return true;
}

struct BicycleDynamics::Impl {
  tbb::task_arena arena;
  detail::BicycleRolloutFn rollout;
  detail::BicycleFusedFn fused;
  Impl(int threads, runtime::Isa isa)
      : arena(std::min(threads, tbb::info::default_concurrency())),
        rollout(detail::ChooseKernel(isa, detail::BicycleRolloutSse2, detail::BicycleRolloutAvx2,
                                     detail::BicycleRolloutAvx512)),
        fused(detail::ChooseKernel(isa, detail::BicycleFusedSse2, detail::BicycleFusedAvx2,
                                   detail::BicycleFusedAvx512)) {}
};

BicycleDynamics::BicycleDynamics(BicycleParams params, int threads, runtime::Isa isa) : params_(params) {
  std::string error;
  if (!params_.IsValid(&error)) throw std::invalid_argument(error);
  if (threads < 1) throw std::invalid_argument("threads: must be >= 1");
  if (!runtime::IsaSupported(isa)) throw std::invalid_argument("isa: this CPU cannot run the chosen kernels");
  impl_ = std::make_unique<Impl>(threads, isa);
}
BicycleDynamics::~BicycleDynamics() = default;

bool BicycleDynamics::Valid(const State& x) const {
  return std::all_of(x.x.begin(), x.x.end(), [](double v) { return std::isfinite(v); });
}

void BicycleDynamics::Rollout(const State& x0, std::span<const float> controls, int N, int T, Trajectory* out) {
  if (N < 1 || T < 1 || controls.size() != static_cast<std::size_t>(N) * T * kControls)
    throw std::invalid_argument("BicycleDynamics::Rollout: controls must be [N][T][3]");
  out->samples = N;
  out->horizon = T;
  out->states.resize(static_cast<std::size_t>(T + 1) * kBicycleStateSize * N);
  ForEachChunk(impl_->arena, N,
               [&](int n0, int n1) { impl_->rollout(params_, x0, controls.data(), N, T, n0, n1, out->states.data()); });
}

bool MapGoalCostOptions::IsValid(std::string* error) const {
  if (!goal.allFinite()) return Fail(error, "cost.goal: must be finite");
  const std::pair<const char*, double> nonneg[] = {{"target_speed", target_speed},
                                                   {"speed_weight", speed_weight},
                                                   {"steer_weight", steer_weight},
                                                   {"lethal_cost", lethal_cost},
                                                   {"goal_weight", goal_weight}};
  for (const auto& [name, v] : nonneg)
    if (!std::isfinite(v) || v < 0.0) return Fail(error, std::string("cost.") + name + ": must be finite and >= 0");
  return true;
}

struct MapGoalCost::Impl {
  tbb::task_arena arena;
  detail::BicycleCostMap map;
  detail::BicycleCostFn cost;
  Impl(int threads, runtime::Isa isa)
      : arena(std::min(threads, tbb::info::default_concurrency())),
        cost(detail::ChooseKernel(isa, detail::BicycleCostSse2, detail::BicycleCostAvx2, detail::BicycleCostAvx512)) {}
};

MapGoalCost::MapGoalCost(const terrain::GridMap& map, MapGoalCostOptions options, int threads, runtime::Isa isa)
    : options_(std::move(options)) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
  if (!map.Has(terrain::layers::kLethal)) throw std::invalid_argument("map: needs a 'lethal' layer");
  if (threads < 1) throw std::invalid_argument("threads: must be >= 1");
  if (!runtime::IsaSupported(isa)) throw std::invalid_argument("isa: this CPU cannot run the chosen kernels");
  impl_ = std::make_unique<Impl>(threads, isa);
  (void)map.Sampler(terrain::layers::kLethal);  // throws if the layer was resized
  impl_->map.lethal = map.Get(terrain::layers::kLethal).data();
  impl_->map.size_x = map.size()(0);
  impl_->map.size_y = map.size()(1);
  impl_->map.top_x = map.position().x() + 0.5 * map.length().x();
  impl_->map.top_y = map.position().y() + 0.5 * map.length().y();
  impl_->map.inv_res = 1.0 / map.resolution();
}
MapGoalCost::~MapGoalCost() = default;

void MapGoalCost::Evaluate(const BicycleState&, const BicycleTrajectory& traj, std::span<const float> controls,
                           std::span<float> costs) {
  const int N = traj.samples, T = traj.horizon;
  if (costs.size() != static_cast<std::size_t>(N) || controls.size() != static_cast<std::size_t>(N) * T * 3)
    throw std::invalid_argument("MapGoalCost::Evaluate: sizes disagree with the trajectory");
  ForEachChunk(impl_->arena, N, [&](int n0, int n1) {
    impl_->cost(options_, impl_->map, traj.states.data(), controls.data(), N, T, n0, n1, costs.data());
  });
}

void BicycleDynamics::RolloutAndCost(const State& x0, std::span<const float> controls, int N, int T, MapGoalCost& cost,
                                     std::span<float> costs, Trajectory* out) {
  if (N < 1 || T < 1 || controls.size() != static_cast<std::size_t>(N) * T * kControls)
    throw std::invalid_argument("BicycleDynamics::RolloutAndCost: controls must be [N][T][3]");
  if (costs.size() != static_cast<std::size_t>(N))
    throw std::invalid_argument("BicycleDynamics::RolloutAndCost: costs must hold N values");
  out->samples = N;
  out->horizon = T;
  out->states.clear();
  ForEachChunk(impl_->arena, N, [&](int n0, int n1) {
    impl_->fused(params_, cost.options_, cost.impl_->map, x0, controls.data(), T, n0, n1, costs.data());
  });
}

}  // namespace beliefdrive::control
