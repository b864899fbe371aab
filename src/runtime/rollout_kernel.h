// The rollout kernel, templated on the xsimd architecture. Included only by the per-ISA
// translation units (rollout_sse2.cc, rollout_avx2.cc, rollout_avx512.cc), each compiled with its
// instruction-set flags. Everything here is either a template on the architecture or has internal
// linkage, so no function compiled for a wide ISA can be picked by the linker for the baseline
// path (the illegal-instruction failure of other CPU MPC stacks).
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>

#include <immintrin.h>
#include <xsimd/xsimd.hpp>

#include "beliefdrive/learn_data/belief_step.h"
#include "beliefdrive/math/simd_transpose.h"
#include "beliefdrive/runtime/belief_model.h"
#include "beliefdrive/runtime/network.h"
#include "kernel_table.h"

namespace beliefdrive::runtime::detail {
namespace {

/// The Nets policy of learn::BeliefStep for one block of samples (one register of lanes).
template <class T, class S>
struct BlockNets {
  const CompiledNets<S>* nets;
  const vehicle::FeedbackGains* gains;
  const vehicle::Params<T>* params;
  T *hm, *cm, *hu, *cu;  // recurrent states (hidden lanes each)
  T* scratch;

  void Mean(const learn::StepFeatures<T>& f, T* out) { StepNetForward(nets->mean, f.data(), hm, cm, out, scratch); }
  void Uncertainty(const learn::StepFeatures<T>& f, T* out) {
    StepNetForward(nets->unc, f.data(), hu, cu, out, scratch);
  }
  T Engine(const std::array<T, 3>& in) {
    T o;
    MlpForward(nets->engine, in.data(), &o, scratch);
    return o;
  }
  T Steer(const std::array<T, 4>& in) {
    T o;
    MlpForward(nets->steer, in.data(), &o, scratch);
    return o;
  }
  // Flattened: the partials (the tire terms come from the step's ParametricForceTerms) and their
  // trigonometry inlined into one body, where GCC evaluates each angle's sin/cos once (+2.5 %,
  // docs/performance.md, "2026-12-24 (2)").
  [[gnu::flatten]] void Jacobians(const learn::StepSpec& spec, const vehicle::Params<T>& p, const vehicle::State<T>& x,
                 const vehicle::Controls<T>& u, const vehicle::TerrainInputs<T>& terrain,
                 const vehicle::LearnedTerms<T>& learned, const vehicle::ForceModelTerms<T>& terms,
                 belief::SquareMat<T, 4>* A, std::array<std::array<T, learn::kMaxPi>, 4>* G) {
    learn::AnalyticBeliefJacobians(spec, p, x, u, terrain, learned, terms, A, G);
  }
  void ClosedLoop(const vehicle::State<T>& x, const vehicle::StateTrig<T>& trig, belief::SquareMat<T, 4>* A) {
    if (gains != nullptr) *A = vehicle::ClosedLoopA(*params, options, x, *A, *gains, trig);
  }
  vehicle::ModelOptions options;
};

using math::detail::Transpose16x16;

/// The four corners' records of 16 bilinear stencils, one per lane, as 16 registers of lanes:
/// out[4 k + c] is component c (z, nx, ny, nz) of corner k (00, 10, 01, 11). `index` holds the
/// float offsets of corner 00 (multiples of 4); corner 10 is the next cell (size_x >= 2), so each
/// lane's row of 16 floats is two 32-byte loads (00 10 at index, 01 11 at index + dj), and a
/// 16 x 16 transpose (64 shuffles) turns the rows into lanes: half the loads and under half the
/// shuffles of four 4 x 4 transposes per corner (32 and 80 per wheel, against 64 and 176).
template <class I>
inline void LoadStencils16(const float* cells, const I& index, int32_t dj, __m512 out[16]) {
  alignas(64) int32_t idx[16];
  index.store_aligned(idx);
  for (int l = 0; l < 16; ++l)
    out[l] = _mm512_insertf32x8(_mm512_castps256_ps512(_mm256_loadu_ps(cells + idx[l])),
                                _mm256_loadu_ps(cells + idx[l] + dj), 1);
  Transpose16x16(out);
}

/// Terrain under the four wheels for one register of samples: per-wheel elevation and normals
/// (bilinear on the packed view, the arithmetic of TerrainView::Query, gathered per lane), rotated
/// into the yaw-aligned body frame, and their normalised mean. Unknown or out-of-map wheels fall
/// back to flat ground at p_z with the normal up (as TerrainAt); returns how many of the first
/// `valid` lanes did, summed over the wheels. `trig` is StateTrigOf(p, x).
template <class T>
int QueryTerrain(const TerrainView& view, const vehicle::Params<T>& p, const vehicle::State<T>& x,
                 const vehicle::StateTrig<T>& trig, int valid, vehicle::TerrainInputs<T>* out) {
  using namespace vehicle;
  using S = typename T::value_type;
  using I = xsimd::as_integer_t<T>;
  using IS = typename I::value_type;
  const auto wheels = WheelQueryPoints(p, x, T(S(0)), trig);
  const S inv = S(1.0 / view.resolution());
  const T lx = T(S(view.size_x() * view.resolution())), ly = T(S(view.size_y() * view.resolution()));
  const T zero(S(0)), one(S(1)), half(S(0.5));
  const T umax(S(view.size_x() - 1)), wmax(S(view.size_y() - 1));
  const T i0max(S(std::max(view.size_x() - 2, 0))), j0max(S(std::max(view.size_y() - 2, 0)));
  const IS sx = view.size_x();
  const I di(IS(view.size_x() > 1 ? 4 : 0)), dj(IS(view.size_y() > 1 ? 4 * sx : 0));
  const float* cells = &view.cells()->z;  // 4 floats per cell: z, nx, ny, nz
  const T &sy = trig.sin_yaw, &cy = trig.cos_yaw;
  Vec3<T> mean{zero, zero, zero};
  int unknown = 0;
  for (int w = 0; w < kWheelCount; ++w) {
    const T tx = T(S(view.top_x())) - wheels[w][0], ty = T(S(view.top_y())) - wheels[w][1];
    const auto inside = (tx >= zero) && (tx < lx) && (ty >= zero) && (ty < ly);
    // Outside lanes read cell (0, 0) (any valid index) and are replaced below.
    const T u = xsimd::select(inside, xsimd::min(xsimd::max(tx * T(inv) - half, zero), umax), zero);
    const T v = xsimd::select(inside, xsimd::min(xsimd::max(ty * T(inv) - half, zero), wmax), zero);
    const T i0 = xsimd::min(xsimd::floor(u), i0max), j0 = xsimd::min(xsimd::floor(v), j0max);
    const T a = u - i0, b = v - j0;
    const I base = (xsimd::to_int(i0) + xsimd::to_int(j0) * I(sx)) * I(IS(4));
    const T w00 = (one - a) * (one - b), w10 = a * (one - b), w01 = (one - a) * b, w11 = a * b;
    T comp[4];
    bool loaded = false;
    if constexpr (std::is_same_v<T, xsimd::batch<float, xsimd::avx512f>>) {
      if (sx >= 2) {
        // The 64-byte stencils loaded per lane and transposed: fewer instructions than 64
        // single-component gathers.
        __m512 q[16];
        LoadStencils16(cells, base, view.size_y() > 1 ? 4 * sx : 0, q);
        for (int c = 0; c < 4; ++c) comp[c] = w00 * T(q[c]) + w10 * T(q[4 + c]) + w01 * T(q[8 + c]) + w11 * T(q[12 + c]);
        loaded = true;
      }
    }
    if (!loaded) {
      for (int c = 0; c < 4; ++c) {
        // Gathers of float cells, widened to S (exact), blended in S in TerrainView::Query's order.
        const auto g = [&](const I& index) {
          // xsimd 8.1's gather takes a generic lane-by-lane path; use the instructions directly.
          if constexpr (std::is_same_v<T, xsimd::batch<float, xsimd::fma3<xsimd::avx2>>>) {
            return T(_mm256_i32gather_ps(cells + c, index, 4));
          }
          alignas(64) IS idx[T::size];
          alignas(64) S vals[T::size];
          index.store_aligned(idx);
          for (std::size_t l = 0; l < T::size; ++l) vals[l] = static_cast<S>(cells[idx[l] + c]);
          return T::load_aligned(vals);
        };
        comp[c] = w00 * g(base) + w10 * g(base + di) + w01 * g(base + dj) + w11 * g(base + di + dj);
      }
    }
    auto known = inside;
    for (int c = 0; c < 4; ++c) known = known && ((comp[c] - comp[c]) == zero);  // false for NaN and inf
    if (!xsimd::all(known)) {
      alignas(64) S flag[T::size];
      xsimd::select(known, zero, one).store_aligned(flag);
      for (int l = 0; l < valid; ++l) unknown += flag[l] != S(0);
    }
    const T nx = xsimd::select(known, comp[1], zero), ny = xsimd::select(known, comp[2], zero);
    const T nz = xsimd::select(known, comp[3], one);
    out->ground_z[w] = xsimd::select(known, comp[0], x[kPz]);
    out->wheel_normal[w] = {cy * nx + sy * ny, cy * ny - sy * nx, nz};
    for (int k = 0; k < 3; ++k) mean[k] = mean[k] + out->wheel_normal[w][k];
  }
  const T norm = math::sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2]);
  for (int k = 0; k < 3; ++k) out->normal[k] = mean[k] / norm;
  return unknown;
}

/// Where the kernel reads the step's spec: from the model (the generic kernel) or a compiled-in
/// constant (kernel_table.h, kBlineSpec ...).
struct ModelSpec {
  static const learn::StepSpec& Of(const BeliefModel& m) { return m.spec(); }
};
template <const learn::StepSpec& kSpec>
struct CompiledSpec {
  static const learn::StepSpec& Of(const BeliefModel&) { return kSpec; }
};

/// Which optional parts a rollout has: read from the request (AnyShape), or fixed at compile time
/// for the two uses of the compiled structures, so that their step loop holds no code for the
/// others (+1-3 %): results on a map (`bench model`, the tests) and a sink with wheel forces on a
/// map (the controller, control/rzr.cc). Both have no per-step normals.
struct AnyShape {
  static constexpr bool kFixed = false, kSink = false, kWheelForces = false;
};
template <bool kSinkOn, bool kWheelForcesOn>
struct MapShape {
  static constexpr bool kFixed = true, kSink = kSinkOn, kWheelForces = kWheelForcesOn;
};

template <class Arch>
struct ArchKernel {
  template <class S>
  static void Run(const KernelJob<S>& job, int block_begin, int block_end) {
    // Float on AVX-512 only: the double kernels are the 1e-9 parity reference, not a speed path,
    // and on AVX2 the extra kernels cost more than they save (GCC then no longer inlines the one
    // belief step of the generic kernel: 14.2 -> 13.5 M sample-steps/s, compiled or generic;
    // docs/performance.md, "2026-12-24 (8)").
    if constexpr (std::is_same_v<S, float> && std::is_base_of_v<xsimd::avx512f, Arch>) {
      switch (job.structure) {
        case CompiledStructure::kBline:
          return RunShaped<S, CompiledSpec<kBlineSpec>>(job, block_begin, block_end);
        case CompiledStructure::kBlinePlus:
          return RunShaped<S, CompiledSpec<kBlinePlusSpec>>(job, block_begin, block_end);
        case CompiledStructure::kGeneric:
          break;
      }
    }
    RunWith<S, ModelSpec, AnyShape>(job, block_begin, block_end);
  }
  template <class S, class Spec>
  static void RunShaped(const KernelJob<S>& job, int block_begin, int block_end) {
    const RolloutRequest<S>& req = *job.request;
    if (req.normals.empty() && req.terrain != nullptr) {
      if (req.sink == nullptr && !req.wheel_forces)
        return RunWith<S, Spec, MapShape<false, false>>(job, block_begin, block_end);
      if (req.sink != nullptr && req.wheel_forces)
        return RunWith<S, Spec, MapShape<true, true>>(job, block_begin, block_end);
    }
    RunWith<S, Spec, AnyShape>(job, block_begin, block_end);
  }
  template <class S, class Spec, class Shape>
  static void RunWith(const KernelJob<S>& job, int block_begin, int block_end) {
    using T = xsimd::batch<S, Arch>;
    constexpr int W = static_cast<int>(T::size);
    using namespace vehicle;
    const BeliefModel& model = *job.model;
    const learn::StepSpec& spec = Spec::Of(model);
    const CompiledNets<S>& nets = model.nets<S>();
    const RolloutRequest<S>& req = *job.request;
    RolloutResult<S>& res = *job.result;
    const int N = req.samples, H = req.horizon;

    // Workspace: T-aligned lanes.
    T* base = reinterpret_cast<T*>(job.scratch);
    T* ctl = base;                        // [H][3]
    T* nrm = ctl + 3 * H;                 // [H][3] when normals are given
    T* hm = nrm + 3 * H;
    T* cm = hm + learn::kMaxPi;
    T* hu = cm + learn::kMaxPi;
    T* cu = hu + learn::kMaxPi;
    T* net_scratch = cu + learn::kMaxPi;
    // A sink's staging (BlockSteps), float rollouts only: rows of W lanes.
    const RolloutSink* sink = nullptr;
    if constexpr (std::is_same_v<S, float>) sink = req.sink;
    // The request's optional parts; constants for a fixed shape (the caller has checked them).
    const bool with_sink = Shape::kFixed ? Shape::kSink : sink != nullptr;
    const bool with_normals = !Shape::kFixed && !req.normals.empty();
    const bool on_flat_ground = !Shape::kFixed && req.terrain == nullptr;
    const bool with_wheel_forces = Shape::kFixed ? Shape::kWheelForces : req.wheel_forces;
    constexpr int C = kSinkChunkSteps;
    S* stage_mean = reinterpret_cast<S*>(net_scratch + nets.scratch);
    S* stage_cov = stage_mean + (C + 1) * 16 * W;
    S* stage_forces = stage_cov + (C + 1) * 10 * W;
    S* stage_wheel = stage_forces + C * 4 * W;

    Params<T> p;
    {
      std::size_t k = 0;
      ForEachParam(p, [&](std::string_view, T& v) { v = T(static_cast<S>(job.param_values[k++])); });
    }
    const learn::NoiseConstants<T> noise =
        learn::NoiseConstantsAs<T>(model.noise(), [](double v) { return T(static_cast<S>(v)); });

    BlockNets<T, S> policy{&nets, req.gains, &p, hm, cm, hu, cu, net_scratch, spec.options};
    const BeliefModel::InitialBelief& init = *job.init;
    int64_t unknown = 0;

    for (int block = block_begin; block < block_end; ++block) {
      const int n0 = block * W;
      const int valid = std::min(W, N - n0);
      // Controls (and normals) of the block, time-major: ctl holds [H * 3][W] values, each lane's
      // [H][3] row read front to back; padding lanes repeat the last sample.
      const auto transpose_in = [&](std::span<const S> from, T* to) {
        S* lanes = reinterpret_cast<S*>(to);
        const auto row = [&](int l) { return from.data() + static_cast<std::size_t>(n0 + std::min(l, valid - 1)) * H * 3; };
        int j0 = 0;
        if constexpr (std::is_same_v<T, xsimd::batch<float, xsimd::avx512f>>) {
          // 16 x 16 tiles in registers (~4x fewer instructions than the lane-by-lane copy).
          for (; j0 + 16 <= 3 * H; j0 += 16) {
            __m512 r[16];
            for (int l = 0; l < 16; ++l) r[l] = _mm512_loadu_ps(row(l) + j0);
            Transpose16x16(r);
            for (int j = 0; j < 16; ++j) _mm512_store_ps(lanes + static_cast<std::size_t>(j0 + j) * W, r[j]);
          }
        }
        for (int l = 0; l < W; ++l) {
          const S* src = row(l);
          for (int j = j0; j < 3 * H; ++j) lanes[static_cast<std::size_t>(j) * W + l] = src[j];
        }
      };
      transpose_in(req.controls, ctl);
      if (with_normals) transpose_in(req.normals, nrm);
      State<T> x;
      for (int k = 0; k < kStateSize; ++k) x[k] = T(static_cast<S>((*job.x0)[k]));
      belief::SquareMat<T, 4> P;
      for (int r = 0; r < 4; ++r)
        for (int c = 0; c < 4; ++c) P[r][c] = T(static_cast<S>(init.P0[r][c]));
      for (std::size_t k = 0; k < init.h_mean.size(); ++k) {
        hm[k] = T(static_cast<S>(init.h_mean[k]));
        cm[k] = T(static_cast<S>(init.c_mean[k]));
      }
      for (std::size_t k = 0; k < init.h_unc.size(); ++k) {
        hu[k] = T(static_cast<S>(init.h_unc[k]));
        cu[k] = T(static_cast<S>(init.c_unc[k]));
      }
      int slot0 = 0;  // sink: the state index of staging slot 0
      auto store = [&](S* dst, const T& v) {
        if (with_sink) return v.store_aligned(dst);  // the staging, read back within the chunk
        // Whole registers, also for a last partial block: its lanes lie inside the result's tile
        // (padding past `samples`). The outputs are written once and read after the rollout:
        // non-temporal stores skip the read-for-ownership of each line and keep the caches for the
        // working set.
        if constexpr (std::is_same_v<T, xsimd::batch<float, xsimd::avx512f>>) {
          if (reinterpret_cast<std::uintptr_t>(dst) % 64 == 0) return _mm512_stream_ps(dst, v);
        } else if constexpr (std::is_same_v<T, xsimd::batch<double, xsimd::avx512f>>) {
          if (reinterpret_cast<std::uintptr_t>(dst) % 64 == 0) return _mm512_stream_pd(dst, v);
        } else if constexpr (std::is_same_v<T, xsimd::batch<float, xsimd::fma3<xsimd::avx2>>>) {
          if (reinterpret_cast<std::uintptr_t>(dst) % 32 == 0) return _mm256_stream_ps(dst, v);
        }
        v.store_unaligned(dst);
      };
      // Row stride and destinations: the result's tile rows (RolloutResult), or the staging slots.
      static_assert(RolloutResult<S>::kTile % W == 0, "a block must fit in one tile");
      const std::size_t row = with_sink ? static_cast<std::size_t>(W) : RolloutResult<S>::kRow;
      auto dst = [&](S* result, S* stage, int steps, int t, int components) {
        return with_sink ? stage + static_cast<std::size_t>(t - slot0) * components * W
                         : result + RolloutResult<S>::Offset(steps, components, t, n0);
      };
      auto store_state = [&](int t) {
        S* m = dst(res.mean.data(), stage_mean, H + 1, t, 16);
        for (int k = 0; k < kStateSize; ++k) store(m + static_cast<std::size_t>(k) * row, x[k]);
        S* cv = dst(res.cov.data(), stage_cov, H + 1, t, 10);
        for (int r = 0; r < 4; ++r)
          for (int c = r; c < 4; ++c) store(cv + belief::PackedIndex<4>(r, c) * row, P[r][c]);
      };
      store_state(0);

      for (int t = 0; t < H; ++t) {
        Controls<T> u{ctl[t * 3], ctl[t * 3 + 1], ctl[t * 3 + 2]};
        // The state's sin/cos once per step, for the terrain query and the whole belief step.
        const StateTrig<T> trig = StateTrigOf(p, x);
        TerrainInputs<T> terrain;
        if (with_normals) {
          terrain.normal = {nrm[t * 3], nrm[t * 3 + 1], nrm[t * 3 + 2]};
          for (int w = 0; w < kWheelCount; ++w) {
            terrain.ground_z[w] = x[kPz];
            terrain.wheel_normal[w] = terrain.normal;
          }
        } else if (on_flat_ground) {
          terrain = TerrainInputs<T>::Flat(x[kPz]);
          for (int w = 0; w < kWheelCount; ++w) terrain.ground_z[w] = x[kPz];
        } else {
          unknown += QueryTerrain(*req.terrain, p, x, trig, valid, &terrain);
        }
        if (with_wheel_forces) {
          const WheelForces<T> wf = ComputeWheelForces(p, x, terrain, Suspension(p, x, terrain, trig), trig);
          S* wd = dst(res.wheel_forces.data(), stage_wheel, H, t, 12);
          for (int w = 0; w < kWheelCount; ++w) {
            store(wd + static_cast<std::size_t>(w) * row, wf.up[w]);
            store(wd + static_cast<std::size_t>(4 + w) * row, wf.front[w]);
            store(wd + static_cast<std::size_t>(8 + w) * row, wf.side[w]);
          }
        }
        const learn::StepOutputs<T> out = learn::BeliefStep(spec, p, noise, policy, u, terrain, trig, &x, &P);
        S* f = dst(res.forces.data(), stage_forces, H, t, 4);
        for (int k = 0; k < kForceSize; ++k) store(f + static_cast<std::size_t>(k) * row, spec.vehicle() ? out.forces[k] : T(S(0)));
        store_state(t + 1);
        if (with_sink && (t + 1 - slot0 == C || t + 1 == H)) {
          if constexpr (std::is_same_v<S, float>) {
            BlockSteps steps;
            steps.n0 = n0;
            steps.valid = valid;
            steps.lanes = W;
            steps.t_begin = slot0 + 1;
            steps.t_end = t + 1;
            steps.mean = stage_mean;
            steps.cov = stage_cov;
            steps.forces = stage_forces;
            steps.wheel_forces = with_wheel_forces ? stage_wheel : nullptr;
            sink->consume(sink->context, steps);
          }
          // The last state opens the next chunk.
          const int last = t + 1 - slot0;
          std::memcpy(stage_mean, stage_mean + static_cast<std::size_t>(last) * 16 * W, sizeof(S) * 16 * W);
          std::memcpy(stage_cov, stage_cov + static_cast<std::size_t>(last) * 10 * W, sizeof(S) * 10 * W);
          slot0 = t + 1;
        }
      }
    }
    _mm_sfence();  // order the non-temporal stores before the caller reads the result
    *job.unknown_terrain_queries += unknown;
  }

  static double PeakGflopsOneThread() {
    using T = xsimd::batch<float, Arch>;
    constexpr int kChains = 16;
    T acc[kChains];
    for (int i = 0; i < kChains; ++i) acc[i] = T(1.0f + 1e-3f * static_cast<float>(i));
    const T a(0.999999f), c(1e-7f);
    const int iters = 4'000'000;
    const auto t0 = std::chrono::steady_clock::now();
    for (int it = 0; it < iters; ++it)
      for (int i = 0; i < kChains; ++i) acc[i] = MulAdd(acc[i], a, c);
    const auto t1 = std::chrono::steady_clock::now();
    float sink = 0.0f;
    for (int i = 0; i < kChains; ++i) sink += xsimd::hadd(acc[i]);
    volatile float keep = sink;
    (void)keep;
    return 2.0 * T::size * kChains * static_cast<double>(iters) / std::chrono::duration<double>(t1 - t0).count() * 1e-9;
  }

  static void Activations(const float* x, int n, float* tanh_out, float* sigmoid_out) {
    using T = xsimd::batch<float, Arch>;
    for (int i = 0; i + static_cast<int>(T::size) <= n; i += static_cast<int>(T::size)) {
      const T v = T::load_unaligned(x + i);
      Tanh(v).store_unaligned(tanh_out + i);
      Sigmoid(v).store_unaligned(sigmoid_out + i);
    }
  }

  static KernelTable Table() {
    KernelTable t;
    t.run_float = &Run<float>;
    t.run_double = &Run<double>;
    t.float_lanes = static_cast<int>(xsimd::batch<float, Arch>::size);
    t.double_lanes = static_cast<int>(xsimd::batch<double, Arch>::size);
    t.peak_gflops_one_thread = &PeakGflopsOneThread;
    t.activations = &Activations;
    return t;
  }
};

}  // namespace
}  // namespace beliefdrive::runtime::detail
