#include "beliefdrive/runtime/belief_model.h"

#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <new>
#include <cmath>
#include <set>
#include <stdexcept>
#include <thread>

#include <sys/mman.h>

#include <fmt/format.h>
#include <tbb/blocked_range.h>
#include <tbb/info.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/math/flop_counter.h"
#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/runtime/benchmark.h"
#include "kernel_table.h"

namespace beliefdrive::runtime {

using learn::ModelConfig;
using learn::ModelFile;
using learn::NamedArray;
using learn::NetKind;

// ---------------------------------------------------------------------------------------------
// ISA

std::string_view IsaName(Isa isa) {
  switch (isa) {
    case Isa::kAuto: return "auto";
    case Isa::kSse2: return "sse2";
    case Isa::kAvx2: return "avx2";
    case Isa::kAvx512: return "avx512";
  }
  return "?";
}

Isa ParseIsa(std::string_view name) {
  for (Isa i : {Isa::kAuto, Isa::kSse2, Isa::kAvx2, Isa::kAvx512})
    if (IsaName(i) == name) return i;
  throw std::invalid_argument(fmt::format("unknown instruction set '{}' (auto, sse2, avx2, avx512)", name));
}

bool IsaSupported(Isa isa) {
  const auto a = xsimd::available_architectures();
  switch (isa) {
    case Isa::kAuto: return true;
    case Isa::kSse2: return a.sse2 != 0;
    case Isa::kAvx2: return a.fma3_avx2 != 0;
    // The AVX-512 kernels are compiled with -mavx512f/cd/dq/bw/vl (the Skylake-SP set; xsimd 8.1
    // does not report VL, which every CPU with BW has): an AVX-512F-only CPU (Xeon Phi) takes
    // the AVX2 kernels rather than an illegal instruction.
    case Isa::kAvx512: return a.avx512f != 0 && a.avx512cd != 0 && a.avx512dq != 0 && a.avx512bw != 0;
  }
  return false;
}

Isa BestIsa() {
  for (Isa i : {Isa::kAvx512, Isa::kAvx2, Isa::kSse2})
    if (IsaSupported(i)) return i;
  return Isa::kSse2;  // every x86-64 has SSE2
}

detail::KernelTable detail::KernelsFor(Isa isa) {
  switch (isa == Isa::kAuto ? BestIsa() : isa) {
    case Isa::kAvx512:
      return Avx512Kernels();
    case Isa::kAvx2:
      return Avx2Kernels();
    default:
      return Sse2Kernels();
  }
}

int IsaFloatLanes(Isa isa) { return detail::KernelsFor(isa).float_lanes; }

double MeasurePeakGflops(Isa isa, int threads) {
  const detail::KernelTable k = detail::KernelsFor(isa);
  std::vector<double> per(static_cast<std::size_t>(std::max(threads, 1)));
  std::vector<std::thread> pool;
  for (std::size_t t = 0; t < per.size(); ++t) pool.emplace_back([&per, t, &k] { per[t] = k.peak_gflops_one_thread(); });
  for (auto& th : pool) th.join();
  double sum = 0.0;
  for (double g : per) sum += g;
  return sum;
}

// ---------------------------------------------------------------------------------------------
// Buffers

namespace {
constexpr std::size_t kHugePage = std::size_t{2} << 20;
}

// Large buffers are mapped directly rather than taken from malloc: fresh 2 MiB-aligned anonymous
// memory, which transparent huge pages can back at the first touch whatever malloc's thresholds
// are. (The learn module raises glibc's mmap threshold to 32 MiB; buffers below it then came from
// the heap, already touched as 4 KiB pages, and rollouts ran ~3 % slower.)
void* AllocateHugePages(std::size_t bytes) {
  if (bytes < kHugePage) return ::operator new(bytes, std::align_val_t{64});  // a tile row per cache line
  const std::size_t rounded = (bytes + kHugePage - 1) / kHugePage * kHugePage;
  void* raw = mmap(nullptr, rounded + kHugePage, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (raw == MAP_FAILED) throw std::bad_alloc();
  const auto begin = reinterpret_cast<std::uintptr_t>(raw);
  const std::uintptr_t aligned = (begin + kHugePage - 1) / kHugePage * kHugePage;
  // Unmap the slack before and after the aligned range.
  if (aligned > begin) munmap(raw, aligned - begin);
  if (const std::size_t tail = begin + rounded + kHugePage - (aligned + rounded); tail > 0)
    munmap(reinterpret_cast<void*>(aligned + rounded), tail);
  void* p = reinterpret_cast<void*>(aligned);
  madvise(p, rounded, MADV_HUGEPAGE);  // advice only: without THP it stays 4 KiB pages
  return p;
}

void FreeHugePages(void* p, std::size_t bytes) noexcept {
  if (bytes < kHugePage) ::operator delete(p, std::align_val_t{64});
  else munmap(p, (bytes + kHugePage - 1) / kHugePage * kHugePage);
}

// ---------------------------------------------------------------------------------------------
// Loading

namespace {

/// Reads named arrays and records which were used, so unused arrays can be reported.
class ArrayReader {
 public:
  ArrayReader(const ModelFile& file, std::string source) : file_(file), source_(std::move(source)) {}

  const NamedArray* Find(const std::string& name) const { return file_.Find(name); }

  /// The array `name` with exactly `shape`.
  const NamedArray& Get(const std::string& name, const std::vector<int64_t>& shape) {
    const NamedArray* a = file_.Find(name);
    if (a == nullptr)
      throw io::InputError(source_, "arrays." + name, fmt::format("missing array (expected shape [{}])", fmt::join(shape, ", ")));
    if (a->shape != shape)
      throw io::InputError(source_, "arrays." + name,
                           fmt::format("shape [{}], expected [{}]", fmt::join(a->shape, ", "), fmt::join(shape, ", ")));
    used_.insert(name);
    return *a;
  }
  const std::string& source() const { return source_; }

  void CheckAllUsed() const {
    for (const auto& a : file_.arrays)
      if (!used_.count(a.name))
        throw io::InputError(source_, "arrays." + a.name, "array not used by this model config (wrong config or extra array)");
  }

 private:
  const ModelFile& file_;
  std::string source_;
  std::set<std::string> used_;
};

template <class S>
std::vector<S> Cast(const std::vector<double>& v) {
  return std::vector<S>(v.begin(), v.end());
}

/// A Linear stack "<prefix>.l<i>" from `in` to `out` (hidden widths read from the file).
Mlp<double> ReadMlpD(ArrayReader& r, const std::string& prefix, int in, int out) {
  Mlp<double> m;
  int prev = in;
  for (int i = 0;; ++i) {
    const std::string w = fmt::format("{}.l{}.weight", prefix, i);
    const NamedArray* a = r.Find(w);
    if (a == nullptr) break;
    if (a->shape.size() != 2 || a->shape[1] != prev || a->shape[0] < 1)
      throw io::InputError(r.source(), "arrays." + w, fmt::format("expected a [*, {}] matrix with at least one row", prev));
    DenseLayer<double> l;
    l.in = prev;
    l.out = static_cast<int>(a->shape[0]);
    l.weight = r.Get(w, {l.out, l.in}).values;
    l.bias = r.Get(fmt::format("{}.l{}.bias", prefix, i), {l.out}).values;
    l.Pack();
    prev = l.out;
    m.layers.push_back(std::move(l));
  }
  if (m.layers.empty()) throw io::InputError(r.source(), fmt::format("arrays.{}.l0.weight", prefix), "missing array");
  if (prev != out)
    throw io::InputError(r.source(), fmt::format("arrays.{}.l{}.weight", prefix, m.layers.size() - 1),
                         fmt::format("network has {} outputs, the config needs {}", prev, out));
  return m;
}

LstmCell<double> ReadLstmD(ArrayReader& r, const std::string& prefix, const std::string& suffix, int in, int hidden) {
  LstmCell<double> c;
  c.in = in;
  c.hidden = hidden;
  const auto& wi = r.Get(prefix + ".weight_ih" + suffix, {4 * hidden, in}).values;
  const auto& wh = r.Get(prefix + ".weight_hh" + suffix, {4 * hidden, hidden}).values;
  const auto& bi = r.Get(prefix + ".bias_ih" + suffix, {4 * hidden}).values;
  const auto& bh = r.Get(prefix + ".bias_hh" + suffix, {4 * hidden}).values;
  DenseLayer<double>& g = c.gates;
  g.in = in + hidden;
  g.out = 4 * hidden;
  for (int row = 0; row < 4 * hidden; ++row) {
    g.weight.insert(g.weight.end(), wi.begin() + row * in, wi.begin() + (row + 1) * in);
    g.weight.insert(g.weight.end(), wh.begin() + row * hidden, wh.begin() + (row + 1) * hidden);
    g.bias.push_back(bi[row] + bh[row]);
  }
  g.Pack();
  return c;
}

StepNet<double> ReadStepNet(ArrayReader& r, const std::string& prefix, NetKind kind, int in, int out,
                            const ModelConfig::Sizes& z) {
  StepNet<double> n;
  n.present = true;
  if (kind == NetKind::kFnn) {
    n.head = ReadMlpD(r, prefix + ".head", in, out);
    return n;
  }
  n.recurrent = true;
  n.cell = ReadLstmD(r, prefix + ".cell", "", in, z.predictor_hidden);
  n.head = ReadMlpD(r, prefix + ".head", in + z.predictor_hidden, out);
  return n;
}

template <class S>
Mlp<S> CastMlp(const Mlp<double>& m) {
  Mlp<S> o;
  for (const auto& l : m.layers) {
    o.layers.push_back({l.in, l.out, Cast<S>(l.weight), Cast<S>(l.bias), {}});
    o.layers.back().Pack();
  }
  return o;
}

template <class S>
StepNet<S> CastStepNet(const StepNet<double>& n) {
  StepNet<S> o;
  o.present = n.present;
  o.recurrent = n.recurrent;
  o.cell.in = n.cell.in;
  o.cell.hidden = n.cell.hidden;
  o.cell.gates = {n.cell.gates.in, n.cell.gates.out, Cast<S>(n.cell.gates.weight), Cast<S>(n.cell.gates.bias), {}};
  o.cell.gates.Pack();
  if (n.present) o.head = CastMlp<S>(n.head);
  return o;
}

template <class S>
CompiledNets<S> CastNets(const CompiledNets<double>& d) {
  CompiledNets<S> o;
  o.mean = CastStepNet<S>(d.mean);
  o.unc = CastStepNet<S>(d.unc);
  if (!d.engine.empty()) o.engine = CastMlp<S>(d.engine);
  if (!d.steer.empty()) o.steer = CastMlp<S>(d.steer);
  o.scratch = d.scratch;
  return o;
}

std::vector<double> ParamValues(const vehicle::Params<double>& p) {
  vehicle::Params<double> copy = p;
  std::vector<double> v;
  vehicle::ForEachParam(copy, [&](std::string_view, double& x) { v.push_back(x); });
  return v;
}

}  // namespace

template <>
const CompiledNets<double>& BeliefModel::nets<double>() const {
  return nets_d_;
}
template <>
const CompiledNets<float>& BeliefModel::nets<float>() const {
  return nets_f_;
}

BeliefModel BeliefModel::Load(const std::string& path) { return FromFile(learn::LoadModelFile(path), path); }

BeliefModel BeliefModel::FromFile(const ModelFile& file, const std::string& source) {
  const ModelConfig& c = file.config;
  std::string error;
  if (!c.IsValid(&error)) throw io::InputError(source, "config", error);
  if (!vehicle::ParamsValid(file.params, &error)) throw io::InputError(source, "params", error);
  BeliefModel m;
  m.file_ = std::make_shared<ModelFile>(file);
  m.spec_ = learn::MakeStepSpec(c);
  const learn::StepSpec& s = m.spec_;
  ArrayReader r(file, source);
  const int M = s.pi_count;

  // Noise constants: exp of the stored logs; constant q / Q' without an uncertainty network.
  auto& nz = m.noise_;
  nz.c_sigma.fill(0.0);
  nz.const_q.fill(0.0);
  nz.const_qprime.fill(0.0);
  for (auto& row : nz.c_kappa) row.fill(0.0);
  if (s.use_G) {
    const auto& v = r.Get("noise_log_c_sigma", {M}).values;
    for (int k = 0; k < M; ++k) nz.c_sigma[k] = std::exp(v[k]);
  }
  if (s.use_Qprime) {
    const auto& v = r.Get("noise_log_c_kappa", {learn::kPacked4}).values;
    for (std::size_t a = 0; a < 4; ++a)
      for (std::size_t b = a; b < 4; ++b) nz.c_kappa[a][b] = nz.c_kappa[b][a] = std::exp(v[belief::PackedIndex<4>(a, b)]);
  }
  if (c.architecture.uncertainty == NetKind::kNone) {
    if (s.use_G) {
      const auto& v = r.Get("noise_q", {M}).values;
      for (int k = 0; k < M; ++k) nz.const_q[k] = v[k];
    }
    if (s.use_Qprime) {
      const auto& v = r.Get("noise_qprime", {learn::kPacked4}).values;
      for (int k = 0; k < learn::kPacked4; ++k) nz.const_qprime[k] = v[k];
    }
  }
  if (r.Find(learn::kRollGainArray) != nullptr) nz.roll_gain = r.Get(learn::kRollGainArray, {1}).values[0];
  const int p0_size = c.init.p0_diagonal ? 4 : learn::kPacked4;
  if (c.init.p0 == learn::P0Mode::kMeta) r.Get("noise_meta_p0", {p0_size});

  // Networks (the torch module names of learn/hybrid_model.cc, docs/runtime.md).
  const auto& z = c.sizes;
  const int in = s.feature_count();
  CompiledNets<double>& n = m.nets_d_;
  if (s.combined) {
    n.mean = ReadStepNet(r, "mean", c.architecture.mean, in, s.mean_out + s.unc_out, z);
  } else {
    if (c.architecture.mean != NetKind::kNone && s.vehicle()) n.mean = ReadStepNet(r, "mean", c.architecture.mean, in, s.mean_out, z);
    else if (c.architecture.mean != NetKind::kNone) throw io::InputError(source, "architecture.mean", "constant velocity takes no mean network");
    if (c.architecture.uncertainty != NetKind::kNone) n.unc = ReadStepNet(r, "unc", c.architecture.uncertainty, in, s.unc_out, z);
  }
  if (c.HasDelayNetworks()) {
    if (c.delay.engine == learn::EngineDelay::kLearned) n.engine = ReadMlpD(r, "delay.engine", 3, 1);
    if (c.delay.steer == learn::SteerDelay::kLearned) n.steer = ReadMlpD(r, "delay.steer", 4, 1);
  }
  const bool has_init = c.HasInitNetwork();
  m.init_mean_ = has_init && c.architecture.mean == NetKind::kILstm;
  m.init_unc_ = has_init && !s.combined && c.architecture.uncertainty == NetKind::kILstm;
  const int H = z.predictor_hidden;
  const int p0_pred = c.init.p0 == learn::P0Mode::kPredicted ? p0_size : 0;
  const int init_out = (m.init_mean_ ? 2 * H : 0) + (m.init_unc_ ? 2 * H : 0) + p0_pred;
  m.init_offset_p0_ = (m.init_mean_ ? 2 * H : 0) + (m.init_unc_ ? 2 * H : 0);
  if (has_init && init_out > 0) {
    m.init_.present = true;
    m.init_.lstm = ReadLstmD(r, "init.lstm", "_l0", learn::kBaseFeatures, z.init_hidden);
    m.init_.head = ReadMlpD(r, "init.head", z.init_hidden, init_out);
    m.history_frames_ = static_cast<int>(std::llround(c.init.tau / c.dt));
  }
  r.CheckAllUsed();
  n.scratch = std::max({StepNetScratch(n.mean), StepNetScratch(n.unc), n.engine.empty() ? 0 : 2 * n.engine.max_width(),
                        n.steer.empty() ? 0 : 2 * n.steer.max_width()});
  m.nets_f_ = CastNets<float>(n);
  return m;
}

BeliefModel::InitialBelief BeliefModel::Initialize(std::span<const double> history, const vehicle::State<double>& x0,
                                                   const vehicle::Controls<double>& u0,
                                                   const vehicle::Vec3<double>& eta0) const {
  using namespace vehicle;
  const ModelConfig& c = config();
  constexpr int kCh = int{kStateSize} + int{kControlSize} + 3;  // learn's history channels
  if (history.size() != static_cast<std::size_t>(history_frames_) * kCh)
    throw std::invalid_argument(fmt::format("history has {} values; the model reads {} frames of {} channels",
                                            history.size(), history_frames_, kCh));
  const bool frozen_rpm = spec_.vehicle() && spec_.engine == learn::EngineDelay::kNone;
  const int H = c.sizes.predictor_hidden;
  InitialBelief b;
  b.h_mean.assign(mean_hidden(), 0.0);
  b.c_mean.assign(mean_hidden(), 0.0);
  b.h_unc.assign(unc_hidden(), 0.0);
  b.c_unc.assign(unc_hidden(), 0.0);
  std::vector<double> out;
  if (init_.present) {
    const int Hi = init_.lstm.hidden;
    std::vector<double> h(Hi, 0.0), cc(Hi, 0.0), gates(4 * Hi), scratch(2 * init_.head.max_width() + 1);
    std::vector<double> xh(learn::kBaseFeatures + Hi, 0.0);
    auto frame = [&](const State<double>& xs, const Controls<double>& us, const Vec3<double>& eta) {
      State<double> xf = xs;
      if (frozen_rpm) xf[kRpm] = c.delay.rpm_reference;
      const learn::StepFeatures<double> f = learn::BaseFeatures(xf, us, eta);
      std::copy(f.begin(), f.begin() + learn::kBaseFeatures, xh.begin());
      LstmStep(init_.lstm, xh.data(), h.data(), cc.data(), gates.data());
    };
    for (int k = 0; k < history_frames_; ++k) {
      const double* row = history.data() + static_cast<std::size_t>(k) * kCh;
      State<double> xs;
      Controls<double> us;
      Vec3<double> eta;
      std::copy(row, row + kStateSize, xs.begin());
      std::copy(row + kStateSize, row + kStateSize + kControlSize, us.begin());
      std::copy(row + kStateSize + kControlSize, row + kCh, eta.begin());
      frame(xs, us, eta);
    }
    frame(x0, u0, eta0);
    out.resize(static_cast<std::size_t>(init_.head.out()));
    MlpForward(init_.head, h.data(), out.data(), scratch.data());
    int off = 0;
    if (init_mean_) {
      std::copy(out.begin(), out.begin() + H, b.h_mean.begin());
      std::copy(out.begin() + H, out.begin() + 2 * H, b.c_mean.begin());
      off += 2 * H;
    }
    if (init_unc_) {
      std::copy(out.begin() + off, out.begin() + off + H, b.h_unc.begin());
      std::copy(out.begin() + off + H, out.begin() + off + 2 * H, b.c_unc.begin());
    }
  }
  std::array<double, learn::kPacked4> v{};
  switch (c.init.p0) {
    case learn::P0Mode::kFixed: b.P0 = learn::FixedP0(0.0, c.init.p0_fixed); break;
    case learn::P0Mode::kMeta: {
      const auto& a = file_->Find("noise_meta_p0")->values;
      std::copy(a.begin(), a.end(), v.begin());
      b.P0 = learn::LearnedP0(v, c.init.p0_diagonal, c.init.p0_fixed, c.init.p0_scale, 0.0);
      break;
    }
    case learn::P0Mode::kPredicted: {
      const int size = c.init.p0_diagonal ? 4 : learn::kPacked4;
      std::copy(out.begin() + init_offset_p0_, out.begin() + init_offset_p0_ + size, v.begin());
      b.P0 = learn::LearnedP0(v, c.init.p0_diagonal, c.init.p0_fixed, c.init.p0_scale, 0.0);
      break;
    }
  }
  return b;
}

// ---------------------------------------------------------------------------------------------
// Terrain

TerrainView::TerrainView(const terrain::GridMap& map) {
  namespace tl = terrain::layers;
  for (std::string_view l : {tl::kElevation, tl::kNormalX, tl::kNormalY, tl::kNormalZ})
    if (!map.Has(l)) throw std::invalid_argument(fmt::format("TerrainView: the map lacks the layer '{}'", l));
  size_x_ = map.size()(0);
  size_y_ = map.size()(1);
  resolution_ = map.resolution();
  top_x_ = map.position()(0) + 0.5 * map.length()(0);
  top_y_ = map.position()(1) + 0.5 * map.length()(1);
  const float* z = map.Get(tl::kElevation).data();
  const float* nx = map.Get(tl::kNormalX).data();
  const float* ny = map.Get(tl::kNormalY).data();
  const float* nz = map.Get(tl::kNormalZ).data();
  cells_.resize(static_cast<std::size_t>(size_x_) * size_y_);
  for (std::size_t k = 0; k < cells_.size(); ++k) cells_[k] = {z[k], nx[k], ny[k], nz[k]};
}

bool TerrainView::Query(double x, double y, Sample* out) const {
  const double tx = top_x_ - x, ty = top_y_ - y;
  if (!(tx >= 0.0 && tx < size_x_ * resolution_ && ty >= 0.0 && ty < size_y_ * resolution_)) return false;
  const double u = std::clamp(tx / resolution_ - 0.5, 0.0, static_cast<double>(size_x_ - 1));
  const double w = std::clamp(ty / resolution_ - 0.5, 0.0, static_cast<double>(size_y_ - 1));
  const int i0 = std::min(static_cast<int>(u), std::max(size_x_ - 2, 0));
  const int j0 = std::min(static_cast<int>(w), std::max(size_y_ - 2, 0));
  const int di = size_x_ > 1 ? 1 : 0, dj = size_y_ > 1 ? 1 : 0;
  const double a = u - i0, b = w - j0;
  const std::ptrdiff_t sx = size_x_;
  const Cell& c00 = cells_[i0 + j0 * sx];
  const Cell& c10 = cells_[i0 + di + j0 * sx];
  const Cell& c01 = cells_[i0 + (j0 + dj) * sx];
  const Cell& c11 = cells_[i0 + di + (j0 + dj) * sx];
  // The kernels evaluate this expression in the same order (rollout_kernel.h, QueryTerrain).
  auto blend = [&](float Cell::*f) {
    return (1 - a) * (1 - b) * double(c00.*f) + a * (1 - b) * double(c10.*f) + (1 - a) * b * double(c01.*f) +
           a * b * double(c11.*f);
  };
  const Sample r{blend(&Cell::z), blend(&Cell::nx), blend(&Cell::ny), blend(&Cell::nz)};
  if (!std::isfinite(r.z) || !std::isfinite(r.nx) || !std::isfinite(r.ny) || !std::isfinite(r.nz)) return false;
  *out = r;
  return true;
}

bool TerrainAt(const TerrainView* terrain, const vehicle::Params<double>& geometry, const vehicle::State<double>& x,
               vehicle::TerrainInputs<double>* out) {
  using namespace vehicle;
  *out = TerrainInputs<double>::Flat(0.0, x[kPz]);
  if (terrain == nullptr) return true;
  const auto wheels = WheelQueryPoints(geometry, x, 0.0);
  const double c = std::cos(x[kYaw]), s = std::sin(x[kYaw]);
  Vec3<double> mean{0.0, 0.0, 0.0};
  bool known = true;
  for (int w = 0; w < kWheelCount; ++w) {
    TerrainView::Sample cell{x[kPz], 0.0, 0.0, 1.0};
    if (!terrain->Query(wheels[w][0], wheels[w][1], &cell)) {
      known = false;
      cell = {0.0, 0.0, 0.0, 1.0};
      out->ground_z[w] = x[kPz];
    } else {
      out->ground_z[w] = cell.z;
    }
    out->wheel_normal[w] = {c * cell.nx + s * cell.ny, c * cell.ny - s * cell.nx, cell.nz};
    for (int a = 0; a < 3; ++a) mean[a] += out->wheel_normal[w][a];
  }
  const double norm = std::sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2]);
  for (int a = 0; a < 3; ++a) out->normal[a] = mean[a] / norm;
  return known;
}

// ---------------------------------------------------------------------------------------------
// Engine

struct RolloutEngine::Impl {
  explicit Impl(int threads) : arena(std::min(threads, tbb::info::default_concurrency())) {}  // more only oversubscribes
  tbb::task_arena arena;
  detail::KernelTable kernels;
  detail::CompiledStructure structure = detail::CompiledStructure::kGeneric;  ///< of float rollouts
  std::vector<double> param_values;
  /// One 64-byte-aligned scratch buffer and one unknown-terrain counter per arena slot.
  std::vector<std::vector<unsigned char>> scratch;
  std::vector<int64_t> unknown;
};

RolloutEngine::RolloutEngine(const BeliefModel& model, RolloutOptions options)
    : model_(model), options_(options), isa_(options.isa == Isa::kAuto ? BestIsa() : options.isa) {
  if (options_.threads < 1) throw std::invalid_argument("RolloutEngine: threads must be >= 1");
  if (!IsaSupported(isa_))
    throw std::invalid_argument(fmt::format("RolloutEngine: this CPU cannot run the {} kernel", IsaName(isa_)));
  impl_ = std::make_unique<Impl>(options_.threads);
  impl_->kernels = detail::KernelsFor(isa_);
  // The compiled structures are float AVX-512 kernels only (rollout_kernel.h, ArchKernel::Run).
  if (options_.compiled_structures && isa_ == Isa::kAvx512)
    impl_->structure = detail::CompiledStructureOf(model.spec());
  impl_->param_values = ParamValues(model.params());
  impl_->scratch.resize(static_cast<std::size_t>(options_.threads));
  impl_->unknown.resize(static_cast<std::size_t>(options_.threads));
}

RolloutEngine::~RolloutEngine() = default;

std::string RolloutEngine::float_kernel() const { return detail::CompiledStructureName(impl_->structure); }

std::vector<double> SteadyHistory(const BeliefModel& model, const vehicle::State<double>& x0,
                                  const vehicle::Controls<double>& u) {
  const int frames = model.history_frames();
  const double dt = model.config().dt;
  std::vector<double> h(static_cast<std::size_t>(frames) * 22, 0.0);
  const double c = std::cos(x0[vehicle::kYaw]), s = std::sin(x0[vehicle::kYaw]);
  for (int k = 0; k < frames; ++k) {
    double* row = h.data() + static_cast<std::size_t>(k) * 22;
    for (int i = 0; i < 16; ++i) row[i] = x0[i];
    const double back = x0[vehicle::kVx] * dt * (frames - k);  // [m] behind x0
    row[vehicle::kPx] = x0[vehicle::kPx] - back * c;
    row[vehicle::kPy] = x0[vehicle::kPy] - back * s;
    for (int i = 0; i < 3; ++i) row[16 + i] = u[i];
    row[21] = 1.0;  // normal z
  }
  return h;
}

void RolloutEngine::Rollout(const RolloutRequest<float>& request, RolloutResult<float>* result) {
  RolloutImpl(request, result);
}
void RolloutEngine::Rollout(const RolloutRequest<double>& request, RolloutResult<double>* result) {
  RolloutImpl(request, result);
}

template <class S>
void RolloutEngine::RolloutImpl(const RolloutRequest<S>& req, RolloutResult<S>* res) {
  using namespace vehicle;
  const int N = req.samples, T = req.horizon;
  if (N < 1 || T < 1) throw std::invalid_argument("Rollout: samples and horizon must be >= 1");
  if (req.controls.size() != static_cast<std::size_t>(N) * T * kControlSize)
    throw std::invalid_argument(fmt::format("Rollout: controls hold {} values, [samples {}][horizon {}][3] needs {}",
                                            req.controls.size(), N, T, static_cast<std::size_t>(N) * T * 3));
  if (!req.normals.empty() && req.normals.size() != req.controls.size())
    throw std::invalid_argument("Rollout: normals must be empty or [samples][horizon][3]");
  for (double v : req.x0)
    if (!std::isfinite(v)) throw std::invalid_argument("Rollout: x0 holds a non-finite value");
  for (double v : req.history)
    if (!std::isfinite(v)) throw std::invalid_argument("Rollout: the history holds a non-finite value");

  State<double> x0 = req.x0;
  if (model_.spec().vehicle() && model_.spec().engine == learn::EngineDelay::kNone)
    x0[kRpm] = model_.config().delay.rpm_reference;  // the log has no RPM: frozen (as in training)
  // The init network's t0 frame sees the terrain normal at x0.
  Vec3<double> eta0{0.0, 0.0, 1.0};
  if (!req.normals.empty()) {
    eta0 = {req.normals[0], req.normals[1], req.normals[2]};
  } else {
    TerrainInputs<double> t0;
    TerrainAt(req.terrain, model_.params(), x0, &t0);
    eta0 = t0.normal;
  }
  const BeliefModel::InitialBelief init = model_.Initialize(req.history, x0, req.init_control, eta0);

  res->samples = N;
  res->horizon = T;
  if (req.sink != nullptr) {
    if constexpr (!std::is_same_v<S, float>) throw std::invalid_argument("Rollout: a sink takes float rollouts only");
    if (req.sink->consume == nullptr) throw std::invalid_argument("Rollout: the sink has no consume function");
    res->mean.clear();
    res->cov.clear();
    res->forces.clear();
    res->wheel_forces.clear();
  } else {
    res->Resize(N, T, req.wheel_forces);
  }
  const detail::KernelTable& k = impl_->kernels;
  const int lanes = std::is_same_v<S, float> ? k.float_lanes : k.double_lanes;
  const int blocks = (N + lanes - 1) / lanes;
  const std::size_t bytes = detail::KernelScratchBytes(model_.nets<S>().scratch, T);
  for (auto& s : impl_->scratch)
    if (s.size() < bytes + 64) s.resize(bytes + 64);
  std::fill(impl_->unknown.begin(), impl_->unknown.end(), 0);
  auto run = [&](int b0, int b1) {
    const int slot = std::max(0, tbb::this_task_arena::current_thread_index());
    auto& buf = impl_->scratch[static_cast<std::size_t>(slot)];
    detail::KernelJob<S> job;
    job.model = &model_;
    job.request = &req;
    job.x0 = &x0;
    job.result = res;
    job.init = &init;
    job.param_values = impl_->param_values.data();
    const auto addr = reinterpret_cast<std::uintptr_t>(buf.data());
    job.scratch = buf.data() + ((64 - addr % 64) % 64);
    job.unknown_terrain_queries = &impl_->unknown[static_cast<std::size_t>(slot)];
    job.structure = impl_->structure;
    if constexpr (std::is_same_v<S, float>) k.run_float(job, b0, b1);
    else k.run_double(job, b0, b1);
  };
  if (options_.threads == 1) {
    run(0, blocks);
  } else {
    impl_->arena.execute([&] {
      tbb::parallel_for(tbb::blocked_range<int>(0, blocks, 1),
                        [&](const tbb::blocked_range<int>& range) { run(range.begin(), range.end()); },
                        tbb::simple_partitioner());
    });
  }
  res->unknown_terrain_queries = 0;
  for (int64_t u : impl_->unknown) res->unknown_terrain_queries += u;
}

template void RolloutEngine::RolloutImpl(const RolloutRequest<float>&, RolloutResult<float>*);
template void RolloutEngine::RolloutImpl(const RolloutRequest<double>&, RolloutResult<double>*);

// ---------------------------------------------------------------------------------------------
// Flop count

namespace {

struct CountedNets {
  const CompiledNets<double>* nets;
  const vehicle::FeedbackGains* gains;
  const vehicle::Params<math::Counted>* params;
  vehicle::ModelOptions options;
  std::vector<math::Counted> hm, cm, hu, cu, scratch;
  math::FlopCounts networks{}, jacobians{};

  /// Runs f and adds the flops it counted to *into.
  template <class F>
  static void Tally(math::FlopCounts* into, F&& f) {
    const math::FlopCounts before = math::CurrentFlopCounts();
    f();
    const math::FlopCounts after = math::CurrentFlopCounts();
    into->arithmetic += after.arithmetic - before.arithmetic;
    into->transcendentals += after.transcendentals - before.transcendentals;
  }

  template <class V>
  static std::vector<math::Counted> ToCounted(const std::vector<V>& v) {
    std::vector<math::Counted> o;
    for (const auto& x : v) o.emplace_back(static_cast<double>(x));
    return o;
  }
  void Mean(const learn::StepFeatures<math::Counted>& f, math::Counted* out) {
    Tally(&networks, [&] { StepNetForward(nets->mean, f.data(), hm.data(), cm.data(), out, scratch.data()); });
  }
  void Uncertainty(const learn::StepFeatures<math::Counted>& f, math::Counted* out) {
    Tally(&networks, [&] { StepNetForward(nets->unc, f.data(), hu.data(), cu.data(), out, scratch.data()); });
  }
  math::Counted Engine(const std::array<math::Counted, 3>& in) {
    math::Counted o;
    Tally(&networks, [&] { MlpForward(nets->engine, in.data(), &o, scratch.data()); });
    return o;
  }
  math::Counted Steer(const std::array<math::Counted, 4>& in) {
    math::Counted o;
    Tally(&networks, [&] { MlpForward(nets->steer, in.data(), &o, scratch.data()); });
    return o;
  }
  void Jacobians(const learn::StepSpec& spec, const vehicle::Params<math::Counted>& p,
                 const vehicle::State<math::Counted>& x, const vehicle::Controls<math::Counted>& u,
                 const vehicle::TerrainInputs<math::Counted>& terrain, const vehicle::LearnedTerms<math::Counted>& learned,
                 const vehicle::ForceModelTerms<math::Counted>& terms, belief::SquareMat<math::Counted, 4>* A,
                 std::array<std::array<math::Counted, learn::kMaxPi>, 4>* G) {
    Tally(&jacobians, [&] {
      learn::AnalyticBeliefJacobians(spec, p, x, u, terrain, learned, terms, A, G);
    });
  }
  void ClosedLoop(const vehicle::State<math::Counted>& x, const vehicle::StateTrig<math::Counted>& trig,
                  belief::SquareMat<math::Counted, 4>* A) {
    if (gains != nullptr) *A = vehicle::ClosedLoopA(*params, options, x, *A, *gains, trig);
  }
};

}  // namespace

namespace {

void CountStep(const BeliefModel& model, bool with_gains, StepFlops* total, StepFlops* networks, StepFlops* jacobians) {
  using namespace vehicle;
  using C = math::Counted;
  const Params<C> p = ParamsAs(model.params(), C(0.0));
  const learn::NoiseConstants<C> noise = learn::NoiseConstantsAs<C>(model.noise(), [](double v) { return C(v); });
  const FeedbackGains gains = FeedbackGains::SpeedAndSteer(1.0, 0.5, 1.0);
  CountedNets nets{&model.nets<double>(), with_gains ? &gains : nullptr, &p, model.spec().options, {}, {}, {}, {}, {}, {}, {}};
  nets.hm.assign(learn::kMaxPi, C(0.0));
  nets.cm = nets.hm;
  nets.hu = nets.hm;
  nets.cu = nets.hm;
  nets.scratch.assign(static_cast<std::size_t>(model.nets<double>().scratch) + 1, C(0.0));
  State<C> x;
  for (auto& v : x) v = C(0.0);
  x[kVx] = C(5.0);
  x[kRpm] = C(3000.0);
  Controls<C> u{C(0.3), C(0.0), C(0.1)};
  TerrainInputs<C> terrain = TerrainInputs<C>::Flat(C(0.0));
  belief::SquareMat<C, 4> P;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) P[r][c] = C(r == c ? 1e-3 : 0.0);
  math::CurrentFlopCounts() = {};
  learn::BeliefStep(model.spec(), p, noise, nets, u, terrain, &x, &P);
  const math::FlopCounts counts = math::CurrentFlopCounts();
  if (total != nullptr) *total = {counts.arithmetic, counts.transcendentals};
  if (networks != nullptr) *networks = {nets.networks.arithmetic, nets.networks.transcendentals};
  if (jacobians != nullptr) *jacobians = {nets.jacobians.arithmetic, nets.jacobians.transcendentals};
}

}  // namespace

StepFlops CountStepFlops(const BeliefModel& model, bool with_gains) {
  StepFlops total;
  CountStep(model, with_gains, &total, nullptr, nullptr);
  return total;
}

void CountStepFlopShares(const BeliefModel& model, bool with_gains, StepFlops* networks, StepFlops* jacobians) {
  CountStep(model, with_gains, nullptr, networks, jacobians);
}

}  // namespace beliefdrive::runtime
