// Delay models (paper, "Delay Models"): fitting zeta_e, zeta_delta and the brake/steering gamma
// constants by MSE on the delay states, engine: none, config keys, Train() leaving the delay
// models fixed outside TA, and the export round trip with learned delay networks.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/learn/delay_training.h"
#include "beliefdrive/learn/hybrid_model.h"
#include "beliefdrive/learn_data/model_config.h"
#include "beliefdrive/learn_data/model_file.h"
#include "beliefdrive/learn/torch_scalar.h"
#include "beliefdrive/learn/trainer.h"
#include "beliefdrive/math/rng.h"
#include "beliefdrive/vehicle/model.h"
#include "synthetic_batch.h"

namespace beliefdrive::learn {
namespace {

using torch::Tensor;
using namespace vehicle;

/// The brake and steering constants of the synthetic "truth": slower brake rise, faster fall, a
/// weaker steering actuator and less damping than DefaultParams().
Params<double> DelayTruth() {
  Params<double> p = DefaultParams();
  p.brake_rise_c0 = 4.0;
  p.brake_rise_c2 = -1.5;
  p.brake_fall_c0 = 10.0;
  p.brake_fall_c2 = -8.0;
  p.steer_gamma_c0 = 0.02;
  p.steer_gamma_c2 = -9000.0;
  p.steer_damping = 12.0;
  return p;
}

/// B trajectories of T steps of the delay states only, generated in double by
/// vehicle::DelayDerivatives (parametric delays with constants `truth`) and forward Euler, with
/// piecewise-constant random controls (held 0.1-0.5 s; brake and throttle exclusive) and a random
/// v_x walk. States outside (v_x, b, e, delta, ddelta) are 0; normal (0, 0, 1); no history.
TrajectoryBatch DelayBatch(int64_t B, int64_t T, uint64_t seed, const Params<double>& truth) {
  math::Rng rng(seed);
  math::UniformDistribution<double> u01(0.0, 1.0);
  math::NormalDistribution<double> normal(0.0, 1.0);
  ModelOptions opt;
  std::vector<double> X(static_cast<std::size_t>(B * (T + 1) * kStateSize), 0.0);
  std::vector<double> U(static_cast<std::size_t>(B * T * kControlSize), 0.0);
  for (int64_t b = 0; b < B; ++b) {
    State<double> x{};
    x[kVx] = 1.0 + 8.0 * u01(rng);
    x[kBrake] = 0.3 * u01(rng);
    x[kRpm] = 1500.0 + 3000.0 * u01(rng);
    x[kSteer] = 200.0 * (2.0 * u01(rng) - 1.0);
    Controls<double> c{};
    int hold = 0;
    for (int64_t t = 0; t <= T; ++t) {
      for (int k = 0; k < kStateSize; ++k) X[static_cast<std::size_t>((b * (T + 1) + t) * kStateSize + k)] = x[k];
      if (t == T) break;
      if (hold-- <= 0) {
        const bool braking = u01(rng) < 0.4;
        c[kThrottle] = braking ? 0.0 : u01(rng);
        c[kBrakeCommand] = braking ? u01(rng) : 0.0;
        c[kSteerCommand] = 2.0 * u01(rng) - 1.0;
        hold = 5 + static_cast<int>(rng() % 20);
      }
      for (int k = 0; k < kControlSize; ++k) U[static_cast<std::size_t>((b * T + t) * kControlSize + k)] = c[k];
      const DelayRates<double> r = DelayDerivatives<double, double>(truth, opt, x, c, LearnedTerms<double>::Zero(0.0));
      const double dt = opt.dt;
      x[kBrake] += r.brake_rate * dt;
      x[kRpm] += r.rpm_rate * dt;
      x[kSteer] += x[kSteerRate] * dt;
      x[kSteerRate] += r.steer_accel * dt;
      x[kVx] = std::max(0.0, x[kVx] + (3.0 * c[kThrottle] - 5.0 * c[kBrakeCommand] - 0.5) * dt + 0.05 * normal(rng));
    }
  }
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  TrajectoryBatch batch;
  batch.targets = torch::tensor(X, o).view({B, T + 1, kStateSize});
  batch.controls = torch::tensor(U, o).view({B, T, kControlSize});
  batch.x0 = batch.targets.select(1, 0).clone();
  batch.normal = torch::zeros({B, T, 3}, o).index_fill(2, torch::tensor({2}), 1.0);
  batch.history = torch::zeros({B, 0, kHistoryChannels}, o);
  return batch;
}


double Constant(const Params<double>& p, const std::string& name) {
  Params<double> copy = p;
  double out = std::nan("");
  ForEachParam(copy, [&](std::string_view n, double& v) {
    if (n == name) out = v;
  });
  return out;
}

/// Delay network parameters by name (cloned) and the delay fit constants.
std::map<std::string, Tensor> DelaySnapshot(HybridBeliefModel& m) {
  std::map<std::string, Tensor> out;
  for (const auto& item : m->named_parameters(true))
    if (item.key().rfind("delay.", 0) == 0) out[item.key()] = item.value().detach().clone();
  const Params<double> p = m->FitConstants();
  for (const auto& name : DelayFitConstantNames()) out["fit_" + name] = torch::tensor(Constant(p, name));
  return out;
}

// (a) Synthetic delay data with known brake/steering constants: the fit halves the brake and
// steering RMSE on held-out trajectories, moves the brake constants towards the truth, leaves the
// delay networks' requires_grad as it was, and repeats exactly for the same seed.
TEST(DelayTraining, FitRecoversSyntheticBrakeAndSteering) {
  torch::set_num_threads(1);
  const Params<double> truth = DelayTruth();
  const TrajectoryBatch train = DelayBatch(32, 100, 1, truth);
  const TrajectoryBatch val = DelayBatch(16, 100, 2, truth);
  DelayFitOptions o;
  o.epochs = 60;
  o.batch = 32;
  o.lr = 3e-2;
  o.seed = 3;
  torch::manual_seed(0);
  HybridBeliefModel model(ModelConfig{}, DefaultParams());
  const Params<double> start = model->FitConstants();
  const DelayFitSummary s = FitDelayModels(model, train, val, o);
  std::printf("%s", s.Report().c_str());
  EXPECT_EQ(s.train_windows, 64);
  EXPECT_EQ(s.val_windows, 32);
  EXPECT_EQ(s.horizon, 50);
  EXPECT_GT(s.val_before.brake, 0.02);  // the default constants are visibly wrong
  EXPECT_GT(s.val_before.steer, 5.0);
  EXPECT_LE(s.val_after.brake, 0.5 * s.val_before.brake);
  EXPECT_LE(s.val_after.steer, 0.5 * s.val_before.steer);
  EXPECT_LE(s.train_after.brake, 0.5 * s.train_before.brake);
  EXPECT_LE(s.train_after.steer, 0.5 * s.train_before.steer);
  EXPECT_TRUE(std::isfinite(s.val_after.rpm));
  EXPECT_LE(s.val_after.rpm, s.val_before.rpm * 1.05 + 1.0);  // the engine prior is already the truth
  // The summary's RMSE agrees with an independent evaluation of the fitted model.
  const DelayRmse again = EvaluateDelayModels(model, val, o.horizon);
  EXPECT_DOUBLE_EQ(again.brake, s.val_after.brake);
  // Brake constants move towards the truth (relative distance over the six).
  const Params<double> fitted = model->FitConstants();
  auto distance = [&](const Params<double>& p) {
    double d = 0.0;
    for (const char* n :
         {"brake_rise_c0", "brake_rise_c1", "brake_rise_c2", "brake_fall_c0", "brake_fall_c1", "brake_fall_c2"}) {
      const double t = Constant(truth, n);
      d += std::pow((Constant(p, n) - t) / std::max(1.0, std::abs(t)), 2);
    }
    return std::sqrt(d);
  };
  std::printf(
      "brake constants: relative distance to truth %.3f -> %.3f; rise c2 %.3f -> %.3f (truth %.3f), fall c2 "
      "%.3f -> %.3f (truth %.3f)\n",
      distance(start), distance(fitted), start.brake_rise_c2, fitted.brake_rise_c2, truth.brake_rise_c2,
      start.brake_fall_c2, fitted.brake_fall_c2, truth.brake_fall_c2);
  EXPECT_LT(distance(fitted), 0.7 * distance(start));
  EXPECT_LT(std::abs(fitted.brake_rise_c2 - truth.brake_rise_c2), std::abs(start.brake_rise_c2 - truth.brake_rise_c2));
  EXPECT_LT(std::abs(fitted.brake_fall_c2 - truth.brake_fall_c2), std::abs(start.brake_fall_c2 - truth.brake_fall_c2));
  EXPECT_NEAR(fitted.brake_rise_c2, truth.brake_rise_c2, 0.1 * std::abs(truth.brake_rise_c2));  // the max rates
  EXPECT_NEAR(fitted.brake_fall_c2, truth.brake_fall_c2, 0.1 * std::abs(truth.brake_fall_c2));
  // Non-delay constants untouched; the delay networks are fixed again for Train() (bline is not TA).
  EXPECT_EQ(fitted.tire_b, start.tire_b);
  EXPECT_EQ(fitted.rpm_time_constant, start.rpm_time_constant);
  for (const auto& t : model->DelayNetworkParameters()) EXPECT_FALSE(t.requires_grad());
  // Deterministic for a seed.
  DelayFitOptions shortrun = o;
  shortrun.epochs = 3;
  DelayFitSummary runs[2];
  for (auto& r : runs) {
    torch::manual_seed(0);
    HybridBeliefModel m(ModelConfig{}, DefaultParams());
    r = FitDelayModels(m, train, val, shortrun);
  }
  ASSERT_EQ(runs[0].val_loss.size(), 3u);
  for (int e = 0; e < 3; ++e) EXPECT_EQ(runs[0].val_loss[e], runs[1].val_loss[e]) << e;
  EXPECT_EQ(runs[0].val_after.steer, runs[1].val_after.steer);
}

// (b) engine: none: the rpm state is frozen at rpm_reference whatever the batch says, F_x follows
// the throttle directly, the forward pass is finite, and the delay fit reports no rpm RMSE.
TEST(DelayTraining, EngineNoneFreezesRpm) {
  ModelConfig c;
  c.delay.engine = EngineDelay::kNone;
  c.delay.rpm_reference = 2800.0;
  c.init.tau = 0.0;  // no history frames
  torch::manual_seed(1);
  HybridBeliefModel model(c, DefaultParams());
  EXPECT_TRUE(model->DynamicsOptions().learned_engine);
  for (const auto& item : model->named_parameters(true)) EXPECT_EQ(item.key().find("delay.engine"), std::string::npos);
  const TrajectoryBatch b = SyntheticBatch(3, 0, 12, 4);
  torch::NoGradGuard g;
  const ForwardResult r = model->forward(b);
  ASSERT_TRUE(torch::isfinite(r.loss).all().item<bool>());
  ASSERT_TRUE(torch::isfinite(r.means).all().item<bool>());
  EXPECT_TRUE(torch::equal(r.means.select(2, kRpm), torch::full({3, 13}, 2800.0, r.means.options())));
  // Other rpm values in the batch change nothing.
  TrajectoryBatch junk = b;
  junk.x0 = b.x0.clone();
  junk.targets = b.targets.clone();
  junk.x0.select(1, kRpm).copy_(500.0 + 6500.0 * torch::rand({3}, b.x0.options()));
  junk.targets.select(2, kRpm).copy_(500.0 + 6500.0 * torch::rand({3, 13}, b.x0.options()));
  const ForwardResult rj = model->forward(junk);
  EXPECT_TRUE(torch::equal(rj.loss, r.loss));
  EXPECT_TRUE(torch::equal(rj.means, r.means));
  // F_x = P(e_ref) P(u_t): less throttle, less speed after the horizon.
  TrajectoryBatch slow = b;
  slow.controls = b.controls.clone();
  slow.controls.select(2, kThrottle).mul_(0.3);
  const ForwardResult rs = model->forward(slow);
  EXPECT_LT(rs.means.select(1, 12).select(1, kVx).sum().item<double>(),
            r.means.select(1, 12).select(1, kVx).sum().item<double>() - 0.01);
  // The delay fit skips the engine.
  const TrajectoryBatch d = DelayBatch(8, 40, 5, DelayTruth());
  DelayFitOptions o;
  o.epochs = 2;
  const DelayFitSummary s = FitDelayModels(model, d, d, o);
  EXPECT_TRUE(std::isnan(s.val_after.rpm));
  EXPECT_TRUE(std::isfinite(s.val_after.brake) && std::isfinite(s.val_after.steer));
  EXPECT_EQ(s.horizon, 40);  // the batch horizon is shorter than the default 50
}

// (c) The delay keys round-trip through YAML; bad values are rejected naming the field.
TEST(DelayTraining, ConfigKeysRoundTripAndErrors) {
  const ModelConfig d;
  EXPECT_EQ(d.delay.engine, EngineDelay::kLearned);
  EXPECT_EQ(d.delay.steer, SteerDelay::kLearned);
  EXPECT_EQ(d.delay.rpm_reference, 3000.0);
  EXPECT_EQ(d.delay.widths, std::vector<int>{16});
  const ModelConfig c = ParseModelConfigYaml(
      "delay: {engine: parametric, steer: learned, rpm_reference: 2500, widths: [8, 4]}\n", "x.yaml");
  EXPECT_EQ(c.delay.engine, EngineDelay::kParametric);
  EXPECT_EQ(c.delay.steer, SteerDelay::kLearned);
  EXPECT_EQ(c.delay.rpm_reference, 2500.0);
  EXPECT_EQ(c.delay.widths, (std::vector<int>{8, 4}));
  const ModelConfig n = ParseModelConfigYaml("delay: {engine: none, steer: parametric, widths: []}\n", "x.yaml");
  EXPECT_EQ(n.delay.engine, EngineDelay::kNone);
  EXPECT_EQ(n.delay.steer, SteerDelay::kParametric);
  EXPECT_TRUE(n.delay.widths.empty());
  for (const ModelConfig& m : {d, c, n}) {
    const std::string text = ModelConfigToYaml(m);
    EXPECT_NE(text.find("delay:"), std::string::npos);
    const ModelConfig back = ParseModelConfigYaml(text, "rt");
    EXPECT_EQ(ModelConfigToYaml(back), text);
    EXPECT_EQ(back.delay.engine, m.delay.engine);
    EXPECT_EQ(back.delay.steer, m.delay.steer);
    EXPECT_EQ(back.delay.widths, m.delay.widths);
  }
  auto expect_error = [](const std::string& yaml, const std::string& field) {
    try {
      ParseModelConfigYaml(yaml, "x.yaml");
      ADD_FAILURE() << yaml << " was accepted";
    } catch (const io::InputError& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  expect_error("delay: {engine: turbo}\n", "delay.engine");
  expect_error("delay: {steer: none}\n", "delay.steer");
  expect_error("delay: {widths: [0]}\n", "delay.widths");
  expect_error("delay: {widths: 16}\n", "delay.widths");
  expect_error("delay: {rpm_reference: -1}\n", "delay.rpm_reference");
  expect_error("delay: {lag: 1}\n", "delay.lag");
  // Every preset lists the delay block.
  for (const auto& e : std::filesystem::directory_iterator(BELIEFDRIVE_MODEL_CONFIG_DIR)) {
    if (e.path().extension() != ".yaml") continue;
    std::ifstream f(e.path());
    std::stringstream ss;
    ss << f.rdbuf();
    EXPECT_NE(ss.str().find("\ndelay:\n"), std::string::npos) << e.path();
  }
}

// (d) Train() leaves the delay networks and constants unchanged outside TA, and changes them in TA.
TEST(DelayTraining, TrainChangesDelayModelsOnlyInTrainAll) {
  torch::set_num_threads(1);
  const TrajectoryBatch train = SyntheticBatch(4, 10, 8, 11);
  const TrajectoryBatch val = SyntheticBatch(2, 10, 8, 12);
  for (const LossMode mode : {LossMode::kBaseline, LossMode::kTrainAll}) {
    ModelConfig c;
    c.loss.mode = mode;
    c.training.epochs = 2;
    c.training.batch = 2;
    c.training.lr = 1e-2;
    torch::manual_seed(2);
    HybridBeliefModel model(c, DefaultParams());
    const auto before = DelaySnapshot(model);
    ASSERT_GT(before.size(), DelayFitConstantNames().size());  // networks present
    Train(model, train, val, TrainOptions{});
    const auto after = DelaySnapshot(model);
    int changed_nets = 0, changed_constants = 0;
    for (const auto& [name, t] : before) {
      if (torch::equal(t, after.at(name))) continue;
      (name.rfind("fit_", 0) == 0 ? changed_constants : changed_nets)++;
    }
    if (mode == LossMode::kBaseline) {
      EXPECT_EQ(changed_nets, 0);
      EXPECT_EQ(changed_constants, 0);
    } else {
      EXPECT_GT(changed_nets, 0);
      EXPECT_GT(changed_constants, 0);  // steering gamma / damping (the data has no braking)
    }
  }
}

// (e) Export -> text -> import with perturbed learned delay networks reproduces forward() exactly;
// files without a delay block (written before it existed) load with parametric delays;
// CopyDelayModels transfers a fit between models of equal delay configs.
TEST(DelayTraining, ExportImportAndCopyDelayModels) {
  ModelConfig c;
  c.delay.widths = {8, 6};
  torch::manual_seed(7);
  HybridBeliefModel model(c, DefaultParams());
  {
    torch::NoGradGuard g;
    for (auto& p : model->parameters()) p.add_(0.05 * torch::randn_like(p));
    for (auto& b : model->named_buffers(true))
      if (b.key() == "fit_brake_rise_c2" || b.key() == "fit_steer_gamma_c2") b.value().mul_(1.3);
  }
  const ModelFile file = model->Export();
  for (const char* n : {"delay.engine.l0.weight", "delay.engine.l2.bias", "delay.steer.l1.weight"})
    EXPECT_NE(file.Find(n), nullptr) << n;
  const std::string text = SerializeModelFile(file);
  HybridBeliefModel imported = ImportModel(ParseModelFile(text, "m.bdm"));
  EXPECT_EQ(imported->FitConstants().brake_rise_c2, model->FitConstants().brake_rise_c2);
  const TrajectoryBatch b = SyntheticBatch(2, 10, 6, 9);
  {
    torch::NoGradGuard g;
    const ForwardResult r0 = model->forward(b), r1 = imported->forward(b);
    EXPECT_TRUE(torch::equal(r0.loss, r1.loss));
    EXPECT_TRUE(torch::equal(r0.means, r1.means));
    // The delay networks matter: parametric delays give other means.
    ModelConfig pc = c;
    pc.delay.engine = EngineDelay::kParametric;
    pc.delay.steer = SteerDelay::kParametric;
    HybridBeliefModel parametric(pc, model->FitConstants());
    auto params = parametric->named_parameters(true);
    for (const auto& item : model->named_parameters(true))
      if (Tensor* t = params.find(item.key())) t->copy_(item.value());
    EXPECT_FALSE(torch::allclose(parametric->forward(b).means, r0.means));
  }
  EXPECT_EQ(SerializeModelFile(imported->Export()), text);

  // A file whose config has no delay block: parametric delays (their meaning before the block).
  ModelConfig pc = c;
  pc.delay.engine = EngineDelay::kParametric;
  pc.delay.steer = SteerDelay::kParametric;
  HybridBeliefModel old(pc, DefaultParams());
  std::string t = SerializeModelFile(old->Export());
  const std::size_t config_line = t.find("config ");
  const std::size_t config_start = t.find('\n', config_line) + 1;
  const std::size_t config_size = std::stoul(t.substr(config_line + 7));
  std::string config = t.substr(config_start, config_size);
  const std::size_t d0 = config.find("delay:\n");
  ASSERT_NE(d0, std::string::npos);
  std::size_t d1 = config.find('\n', d0) + 1;
  while (d1 < config.size() && config.compare(d1, 2, "  ") == 0) d1 = config.find('\n', d1) + 1;
  config.erase(d0, d1 - d0);
  ASSERT_EQ(config.find("delay"), std::string::npos);
  std::string body = t.substr(0, config_line) + fmt::format("config {}\n", config.size()) + config +
                     t.substr(config_start + config_size, t.rfind("checksum ") - (config_start + config_size));
  body += fmt::format("checksum {:016x}\n", Fnv1a64(body));
  const ModelFile legacy = ParseModelFile(body, "old.bdm");
  EXPECT_EQ(legacy.config.delay.engine, EngineDelay::kParametric);
  EXPECT_EQ(legacy.config.delay.steer, SteerDelay::kParametric);
  EXPECT_NO_THROW(ImportModel(legacy));

  // CopyDelayModels.
  ModelConfig other = c;
  other.loss.mode = LossMode::kTrainAll;  // a different variant, same delay block
  torch::manual_seed(8);
  HybridBeliefModel dst(other, DefaultParams());
  CopyDelayModels(model, dst);
  const auto a = DelaySnapshot(model), z = DelaySnapshot(dst);
  ASSERT_EQ(a.size(), z.size());
  for (const auto& [name, v] : a) EXPECT_TRUE(torch::equal(v, z.at(name))) << name;
  EXPECT_NE(dst->FitConstants().tire_b, model->FitConstants().tire_b);  // only the delay part is copied
  EXPECT_THROW(CopyDelayModels(model, old), std::invalid_argument);
}

}  // namespace
}  // namespace beliefdrive::learn
