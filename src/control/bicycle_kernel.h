// The kinematic bicycle's rollout and its map cost over blocks of samples (bicycle.h), compiled
// once per instruction set (kernels_sse2.cc, kernels_avx2.cc, kernels_avx512.cc) and chosen at
// run time. Templates live in an anonymous namespace: each unit keeps its own copy.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <span>

#include <xsimd/xsimd.hpp>

#include "beliefdrive/control/bicycle.h"
#include "simd_gather.h"

namespace beliefdrive::control::detail {

/// Samples [n_begin, n_end) of a rollout: x0 (4), controls [N][T][3], states [T+1][4][N].
using BicycleRolloutFn = void (*)(const BicycleParams& p, const BicycleState& x0, const float* controls, int N, int T,
                                  int n_begin, int n_end, float* states);
/// The map cost of samples [n_begin, n_end): the lethal layer (column-major sx x sy, NaN
/// unknown), the map's +x,+y corner and inverse resolution, into costs[n].
struct BicycleCostMap {
  const float* lethal = nullptr;
  int size_x = 0, size_y = 0;
  double top_x = 0.0, top_y = 0.0, inv_res = 1.0;
};
using BicycleCostFn = void (*)(const MapGoalCostOptions& o, const BicycleCostMap& map, const float* states,
                               const float* controls, int N, int T, int n_begin, int n_end, float* costs);
BicycleRolloutFn BicycleRolloutSse2();
BicycleRolloutFn BicycleRolloutAvx2();
BicycleRolloutFn BicycleRolloutAvx512();
BicycleCostFn BicycleCostSse2();
BicycleCostFn BicycleCostAvx2();
BicycleCostFn BicycleCostAvx512();
/// Rollout and cost fused (BicycleDynamics::RolloutAndCost): the costs of samples [n_begin, n_end)
/// into costs[n], equal to BicycleCostFn's on BicycleRolloutFn's states, without writing them.
using BicycleFusedFn = void (*)(const BicycleParams& p, const MapGoalCostOptions& o, const BicycleCostMap& map,
                                const BicycleState& x0, const float* controls, int T, int n_begin, int n_end,
                                float* costs);
BicycleFusedFn BicycleFusedSse2();
BicycleFusedFn BicycleFusedAvx2();
BicycleFusedFn BicycleFusedAvx512();

namespace {

/// One block of W samples: the state registers, one step of the bicycle, and the cost terms. The
/// rollout, the cost and the fused kernel all use these, so the fused costs are the written
/// rollout's to the bit.
template <class Arch>
struct BicycleBlock {
  using B = xsimd::batch<float, Arch>;
  using I = xsimd::as_integer_t<B>;
  static constexpr int W = static_cast<int>(B::size);

  struct Dynamics {
    B vdt, accel, decel, drag, steer_gain, inv_l, vmax, zero;
    explicit Dynamics(const BicycleParams& p)
        : vdt(static_cast<float>(p.dt)),
          accel(static_cast<float>(p.max_accel)),
          decel(static_cast<float>(p.max_decel * p.dt)),
          drag(static_cast<float>(p.drag)),
          steer_gain(static_cast<float>(p.max_steer)),
          inv_l(static_cast<float>(1.0 / p.wheel_base)),
          vmax(static_cast<float>(p.max_speed)),
          zero(0.0f) {}
  };
  struct Cost {
    B target, w_speed, w_steer, lethal_cost, w_goal, gx, gy, top_x, top_y, inv_res, sx, sy, zero;
    const BicycleCostMap* map;
    Cost(const MapGoalCostOptions& o, const BicycleCostMap& m)
        : target(static_cast<float>(o.target_speed)),
          w_speed(static_cast<float>(o.speed_weight)),
          w_steer(static_cast<float>(o.steer_weight)),
          lethal_cost(static_cast<float>(o.lethal_cost)),
          w_goal(static_cast<float>(o.goal_weight)),
          gx(static_cast<float>(o.goal.x())),
          gy(static_cast<float>(o.goal.y())),
          top_x(static_cast<float>(m.top_x)),
          top_y(static_cast<float>(m.top_y)),
          inv_res(static_cast<float>(m.inv_res)),
          sx(static_cast<float>(m.size_x)),
          sy(static_cast<float>(m.size_y)),
          zero(0.0f),
          map(&m) {}
  };

  B x, y, yaw, v;
  explicit BicycleBlock(const BicycleState& x0)
      : x(static_cast<float>(x0.x[kBx])),
        y(static_cast<float>(x0.x[kBy])),
        yaw(static_cast<float>(x0.x[kByaw])),
        v(static_cast<float>(x0.x[kBv])) {}

  /// The state after one step of dt under the controls.
  void Step(const Dynamics& d, const B& throttle, const B& brake, const B& steer) {
    const auto [sn, c] = xsimd::sincos(yaw);
    const B yaw_rate = v * xsimd::tan(d.steer_gain * steer) * d.inv_l;
    x = xsimd::fma(v * c, d.vdt, x);
    y = xsimd::fma(v * sn, d.vdt, y);
    yaw = xsimd::fma(yaw_rate, d.vdt, yaw);
    B vn = xsimd::fma(d.accel * throttle - d.drag * v, d.vdt, v);
    // Braking towards zero, never through it.
    const B stop = d.decel * brake;
    vn = xsimd::select(vn > d.zero, xsimd::max(vn - stop, d.zero), xsimd::min(vn + stop, d.zero));
    v = xsimd::clip(vn, -d.vmax, d.vmax);
  }

  /// The running cost of a step's state (px, py, pv) and the steering that led to it.
  static B StepCost(const Cost& c, const B& px, const B& py, const B& pv, const B& steer) {
    // Nearest cell (grid_map's index convention); off the map or NaN is lethal (unknown).
    const B u = (c.top_x - px) * c.inv_res, w = (c.top_y - py) * c.inv_res;
    const auto inside = (u >= c.zero) && (w >= c.zero) && (u < c.sx) && (w < c.sy);
    const I cell = xsimd::batch_cast<int32_t>(xsimd::select(inside, u, c.zero)) +
                   xsimd::batch_cast<int32_t>(xsimd::select(inside, w, c.zero)) * I(c.map->size_x);
    const B lethal = Gather<B>(c.map->lethal, cell);
    const auto safe = inside && (lethal <= c.zero);  // false for NaN
    const B dv = pv - c.target;
    return c.w_speed * dv * dv + c.w_steer * steer * steer + xsimd::select(safe, c.zero, c.lethal_cost);
  }
  /// The terminal cost of the final position.
  static B GoalCost(const Cost& c, const B& px, const B& py) {
    const B dx = px - c.gx, dy = py - c.gy;
    return c.w_goal * xsimd::sqrt(dx * dx + dy * dy);
  }
  /// The lanes' costs (non-finite: +inf) into costs[0 .. valid).
  static void StoreCosts(const B& sum, int valid, float* costs) {
    alignas(64) float lane[W];
    sum.store_aligned(lane);
    for (int l = 0; l < valid; ++l)
      costs[l] = std::isfinite(lane[l]) ? lane[l] : std::numeric_limits<float>::infinity();
  }
  /// Offsets of the lanes' control rows in [N][T][3] (+ k), padding lanes repeating the last.
  static I ControlIndex(int n0, int valid, int T, int k) {
    alignas(64) int32_t offsets[W];
    for (int l = 0; l < W; ++l)
      offsets[l] = static_cast<int32_t>((static_cast<std::size_t>(n0 + std::min(l, valid - 1)) * T) * 3 + k);
    return I::load_aligned(offsets);
  }
};

template <class Arch>
void BicycleRolloutBlocks(const BicycleParams& p, const BicycleState& x0, const float* controls, int N, int T,
                          int n_begin, int n_end, float* states) {
  using Block = BicycleBlock<Arch>;
  using B = typename Block::B;
  using I = typename Block::I;
  constexpr int W = Block::W;
  const typename Block::Dynamics d(p);
  const std::size_t row = static_cast<std::size_t>(N);
  alignas(64) float lane[W];
  for (int n0 = n_begin; n0 < n_end; n0 += W) {
    const int valid = std::min(W, n_end - n0);
    // Controls of a block gathered step by step from the sample-major input.
    I index = Block::ControlIndex(n0, valid, T, 0);
    Block b(x0);
    auto store = [&](float* dst, const B& value) {
      if (valid == W) {
        value.store_unaligned(dst);
      } else {
        value.store_aligned(lane);
        std::copy(lane, lane + valid, dst);
      }
    };
    for (int t = 0; t <= T; ++t) {
      float* s = states + static_cast<std::size_t>(t) * kBicycleStateSize * row + n0;
      store(s, b.x);
      store(s + row, b.y);
      store(s + 2 * row, b.yaw);
      store(s + 3 * row, b.v);
      if (t == T) break;
      const B throttle = Gather<B>(controls, index), brake = Gather<B>(controls + 1, index),
              steer = Gather<B>(controls + 2, index);
      index = index + I(3);
      b.Step(d, throttle, brake, steer);
    }
  }
}

template <class Arch>
void BicycleCostBlocks(const MapGoalCostOptions& o, const BicycleCostMap& map, const float* states,
                       const float* controls, int N, int T, int n_begin, int n_end, float* costs) {
  using Block = BicycleBlock<Arch>;
  using B = typename Block::B;
  using I = typename Block::I;
  constexpr int W = Block::W;
  const std::size_t row = static_cast<std::size_t>(N);
  const typename Block::Cost c(o, map);
  alignas(64) float lane[W];
  auto load = [&](const float* p, int valid) {
    if (valid == W) return B::load_unaligned(p);
    for (int l = 0; l < W; ++l) lane[l] = p[std::min(l, valid - 1)];
    return B::load_aligned(lane);
  };
  for (int n0 = n_begin; n0 < n_end; n0 += W) {
    const int valid = std::min(W, n_end - n0);
    I steer_index = Block::ControlIndex(n0, valid, T, 2);
    B sum(0.0f);
    for (int t = 1; t <= T; ++t) {
      const float* s = states + static_cast<std::size_t>(t) * kBicycleStateSize * row + n0;
      const B steer = Gather<B>(controls, steer_index);
      steer_index = steer_index + I(3);
      sum += Block::StepCost(c, load(s, valid), load(s + row, valid), load(s + 3 * row, valid), steer);
    }
    const float* s = states + static_cast<std::size_t>(T) * kBicycleStateSize * row + n0;
    sum += Block::GoalCost(c, load(s, valid), load(s + row, valid));
    Block::StoreCosts(sum, valid, costs + n0);
  }
}

template <class Arch>
void BicycleFusedBlocks(const BicycleParams& p, const MapGoalCostOptions& o, const BicycleCostMap& map,
                        const BicycleState& x0, const float* controls, int T, int n_begin, int n_end, float* costs) {
  using Block = BicycleBlock<Arch>;
  using B = typename Block::B;
  using I = typename Block::I;
  constexpr int W = Block::W;
  const typename Block::Dynamics d(p);
  const typename Block::Cost c(o, map);
  for (int n0 = n_begin; n0 < n_end; n0 += W) {
    const int valid = std::min(W, n_end - n0);
    I index = Block::ControlIndex(n0, valid, T, 0);
    Block b(x0);
    B sum(0.0f);
    for (int t = 0; t < T; ++t) {
      const B throttle = Gather<B>(controls, index), brake = Gather<B>(controls + 1, index),
              steer = Gather<B>(controls + 2, index);
      index = index + I(3);
      b.Step(d, throttle, brake, steer);
      sum += Block::StepCost(c, b.x, b.y, b.v, steer);
    }
    sum += Block::GoalCost(c, b.x, b.y);
    Block::StoreCosts(sum, valid, costs + n0);
  }
}

}  // namespace
}  // namespace beliefdrive::control::detail
