// Parity of the LibTorch-free runtime (runtime/belief_model.h) with the LibTorch model that trains
// (learn/hybrid_model.h): for the shipped models and every ablation variant the model file can
// hold, the mean and the covariance over 250 steps agree to 1e-9 (double) and 1e-4 (float),
// relative to each quantity's magnitude over the rollout.
#include <cmath>
#include <span>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "ablation_variants.h"
#include "beliefdrive/learn/hybrid_model.h"
#include "beliefdrive/math/rng.h"
#include "beliefdrive/runtime/belief_model.h"
#include "beliefdrive/terrain/grid_map.h"
#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"

namespace beliefdrive::learn {
namespace {

using torch::Tensor;
using namespace vehicle;

constexpr int kSamples = 20;  // more than one AVX-512 block, not a multiple of any width
constexpr int kHorizon = 250;

/// Inputs shared by both implementations: one x0 and history, per-sample controls and per-step
/// terrain normals (the same first control and normal, the t0 frame the init network sees: the
/// runtime runs it once per call).
struct Scenario {
  State<double> x0{};
  std::vector<double> history;   // [H][22]
  std::vector<double> controls;  // [N][T][3]
  std::vector<double> normals;   // [N][T][3]
};

Scenario MakeScenario(int history_frames, uint64_t seed) {
  math::Rng rng(seed);
  auto d = [](math::Rng& r) { return r.Normal(); };
  Scenario s;
  s.x0[kVx] = 6.0;
  s.x0[kVy] = 0.2;
  s.x0[kYawRate] = 0.05;
  s.x0[kRpm] = 3100.0;
  s.x0[kSteer] = 20.0;
  s.x0[kPz] = 0.1;
  s.x0[kYaw] = 0.4;
  for (int k = 0; k < history_frames; ++k) {
    for (int c = 0; c < kStateSize; ++c) s.history.push_back(s.x0[c] + 0.01 * d(rng));
    s.history.push_back(0.4);
    s.history.push_back(0.0);
    s.history.push_back(0.1);
    s.history.push_back(0.05 * d(rng));
    s.history.push_back(0.05 * d(rng));
    s.history.push_back(1.0);
  }
  for (int n = 0; n < kSamples; ++n) {
    double th = 0.4, br = 0.0, st = 0.1;
    for (int t = 0; t < kHorizon; ++t) {
      if (t > 0) {
        th = std::clamp(th + 0.05 * d(rng), 0.0, 1.0);
        br = std::clamp(br + 0.03 * d(rng) - 0.01, 0.0, 1.0);
        st = std::clamp(st + 0.05 * d(rng), -1.0, 1.0);
      }
      s.controls.insert(s.controls.end(), {th, br, st});
      // The same normal for every sample at t = 0 (the init network's frame at x0), then per sample.
      const double nx = 0.1 * std::sin(0.03 * t + (t > 0 ? n : 0)), ny = 0.08 * std::cos(0.05 * t);
      const double nz = std::sqrt(1.0 - nx * nx - ny * ny);
      s.normals.insert(s.normals.end(), {nx, ny, nz});
    }
  }
  return s;
}

/// The scenario as a float64 batch for the torch model (its normals as the logged terrain).
TrajectoryBatch ScenarioBatch(const Scenario& s, int history_frames) {
  const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  TrajectoryBatch b;
  b.x0 = torch::tensor(std::vector<double>(s.x0.begin(), s.x0.end()), f64).unsqueeze(0).repeat({kSamples, 1});
  b.history = history_frames == 0 ? torch::zeros({kSamples, 0, kHistoryChannels}, f64)
                                  : torch::tensor(s.history, f64).view({1, history_frames, kHistoryChannels}).repeat({kSamples, 1, 1});
  b.controls = torch::tensor(s.controls, f64).view({kSamples, kHorizon, 3});
  b.normal = torch::tensor(s.normals, f64).view({kSamples, kHorizon, 3});
  b.targets = b.x0.unsqueeze(1).repeat({1, kHorizon + 1, 1});
  return b;
}

/// The torch model's rollout of the scenario (float64): means [N, T+1, 16], covariances [N, T+1, 4, 4].
ForwardResult TorchRollout(HybridBeliefModel& model, const Scenario& s, int history_frames,
                           const RolloutEnvironment* environment = nullptr) {
  torch::NoGradGuard guard;
  return model->forward(ScenarioBatch(s, history_frames), environment);
}

/// The scenario as a runtime request over `controls` (the scenario's, in S; the caller keeps them).
template <class S>
runtime::RolloutRequest<S> ScenarioRequest(const Scenario& s, std::span<const S> controls) {
  runtime::RolloutRequest<S> r;
  r.x0 = s.x0;
  r.history = s.history;
  r.init_control = {s.controls[0], s.controls[1], s.controls[2]};
  r.samples = kSamples;
  r.horizon = kHorizon;
  r.controls = controls;
  return r;
}

template <class S>
runtime::RolloutResult<S> RuntimeRollout(const runtime::BeliefModel& model, const Scenario& s, std::vector<S>* controls,
                                         std::vector<S>* normals, runtime::Isa isa = runtime::Isa::kAuto) {
  controls->assign(s.controls.begin(), s.controls.end());
  normals->assign(s.normals.begin(), s.normals.end());
  runtime::RolloutRequest<S> r = ScenarioRequest<S>(s, *controls);
  r.normals = *normals;
  runtime::RolloutResult<S> out;
  runtime::RolloutEngine(model, {1, isa}).Rollout(r, &out);
  return out;
}

/// Worst |runtime - torch| / max(max |torch|, floor) over the rollout, per mean state (the
/// suspension states p_z .. pitch_rate only when `suspension`) and per covariance entry; the name of
/// the worst quantity in *worst_name. The floor (in the quantity's unit) keeps quantities that stay
/// at zero (roll on flat ground) from dividing rounding noise by zero.
template <class S>
double WorstDifference(const runtime::RolloutResult<S>& rt, const ForwardResult& torch_result, std::string* worst_name,
                       double floor = 1e-6, bool suspension = true) {
  const Tensor means = torch_result.means.contiguous();
  const Tensor covs = torch_result.covariances.contiguous();
  const auto m = means.accessor<double, 3>();
  const auto c = covs.accessor<double, 4>();
  double worst = 0.0;
  auto check = [&](const std::string& name, auto rt_value, auto ref_value) {
    double scale = floor, diff = 0.0;
    for (int n = 0; n < kSamples; ++n)
      for (int t = 0; t <= kHorizon; ++t) {
        scale = std::max(scale, std::abs(ref_value(t, n)));
        diff = std::max(diff, std::abs(double(rt_value(t, n)) - ref_value(t, n)));
      }
    if (diff / scale > worst) {
      worst = diff / scale;
      *worst_name = name;
    }
  };
  for (int k = 0; k < kStateSize; ++k)
    if (suspension || k < kPz) check(kStateNames[k], [&](int t, int n) { return rt.Mean(t, k, n); }, [&](int t, int n) { return m[n][t][k]; });
  for (int r = 0; r < 4; ++r)
    for (int q = r; q < 4; ++q)
      check(fmt::format("P({},{})", r, q), [&](int t, int n) { return rt.Cov(t, r, q, n); },
            [&](int t, int n) { return c[n][t][r][q]; });
  return worst;
}

/// Every network weight of a fresh model moved by N(0, 0.05^2), so the variants are not at their
/// initial values (a new model's output layers start at 0.1 x the default init).
void Perturb(HybridBeliefModel& model, uint64_t seed) {
  torch::manual_seed(static_cast<int64_t>(seed));
  torch::NoGradGuard guard;
  for (auto& item : model->named_parameters(true)) {
    const std::string& key = item.key();
    if (key.rfind("fit_", 0) == 0) continue;
    item.value().add_(torch::randn_like(item.value()) * 0.05);
  }
}

void ExpectParity(const ModelFile& file, const std::string& label, uint64_t seed) {
  const runtime::BeliefModel rt_model = runtime::BeliefModel::FromFile(file, label);
  HybridBeliefModel torch_model = ImportModel(file);
  const Scenario s = MakeScenario(rt_model.history_frames(), seed);
  const ForwardResult ref = TorchRollout(torch_model, s, rt_model.history_frames());
  ASSERT_TRUE(torch::isfinite(ref.means).all().item<bool>()) << label;
  std::string name;
  std::vector<double> cd, nd;
  const double worst_double = WorstDifference(RuntimeRollout<double>(rt_model, s, &cd, &nd), ref, &name);
  EXPECT_LT(worst_double, 1e-9) << label << ": double runtime vs LibTorch float64, worst " << name;
  std::vector<float> cf, nf;
  const runtime::RolloutResult<float> rf = RuntimeRollout<float>(rt_model, s, &cf, &nf);
  // x~, the force-model and delay states and P: 1e-4 of their magnitude (measured: <= 2.2e-5).
  EXPECT_LT(WorstDifference(rf, ref, &name, 1e-3, false), 1e-4) << label << ": float vs LibTorch float64, worst " << name;
  // The suspension states stay near zero on this ground; float rounding of the stiff spring
  // forces leaves up to ~4e-7 (m, rad, per s) there: 1e-4 of a 1e-2 floor.
  EXPECT_LT(WorstDifference(rf, ref, &name, 1e-2, true), 1e-4) << label << ": float vs LibTorch float64, worst " << name;
}

TEST(RuntimeParity, ShippedModels) {
  for (const char* name : {"bline.bdm", "bline_plus.bdm", "parametric.bdm", "constant_velocity.bdm"}) {
    const ModelFile file = LoadModelFile(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/" + name);
    ExpectParity(file, name, 11);
  }
}

/// Every ablation variant (ablation_variants.h) plus the delay modes, constant velocity and the
/// network-free model.
std::vector<std::pair<std::string, ModelConfig>> ParityVariants() {
  std::vector<std::pair<std::string, ModelConfig>> variants = AblationVariants();
  auto add = [&](const std::string& name, auto f) {
    ModelConfig c;
    c.name = name;
    f(c);
    variants.emplace_back(name, c);
  };
  add("engine none", [](ModelConfig& c) { c.delay.engine = EngineDelay::kNone; });
  add("engine parametric", [](ModelConfig& c) { c.delay.engine = EngineDelay::kParametric; });
  add("steer parametric", [](ModelConfig& c) { c.delay.steer = SteerDelay::kParametric; });
  add("constant velocity", [](ModelConfig& c) {
    c.structure.dynamics = Dynamics::kConstantVelocity;
    c.architecture.mean = NetKind::kNone;
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
  });
  add("constant velocity Pred ND", [](ModelConfig& c) {
    c.structure.dynamics = Dynamics::kConstantVelocity;
    c.architecture.mean = NetKind::kNone;
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
    c.init.p0 = P0Mode::kPredicted;
    c.init.p0_diagonal = false;
  });
  add("parametric only", [](ModelConfig& c) {
    c.architecture.mean = c.architecture.uncertainty = NetKind::kNone;
    c.init.tau = -1.0;
  });
  return variants;
}

/// Two shards (even and odd variants), so ctest -j2 runs them side by side without paying a
/// LibTorch process start per variant (seconds under the sanitizers).
class RuntimeParityVariants : public ::testing::TestWithParam<int> {};

TEST_P(RuntimeParityVariants, MatchLibTorch) {
  const auto variants = ParityVariants();
  for (std::size_t i = static_cast<std::size_t>(GetParam()); i < variants.size(); i += 2) {
    const auto& [name, config] = variants[i];
    SCOPED_TRACE(name);
    const uint64_t seed = 100 + i;
    torch::manual_seed(static_cast<int64_t>(seed));  // the initial weights do not depend on the shard
    HybridBeliefModel model(config, DefaultParams());
    Perturb(model, seed);
    ExpectParity(model->Export(), name, seed);
  }
}

INSTANTIATE_TEST_SUITE_P(EveryAblationVariantAndDelayMode, RuntimeParityVariants, ::testing::Values(0, 1));

TEST(RuntimeParity, EveryIsaMatchesLibTorch) {
  const ModelFile file = LoadModelFile(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  const runtime::BeliefModel rt_model = runtime::BeliefModel::FromFile(file, "bline.bdm");
  HybridBeliefModel torch_model = ImportModel(file);
  const Scenario s = MakeScenario(rt_model.history_frames(), 3);
  const ForwardResult ref = TorchRollout(torch_model, s, rt_model.history_frames());
  for (runtime::Isa isa : {runtime::Isa::kSse2, runtime::Isa::kAvx2, runtime::Isa::kAvx512}) {
    if (!runtime::IsaSupported(isa)) continue;
    std::string name;
    std::vector<float> c, n;
    EXPECT_LT(WorstDifference(RuntimeRollout<float>(rt_model, s, &c, &n, isa), ref, &name, 1e-2), 1e-4)
        << runtime::IsaName(isa) << " worst " << name;
    std::vector<double> cd, nd;
    EXPECT_LT(WorstDifference(RuntimeRollout<double>(rt_model, s, &cd, &nd, isa), ref, &name), 1e-9)
        << runtime::IsaName(isa) << " worst " << name;
  }
}

/// Rolling hills, 100 m x 100 m at 0.25 m (the scenario's trajectories stay within ~35 m of x0),
/// with a band of unknown cells (NaN) that some samples cross, so the flat fallback is compared too.
terrain::GridMap HillyMap() {
  terrain::GridMap map("world", Eigen::Vector2d(0.0, 0.0), Eigen::Vector2d(100.0, 100.0), 0.25);
  map.AddFromPosition(terrain::layers::kElevation, [](const Eigen::Vector2d& p) {
    return 0.9 * std::sin(p.x() / 7.0) * std::cos(p.y() / 9.0) + 0.15 * std::sin(p.x() / 1.3 + p.y() / 2.1);
  });
  terrain::ComputeNormals(map, {});
  for (int i = 0; i < map.size()(0); ++i)
    for (int j = 0; j < map.size()(1); ++j) {
      const Eigen::Vector2d p = map.PositionOf(terrain::Index(i, j));
      if (p.x() > 18.0 && p.x() < 19.0 && p.y() > 9.0) map.Get(terrain::layers::kElevation)(i, j) = NAN;
    }
  return map;
}

/// The runtime's map rollout (terrain queried at each predicted state, closed-loop gains) against
/// the LibTorch model's forward pass with the same map and gains (RolloutEnvironment): the
/// benchmark's LibTorch baseline does the runtime's work, and the two terrain couplings agree.
TEST(RuntimeParity, TheMapAndTheClosedLoopGainsMatchLibTorch) {
  const ModelFile file = LoadModelFile(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  const runtime::BeliefModel rt_model = runtime::BeliefModel::FromFile(file, "bline.bdm");
  HybridBeliefModel torch_model = ImportModel(file);
  const Scenario s = MakeScenario(rt_model.history_frames(), 5);
  const terrain::GridMap map = HillyMap();
  const runtime::TerrainView view(map);
  const vehicle::FeedbackGains gains = vehicle::FeedbackGains::SpeedAndSteer(2.0, 0.3, 1.0);

  const std::span<const float> cells(&view.cells()->z, static_cast<std::size_t>(view.size_x()) * view.size_y() * 4);
  const RolloutEnvironment env = RolloutEnvironment::On(
      {cells, view.size_x(), view.size_y(), view.top_x(), view.top_y(), view.resolution()}, torch::kFloat64, gains);
  const ForwardResult logged = TorchRollout(torch_model, s, rt_model.history_frames());  // the scenario's normals
  Scenario unread = s;  // on a map the batch's normals must not be read: a 37 degree slope they are not
  for (std::size_t k = 0; k < unread.normals.size(); k += 3) {
    unread.normals[k] = 0.6;
    unread.normals[k + 1] = 0.0;
    unread.normals[k + 2] = 0.8;
  }
  const ForwardResult ref = TorchRollout(torch_model, unread, rt_model.history_frames(), &env);
  ASSERT_TRUE(torch::isfinite(ref.means).all().item<bool>());
  ASSERT_TRUE(torch::isfinite(ref.covariances).all().item<bool>());

  auto runtime_rollout = [&](auto scalar, const vehicle::FeedbackGains* g, runtime::Isa isa) {
    using S = decltype(scalar);
    const std::vector<S> controls(s.controls.begin(), s.controls.end());
    runtime::RolloutRequest<S> r = ScenarioRequest<S>(s, controls);
    r.terrain = &view;
    r.gains = g;
    runtime::RolloutResult<S> out;
    runtime::RolloutEngine(rt_model, {1, isa}).Rollout(r, &out);
    return out;
  };
  const runtime::RolloutResult<double> rd = runtime_rollout(0.0, &gains, runtime::Isa::kAuto);
  EXPECT_GT(rd.unknown_terrain_queries, 0) << "some wheels crossed the unknown band";
  std::string name;
  EXPECT_LT(WorstDifference(rd, ref, &name), 1e-9) << "double runtime vs LibTorch float64 on the map, worst " << name;
  for (runtime::Isa isa : {runtime::Isa::kSse2, runtime::Isa::kAvx2, runtime::Isa::kAvx512}) {
    if (!runtime::IsaSupported(isa)) continue;
    EXPECT_LT(WorstDifference(runtime_rollout(0.0f, &gains, isa), ref, &name, 1e-2), 1e-4)
        << runtime::IsaName(isa) << ": float runtime vs LibTorch float64 on the map, worst " << name;
  }
  // The map and the gains change the computation: without them the results are far apart.
  EXPECT_GT(WorstDifference(rd, logged, &name), 1e-3) << "the map changed nothing";
  EXPECT_GT(WorstDifference(runtime_rollout(0.0, nullptr, runtime::Isa::kAuto), ref, &name), 1e-3) << "the gains changed nothing";
}

// The side-slope inflation of Q (noise_roll_gain, learn_data/belief_step.h) is one computation in
// both: with the gain the runtime matches LibTorch, and the gain changes P and only P, by
// g eta_y^4 Q dt in the first step (so linearly in g), where the scenario's ground rolls (eta_y up
// to 0.08: a gain of 1e5 makes Q up to 5 times larger).
TEST(RuntimeParity, TheSideSlopeNoiseMatchesLibTorch) {
  const ModelFile plain = LoadModelFile(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  auto with_gain = [&](double g) {
    ModelFile f = plain;
    f.arrays.push_back({kRollGainArray, {1}, {g}});
    return f;
  };
  ExpectParity(with_gain(1e5), "bline with roll gain 1e5", 7);

  const runtime::BeliefModel rt_plain = runtime::BeliefModel::FromFile(plain, "bline.bdm");
  const runtime::BeliefModel rt_gain = runtime::BeliefModel::FromFile(with_gain(1e5), "bline (gain 1e5)");
  const Scenario s = MakeScenario(rt_plain.history_frames(), 7);
  std::vector<double> c0, n0, c1, n1;
  const runtime::RolloutResult<double> a = RuntimeRollout<double>(rt_plain, s, &c0, &n0);
  const runtime::RolloutResult<double> b = RuntimeRollout<double>(rt_gain, s, &c1, &n1);
  double mean_diff = 0.0, widest = 0.0;
  for (int t = 0; t <= kHorizon; ++t)
    for (int n = 0; n < kSamples; ++n) {
      for (int k = 0; k < kStateSize; ++k) mean_diff = std::max(mean_diff, std::abs(a.Mean(t, k, n) - b.Mean(t, k, n)));
      widest = std::max(widest, b.Cov(t, 1, 1, n) / a.Cov(t, 1, 1, n));
    }
  EXPECT_EQ(mean_diff, 0.0) << "the gain moved the mean";
  EXPECT_GT(widest, 1.2) << "the gain did not widen the lateral variance";

  HybridBeliefModel m1 = ImportModel(with_gain(2e4)), m2 = ImportModel(with_gain(4e4)), m0 = ImportModel(plain);
  const Tensor p0 = TorchRollout(m0, s, rt_plain.history_frames()).covariances.select(1, 1);
  const Tensor d1 = TorchRollout(m1, s, rt_plain.history_frames()).covariances.select(1, 1) - p0;
  const Tensor d2 = TorchRollout(m2, s, rt_plain.history_frames()).covariances.select(1, 1) - p0;
  EXPECT_GT(d1.diagonal(0, 1, 2).sum(-1).min().item<double>(), 0.0) << "no sample's P grew";
  EXPECT_LT((d2 - 2.0 * d1).abs().max().item<double>(), 1e-12 + 1e-9 * d2.abs().max().item<double>());
}

}  // namespace
}  // namespace beliefdrive::learn
