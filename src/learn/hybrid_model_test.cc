// The hybrid belief model: NLL closed forms, loss gradients against finite differences, every
// preset and ablation switch trains one step, a tiny synthetic set overfits, config round trips.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include <unistd.h>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"
#include "beliefdrive/learn/hybrid_model.h"
#include "beliefdrive/learn_data/belief_step.h"
#include "beliefdrive/learn_data/model_config.h"
#include "beliefdrive/learn/tensor_dual.h"
#include "beliefdrive/learn/trainer.h"
#include "beliefdrive/learn_data/model_file.h"
#include "beliefdrive/learn/torch_scalar.h"
#include "beliefdrive/math/dual.h"
#include "beliefdrive/vehicle/model.h"
#include "ablation_variants.h"
#include "synthetic_batch.h"

namespace beliefdrive::learn {
namespace {

using torch::Tensor;
using namespace vehicle;

// ------------------------------------------------------------------------------------------------

TEST(GaussianNll, DiagonalMatchesClosedForm) {
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  const Tensor var = torch::tensor({0.5, 2.0, 1e-3, 4.0}, o);
  const Tensor e = torch::tensor({0.3, -1.0, 0.01, 2.5}, o);
  double expected = 0.0;
  for (int i = 0; i < 4; ++i) {
    const double v = var[i].item<double>(), x = e[i].item<double>();
    expected += 0.5 * x * x / v + 0.5 * std::log(v);
  }
  int64_t jittered = -1;
  const Tensor nll = GaussianNll(torch::diag(var).unsqueeze(0), e.unsqueeze(0), 1e-9, &jittered, nullptr);
  EXPECT_NEAR(nll.item<double>(), expected, 1e-12);
  EXPECT_EQ(jittered, 0);
}

TEST(GaussianNll, FullTwoByTwoMatchesClosedForm) {
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  // P = [[a, b], [b, c]]: P^-1 = [[c, -b], [-b, a]] / det, det = ac - b^2.
  const double a = 2.0, b = 0.7, c = 0.5, e0 = 0.4, e1 = -0.9;
  const double det = a * c - b * b;
  const double expected = 0.5 * (c * e0 * e0 - 2.0 * b * e0 * e1 + a * e1 * e1) / det + 0.5 * std::log(det);
  const Tensor P = torch::tensor({a, b, b, c}, o).view({1, 1, 2, 2}).expand({3, 1, 2, 2});
  const Tensor e = torch::tensor({e0, e1}, o).view({1, 1, 2}).expand({3, 1, 2});
  const Tensor nll = GaussianNll(P, e, 1e-9, nullptr, nullptr);
  ASSERT_EQ(nll.sizes(), (std::vector<int64_t>{3, 1}));
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(nll[i][0].item<double>(), expected, 1e-12);
}

TEST(GaussianNll, NonPositiveDefiniteIsJitteredAndReported) {
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  const Tensor P = torch::stack({torch::eye(2, o), torch::tensor({{1.0, 1.0}, {1.0, 1.0}}, o)});  // second singular
  const Tensor e = torch::tensor({{0.1, 0.1}, {0.1, 0.1}}, o);
  int64_t jittered = 0;
  double max_jitter = 0.0;
  const Tensor nll = GaussianNll(P, e, 1e-9, &jittered, &max_jitter);
  EXPECT_TRUE(torch::isfinite(nll).all().item<bool>());
  EXPECT_EQ(jittered, 1);
  EXPECT_GT(max_jitter, 0.0);
  EXPECT_NEAR(nll[0].item<double>(), 0.5 * 0.02, 1e-12);  // the PD one is untouched
}

// B random states over the model's operating range (both signs of v_x, braking, any heading).
State<Tensor> RandomStates(int64_t B, const torch::TensorOptions& o) {
  State<Tensor> x;
  for (auto& v : x) v = 0.1 * torch::randn({B}, o);
  x[kVx] = -2.0 + 14.0 * torch::rand({B}, o);
  x[kVy] = torch::randn({B}, o);
  x[kYaw] = 3.0 * torch::randn({B}, o);
  x[kYawRate] = 0.5 * torch::randn({B}, o);
  x[kBrake] = torch::rand({B}, o);
  x[kRpm] = 1200.0 + 5000.0 * torch::rand({B}, o);
  x[kSteer] = 300.0 * torch::randn({B}, o);
  x[kSteerRate] = 100.0 * torch::randn({B}, o);
  return x;
}

// The stacked-derivative dual used in training gives the Jacobians of vehicle::ComputeBeliefJacobians.
TEST(TensorDual, StackedJacobiansEqualVehicleJacobians) {
  torch::manual_seed(11);
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  const int64_t B = 32;
  State<Tensor> x = RandomStates(B, o);
  const Controls<Tensor> u = {torch::rand({B}, o), torch::rand({B}, o), torch::rand({B}, o) * 2.0 - 1.0};
  const Params<Tensor> p = TensorParams(DefaultParams(), torch::kFloat64, false);
  ModelOptions opt;
  TerrainInputs<Tensor> terrain = TerrainInputs<Tensor>::Flat(x[0]);
  terrain.normal = {0.1 * torch::randn({B}, o), 0.1 * torch::randn({B}, o), torch::ones({B}, o)};
  LearnedTerms<Tensor> learned = LearnedTerms<Tensor>::Zero(x[0]);
  learned.force[kFx] = 100.0 * torch::randn({B}, o);
  learned.force[kFr] = 0.1 * torch::randn({B}, o);
  auto check = [&](const auto& ref, const std::vector<PiVariable>& pi) {
    const auto J = ComputeBeliefJacobiansStacked(p, opt, x, u, terrain, learned, pi);
    for (int r = 0; r < 4; ++r) {
      for (int c = 0; c < 4; ++c)
        EXPECT_TRUE(torch::allclose(J.A[r][c], ref.A[r][c], 1e-12, 1e-12)) << r << "," << c;
      for (std::size_t m = 0; m < pi.size(); ++m)
        EXPECT_TRUE(torch::allclose(J.G[r][m], ref.G[r][m], 1e-12, 1e-14)) << r << "," << PiName(pi[m]);
    }
  };
  check(ComputeBeliefJacobians<4>(p, opt, x, u, terrain, learned, kBaselinePi),
        std::vector<PiVariable>(kBaselinePi.begin(), kBaselinePi.end()));
  check(ComputeBeliefJacobians<16>(p, opt, x, u, terrain, learned, kAllPi),
        std::vector<PiVariable>(kAllPi.begin(), kAllPi.end()));
}

// The written-out chain rule that training uses (AnalyticBeliefJacobians on tensors) gives the
// stacked dual's A and G, and the same
// gradients with respect to the states and the parameters (the second derivatives of the model).
TEST(TensorDual, AnalyticJacobiansAndTheirGradientsEqualTheStackedDual) {
  torch::manual_seed(12);
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  const int64_t B = 64;
  State<Tensor> x = RandomStates(B, o);
  x[kVx].narrow(0, 0, 8).mul_(0.01);  // below the slip floor and on the brake's damper
  for (auto& v : x) v.requires_grad_(true);
  const Controls<Tensor> u = {torch::rand({B}, o), torch::rand({B}, o), torch::rand({B}, o) * 2.0 - 1.0};
  Params<Tensor> p = TensorParams(DefaultParams(), torch::kFloat64, true);
  ModelOptions opt;
  TerrainInputs<Tensor> terrain = TerrainInputs<Tensor>::Flat(x[0]);
  terrain.normal = {0.1 * torch::randn({B}, o), 0.1 * torch::randn({B}, o), torch::ones({B}, o)};
  LearnedTerms<Tensor> learned = LearnedTerms<Tensor>::Zero(x[0]);
  learned.force[kFx] = (100.0 * torch::randn({B}, o)).requires_grad_(true);
  learned.force[kFyFront] = (100.0 * torch::randn({B}, o)).requires_grad_(true);
  learned.force[kFr] = 0.1 * torch::randn({B}, o);
  std::vector<Tensor> inputs(x.begin(), x.end());
  inputs.push_back(learned.force[kFx]);
  inputs.push_back(learned.force[kFyFront]);
  ForEachParam(p, [&](std::string_view, Tensor& v) {
    if (v.requires_grad()) inputs.push_back(v);
  });
  ASSERT_GT(inputs.size(), x.size() + 2);  // the learned constants take part
  for (const auto& pi_list : {std::vector<PiVariable>(kBaselinePi.begin(), kBaselinePi.end()),
                              std::vector<PiVariable>(kAllPi.begin(), kAllPi.end())}) {
    StepSpec spec;  // what AnalyticBeliefJacobians reads: pi, dt, the model options
    spec.options = opt;
    spec.dt = opt.dt;
    spec.pi_count = static_cast<int>(pi_list.size());
    std::copy(pi_list.begin(), pi_list.end(), spec.pi.begin());
    struct {
      belief::SquareMat<Tensor, 4> A;
      std::array<std::array<Tensor, kMaxPi>, 4> G;
    } J;
    AnalyticBeliefJacobians(spec, p, x, u, terrain, learned, &J.A, &J.G);
    const auto D = ComputeBeliefJacobiansStacked(p, opt, x, u, terrain, learned, pi_list);
    Tensor la = torch::zeros({}, o), ld = torch::zeros({}, o);
    for (int r = 0; r < 4; ++r) {
      for (int c = 0; c < 4; ++c) {
        EXPECT_TRUE(torch::allclose(J.A[r][c], D.A[r][c], 1e-12, 1e-14)) << r << "," << c;
        const Tensor w = torch::randn({B}, o);
        la = la + (w * J.A[r][c]).sum();
        ld = ld + (w * D.A[r][c]).sum();
      }
      for (std::size_t m = 0; m < pi_list.size(); ++m) {
        EXPECT_TRUE(torch::allclose(J.G[r][m], D.G[r][m], 1e-12, 1e-14)) << r << "," << PiName(pi_list[m]);
        const Tensor w = torch::randn({B}, o);
        la = la + (w * J.G[r][m]).sum();
        ld = ld + (w * D.G[r][m]).sum();
      }
    }
    const auto ga = torch::autograd::grad({la}, inputs, {}, true, false, true);
    const auto gd = torch::autograd::grad({ld}, inputs, {}, true, false, true);
    int compared = 0;
    for (std::size_t i = 0; i < inputs.size(); ++i) {
      ASSERT_EQ(ga[i].defined(), gd[i].defined()) << "input " << i;
      if (!gd[i].defined()) continue;
      const double scale = gd[i].abs().max().item<double>();
      EXPECT_LE((ga[i] - gd[i]).abs().max().item<double>(), 1e-10 * std::max(scale, 1e-12)) << "input " << i;
      compared += scale > 0.0;
    }
    EXPECT_GT(compared, 10);
  }
}

TEST(HybridModel, ForwardShapesAndInitialStep) {
  HybridBeliefModel model(Bline(), DefaultParams());
  const TrajectoryBatch b = SyntheticBatch(3, 10, 6, 1);
  const ForwardResult r = model->forward(b);
  EXPECT_EQ(r.means.sizes(), (std::vector<int64_t>{3, 7, 16}));
  EXPECT_EQ(r.covariances.sizes(), (std::vector<int64_t>{3, 7, 4, 4}));
  EXPECT_EQ(r.loss.sizes(), (std::vector<int64_t>{3}));
  EXPECT_TRUE(torch::allclose(r.means.select(1, 0), b.x0));
  // t = 0: error zero, P0 = p0_fixed I: the NLL term is 0.5 * 4 * ln(p0_fixed).
  EXPECT_NEAR(r.nll_steps[0][0].item<double>(), 2.0 * std::log(Bline().init.p0_fixed), 1e-9);
  EXPECT_TRUE(torch::isfinite(r.loss).all().item<bool>());
  // Covariances stay symmetric.
  EXPECT_TRUE(torch::allclose(r.covariances, r.covariances.transpose(-1, -2)));
  // The same model in float32 on a float32 batch.
  model->to(torch::kFloat32);
  const ForwardResult r32 = model->forward(b.To(torch::kCPU, torch::kFloat32));
  EXPECT_EQ(r32.loss.scalar_type(), torch::kFloat32);
  EXPECT_TRUE(torch::allclose(r32.loss.to(torch::kFloat64), r.loss, 1e-3, 1e-2)) << r32.loss << r.loss;
  EXPECT_THROW(model->forward(b), std::invalid_argument);  // float64 batch, float32 model
}

TEST(HybridModel, ParametricOnlyMeanEqualsVehicleRollout) {
  ModelConfig c;
  ASSERT_NO_THROW(c = LoadModelConfigYaml(std::string(BELIEFDRIVE_MODEL_CONFIG_DIR) + "/parametric.yaml"));
  c.delay.engine = EngineDelay::kParametric;  // the data's delay models (the preset's are learned)
  c.delay.steer = SteerDelay::kParametric;
  HybridBeliefModel model(c, DefaultParams());
  const TrajectoryBatch b = SyntheticBatch(2, 0, 20, 2, 0.0);  // noise-free: the model's own rollout
  torch::NoGradGuard g;
  const ForwardResult r = model->forward(b);
  const Tensor err = (r.means - b.targets).abs().max();
  EXPECT_LT(err.item<double>(), 1e-9);
}

// d loss / d theta by autograd against central differences in double, for a network weight of
// the mean and uncertainty nets, an init-network weight, a fit constant and a noise constant.
TEST(HybridModel, LossGradientMatchesFiniteDifferences) {
  ModelConfig c = Bline();
  c.structure.use_Qprime = true;  // HQ: exercises both noise terms
  HybridBeliefModel model(c, DefaultParams());
  const TrajectoryBatch b = SyntheticBatch(3, 10, 8, 3);
  auto total = [&]() { return model->forward(b).loss.sum(); };
  model->zero_grad();
  total().backward();
  const std::vector<std::string> names = {"mean.head.l0.weight", "unc.head.l1.weight", "init.lstm.weight_ih_l0",
                                          "fit_tire_b", "fit_throttle_poly_c1", "noise_log_c_sigma", "noise_log_c_kappa"};
  auto params = model->named_parameters(true);
  for (const auto& name : names) {
    Tensor* p = params.find(name);
    ASSERT_NE(p, nullptr) << name;
    const Tensor flat = p->view({-1});
    const int64_t i = 0;  // weights on v_x (always moving in the synthetic data), or the first entry
    const double ad = p->grad().view({-1})[i].item<double>();
    const double base = flat[i].item<double>();
    const double h = 1e-6 * std::max(1.0, std::abs(base));
    double lp, lm;
    {
      torch::NoGradGuard g;
      flat[i].fill_(base + h);
      lp = total().item<double>();
      flat[i].fill_(base - h);
      lm = total().item<double>();
      flat[i].fill_(base);
    }
    const double fd = (lp - lm) / (2.0 * h);
    EXPECT_GT(std::abs(fd), 1e-8) << name << ": the probe must move the loss";
    EXPECT_NEAR(ad, fd, 1e-4 * std::abs(fd) + 1e-6) << name;
  }
}

void TrainOneStep(const ModelConfig& c, const std::string& label) {
  HybridBeliefModel model(c, DefaultParams());
  torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(1e-3));
  const TrajectoryBatch b = SyntheticBatch(4, HistorySteps(c), 6, 5);
  opt.zero_grad();
  const ForwardResult r = model->forward(b);
  ASSERT_TRUE(torch::isfinite(r.loss).all().item<bool>()) << label;
  r.loss.mean().backward();
  for (const auto& item : model->named_parameters(true)) {
    if (!item.value().grad().defined()) continue;
    ASSERT_TRUE(torch::isfinite(item.value().grad()).all().item<bool>()) << label << " grad " << item.key();
  }
  opt.step();
  for (const auto& item : model->named_parameters(true))
    ASSERT_TRUE(torch::isfinite(item.value()).all().item<bool>()) << label << " " << item.key();
  torch::NoGradGuard g;
  ASSERT_TRUE(torch::isfinite(model->forward(b).loss).all().item<bool>()) << label << " after step";
}

TEST(HybridModel, EveryAblationSwitchTrainsOneStep) {
  for (const auto& [name, c] : AblationVariants()) {
    std::string error;
    ASSERT_TRUE(c.IsValid(&error)) << name << ": " << error;
    TrainOneStep(c, name);
  }
}

TEST(HybridModel, EveryPresetLoadsAndTrainsOneStep) {
  const auto files = PresetFiles();
  ASSERT_GE(files.size(), 6u);
  for (const auto& f : files) {
    ModelConfig c;
    ASSERT_NO_THROW(c = LoadModelConfigYaml(f)) << f;
    TrainOneStep(c, f);
  }
}

// The parametric and constant-velocity presets have no mean/uncertainty/init networks; the
// parametric one has the shared learned delay models ("delay" only), and none with parametric delays.
TEST(HybridModel, NetworkFreePresetsHaveNoNetworkParameters) {
  for (const char* f : {"parametric.yaml", "constant_velocity.yaml"}) {
    ModelConfig c = LoadModelConfigYaml(std::string(BELIEFDRIVE_MODEL_CONFIG_DIR) + "/" + f);
    HybridBeliefModel preset(c, DefaultParams());
    int64_t delay_count = 0;
    for (const auto& item : preset->named_parameters(true))
      if (item.key().rfind("delay.", 0) == 0) delay_count += item.value().numel();
    EXPECT_EQ(preset->NetworkParameterCount(), delay_count) << f;
    for (const auto& child : preset->named_children()) EXPECT_EQ(child.key(), "delay") << f;
    EXPECT_EQ(delay_count > 0, c.structure.dynamics == Dynamics::kVehicle) << f;
    c.delay.engine = EngineDelay::kParametric;
    c.delay.steer = SteerDelay::kParametric;
    HybridBeliefModel model(c, DefaultParams());
    EXPECT_EQ(model->NetworkParameterCount(), 0) << f;
    EXPECT_TRUE(model->children().empty()) << f;
    EXPECT_FALSE(model->parameters().empty()) << f;  // noise constants are still learned
  }
  HybridBeliefModel bline(Bline(), DefaultParams());
  EXPECT_GT(bline->NetworkParameterCount(), 0);
  // Geometry is never trained; force constants are; delay constants only in TA modes.
  const auto names = TrainableFitConstants(Bline());
  EXPECT_EQ(std::count(names.begin(), names.end(), "mass"), 0);
  EXPECT_EQ(std::count(names.begin(), names.end(), "tire_b"), 1);
  EXPECT_EQ(std::count(names.begin(), names.end(), "steer_gamma_c0"), 0);
  ModelConfig ta = Bline();
  ta.loss.mode = LossMode::kTrainAll;
  const auto ta_names = TrainableFitConstants(ta);
  EXPECT_EQ(std::count(ta_names.begin(), ta_names.end(), "steer_gamma_c0"), 1);
}

// ------------------------------------------------------------------------------------------------
// The ablation switches change the forward pass as the paper's variants do (review findings).

const ModelConfig& Variant(const std::string& name) {
  static const auto variants = AblationVariants();
  for (const auto& [n, c] : variants)
    if (n == name) return c;
  throw std::invalid_argument("no variant " + name);
}

// The force-model constants moved well away from their defaults: F' changes, nothing else does.
Params<double> PerturbedForceConstants() {
  Params<double> p = DefaultParams();
  p.tire_d *= 1.3;
  p.tire_b *= 0.8;
  p.throttle_poly_c1 *= 1.4;
  p.rolling_coulomb *= 2.0;
  return p;
}

// Network stand-ins for the shared belief step that record every feature vector they are given
// and output zeros.
struct RecordingNets {
  std::vector<std::vector<double>> mean_in, unc_in;
  int mean_features = 0, unc_features = 0;
  void Mean(const StepFeatures<double>& f, double* out) {
    mean_in.emplace_back(f.begin(), f.begin() + mean_features);
    std::fill(out, out + 6 + kMaxPi + kPacked4, 0.0);
  }
  void Uncertainty(const StepFeatures<double>& f, double* out) {
    unc_in.emplace_back(f.begin(), f.begin() + unc_features);
    std::fill(out, out + kMaxPi + kPacked4, 0.0);
  }
  double Engine(const std::array<double, 3>&) { return 0.0; }
  double Steer(const std::array<double, 4>&) { return 0.0; }
  void Jacobians(const StepSpec& spec, const Params<double>& p, const State<double>& x, const Controls<double>& u,
                 const TerrainInputs<double>& terrain, const LearnedTerms<double>& learned,
                 const vehicle::ForceModelTerms<double>&, belief::SquareMat<double, 4>* A,
                 std::array<std::array<double, kMaxPi>, 4>* G) {
    DualBeliefJacobians<kMaxPi>(spec, p, x, u, terrain, learned, A, G);
  }
  void ClosedLoop(const State<double>&, const StateTrig<double>&, belief::SquareMat<double, 4>*) {}
};

// The inputs the networks see in one step of the shared belief step (the one the torch model calls).
RecordingNets StepInputs(const ModelConfig& c, const Params<double>& p) {
  const StepSpec spec = MakeStepSpec(c);
  RecordingNets nets;
  nets.mean_features = spec.feature_count();
  nets.unc_features = spec.feature_count();  // the uncertainty network sees F in the slots of F'
  NoiseConstants<double> noise;
  noise.c_sigma.fill(1.0);
  noise.const_q.fill(0.0);
  noise.const_qprime.fill(0.0);
  noise.c_kappa = belief::FilledMat<4, 4>(0.0, 1.0);
  State<double> x{};
  x[kVx] = 7.0;
  x[kVy] = 0.3;
  x[kYawRate] = 0.2;
  x[kRpm] = 3200.0;
  x[kSteer] = 90.0;
  x[kBrake] = 0.1;
  belief::SquareMat<double, 4> P = FixedP0(0.0, 1e-3);
  const Controls<double> u = {0.6, 0.1, 0.3};
  BeliefStep(spec, p, noise, nets, u, TerrainInputs<double>::Flat(0.0), &x, &P);
  return nets;
}

// No Prior, No PAG and D No PAG: the parametric forces F' never reach a network (perturbing the
// force constants leaves every network input unchanged); bline, the control, feeds them.
// ------------------------------------------------------------------------------------------------
// The fused physics nodes (learn/fused_physics.h) against the tensor operations of the same
// functions: the forward pass and every parameter's gradient, for every ablation variant.

/// Loss, means, covariances and every trainable parameter's gradient of one forward + backward
/// pass (leaves: grouped leaves to read instead of the parameters; empty: the parameters).
struct PassResult {
  Tensor loss, means, covariances;
  std::vector<std::pair<std::string, Tensor>> grads;
};
PassResult FwdBwd(HybridBeliefModel& model, const TrajectoryBatch& b, bool fused,
                  const std::vector<Tensor>& leaves = {}, const RolloutEnvironment* env = nullptr) {
  model->set_fused_physics(fused);
  model->zero_grad();
  for (const Tensor& l : leaves) l.mutable_grad() = Tensor();
  const ForwardResult r = model->forward(b, env);
  r.loss.sum().backward();
  PassResult out{r.loss.detach(), r.means.detach(), r.covariances.detach(), {}};
  if (leaves.empty()) {
    for (const auto& item : model->named_parameters(true))
      if (item.value().requires_grad())
        out.grads.emplace_back(item.key(), item.value().grad().defined() ? item.value().grad().clone()
                                                                         : torch::zeros_like(item.value()));
  } else {
    for (std::size_t i = 0; i < leaves.size(); ++i)
      out.grads.emplace_back(fmt::format("leaf {}", i), leaves[i].grad().clone());
  }
  return out;
}

/// max |a - b| / max(max |b|, floor).
double RelativeDifference(const Tensor& a, const Tensor& b, double floor = 1e-12) {
  return (a - b).abs().max().item<double>() / std::max(b.abs().max().item<double>(), floor);
}

void ExpectSamePass(const PassResult& fused, const PassResult& tensor, const std::string& label) {
  EXPECT_LT(RelativeDifference(fused.loss, tensor.loss), 1e-10) << label;
  EXPECT_LT(RelativeDifference(fused.means, tensor.means), 1e-10) << label;
  EXPECT_LT(RelativeDifference(fused.covariances, tensor.covariances), 1e-10) << label;
  ASSERT_EQ(fused.grads.size(), tensor.grads.size()) << label;
  int moved = 0;
  for (std::size_t i = 0; i < fused.grads.size(); ++i) {
    const auto& [name, g] = tensor.grads[i];
    EXPECT_EQ(fused.grads[i].first, name);
    EXPECT_LT(RelativeDifference(fused.grads[i].second, g, 1e-9), 1e-7) << label << ": " << name;
    moved += g.abs().max().item<double>() > 0.0;
  }
  EXPECT_GT(moved, 0) << label << ": no gradient to compare";
}

TEST(HybridModel, FusedPhysicsEqualsTheTensorOperations) {
  for (const auto& [name, c] : AblationVariants()) {
    HybridBeliefModel model(c, PerturbedForceConstants());
    const TrajectoryBatch b = SyntheticBatch(5, HistorySteps(c), 12, 77, 0.05);
    ExpectSamePass(FwdBwd(model, b, true), FwdBwd(model, b, false), name);
  }
}

TEST(HybridModel, FusedPhysicsOnAMapWithGainsAndSideSlopeNoise) {
  // A map (terrain inputs that depend on the state through MapTerrain's tensor operations, so the
  // fused parts' terrain inputs carry gradients), closed-loop gains on A, and the side-slope
  // inflation of Q (roll_gain > 0, an extra input of the covariance part).
  constexpr int64_t nx = 40, ny = 40;
  const double res = 2.0, top = 40.0;
  std::vector<float> cells;
  for (int64_t j = 0; j < ny; ++j)
    for (int64_t i = 0; i < nx; ++i) {
      const double x = top - (static_cast<double>(i) + 0.5) * res, y = top - (static_cast<double>(j) + 0.5) * res;
      const double gx = 0.15 * std::cos(0.2 * x), gy = 0.1 * std::sin(0.15 * y);  // dz/dx, dz/dy
      const double norm = std::sqrt(gx * gx + gy * gy + 1.0);
      cells.insert(cells.end(), {static_cast<float>(0.75 * std::sin(0.2 * x) - 0.67 * std::cos(0.15 * y)),
                                 static_cast<float>(-gx / norm), static_cast<float>(-gy / norm), static_cast<float>(1.0 / norm)});
    }
  const RolloutEnvironment env = RolloutEnvironment::On({cells, nx, ny, top, top, res}, torch::kFloat64,
                                                        vehicle::FeedbackGains::SpeedAndSteer(2.0, 0.3, 1.0));
  HybridBeliefModel model(Bline(), PerturbedForceConstants());
  model->set_roll_gain(300.0);
  const TrajectoryBatch b = SyntheticBatch(4, HistorySteps(Bline()), 10, 80, 0.05);
  const PassResult fused = FwdBwd(model, b, true, {}, &env), tensor = FwdBwd(model, b, false, {}, &env);
  ExpectSamePass(fused, tensor, "map, gains, roll gain");
  EXPECT_GT(RelativeDifference(fused.means, FwdBwd(model, b, true).means), 1e-3) << "the map changed nothing";
}

TEST(HybridModel, FusedPhysicsUnderGroupsAndInFloat32) {
  HybridBeliefModel model(Bline(), PerturbedForceConstants());
  const TrajectoryBatch b = SyntheticBatch(6, HistorySteps(Bline()), 10, 79, 0.05);
  {
    const std::vector<Tensor> leaves = model->BeginGroups(3);
    ExpectSamePass(FwdBwd(model, b, true, leaves), FwdBwd(model, b, false, leaves), "groups 3");
    model->EndGroups();
  }
  model->to(torch::kFloat32);
  const TrajectoryBatch b32 = b.To(torch::kCPU, torch::kFloat32);
  const PassResult f = FwdBwd(model, b32, true), t = FwdBwd(model, b32, false);
  EXPECT_EQ(f.means.scalar_type(), torch::kFloat32);
  EXPECT_LT(RelativeDifference(f.means, t.means), 1e-4);
  EXPECT_LT(RelativeDifference(f.loss, t.loss), 1e-3);
  for (std::size_t i = 0; i < f.grads.size(); ++i)
    EXPECT_LT(RelativeDifference(f.grads[i].second, t.grads[i].second, 1e-6), 2e-2) << f.grads[i].first;
}

TEST(HybridModel, NoPriorAndNoPKeepTheParametricForcesFromTheNetworks) {
  const Params<double> p0 = DefaultParams(), p1 = PerturbedForceConstants();
  {
    const RecordingNets a = StepInputs(Bline(), p0), b = StepInputs(Bline(), p1);
    ASSERT_EQ(a.mean_in.size(), 1u);
    EXPECT_NE(a.mean_in, b.mean_in) << "bline must see F'";
  }
  for (const char* name : {"No Prior", "No PAG", "D No PAG"}) {
    const ModelConfig& c = Variant(name);
    const RecordingNets a = StepInputs(c, p0), b = StepInputs(c, p1);
    ASSERT_EQ(a.mean_in.size(), 1u) << name;
    EXPECT_EQ(a.mean_in, b.mean_in) << name;
    EXPECT_EQ(a.unc_in, b.unc_in) << name;
  }
  // A config that asks for prior inputs without a parametric component is refused, naming the field.
  ModelConfig bad = Variant("No PAG");
  bad.structure.prior_inputs = true;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("prior_inputs"), std::string::npos) << error;
}

// Under No P the whole forward pass (real networks, every step) ignores the force constants:
// F = zeta_mu exactly, and no network sees F'.
TEST(HybridModel, NoPForwardPassDoesNotDependOnTheParametricForces) {
  torch::set_num_threads(1);
  const TrajectoryBatch b = SyntheticBatch(3, HistorySteps(Bline()), 12, 41, 0.05);
  for (const char* name : {"No PAG", "D No PAG"}) {
    const ModelConfig& c = Variant(name);
    torch::manual_seed(3);
    HybridBeliefModel a(c, DefaultParams());
    torch::manual_seed(3);
    HybridBeliefModel m(c, PerturbedForceConstants());
    torch::NoGradGuard guard;
    const ForwardResult ra = a->forward(b), rm = m->forward(b);
    const double scale = ra.means.abs().max().item<double>();
    EXPECT_LT((ra.means - rm.means).abs().max().item<double>(), 1e-9 * scale) << name;
    EXPECT_LT((ra.covariances - rm.covariances).abs().max().item<double>(),
              1e-9 * ra.covariances.abs().max().item<double>())
        << name;
  }
  // The control: with its parametric part, bline's prediction moves with the constants.
  torch::manual_seed(3);
  HybridBeliefModel a(Bline(), DefaultParams());
  torch::manual_seed(3);
  HybridBeliefModel m(Bline(), PerturbedForceConstants());
  torch::NoGradGuard guard;
  EXPECT_GT((a->forward(b).means - m->forward(b).means).abs().max().item<double>(), 1e-3);
}

// use_A false: P+ = P + Q dt. With the process noise scales driven to zero (Q = 0) the covariance
// stays exactly P0 over the horizon, while with use_A the same model's P moves (A != I).
TEST(HybridModel, NoAPropagatesTheCovarianceWithTheIdentity) {
  torch::set_num_threads(1);
  const TrajectoryBatch b = SyntheticBatch(3, HistorySteps(Bline()), 15, 43, 0.05);
  for (const bool use_A : {false, true}) {
    ModelConfig c = Bline();
    c.structure.use_A = use_A;
    c.structure.use_Qprime = false;
    torch::manual_seed(5);
    HybridBeliefModel model(c, DefaultParams());
    torch::NoGradGuard guard;
    for (auto& item : model->named_parameters())
      if (item.key() == "noise_log_c_sigma") item.value().fill_(-800.0);  // c_sigma = exp(-800) = 0
    const ForwardResult r = model->forward(b);
    const Tensor P0 = r.covariances.select(1, 0).unsqueeze(1).expand_as(r.covariances);
    const double change = (r.covariances - P0).abs().max().item<double>();
    if (use_A)
      EXPECT_GT(change, 1e-6);
    else
      EXPECT_EQ(change, 0.0);
  }
}

// tau: the history initialises the networks' h0/c0 (and P0 under Pred) when the init network
// reads it; with tau none it is ignored.
TEST(HybridModel, HistoryReachesTheInitialStateOnlyWhenTauReadsIt) {
  torch::set_num_threads(1);
  struct Case {
    const char* variant;
    double tau;  ///< overrides the variant's when >= 0.1
    bool reads_history, predicts_p0;
  };
  // (tau 0 initialises from the t0 frame alone: it has no history to perturb.)
  for (const Case& k : {Case{"bline", 0.0, true, false}, Case{"bline", 0.1, true, false}, Case{"bline", 1.0, true, false},
                        Case{"Pred D", 0.0, true, true}, Case{"Pred ND", 0.0, true, true}, Case{"Meta D", 0.0, true, false},
                        Case{"tau None", 0.0, false, false}}) {
    ModelConfig c = Variant(k.variant);
    if (k.tau >= 0.1) c.init.tau = k.tau;
    const int64_t H = HistorySteps(c);
    const TrajectoryBatch b = SyntheticBatch(3, std::max<int64_t>(H, 1), 10, 47, 0.05);
    TrajectoryBatch shifted = b;
    shifted.history = b.history.clone();
    shifted.history.select(2, kVx).add_(1.5);  // a different past at the same x0
    shifted.history.select(2, kYawRate).add_(0.2);
    if (H < b.history.size(1)) {  // the model reads the last H frames
      shifted.history = shifted.history.slice(1, b.history.size(1) - H);
    }
    TrajectoryBatch same = b;
    same.history = b.history.slice(1, b.history.size(1) - H);
    torch::manual_seed(9);
    HybridBeliefModel model(c, DefaultParams());
    torch::NoGradGuard guard;
    const ForwardResult r0 = model->forward(same), r1 = model->forward(shifted);
    const double dmean = (r0.means - r1.means).abs().max().item<double>();
    const double dp0 = (r0.covariances.select(1, 0) - r1.covariances.select(1, 0)).abs().max().item<double>();
    if (k.reads_history)
      EXPECT_GT(dmean, 1e-9) << k.variant << " tau " << c.init.tau;
    else
      EXPECT_EQ(dmean, 0.0) << k.variant;
    if (k.predicts_p0)
      EXPECT_GT(dp0, 0.0) << k.variant;
    else
      EXPECT_EQ(dp0, 0.0) << k.variant << " tau " << c.init.tau;
  }
}

// Full and TA Full regularise the states outside x~ but not the six suspension states (training
// propagates those on flat ground): perturbing the suspension targets leaves the loss unchanged,
// perturbing the other targets changes it; the baseline mode regularises v_y and yaw rate only.
TEST(HybridModel, FullRegularisationLeavesTheSuspensionStatesOut) {
  torch::set_num_threads(1);
  const TrajectoryBatch b = SyntheticBatch(3, HistorySteps(Bline()), 10, 53, 0.05);
  auto reg_with = [&](const ModelConfig& c, int state, double delta) {
    torch::manual_seed(6);
    HybridBeliefModel model(c, DefaultParams());
    TrajectoryBatch t = b;
    t.targets = b.targets.clone();
    t.targets.slice(1, 1).select(2, state).add_(delta);
    torch::NoGradGuard guard;
    return model->forward(t).reg.sum().item<double>();
  };
  for (const char* name : {"Full", "TA Full"}) {
    const ModelConfig& c = Variant(name);
    const double base = reg_with(c, kPz, 0.0);
    for (int k : {kPz, kRoll, kPitch, kVz, kRollRate, kPitchRate}) EXPECT_EQ(reg_with(c, k, 0.5), base) << name << " " << k;
    for (int k : {kVy, kYawRate, kBrake, kRpm, kSteer, kSteerRate}) {
      // rpm enters x1e-3, steering x1e-2 (CAN degrees)
      const double delta = k == kRpm ? 500.0 : k == kSteer || k == kSteerRate ? 50.0 : 0.5;
      EXPECT_GT(std::abs(reg_with(c, k, delta) - base), 1e-3) << name << " " << k;
    }
  }
  const double base = reg_with(Bline(), kPz, 0.0);
  EXPECT_GT(reg_with(Bline(), kVy, 0.5), base + 1e-6);
  EXPECT_EQ(reg_with(Bline(), kBrake, 0.5), base);
}

// A tiny synthetic set overfits: 8 trajectories of 0.3 s generated with perturbed constants
// (throttle gain x1.5, tyre force x0.7, yaw gain x0.8) and process noise. Within 200 Adam steps on
// the baseline model the loss falls by 1.5 times its initial magnitude (halving takes ~2 steps, so
// the brief's "at least half" is exceeded on purpose) and the mean position error at the horizon
// to a quarter; no step may produce a non-finite loss.
TEST(HybridModel, TinySyntheticDatasetOverfits) {
  torch::manual_seed(0);
  torch::set_num_threads(1);  // tiny tensors: intra-op threads only add overhead
  Params<double> truth = DefaultParams();
  truth.throttle_poly_c1 *= 1.5;
  truth.tire_d *= 0.7;
  truth.yaw_gain *= 0.8;
  const int64_t T = 15;
  const TrajectoryBatch b = SyntheticBatch(8, 10, T, 7, 0.05, truth);
  // Noise-free initial states: the paper's P0 = 1e-5 (the default 1e-3 is the simulator's estimator noise).
  ModelConfig c = Bline();
  c.init.p0_fixed = 1e-5;
  HybridBeliefModel model(c, DefaultParams());
  torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(2e-2));
  auto position_error = [&](const ForwardResult& r) {
    return (r.means.select(1, T).slice(1, 0, 2) - b.targets.select(1, T).slice(1, 0, 2)).norm(2, 1).mean().item<double>();
  };
  double first = 0.0, first_pe = 0.0, best = 1e300, best_pe = 1e300;
  const auto start = std::chrono::steady_clock::now();
  int steps = 0;
  for (; steps < 200; ++steps) {
    opt.zero_grad();
    const ForwardResult r = model->forward(b);
    const Tensor loss = r.loss.mean();
    const double l = loss.item<double>();
    ASSERT_TRUE(std::isfinite(l)) << "step " << steps;
    const double pe = position_error(r);
    if (steps == 0) {
      first = l;
      first_pe = pe;
    }
    best = std::min(best, l);
    best_pe = std::min(best_pe, pe);
    if (best < first - 1.5 * std::abs(first) && best_pe < 0.25 * first_pe) break;
    loss.backward();
    torch::nn::utils::clip_grad_norm_(model->parameters(), 10.0);
    opt.step();
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf("overfit: loss %.1f -> best %.1f, horizon position error %.4f -> best %.4f m, %d steps, %.1f s\n", first,
              best, first_pe, best_pe, steps, seconds);
  EXPECT_LT(best, first - 1.5 * std::abs(first));
  EXPECT_LT(best_pe, 0.25 * first_pe);
}

// Train: best epoch by mean validation loss, the model left at the best epoch, and a run resumed
// from a checkpoint after 2 epochs repeats the uninterrupted 3-epoch run exactly.
TEST(Trainer, BestEpochAndDeterministicResume) {
  torch::set_num_threads(1);
  ModelConfig c = LoadModelConfigYaml(std::string(BELIEFDRIVE_MODEL_CONFIG_DIR) + "/parametric.yaml");
  c.training.float32 = false;  // the preset's speed settings off: float64, one minibatch per pass
  c.training.groups = 1;
  c.training.epochs = 3;
  c.training.batch = 4;
  c.training.lr = 2e-2;
  c.training.seed = 5;
  Params<double> truth = DefaultParams();
  truth.throttle_poly_c1 *= 1.3;
  const TrajectoryBatch train = SyntheticBatch(8, 0, 10, 21, 0.05, truth);
  const TrajectoryBatch val = SyntheticBatch(4, 0, 10, 22, 0.05, truth);
  const auto root = std::filesystem::temp_directory_path() / ("beliefdrive_trainer_" + std::to_string(::getpid()));
  std::filesystem::create_directories(root / "a");
  std::filesystem::create_directories(root / "b");
  torch::manual_seed(1);  // the same initial delay networks in every model
  HybridBeliefModel straight(c, DefaultParams());
  TrainOptions oa;
  oa.checkpoint_dir = (root / "a").string();
  const TrainSummary sa = Train(straight, train, val, oa);
  ASSERT_EQ(sa.epochs.size(), 3u);
  double min_val = 1e300;
  for (const auto& e : sa.epochs) min_val = std::min(min_val, e.val_loss);
  EXPECT_EQ(sa.best_val_loss, min_val);
  EXPECT_LT(sa.epochs.back().val_loss, sa.epochs.front().val_loss) << sa.FullReport();
  {
    torch::NoGradGuard g;
    // Selected by the paper's metric, NLL + c_pi term; the NLL alone is reported beside it.
    const ForwardResult r = straight->forward(val);
    EXPECT_NEAR(r.loss.mean().item<double>(), sa.best_val_loss, 1e-9 * std::abs(sa.best_val_loss));
    const double nll = sa.epochs[static_cast<size_t>(sa.best_epoch)].val_nll;
    EXPECT_NEAR(r.nll.mean().item<double>(), nll, 1e-9 * std::abs(nll));
    EXPECT_GT(sa.best_val_loss, nll);  // parametric trains with a c_pi term
  }
  ModelConfig c2 = c;
  c2.training.epochs = 2;
  torch::manual_seed(1);  // the same initial delay networks in every model
  HybridBeliefModel first(c2, DefaultParams());
  TrainOptions ob;
  ob.checkpoint_dir = (root / "b").string();
  Train(first, train, val, ob);
  torch::manual_seed(1);  // the same initial delay networks in every model
  HybridBeliefModel resumed(c, DefaultParams());
  ob.resume = true;
  const TrainSummary sb = Train(resumed, train, val, ob);
  ASSERT_EQ(sb.epochs.size(), 3u);
  for (int e = 0; e < 3; ++e) EXPECT_EQ(sb.epochs[e].val_loss, sa.epochs[e].val_loss) << e;
  EXPECT_EQ(sb.best_epoch, sa.best_epoch);
  auto pa = straight->parameters(), pb = resumed->parameters();
  ASSERT_EQ(pa.size(), pb.size());
  for (std::size_t i = 0; i < pa.size(); ++i) EXPECT_TRUE(torch::equal(pa[i], pb[i])) << i;
  TrainOptions bad;
  bad.checkpoint_dir = (root / "missing").string();
  bad.resume = true;
  EXPECT_THROW(Train(resumed, train, val, bad), std::runtime_error);
  std::filesystem::remove_all(root);
}

// A trainable constant stays inside the interval ParamsValid accepts: with a learning rate of 5,
// Adam's first steps move every force constant by about 5, which would throw |yaw_damping| < 1 and
// rolling_speed_scale > 0 out of their domains; projection keeps them at the bound, and the
// exported file loads.
TEST(Trainer, TrainableConstantsStayInsideTheirDomainAndTheModelFileLoads) {
  torch::set_num_threads(1);
  ModelConfig c = LoadModelConfigYaml(std::string(BELIEFDRIVE_MODEL_CONFIG_DIR) + "/parametric.yaml");
  c.training.float32 = false;  // the preset's speed settings off: float64, one minibatch per pass
  c.training.groups = 1;
  ASSERT_TRUE(c.training.train_fit_constants);
  c.training.epochs = 2;
  c.training.batch = 4;
  c.training.lr = 5.0;
  c.training.clip = 0.0;
  const TrajectoryBatch train = SyntheticBatch(8, 0, 10, 31, 0.05);
  const TrajectoryBatch val = SyntheticBatch(4, 0, 10, 32, 0.05);
  torch::manual_seed(2);
  HybridBeliefModel model(c, DefaultParams());
  const auto names = TrainableFitConstants(c);
  for (const char* learned : {"slip_min_speed", "slip_arm_front", "slip_arm_rear", "rolling_speed_scale", "yaw_damping"})
    EXPECT_EQ(std::count(names.begin(), names.end(), learned), 1) << learned;
  try {
    Train(model, train, val, {});
  } catch (const std::runtime_error&) {
    // a diverged loss is allowed at this learning rate; the constants must still be valid
  }
  const Params<double> p = model->FitConstants();
  std::string error;
  EXPECT_TRUE(ParamsValid(p, &error)) << error;
  int at_bound = 0;
  Params<double> copy = p;
  ForEachParam(copy, [&](std::string_view name, double& v) {
    const ParamBound* b = FindParamBound(name);
    if (b != nullptr && (v == ProjectIntoBound(*b, -1e300) || v == ProjectIntoBound(*b, 1e300))) ++at_bound;
  });
  EXPECT_GT(at_bound, 0) << "no constant reached its bound: the test does not exercise the projection";
  const io::TempDir dir("domain_test");  // unique: concurrent test runs never share it
  const std::string path = dir.File("m.bdm");
  SaveModelFile(model->Export(), path);
  EXPECT_NO_THROW(LoadModelFile(path));
  // Writing a constant outside its domain is refused before anything reaches the disk.
  ModelFile bad = model->Export();
  bad.params.rolling_speed_scale = -0.0084;
  const std::string bad_path = dir.File("bad.bdm");
  try {
    SaveModelFile(bad, bad_path);
    ADD_FAILURE() << "wrote a model its loader rejects";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("rolling_speed_scale must be > 0"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(std::filesystem::exists(bad_path));
}

// training.float32: the passes run in float32 (every parameter the optimiser sees during training
// is float32), the model is float64 again afterwards, the result is close to a float64 run's but
// not bit-equal (rounding), and float64 gradients left by an earlier fit (FitDelayModels) do not
// reach the float32 optimiser.
TEST(Trainer, Float32TrainsInFloat32AndReturnsAFloat64Model) {
  torch::set_num_threads(1);
  ModelConfig c;  // bline: delay, mean, uncertainty and init networks
  c.training.epochs = 1;
  c.training.batch = 2;
  const int64_t history = std::llround(c.init.tau / c.dt);
  const TrajectoryBatch train = SyntheticBatch(4, history, 8, 71, 0.05);
  const TrajectoryBatch val = SyntheticBatch(2, history, 8, 72, 0.05);
  auto run = [&](bool float32) {
    ModelConfig cf = c;
    cf.training.float32 = float32;
    torch::manual_seed(5);
    HybridBeliefModel model(cf, DefaultParams());
    model->forward(train).loss.mean().backward();  // stale float64 gradients, as a delay fit leaves
    std::vector<torch::Dtype> seen;
    TrainOptions o;
    o.on_batch = [&](int, int64_t, int64_t, double) {
      for (const auto& p : model->parameters()) seen.push_back(p.scalar_type());
    };
    Train(model, train, val, o);
    for (const auto& p : model->parameters()) EXPECT_EQ(p.scalar_type(), torch::kFloat64);
    std::vector<Tensor> out;
    for (const auto& p : model->parameters()) out.push_back(p.detach().clone());
    return std::pair{out, seen};
  };
  const auto [p64, seen64] = run(false);
  const auto [p32, seen32] = run(true);
  ASSERT_FALSE(seen32.empty());
  EXPECT_EQ(std::count(seen32.begin(), seen32.end(), torch::kFloat32), static_cast<long>(seen32.size()));
  EXPECT_EQ(std::count(seen64.begin(), seen64.end(), torch::kFloat64), static_cast<long>(seen64.size()));
  // Adam moves every parameter by about lr per step whatever its gradient's size, so a parameter
  // whose gradient is near Adam's eps may step differently after rounding: compare the whole
  // parameter vector (2-norms), not the worst entry.
  double diff2 = 0.0, step2 = 0.0;
  torch::manual_seed(5);
  HybridBeliefModel initial(c, DefaultParams());
  const auto p0 = initial->parameters();
  for (std::size_t i = 0; i < p64.size(); ++i) {
    diff2 += (p32[i] - p64[i]).square().sum().item<double>();
    step2 += (p64[i] - p0[i]).square().sum().item<double>();
  }
  EXPECT_GT(std::sqrt(step2), 1e-3);                    // training moved the parameters
  EXPECT_GT(diff2, 0.0);                                // the float32 run rounded differently
  EXPECT_LT(std::sqrt(diff2), 0.05 * std::sqrt(step2)) << std::sqrt(diff2) << " vs step " << std::sqrt(step2);
}

// TrainOptions::threads: the minibatch split over worker threads gives the gradients of the
// whole minibatch's mean loss (to rounding), the same training to rounding, and is deterministic
// for a thread count (bit-equal reruns).
TEST(Trainer, WorkerThreadsSplitTheMinibatchAndAreDeterministic) {
  torch::set_num_threads(1);
  ModelConfig c;  // bline
  c.training.epochs = 2;
  c.training.batch = 5;  // shares of 2 and 3 rows
  const int64_t history = std::llround(c.init.tau / c.dt);
  const TrajectoryBatch train = SyntheticBatch(10, history, 8, 81, 0.05);
  const TrajectoryBatch val = SyntheticBatch(3, history, 8, 82, 0.05);
  auto grads_with = [&](int threads) {
    torch::manual_seed(6);
    HybridBeliefModel model(c, DefaultParams());
    const double l = MinibatchGradients(model, train.Slice(0, 5), threads, nullptr);
    std::vector<Tensor> g;
    for (const auto& p : model->parameters())
      if (p.requires_grad()) g.push_back(p.grad().defined() ? p.grad().clone() : Tensor());
    return std::pair{l, g};
  };
  const auto [l1, g1] = grads_with(1);
  const auto [l2, g2] = grads_with(2);
  EXPECT_NEAR(l2, l1, 1e-12 * std::abs(l1));
  ASSERT_EQ(g1.size(), g2.size());
  int compared = 0;
  for (std::size_t i = 0; i < g1.size(); ++i) {
    ASSERT_EQ(g1[i].defined(), g2[i].defined()) << i;
    if (!g1[i].defined()) continue;
    const double scale = 1e-300 + g1[i].abs().max().item<double>();
    EXPECT_LT((g2[i] - g1[i]).abs().max().item<double>(), 1e-9 * scale) << i;
    ++compared;
  }
  EXPECT_GT(compared, 10);
  auto train_with = [&](int threads) {
    torch::manual_seed(6);
    HybridBeliefModel model(c, DefaultParams());
    TrainOptions o;
    o.threads = threads;
    const TrainSummary s = Train(model, train, val, o);
    std::vector<Tensor> out;
    for (const auto& p : model->parameters()) out.push_back(p.detach().clone());
    return std::pair{s, out};
  };
  const auto [s1, p1] = train_with(1);
  const auto [s3, p3] = train_with(3);
  const auto [s3b, p3b] = train_with(3);
  EXPECT_NEAR(s3.epochs.back().val_loss, s1.epochs.back().val_loss, 1e-6 * std::abs(s1.epochs.back().val_loss));
  double diff2 = 0.0, norm2 = 0.0;
  for (std::size_t i = 0; i < p1.size(); ++i) {
    EXPECT_TRUE(torch::equal(p3[i], p3b[i])) << i;
    diff2 += (p3[i] - p1[i]).square().sum().item<double>();
    norm2 += p1[i].square().sum().item<double>();
  }
  EXPECT_LT(std::sqrt(diff2), 1e-6 * std::sqrt(norm2));
  EXPECT_EQ(s3.epochs.back().val_loss, s3b.epochs.back().val_loss);
}

// training.groups: one pass over G stacked minibatches gives each minibatch exactly the gradient
// of its own pass (every ablation variant and preset: each network kind, the init network, the
// noise constants, meta and predicted P0, trainable delay models), and Train then takes the G
// steps with those gradients, all computed at the group's parameters.
TEST(Trainer, GroupedMinibatchesGiveEachMinibatchItsOwnGradient) {
  torch::set_num_threads(1);
  std::vector<std::pair<std::string, ModelConfig>> configs = AblationVariants();
  for (const auto& f : PresetFiles()) configs.emplace_back(f, LoadModelConfigYaml(f));
  for (const auto& [name, c] : configs) {
    const int64_t history = c.HasInitNetwork() ? std::llround(c.init.tau / c.dt) : 0;
    const TrajectoryBatch batch = SyntheticBatch(6, history, 5, 91, 0.05);
    torch::manual_seed(3);
    HybridBeliefModel model(c, DefaultParams());
    std::vector<Tensor> trainable;
    for (const auto& p : model->parameters())
      if (p.requires_grad()) trainable.push_back(p);
    // Perturb the weights so that no output layer starts at a special point.
    {
      torch::NoGradGuard guard;
      for (auto& p : trainable) p.add_(torch::randn_like(p) * 1e-3 * (1.0 + p.abs()));
    }
    std::vector<std::vector<Tensor>> grouped;
    const std::vector<double> losses = GroupedMinibatchGradients(model, batch, 3, &grouped, nullptr);
    ASSERT_EQ(losses.size(), 3u) << name;
    double max_between_groups = 0.0;
    for (int64_t g = 0; g < 3; ++g) {
      for (auto& p : trainable) p.mutable_grad() = Tensor();
      const double l = MinibatchGradients(model, batch.Slice(2 * g, 2 * g + 2), 1, nullptr);
      EXPECT_NEAR(losses[static_cast<std::size_t>(g)], l, 1e-10 * (1.0 + std::abs(l))) << name << " group " << g;
      for (std::size_t i = 0; i < trainable.size(); ++i) {
        const Tensor& own = trainable[i].grad();
        const Tensor& got = grouped[static_cast<std::size_t>(g)][i];
        ASSERT_EQ(own.defined(), got.defined()) << name << " parameter " << i;
        if (!own.defined()) continue;
        const double scale = 1e-300 + own.abs().max().item<double>();
        EXPECT_LT((got - own).abs().max().item<double>(), 1e-9 * scale) << name << " parameter " << i << " group " << g;
        if (g > 0) max_between_groups = std::max(max_between_groups, (got - grouped[0][i]).abs().max().item<double>());
      }
    }
    EXPECT_GT(max_between_groups, 0.0) << name;  // the minibatches' gradients differ
    // The parameters themselves are left alone and the model evaluates ungrouped again.
    EXPECT_NO_THROW(model->forward(batch.Slice(0, 5))) << name;
  }

  // With a step: group g's gradient is the plain gradient at the parameters + g step (the fit
  // constants projected into their bounds), and the parameters themselves stay where they were.
  {
    ModelConfig c;  // bline
    const int64_t history = std::llround(c.init.tau / c.dt);
    const TrajectoryBatch batch = SyntheticBatch(6, history, 5, 94, 0.05);
    torch::manual_seed(5);
    HybridBeliefModel model(c, DefaultParams());
    std::vector<Tensor> trainable, step;
    for (const auto& p : model->parameters())
      if (p.requires_grad()) trainable.push_back(p);
    for (const auto& p : trainable) step.push_back(torch::randn_like(p) * 1e-3 * (1.0 + p.abs()));
    std::vector<Tensor> before;
    for (const auto& p : trainable) before.push_back(p.detach().clone());
    std::vector<std::vector<Tensor>> grouped;
    GroupedMinibatchGradients(model, batch, 3, &grouped, nullptr, step);
    for (std::size_t i = 0; i < trainable.size(); ++i) EXPECT_TRUE(torch::equal(trainable[i], before[i])) << i;
    for (int64_t g = 0; g < 3; ++g) {
      {
        torch::NoGradGuard guard;
        for (std::size_t i = 0; i < trainable.size(); ++i) trainable[i].copy_(before[i] + static_cast<double>(g) * step[i]);
        model->ProjectFitConstants();
      }
      for (auto& p : trainable) p.mutable_grad() = Tensor();
      MinibatchGradients(model, batch.Slice(2 * g, 2 * g + 2), 1, nullptr);
      for (std::size_t i = 0; i < trainable.size(); ++i) {
        const Tensor& own = trainable[i].grad();
        if (!own.defined()) continue;
        const double scale = 1e-300 + own.abs().max().item<double>();
        EXPECT_LT((grouped[static_cast<std::size_t>(g)][i] - own).abs().max().item<double>(), 1e-9 * scale)
            << "parameter " << i << " group " << g;
      }
    }
    std::vector<Tensor> short_step(step.begin(), step.end() - 1);
    EXPECT_THROW(GroupedMinibatchGradients(model, batch, 3, &grouped, nullptr, short_step), std::invalid_argument);
  }

  // AdamLookaheadStep after Adam's first step: m^ = g and v^ = g^2, so the predicted next update is
  // -lr g / (|g| + eps), which is exactly the displacement the first step made.
  {
    Tensor w = torch::tensor({0.3, -1.2, 2.0}, torch::kFloat64).requires_grad_(true);
    torch::optim::Adam adam({w}, torch::optim::AdamOptions(0.05));
    EXPECT_FALSE(AdamLookaheadStep(adam, {w})[0].defined());  // no state yet
    const Tensor w0 = w.detach().clone();
    w.mutable_grad() = torch::tensor({1e-3, -4.0, 0.5}, torch::kFloat64);
    adam.step();
    const Tensor predicted = AdamLookaheadStep(adam, {w})[0];
    EXPECT_LT((predicted - (w.detach() - w0)).abs().max().item<double>(), 1e-15);
    EXPECT_GT(predicted.abs().min().item<double>(), 0.04);  // ~lr per entry, whatever the gradient's size
  }

  // Train: 9 trajectories in minibatches of 2 with groups 2 = two groups of two steps, then the
  // last trajectory alone. Reference: the same steps, each group's gradients taken before its
  // steps, at the parameters (no lookahead) or at the parameters + k AdamLookaheadStep.
  ModelConfig c;  // bline
  c.training.epochs = 1;
  c.training.batch = 2;
  c.training.lr = 1e-2;
  c.training.groups = 2;
  const int64_t history = std::llround(c.init.tau / c.dt);
  const TrajectoryBatch train = SyntheticBatch(9, history, 5, 92, 0.05);
  const TrajectoryBatch val = SyntheticBatch(2, history, 5, 93, 0.05);
  auto trained_with = [&](const ModelConfig& config) {
    torch::manual_seed(8);
    HybridBeliefModel model(config, DefaultParams());
    int steps = 0;
    TrainOptions o;
    o.on_batch = [&](int, int64_t, int64_t, double) { ++steps; };
    Train(model, train, val, o);
    EXPECT_EQ(steps, 5);  // as many steps as minibatches, grouped or not
    std::vector<Tensor> out;
    for (const auto& p : model->parameters()) out.push_back(p.detach().clone());
    return out;
  };
  auto reference_with = [&](bool lookahead) {
    torch::manual_seed(8);
    HybridBeliefModel reference(c, DefaultParams());
    torch::manual_seed(c.training.seed);
    const Tensor order = torch::randperm(9, torch::TensorOptions().dtype(torch::kLong));
    torch::optim::Adam opt(reference->parameters(), torch::optim::AdamOptions(c.training.lr));
    std::vector<Tensor> trainable;
    for (const auto& p : reference->parameters())
      if (p.requires_grad()) trainable.push_back(p);
    // The gradient of rows [lo, hi) at the current parameters + k step (then put back).
    auto gradients_at = [&](int64_t lo, int64_t hi, const std::vector<Tensor>& step, double k) {
      std::vector<Tensor> saved;
      for (const auto& p : trainable) saved.push_back(p.detach().clone());
      {
        torch::NoGradGuard guard;
        for (std::size_t i = 0; i < trainable.size(); ++i)
          if (!step.empty() && step[i].defined()) trainable[i].add_(k * step[i]);
        reference->ProjectFitConstants();
      }
      opt.zero_grad();
      MinibatchGradients(reference, train.Index(order.slice(0, lo, hi)), 1, nullptr);
      std::vector<Tensor> g;
      for (const auto& p : trainable) g.push_back(p.grad().defined() ? p.grad().clone() : Tensor());
      torch::NoGradGuard guard;
      for (std::size_t i = 0; i < trainable.size(); ++i) trainable[i].copy_(saved[i]);
      return g;
    };
    auto step_with = [&](const std::vector<Tensor>& g) {
      opt.zero_grad();
      for (std::size_t i = 0; i < trainable.size(); ++i)
        if (g[i].defined()) trainable[i].mutable_grad() = g[i].clone();
      torch::nn::utils::clip_grad_norm_(reference->parameters(), c.training.clip);
      opt.step();
      reference->ProjectFitConstants();
    };
    for (int64_t first : {0, 4}) {
      const std::vector<Tensor> step = lookahead ? AdamLookaheadStep(opt, trainable) : std::vector<Tensor>{};
      const auto g0 = gradients_at(first, first + 2, step, 0.0), g1 = gradients_at(first + 2, first + 4, step, 1.0);
      step_with(g0);
      step_with(g1);
    }
    step_with(gradients_at(8, 9, {}, 0.0));
    std::vector<Tensor> out;
    for (const auto& p : reference->parameters()) out.push_back(p.detach().clone());
    return out;
  };
  auto max_diff = [](const std::vector<Tensor>& a, const std::vector<Tensor>& b) {
    double d = 0.0;
    for (std::size_t i = 0; i < a.size(); ++i) d = std::max(d, (a[i] - b[i]).abs().max().item<double>());
    return d;
  };
  double norm = 0.0;
  ModelConfig stale = c;
  stale.training.group_lookahead = false;
  const auto got_stale = trained_with(stale), want_stale = reference_with(false);
  for (const auto& t : want_stale) norm = std::max(norm, t.abs().max().item<double>());
  EXPECT_LT(max_diff(got_stale, want_stale), 1e-9 * norm);
  const auto got_ahead = trained_with(c), want_ahead = reference_with(true);
  EXPECT_LT(max_diff(got_ahead, want_ahead), 1e-9 * norm);
  // The lookahead changes the steps, and fresh gradients after every step (groups 1) end
  // elsewhere again.
  EXPECT_GT(max_diff(got_ahead, got_stale), 1e-6);
  ModelConfig plain = c;
  plain.training.groups = 1;
  const auto fresh = trained_with(plain);
  EXPECT_GT(max_diff(fresh, got_stale), 1e-6);
  EXPECT_GT(max_diff(fresh, got_ahead), 1e-6);
  // Worker threads and grouping do not combine.
  TrainOptions threaded;
  threaded.threads = 2;
  torch::manual_seed(8);
  HybridBeliefModel other(c, DefaultParams());
  EXPECT_THROW(Train(other, train, val, threaded), std::invalid_argument);
  ModelConfig bad = c;
  bad.training.groups = 0;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("groups"), std::string::npos);
}

// training.ema_decay: training itself is unchanged (the same raw parameters after every step), and
// the model is left at the bias-corrected average of the per-step parameters, computed here
// independently from the on_batch snapshots.
TEST(Trainer, EmaValidatesAndExportsTheParameterAverage) {
  torch::set_num_threads(1);
  ModelConfig c = LoadModelConfigYaml(std::string(BELIEFDRIVE_MODEL_CONFIG_DIR) + "/parametric.yaml");
  c.training.float32 = false;  // the preset's speed settings off: float64, one minibatch per pass
  c.training.groups = 1;
  c.training.epochs = 1;
  c.training.batch = 2;
  c.training.lr = 2e-2;
  const TrajectoryBatch train = SyntheticBatch(8, 0, 10, 61, 0.05);
  const TrajectoryBatch val = SyntheticBatch(4, 0, 10, 62, 0.05);
  auto run = [&](double decay, std::vector<std::vector<Tensor>>* steps) {
    ModelConfig ce = c;
    ce.training.ema_decay = decay;
    torch::manual_seed(4);
    HybridBeliefModel model(ce, DefaultParams());
    TrainOptions o;
    o.on_batch = [&](int, int64_t, int64_t, double) {
      std::vector<Tensor> snap;
      for (const auto& p : model->parameters()) snap.push_back(p.detach().clone());
      steps->push_back(snap);
    };
    Train(model, train, val, o);
    std::vector<Tensor> out;
    for (const auto& p : model->parameters()) out.push_back(p.detach().clone());
    return out;
  };
  std::vector<std::vector<Tensor>> plain_steps, ema_steps;
  const std::vector<Tensor> plain = run(0.0, &plain_steps);
  const double d = 0.7;
  const std::vector<Tensor> averaged = run(d, &ema_steps);
  ASSERT_EQ(ema_steps.size(), 4u);  // 8 trajectories in minibatches of 2
  for (std::size_t k = 0; k < ema_steps.size(); ++k)
    for (std::size_t i = 0; i < plain.size(); ++i) EXPECT_TRUE(torch::equal(ema_steps[k][i], plain_steps[k][i])) << k;
  double max_moved = 0.0;
  for (std::size_t i = 0; i < plain.size(); ++i) {
    Tensor expect = torch::zeros_like(plain[i]);
    for (const auto& step : ema_steps) expect = d * expect + (1.0 - d) * step[i];
    expect = expect / (1.0 - std::pow(d, 4.0));
    EXPECT_LT((averaged[i] - expect).abs().max().item<double>(), 1e-12 * (1.0 + expect.abs().max().item<double>())) << i;
    max_moved = std::max(max_moved, (averaged[i] - plain[i]).abs().max().item<double>());
  }
  EXPECT_GT(max_moved, 1e-6);  // the average is not the last step's parameters
  ModelConfig bad = c;
  bad.training.ema_decay = 1.0;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("ema_decay"), std::string::npos);
}

// Export -> text -> import reproduces the model's outputs exactly; corruption and version
// mismatches are rejected.
TEST(ModelFile, ExportImportRoundTripAndValidation) {
  ModelConfig c = Bline();
  c.structure.use_Qprime = true;
  c.init.p0 = P0Mode::kPredicted;
  HybridBeliefModel model(c, DefaultParams());
  {
    torch::NoGradGuard g;
    for (auto& p : model->parameters()) p.add_(0.01 * torch::randn_like(p));  // not the defaults
  }
  ModelFile exported = model->Export();
  exported.provenance = "data: [sim]\nseed: 7\n";
  const std::string text = SerializeModelFile(exported);
  const ModelFile back = ParseModelFile(text, "m.bdm");
  EXPECT_EQ(back.provenance, exported.provenance);
  HybridBeliefModel imported = ImportModel(back);
  const TrajectoryBatch b = SyntheticBatch(2, 10, 5, 9);
  torch::NoGradGuard g;
  EXPECT_TRUE(torch::equal(model->forward(b).loss, imported->forward(b).loss));
  ModelFile reexported = imported->Export();
  reexported.provenance = back.provenance;
  EXPECT_EQ(SerializeModelFile(reexported), text);
  std::string corrupt = text;
  corrupt[corrupt.size() / 2] = corrupt[corrupt.size() / 2] == '1' ? '2' : '1';
  EXPECT_THROW(ParseModelFile(corrupt, "m.bdm"), io::InputError);
  EXPECT_THROW(ParseModelFile(text.substr(0, text.size() - 30), "m.bdm"), io::InputError);
  // A re-checksummed file with another version line: 3 is rejected naming it; 1 (no provenance
  // block) is the previous format and still loads.
  auto with_version = [](std::string t, const std::string& first_line, bool drop_provenance) {
    t.replace(0, t.find('\n'), first_line);
    if (drop_provenance) {
      const std::size_t p = t.find("provenance ");
      const std::size_t a = t.find("arrays ", p);
      t.erase(p, a - p);
    }
    const std::size_t cs = t.rfind("checksum ");
    return t.substr(0, cs) + fmt::format("checksum {:016x}\n", Fnv1a64(t.substr(0, cs)));
  };
  try {
    ParseModelFile(with_version(text, "beliefdrive-model 3", false), "m.bdm");
    FAIL();
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("version 3"), std::string::npos) << e.what();
  }
  const ModelFile v1 = ParseModelFile(with_version(text, "beliefdrive-model 1", true), "m.bdm");
  EXPECT_TRUE(v1.provenance.empty());
  EXPECT_EQ(v1.arrays.size(), back.arrays.size());
  ModelFile missing = back;
  missing.arrays.pop_back();
  EXPECT_THROW(ImportModel(missing), std::invalid_argument);
}

TEST(ModelConfig, YamlRoundTripAndErrors) {
  for (const auto& [name, c] : AblationVariants()) {
    const std::string text = ModelConfigToYaml(c);
    const ModelConfig back = ParseModelConfigYaml(text, name);
    EXPECT_EQ(ModelConfigToYaml(back), text) << name;
  }
  EXPECT_THROW(ParseModelConfigYaml("structure: {use_B: true}\n", "x.yaml"), io::InputError);
  try {
    ParseModelConfigYaml("sizes: {predictor_hidden: many}\n", "x.yaml");
    FAIL();
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("sizes.predictor_hidden"), std::string::npos) << e.what();
  }
  try {
    ParseModelConfigYaml("structure: {use_G: false, use_Qprime: false}\n", "x.yaml");
    FAIL();
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("use_Qprime"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ParseModelConfigYaml("structure: {pi: [p_x]}\n", "x.yaml"), io::InputError);
  EXPECT_THROW(ParseModelConfigYaml("architecture: {mean: gru}\n", "x.yaml"), io::InputError);
  EXPECT_EQ(ParseModelConfigYaml("init: {tau: none}\n", "x.yaml").init.tau, -1.0);
  EXPECT_THROW(HybridBeliefModel(ParseModelConfigYaml("", "x"), DefaultParams())->forward(TrajectoryBatch{}),
               std::invalid_argument);
}

}  // namespace
}  // namespace beliefdrive::learn
