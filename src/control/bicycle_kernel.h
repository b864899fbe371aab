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

namespace {

template <class Arch>
void BicycleRolloutBlocks(const BicycleParams& p, const BicycleState& x0, const float* controls, int N, int T,
                          int n_begin, int n_end, float* states) {
  using B = xsimd::batch<float, Arch>;
  constexpr int W = static_cast<int>(B::size);
  const B vdt(static_cast<float>(p.dt)), accel(static_cast<float>(p.max_accel)),
      decel(static_cast<float>(p.max_decel * p.dt)), drag(static_cast<float>(p.drag)),
      steer_gain(static_cast<float>(p.max_steer)), inv_l(static_cast<float>(1.0 / p.wheel_base)),
      vmax(static_cast<float>(p.max_speed)), zero(0.0f);
  const std::size_t row = static_cast<std::size_t>(N);
  alignas(64) float lane[W];
  // Controls of a block: [t][k] registers gathered once from the sample-major input.
  using I = xsimd::as_integer_t<B>;
  alignas(64) int32_t offsets[W];
  for (int n0 = n_begin; n0 < n_end; n0 += W) {
    const int valid = std::min(W, n_end - n0);
    for (int l = 0; l < W; ++l) offsets[l] = static_cast<int32_t>((static_cast<std::size_t>(n0 + std::min(l, valid - 1)) * T) * 3);
    I index = I::load_aligned(offsets);
    B x(static_cast<float>(x0.x[kBx])), y(static_cast<float>(x0.x[kBy])), yaw(static_cast<float>(x0.x[kByaw])),
        v(static_cast<float>(x0.x[kBv]));
    auto store = [&](float* dst, const B& b) {
      if (valid == W) {
        b.store_unaligned(dst);
      } else {
        b.store_aligned(lane);
        std::copy(lane, lane + valid, dst);
      }
    };
    for (int t = 0; t <= T; ++t) {
      float* s = states + static_cast<std::size_t>(t) * kBicycleStateSize * row + n0;
      store(s, x);
      store(s + row, y);
      store(s + 2 * row, yaw);
      store(s + 3 * row, v);
      if (t == T) break;
      const B throttle = Gather<B>(controls, index), brake = Gather<B>(controls + 1, index),
              steer = Gather<B>(controls + 2, index);
      index = index + I(3);
      const auto [sn, c] = xsimd::sincos(yaw);
      const B yaw_rate = v * xsimd::tan(steer_gain * steer) * inv_l;
      x = xsimd::fma(v * c, vdt, x);
      y = xsimd::fma(v * sn, vdt, y);
      yaw = xsimd::fma(yaw_rate, vdt, yaw);
      B vn = xsimd::fma(accel * throttle - drag * v, vdt, v);
      // Braking towards zero, never through it.
      const B stop = decel * brake;
      vn = xsimd::select(vn > zero, xsimd::max(vn - stop, zero), xsimd::min(vn + stop, zero));
      v = xsimd::clip(vn, -vmax, vmax);
    }
  }
}

template <class Arch>
void BicycleCostBlocks(const MapGoalCostOptions& o, const BicycleCostMap& map, const float* states,
                       const float* controls, int N, int T, int n_begin, int n_end, float* costs) {
  using B = xsimd::batch<float, Arch>;
  using I = xsimd::as_integer_t<B>;
  constexpr int W = static_cast<int>(B::size);
  const std::size_t row = static_cast<std::size_t>(N);
  const B target(static_cast<float>(o.target_speed)), w_speed(static_cast<float>(o.speed_weight)),
      w_steer(static_cast<float>(o.steer_weight)), lethal_cost(static_cast<float>(o.lethal_cost)),
      w_goal(static_cast<float>(o.goal_weight)), gx(static_cast<float>(o.goal.x())), gy(static_cast<float>(o.goal.y())),
      top_x(static_cast<float>(map.top_x)), top_y(static_cast<float>(map.top_y)), inv_res(static_cast<float>(map.inv_res)),
      sx(static_cast<float>(map.size_x)), sy(static_cast<float>(map.size_y)), zero(0.0f);
  alignas(64) float lane[W];
  alignas(64) int32_t offsets[W];
  auto load = [&](const float* p, int valid) {
    if (valid == W) return B::load_unaligned(p);
    for (int l = 0; l < W; ++l) lane[l] = p[std::min(l, valid - 1)];
    return B::load_aligned(lane);
  };
  for (int n0 = n_begin; n0 < n_end; n0 += W) {
    const int valid = std::min(W, n_end - n0);
    for (int l = 0; l < W; ++l) offsets[l] = static_cast<int32_t>((static_cast<std::size_t>(n0 + std::min(l, valid - 1)) * T) * 3 + 2);
    I steer_index = I::load_aligned(offsets);
    B sum(0.0f);
    for (int t = 1; t <= T; ++t) {
      const float* s = states + static_cast<std::size_t>(t) * kBicycleStateSize * row + n0;
      const B x = load(s, valid), y = load(s + row, valid), v = load(s + 3 * row, valid);
      const B steer = Gather<B>(controls, steer_index);
      steer_index = steer_index + I(3);
      // Nearest cell (grid_map's index convention); off the map or NaN is lethal (unknown).
      const B u = (top_x - x) * inv_res, w = (top_y - y) * inv_res;
      const auto inside = (u >= zero) && (w >= zero) && (u < sx) && (w < sy);
      const I cell = xsimd::batch_cast<int32_t>(xsimd::select(inside, u, zero)) +
                     xsimd::batch_cast<int32_t>(xsimd::select(inside, w, zero)) * I(map.size_x);
      const B lethal = Gather<B>(map.lethal, cell);
      const auto safe = inside && (lethal <= zero);  // false for NaN
      const B dv = v - target;
      sum += w_speed * dv * dv + w_steer * steer * steer + xsimd::select(safe, zero, lethal_cost);
    }
    const float* s = states + static_cast<std::size_t>(T) * kBicycleStateSize * row + n0;
    const B dx = load(s, valid) - gx, dy = load(s + row, valid) - gy;
    sum += w_goal * xsimd::sqrt(dx * dx + dy * dy);
    sum.store_aligned(lane);
    for (int l = 0; l < valid; ++l)
      costs[n0 + l] = std::isfinite(lane[l]) ? lane[l] : std::numeric_limits<float>::infinity();
  }
}

}  // namespace
}  // namespace beliefdrive::control::detail
