// Runtime tests without LibTorch: the network evaluator against plain double loops, the SIMD
// rollout against a one-sample double reference through the same belief step, every ISA and
// thread count against each other, closed-loop gains, terrain coupling and load errors.
// Parity with the LibTorch model is in src/learn/runtime_parity_test.cc.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "beliefdrive/io/error.h"
#include "beliefdrive/math/rng.h"
#include "beliefdrive/runtime/belief_model.h"
#include "beliefdrive/runtime/benchmark.h"
#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"
#include "kernel_table.h"

namespace beliefdrive::runtime {
namespace {

namespace fs = std::filesystem;
using namespace vehicle;

std::string ModelPath(const std::string& name) { return std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/" + name; }

fs::path UniqueTempDir() {
  std::string tmpl = (fs::temp_directory_path() / "runtime_test_XXXXXX").string();
  char* made = mkdtemp(tmpl.data());
  EXPECT_NE(made, nullptr);
  return fs::path(tmpl);
}

// ---- networks ----------------------------------------------------------------------------------

DenseLayer<float> RandomLayer(int in, int out, math::Rng& rng) {
  auto d = [](math::Rng& r) { return static_cast<float>(r.Uniform(-1.0, 1.0)); };
  DenseLayer<float> l;
  l.in = in;
  l.out = out;
  for (int k = 0; k < in * out; ++k) l.weight.push_back(d(rng));
  for (int k = 0; k < out; ++k) l.bias.push_back(d(rng));
  l.Pack();
  return l;
}

TEST(Network, BatchTanhAndSigmoidMatchDoubleReferenceOverTheWholeRange) {
  // The float batches use the 7/6 rational (math/scalar.h: tanh, and the logistic as
  // 1/2 + tanh(x/2)/2); against std::tanh and the logistic in double on a dense grid through the
  // clamps (|x| = 6.9 and 13.8) and beyond, as each ISA's kernels compile them (the AVX-512 clamp
  // is one vrangeps).
  constexpr int kCount = 40000;  // a multiple of every width
  std::vector<float> in(kCount), tanh_out(kCount), sig_out(kCount);
  for (int k = 0; k < kCount; ++k) in[k] = -20.0f + 40.0f * static_cast<float>(k) / kCount;
  for (Isa isa : {Isa::kSse2, Isa::kAvx2, Isa::kAvx512}) {
    if (!IsaSupported(isa)) continue;
    const detail::KernelTable kernels = detail::KernelsFor(isa);
    kernels.activations(in.data(), kCount, tanh_out.data(), sig_out.data());
    double worst_tanh = 0.0, worst_sig = 0.0, worst_sig_tail = 0.0;
    for (int k = 0; k < kCount; ++k) {
      const double x = in[k], sig = 1.0 / (1.0 + std::exp(-x));
      worst_tanh = std::max(worst_tanh, std::abs(tanh_out[k] - std::tanh(x)));
      worst_sig = std::max(worst_sig, std::abs(sig_out[k] - sig));
      if (x < -9.0) worst_sig_tail = std::max(worst_sig_tail, static_cast<double>(sig_out[k]));
      ASSERT_LT(std::abs(tanh_out[k]), 1.0f) << IsaName(isa) << " " << x;
      ASSERT_GE(sig_out[k], 0.0f) << IsaName(isa) << " " << x;
      ASSERT_LE(sig_out[k], 1.0f) << IsaName(isa) << " " << x;
    }
    EXPECT_LT(worst_tanh, 1.3e-6) << IsaName(isa);
    EXPECT_LT(worst_sig, 7e-7) << IsaName(isa);
    // Below -9 the sigmoid is the clamped rational, not exp(x): tiny in absolute terms (what a gate
    // that scales a bounded cell state sees), its relative accuracy given up.
    EXPECT_LT(worst_sig_tail, 1.3e-4) << IsaName(isa);
    // Odd symmetry (signed zeros too), the relative accuracy of tiny inputs, and NaN and the
    // infinities through the clamp.
    const int W = kernels.float_lanes;
    std::vector<float> tiny(W), pos(W), neg(W), sig(W);
    for (int l = 0; l < W; ++l) tiny[l] = 1e-5f * static_cast<float>(l + 1);
    kernels.activations(tiny.data(), W, pos.data(), sig.data());
    for (float& v : tiny) v = -v;
    kernels.activations(tiny.data(), W, neg.data(), sig.data());
    for (int l = 0; l < W; ++l) {
      EXPECT_EQ(pos[l], -neg[l]) << IsaName(isa);
      EXPECT_NEAR(pos[l], -tiny[l], 2e-7 * -tiny[l]) << IsaName(isa);
    }
    std::vector<float> special(W, 0.5f);
    special[0] = std::numeric_limits<float>::quiet_NaN();
    special[1] = std::numeric_limits<float>::infinity();
    special[2] = -std::numeric_limits<float>::infinity();
    special[3] = -0.0f;
    kernels.activations(special.data(), W, pos.data(), sig.data());
    EXPECT_TRUE(std::isnan(pos[0]) && std::isnan(sig[0])) << IsaName(isa);
    EXPECT_GT(pos[1], 0.99999f) << IsaName(isa);
    EXPECT_LT(pos[1], 1.0f) << IsaName(isa);
    EXPECT_EQ(pos[2], -pos[1]) << IsaName(isa);
    EXPECT_TRUE(pos[3] == 0.0f && std::signbit(pos[3])) << IsaName(isa);
    EXPECT_NEAR(sig[1], 1.0f, 1e-6) << IsaName(isa);
    EXPECT_NEAR(sig[2], 0.0f, 1e-6) << IsaName(isa);
  }
}

TEST(Network, DenseMlpAndLstmMatchPlainDoubleLoops) {
  math::Rng rng(7);
  auto d = [](math::Rng& r) { return static_cast<float>(r.Uniform(-1.0, 1.0)); };
  using B = xsimd::batch<float>;
  constexpr int W = static_cast<int>(B::size);
  Mlp<float> mlp;
  mlp.layers = {RandomLayer(17, 20, rng), RandomLayer(20, 11, rng), RandomLayer(11, 4, rng)};
  LstmCell<float> cell;
  cell.in = 17;
  cell.hidden = 4;
  cell.gates = RandomLayer(21, 16, rng);  // [W_ih | W_hh]
  // Inputs per lane.
  std::vector<std::array<float, 17>> x(W);
  std::vector<std::array<float, 4>> h0(W), c0(W);
  for (int l = 0; l < W; ++l) {
    for (auto& v : x[l]) v = d(rng);
    for (auto& v : h0[l]) v = d(rng);
    for (auto& v : c0[l]) v = d(rng);
  }
  std::array<B, 17> xb;
  std::array<B, 4> hb, cb;
  alignas(64) float lane[W];
  for (int i = 0; i < 17; ++i) {
    for (int l = 0; l < W; ++l) lane[l] = x[l][i];
    xb[i] = B::load_aligned(lane);
  }
  for (int i = 0; i < 4; ++i) {
    for (int l = 0; l < W; ++l) lane[l] = h0[l][i];
    hb[i] = B::load_aligned(lane);
    for (int l = 0; l < W; ++l) lane[l] = c0[l][i];
    cb[i] = B::load_aligned(lane);
  }
  std::vector<B> scratch(64);
  std::array<B, 4> out;
  MlpForward(mlp, xb.data(), out.data(), scratch.data());
  std::vector<B> gates(16);
  std::array<B, 21> xh;
  for (int i = 0; i < 17; ++i) xh[i] = xb[i];
  for (int i = 0; i < 4; ++i) xh[17 + i] = hb[i];
  LstmStep(cell, xh.data(), hb.data(), cb.data(), gates.data());

  for (int l = 0; l < W; ++l) {
    // Reference MLP in double.
    std::vector<double> cur(x[l].begin(), x[l].end());
    for (std::size_t k = 0; k < mlp.layers.size(); ++k) {
      const auto& L = mlp.layers[k];
      std::vector<double> nxt(L.out);
      for (int o = 0; o < L.out; ++o) {
        double s = L.bias[o];
        for (int i = 0; i < L.in; ++i) s += double(L.weight[o * L.in + i]) * cur[i];
        nxt[o] = k + 1 < mlp.layers.size() ? std::tanh(s) : s;
      }
      cur = nxt;
    }
    for (int o = 0; o < 4; ++o) EXPECT_NEAR(out[o].get(l), cur[o], 2e-5) << "lane " << l << " output " << o;
    // Reference LSTM cell (gate order i, f, g, o).
    auto sig = [](double v) { return 1.0 / (1.0 + std::exp(-v)); };
    std::array<double, 16> g{};
    for (int r = 0; r < 16; ++r) {
      double s = cell.gates.bias[r];
      for (int i = 0; i < 17; ++i) s += double(cell.gates.weight[r * 21 + i]) * x[l][i];
      for (int i = 0; i < 4; ++i) s += double(cell.gates.weight[r * 21 + 17 + i]) * h0[l][i];
      g[r] = s;
    }
    for (int k = 0; k < 4; ++k) {
      const double c = sig(g[4 + k]) * c0[l][k] + sig(g[k]) * std::tanh(g[8 + k]);
      const double h = sig(g[12 + k]) * std::tanh(c);
      EXPECT_NEAR(cb[k].get(l), c, 2e-5);
      EXPECT_NEAR(hb[k].get(l), h, 2e-5);
      EXPECT_EQ(xh[17 + k].get(l), hb[k].get(l));  // the new h is written back for the head
    }
  }
}

// ---- a one-sample double reference through the same belief step ----------------------------------

struct ScalarNets {
  const CompiledNets<double>* nets;
  const FeedbackGains* gains;
  const Params<double>* params;
  ModelOptions options;
  std::vector<double> hm, cm, hu, cu, scratch;
  void Mean(const learn::StepFeatures<double>& f, double* out) {
    StepNetForward(nets->mean, f.data(), hm.data(), cm.data(), out, scratch.data());
  }
  void Uncertainty(const learn::StepFeatures<double>& f, double* out) {
    StepNetForward(nets->unc, f.data(), hu.data(), cu.data(), out, scratch.data());
  }
  double Engine(const std::array<double, 3>& in) {
    double o;
    MlpForward(nets->engine, in.data(), &o, scratch.data());
    return o;
  }
  double Steer(const std::array<double, 4>& in) {
    double o;
    MlpForward(nets->steer, in.data(), &o, scratch.data());
    return o;
  }
  void Jacobians(const learn::StepSpec& spec, const Params<double>& p, const State<double>& x, const Controls<double>& u,
                 const TerrainInputs<double>& terrain, const LearnedTerms<double>& learned,
                 const ForceModelTerms<double>&, belief::SquareMat<double, 4>* A,
                 std::array<std::array<double, learn::kMaxPi>, 4>* G) {
    // The dual numbers from scratch, not the step's force-model terms: an independent reference.
    learn::DualBeliefJacobians<learn::kMaxPi>(spec, p, x, u, terrain, learned, A, G);
  }
  void ClosedLoop(const State<double>& x, const StateTrig<double>&, belief::SquareMat<double, 4>* A) {
    if (gains != nullptr) *A = ClosedLoopA(*params, options, x, *A, *gains);
  }
};

/// Sample n of a request, stepped in double with TerrainAt for the terrain: mean [T+1][16], cov [T+1][10].
void ReferenceRollout(const BeliefModel& model, const RolloutRequest<double>& req, int n, std::vector<double>* mean,
                      std::vector<double>* cov) {
  const BeliefModel::InitialBelief init = [&] {
    TerrainInputs<double> t0;
    TerrainAt(req.terrain, model.params(), req.x0, &t0);
    return model.Initialize(req.history, req.x0, req.init_control, t0.normal);
  }();
  ScalarNets nets{&model.nets<double>(), req.gains, &model.params(), model.spec().options, init.h_mean, init.c_mean,
                  init.h_unc, init.c_unc, std::vector<double>(model.nets<double>().scratch + 1)};
  learn::NoiseConstants<double> noise = model.noise();
  State<double> x = req.x0;
  belief::SquareMat<double, 4> P = init.P0;
  auto push = [&] {
    mean->insert(mean->end(), x.begin(), x.end());
    for (int r = 0; r < 4; ++r)
      for (int c = r; c < 4; ++c) cov->push_back(P[r][c]);
  };
  push();
  for (int t = 0; t < req.horizon; ++t) {
    const double* u = req.controls.data() + (static_cast<std::size_t>(n) * req.horizon + t) * 3;
    TerrainInputs<double> terrain;
    TerrainAt(req.terrain, model.params(), x, &terrain);
    learn::BeliefStep(model.spec(), model.params(), noise, nets, Controls<double>{u[0], u[1], u[2]}, terrain, &x, &P);
    push();
  }
}

/// Benchmark controls (a seeded random walk per channel) as S.
template <class S>
std::vector<S> RandomControls(int N, int T, uint64_t seed) {
  const std::vector<double> u = RandomWalkControls(N, T, seed);
  return std::vector<S>(u.begin(), u.end());
}

State<double> MovingState() {
  State<double> x{};
  x[kVx] = 6.0;
  x[kRpm] = 3200.0;
  x[kYaw] = 0.3;
  return x;
}

/// A hilly map: elevation 0.5 sin(x / 7) cos(y / 9) with normals from the elevation.
terrain::GridMap HillMap() {
  terrain::GridMap map("world", Eigen::Vector2d(20.0, 0.0), Eigen::Vector2d(80.0, 60.0), 0.25);
  map.AddFromPosition(terrain::layers::kElevation,
                      [](const Eigen::Vector2d& p) { return 0.5 * std::sin(p.x() / 7.0) * std::cos(p.y() / 9.0); });
  terrain::ComputeNormals(map, {});
  return map;
}

template <class S>
RolloutRequest<S> MakeRequest(const BeliefModel& model, const std::vector<S>& controls, int N, int T) {
  RolloutRequest<S> r;
  r.x0 = MovingState();
  r.history.assign(static_cast<std::size_t>(model.history_frames()) * 22, 0.0);
  for (int k = 0; k < model.history_frames(); ++k) {
    double* row = r.history.data() + k * 22;
    for (int s = 0; s < 16; ++s) row[s] = r.x0[s];
    row[kPx] = r.x0[kPx] - 6.0 * 0.02 * (model.history_frames() - k);
    row[16] = 0.4;
    row[21] = 1.0;
  }
  r.init_control = {0.4, 0.0, 0.0};
  r.samples = N;
  r.horizon = T;
  r.controls = controls;
  return r;
}

/// max |a - b| / max |b| over each component of the mean (components 16) or the packed covariance
/// (10), over every step and real sample (not the tiles' padding lanes); the worst component.
template <class A, class B>
double MaxScaledDifference(const A& a, const B& b, int components) {
  std::vector<double> scale(components, 1e-12), diff(components, 0.0);
  for (int t = 0; t <= b.horizon; ++t)
    for (int n = 0; n < b.samples; ++n) {
      const auto* pa = components == 16 ? a.MeanAt(t, n) : a.CovAt(t, n);
      const auto* pb = components == 16 ? b.MeanAt(t, n) : b.CovAt(t, n);
      for (int c = 0; c < components; ++c) {
        const double vb = pb[c * b.kRow], va = pa[c * a.kRow];
        scale[c] = std::max(scale[c], std::abs(vb));
        diff[c] = std::max(diff[c], std::abs(va - vb));
      }
    }
  double worst = 0.0;
  for (int c = 0; c < components; ++c) worst = std::max(worst, diff[c] / scale[c]);
  return worst;
}

class RolloutModels : public ::testing::TestWithParam<std::string> {};

TEST_P(RolloutModels, SimdKernelMatchesTheDoubleReferenceOnAHillMap) {
  const BeliefModel model = BeliefModel::Load(ModelPath(GetParam()));
  const terrain::GridMap map = HillMap();
  const TerrainView view(map);
  const int N = 37, T = 120;  // N not a multiple of any register width: padding lanes are exercised
  const std::vector<double> ud = RandomControls<double>(N, T, 3);
  RolloutRequest<double> rd = MakeRequest(model, ud, N, T);
  rd.terrain = &view;
  RolloutEngine engine(model);
  RolloutResult<double> res;
  engine.Rollout(rd, &res);
  EXPECT_EQ(res.unknown_terrain_queries, 0);
  for (int n : {0, 17, N - 1}) {
    std::vector<double> mean, cov;
    ReferenceRollout(model, rd, n, &mean, &cov);
    for (int t = 0; t <= T; ++t) {
      for (int k = 0; k < 16; ++k)
        ASSERT_NEAR(res.Mean(t, k, n), mean[t * 16 + k], 1e-9 * (1.0 + std::abs(mean[t * 16 + k])))
            << "t " << t << " state " << kStateNames[k] << " sample " << n;
      int idx = 0;
      for (int r = 0; r < 4; ++r)
        for (int c = r; c < 4; ++c, ++idx)
          ASSERT_NEAR(res.Cov(t, r, c, n), cov[t * 10 + idx], 1e-9 * (1e-6 + std::abs(cov[t * 10 + idx])))
              << "t " << t << " P(" << r << "," << c << ") sample " << n;
    }
  }
  // Float within 1e-4 relative of double.
  const std::vector<float> uf(ud.begin(), ud.end());
  RolloutRequest<float> rf = MakeRequest(model, uf, N, T);
  rf.terrain = &view;
  RolloutResult<float> resf;
  engine.Rollout(rf, &resf);
  double worst = 0.0;
  for (int t = 0; t <= T; ++t)
    for (int n = 0; n < N; ++n) {
      for (int k : {kPx, kPy, kYaw, kVx, kVy}) {
        const double ref = res.Mean(t, k, n);
        worst = std::max(worst, std::abs(resf.Mean(t, k, n) - ref) / (1.0 + std::abs(ref)));
      }
      for (int r = 0; r < 4; ++r) {
        const double ref = res.Cov(t, r, r, n);
        worst = std::max(worst, std::abs(resf.Cov(t, r, r, n) - ref) / (1e-6 + std::abs(ref)));
      }
    }
  EXPECT_LT(worst, 1e-3) << "float vs double worst relative difference";
}

TEST_P(RolloutModels, EveryIsaAndThreadCountGivesTheSameResult) {
  const BeliefModel model = BeliefModel::Load(ModelPath(GetParam()));
  const int N = 100, T = 60;
  const std::vector<float> u = RandomControls<float>(N, T, 5);
  const terrain::GridMap map = HillMap();
  const TerrainView view(map);  // every kernel's terrain path (gathers, record loads, lane loops)
  RolloutRequest<float> req = MakeRequest(model, u, N, T);
  req.terrain = &view;
  RolloutResult<float> ref;
  RolloutEngine(model, {1, Isa::kSse2}).Rollout(req, &ref);
  for (Isa isa : {Isa::kSse2, Isa::kAvx2, Isa::kAvx512}) {
    if (!IsaSupported(isa)) continue;
    for (int threads : {1, 2, 3}) {
      RolloutResult<float> r;
      RolloutEngine engine(model, {threads, isa});
      engine.Rollout(req, &r);
      ASSERT_EQ(r.mean.size(), ref.mean.size());
      // Relative to each quantity's largest magnitude over the rollout (steer_rate crosses zero).
      EXPECT_LT(MaxScaledDifference(r, ref, 16), 1e-4) << IsaName(isa) << " threads " << threads;
      EXPECT_LT(MaxScaledDifference(r, ref, 10), 1e-4) << IsaName(isa) << " threads " << threads;
      // The thread count changes nothing, bit for bit, within one ISA.
      if (threads > 1) {
        RolloutResult<float> one;
        RolloutEngine(model, {1, isa}).Rollout(req, &one);
        EXPECT_EQ(one.mean, r.mean) << IsaName(isa);
        EXPECT_EQ(one.cov, r.cov) << IsaName(isa);
      }
    }
  }
}

TEST_P(RolloutModels, ASinkSeesEveryStepAsTheResultWouldHoldIt) {
  // The sink's staged steps, scattered back into [t][component][N] rows, equal the written result
  // bit for bit, for every ISA and thread count; every (sample, step) arrives once, in order per
  // block, at most kSinkChunkSteps a call. N and T are not multiples of the lanes or the chunk.
  const BeliefModel model = BeliefModel::Load(ModelPath(GetParam()));
  const int N = 37, T = 21;
  const std::vector<float> u = RandomControls<float>(N, T, 8);
  const terrain::GridMap map = HillMap();
  const TerrainView view(map);
  RolloutRequest<float> req = MakeRequest(model, u, N, T);
  req.terrain = &view;
  req.wheel_forces = true;
  struct Collected {
    std::vector<float> mean, cov, forces, wheel;
    std::vector<int> next_t;  // per sample: the t_begin its block's next call must have
    std::vector<int> seen;    // per (t, n): deliveries of state t
    int N = 0;
    bool ok = true;
  };
  for (Isa isa : {Isa::kSse2, Isa::kAvx2, Isa::kAvx512}) {
    if (!IsaSupported(isa)) continue;
    for (int threads : {1, 2}) {
      RolloutEngine engine(model, {threads, isa});
      RolloutResult<float> ref;
      engine.Rollout(req, &ref);
      Collected c;
      c.N = N;
      const std::size_t steps = static_cast<std::size_t>(T), n_all = static_cast<std::size_t>(N);
      c.mean.assign((steps + 1) * 16 * n_all, NAN);  // [t][k][n], filled from the sink's blocks
      c.cov.assign((steps + 1) * 10 * n_all, NAN);
      c.forces.assign(steps * 4 * n_all, NAN);
      c.wheel.assign(steps * 12 * n_all, NAN);
      c.next_t.assign(N, 1);
      c.seen.assign(static_cast<std::size_t>(T + 1) * N, 0);
      RolloutSink sink;
      sink.context = &c;
      sink.consume = [](void* context, const BlockSteps& b) {
        auto& k = *static_cast<Collected*>(context);
        const int W = b.lanes, n_samples = k.N;
        if (b.t_end - b.t_begin + 1 > kSinkChunkSteps || b.t_begin < 1 || b.wheel_forces == nullptr) k.ok = false;
        for (int l = 0; l < b.valid; ++l) {
          const int n = b.n0 + l;
          if (b.t_begin != k.next_t[n]) k.ok = false;
          k.next_t[n] = b.t_end + 1;
          for (int t = b.t_begin - 1; t <= b.t_end; ++t) {
            const int slot = t - (b.t_begin - 1);
            if (t >= b.t_begin) ++k.seen[static_cast<std::size_t>(t) * n_samples + n];
            for (int r = 0; r < 16; ++r)
              k.mean[(static_cast<std::size_t>(t) * 16 + r) * n_samples + n] = b.mean[(slot * 16 + r) * W + l];
            for (int r = 0; r < 10; ++r)
              k.cov[(static_cast<std::size_t>(t) * 10 + r) * n_samples + n] = b.cov[(slot * 10 + r) * W + l];
            if (t == b.t_end) continue;  // forces of the steps t -> t + 1 within the call
            for (int r = 0; r < 4; ++r)
              k.forces[(static_cast<std::size_t>(t) * 4 + r) * n_samples + n] = b.forces[(slot * 4 + r) * W + l];
            for (int r = 0; r < 12; ++r)
              k.wheel[(static_cast<std::size_t>(t) * 12 + r) * n_samples + n] = b.wheel_forces[(slot * 12 + r) * W + l];
          }
        }
      };
      req.sink = &sink;
      RolloutResult<float> sunk;
      engine.Rollout(req, &sunk);
      req.sink = nullptr;
      EXPECT_TRUE(c.ok) << IsaName(isa);
      EXPECT_TRUE(sunk.mean.empty() && sunk.cov.empty() && sunk.wheel_forces.empty());
      EXPECT_EQ(sunk.samples, N);
      EXPECT_EQ(sunk.unknown_terrain_queries, ref.unknown_terrain_queries);
      for (int n = 0; n < N; ++n) {
        EXPECT_EQ(c.next_t[n], T + 1) << n;
        for (int t = 1; t <= T; ++t) EXPECT_EQ(c.seen[static_cast<std::size_t>(t) * N + n], 1) << t << " " << n;
      }
      // The written result in the same [t][k][n] order, read through its tiled layout.
      auto rows = [&](int steps_, int components, auto row_of) {
        std::vector<float> v;
        for (int t = 0; t < steps_; ++t)
          for (int r = 0; r < components; ++r)
            for (int n = 0; n < N; ++n) v.push_back(row_of(t, n)[r * RolloutResult<float>::kRow]);
        return v;
      };
      EXPECT_EQ(c.mean, rows(T + 1, 16, [&](int t, int n) { return ref.MeanAt(t, n); })) << IsaName(isa) << " threads " << threads;
      EXPECT_EQ(c.cov, rows(T + 1, 10, [&](int t, int n) { return ref.CovAt(t, n); })) << IsaName(isa);
      EXPECT_EQ(c.forces, rows(T, 4, [&](int t, int n) { return ref.ForceAt(t, n); })) << IsaName(isa);
      EXPECT_EQ(c.wheel, rows(T, 12, [&](int t, int n) { return ref.WheelForceAt(t, n); })) << IsaName(isa);
    }
  }
  // Double rollouts take no sink.
  RolloutSink sink;
  sink.consume = [](void*, const BlockSteps&) {};
  const std::vector<double> ud = RandomControls<double>(4, 5, 8);
  RolloutRequest<double> dreq = MakeRequest(model, ud, 4, 5);
  dreq.sink = &sink;
  RolloutResult<double> dres;
  EXPECT_THROW(RolloutEngine(model).Rollout(dreq, &dres), std::invalid_argument);
}

TEST_P(RolloutModels, ClosedLoopGainsKeepTheMeanAndShrinkTheCovariance) {
  const BeliefModel model = BeliefModel::Load(ModelPath(GetParam()));
  const int N = 16, T = 200;
  const std::vector<double> u = RandomControls<double>(N, T, 9);
  RolloutRequest<double> req = MakeRequest(model, u, N, T);
  RolloutEngine engine(model);
  RolloutResult<double> open, closed;
  engine.Rollout(req, &open);
  const FeedbackGains gains = FeedbackGains::SpeedAndSteer(2.0, 0.5, 1.5);
  req.gains = &gains;
  engine.Rollout(req, &closed);
  EXPECT_EQ(open.mean, closed.mean);
  for (int n = 0; n < N; ++n) {
    const double lat_open = open.Cov(T, kBelPx, kBelPx, n) + open.Cov(T, kBelPy, kBelPy, n);
    const double lat_closed = closed.Cov(T, kBelPx, kBelPx, n) + closed.Cov(T, kBelPy, kBelPy, n);
    EXPECT_LT(lat_closed, lat_open) << "sample " << n;
    EXPECT_LT(closed.Cov(T, kBelVx, kBelVx, n), open.Cov(T, kBelVx, kBelVx, n)) << "sample " << n;
  }
}

TEST_P(RolloutModels, WheelForcesAreThoseOfTheMeanOnTheMap) {
  const BeliefModel model = BeliefModel::Load(ModelPath(GetParam()));
  const terrain::GridMap map = HillMap();
  const TerrainView view(map);
  const int N = 9, T = 80;
  const std::vector<double> u = RandomControls<double>(N, T, 21);
  RolloutRequest<double> req = MakeRequest(model, u, N, T);
  req.terrain = &view;
  req.wheel_forces = true;
  RolloutEngine engine(model);
  RolloutResult<double> res;
  engine.Rollout(req, &res);
  ASSERT_TRUE(res.HasWheelForces());
  double largest = 0.0;
  for (int n : {0, 4, N - 1})
    for (int t = 0; t < T; t += 7) {
      // The reference: the state at t from the result, the terrain from the double query.
      State<double> x;
      for (int k = 0; k < 16; ++k) x[k] = res.Mean(t, k, n);
      TerrainInputs<double> terrain;
      TerrainAt(&view, model.params(), x, &terrain);
      const WheelForces<double> ref = ComputeWheelForces(model.params(), x, terrain, Suspension(model.params(), x, terrain));
      for (int w = 0; w < kWheelCount; ++w) {
        const double tol = 1e-6 * (1.0 + std::abs(ref.up[w]));
        EXPECT_NEAR(res.WheelForce(t, 0, w, n), ref.up[w], tol) << "t " << t << " wheel " << w;
        EXPECT_NEAR(res.WheelForce(t, 1, w, n), ref.front[w], tol) << "t " << t << " wheel " << w;
        EXPECT_NEAR(res.WheelForce(t, 2, w, n), ref.side[w], tol) << "t " << t << " wheel " << w;
        largest = std::max(largest, std::abs(ref.up[w]));
      }
    }
  if (model.spec().vehicle()) {
    EXPECT_GT(largest, 1.0) << "the hill map loads the springs";
  }
  req.wheel_forces = false;
  engine.Rollout(req, &res);
  EXPECT_TRUE(res.wheel_forces.empty());
}

INSTANTIATE_TEST_SUITE_P(ShippedModels, RolloutModels,
                         ::testing::Values("bline.bdm", "parametric.bdm", "constant_velocity.bdm"));

// ---- compiled structures -----------------------------------------------------------------------------

class CompiledStructures : public ::testing::TestWithParam<std::pair<std::string, std::string>> {};

TEST_P(CompiledStructures, RunTheGenericKernelsStepOnEveryIsa) {
  // The AVX-512 kernel compiled for the model's structure (the spec folded at compile time)
  // computes what the generic kernel computes: mean, covariance, forces and wheel forces, on the
  // map with closed-loop gains. On the other ISAs both engines run the generic kernel. N is not a
  // multiple of the lanes.
  const auto& [file, kernel] = GetParam();
  const BeliefModel model = BeliefModel::Load(ModelPath(file));
  const int N = 37, T = 80;
  const std::vector<float> u = RandomControls<float>(N, T, 9);
  const terrain::GridMap map = HillMap();
  const TerrainView view(map);
  const vehicle::FeedbackGains gains = vehicle::FeedbackGains::SpeedAndSteer(1.0, 0.3, 1.0);
  RolloutRequest<float> req = MakeRequest(model, u, N, T);
  req.terrain = &view;
  req.gains = &gains;
  // Without wheel forces: the kernel for results on a map (bench model); with them, the one that
  // reads the request's options (the controller's sink shape is held to it bit for bit by
  // RolloutModels.ASinkSeesEveryStepAsTheResultWouldHoldIt).
  for (bool wheel_forces : {false, true}) {
    req.wheel_forces = wheel_forces;
    for (Isa isa : {Isa::kSse2, Isa::kAvx2, Isa::kAvx512}) {
      if (!IsaSupported(isa)) continue;
      RolloutEngine compiled(model, {2, isa});
      RolloutEngine generic(model, {2, isa, false});
      // AVX-512 only: on AVX2 and SSE2 every structure runs the generic kernel.
      ASSERT_EQ(compiled.float_kernel(), isa == Isa::kAvx512 ? kernel : "generic")
          << IsaName(isa) << ": the model's structure is not the one compiled in";
      ASSERT_EQ(generic.float_kernel(), "generic");
      RolloutResult<float> a, b;
      compiled.Rollout(req, &a);
      generic.Rollout(req, &b);
      ASSERT_FALSE(a.mean.empty());
      if (isa != Isa::kAvx512) {
        // The same kernel on both engines (vector equality: a NaN anywhere fails too).
        EXPECT_EQ(a.mean, b.mean);
        EXPECT_EQ(a.cov, b.cov);
        EXPECT_EQ(a.forces, b.forces);
        EXPECT_EQ(a.wheel_forces, b.wheel_forces);
      } else {
        // With -ffp-contract=fast, GCC fuses multiply-adds where the inlined body lets it, which the
        // folded spec changes: float rounding, grown over T steps.
        EXPECT_LT(MaxScaledDifference(a, b, 16), 1e-5) << IsaName(isa);
        EXPECT_LT(MaxScaledDifference(a, b, 10), 1e-5) << IsaName(isa);
        for (int k = 0; k < vehicle::kForceSize; ++k) {
          double scale = 1e-12, diff = 0.0;  // relative to the force's largest magnitude (F_y crosses zero)
          for (int t = 0; t < T; ++t)
            for (int n = 0; n < N; ++n) {
              scale = std::max(scale, std::abs(static_cast<double>(b.Force(t, k, n))));
              diff = std::max(diff, std::abs(static_cast<double>(a.Force(t, k, n)) - b.Force(t, k, n)));
            }
          EXPECT_LT(diff / scale, 1e-5) << IsaName(isa) << " force " << k;
        }
      }
    }
  }
}

INSTANTIATE_TEST_SUITE_P(ShippedModels, CompiledStructures,
                         ::testing::Values(std::pair<std::string, std::string>{"bline.bdm", "bline"},
                                           std::pair<std::string, std::string>{"bline_plus.bdm", "bline_plus"}));

TEST(CompiledStructures, OtherStructuresRunTheGenericKernel) {
  for (const char* file : {"parametric.bdm", "constant_velocity.bdm"})
    EXPECT_EQ(RolloutEngine(BeliefModel::Load(ModelPath(file))).float_kernel(), "generic") << file;
}

// ---- terrain ---------------------------------------------------------------------------------------

TEST(Terrain, ViewQueriesMatchTheGridMapsBilinearInterpolation) {
  const terrain::GridMap map = HillMap();
  const TerrainView view(map);
  math::Rng rng(1);
  auto x = [](math::Rng& r) { return r.Uniform(-25.0, 65.0); };
  auto y = [](math::Rng& r) { return r.Uniform(-35.0, 35.0); };
  int inside = 0;
  for (int k = 0; k < 2000; ++k) {
    const double px = x(rng), py = y(rng);
    TerrainView::Sample c;
    const bool known = view.Query(px, py, &c);
    const float z = map.Interpolate(terrain::layers::kElevation, px, py);
    EXPECT_EQ(known, std::isfinite(z)) << px << ", " << py;
    if (!known) continue;
    ++inside;
    EXPECT_NEAR(c.z, z, 1e-5);
    EXPECT_NEAR(c.nx, map.Interpolate(terrain::layers::kNormalX, px, py), 1e-5);
    EXPECT_NEAR(c.nz, map.Interpolate(terrain::layers::kNormalZ, px, py), 1e-5);
  }
  EXPECT_GT(inside, 1000);
}

TEST(Terrain, OutOfMapQueriesFallBackToFlatGroundAndAreCounted) {
  const BeliefModel model = BeliefModel::Load(ModelPath("parametric.bdm"));
  terrain::GridMap small("world", Eigen::Vector2d(0.0, 0.0), Eigen::Vector2d(6.0, 6.0), 0.5);
  small.Add(terrain::layers::kElevation, 0.0f);
  terrain::ComputeNormals(small, {});
  const TerrainView view(small);
  const int N = 8, T = 100;  // at 6 m/s the car leaves the 6 m map within a second
  const std::vector<float> u = RandomControls<float>(N, T, 2);
  RolloutRequest<float> req = MakeRequest(model, u, N, T);
  req.terrain = &view;
  RolloutResult<float> r;
  RolloutEngine(model).Rollout(req, &r);
  EXPECT_GT(r.unknown_terrain_queries, 0);
  for (float v : r.mean) ASSERT_TRUE(std::isfinite(v));
}

// Maps one cell wide or one cell long: every ISA agrees with the one-sample double reference. (The
// AVX-512 stencil loads read the neighbour in x, which a map one cell wide does not have; it takes
// the per-lane path. The neighbour's weight would be zero, so a read past the map shows under
// AddressSanitizer, or as NaN.)
TEST(Terrain, MapsOneCellWideOrLongGiveTheReferenceOnEveryIsa) {
  const BeliefModel model = BeliefModel::Load(ModelPath("bline.bdm"));
  for (const Eigen::Vector2d& length : {Eigen::Vector2d(80.0, 240.0), Eigen::Vector2d(240.0, 80.0)}) {
    // 80 m cells: length / 80 = 1 x 3 or 3 x 1 cells, the vehicle well inside.
    terrain::GridMap map("world", Eigen::Vector2d(0.0, 0.0), length, 80.0);
    map.AddFromPosition(terrain::layers::kElevation,
                        [](const Eigen::Vector2d& q) { return 0.02 * q.x() - 0.03 * q.y(); });
    terrain::ComputeNormals(map, {});
    ASSERT_TRUE(map.size()(0) == 1 || map.size()(1) == 1);
    const TerrainView view(map);
    const int N = 20, T = 40;
    const std::vector<double> ud = RandomControls<double>(N, T, 9);
    RolloutRequest<double> rd = MakeRequest(model, ud, N, T);
    rd.terrain = &view;
    std::vector<double> mean, cov;
    ReferenceRollout(model, rd, 3, &mean, &cov);
    const std::vector<float> uf(ud.begin(), ud.end());
    RolloutRequest<float> rf = MakeRequest(model, uf, N, T);
    rf.terrain = &view;
    for (Isa isa : {Isa::kSse2, Isa::kAvx2, Isa::kAvx512}) {
      if (!IsaSupported(isa)) continue;
      RolloutResult<float> r;
      RolloutEngine(model, {1, isa}).Rollout(rf, &r);
      EXPECT_EQ(r.unknown_terrain_queries, 0) << IsaName(isa);
      for (int t = 0; t <= T; ++t)
        for (int k : {kPx, kPy, kYaw, kVx, kVy, kPz, kRoll, kPitch})
          ASSERT_NEAR(r.Mean(t, k, 3), mean[t * 16 + k], 1e-3 * (1.0 + std::abs(mean[t * 16 + k])))
              << IsaName(isa) << " map " << map.size().transpose() << " t " << t << " " << kStateNames[k];
    }
  }
}

TEST(Terrain, AMissingLayerIsNamed) {
  terrain::GridMap map("world", Eigen::Vector2d(0.0, 0.0), Eigen::Vector2d(6.0, 6.0), 0.5);
  map.Add(terrain::layers::kElevation, 0.0f);
  try {
    TerrainView view(map);
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("normal_vectors_x"), std::string::npos) << e.what();
  }
}

// ---- loading -----------------------------------------------------------------------------------------

std::string Slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

TEST(Load, TruncatedOrCorruptFilesAreRejectedNamingTheFile) {
  const fs::path dir = UniqueTempDir();
  const std::string text = Slurp(ModelPath("bline.bdm"));
  const fs::path truncated = dir / "truncated.bdm", corrupt = dir / "corrupt.bdm";
  std::ofstream(truncated, std::ios::binary) << text.substr(0, text.size() / 2);
  std::string flipped = text;
  flipped[text.size() / 2] = flipped[text.size() / 2] == '1' ? '2' : '1';
  std::ofstream(corrupt, std::ios::binary) << flipped;
  for (const fs::path& p : {truncated, corrupt}) {
    try {
      BeliefModel::Load(p.string());
      FAIL() << "expected an error for " << p;
    } catch (const io::InputError& e) {
      EXPECT_NE(std::string(e.what()).find(p.filename().string()), std::string::npos) << e.what();
    }
  }
  fs::remove_all(dir);
}

TEST(Load, AMissingOrMisshapenArrayIsNamed) {
  learn::ModelFile file = learn::LoadModelFile(ModelPath("bline.bdm"));
  learn::ModelFile missing = file;
  std::erase_if(missing.arrays, [](const learn::NamedArray& a) { return a.name == "unc.head.l1.bias"; });
  try {
    BeliefModel::FromFile(missing, "m.bdm");
    FAIL();
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("unc.head.l1.bias"), std::string::npos) << e.what();
  }
  learn::ModelFile extra = file;
  extra.arrays.push_back({"mean.extra", {1}, {0.0}});
  try {
    BeliefModel::FromFile(extra, "m.bdm");
    FAIL();
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("mean.extra"), std::string::npos) << e.what();
  }
  learn::ModelFile wrong = file;
  for (auto& a : wrong.arrays)
    if (a.name == "mean.cell.weight_hh") a.shape = {8, 8};
  try {
    BeliefModel::FromFile(wrong, "m.bdm");
    FAIL();
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("mean.cell.weight_hh"), std::string::npos) << e.what();
  }
  // A hidden layer without outputs (the next layer then has no inputs, which the dense evaluator
  // cannot take) is refused at its first matrix.
  learn::ModelFile empty = file;
  for (auto& a : empty.arrays) {
    if (a.name == "mean.head.l0.weight" || a.name == "mean.head.l1.weight") {
      a.shape[a.name == "mean.head.l0.weight" ? 0 : 1] = 0;
      a.values.clear();
    }
    if (a.name == "mean.head.l0.bias") {
      a.shape = {0};
      a.values.clear();
    }
  }
  try {
    BeliefModel::FromFile(empty, "m.bdm");
    FAIL();
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("mean.head.l0.weight"), std::string::npos) << e.what();
  }
}

TEST(Rollout, BadSizesAndNonFiniteStatesAreRejected) {
  const BeliefModel model = BeliefModel::Load(ModelPath("bline.bdm"));
  const std::vector<float> u = RandomControls<float>(4, 10, 1);
  RolloutRequest<float> req = MakeRequest(model, u, 4, 11);  // horizon disagrees with controls
  RolloutEngine engine(model);
  RolloutResult<float> r;
  EXPECT_THROW(engine.Rollout(req, &r), std::invalid_argument);
  req.horizon = 10;
  req.x0[kVx] = std::nan("");
  EXPECT_THROW(engine.Rollout(req, &r), std::invalid_argument);
  req.x0[kVx] = 5.0;
  req.history.pop_back();
  EXPECT_THROW(engine.Rollout(req, &r), std::invalid_argument);
}

TEST(Flops, CountedFlopsGrowWithTheNetworks) {
  const StepFlops cv = CountStepFlops(BeliefModel::Load(ModelPath("constant_velocity.bdm")), false);
  const StepFlops par = CountStepFlops(BeliefModel::Load(ModelPath("parametric.bdm")), false);
  const StepFlops bl = CountStepFlops(BeliefModel::Load(ModelPath("bline.bdm")), false);
  const StepFlops bl_gains = CountStepFlops(BeliefModel::Load(ModelPath("bline.bdm")), true);
  EXPECT_LT(cv.arithmetic, par.arithmetic);
  // bline adds two LSTM cells (16 x 21 multiply-adds each) and two heads (21 x 20 + 20 x 4).
  EXPECT_GE(bl.arithmetic, par.arithmetic + 2 * 2 * (16 * 21 + 21 * 20 + 20 * 4));
  EXPECT_GT(bl_gains.arithmetic, bl.arithmetic);
}

}  // namespace
}  // namespace beliefdrive::runtime
