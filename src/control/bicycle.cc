#include "beliefdrive/control/bicycle.h"

#include <algorithm>
#include <stdexcept>

#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <xsimd/xsimd.hpp>

#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::control {
namespace {

using Batch = xsimd::batch<float>;
constexpr int kLanes = static_cast<int>(Batch::size);
// Samples per parallel task: whole registers, large enough to amortise the task.
constexpr int kChunk = 256;

bool Fail(std::string* error, const std::string& m) {
  if (error != nullptr) *error = m;
  return false;
}

}  // namespace

bool BicycleParams::IsValid(std::string* error) const {
  const std::pair<const char*, double> positive[] = {{"wheel_base", wheel_base}, {"max_steer", max_steer},
                                                     {"max_speed", max_speed}, {"dt", dt}};
  for (const auto& [name, v] : positive)
    if (!std::isfinite(v) || v <= 0.0) return Fail(error, std::string("bicycle.") + name + ": must be finite and > 0");
  const std::pair<const char*, double> nonneg[] = {{"max_accel", max_accel}, {"max_decel", max_decel}, {"drag", drag}};
  for (const auto& [name, v] : nonneg)
    if (!std::isfinite(v) || v < 0.0) return Fail(error, std::string("bicycle.") + name + ": must be finite and >= 0");
  return true;
}

struct BicycleDynamics::Impl {
  tbb::task_arena arena;
  explicit Impl(int threads) : arena(threads) {}
};

BicycleDynamics::BicycleDynamics(BicycleParams params, int threads) : params_(params) {
  std::string error;
  if (!params_.IsValid(&error)) throw std::invalid_argument(error);
  if (threads < 1) throw std::invalid_argument("threads: must be >= 1");
  impl_ = std::make_unique<Impl>(threads);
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
  const float dt = static_cast<float>(params_.dt);
  const Batch vdt(dt), accel(static_cast<float>(params_.max_accel)), decel(static_cast<float>(params_.max_decel * params_.dt)),
      drag(static_cast<float>(params_.drag)), steer_gain(static_cast<float>(params_.max_steer)),
      inv_l(static_cast<float>(1.0 / params_.wheel_base)), vmax(static_cast<float>(params_.max_speed)), zero(0.0f);
  float* states = out->states.data();
  const std::size_t row = static_cast<std::size_t>(N);
  auto block = [&](int n0) {
    const int valid = std::min(kLanes, N - n0);
    alignas(64) float lane[kLanes];
    Batch x(static_cast<float>(x0.x[kBx])), y(static_cast<float>(x0.x[kBy])), yaw(static_cast<float>(x0.x[kByaw])),
        v(static_cast<float>(x0.x[kBv]));
    auto store = [&](float* dst, const Batch& b) {
      if (valid == kLanes) {
        b.store_unaligned(dst);
      } else {
        b.store_aligned(lane);
        std::copy(lane, lane + valid, dst);
      }
    };
    auto load_control = [&](int t, int k) {
      for (int l = 0; l < kLanes; ++l) {
        const int n = n0 + std::min(l, valid - 1);
        lane[l] = controls[(static_cast<std::size_t>(n) * T + t) * kControls + k];
      }
      return Batch::load_aligned(lane);
    };
    for (int t = 0; t <= T; ++t) {
      float* s = states + static_cast<std::size_t>(t) * kBicycleStateSize * row + n0;
      store(s, x);
      store(s + row, y);
      store(s + 2 * row, yaw);
      store(s + 3 * row, v);
      if (t == T) break;
      const Batch throttle = load_control(t, 0), brake = load_control(t, 1), steer = load_control(t, 2);
      const Batch c = xsimd::cos(yaw), sn = xsimd::sin(yaw);
      const Batch yaw_rate = v * xsimd::tan(steer_gain * steer) * inv_l;
      x = xsimd::fma(v * c, vdt, x);
      y = xsimd::fma(v * sn, vdt, y);
      yaw = xsimd::fma(yaw_rate, vdt, yaw);
      Batch vn = xsimd::fma(accel * throttle - drag * v, vdt, v);
      // Braking towards zero, never through it.
      const Batch stop = decel * brake;
      vn = xsimd::select(vn > zero, xsimd::max(vn - stop, zero), xsimd::min(vn + stop, zero));
      v = xsimd::clip(vn, -vmax, vmax);
    }
  };
  impl_->arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, (N + kChunk - 1) / kChunk), [&](const tbb::blocked_range<int>& r) {
      for (int c = r.begin(); c != r.end(); ++c)
        for (int n0 = c * kChunk; n0 < std::min(N, (c + 1) * kChunk); n0 += kLanes) block(n0);
    });
  });
}

bool MapGoalCostOptions::IsValid(std::string* error) const {
  if (!goal.allFinite()) return Fail(error, "cost.goal: must be finite");
  const std::pair<const char*, double> nonneg[] = {{"target_speed", target_speed}, {"speed_weight", speed_weight},
                                                   {"steer_weight", steer_weight}, {"lethal_cost", lethal_cost},
                                                   {"goal_weight", goal_weight}};
  for (const auto& [name, v] : nonneg)
    if (!std::isfinite(v) || v < 0.0) return Fail(error, std::string("cost.") + name + ": must be finite and >= 0");
  return true;
}

struct MapGoalCost::Impl {
  tbb::task_arena arena;
  terrain::LayerSampler lethal;
  tbb::enumerable_thread_specific<std::vector<float>> scratch;
  Impl(int threads, terrain::LayerSampler s) : arena(threads), lethal(s) {}
};

MapGoalCost::MapGoalCost(const terrain::GridMap& map, MapGoalCostOptions options, int threads)
    : map_(&map), options_(std::move(options)) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
  if (!map.Has(terrain::layers::kLethal)) throw std::invalid_argument("map: needs a 'lethal' layer");
  if (threads < 1) throw std::invalid_argument("threads: must be >= 1");
  impl_ = std::make_unique<Impl>(threads, map.Sampler(terrain::layers::kLethal));
}
MapGoalCost::~MapGoalCost() = default;

void MapGoalCost::Evaluate(const BicycleState&, const BicycleTrajectory& traj, std::span<const float> controls,
                           std::span<float> costs) {
  const int N = traj.samples, T = traj.horizon;
  if (costs.size() != static_cast<std::size_t>(N) || controls.size() != static_cast<std::size_t>(N) * T * 3)
    throw std::invalid_argument("MapGoalCost::Evaluate: sizes disagree with the trajectory");
  const std::size_t row = static_cast<std::size_t>(N);
  const float* states = traj.states.data();
  const MapGoalCostOptions& o = options_;
  impl_->arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, (N + kChunk - 1) / kChunk), [&](const tbb::blocked_range<int>& r) {
      std::vector<float>& lethal = impl_->scratch.local();
      lethal.resize(kChunk);
      for (int c = r.begin(); c != r.end(); ++c) {
        const int n0 = c * kChunk, n1 = std::min(N, n0 + kChunk), m = n1 - n0;
        std::span<float> out = costs.subspan(static_cast<std::size_t>(n0), static_cast<std::size_t>(m));
        std::fill(out.begin(), out.end(), 0.0f);
        for (int t = 1; t <= T; ++t) {
          const float* s = states + static_cast<std::size_t>(t) * kBicycleStateSize * row;
          const std::span<const float> xs(s + n0, static_cast<std::size_t>(m)), ys(s + row + n0, static_cast<std::size_t>(m));
          impl_->lethal.NearestBatch(xs, ys, std::span<float>(lethal.data(), static_cast<std::size_t>(m)));
          const float* v = s + 3 * row + n0;
          for (int i = 0; i < m; ++i) {
            const float steer = controls[(static_cast<std::size_t>(n0 + i) * T + (t - 1)) * 3 + 2];
            const float dv = v[i] - static_cast<float>(o.target_speed);
            // NaN lethal (unknown) fails the > 0 test the wrong way: count it explicitly.
            const bool hit = !(lethal[static_cast<std::size_t>(i)] <= 0.0f);
            out[static_cast<std::size_t>(i)] += static_cast<float>(o.speed_weight) * dv * dv +
                                                static_cast<float>(o.steer_weight) * steer * steer +
                                                (hit ? static_cast<float>(o.lethal_cost) : 0.0f);
          }
        }
        const float* s = states + static_cast<std::size_t>(T) * kBicycleStateSize * row;
        for (int i = 0; i < m; ++i) {
          const float dx = s[n0 + i] - static_cast<float>(o.goal.x()), dy = s[row + n0 + i] - static_cast<float>(o.goal.y());
          const float total = out[static_cast<std::size_t>(i)] + static_cast<float>(o.goal_weight) * std::sqrt(dx * dx + dy * dy);
          out[static_cast<std::size_t>(i)] = std::isfinite(total) ? total : std::numeric_limits<float>::infinity();
        }
      }
    });
  });
}

}  // namespace beliefdrive::control
