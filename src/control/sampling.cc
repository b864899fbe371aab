#include "beliefdrive/control/sampling.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <memory>
#include <numbers>
#include <stdexcept>
#include <utility>
#include <vector>

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/info.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "beliefdrive/math/rng.h"
#include "beliefdrive/runtime/belief_model.h"
#include "colored_kernel.h"
#include "kernel_choice.h"

namespace beliefdrive::control {

// Stream layout of one sample (key StreamSeed(seed, iteration, n)): the controls k = 0..U-1 in
// order, each drawing T standard normals z_0 .. z_{T-1} from P = ceil(T/2) stream-value pairs
// (2P values), so control k starts at stream value 2kP + 1 whatever the kind. Pair p gives both
// Box-Muller outputs in float (normal_kernel.h: half the transcendental calls of
// math::Rng::Normal, one sample per SIMD lane, on the ISA the sampler was made for; results are
// bit-identical for a seed on one machine, and agree across ISAs to float rounding). The samples
// are drawn in groups of one register's lanes (colored_kernel.h). The normals are used in order:
//   white:   e_0, ..., e_{T-1};
//   colored: Re X_0, then (Re X_j, Im X_j) for j = 1 .. ceil(T/2) - 1, then Re X_{T/2} for even T
//            (1 + 2 (ceil(T/2) - 1) + [T even] = T draws).

namespace {

/// Per thread: the noise engine of one ISA for one horizon (colored_kernel.h; its kissfft plan
/// keeps scratch space, so it is not shareable) and a group's buffers.
struct Workspace {
  std::unique_ptr<detail::LaneNoise> lanes;
  int lanes_horizon = 0;
  /// A group's noise [U][T][W], lane-major.
  std::vector<float> lane_noise;
  /// The stream keys and the mean rows of a group's lanes.
  std::vector<uint64_t> keys;
  std::vector<const float*> means;

  /// The engine for this horizon and the group buffers (resize() to the same size keeps the
  /// storage: no allocation once the horizon is stable).
  detail::LaneNoise& Lanes(detail::LaneNoiseFactory make, int horizon, int controls) {
    if (!lanes || lanes_horizon != horizon) {
      lanes = make(horizon);
      lanes_horizon = horizon;
    }
    const std::size_t width = static_cast<std::size_t>(lanes->width());
    lane_noise.resize(static_cast<std::size_t>(controls) * horizon * width);
    keys.resize(width);
    means.resize(width);
    return *lanes;
  }
};

}  // namespace

bool SamplingOptions::IsValid(std::string* error) const {
  auto fail = [&](std::string message) {
    if (error) *error = std::move(message);
    return false;
  };
  const std::size_t u = std_dev.size();
  if (u < 1) return fail("std_dev: must hold at least one control (it is empty)");
  const std::pair<const char*, const std::vector<double>*> others[] = {
      {"exponent", &exponent}, {"u_min", &u_min}, {"u_max", &u_max}};
  for (const auto& [name, values] : others)
    if (values->size() != u)
      return fail(fmt::format("{}: holds {} entries, std_dev holds {} (one per control)", name, values->size(), u));
  for (std::size_t k = 0; k < u; ++k) {
    if (!std::isfinite(std_dev[k]) || std_dev[k] < 0.0)
      return fail(fmt::format("std_dev[{}]: must be finite and >= 0, got {}", k, std_dev[k]));
    if (!std::isfinite(exponent[k]) || exponent[k] < 0.0)
      return fail(fmt::format("exponent[{}]: must be finite and >= 0, got {}", k, exponent[k]));
    if (!std::isfinite(u_min[k])) return fail(fmt::format("u_min[{}]: must be finite, got {}", k, u_min[k]));
    if (!std::isfinite(u_max[k])) return fail(fmt::format("u_max[{}]: must be finite, got {}", k, u_max[k]));
    if (u_min[k] > u_max[k])
      return fail(fmt::format("u_min[{}]: must be <= u_max[{}], got {} > {}", k, k, u_min[k], u_max[k]));
  }
  if (!std::isfinite(f_min)) return fail(fmt::format("f_min: must be finite, got {}", f_min));
  if (!(offset_decay >= 0.0 && offset_decay <= 1.0))
    return fail(fmt::format("offset_decay: must be in [0, 1], got {}", offset_decay));
  if (!(zero_mean_fraction >= 0.0 && zero_mean_fraction <= 1.0))
    return fail(fmt::format("zero_mean_fraction: must be in [0, 1], got {}", zero_mean_fraction));
  if (!(primitive_fraction >= 0.0 && primitive_fraction <= 1.0 - zero_mean_fraction + 1e-12))
    return fail(fmt::format("primitive_fraction: must be in [0, 1 - zero_mean_fraction = {}], got {}",
                            1.0 - zero_mean_fraction, primitive_fraction));
  if (!std::isfinite(primitive_below_speed) || primitive_below_speed < 0.0)
    return fail(fmt::format("primitive_below_speed: must be finite and >= 0, got {}", primitive_below_speed));
  for (std::size_t m = 0; m < primitives.size(); ++m) {
    if (primitives[m].size() != u)
      return fail(fmt::format("primitives[{}]: holds {} entries, one per control ({}) needed", m, primitives[m].size(), u));
    for (std::size_t k = 0; k < u; ++k)
      if (!(primitives[m][k] >= u_min[k] && primitives[m][k] <= u_max[k]))
        return fail(fmt::format("primitives[{}][{}]: must be within [u_min, u_max] = [{}, {}], got {}", m, k, u_min[k],
                                u_max[k], primitives[m][k]));
  }
  if (!std::isfinite(dt) || dt <= 0.0) return fail(fmt::format("dt: must be finite and > 0, got {}", dt));
  return true;
}

struct ControlSampler::Impl {
  /// Horizon the gains were built for (0: none yet).
  int horizon = 0;
  /// Per control k, for colored noise: the gain of each float of the half spectrum [2 (T/2 + 1)]
  /// (pairs Re X_0, Im X_0, Re X_1, Im X_1, ...), the power-law amplitude with the sqrt(2) of the
  /// real-only bins and the normalisation to unit variance folded in (Build), and 0 for the
  /// imaginary parts a real signal's spectrum lacks (X_0, and X_{T/2} for even T). Float
  /// m > 0 takes normal m - 1 and float 0 normal 0 (the stream layout above), so the spectrum is
  /// one elementwise product with the normals. unit_gain: unit variance (UnitNoise); sample_gain:
  /// times std_dev[k] (Sample). For white noise the gain is the one value [1].
  std::vector<std::vector<float>> unit_gain, sample_gain;
  /// The noise kernels of one ISA, and the samples per group (the lanes of that ISA's registers).
  detail::LaneNoiseFactory make_lanes;
  int group_width;
  explicit Impl(runtime::Isa isa)
      : make_lanes(detail::ChooseKernel(isa, detail::LaneNoiseSse2, detail::LaneNoiseAvx2, detail::LaneNoiseAvx512)),
        group_width(runtime::IsaFloatLanes(isa)) {}
  tbb::enumerable_thread_specific<Workspace> workspaces;
  std::vector<float> decay_pow;   ///< [T] decay^t of the offset removal (0 when off), per horizon
  /// Per horizon, in the output layout [T][U] and in float (so that every output lies within
  /// [float(u_min), float(u_max)]): the control limits, and the mean of the samples that do not
  /// follow the nominal: zeros (noise only) and one row per primitive (its constant command).
  std::vector<float> lo_row, hi_row, zero_row;
  std::vector<std::vector<float>> primitive_rows;
  std::unique_ptr<tbb::task_arena> arena;
  int arena_threads = 0;

  /// Builds the gains and the per-horizon rows for horizon T (only when T changes; allocates then).
  ///
  /// Bin j (f_j = j / (T dt)) has the power-law amplitude a_j = r_j^(-beta/2), r_j = max(1, f_j /
  /// f_lo), f_lo = f_min or 1/(T dt), r_0 = 1 (f = 0 is always raised); scaling all a_j by f_lo^(-beta/2)
  /// changes nothing after normalisation and keeps a_j <= 1 with a_0 = 1, so the sum below can
  /// neither overflow nor vanish. The real-only bins (f = 0 and, for even T, Nyquist) get X_j =
  /// sqrt(2) a_j z and the others a_j (z1 + i z2), so E|X_j|^2 = 2 a_j^2 for every j (the
  /// `colorednoise` convention). The unscaled inverse x_t = sum over the full Hermitian spectrum of
  /// X_j e^(2 pi i j t / T) then has, at every t, the variance 2 S with S = a_0^2 + 2 sum_interior
  /// a_j^2 + a_Nyq^2 (each bin counted as often as it occurs in the full spectrum). That is the
  /// python package's sqrt(2 S) / T for the 1/T-scaled inverse, with f = 0 and Nyquist weighted
  /// correctly; multiplying every X_j by 1 / sqrt(2 S) gives unit variance.
  void Build(const SamplingOptions& o, int T) {
    if (T == horizon) return;
    horizon = T;
    const int U = o.controls();
    unit_gain.assign(static_cast<std::size_t>(U), std::vector<float>(1, 1.0f));
    sample_gain.assign(static_cast<std::size_t>(U), {});
    const std::size_t step = static_cast<std::size_t>(T) * U;
    // The value of control (i mod U) of vector v, repeated over the horizon.
    auto row = [&](const std::vector<double>& v) {
      std::vector<float> r(step);
      for (std::size_t i = 0; i < step; ++i) r[i] = static_cast<float>(v[i % static_cast<std::size_t>(U)]);
      return r;
    };
    lo_row = row(o.u_min);
    hi_row = row(o.u_max);
    zero_row.assign(step, 0.0f);
    decay_pow.assign(static_cast<std::size_t>(T), 0.0f);
    if (o.remove_initial_offset) {
      double p = 1.0;
      for (int t = 0; t < T; ++t, p *= o.offset_decay) decay_pow[static_cast<std::size_t>(t)] = static_cast<float>(p);
    }
    primitive_rows.clear();
    for (const std::vector<double>& primitive : o.primitives) primitive_rows.push_back(row(primitive));
    color_pairs.clear();
    for (int k = 0; k < U; ++k) {
      if (!(o.std_dev[static_cast<std::size_t>(k)] > 0.0)) continue;
      if (!color_pairs.empty() && color_pairs.back().second < 0)
        color_pairs.back().second = k;
      else
        color_pairs.push_back({k, -1});
    }
    const int bins = T / 2 + 1;
    const bool even = T % 2 == 0;
    // T dt f_lo, so that f_j / f_lo = j / tf (exactly j for the default f_lo = 1 / (T dt)).
    const double tf = o.f_min > 0.0 ? static_cast<double>(T) * o.dt * o.f_min : 1.0;
    for (int k = 0; k < U; ++k) {
      const double sd = o.std_dev[static_cast<std::size_t>(k)];
      std::vector<float>& unit = unit_gain[static_cast<std::size_t>(k)];
      std::vector<float>& scaled = sample_gain[static_cast<std::size_t>(k)];
      if (o.kind != NoiseKind::kColored) {
        scaled.assign(1, static_cast<float>(sd));
        continue;
      }
      std::vector<double> a(static_cast<std::size_t>(bins));
      const double beta = o.exponent[static_cast<std::size_t>(k)];
      double sum = 0.0;
      for (int j = 0; j < bins; ++j) {
        const double r = j == 0 ? 1.0 : std::max(1.0, j / tf);
        a[static_cast<std::size_t>(j)] = std::pow(r, -0.5 * beta);
        const bool real_only = j == 0 || (even && j == T / 2);
        sum += (real_only ? 1.0 : 2.0) * a[static_cast<std::size_t>(j)] * a[static_cast<std::size_t>(j)];
      }
      const double c = 1.0 / std::sqrt(2.0 * sum);
      unit.assign(2 * static_cast<std::size_t>(bins), 0.0f);
      scaled.assign(2 * static_cast<std::size_t>(bins), 0.0f);
      for (int j = 0; j < bins; ++j) {
        const bool real_only = j == 0 || (even && j == T / 2);
        const double g = a[static_cast<std::size_t>(j)] * (real_only ? std::numbers::sqrt2 * c : c);
        for (int part = 0; part < (real_only ? 1 : 2); ++part) {
          unit[2 * static_cast<std::size_t>(j) + part] = static_cast<float>(g);
          scaled[2 * static_cast<std::size_t>(j) + part] = static_cast<float>(sd * g);
        }
      }
    }
  }

  /// The first stream value control k of a sample draws after (its draws start one further): each
  /// control takes 2 ceil(T/2) values (the layout above).
  static uint64_t StreamOffset(int T, int k) { return 2 * static_cast<uint64_t>((T + 1) / 2) * static_cast<uint64_t>(k); }

  /// White noise of every control for the W samples whose stream keys are in ws.keys, times
  /// `gains` (unit_gain or sample_gain: one value per control), into ws.lane_noise [U][T][W].
  void DrawWhite(const std::vector<std::vector<float>>& gains, int T, Workspace& ws) const {
    detail::LaneNoise& lanes = *ws.lanes;
    const std::size_t plane = static_cast<std::size_t>(T) * lanes.width();
    for (std::size_t k = 0; k < gains.size(); ++k)
      lanes.White(ws.keys.data(), StreamOffset(T, static_cast<int>(k)), gains[k][0], ws.lane_noise.data() + k * plane);
  }

  /// The controls' pairs for DrawColored (Build): the controls with std_dev > 0 in order, two per
  /// complex transform (second = -1 for an odd one out). A control with std_dev 0 is in none, so
  /// its samples get exactly zero noise, not its partner's rounding.
  std::vector<std::pair<int, int>> color_pairs;

  /// Colored noise of the controls in `pairs` for the W samples whose stream keys are in ws.keys,
  /// times `gains` (unit_gain or sample_gain), into ws.lane_noise [U][T][W]: one complex transform
  /// per pair (colored_kernel.h); the planes of the controls in no pair are zeroed.
  void DrawColored(const std::vector<std::pair<int, int>>& pairs, const std::vector<std::vector<float>>& gains, int T,
                   Workspace& ws) const {
    detail::LaneNoise& lanes = *ws.lanes;
    const std::size_t plane = static_cast<std::size_t>(T) * lanes.width();
    auto at = [&](int k) { return ws.lane_noise.data() + static_cast<std::size_t>(k) * plane; };
    for (int k = 0; k < static_cast<int>(gains.size()); ++k)
      if (std::none_of(pairs.begin(), pairs.end(), [k](const auto& p) { return p.first == k || p.second == k; }))
        std::fill(at(k), at(k) + plane, 0.0f);
    for (const auto& [a, b] : pairs) {
      const bool two = b >= 0;
      lanes.Colored(ws.keys.data(), StreamOffset(T, a), gains[static_cast<std::size_t>(a)].data(), at(a),
                    two ? StreamOffset(T, b) : 0, two ? gains[static_cast<std::size_t>(b)].data() : nullptr,
                    two ? at(b) : nullptr);
    }
  }

  /// An arena of min(threads, the machine's default concurrency) (more only oversubscribes, and
  /// TBB warns about it); made again only when that changes.
  tbb::task_arena& Arena(int threads) {
    threads = std::min(threads, tbb::info::default_concurrency());
    if (!arena || arena_threads != threads) {
      arena = std::make_unique<tbb::task_arena>(threads);
      arena_threads = threads;
    }
    return *arena;
  }
};

ControlSampler::ControlSampler(SamplingOptions options) : ControlSampler(std::move(options), runtime::Isa::kAuto) {}

ControlSampler::ControlSampler(SamplingOptions options, runtime::Isa isa) : options_(std::move(options)) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
  if (!runtime::IsaSupported(isa))
    throw std::invalid_argument(fmt::format("ControlSampler: this CPU cannot run the {} kernels", runtime::IsaName(isa)));
  impl_ = std::make_unique<Impl>(isa);
}

ControlSampler::~ControlSampler() = default;
ControlSampler::ControlSampler(ControlSampler&&) noexcept = default;
ControlSampler& ControlSampler::operator=(ControlSampler&&) noexcept = default;

int ControlSampler::ZeroMeanSamples(int samples) const {
  if (samples <= 1) return 0;
  // The 1e-9 absorbs the rounding of products such as 0.29 * 100 = 28.999999999999996.
  const double n = std::floor(options_.zero_mean_fraction * (samples - 1) + 1e-9);
  return std::clamp(static_cast<int>(n), 0, samples - 1);
}

int ControlSampler::PrimitiveSamples(int samples) const {
  if (samples <= 1 || options_.primitives.empty()) return 0;
  const double n = std::floor(options_.primitive_fraction * (samples - 1) + 1e-9);
  return std::clamp(static_cast<int>(n), 0, samples - 1 - ZeroMeanSamples(samples));
}

void ControlSampler::Sample(std::span<const float> nominal, int samples, int horizon, uint64_t seed, uint64_t iteration,
                            std::span<float> out, int threads, std::span<float> unclamped, bool primitives) {
  const int U = options_.controls();
  if (samples < 1 || horizon < 1)
    throw std::invalid_argument(
        fmt::format("ControlSampler::Sample: samples ({}) and horizon ({}) must be >= 1", samples, horizon));
  if (threads < 1)
    throw std::invalid_argument(fmt::format("ControlSampler::Sample: threads ({}) must be >= 1", threads));
  const std::size_t step = static_cast<std::size_t>(horizon) * U;  // values per sample
  if (nominal.size() != step)
    throw std::invalid_argument(
        fmt::format("ControlSampler::Sample: nominal holds {} values, [horizon {}][{}] needs {}", nominal.size(),
                    horizon, U, step));
  if (out.size() != step * static_cast<std::size_t>(samples))
    throw std::invalid_argument(
        fmt::format("ControlSampler::Sample: out holds {} values, [samples {}][horizon {}][{}] needs {}", out.size(),
                    samples, horizon, U, step * static_cast<std::size_t>(samples)));

  if (!unclamped.empty() && unclamped.size() != out.size())
    throw std::invalid_argument(fmt::format("ControlSampler::Sample: unclamped holds {} values, out {}",
                                            unclamped.size(), out.size()));
  Impl& impl = *impl_;
  impl.Build(options_, horizon);
  const SamplingOptions& o = options_;
  const int zero_mean = ZeroMeanSamples(samples);
  const int primitive_end = zero_mean + (primitives ? PrimitiveSamples(samples) : 0);  // primitive samples: (zero_mean, primitive_end]

  const std::vector<float>& decay_pow = impl.decay_pow;
  // The mean [T][U] of sample n >= 1: zeros for noise only, a primitive's constant command c_m
  // (file comment), else the nominal. A non-finite nominal entry stays non-finite in the samples
  // built on it (Finish does not clamp it), so the controller's check sees it.
  auto mean_row = [&](int n) -> const float* {
    if (n <= zero_mean) return impl.zero_row.data();
    if (n <= primitive_end)
      return impl.primitive_rows[static_cast<std::size_t>(n - zero_mean - 1) % o.primitives.size()].data();
    return nominal.data();
  };

  auto copy_nominal = [&] {
    std::copy(nominal.begin(), nominal.end(), out.begin());
    if (!unclamped.empty()) std::copy(nominal.begin(), nominal.end(), unclamped.begin());
  };
  // Groups g of W samples (gW .. gW + W - 1, fixed whatever the threads), one SIMD lane each; a
  // partial last group pads its lanes with its last sample's stream.
  const int W = impl.group_width;
  const bool colored = o.kind == NoiseKind::kColored;
  auto run = [&](int g0, int g1) {
    Workspace& ws = impl.workspaces.local();
    ws.Lanes(impl.make_lanes, horizon, U);
    for (int g = g0; g < g1; ++g) {
      const int n_begin = g * W, lanes = std::min(W, samples - n_begin);
      for (int l = 0; l < W; ++l)
        ws.keys[static_cast<std::size_t>(l)] =
            math::StreamSeed(seed, iteration, static_cast<uint64_t>(n_begin + std::min(l, lanes - 1)));
      if (colored)
        impl.DrawColored(impl.color_pairs, impl.sample_gain, horizon, ws);
      else
        impl.DrawWhite(impl.sample_gain, horizon, ws);
      // Sample 0's lane is computed with the nominal as its mean and then replaced by the nominal.
      bool shared = true;
      for (int l = 0; l < lanes; ++l) {
        ws.means[static_cast<std::size_t>(l)] = mean_row(std::max(n_begin + l, 1));
        shared = shared && ws.means[static_cast<std::size_t>(l)] == ws.means[0];
      }
      const std::size_t first = static_cast<std::size_t>(n_begin) * step;
      ws.lanes->Finish(ws.lane_noise.data(), U, ws.means.data(), shared, impl.lo_row.data(), impl.hi_row.data(),
                       decay_pow.data(), lanes, out.data() + first,
                       unclamped.empty() ? nullptr : unclamped.data() + first, step);
      if (n_begin == 0) copy_nominal();
    }
  };
  const int groups = (samples + W - 1) / W;
  if (threads == 1) {
    run(0, groups);
  } else {
    impl.Arena(threads).execute([&] {
      tbb::parallel_for(tbb::blocked_range<int>(0, groups),
                        [&](const tbb::blocked_range<int>& range) { run(range.begin(), range.end()); });
    });
  }
}

void ControlSampler::UnitNoise(int control, int horizon, uint64_t key, std::span<double> out) {
  if (control < 0 || control >= options_.controls())
    throw std::invalid_argument(
        fmt::format("ControlSampler::UnitNoise: control {} is not in [0, {})", control, options_.controls()));
  if (horizon < 1)
    throw std::invalid_argument(fmt::format("ControlSampler::UnitNoise: horizon ({}) must be >= 1", horizon));
  if (out.size() != static_cast<std::size_t>(horizon))
    throw std::invalid_argument(
        fmt::format("ControlSampler::UnitNoise: out holds {} values, the horizon is {}", out.size(), horizon));
  Impl& impl = *impl_;
  impl.Build(options_, horizon);
  Workspace& ws = impl.workspaces.local();
  detail::LaneNoise& lanes = ws.Lanes(impl.make_lanes, horizon, options_.controls());
  std::fill(ws.keys.begin(), ws.keys.end(), key);
  const float* e = ws.lane_noise.data() + static_cast<std::size_t>(control) * horizon * lanes.width();
  if (options_.kind != NoiseKind::kColored) {
    impl.DrawWhite(impl.unit_gain, horizon, ws);
  } else {
    // Every lane takes this stream, through Sample()'s pair of this control, so the values are
    // Sample()'s to the bit (before its std_dev); a control without noise alone.
    std::vector<std::pair<int, int>> pair = {{control, -1}};
    for (const auto& p : impl.color_pairs)
      if (p.first == control || p.second == control) pair = {p};
    impl.DrawColored(pair, impl.unit_gain, horizon, ws);
  }
  for (int t = 0; t < horizon; ++t) out[static_cast<std::size_t>(t)] = e[static_cast<std::size_t>(t) * lanes.width()];
}

}  // namespace beliefdrive::control
