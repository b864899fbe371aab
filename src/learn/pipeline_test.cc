// Tests of the learning pipeline glue: datasets -> batches, evaluation metrics against an
// independent double-precision computation, calibration on samples drawn from the predicted
// Gaussians, and the report files.
#include "beliefdrive/learn/pipeline.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"
#include "beliefdrive/vehicle/params.h"

namespace beliefdrive::learn {
namespace {

namespace fs = std::filesystem;
using torch::Tensor;

/// value of channel c at row k of segment s: distinct for every (segment, row, channel).
double Code(size_t s, size_t k, ChannelId c) { return 1e5 * static_cast<double>(s) + 100.0 * static_cast<double>(k) + static_cast<int>(c); }

/// A dataset of `segments` hand-made segments of `rows` rows at dt 0.02 with every model channel
/// (or all but `missing`), values Code(segment, row, channel).
Dataset SyntheticDataset(size_t segments, size_t rows, double horizon_s, double history_s,
                         ChannelId missing = kChannelCount) {
  Dataset d;
  d.options.dt = 0.02;
  d.options.horizon_s = horizon_s;
  d.options.history_s = history_s;
  d.options.stride_steps = 5;
  for (size_t s = 0; s < segments; ++s) {
    LogInfo info;
    info.source = "log" + std::to_string(s) + ".csv";
    Segment seg;
    seg.source = info.source;
    seg.log_index = s;
    seg.t0 = 10.0 * static_cast<double>(s);
    seg.dt = 0.02;
    for (ChannelId c : ModelChannels()) {
      if (c == missing) continue;
      seg.channels.push_back(c);
      info.status[static_cast<size_t>(c)] = ChannelStatus::kMeasured;
    }
    for (size_t k = 0; k < rows; ++k)
      for (ChannelId c : seg.channels) seg.data.push_back(Code(s, k, c));
    d.logs.push_back(info);
    d.segments.push_back(seg);
  }
  return d;
}

ModelConfig LoadPreset(const std::string& name) {
  return LoadModelConfigYaml(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/models/" + name + ".yaml");
}

TEST(ChiSquare4Quantile, InvertsTheCdfComputedByQuadrature) {
  // Independent CDF: Simpson's rule on the chi^2_4 density x/4 exp(-x/2).
  auto cdf = [](double x) {
    const int n = 2000;
    const double h = x / n;
    double sum = 0.0;
    for (int i = 0; i <= n; ++i) {
      const double t = i * h, f = t / 4.0 * std::exp(-t / 2.0);
      sum += f * (i == 0 || i == n ? 1.0 : (i % 2 ? 4.0 : 2.0));
    }
    return sum * h / 3.0;
  };
  for (double p : {0.05, 0.5, 0.68, 0.95, 0.99}) EXPECT_NEAR(cdf(ChiSquare4Quantile(p)), p, 1e-9) << p;
  EXPECT_NEAR(ChiSquare4Quantile(0.95), 9.487729, 1e-5);  // tables
  EXPECT_THROW(ChiSquare4Quantile(1.0), std::invalid_argument);
}

TEST(MakeBatch, PlacesHistoryStartHorizonAndTargetsFromTheWindows) {
  // 0.1 s history (5 steps) and 0.2 s horizon (10 steps): windows of 16 rows, stride 5.
  const Dataset d = SyntheticDataset(2, 40, 0.2, 0.1);
  ModelConfig c = LoadPreset("bline");
  c.init.tau = 0.06;  // the model reads the last 3 of the 5 history frames
  std::vector<TrajectoryOrigin> origins;
  const TrajectoryBatch b = MakeBatch(d, c, 8, &origins);
  // (40 - 16) / 5 + 1 = 5 windows per segment
  ASSERT_EQ(b.batch(), 10);
  ASSERT_EQ(origins.size(), 10u);
  EXPECT_EQ(b.horizon(), 8);
  EXPECT_EQ(b.history.size(1), 3);
  std::string error;
  ASSERT_TRUE(b.IsValid(&error)) << error;
  for (int64_t i : {0, 7}) {
    const size_t s = static_cast<size_t>(i / 5), start = static_cast<size_t>(i % 5) * 5;
    const size_t k0 = start + 5;  // row of x_0
    EXPECT_EQ(origins[static_cast<size_t>(i)].source, d.segments[s].source);
    EXPECT_NEAR(origins[static_cast<size_t>(i)].t0, 10.0 * static_cast<double>(s) + 0.02 * static_cast<double>(k0), 1e-12);
    EXPECT_EQ(b.x0[i][vehicle::kVy].item<double>(), Code(s, k0, kChVy));
    EXPECT_EQ(b.history[i][0][kHistControl + 1].item<double>(), Code(s, k0 - 3, kChBrakeCmd));
    EXPECT_EQ(b.history[i][2][kHistNormal + 2].item<double>(), Code(s, k0 - 1, kChEtaZ));
    EXPECT_EQ(b.controls[i][0][2].item<double>(), Code(s, k0, kChSteerCmd));
    EXPECT_EQ(b.normal[i][7][0].item<double>(), Code(s, k0 + 7, kChEtaX));
    EXPECT_EQ(b.targets[i][0][vehicle::kPx].item<double>(), Code(s, k0, kChPx));
    EXPECT_EQ(b.targets[i][8][vehicle::kPitchRate].item<double>(), Code(s, k0 + 8, kChPitchRate));
  }
  // A model without init network reads no history; one needing more history than loaded fails.
  ModelConfig none = c;
  none.init.tau = -1.0;
  none.architecture.mean = NetKind::kLstm;
  none.architecture.uncertainty = NetKind::kLstm;
  EXPECT_EQ(MakeBatch(d, none, 0, nullptr).history.size(1), 0);
  c.init.tau = 0.2;
  EXPECT_THROW(MakeBatch(d, c, 0, nullptr), std::invalid_argument);
  EXPECT_THROW(MakeBatch(d, none, 11, nullptr), std::invalid_argument);  // horizon beyond the dataset's
}

TEST(MakeBatch, NamesAMissingChannelAndTheLog) {
  const Dataset d = SyntheticDataset(1, 30, 0.2, 0.2, kChVy);
  try {
    MakeBatch(d, LoadPreset("bline"), 0, nullptr);
    FAIL() << "a dataset without v_y was accepted";
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'v_y'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("log0.csv"), std::string::npos) << e.what();
  }
}

TEST(MakeBatch, RpmIsRequiredOnlyByModelsThatReadIt) {
  const Dataset d = SyntheticDataset(1, 30, 0.2, 0.0, kChRpm);
  try {
    MakeBatch(d, LoadPreset("bline"), 0, nullptr);
    FAIL() << "the vehicle model accepted a log without rpm";
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'rpm'"), std::string::npos) << e.what();
  }
  const TrajectoryBatch b = MakeBatch(d, LoadPreset("constant_velocity"), 0, nullptr);
  EXPECT_EQ(b.x0.select(1, vehicle::kRpm).abs().max().item<double>(), 0.0);
  EXPECT_EQ(b.x0[0][vehicle::kSteer].item<double>(), Code(0, 0, kChSteer));  // columns after rpm stay aligned
  EXPECT_EQ(b.controls[0][0][0].item<double>(), Code(0, 0, kChThrottle));
}

TEST(SharedLoaderConfig, TakesTheLongestHistoryAndARpmReader) {
  const ModelConfig cv = LoadPreset("constant_velocity");
  ModelConfig long_tau = LoadPreset("bline");
  long_tau.init.tau = 0.5;
  double history = -1.0;
  const ModelConfig loader = SharedLoaderConfig({cv, long_tau, LoadPreset("bline")}, &history);
  EXPECT_DOUBLE_EQ(history, 0.5);
  EXPECT_TRUE(ModelReadsRpm(loader));
  SharedLoaderConfig({cv}, &history);
  EXPECT_DOUBLE_EQ(history, 0.0);  // no init network
  ModelConfig other_dt = cv;
  other_dt.dt = 0.04;
  EXPECT_THROW(SharedLoaderConfig({cv, other_dt}, nullptr), std::invalid_argument);
  EXPECT_THROW(SharedLoaderConfig({}, nullptr), std::invalid_argument);
}

TEST(SubsetBatch, IsDeterministicSortedAndSized) {
  const Dataset d = SyntheticDataset(3, 60, 0.2, 0.0);
  std::vector<TrajectoryOrigin> o1, o2, o3;
  const TrajectoryBatch all = MakeBatch(d, LoadPreset("constant_velocity"), 0, &o1);
  o2 = o1;
  o3 = o1;
  const TrajectoryBatch a = SubsetBatch(all, &o1, 7, 42, false), b = SubsetBatch(all, &o2, 7, 42, false);
  const TrajectoryBatch e = SubsetBatch(all, &o3, 7, 0, true);
  ASSERT_EQ(a.batch(), 7);
  EXPECT_TRUE(torch::equal(a.x0, b.x0));
  ASSERT_EQ(o1.size(), 7u);
  for (size_t i = 1; i < o1.size(); ++i) EXPECT_LT(o1[i - 1].source + std::to_string(o1[i - 1].t0 + 1e3),
                                                   o1[i].source + std::to_string(o1[i].t0 + 1e3));
  EXPECT_EQ(e.batch(), 7);
  EXPECT_EQ(e.x0[0][0].item<double>(), all.x0[0][0].item<double>());
  EXPECT_EQ(SubsetBatch(all, nullptr, 0, 1, false).batch(), all.batch());
}

/// A constant-velocity batch from random initial states (targets filled in by the caller).
TrajectoryBatch CvBatch(int64_t B, int64_t T, uint64_t seed) {
  torch::manual_seed(seed);
  TrajectoryBatch b;
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  b.x0 = torch::zeros({B, vehicle::kStateSize}, o);
  // (uniform_ trips a GCC 12 -Wmaybe-uninitialized false positive in c10 under the sanitizers)
  auto uniform = [&](double lo, double hi) { return lo + (hi - lo) * torch::rand({B}, o); };
  b.x0.select(1, vehicle::kVx).copy_(uniform(1.0, 8.0));
  b.x0.select(1, vehicle::kVy).copy_(uniform(-0.5, 0.5));
  b.x0.select(1, vehicle::kYawRate).copy_(uniform(-0.3, 0.3));
  b.x0.select(1, vehicle::kYaw).copy_(uniform(-3.0, 3.0));
  b.history = torch::zeros({B, 0, kHistoryChannels}, o);
  b.controls = torch::zeros({B, T, 3}, o);
  b.normal = torch::zeros({B, T, 3}, o).index_fill(2, torch::tensor({2}), 1.0);
  b.targets = b.x0.unsqueeze(1).repeat({1, T + 1, 1});
  return b;
}

TEST(Evaluate, MatchesAnIndependentDoublePrecisionComputation) {
  HybridBeliefModel model(LoadPreset("constant_velocity"), vehicle::DefaultParams());
  TrajectoryBatch b = CvBatch(6, 12, 3);
  b.targets = b.targets + 0.05 * torch::randn_like(b.targets);
  b.targets.select(1, 0).copy_(b.x0);
  ForwardResult ref;
  {
    torch::NoGradGuard g;
    ref = model->forward(b);
  }
  const EvalResult r = Evaluate(model, b, {}, 4);  // two chunks
  ASSERT_EQ(r.trajectories.size(), 6u);
  const double chi95 = ChiSquare4Quantile(0.95);
  double inside_all = 0;
  std::vector<double> inside_by_step(12, 0.0);
  for (int64_t i = 0; i < 6; ++i) {
    int inside = 0;
    for (int64_t t = 1; t <= 12; ++t) {
      Eigen::Matrix4d P;
      Eigen::Vector4d e;
      for (int r4 = 0; r4 < 4; ++r4)
        for (int c4 = 0; c4 < 4; ++c4) P(r4, c4) = ref.covariances[i][t][r4][c4].item<double>();
      const int idx[4] = {vehicle::kPx, vehicle::kPy, vehicle::kYaw, vehicle::kVx};
      for (int k = 0; k < 4; ++k) e(k) = b.targets[i][t][idx[k]].item<double>() - ref.means[i][t][idx[k]].item<double>();
      const bool in = e.dot(P.inverse() * e) <= chi95;
      inside += in;
      inside_by_step[static_cast<size_t>(t - 1)] += in ? 1.0 / 6.0 : 0.0;
    }
    inside_all += inside;
    const auto& m = r.trajectories[static_cast<size_t>(i)];
    EXPECT_NEAR(m.inside_95, inside / 12.0, 1e-12);
    EXPECT_NEAR(m.nll, ref.nll[i].item<double>(), 1e-9);
    const double dx = b.targets[i][12][vehicle::kPx].item<double>() - ref.means[i][12][vehicle::kPx].item<double>();
    const double dy = b.targets[i][12][vehicle::kPy].item<double>() - ref.means[i][12][vehicle::kPy].item<double>();
    EXPECT_NEAR(m.final_error[0], std::hypot(dx, dy), 1e-12);
    EXPECT_NEAR(m.final_error[2], std::abs(b.targets[i][12][vehicle::kVx].item<double>() -
                                           ref.means[i][12][vehicle::kVx].item<double>()), 1e-12);
  }
  EXPECT_NEAR(r.summary.coverage_95, inside_all / 72.0, 1e-12);
  ASSERT_EQ(r.summary.coverage_95_by_step.size(), 12u);
  ASSERT_EQ(r.summary.coverage_68_by_step.size(), 12u);
  for (size_t t = 0; t < 12; ++t) EXPECT_NEAR(r.summary.coverage_95_by_step[t], inside_by_step[t], 1e-12) << t;
  std::vector<double> nll;
  for (int64_t i = 0; i < 6; ++i) nll.push_back(ref.nll[i].item<double>());
  std::sort(nll.begin(), nll.end());
  EXPECT_NEAR(r.summary.median_nll, 0.5 * (nll[2] + nll[3]), 1e-9);
  EXPECT_NEAR(r.summary.p75_nll, nll[3] + 0.75 * (nll[4] - nll[3]), 1e-9);
  EXPECT_TRUE(std::isfinite(r.summary.median_final_error[kFinalRpm]));
}

// The paper's reported value (NLL + c_pi term) next to the NLL, and no rpm error without rpm.
TEST(Evaluate, ReportsTheLossWithItsRegularisationAndNoErrorForAnAbsentChannel) {
  ModelConfig c = LoadPreset("bline");
  ASSERT_NE(c.loss.mode, LossMode::kLess);  // a c_pi term to report
  torch::manual_seed(4);
  HybridBeliefModel model(c, vehicle::DefaultParams());
  TrajectoryBatch b = CvBatch(4, 10, 3);
  b.x0.select(1, vehicle::kRpm).fill_(3000.0);
  b.targets = b.x0.unsqueeze(1).repeat({1, 11, 1});
  const int64_t H = c.HasInitNetwork() ? std::llround(c.init.tau / c.dt) : 0;
  b.history = torch::cat({b.x0.unsqueeze(1).repeat({1, H, 1}),
                          torch::zeros({4, H, kHistoryChannels - vehicle::kStateSize}, torch::kFloat64)},
                         2);
  b.history.select(2, kHistNormal + 2).fill_(1.0);
  b.targets = b.targets + 0.05 * torch::randn_like(b.targets);
  b.targets.select(1, 0).copy_(b.x0);
  ForwardResult ref;
  {
    torch::NoGradGuard g;
    ref = model->forward(b);
  }
  const EvalResult r = Evaluate(model, b, {});
  double reg_sum = 0.0;
  for (int64_t i = 0; i < 4; ++i) {
    const auto& m = r.trajectories[static_cast<size_t>(i)];
    EXPECT_NEAR(m.loss, ref.nll[i].item<double>() + ref.reg[i].item<double>(), 1e-9);
    reg_sum += ref.reg[i].item<double>();
  }
  EXPECT_GT(reg_sum, 0.0);  // the two metrics differ here
  EXPECT_GT(r.summary.mean_loss, r.summary.mean_nll);
  b.rpm_measured = false;
  const EvalResult no_rpm = Evaluate(model, b, {}, 3);
  EXPECT_TRUE(std::isnan(no_rpm.summary.median_final_error[kFinalRpm]));
  EXPECT_TRUE(std::isnan(no_rpm.trajectories[0].final_error[kFinalRpm]));
  EXPECT_EQ(no_rpm.summary.median_final_error[0], r.summary.median_final_error[0]);
  const std::string json = SummaryJson({no_rpm});
  EXPECT_NE(json.find("\"median_final_rpm_error\": null"), std::string::npos) << json;
}

TEST(Evaluate, CoverageMatchesNominalOnSamplesFromThePredictedGaussians) {
  HybridBeliefModel model(LoadPreset("constant_velocity"), vehicle::DefaultParams());
  TrajectoryBatch b = CvBatch(64, 60, 5);
  ForwardResult ref;
  {
    torch::NoGradGuard g;
    ref = model->forward(b);
  }
  // x~ = mean + L z with z ~ N(0, I): exactly the predicted distribution at every step.
  const Tensor L = torch::linalg_cholesky(ref.covariances.slice(1, 1));
  const Tensor z = torch::randn({64, 60, 4, 1}, torch::kFloat64);
  const Tensor x = ref.means.slice(1, 1).index_select(2, torch::tensor({0, 1, 2, 3})) + torch::matmul(L, z).squeeze(-1);
  b.targets.slice(1, 1).slice(2, 0, 4).copy_(x);  // p_x, p_y, yaw, v_x are state indices 0..3
  const EvalSummary s = Evaluate(model, b, {}).summary;
  // 3840 samples: the standard error of a proportion near 0.7 is ~0.0074.
  EXPECT_NEAR(s.coverage_68, 0.68, 0.03);
  EXPECT_NEAR(s.coverage_95, 0.95, 0.015);
  for (size_t k = 0; k < 4; ++k) {
    EXPECT_NEAR(s.marginal_1sigma[k], 0.6827, 0.03) << k;
    EXPECT_NEAR(s.marginal_2sigma[k], 0.9545, 0.015) << k;
  }
  // An overconfident model (errors 3x the predicted sigma) covers far less.
  b.targets.slice(1, 1).slice(2, 0, 4).copy_(ref.means.slice(1, 1).slice(2, 0, 4) +
                                              3.0 * torch::matmul(L, z).squeeze(-1));
  EXPECT_LT(Evaluate(model, b, {}).summary.coverage_95, 0.3);
}

/// Shifts `truth`'s log process-noise scale by `offset` (Q x e^offset) and replaces b's x~ targets
/// at t = 1..T by draws from its predicted Gaussians. (A random walk with the model's increments,
/// x_t = mean_t + a sum of N(0, P_t - P_t-1) steps, would need the increments; sampling each step
/// from N(mean_t, P_t) gives the same marginals.)
void DrawTargetsWithScaledNoise(HybridBeliefModel& truth, double offset, TrajectoryBatch* b) {
  torch::NoGradGuard g;
  for (auto& item : truth->named_parameters(true))
    if (item.key() == "noise_log_c_kappa") item.value().add_(offset);
  const ForwardResult ref = truth->forward(*b);
  const Tensor L = torch::linalg_cholesky(ref.covariances.slice(1, 1));
  const Tensor z = torch::randn({b->batch(), b->horizon(), 4, 1}, torch::kFloat64);
  b->targets.slice(1, 1).slice(2, 0, 4).copy_(ref.means.slice(1, 1).slice(2, 0, 4) + torch::matmul(L, z).squeeze(-1));
}

TEST(CalibrateNoiseScale, FindsTheNoiseLevelOfTheData) {
  // Data drawn from the model's Gaussians with Q scaled by e^3 and P0 small: the calibrated
  // offset must land near 3 and lower the NLL.
  ModelConfig c = LoadPreset("constant_velocity");
  c.init.p0 = P0Mode::kFixed;
  HybridBeliefModel truth(c, vehicle::DefaultParams());
  TrajectoryBatch b = CvBatch(32, 40, 9);
  DrawTargetsWithScaledNoise(truth, 3.0, &b);
  HybridBeliefModel model(c, vehicle::DefaultParams());
  double before = 0.0;
  {
    torch::NoGradGuard g;
    before = model->forward(b).nll.mean().item<double>();
  }
  const double offset = CalibrateNoiseScale(model, b);
  EXPECT_NEAR(offset, 3.0, 0.3);
  torch::NoGradGuard g;
  EXPECT_LT(model->forward(b).nll.mean().item<double>(), before);
}

TEST(CalibrateCoverage, FindsTheNoiseLevelThatGivesTheTargetCoverage) {
  // Data drawn from the model's Gaussians with Q scaled by e^3: a model at the original scale is
  // overconfident; the offset that brings coverage_95 to 0.95 must be ~3 (and then coverage_68 is
  // nominal too), and the true model needs ~0. P0 tiny, so that Q sets P at every step
  // (an unscaled P0 would dominate the first steps and blur the offset).
  ModelConfig c = LoadPreset("constant_velocity");
  c.init.p0 = P0Mode::kFixed;
  c.init.p0_fixed = 1e-9;
  HybridBeliefModel truth(c, vehicle::DefaultParams());
  TrajectoryBatch b = CvBatch(32, 40, 9);
  torch::manual_seed(4);
  DrawTargetsWithScaledNoise(truth, 3.0, &b);
  HybridBeliefModel model(c, vehicle::DefaultParams());
  const CoverageCalibration r95 = CalibrateCoverage(model, b, 0.95, 0.002);
  EXPECT_TRUE(r95.applied);
  EXPECT_LT(r95.coverage_before, 0.6);
  EXPECT_NEAR(r95.coverage_after, 0.95, 0.002);
  EXPECT_NEAR(Evaluate(model, b, {}).summary.coverage_95, 0.95, 0.002);  // the model keeps the offset
  EXPECT_NEAR(r95.offset, 3.0, 0.5);
  // Gaussian errors: the scale that fixes the 95 % ellipsoid fixes the 68 % one too.
  EXPECT_NEAR(Evaluate(model, b, {}).summary.coverage_68, 0.68, 0.04);
  // A lower target for the 95 % ellipsoid takes less noise (the coverage is monotone in it).
  HybridBeliefModel narrower(c, vehicle::DefaultParams());
  const CoverageCalibration r80 = CalibrateCoverage(narrower, b, 0.80, 0.005);
  EXPECT_NEAR(r80.coverage_after, 0.80, 0.005);
  EXPECT_LT(r80.offset, r95.offset - 0.3);
  // The true model is already calibrated (within the sampling error of 1,280 points).
  const CoverageCalibration again = CalibrateCoverage(truth, b, 0.95, 0.002);
  EXPECT_NEAR(again.offset, 0.0, 0.5);
  EXPECT_THROW(CalibrateCoverage(model, b, 1.0), std::invalid_argument);
}

TEST(CalibrateRollNoise, FindsTheSideSlopeGainOfTheData) {
  // Half the trajectories on ground that rolls (eta_y = 0.4), half level; targets drawn from a
  // model whose Q is 1 + 200 eta_y^4 = 6.1 times larger on the slope. A model without the gain
  // covers the sloped errors worse; the calibrated gain must land near 200 and equalise the groups,
  // and the level group, where the inflation is exactly 1, must not move at all.
  ModelConfig c = LoadPreset("constant_velocity");
  c.init.p0 = P0Mode::kFixed;
  c.init.p0_fixed = 1e-9;
  TrajectoryBatch b = CvBatch(64, 40, 11);
  b.normal.slice(0, 0, 32).select(2, 1).fill_(0.4);
  b.normal.slice(0, 0, 32).select(2, 2).fill_(std::sqrt(1.0 - 0.16));
  HybridBeliefModel truth(c, vehicle::DefaultParams());
  truth->set_roll_gain(200.0);
  torch::manual_seed(5);
  DrawTargetsWithScaledNoise(truth, 0.0, &b);
  HybridBeliefModel model(c, vehicle::DefaultParams());
  const RollNoiseCalibration r = CalibrateRollNoise(model, b, 0.2955, 0.005, 20);
  EXPECT_EQ(r.sloped, 32);
  EXPECT_EQ(r.level, 32);
  ASSERT_TRUE(r.applied);
  EXPECT_LT(r.sloped_before, r.level_before - 0.1);
  EXPECT_NEAR(r.sloped_after, r.level_after, 0.01);
  EXPECT_GT(r.gain, 100.0);
  EXPECT_LT(r.gain, 400.0);
  EXPECT_DOUBLE_EQ(r.level_after, r.level_before);
  EXPECT_DOUBLE_EQ(model->roll_gain(), r.gain);
  // The gain travels through the model file and back.
  EXPECT_DOUBLE_EQ(ImportModel(model->Export())->roll_gain(), r.gain);
  EXPECT_THROW(model->set_roll_gain(-1.0), std::invalid_argument);
  // Too few sloped trajectories: nothing to compare, nothing changed.
  HybridBeliefModel flat(c, vehicle::DefaultParams());
  const RollNoiseCalibration none = CalibrateRollNoise(flat, b.Slice(32, 64), 0.2955, 0.005, 20);
  EXPECT_FALSE(none.applied);
  EXPECT_EQ(none.sloped, 0);
  EXPECT_EQ(flat->roll_gain(), 0.0);
}

std::string ReadFile(const fs::path& p) {
  std::ifstream f(p);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

TEST(WriteEvalReport, WritesSummaryJsonAndCsvPerModel) {
  EvalResult a, b;
  a.summary.model = "bline";
  a.summary.median_nll = -12.5;
  a.summary.coverage_95 = 0.93;
  a.trajectories.push_back({{"x.csv", 1.5}, -12.5, -10.25, {1, 2, 3, 4, 5, 6, 7}, 0.7, 0.9});
  b = a;
  b.summary.model = "parametric";
  b.summary.median_nll = 40.0;
  const io::TempDir tmp("pipeline_test");  // unique: concurrent test runs never share it
  const fs::path dir = tmp.path() / "report";
  const auto one = SummaryJson({a});
  EXPECT_NE(one.find("\"median_nll\": -12.5"), std::string::npos) << one;
  EXPECT_NE(one.find("\"coverage_95\": 0.93"), std::string::npos);
  EXPECT_EQ(one.find("\"models\""), std::string::npos);
  const auto files = WriteEvalReport(dir.string(), {a, b}, false);
  EXPECT_EQ(files.size(), 3u);
  const std::string json = ReadFile(dir / "summary.json");
  EXPECT_NE(json.find("\"models\": [\"bline\", \"parametric\"]"), std::string::npos) << json;
  EXPECT_NE(json.find("\"parametric\": {"), std::string::npos);
  EXPECT_NE(json.find("\"median_nll\": 40"), std::string::npos);
  // One key per error, variable then unit; the distance error only once.
  for (const char* key : {"\"median_final_distance_error_m\"", "\"mean_final_yaw_rate_error_radps\"",
                          "\"median_final_rpm_error\"", "\"median_loss\""})
    EXPECT_NE(json.find(key), std::string::npos) << key << " in " << json;
  EXPECT_EQ(json.find("distance_m_error"), std::string::npos) << json;
  const std::string csv = ReadFile(dir / "bline" / "trajectories.csv");
  EXPECT_EQ(csv.substr(0, csv.find('\n')),
            "trajectory,source,t0_s,nll,loss,final_distance_m,final_yaw_rad,final_v_x_mps,final_v_y_mps,"
            "final_yaw_rate_radps,final_steer_deg,final_rpm,inside_68,inside_95");
  EXPECT_NE(csv.find("0,x.csv,1.5,-12.5,-10.25,1,2,3,4,5,6,7,0.7,0.9"), std::string::npos) << csv;
  EXPECT_THROW(WriteEvalReport(dir.string(), {a, a}, false), std::invalid_argument);  // duplicate names
  a.summary.model = "../up";
  EXPECT_THROW(WriteEvalReport(dir.string(), {a}, false), std::invalid_argument);
}

}  // namespace
}  // namespace beliefdrive::learn
