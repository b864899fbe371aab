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

#include <xsimd/xsimd.hpp>

#include "beliefdrive/learn_data/belief_step.h"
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
  void Jacobians(const learn::StepSpec& spec, const vehicle::Params<T>& p, const vehicle::State<T>& x,
                 const vehicle::Controls<T>& u, const vehicle::TerrainInputs<T>& terrain,
                 const vehicle::LearnedTerms<T>& learned, belief::SquareMat<T, 4>* A,
                 std::array<std::array<T, learn::kMaxPi>, 4>* G) {
    if (spec.pi_count <= 4) learn::DualBeliefJacobians<4>(spec, p, x, u, terrain, learned, A, G);
    else learn::DualBeliefJacobians<learn::kMaxPi>(spec, p, x, u, terrain, learned, A, G);
  }
  void ClosedLoop(const vehicle::State<T>& x, belief::SquareMat<T, 4>* A) {
    if (gains != nullptr) *A = vehicle::ClosedLoopA(*params, options, x, *A, *gains);
  }
  vehicle::ModelOptions options;
};

/// Bilinear query of the packed terrain (TerrainView::Query's arithmetic, with internal linkage).
inline bool QueryCell(const TerrainView& v, double x, double y, TerrainView::Cell* out) {
  const double tx = v.top_x() - x, ty = v.top_y() - y;
  const double lx = v.size_x() * v.resolution(), ly = v.size_y() * v.resolution();
  if (!(tx >= 0.0 && tx < lx && ty >= 0.0 && ty < ly)) return false;
  const double inv = 1.0 / v.resolution();
  // Continuous cell coordinates of the point relative to cell centres.
  const double u = std::clamp(tx * inv - 0.5, 0.0, static_cast<double>(v.size_x() - 1));
  const double w = std::clamp(ty * inv - 0.5, 0.0, static_cast<double>(v.size_y() - 1));
  const int i0 = std::min(static_cast<int>(u), std::max(v.size_x() - 2, 0));
  const int j0 = std::min(static_cast<int>(w), std::max(v.size_y() - 2, 0));
  const int di = v.size_x() > 1 ? 1 : 0, dj = v.size_y() > 1 ? 1 : 0;
  const double a = u - i0, b = w - j0;
  const TerrainView::Cell* c = v.cells();
  const std::ptrdiff_t sx = v.size_x();
  const TerrainView::Cell& c00 = c[i0 + j0 * sx];
  const TerrainView::Cell& c10 = c[i0 + di + j0 * sx];
  const TerrainView::Cell& c01 = c[i0 + (j0 + dj) * sx];
  const TerrainView::Cell& c11 = c[i0 + di + (j0 + dj) * sx];
  auto blend = [&](float TerrainView::Cell::*f) {
    return static_cast<float>((1 - a) * (1 - b) * (c00.*f) + a * (1 - b) * (c10.*f) + (1 - a) * b * (c01.*f) +
                              a * b * (c11.*f));
  };
  TerrainView::Cell r{blend(&TerrainView::Cell::z), blend(&TerrainView::Cell::nx), blend(&TerrainView::Cell::ny),
                      blend(&TerrainView::Cell::nz)};
  if (!std::isfinite(r.z) || !std::isfinite(r.nx) || !std::isfinite(r.ny) || !std::isfinite(r.nz)) return false;
  *out = r;
  return true;
}

template <class Arch>
struct ArchKernel {
  template <class S>
  static void Run(const KernelJob<S>& job, int block_begin, int block_end) {
    using T = xsimd::batch<S, Arch>;
    constexpr int W = static_cast<int>(T::size);
    using namespace vehicle;
    const BeliefModel& model = *job.model;
    const learn::StepSpec& spec = model.spec();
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

    Params<T> p;
    {
      std::size_t k = 0;
      ForEachParam(p, [&](std::string_view, T& v) { v = T(static_cast<S>(job.param_values[k++])); });
    }
    learn::NoiseConstants<T> noise;
    const learn::NoiseConstants<double>& nd = model.noise();
    for (int m = 0; m < learn::kMaxPi; ++m) {
      noise.c_sigma[m] = T(static_cast<S>(nd.c_sigma[m]));
      noise.const_q[m] = T(static_cast<S>(nd.const_q[m]));
    }
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) noise.c_kappa[r][c] = T(static_cast<S>(nd.c_kappa[r][c]));
    for (int i = 0; i < learn::kPacked4; ++i) noise.const_qprime[i] = T(static_cast<S>(nd.const_qprime[i]));

    BlockNets<T, S> policy{&nets, req.gains, &p, hm, cm, hu, cu, net_scratch, spec.options};
    const BeliefModel::InitialBelief& init = *job.init;
    alignas(64) S lane[W];
    alignas(64) S wx[kWheelCount][W], wy[kWheelCount][W];
    alignas(64) S gz[kWheelCount][W], gn[kWheelCount][3][W];
    int64_t unknown = 0;

    for (int block = block_begin; block < block_end; ++block) {
      const int n0 = block * W;
      const int valid = std::min(W, N - n0);
      // Controls (and normals) of the block, time-major; padding lanes repeat the last sample.
      for (int t = 0; t < H; ++t)
        for (int k = 0; k < 3; ++k) {
          for (int l = 0; l < W; ++l) {
            const int n = n0 + std::min(l, valid - 1);
            lane[l] = req.controls[(static_cast<std::size_t>(n) * H + t) * 3 + k];
          }
          ctl[t * 3 + k] = T::load_aligned(lane);
          if (!req.normals.empty()) {
            for (int l = 0; l < W; ++l) {
              const int n = n0 + std::min(l, valid - 1);
              lane[l] = req.normals[(static_cast<std::size_t>(n) * H + t) * 3 + k];
            }
            nrm[t * 3 + k] = T::load_aligned(lane);
          }
        }
      State<T> x;
      for (int k = 0; k < kStateSize; ++k) x[k] = T(static_cast<S>(req.x0[k]));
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
      auto store = [&](S* dst, const T& v) {
        if (valid == W) {
          v.store_unaligned(dst);
        } else {
          v.store_aligned(lane);
          std::memcpy(dst, lane, sizeof(S) * static_cast<std::size_t>(valid));
        }
      };
      auto store_state = [&](int t) {
        S* m = res.mean.data() + static_cast<std::size_t>(t) * 16 * N + n0;
        for (int k = 0; k < kStateSize; ++k) store(m + static_cast<std::size_t>(k) * N, x[k]);
        S* cv = res.cov.data() + static_cast<std::size_t>(t) * 10 * N + n0;
        for (int r = 0; r < 4; ++r)
          for (int c = r; c < 4; ++c) store(cv + belief::PackedIndex<4>(r, c) * static_cast<std::size_t>(N), P[r][c]);
      };
      store_state(0);

      for (int t = 0; t < H; ++t) {
        Controls<T> u{ctl[t * 3], ctl[t * 3 + 1], ctl[t * 3 + 2]};
        TerrainInputs<T> terrain;
        if (!req.normals.empty()) {
          terrain.normal = {nrm[t * 3], nrm[t * 3 + 1], nrm[t * 3 + 2]};
          for (int w = 0; w < kWheelCount; ++w) {
            terrain.ground_z[w] = x[kPz];
            terrain.wheel_normal[w] = terrain.normal;
          }
        } else if (req.terrain == nullptr) {
          terrain = TerrainInputs<T>::Flat(x[kPz]);
          for (int w = 0; w < kWheelCount; ++w) terrain.ground_z[w] = x[kPz];
        } else {
          const auto wheels = WheelQueryPoints(p, x, T(S(0)));
          for (int w = 0; w < kWheelCount; ++w) {
            wheels[w][0].store_aligned(wx[w]);
            wheels[w][1].store_aligned(wy[w]);
          }
          x[kPz].store_aligned(lane);
          for (int w = 0; w < kWheelCount; ++w)
            for (int l = 0; l < W; ++l) {
              TerrainView::Cell cell;
              if (QueryCell(*req.terrain, wx[w][l], wy[w][l], &cell)) {
                gz[w][l] = cell.z;
                gn[w][0][l] = cell.nx;
                gn[w][1][l] = cell.ny;
                gn[w][2][l] = cell.nz;
              } else {
                if (l < valid) ++unknown;
                gz[w][l] = lane[l];
                gn[w][0][l] = 0;
                gn[w][1][l] = 0;
                gn[w][2][l] = 1;
              }
            }
          // World-frame normals rotated by -yaw into the yaw-aligned body frame; eta = their mean.
          const T cy = math::cos(x[kYaw]), sy = math::sin(x[kYaw]);
          Vec3<T> mean{T(S(0)), T(S(0)), T(S(0))};
          for (int w = 0; w < kWheelCount; ++w) {
            const T nx = T::load_aligned(gn[w][0]), ny = T::load_aligned(gn[w][1]), nz = T::load_aligned(gn[w][2]);
            terrain.wheel_normal[w] = {cy * nx + sy * ny, cy * ny - sy * nx, nz};
            terrain.ground_z[w] = T::load_aligned(gz[w]);
            for (int a = 0; a < 3; ++a) mean[a] = mean[a] + terrain.wheel_normal[w][a];
          }
          const T norm = math::sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2]);
          for (int a = 0; a < 3; ++a) terrain.normal[a] = mean[a] / norm;
        }
        const learn::StepOutputs<T> out = learn::BeliefStep(spec, p, noise, policy, u, terrain, &x, &P);
        S* f = res.forces.data() + static_cast<std::size_t>(t) * 4 * N + n0;
        for (int k = 0; k < kForceSize; ++k)
          store(f + static_cast<std::size_t>(k) * N, spec.vehicle() ? out.forces[k] : T(S(0)));
        store_state(t + 1);
      }
    }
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

  static KernelTable Table() {
    KernelTable t;
    t.run_float = &Run<float>;
    t.run_double = &Run<double>;
    t.float_lanes = static_cast<int>(xsimd::batch<float, Arch>::size);
    t.double_lanes = static_cast<int>(xsimd::batch<double, Arch>::size);
    t.peak_gflops_one_thread = &PeakGflopsOneThread;
    return t;
  }
};

}  // namespace
}  // namespace beliefdrive::runtime::detail
