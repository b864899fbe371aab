// The learned belief model evaluated without LibTorch for thousands of samples at once
// (DESIGN.md 1, 2.2, 2.3, 6a). The model/workspace split of Crocoddyl and MuJoCo:
//
//   BeliefModel   loaded once from a .bdm model file; immutable, shared by every thread
//   TerrainView   a perceived map packed for the rollout's queries; immutable, shared
//   RolloutEngine per caller: a TBB arena and one workspace per worker thread, allocated on the
//                 first call and reused (nothing allocates per call once the sizes are stable)
//
// One rollout takes N control sequences from one initial state x0 and its history, integrates the
// mean of every sample and propagates the covariance of x~ = (p_x, p_y, yaw, v_x) along it
// (learn_data/belief_step.h: the same step the LibTorch model trains), optionally with closed-loop
// gains K (A - B K E, which leaves the mean unchanged). The init network runs once per call on
// the history.
//
// Layouts: controls [N][T][3], sample-major input, u_t applied from step t to t + 1. Results in
// tiles of 16 samples, each tile's steps contiguous (RolloutResult):
//   mean      [tile][T+1][16][16]    mean states, mean(0) = x0
//   cov       [tile][T+1][10][16]    P over x~, packed upper triangle (belief::PackedIndex<4>)
//   forces    [tile][T][4][16]       F = F' + zeta_mu at each step (zero for constant velocity)
//
// SIMD: one sample block is one register (4, 8 or 16 floats); kernels exist for SSE2 (any x86-64),
// AVX2+FMA and AVX-512, compiled in separate translation units and chosen at run time from the CPU
// (Isa::kAuto), so the portable binary runs the widest the machine has. Threads take whole blocks;
// every block is computed the same way whatever the thread count, so results do not depend on it.
#pragma once

#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "beliefdrive/learn_data/belief_step.h"
#include "beliefdrive/learn_data/model_file.h"
#include "beliefdrive/runtime/network.h"
#include "beliefdrive/terrain/grid_map.h"
#include "beliefdrive/vehicle/jacobians.h"

namespace beliefdrive::runtime {

/// Instruction sets with a kernel.
enum class Isa { kAuto, kSse2, kAvx2, kAvx512 };
std::string_view IsaName(Isa isa);
/// "auto", "sse2", "avx2", "avx512". @throws std::invalid_argument naming the value.
Isa ParseIsa(std::string_view name);
/// The widest kernel this CPU can run.
Isa BestIsa();
/// True if the CPU can run `isa` (kAuto: always).
bool IsaSupported(Isa isa);
/// Floats per register (block size) of an ISA (kAuto: of BestIsa()).
int IsaFloatLanes(Isa isa);

/// The networks and constants of one model in one precision.
template <class S>
struct CompiledNets {
  StepNet<S> mean, unc;
  Mlp<S> engine, steer;  ///< zeta_e, zeta_delta networks (empty when not learned)
  int scratch = 0;       ///< lanes of network scratch per block
};

/// A model file compiled for evaluation. Immutable after construction; share it between threads.
class BeliefModel {
 public:
  /// @throws io::InputError naming the file for unreadable, truncated or corrupt files (checksum,
  ///         syntax), and naming the field for a config or array this runtime cannot evaluate.
  static BeliefModel Load(const std::string& path);
  /// @param source names the model in error messages.
  /// @throws io::InputError naming `source` and the field (missing, extra or misshapen arrays,
  ///         unsupported switches).
  static BeliefModel FromFile(const learn::ModelFile& file, const std::string& source);

  const learn::ModelFile& file() const { return *file_; }
  const learn::ModelConfig& config() const { return file_->config; }
  const learn::StepSpec& spec() const { return spec_; }
  const vehicle::Params<double>& params() const { return file_->params; }
  const learn::NoiseConstants<double>& noise() const { return noise_; }
  const InitNet<double>& init_net() const { return init_; }
  template <class S>
  const CompiledNets<S>& nets() const;
  /// History frames the init network reads: round(tau / dt) (0 without an init network).
  int history_frames() const { return history_frames_; }
  /// Recurrent widths of zeta_mu and zeta_Q (0 for FNN / none).
  int mean_hidden() const { return nets_d_.mean.hidden(); }
  int unc_hidden() const { return nets_d_.unc.hidden(); }

  /// Output of the init network for one history (double): h0 and c0 of zeta_mu / zeta_Q (zero where
  /// the net is not initialised) and P0.
  struct InitialBelief {
    std::vector<double> h_mean, c_mean, h_unc, c_unc;
    belief::SquareMat<double, 4> P0;
  };
  /// @param history  history_frames() frames of learn's history layout (16 states, 3 controls,
  ///                 3 normal; oldest first), row-major
  /// @param x0, u0, eta0  the frame at t0 (state, control applied at t0, terrain normal)
  /// @throws std::invalid_argument if history has the wrong size.
  InitialBelief Initialize(std::span<const double> history, const vehicle::State<double>& x0,
                           const vehicle::Controls<double>& u0, const vehicle::Vec3<double>& eta0) const;

 private:
  BeliefModel() = default;
  std::shared_ptr<const learn::ModelFile> file_;
  learn::StepSpec spec_;
  learn::NoiseConstants<double> noise_;
  InitNet<double> init_;
  CompiledNets<double> nets_d_;
  CompiledNets<float> nets_f_;
  int history_frames_ = 0;
  int init_offset_p0_ = 0;  ///< first P0 entry in the init output
  bool init_mean_ = false, init_unc_ = false;
};

/// Terrain layers (elevation, normal_vectors_x/y/z) of a map packed cell-interleaved for the
/// rollout: one 16-byte record per cell, so a bilinear stencil reads four records. Built once per
/// map update. Queries match terrain::LayerSampler::Interpolate (bilinear between cell centres,
/// clamped at the border); an unknown (NaN) or out-of-map query falls back to flat ground at the
/// body height with the normal straight up, as the simulator's sensors do, and is counted.
class TerrainView {
 public:
  /// @throws std::invalid_argument naming a missing layer.
  explicit TerrainView(const terrain::GridMap& map);
  struct Cell {
    float z, nx, ny, nz;
  };
  const Cell* cells() const { return cells_.data(); }
  int size_x() const { return size_x_; }
  int size_y() const { return size_y_; }
  double top_x() const { return top_x_; }
  double top_y() const { return top_y_; }
  double resolution() const { return resolution_; }
  /// Interpolated world-frame values at a point (double; the rollout kernels compute the same).
  struct Sample {
    double z, nx, ny, nz;
  };
  /// (z, nx, ny, nz) at (x, y) by bilinear interpolation; false (and *out untouched) if unknown or
  /// outside the map.
  bool Query(double x, double y, Sample* out) const;

 private:
  std::vector<Cell> cells_;  ///< column-major like the grid map: (i, j) at i + j * size_x
  int size_x_ = 0, size_y_ = 0;
  double top_x_ = 0.0, top_y_ = 0.0, resolution_ = 1.0;
};

/// What the vehicle sees of the terrain at a state: the simulator's sensor model (per-wheel
/// elevation and normals at the contact points, rotated into the yaw-aligned body frame, and their
/// normalised mean), for one state in double. `terrain` may be null (flat at p_z). Returns false if
/// a wheel fell back to flat ground.
bool TerrainAt(const TerrainView* terrain, const vehicle::Params<double>& geometry, const vehicle::State<double>& x,
               vehicle::TerrainInputs<double>* out);

/// A history for the init network (learn's 22-channel layout, oldest first) of the vehicle having
/// driven straight at x0's speed and heading up to x0 with control u on level ground (normal up):
/// what a controller uses before it has a logged history.
std::vector<double> SteadyHistory(const BeliefModel& model, const vehicle::State<double>& x0,
                                  const vehicle::Controls<double>& u);

/// Steps of one block of samples, handed to a RolloutSink while the rollout runs. Layout
/// [slot][component][lanes] (lane-minor, one SIMD register per row); lanes past `valid` repeat the
/// last sample. A consumer (the controller's cost, control/rzr.h) reads each step while it is in
/// cache, instead of a RolloutResult written to memory and read back.
struct BlockSteps {
  int n0 = 0;          ///< first sample of the block
  int valid = 0;       ///< real samples in it
  int lanes = 0;       ///< W: floats per row (the dispatched kernel's register width)
  int t_begin = 0;     ///< first new state t (>= 1); the states are t_begin - 1 .. t_end
  int t_end = 0;
  const float* mean = nullptr;          ///< [t_end - t_begin + 2][16][lanes]: slot k = state t_begin - 1 + k
  const float* cov = nullptr;           ///< [t_end - t_begin + 2][10][lanes]: packed P, slots as mean
  const float* forces = nullptr;        ///< [t_end - t_begin + 1][4][lanes]: slot k = step t_begin - 1 + k
  const float* wheel_forces = nullptr;  ///< [t_end - t_begin + 1][12][lanes] when requested, else null
};

/// A consumer of a float rollout's steps (RolloutRequest::sink). consume() is called from the
/// worker threads, for each block in order of its steps (at most kSinkChunkSteps steps a call),
/// blocks in parallel: it must only touch state of samples [n0, n0 + valid).
struct RolloutSink {
  void (*consume)(void* context, const BlockSteps& steps) = nullptr;
  void* context = nullptr;
};
inline constexpr int kSinkChunkSteps = 8;

/// One rollout's inputs.
template <class S>
struct RolloutRequest {
  vehicle::State<double> x0{};
  std::vector<double> history;          ///< BeliefModel::history_frames() x learn's 22 channels
  vehicle::Controls<double> init_control{};  ///< the control of the t0 frame the init network sees
  int samples = 0;
  int horizon = 0;
  std::span<const S> controls;          ///< [samples][horizon][3]
  const TerrainView* terrain = nullptr; ///< null: flat ground at the body height, normal up
  const vehicle::FeedbackGains* gains = nullptr;  ///< null: open loop
  /// Optional normals [samples][horizon][3] (yaw-aligned body frame) used instead of the map, with
  /// ground at the body height (the training-time terrain inputs; parity tests and replays).
  std::span<const S> normals;
  /// Also write the wheel-frame suspension forces of the mean at every step (the cost function's
  /// Force terms; RolloutResult::wheel_forces).
  bool wheel_forces = false;
  /// Float rollouts only: hand every step to this sink instead of writing the result's arrays
  /// (RolloutResult then holds samples, horizon and the unknown-terrain count, its arrays empty).
  const RolloutSink* sink = nullptr;
};

/// An allocator for the large rollout buffers: mapped directly (mmap), 2 MiB-aligned (so every tile
/// row starts a cache line) and marked for transparent huge pages (madvise), which keeps the TLB
/// out of the output stores. Small buffers use operator new.
template <class T>
struct HugePageAllocator {
  using value_type = T;
  HugePageAllocator() = default;
  template <class U>
  HugePageAllocator(const HugePageAllocator<U>&) noexcept {}
  T* allocate(std::size_t n);
  void deallocate(T* p, std::size_t n) noexcept;
  template <class U>
  bool operator==(const HugePageAllocator<U>&) const noexcept {
    return true;
  }
};
void* AllocateHugePages(std::size_t bytes);
void FreeHugePages(void* p, std::size_t bytes) noexcept;
template <class T>
T* HugePageAllocator<T>::allocate(std::size_t n) {
  return static_cast<T*>(AllocateHugePages(n * sizeof(T)));
}
template <class T>
void HugePageAllocator<T>::deallocate(T* p, std::size_t n) noexcept {
  FreeHugePages(p, n * sizeof(T));
}

template <class S>
using RolloutBuffer = std::vector<S, HugePageAllocator<S>>;

template <class S>
struct RolloutResult {
  /// Samples are stored in tiles of kTile lanes (one SIMD block of every dispatched width fits in
  /// a tile), and each tile holds all its steps contiguously, so a block's outputs go out as one
  /// sequential stream. (The earlier [t][component][N] rows, 4N bytes apart, cost 10 % of the
  /// rollout in store stalls: docs/performance.md, "2026-12-21: tiled rollout results".) The arrays, with
  /// N' = tiles() * kTile (the lanes past `samples` hold padding):
  ///   mean         [tile][t = 0..T][16][kTile]
  ///   cov          [tile][t = 0..T][10][kTile]   (belief::PackedIndex<4> rows)
  ///   forces       [tile][t = 0..T-1][4][kTile]
  ///   wheel_forces [tile][t = 0..T-1][12][kTile] when requested, else empty:
  ///     vehicle::ComputeWheelForces of the state at t on the terrain the step used, row k * 4 + w
  ///     for k = 0 up (F_w,u), 1 front (F_w,f), 2 side (F_w,s) and wheel w (vehicle::WheelIndex).
  /// Within a tile, component rows are kRow apart and steps kRow * components apart (MeanAt etc.
  /// point at component 0 of (t, n)).
  static constexpr int kTile = 16;
  static constexpr std::size_t kRow = kTile;
  static constexpr std::size_t kMeanStep = 16 * kRow, kCovStep = 10 * kRow, kWheelStep = 12 * kRow;

  int samples = 0, horizon = 0;
  RolloutBuffer<S> mean, cov, forces, wheel_forces;
  int64_t unknown_terrain_queries = 0;  ///< wheel queries that fell back to flat ground

  int tiles() const { return (samples + kTile - 1) / kTile; }
  /// Sets samples and horizon and sizes the arrays for them (zeros where they grow).
  void Resize(int n, int t, bool with_wheel_forces) {
    samples = n;
    horizon = t;
    const std::size_t lanes = static_cast<std::size_t>(tiles()) * kTile;
    mean.resize(lanes * static_cast<std::size_t>(t + 1) * 16);
    cov.resize(lanes * static_cast<std::size_t>(t + 1) * 10);
    forces.resize(lanes * static_cast<std::size_t>(t) * 4);
    wheel_forces.resize(with_wheel_forces ? lanes * static_cast<std::size_t>(t) * 12 : 0);
  }
  bool HasWheelForces() const {
    return !wheel_forces.empty() && wheel_forces.size() == static_cast<std::size_t>(tiles()) * kTile * horizon * 12;
  }

  /// Offset of component 0 of (t, n) in an array of `steps` steps of `components` rows.
  static std::size_t Offset(int steps, int components, int t, int n) {
    return (static_cast<std::size_t>(n / kTile) * steps + t) * components * kRow + static_cast<std::size_t>(n % kTile);
  }
  const S* MeanAt(int t, int n) const { return mean.data() + Offset(horizon + 1, 16, t, n); }
  const S* CovAt(int t, int n) const { return cov.data() + Offset(horizon + 1, 10, t, n); }
  const S* ForceAt(int t, int n) const { return forces.data() + Offset(horizon, 4, t, n); }
  const S* WheelForceAt(int t, int n) const { return wheel_forces.data() + Offset(horizon, 12, t, n); }
  S* MeanAt(int t, int n) { return mean.data() + Offset(horizon + 1, 16, t, n); }
  S* CovAt(int t, int n) { return cov.data() + Offset(horizon + 1, 10, t, n); }
  S* ForceAt(int t, int n) { return forces.data() + Offset(horizon, 4, t, n); }
  S* WheelForceAt(int t, int n) { return wheel_forces.data() + Offset(horizon, 12, t, n); }

  S Mean(int t, int state, int n) const { return MeanAt(t, n)[state * kRow]; }
  S Cov(int t, int r, int c, int n) const {
    const int lo = r < c ? r : c, hi = r < c ? c : r;
    return CovAt(t, n)[belief::PackedIndex<4>(lo, hi) * kRow];
  }
  S Force(int t, int k, int n) const { return ForceAt(t, n)[k * kRow]; }
  /// kind: 0 up, 1 front, 2 side; wheel: vehicle::WheelIndex.
  S WheelForce(int t, int kind, int wheel, int n) const { return WheelForceAt(t, n)[(kind * 4 + wheel) * kRow]; }
};

struct RolloutOptions {
  int threads = 1;     ///< worker threads (TBB arena)
  Isa isa = Isa::kAuto;
  /// Float rollouts of the shipped structures (bline, bline+) on AVX-512 run kernels compiled for
  /// that structure (the same step, the spec folded at compile time: docs/runtime.md, "Compiled
  /// structures"); false runs the generic kernel for every model, the reference the tests hold
  /// them to.
  bool compiled_structures = true;
};

/// Runs rollouts of one model. Not thread-safe itself (one engine per calling thread); the model
/// and terrain are shared read-only.
class RolloutEngine {
 public:
  /// @throws std::invalid_argument for threads < 1 or an ISA the CPU lacks.
  RolloutEngine(const BeliefModel& model, RolloutOptions options = {});
  ~RolloutEngine();
  RolloutEngine(const RolloutEngine&) = delete;
  RolloutEngine& operator=(const RolloutEngine&) = delete;

  Isa isa() const { return isa_; }
  int threads() const { return options_.threads; }
  /// The kernel float rollouts of this model run: "bline" or "bline_plus" (a compiled structure,
  /// AVX-512 only) or "generic". Double rollouts always run the generic kernel.
  std::string float_kernel() const;

  /// @throws std::invalid_argument for sizes that disagree (controls, history, normals) or
  ///         non-finite x0 / history. Non-finite controls propagate as NaN into that sample only.
  void Rollout(const RolloutRequest<float>& request, RolloutResult<float>* result);
  void Rollout(const RolloutRequest<double>& request, RolloutResult<double>* result);

 private:
  template <class S>
  void RolloutImpl(const RolloutRequest<S>& request, RolloutResult<S>* result);
  struct Impl;
  const BeliefModel& model_;
  RolloutOptions options_;
  Isa isa_;
  std::unique_ptr<Impl> impl_;
};

/// Floating-point operations of one sample-step of this model (arithmetic and transcendental calls,
/// counted by evaluating the same step on math::Counted), without terrain queries.
struct StepFlops {
  uint64_t arithmetic = 0;
  uint64_t transcendentals = 0;
};
StepFlops CountStepFlops(const BeliefModel& model, bool with_gains);

/// FP32 FMA peak of `threads` threads running the given ISA's widest FMA [GFLOP/s] (2 flops per
/// lane per FMA; SSE2 has no FMA: a multiply and an add).
double MeasurePeakGflops(Isa isa, int threads);

}  // namespace beliefdrive::runtime
