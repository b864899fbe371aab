// Controller tests: the MPPI update against closed forms, Savitzky-Golay, warm start, safety
// (NaN state, map and model output), the bicycle on known problems, the paper's cost terms against
// hand-computed values, the risk measure's limits through the cost, the sigma-point scale's effect
// on the plan, thread independence, and the controller YAML.
#include <gtest/gtest.h>

#include <bit>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <numbers>
#include <numeric>

#include "beliefdrive/control/benchmark.h"
#include "beliefdrive/control/bicycle.h"
#include "beliefdrive/control/config.h"
#include "beliefdrive/control/mppi.h"
#include "beliefdrive/control/recovery.h"
#include "beliefdrive/control/rzr.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"
#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::control {
namespace {

namespace L = terrain::layers;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string ModelPath(const std::string& name) { return std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/" + name; }

/// A flat map with a lethal layer (0 everywhere) and elevation 0.
terrain::GridMap OpenMap(double length = 80.0) {
  terrain::GridMap map("world", Eigen::Vector2d(length / 2 - 10.0, 0.0), Eigen::Vector2d(length, 40.0), 0.25);
  map.Add(L::kElevation, 0.0f);
  map.Add(L::kLethal, 0.0f);
  map.Add(L::kRisk, 0.0f);
  terrain::ComputeNormals(map, {});
  return map;
}

void AddDisc(terrain::GridMap& map, double cx, double cy, double r, std::string_view layer = L::kLethal, float v = 1.0f) {
  auto& data = map.Get(layer);
  for (int i = 0; i < map.size()(0); ++i)
    for (int j = 0; j < map.size()(1); ++j) {
      const Eigen::Vector2d p = map.PositionOf(terrain::Index(i, j));
      if (std::hypot(p.x() - cx, p.y() - cy) < r) data(i, j) = v;
    }
}

MppiOptions BicycleMppi(int samples, int horizon, int threads = 1) {
  MppiOptions o;
  o.samples = samples;
  o.horizon = horizon;
  o.iterations = 2;
  o.lambda = 5.0;
  o.threads = threads;
  o.seed = 7;
  return o;
}

/// Three Mppi iterations from x fused and written (MppiOptions::fused) choose the same plan, and
/// fused iterations keep no sample steps (`empty` of SampleTrajectories()).
template <class D, class C, class Empty>
void ExpectTheSamePlanFusedAndWritten(D* dyn, C* cost, MppiOptions mo, const typename D::State& x, Empty empty) {
  std::vector<float> plans[2];
  for (int fused = 0; fused < 2; ++fused) {
    mo.fused = fused == 1;
    Mppi<D, C> mppi(dyn, cost, mo);
    mppi.SetState(x, 0.0);
    for (int k = 0; k < 3; ++k) EXPECT_EQ(mppi.Optimize().fused, fused == 1);
    plans[fused].assign(mppi.Nominal().begin(), mppi.Nominal().end());
    EXPECT_EQ(empty(mppi.SampleTrajectories()), fused == 1);
  }
  EXPECT_EQ(plans[0], plans[1]);
}

/// Closed loop of the bicycle under the controller: returns the visited positions.
std::vector<Eigen::Vector2d> DriveBicycle(Mppi<BicycleDynamics, MapGoalCost>& mppi, BicycleDynamics& plant,
                                          BicycleState x, int steps, const Eigen::Vector2d& goal, double accept = 1.5) {
  std::vector<Eigen::Vector2d> path;
  for (int k = 0; k < steps; ++k) {
    mppi.SetState(x, k * plant.dt() * 5);
    mppi.Optimize();
    // Apply the first five planned steps (a 10 Hz controller on a 50 Hz plant).
    std::vector<float> u(mppi.Nominal().begin(), mppi.Nominal().begin() + 15);
    BicycleTrajectory tr;
    plant.Rollout(x, u, 1, 5, &tr);
    for (int i = 0; i < 4; ++i) x.x[i] = tr.At(5, i, 0);
    path.emplace_back(x.x[kBx], x.x[kBy]);
    if ((path.back() - goal).norm() < accept) break;
  }
  return path;
}

// ---------------------------------------------------------------------------------------------
// MPPI core

TEST(Weights, MatchTheClosedForm) {
  const std::vector<float> costs = {3.0f, 1.0f, std::numeric_limits<float>::infinity(), 2.0f, NAN};
  std::vector<double> w(costs.size());
  const double lambda = 0.5;
  const auto s = mppi_detail::ComputeWeights(costs, lambda, w);
  const double e1 = std::exp(-2.0 / lambda), e3 = std::exp(-1.0 / lambda);  // relative to min 1
  const double eta = 1.0 + e1 + e3;
  EXPECT_NEAR(w[0], e1 / eta, 1e-12);
  EXPECT_NEAR(w[1], 1.0 / eta, 1e-12);
  EXPECT_EQ(w[2], 0.0);
  EXPECT_NEAR(w[3], e3 / eta, 1e-12);
  EXPECT_EQ(w[4], 0.0);
  EXPECT_EQ(s.valid, 3);
  EXPECT_DOUBLE_EQ(s.min_cost, 1.0);
  EXPECT_DOUBLE_EQ(s.mean_cost, 2.0);
  const double sum_sq = (e1 * e1 + 1.0 + e3 * e3) / (eta * eta);
  EXPECT_NEAR(s.effective_sample_size, 1.0 / sum_sq, 1e-9);
  // F = -lambda log(mean exp(-S / lambda)) over all five samples.
  const double direct = -lambda * std::log((std::exp(-3.0 / lambda) + std::exp(-1.0 / lambda) + std::exp(-2.0 / lambda)) / 5.0);
  EXPECT_NEAR(s.free_energy, direct, 1e-9);
  std::vector<float> none = {NAN, std::numeric_limits<float>::infinity()};
  std::vector<double> w2(2, 1.0);
  EXPECT_EQ(mppi_detail::ComputeWeights(none, 1.0, w2).valid, 0);
  EXPECT_EQ(w2[0] + w2[1], 0.0);
}

/// Dynamics and cost that ignore the controls: every sample costs the same.
struct IndifferentDynamics {
  struct State {};
  struct Trajectory {};
  static constexpr int kControls = 3;
  double dt() const { return 0.02; }
  bool Valid(const State&) const { return true; }
  void Rollout(const State&, std::span<const float>, int, int, Trajectory*) {}
};
struct FlatCost {
  void Evaluate(const IndifferentDynamics::State&, const IndifferentDynamics::Trajectory&, std::span<const float>,
                std::span<float> costs) {
    std::fill(costs.begin(), costs.end(), 1.0f);
  }
};

TEST(Mppi, TheUpdateIsNotBiasedByAControlLimit) {
  // With equal weights the plan must stay where it is; averaging the clamped samples would push a
  // brake at its lower limit 0 up to about E[max(0, e)] = 0.4 sigma.
  IndifferentDynamics dyn;
  FlatCost cost;
  MppiOptions o;
  o.samples = 4000;
  o.horizon = 20;
  o.iterations = 3;
  o.initial_control = {0.5, 0.0, 0.0};
  Mppi<IndifferentDynamics, FlatCost> mppi(&dyn, &cost, o);
  mppi.SetState({}, 0.0);
  mppi.Optimize();
  double brake = 0.0, throttle = 0.0;
  for (int t = 0; t < o.horizon; ++t) {
    brake += mppi.Nominal()[t * 3 + 1] / o.horizon;
    throttle += mppi.Nominal()[t * 3] / o.horizon;
  }
  EXPECT_LT(brake, 0.03) << "clamped averaging gives ~0.4 * 0.3 = 0.12";
  EXPECT_NEAR(throttle, 0.5 * std::pow(0.9, 3), 0.02) << "each iteration the zero-mean tenth pulls 10 % towards 0";
}

TEST(SavitzkyGolay, KeepsPolynomialsAndMatchesTheTabulatedWeights) {
  SmoothingOptions o;
  o.enabled = true;
  o.window = 5;
  o.order = 2;
  SavitzkyGolay sg(o);
  std::vector<double> w;
  const int first = sg.Weights(20, 10, &w);
  EXPECT_EQ(first, 8);
  const double tab[5] = {-3.0 / 35, 12.0 / 35, 17.0 / 35, 12.0 / 35, -3.0 / 35};  // Savitzky & Golay 1964
  for (int i = 0; i < 5; ++i) EXPECT_NEAR(w[i], tab[i], 1e-12);
  // A quadratic passes unchanged everywhere, the ends included; noise is reduced.
  const int T = 30, U = 2;
  std::vector<double> v(T * U), ref(T * U);
  for (int t = 0; t < T; ++t) {
    v[t * U] = ref[t * U] = 0.3 + 0.1 * t - 0.004 * t * t;
    v[t * U + 1] = (t % 2 == 0 ? 1.0 : -1.0);
  }
  sg.Apply(v, T, U);
  double rough = 0.0;
  for (int t = 0; t < T; ++t) {
    EXPECT_NEAR(v[t * U], ref[t * U], 1e-9) << t;
    if (t >= 2 && t < T - 2) rough = std::max(rough, std::abs(v[t * U + 1]));
  }
  EXPECT_NEAR(rough, 13.0 / 35.0, 1e-12) << "the alternating sequence through the central weights";
  SmoothingOptions bad = o;
  bad.window = 4;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("smoothing.window"), std::string::npos);
}

TEST(Mppi, WarmStartShiftsThePlanByTheElapsedSteps) {
  terrain::GridMap map = OpenMap();
  BicycleDynamics dyn;
  MapGoalCost cost(map, {.goal = {40.0, 10.0}});
  Mppi<BicycleDynamics, MapGoalCost> mppi(&dyn, &cost, BicycleMppi(128, 60));
  BicycleState x;
  x.x = {0.0, 0.0, 0.0, 3.0};
  mppi.SetState(x, 0.0);
  mppi.Optimize();
  const std::vector<float> before(mppi.Nominal().begin(), mppi.Nominal().end());
  mppi.SetState(x, 3 * dyn.dt());  // three steps later
  const std::vector<float> after(mppi.Nominal().begin(), mppi.Nominal().end());
  for (int t = 0; t < 60; ++t)
    for (int k = 0; k < 3; ++k) EXPECT_EQ(after[t * 3 + k], before[std::min(t + 3, 59) * 3 + k]) << t << " " << k;
}

TEST(Mppi, TheBicycleReachesAGoal) {
  terrain::GridMap map = OpenMap();
  BicycleDynamics dyn, plant;
  const Eigen::Vector2d goal(30.0, 8.0);
  MapGoalCost cost(map, {.goal = goal, .target_speed = 4.0});
  Mppi<BicycleDynamics, MapGoalCost> mppi(&dyn, &cost, BicycleMppi(256, 100));
  BicycleState x;
  x.x = {0.0, 0.0, 0.0, 0.0};
  const auto path = DriveBicycle(mppi, plant, x, 200, goal);
  ASSERT_FALSE(path.empty());
  EXPECT_LT((path.back() - goal).norm(), 1.5);
}

TEST(Mppi, TheBicycleGoesAroundALethalDisc) {
  terrain::GridMap map = OpenMap();
  const Eigen::Vector2d centre(15.0, 0.0), goal(32.0, 0.0);
  AddDisc(map, centre.x(), centre.y(), 3.0);
  BicycleDynamics dyn, plant;
  MapGoalCost cost(map, {.goal = goal, .target_speed = 4.0});
  Mppi<BicycleDynamics, MapGoalCost> mppi(&dyn, &cost, BicycleMppi(512, 125));
  BicycleState x;
  x.x = {0.0, 0.0, 0.0, 2.0};
  const auto path = DriveBicycle(mppi, plant, x, 300, goal);
  ASSERT_FALSE(path.empty());
  EXPECT_LT((path.back() - goal).norm(), 1.5);
  double closest = 1e9;
  for (const auto& p : path) closest = std::min(closest, (p - centre).norm());
  EXPECT_GT(closest, 3.0) << "the path entered the disc";
}

TEST(Mppi, TheFusedBicycleCostsAreTheWrittenRolloutsCostsToTheBit) {
  // RolloutAndCost against Rollout + Evaluate: partial register blocks (N = 301), lethal and
  // off-map cells, a sample with a NaN control (+inf both ways), every ISA, 1 and 2 threads.
  terrain::GridMap map = OpenMap();
  AddDisc(map, 10.0, 0.5, 3.0);
  const int N = 301, T = 90;
  SamplingOptions so;
  so.std_dev = {0.5, 0.3, 0.8};
  ControlSampler sampler(so);
  std::vector<float> nominal(T * 3, 0.0f), controls(static_cast<std::size_t>(N) * T * 3);
  for (int t = 0; t < T; ++t) nominal[t * 3] = 0.6f;
  sampler.Sample(nominal, N, T, 3, 0, controls);
  controls[(static_cast<std::size_t>(17) * T + 40) * 3 + 2] = kNaN;
  BicycleState x;
  x.x = {0.0, 0.0, 0.05, 4.0};
  int compared = 0;
  for (runtime::Isa isa : {runtime::Isa::kSse2, runtime::Isa::kAvx2, runtime::Isa::kAvx512})
  for (int threads : {1, 2}) {
    if (!runtime::IsaSupported(isa)) continue;
    ++compared;
    BicycleDynamics dyn({}, threads, isa);
    MapGoalCost cost(map, {.goal = {35.0, -5.0}, .target_speed = 6.0}, threads, isa);
    BicycleTrajectory traj, none;
    std::vector<float> written(N), fused(N);
    dyn.Rollout(x, controls, N, T, &traj);
    cost.Evaluate(x, traj, controls, written);
    dyn.RolloutAndCost(x, controls, N, T, cost, fused, &none);
    EXPECT_TRUE(none.states.empty());
    EXPECT_EQ(none.samples, N);
    int lethal = 0;
    for (int n = 0; n < N; ++n) {
      lethal += written[n] >= 1000.0f ? 1 : 0;
      EXPECT_EQ(std::bit_cast<uint32_t>(fused[n]), std::bit_cast<uint32_t>(written[n]))
          << runtime::IsaName(isa) << " threads " << threads << " sample " << n << ": " << fused[n] << " vs "
          << written[n];
    }
    EXPECT_TRUE(std::isinf(fused[17]));
    EXPECT_GT(lethal, 0) << "some samples cross the disc";
    EXPECT_LT(lethal, N - 1) << "and some do not";
  }
  EXPECT_GE(compared, 2);
  // Through Mppi: fused and written iterations choose the same plan.
  BicycleDynamics dyn({}, 2);
  MapGoalCost cost(map, {.goal = {35.0, -5.0}}, 2);
  ExpectTheSamePlanFusedAndWritten(&dyn, &cost, BicycleMppi(200, 60, 2), x,
                                   [](const BicycleTrajectory& t) { return t.states.empty(); });
}

TEST(Mppi, TheUpdateIsTheWeightedSumOfTheSamples) {
  // u* = sum_n w_n v_n over every sample (the update sums blocks of 256 samples: N = 600 makes
  // three, the last one partial), against a sum in the other order in long double. Limits far
  // outside the noise, so the samples are their unclamped values and the plan is not clamped.
  terrain::GridMap map = OpenMap();
  AddDisc(map, 12.0, 1.0, 2.0);
  BicycleState x;
  x.x = {0.0, 0.0, 0.1, 3.0};
  const int N = 600, T = 40;
  for (int threads : {1, 2}) {
    BicycleDynamics dyn({}, threads);
    MapGoalCost cost(map, {.goal = {30.0, 0.0}}, threads);
    MppiOptions mo = BicycleMppi(N, T, threads);
    mo.iterations = 1;
    mo.sampling.u_min = {-100.0, -100.0, -100.0};
    mo.sampling.u_max = {100.0, 100.0, 100.0};
    Mppi<BicycleDynamics, MapGoalCost> mppi(&dyn, &cost, mo);
    mppi.SetState(x, 0.0);
    ASSERT_FALSE(mppi.Optimize().safe_stop);
    const auto w = mppi.Weights();
    const auto v = mppi.SampleControls();
    int weighted = 0;
    for (int n = 0; n < N; ++n) weighted += w[n] > 1e-6 ? 1 : 0;
    EXPECT_GT(weighted, 10) << "the check needs many samples to carry weight";
    for (int i = 0; i < T * 3; ++i) {
      long double ref = 0.0L;
      for (int n = N - 1; n >= 0; --n) ref += static_cast<long double>(w[n]) * v[static_cast<std::size_t>(n) * T * 3 + i];
      EXPECT_NEAR(mppi.Nominal()[i], static_cast<double>(ref), 1e-6 * std::max(1.0, std::abs(static_cast<double>(ref))))
          << "threads " << threads << " element " << i;
    }
  }
}

TEST(Mppi, ResultsDoNotDependOnTheThreadCount) {
  terrain::GridMap map = OpenMap();
  AddDisc(map, 12.0, 1.0, 2.0);
  BicycleState x;
  x.x = {0.0, 0.0, 0.1, 3.0};
  std::vector<float> reference;
  for (int threads : {1, 2, 3}) {
    BicycleDynamics dyn({}, threads);
    MapGoalCost cost(map, {.goal = {30.0, 0.0}}, threads);
    Mppi<BicycleDynamics, MapGoalCost> mppi(&dyn, &cost, BicycleMppi(300, 80, threads));
    mppi.SetState(x, 0.0);
    mppi.Optimize();
    mppi.Optimize();
    const std::vector<float> plan(mppi.Nominal().begin(), mppi.Nominal().end());
    if (reference.empty()) {
      reference = plan;
    } else {
      EXPECT_EQ(plan, reference) << threads << " threads";
    }
  }
}

TEST(Safety, ANonFiniteStateGivesTheSafeStop) {
  terrain::GridMap map = OpenMap();
  BicycleDynamics dyn;
  MapGoalCost cost(map, {.goal = {30.0, 0.0}});
  Mppi<BicycleDynamics, MapGoalCost> mppi(&dyn, &cost, BicycleMppi(64, 40));
  BicycleState x;
  x.x = {0.0, 0.0, 0.0, 3.0};
  mppi.SetState(x, 0.0);
  ASSERT_FALSE(mppi.Optimize().safe_stop);
  const float steer = mppi.Action()[2];
  x.x[kBy] = kNaN;
  mppi.SetState(x, 0.1);
  const MppiStatus& s = mppi.Optimize();
  EXPECT_TRUE(s.safe_stop);
  EXPECT_FALSE(s.reason.empty());
  ASSERT_EQ(mppi.Action().size(), 3u);
  EXPECT_EQ(mppi.Action()[0], 0.0f);
  EXPECT_EQ(mppi.Action()[1], 1.0f);
  EXPECT_EQ(mppi.Action()[2], steer) << "steering held";
}

// ---------------------------------------------------------------------------------------------
// Belief RZR: safety with NaN in the map and in the model output

/// Dynamics that corrupt the rollout of the wrapped model (NaN in every sample's mean).
struct CorruptedDynamics {
  using State = BeliefRzrState;
  using Trajectory = runtime::RolloutResult<float>;
  static constexpr int kControls = 3;
  BeliefRzrDynamics* inner;
  bool corrupt = true;
  double dt() const { return inner->dt(); }
  bool Valid(const State& x) const { return inner->Valid(x); }
  void Rollout(const State& x, std::span<const float> u, int N, int T, Trajectory* out) {
    inner->Rollout(x, u, N, T, out);
    if (corrupt)
      for (int n = 0; n < N; ++n) out->MeanAt(T / 2, n)[vehicle::kVy * out->kRow] = NAN;
  }
};

BeliefRzrState MovingBeliefState(const runtime::BeliefModel& model, double vx = 5.0) {
  BeliefRzrState x;
  x.x[vehicle::kVx] = vx;
  x.x[vehicle::kRpm] = 3000.0;
  x.init_control = {0.3, 0.0, 0.0};
  x.history = runtime::SteadyHistory(model, x.x, x.init_control);
  return x;
}

MppiOptions BeliefMppi(int samples, int horizon) {
  MppiOptions o;
  o.samples = samples;
  o.horizon = horizon;
  o.iterations = 1;
  o.lambda = 10.0;
  o.seed = 3;
  return o;
}

TEST(Safety, NaNInTheModelOutputOrAnUnknownMapGivesAFiniteSafeStop) {
  const runtime::BeliefModel model = runtime::BeliefModel::Load(ModelPath("bline.bdm"));
  BeliefRzrDynamics inner(model, {1, runtime::Isa::kAuto});
  CorruptedDynamics dyn{&inner};
  terrain::GridMap map = OpenMap();
  RzrCost cost(model.params(), model.config().dt, {});
  cost.SetMap(map);
  Mppi<CorruptedDynamics, RzrCost> mppi(&dyn, &cost, BeliefMppi(64, 50));
  const BeliefRzrState x = MovingBeliefState(model);
  mppi.SetState(x, 0.0);
  const MppiStatus& s = mppi.Optimize();
  EXPECT_TRUE(s.safe_stop);
  EXPECT_EQ(s.valid_samples, 0);
  for (float a : mppi.Action()) EXPECT_TRUE(std::isfinite(a));
  EXPECT_EQ(mppi.Action()[1], 1.0f) << "full brake";
  // The same controller on clean output plans normally ...
  dyn.corrupt = false;
  mppi.SetState(x, 0.1);
  EXPECT_FALSE(mppi.Optimize().safe_stop);
  // ... and stops when the map is unknown (NaN) everywhere: unknown space is lethal.
  map.Get(L::kLethal).setConstant(NAN);
  cost.SetMap(map);
  mppi.SetState(x, 0.2);
  EXPECT_TRUE(mppi.Optimize().safe_stop);
  for (float a : mppi.Action()) EXPECT_TRUE(std::isfinite(a));
}

// ---------------------------------------------------------------------------------------------
// The paper's cost terms against hand-computed values

/// A one-sample, one-step trajectory: mean states at t = 0 and 1, zero covariance, given forces.
runtime::RolloutResult<float> OneStep(const vehicle::State<double>& x0, const vehicle::State<double>& x1,
                                      const std::array<double, 12>& wheel_forces = {}) {
  runtime::RolloutResult<float> r;
  r.Resize(1, 1, true);
  constexpr std::size_t row = runtime::RolloutResult<float>::kRow;
  for (int k = 0; k < 16; ++k) {
    r.MeanAt(0, 0)[k * row] = static_cast<float>(x0[k]);
    r.MeanAt(1, 0)[k * row] = static_cast<float>(x1[k]);
  }
  for (int k = 0; k < 12; ++k) r.WheelForceAt(0, 0)[k * row] = static_cast<float>(wheel_forces[k]);
  return r;
}

RzrCostOptions OnlyTerms() {
  RzrCostOptions o;
  o.cost_to_go_weight = 0.0;
  return o;
}

TEST(CostTerms, ThresholdsAndScalingMatchTheDefinition) {
  const CostTerm lin{2.0, 1.0, 3.0, false, 10.0};
  EXPECT_DOUBLE_EQ(lin(0.5), 0.0);
  EXPECT_DOUBLE_EQ(lin(2.0), 1.0);   // 2 * (1 / 2)
  EXPECT_DOUBLE_EQ(lin(3.0), 12.0);  // weight + above_max
  const CostTerm quad{2.0, 1.0, 3.0, true, 10.0};
  EXPECT_DOUBLE_EQ(quad(2.0), 0.5);  // 2 * (1 / 2)^2
  EXPECT_TRUE(std::isnan(quad(kNaN)));
}

TEST(CostTerms, SlipSpeedRolloverAndDistanceOnTheMean) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  RzrCostOptions o = OnlyTerms();
  o.force_up.weight = o.force_front.weight = o.force_side.weight = 0.0;
  o.accelerate.weight = o.decelerate.weight = 0.0;
  RzrCost cost(p, 0.02, o);
  terrain::GridMap map = OpenMap();
  cost.SetMap(map);
  vehicle::State<double> x{};
  x[vehicle::kVx] = 7.0;
  x[vehicle::kVy] = 0.4;
  x[vehicle::kRoll] = 0.2;  // roll limit 6 - 4 * (0.05 / 0.15) = 4.667 m/s
  x[vehicle::kSteer] = 40.0;
  const runtime::RolloutResult<float> r = OneStep(x, x);
  const RzrStepTerms s = cost.ExplainStep(r, 0, 1);
  // Slip: min(|atan(0.4 / (7 + 1e-3))|, 0.4), quadratic between 0.05 and 0.5, weight 10.
  const double slip_v = std::min(std::atan(0.4 / 7.001), 0.4);
  EXPECT_NEAR(s.slip, 10.0 * std::pow((slip_v - 0.05) / 0.45, 2), 1e-4);
  // Speed: excess 7 - 4.667 over [0, 3], quadratic, weight 5.
  const double limit = 6.0 - 4.0 * (0.05 / 0.15);
  EXPECT_NEAR(s.speed, 5.0 * std::pow((7.0 - limit) / 3.0, 2), 1e-3);
  // Rollover: 1 - metric between 0.3 and 0.8, linear, weight 20.
  const double metric = vehicle::Rollover(p, x);
  const double rv = 1.0 - metric;
  const double expect_roll = rv < 0.3 ? 0.0 : rv >= 0.8 ? 520.0 : 20.0 * (rv - 0.3) / 0.5;
  EXPECT_NEAR(s.rollover, expect_roll, 1e-3);
  EXPECT_NEAR(s.distance, std::hypot(7.0, 0.4) * 0.02, 1e-6);
  EXPECT_NEAR(s.body, 0.0, 1e-9);
  EXPECT_NEAR(s.total, s.distance * s.risk, 1e-4 * (1.0 + s.total));
  EXPECT_NEAR(s.risk, s.slip + s.speed + s.rollover, 1e-3) << "zero covariance: every sigma point is the mean";
  // Negative speed counts five times: v_x = -1 gives excess 5.
  vehicle::State<double> back{};
  back[vehicle::kVx] = -1.0;
  const RzrStepTerms b = cost.ExplainStep(OneStep(back, back), 0, 1);
  EXPECT_NEAR(b.speed, 5.0 + 50.0, 1e-4) << "excess 5 is at the term's max: weight + above_max";
  // Uphill pitch (< 0) of 0.55 rad: 8 - 4 * 0.5 = 6 m/s.
  vehicle::State<double> up{};
  up[vehicle::kVx] = 7.0;
  up[vehicle::kPitch] = -0.55;
  const RzrStepTerms u = cost.ExplainStep(OneStep(up, up), 0, 1);
  EXPECT_NEAR(u.speed, 5.0 * std::pow(1.0 / 3.0, 2), 1e-3);
}

TEST(CostTerms, ForceAccelAndMapTerms) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  RzrCost cost(p, 0.02, OnlyTerms());
  terrain::GridMap map = OpenMap();
  map.Add(L::kMaxSpeed, 3.0f);
  AddDisc(map, 0.0, 0.0, 0.6, L::kRisk, 0.5f);  // under the body, not under the wheels
  cost.SetMap(map);
  vehicle::State<double> x0{}, x1{};
  x0[vehicle::kVx] = 2.0;
  x1[vehicle::kVx] = 2.2;  // 10 m/s^2 over 0.02 s
  std::array<double, 12> f{};
  f[2] = 10000.0;   // up, rear-left: (10000 - 6000) / 8000 -> quadratic 0.25
  f[4 + 1] = -5500.0;  // front, front-right: |F| 5500 -> (2500 / 5000)^2 = 0.25
  const RzrStepTerms s = cost.ExplainStep(OneStep(x0, x1, f), 0, 1);
  EXPECT_NEAR(s.force, 0.25 + 0.25, 1e-4);
  EXPECT_NEAR(s.accel, 0.5 + 10.0, 1e-3) << "10 m/s^2 is above accelerate.max";
  // Body risk 0.5 (linear over [0, 1], weight 20) times max(|v|, 1) = 2.2.
  EXPECT_NEAR(s.body, 20.0 * 0.5 * 2.2, 1e-3);
  EXPECT_NEAR(s.wheel, 0.0, 1e-9);
  // Map max speed 3 m/s: 2.2 is below it.
  EXPECT_NEAR(s.speed, 0.0, 1e-9);
  // A lethal cell under a wheel: lethal_cost * speed scale; the mean hits it, so the sample's cost
  // is infinite under mean_lethal_is_infinite.
  const auto wheels = vehicle::WheelQueryPoints(p, x1, 0.32);
  AddDisc(map, wheels[vehicle::kFrontLeft][0], wheels[vehicle::kFrontLeft][1], 0.2);
  cost.SetMap(map);
  const runtime::RolloutResult<float> r = OneStep(x0, x1, f);
  const RzrStepTerms l = cost.ExplainStep(r, 0, 1);
  EXPECT_NEAR(l.wheel, 1000.0 * 2.2, 1e-2);
  EXPECT_TRUE(l.mean_lethal);
  std::vector<float> costs(1);
  const std::vector<float> u(3, 0.0f);
  cost.Evaluate({}, r, u, costs);
  EXPECT_TRUE(std::isinf(costs[0]));
  // Outside the map is unknown, hence lethal at the body too.
  vehicle::State<double> far = x1;
  far[vehicle::kPx] = 500.0;
  EXPECT_NEAR(cost.ExplainStep(OneStep(far, far), 0, 1).body, 1000.0 * 2.2, 1e-2);
}

TEST(CostTerms, RoadCenteringAndTrailHeading) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  RzrCostOptions o = OnlyTerms();
  o.road_centering = {3.0, 0.0, 1.0, false, 0.0};
  o.trail_heading = {2.0, 0.0, 2.0, false, 0.0};
  RzrCost cost(p, 0.02, o);
  terrain::GridMap map = OpenMap();
  map.Add(L::kTrail, 0.4f);                 // centring cost 0.4 everywhere: on a trail
  map.Add("user.trail_heading", static_cast<float>(std::numbers::pi + 0.3));  // undirected: 0.3 or 0.3 + pi
  cost.SetMap(map);
  cost.SetGoal({40.0, 0.0});                // ahead along +x: the trail direction 0.3 is within 90 degrees
  vehicle::State<double> x{};
  x[vehicle::kVx] = 3.0;
  x[vehicle::kYaw] = -0.2;                  // heading error 0.5 rad from the chosen direction 0.3
  const RzrStepTerms s = cost.ExplainStep(OneStep(x, x), 0, 1);
  EXPECT_NEAR(s.centering, 3.0 * 0.4, 1e-5);
  EXPECT_NEAR(s.heading, 2.0 * (1.0 - std::cos(0.5)) / 2.0, 1e-5);
  // Off the trail (trail layer 0) the heading term vanishes.
  map.Get(L::kTrail).setZero();
  cost.SetMap(map);
  EXPECT_NEAR(cost.ExplainStep(OneStep(x, x), 0, 1).heading, 0.0, 1e-9);
}

TEST(CostTerms, RiskMeasureLimitsThroughTheCost) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  terrain::GridMap map = OpenMap();
  AddDisc(map, 1.0, 0.6, 1.0, L::kRisk, 1.0f);
  vehicle::State<double> x{};
  x[vehicle::kVx] = 4.0;
  runtime::RolloutResult<float> r = OneStep(x, x);
  // Spread in position and yaw so that the sigma points see different risk.
  const float P[10] = {0.3f, 0.05f, 0.0f, 0.0f, 0.3f, 0.0f, 0.0f, 0.02f, 0.0f, 0.5f};
  for (int k = 0; k < 10; ++k) r.CovAt(1, 0)[k * r.kRow] = P[k];
  auto explain = [&](belief::RiskMeasure m, double alpha) {
    RzrCostOptions o = OnlyTerms();
    o.risk = {m, alpha};
    RzrCost cost(p, 0.02, o);
    cost.SetMap(map);
    return cost.ExplainStep(r, 0, 1);
  };
  const RzrStepTerms at1 = explain(belief::RiskMeasure::kCVaR, 1.0);
  const RzrStepTerms at0 = explain(belief::RiskMeasure::kCVaR, 0.0);
  const double max = *std::max_element(at1.sigma_costs.begin(), at1.sigma_costs.end());
  const double mean = std::accumulate(at1.sigma_costs.begin(), at1.sigma_costs.end(), 0.0) / 9.0;
  ASSERT_GT(max - mean, 1.0) << "the sigma points must disagree for the test to mean anything";
  EXPECT_NEAR(at1.risk, max, 1e-4 * max);
  EXPECT_NEAR(at0.risk, mean, 1e-4 * max);
  EXPECT_NEAR(explain(belief::RiskMeasure::kMean, 0.5).risk, mean, 1e-4 * max);
  EXPECT_NEAR(explain(belief::RiskMeasure::kMax, 0.5).risk, max, 1e-4 * max);
  // A larger sigma_point_scale spreads the points further into the risk.
  RzrCostOptions wide = OnlyTerms();
  wide.sigma_points.sigma_point_scale = 1.0;
  RzrCost narrow_cost(p, 0.02, wide);
  narrow_cost.SetMap(map);
  EXPECT_NE(narrow_cost.ExplainStep(r, 0, 1).sigma_costs, at1.sigma_costs);
}

TEST(CostTerms, MeanOnlyCostingIgnoresTheSpreadButNotItsNaN) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  terrain::GridMap map = OpenMap();
  AddDisc(map, 1.0, 0.6, 1.0, L::kRisk, 1.0f);
  vehicle::State<double> x{};
  x[vehicle::kVx] = 4.0;
  runtime::RolloutResult<float> spread = OneStep(x, x), none = OneStep(x, x);
  const float P[10] = {0.3f, 0.05f, 0.0f, 0.0f, 0.3f, 0.0f, 0.0f, 0.02f, 0.0f, 0.5f};
  for (int k = 0; k < 10; ++k) spread.CovAt(1, 0)[k * spread.kRow] = P[k];
  RzrCostOptions o = OnlyTerms();
  RzrCost unscented(p, 0.02, o);
  o.unscented = false;
  RzrCost mean_only(p, 0.02, o);
  unscented.SetMap(map);
  mean_only.SetMap(map);
  const RzrStepTerms a = mean_only.ExplainStep(spread, 0, 1);
  // The mean-only cost of a spread belief is the unscented cost of the same mean without spread.
  EXPECT_NEAR(a.risk, unscented.ExplainStep(none, 0, 1).risk, 1e-5 * (1.0 + a.risk));
  EXPECT_GT(unscented.ExplainStep(spread, 0, 1).risk, a.risk + 1.0) << "the spread reaches the risk (CVaR at 1)";
  for (double c : a.sigma_costs) EXPECT_EQ(c, a.sigma_costs[0]);
  spread.CovAt(1, 0)[0] = kNaN;
  EXPECT_TRUE(std::isnan(mean_only.ExplainStep(spread, 0, 1).risk));
}

TEST(CostTerms, TheReverseAllowanceLetsThatMuchBackwardSpeedGoFree) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  RzrCostOptions o = OnlyTerms();
  RzrCost cost(p, 0.02, o);
  cost.SetMap(OpenMap());
  vehicle::State<double> back{};
  back[vehicle::kVx] = -0.4;
  const runtime::RolloutResult<float> r = OneStep(back, back);
  // Excess 5 * 0.4 = 2 over [0, 3], quadratic, weight 5.
  EXPECT_NEAR(cost.ExplainStep(r, 0, 1).speed, 5.0 * std::pow(2.0 / 3.0, 2), 1e-4);
  cost.set_reverse_allowance(0.2);  // excess 5 * (0.4 - 0.2) = 1
  EXPECT_NEAR(cost.ExplainStep(r, 0, 1).speed, 5.0 * std::pow(1.0 / 3.0, 2), 1e-4);
  EXPECT_DOUBLE_EQ(cost.options().reverse_allowance_mps, 0.2);
  cost.set_reverse_allowance(0.5);
  EXPECT_NEAR(cost.ExplainStep(r, 0, 1).speed, 0.0, 1e-9);
  // A forward speed over its limit is not touched by the allowance: 5 m/s against 4 m/s at
  // roll 0.225 rad (6 - 4 * 0.075 / 0.15).
  vehicle::State<double> fast{};
  fast[vehicle::kVx] = 5.0;
  fast[vehicle::kRoll] = 0.225;
  EXPECT_NEAR(cost.ExplainStep(OneStep(fast, fast), 0, 1).speed, 5.0 * std::pow(1.0 / 3.0, 2), 1e-3);
  EXPECT_THROW(cost.set_reverse_allowance(-0.1), std::invalid_argument);
  EXPECT_THROW(cost.set_reverse_allowance(kNaN), std::invalid_argument);
  o.reverse_allowance_mps = -1.0;
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("cost.reverse_allowance_mps"), std::string::npos) << error;
}

// Positions at 10 Hz from t0 to t1 [s] along x at speed v [m/s]; the times at which the recovery
// was active.
std::vector<double> ActiveTimes(StallRecovery& r, double t0, double t1, double v, double x0 = 0.0) {
  std::vector<double> active;
  for (int k = 0; t0 + 0.1 * k <= t1 + 1e-9; ++k) {
    const double t = t0 + 0.1 * k;
    if (r.Update(t, Eigen::Vector2d(x0 + v * (t - t0), 2.0))) active.push_back(t);
  }
  return active;
}

TEST(StallRecovery, StandingForTheWindowStartsOneRecoveryOfItsDurationThenReArms) {
  StallRecovery r(StallRecoveryOptions{});  // 8 s window, 1 m, 10 s
  const std::vector<double> active = ActiveTimes(r, 0.0, 30.0, 0.0);
  ASSERT_FALSE(active.empty());
  EXPECT_NEAR(active.front(), 8.0, 1e-9) << "not before the window has passed";
  // Active over [8, 18); re-armed at 18, stalled again at 26.
  int first_span = 0;
  for (double t : active) first_span += t < 18.0 - 1e-9 ? 1 : 0;
  EXPECT_EQ(first_span, 100);
  EXPECT_NEAR(active[static_cast<std::size_t>(first_span)], 26.0, 1e-9);
  EXPECT_EQ(r.stalls(), 2);
}

TEST(StallRecovery, ProgressRestartsTheWindow) {
  // 0.2 m/s: a metre every 5 s, inside the window every time.
  StallRecovery moving(StallRecoveryOptions{});
  EXPECT_TRUE(ActiveTimes(moving, 0.0, 60.0, 0.2).empty());
  EXPECT_EQ(moving.stalls(), 0);
  // 0.1 m/s: 0.8 m in 8 s is not progress.
  StallRecovery creeping(StallRecoveryOptions{});
  const std::vector<double> active = ActiveTimes(creeping, 0.0, 9.0, 0.1);
  ASSERT_FALSE(active.empty());
  EXPECT_NEAR(active.front(), 8.0, 1e-9);
  // Standing after moving: the window starts at the last progress (a displacement of over 1 m,
  // 0.2 m per observation: within 0.6 s before the stop at 20 s), not at t = 0.
  StallRecovery stopped(StallRecoveryOptions{});
  EXPECT_TRUE(ActiveTimes(stopped, 0.0, 20.0, 2.0).empty());
  const std::vector<double> later = ActiveTimes(stopped, 20.1, 40.0, 0.0, 40.0);
  ASSERT_FALSE(later.empty());
  EXPECT_GE(later.front(), 27.4 - 1e-9);
  EXPECT_LE(later.front(), 28.0 + 1e-9);
}

TEST(StallRecovery, ARecoveryRelaxesTheReversePenaltyAndCostsTheMeanThenRestoresTheFile) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  terrain::GridMap map = OpenMap();
  AddDisc(map, 1.0, 0.6, 1.0, L::kRisk, 1.0f);
  vehicle::State<double> x{};
  x[vehicle::kVx] = -0.4;
  runtime::RolloutResult<float> spread = OneStep(x, x);
  const float P[10] = {0.3f, 0.05f, 0.0f, 0.0f, 0.3f, 0.0f, 0.0f, 0.02f, 0.0f, 0.5f};
  for (int k = 0; k < 10; ++k) spread.CovAt(1, 0)[k * spread.kRow] = P[k];
  const RzrCostOptions configured = OnlyTerms();
  RzrCost cost(p, 0.02, configured);
  cost.SetMap(map);
  RzrCostOptions mean_options = configured;
  mean_options.unscented = false;
  mean_options.reverse_allowance_mps = 2.5;
  RzrCost reference(p, 0.02, mean_options);  // what the cost should be while recovering
  reference.SetMap(map);
  const RzrStepTerms normal = cost.ExplainStep(spread, 0, 1);

  for (const bool enabled : {true, false}) {
    StallRecoveryOptions ro;
    ro.enabled = enabled;
    StallRecovery r(ro);
    for (int k = 0; k <= 80; ++k) r.Update(0.1 * k, Eigen::Vector2d(3.0, 4.0));  // stands 8 s
    EXPECT_EQ(r.stalls(), 1);
    EXPECT_EQ(r.active(), enabled);
    r.ApplyTo(configured, &cost);
    const RzrStepTerms s = cost.ExplainStep(spread, 0, 1);
    if (enabled) {
      EXPECT_NEAR(s.risk, reference.ExplainStep(spread, 0, 1).risk, 1e-5 * (1.0 + s.risk));
      EXPECT_NEAR(s.speed, 0.0, 1e-9) << "0.4 m/s backwards is inside the 2.5 m/s allowance";
      EXPECT_LT(s.risk, normal.risk - 1.0) << "the spread into the risk disc no longer counts";
    } else {
      EXPECT_EQ(s.risk, normal.risk) << "a disabled recovery leaves the cost alone";
    }
    // Once the recovery is over (10 s later), the file's options are back.
    for (int k = 81; k <= 200; ++k) r.Update(0.1 * k, Eigen::Vector2d(3.0, 4.0 + 0.5 * (k - 80)));
    EXPECT_FALSE(r.active());
    r.ApplyTo(configured, &cost);
    EXPECT_EQ(cost.ExplainStep(spread, 0, 1).risk, normal.risk);
    EXPECT_TRUE(cost.options().unscented);
    EXPECT_EQ(cost.options().reverse_allowance_mps, 0.0);
  }
}

TEST(StallRecovery, TheControllerFilesRecoverySectionReachesTheCost) {
  const ControllerConfig c = ParseControllerConfig(
      "recovery: {window_s: 2.0, min_progress_m: 0.5, duration_s: 3.0, reverse_allowance_mps: 0.2, mean_only: false}\n",
      "rec.yaml");
  StallRecovery r(c.recovery);
  std::vector<double> active;
  for (int k = 0; k <= 60; ++k)
    if (r.Update(0.1 * k, Eigen::Vector2d(0.0, 0.0))) active.push_back(0.1 * k);
  ASSERT_FALSE(active.empty());
  EXPECT_NEAR(active.front(), 2.0, 1e-9);
  EXPECT_NEAR(active.back(), 4.9, 1e-9) << "3 s of recovery: [2, 5)";
  RzrCost cost(vehicle::DefaultParams(), 0.02, OnlyTerms());
  cost.SetMap(OpenMap());
  // Re-armed at 5 s, so the next stall is at 7 s.
  for (int k = 61; k <= 71; ++k) r.Update(0.1 * k, Eigen::Vector2d(0.0, 0.0));
  ASSERT_TRUE(r.active());
  EXPECT_EQ(r.stalls(), 2);
  r.ApplyTo(c.cost, &cost);
  EXPECT_TRUE(cost.options().unscented) << "mean_only: false";
  vehicle::State<double> back{};
  back[vehicle::kVx] = -0.4;  // excess 5 * (0.4 - 0.2) = 1
  EXPECT_NEAR(cost.ExplainStep(OneStep(back, back), 0, 1).speed, 5.0 * std::pow(1.0 / 3.0, 2), 1e-4);
  for (const char* bad :
       {"recovery: {window_s: 0}\n", "recovery: {min_progress_m: -1}\n", "recovery: {duration_s: .nan}\n",
        "recovery: {reverse_allowance_mps: -0.5}\n", "recovery: {patience: 3}\n"}) {
    try {
      ParseControllerConfig(bad, "bad.yaml");
      ADD_FAILURE() << bad;
    } catch (const io::InputError& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("bad.yaml"), std::string::npos) << what;
      EXPECT_NE(what.find("recovery"), std::string::npos) << what;
    }
  }
}

TEST(HazardSpeedRules, MatchABruteForceDistanceAndDensity) {
  HazardSpeedRules rules;
  rules.enabled = true;
  rules.density_radius_m = 1.0;  // 4 cells at 0.25 m
  const int sx = 40, sy = 30;
  const double res = 0.25;
  Eigen::MatrixXf lethal = Eigen::MatrixXf::Zero(sx, sy), risk = Eigen::MatrixXf::Zero(sx, sy);
  lethal(5, 7) = 1.0f;
  lethal(30, 20) = 1.0f;
  lethal(31, 20) = std::numeric_limits<float>::quiet_NaN();  // unknown: not a hazard
  risk(12, 25) = 0.8f;   // a hazard (>= 0.5)
  risk(35, 3) = 0.3f;    // not
  Eigen::MatrixXf limited = Eigen::MatrixXf::Constant(sx, sy, 9.0f);
  limited(0, 0) = std::numeric_limits<float>::quiet_NaN();  // no max_speed there: takes the limit
  ApplyHazardSpeedRules(rules, lethal, &risk, res, &limited);
  const std::vector<std::pair<int, int>> hazards = {{5, 7}, {30, 20}, {12, 25}};
  auto ramp = [](double x, double x0, double x1, double y0, double y1) {
    return y0 + std::clamp((x - x0) / (x1 - x0), 0.0, 1.0) * (y1 - y0);
  };
  for (int j = 0; j < sy; ++j)
    for (int i = 0; i < sx; ++i) {
      double d = 1e9;
      int count = 0, cells = 0;
      for (const auto& [hi, hj] : hazards) d = std::min(d, res * std::hypot(i - hi, j - hj));
      for (int b = std::max(0, j - 4); b <= std::min(sy - 1, j + 4); ++b)
        for (int a = std::max(0, i - 4); a <= std::min(sx - 1, i + 4); ++a) {
          ++cells;
          for (const auto& [hi, hj] : hazards) count += (a == hi && b == hj) ? 1 : 0;
        }
      double expect = i == 0 && j == 0 ? 1e9 : 9.0;
      if (d < rules.far_m) expect = std::min(expect, ramp(d, rules.near_m, rules.far_m, rules.near_speed, rules.far_speed));
      const double f = static_cast<double>(count) / cells;
      if (f > rules.density_low)
        expect = std::min(expect, ramp(f, rules.density_low, rules.density_high, rules.far_speed, rules.dense_speed));
      ASSERT_NEAR(limited(i, j), expect, 1e-4) << i << ", " << j;
    }
}

TEST(HazardSpeedRules, SlowTheCostNearHazardsOnlyWhenEnabled) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  terrain::GridMap map = OpenMap();
  AddDisc(map, 8.0, 3.0, 0.5);  // a tree 3 m to the left of the path
  vehicle::State<double> x{};
  x[vehicle::kPx] = 8.0;
  x[vehicle::kVx] = 6.0;
  RzrCostOptions o = OnlyTerms();
  RzrCost plain(p, 0.02, o);
  o.hazard_speed_rules.enabled = true;
  RzrCost rules(p, 0.02, o);
  plain.SetMap(map);
  rules.SetMap(map);
  const runtime::RolloutResult<float> r = OneStep(x, x);
  EXPECT_NEAR(plain.ExplainStep(r, 0, 1).speed, 0.0, 1e-9);
  // The nearest wheel is ~2 m from the trunk's cells: about near_speed, so 6 m/s exceeds it.
  EXPECT_GT(rules.ExplainStep(r, 0, 1).speed, 1.0);
}

TEST(LethalMargin, TheSquaredCellDistanceIsTheBruteForceOne) {
  Eigen::Matrix<bool, Eigen::Dynamic, Eigen::Dynamic> source =
      Eigen::Matrix<bool, Eigen::Dynamic, Eigen::Dynamic>::Constant(23, 17, false);
  EXPECT_TRUE(std::isinf(SquaredCellDistance(source)(4, 5))) << "no source: +inf";
  const std::vector<std::pair<int, int>> cells = {{0, 0}, {7, 12}, {8, 12}, {20, 3}, {22, 16}};
  for (const auto& [i, j] : cells) source(i, j) = true;
  const Eigen::MatrixXd d2 = SquaredCellDistance(source);
  for (int j = 0; j < 17; ++j)
    for (int i = 0; i < 23; ++i) {
      double best = std::numeric_limits<double>::infinity();
      for (const auto& [a, b] : cells) best = std::min(best, double((i - a) * (i - a) + (j - b) * (j - b)));
      EXPECT_EQ(d2(i, j), best) << i << ", " << j;
    }
}

// A body point in a known cell whose centre is within lethal_margin_m of a lethal cell's centre
// costs lethal_cost (times the speed scale) like the lethal cell itself; farther, nothing. Checked
// at body positions every 5 cm along a line past a single lethal cell, against the distance of
// the cell centres computed here.
TEST(LethalMargin, ACellWithinTheMarginOfALethalCellIsLethalToTheBody) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  terrain::GridMap map = OpenMap();
  const Eigen::Vector2d trunk(20.1, 5.1);
  const auto trunk_index = map.IndexOf(trunk);
  ASSERT_TRUE(trunk_index.has_value());
  map.Get(L::kLethal)((*trunk_index)(0), (*trunk_index)(1)) = 1.0f;
  const Eigen::Vector2d trunk_centre = map.PositionOf(*trunk_index);
  for (double margin : {0.0, 0.6, 1.1}) {
    RzrCostOptions o = OnlyTerms();
    o.lethal_margin_m = margin;
    RzrCost cost(p, 0.02, o);
    cost.SetMap(map);
    int lethal = 0;
    for (double dx = -2.0; dx <= 2.0; dx += 0.05) {
      vehicle::State<double> x{};
      x[vehicle::kPx] = trunk.x() + dx;
      x[vehicle::kPy] = trunk.y() + 0.3;  // the wheels are 0.6 m or more to the side, the body cell 1 off
      x[vehicle::kVx] = 2.2;
      const auto index = map.IndexOf(Eigen::Vector2d(x[vehicle::kPx], x[vehicle::kPy]));
      ASSERT_TRUE(index.has_value());
      const double distance = (map.PositionOf(*index) - trunk_centre).norm();
      const bool expected = distance <= margin + 1e-9;  // 0 in the lethal cell itself
      const double body = cost.ExplainStep(OneStep(x, x), 0, 1).body;
      EXPECT_NEAR(body, expected ? 1000.0 * 2.2 : 0.0, 1e-2) << "margin " << margin << " dx " << dx;
      lethal += expected;
    }
    if (margin == 0.0) {
      EXPECT_EQ(lethal, 0) << "the line passes the lethal cell's neighbour";
    } else {
      EXPECT_GT(lethal, static_cast<int>(2.0 * (margin - 0.3) / 0.05)) << margin;
    }
  }
  // The wheels read the inflated cells too: a lethal cell 0.5 m to the left of the front-left
  // wheel's query point (two cells off) is lethal to that wheel with a 0.6 m margin, not without.
  vehicle::State<double> x{};
  x[vehicle::kPx] = 30.0;
  x[vehicle::kVx] = 2.2;
  const auto wheels = vehicle::WheelQueryPoints(p, x, 0.32);
  terrain::GridMap beside = OpenMap();
  const auto cell =
      beside.IndexOf(Eigen::Vector2d(wheels[vehicle::kFrontLeft][0], wheels[vehicle::kFrontLeft][1] + 0.5));
  ASSERT_TRUE(cell.has_value());
  beside.Get(L::kLethal)((*cell)(0), (*cell)(1)) = 1.0f;
  for (double margin : {0.0, 0.6}) {
    RzrCostOptions o = OnlyTerms();
    o.lethal_margin_m = margin;
    RzrCost cost(p, 0.02, o);
    cost.SetMap(beside);
    EXPECT_NEAR(cost.ExplainStep(OneStep(x, x), 0, 1).wheel, margin > 0.0 ? 1000.0 * 2.2 : 0.0, 1e-2) << margin;
  }
  RzrCostOptions bad = OnlyTerms();
  bad.lethal_margin_m = -0.1;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("cost.lethal_margin_m"), std::string::npos) << error;
}

// The halo: a known cell whose centre lies d beyond the margin of a lethal cell's centre (0 <= d
// < halo) has risk max(map risk, halo_risk * (1 - d / halo)) for the body. Checked at body
// positions every 5 cm past a single lethal cell against the cell-centre distance computed here,
// over a map risk of 0.1 everywhere; a parsed controller file's halo changes the cost the same way.
TEST(LethalMargin, TheHaloAddsRiskFallingLinearlyBeyondTheMargin) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  terrain::GridMap map = OpenMap();
  map.Get(L::kRisk).setConstant(0.1f);
  const Eigen::Vector2d trunk(20.1, 5.1);
  const auto trunk_index = map.IndexOf(trunk);
  ASSERT_TRUE(trunk_index.has_value());
  map.Get(L::kLethal)((*trunk_index)(0), (*trunk_index)(1)) = 1.0f;
  const Eigen::Vector2d trunk_centre = map.PositionOf(*trunk_index);
  const double margin = 0.3, speed = 2.2, body_weight = RzrCostOptions{}.body_risk.weight;
  struct Case {
    double halo_m, halo_risk;
  };
  for (const Case c : {Case{0.0, 0.5}, Case{0.8, 0.0}, Case{0.8, 0.5}, Case{1.2, 1.0}}) {
    RzrCostOptions o = OnlyTerms();
    o.lethal_margin_m = margin;
    o.lethal_halo_m = c.halo_m;
    o.lethal_halo_risk = c.halo_risk;
    RzrCost cost(p, 0.02, o);
    cost.SetMap(map);
    int in_halo = 0;
    for (double dx = -2.5; dx <= 2.5; dx += 0.05) {
      vehicle::State<double> x{};
      x[vehicle::kPx] = trunk.x() + dx;
      x[vehicle::kPy] = trunk.y() + 0.3;  // the body cell one off the trunk's row
      x[vehicle::kVx] = speed;
      const auto index = map.IndexOf(Eigen::Vector2d(x[vehicle::kPx], x[vehicle::kPy]));
      ASSERT_TRUE(index.has_value());
      const double beyond = (map.PositionOf(*index) - trunk_centre).norm() - margin;
      double risk = 0.1;
      if (beyond <= 1e-9) {
        risk = -1.0;  // within the margin: lethal
      } else if (c.halo_m > 0.0 && beyond < c.halo_m) {
        risk = std::max(risk, c.halo_risk * (1.0 - beyond / c.halo_m));
        in_halo += risk > 0.1;
      }
      const double expected = risk < 0.0 ? 1000.0 * speed : body_weight * risk * speed;
      EXPECT_NEAR(cost.ExplainStep(OneStep(x, x), 0, 1).body, expected, 1e-3)
          << "halo " << c.halo_m << " risk " << c.halo_risk << " dx " << dx;
    }
    if (c.halo_m > 0.0 && c.halo_risk > 0.0) {
      EXPECT_GT(in_halo, 10) << "the line crosses the halo where it exceeds the map's risk";
    } else {
      EXPECT_EQ(in_halo, 0);
    }
  }
  // A controller file's halo reaches the cost: 0.15 m past the margin, 0.5 * (1 - 0.15 / 0.6).
  const ControllerConfig parsed = ParseControllerConfig(
      "cost:\n  lethal_margin_m: 0.3\n  lethal_halo_m: 0.6\n  lethal_halo_risk: 0.5\n  cost_to_go_weight: 0\n",
      "halo.yaml");
  RzrCost from_file(p, 0.02, parsed.cost);
  from_file.SetMap(map);
  vehicle::State<double> x{};
  x[vehicle::kPx] = trunk_centre.x() + 0.45;  // a cell centre 0.5 m away: 0.2 m past the margin
  x[vehicle::kPy] = trunk_centre.y();
  x[vehicle::kVx] = speed;
  EXPECT_NEAR(from_file.ExplainStep(OneStep(x, x), 0, 1).body, body_weight * 0.5 * (1.0 - 0.2 / 0.6) * speed, 1e-3);
  for (const auto& [field, set] : std::vector<std::pair<std::string, std::function<void(RzrCostOptions&)>>>{
           {"cost.lethal_halo_m", [](RzrCostOptions& b) { b.lethal_halo_m = -0.1; }},
           {"cost.lethal_halo_risk", [](RzrCostOptions& b) { b.lethal_halo_risk = 1.5; }},
           {"cost.lethal_halo_risk", [](RzrCostOptions& b) { b.lethal_halo_risk = kNaN; }}}) {
    RzrCostOptions bad = OnlyTerms();
    set(bad);
    std::string error;
    EXPECT_FALSE(bad.IsValid(&error)) << field;
    EXPECT_NE(error.find(field), std::string::npos) << error;
  }
}

// The halo's speed limit: the front-left wheel's query point at distances past a lethal cell; its
// cell's limit rises linearly from speed_near at the margin to speed_far a halo beyond, checked
// through the speed term at 7 m/s against the cell-centre distance computed here. The other
// wheels are farther from the cell, so their limits are higher.
TEST(LethalMargin, TheHaloSpeedLimitRisesLinearlyBeyondTheMargin) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  const double margin = 0.3, halo = 0.6, near = 2.0, far = 6.0, speed = 7.0;
  const RzrCostOptions defaults;
  int limited = 0;
  for (double offset = 0.05; offset <= 1.5; offset += 0.1) {
    vehicle::State<double> x{};
    x[vehicle::kPx] = 30.0;
    x[vehicle::kVx] = speed;
    const auto wheels = vehicle::WheelQueryPoints(p, x, defaults.wheel_query_ahead);
    const Eigen::Vector2d wheel(wheels[vehicle::kFrontLeft][0], wheels[vehicle::kFrontLeft][1]);
    terrain::GridMap map = OpenMap();
    const auto cell = map.IndexOf(Eigen::Vector2d(wheel.x(), wheel.y() + offset));
    const auto wheel_cell = map.IndexOf(wheel);
    ASSERT_TRUE(cell.has_value() && wheel_cell.has_value());
    map.Get(L::kLethal)((*cell)(0), (*cell)(1)) = 1.0f;
    const double beyond = (map.PositionOf(*wheel_cell) - map.PositionOf(*cell)).norm() - margin;
    if (beyond <= 1e-9) continue;  // within the margin: lethal, not a speed limit
    const double limit = beyond < halo ? near + (far - near) * beyond / halo : defaults.max_speed;
    limited += beyond < halo;
    RzrCostOptions o = OnlyTerms();
    o.lethal_margin_m = margin;
    o.lethal_halo_m = halo;
    o.lethal_halo_speed_near = near;
    o.lethal_halo_speed_far = far;
    RzrCost cost(p, 0.02, o);
    cost.SetMap(map);
    EXPECT_NEAR(cost.ExplainStep(OneStep(x, x), 0, 1).speed, defaults.speed(std::max(speed - limit, 0.0)), 1e-4)
        << "offset " << offset << " beyond " << beyond;
    o.lethal_halo_speed_far = 0.0;  // off: no limit
    RzrCost off(p, 0.02, o);
    off.SetMap(map);
    EXPECT_NEAR(off.ExplainStep(OneStep(x, x), 0, 1).speed, 0.0, 1e-9) << offset;
  }
  EXPECT_GE(limited, 4) << "the offsets cross the halo";
  // A controller file's halo speed reaches the cost: a lethal cell 0.75 m (3 cells) left of the
  // wheel's cell, 0.45 m past the margin: 2 + 4 * 0.45 / 0.6 = 5 m/s.
  const ControllerConfig def = ParseControllerConfig(
      "cost:\n  lethal_margin_m: 0.3\n  lethal_halo_m: 0.6\n  lethal_halo_speed_near: 2.0\n"
      "  lethal_halo_speed_far: 6.0\n",
      "halo_speed.yaml");
  vehicle::State<double> x{};
  x[vehicle::kPx] = 30.0;
  x[vehicle::kVx] = speed;
  const auto wheels = vehicle::WheelQueryPoints(p, x, def.cost.wheel_query_ahead);
  terrain::GridMap map = OpenMap();
  const Eigen::Vector2d wheel(wheels[vehicle::kFrontLeft][0], wheels[vehicle::kFrontLeft][1]);
  const auto wheel_cell = map.IndexOf(wheel), beside = map.IndexOf(wheel + Eigen::Vector2d(0.0, 0.75));
  ASSERT_TRUE(wheel_cell.has_value() && beside.has_value());
  ASSERT_NEAR((map.PositionOf(*beside) - map.PositionOf(*wheel_cell)).norm(), 0.75, 1e-9);
  map.Get(L::kLethal)((*beside)(0), (*beside)(1)) = 1.0f;
  RzrCostOptions parsed = def.cost;
  parsed.cost_to_go_weight = 0.0;
  RzrCost cost(p, 0.02, parsed);
  cost.SetMap(map);
  EXPECT_NEAR(cost.ExplainStep(OneStep(x, x), 0, 1).speed, parsed.speed(speed - (2.0 + 4.0 * 0.45 / 0.6)), 1e-4);
  RzrCostOptions bad = OnlyTerms();
  bad.lethal_halo_speed_near = 7.0;
  bad.lethal_halo_speed_far = 6.0;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("cost.lethal_halo_speed_near"), std::string::npos) << error;
}

TEST(CostToGoTerminal, ANextWaypointMakesThePlanDriveThroughTheGoal) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  RzrCostOptions o;
  o.terminal_stride = 1;
  RzrCost cost(p, 0.02, o);
  terrain::GridMap map = OpenMap();
  cost.SetMap(map);
  cost.SetGoal({20.0, 0.0});
  // Two samples over 10 steps: `stop` ends on the goal, `through` passes it at step 5 and goes on.
  runtime::RolloutResult<float> r;
  r.Resize(2, 10, false);
  for (int t = 0; t <= 10; ++t) {
    r.MeanAt(t, 0)[vehicle::kPx * r.kRow] = static_cast<float>(10.0 + t);
    r.MeanAt(t, 1)[vehicle::kPx * r.kRow] = static_cast<float>(10.0 + 2.0 * t);
  }
  const double w = o.cost_to_go_weight;  // lattice values are within a node (1 m) of the distance
  EXPECT_LT(cost.TerminalCost(r, 0), w * 1.0) << "without a next waypoint, stopping on the goal is (nearly) free";
  EXPECT_LT(cost.TerminalCost(r, 1), w * 1.0);
  cost.SetNextGoal({40.0, 0.0}, 1.0);
  // C_next(goal) = 20 (open ground, 1 per m), so stopping costs w * 20; passing the goal and
  // ending at x = 30 costs w * C_next(30) = w * 10 (w = cost_to_go_weight).
  EXPECT_NEAR(cost.TerminalCost(r, 0), w * 20.0, w * 1.5);
  EXPECT_NEAR(cost.TerminalCost(r, 1), w * 10.0, w * 1.5);
  EXPECT_LT(cost.TerminalCost(r, 1), cost.TerminalCost(r, 0));
  // A new map keeps both lattices; SetGoal forgets the next waypoint.
  cost.SetMap(map);
  EXPECT_NEAR(cost.TerminalCost(r, 1), w * 10.0, w * 1.5);
  cost.SetGoal({20.0, 0.0});
  EXPECT_LT(cost.TerminalCost(r, 0), w * 1.0);
  EXPECT_THROW(cost.SetNextGoal({40.0, 0.0}, 0.0), std::invalid_argument);
}

// cost.goal_time_weight: at the final goal (SetGoal with an acceptance radius, no next waypoint)
// the terminal adds w * goal_time_weight * (time before the mean first comes within the radius),
// the whole horizon for a plan that never does; so of two plans that end on the goal the one that
// arrives sooner costs less by exactly the time difference, and off (no radius, or a next
// waypoint) both cost the same.
TEST(CostToGoTerminal, TheGoalTimeWeightPrefersArrivingSooner) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  RzrCostOptions o;
  o.terminal_stride = 1;
  o.goal_time_weight = 2.0;
  RzrCost cost(p, 0.02, o);
  const terrain::GridMap map = OpenMap();
  cost.SetMap(map);
  cost.SetGoal({20.0, 0.0}, 1.0);
  // Over 100 steps: `soon` reaches x = 20 at step 20 (first within 1 m at step 19: x = 19.5),
  // `late` at step 80 (first within 1 m at step 73), `never` stays at x = 10.
  runtime::RolloutResult<float> r;
  r.Resize(3, 100, false);
  for (int t = 0; t <= 100; ++t) {
    r.MeanAt(t, 0)[vehicle::kPx * r.kRow] = static_cast<float>(10.0 + 10.0 * std::min(t / 20.0, 1.0));
    r.MeanAt(t, 1)[vehicle::kPx * r.kRow] = static_cast<float>(10.0 + 10.0 * std::min(t / 80.0, 1.0));
    r.MeanAt(t, 2)[vehicle::kPx * r.kRow] = 10.0f;
  }
  const double w = o.cost_to_go_weight, dt = 0.02;
  EXPECT_NEAR(cost.TerminalCost(r, 1) - cost.TerminalCost(r, 0), w * 2.0 * dt * (73 - 19), 1e-4);
  RzrCostOptions off = o;
  off.goal_time_weight = 0.0;
  RzrCost untimed(p, 0.02, off);
  untimed.SetMap(map);
  untimed.SetGoal({20.0, 0.0}, 1.0);
  EXPECT_NEAR(cost.TerminalCost(r, 2) - untimed.TerminalCost(r, 2), w * 2.0 * dt * 100, 1e-4) << "never arrives";
  EXPECT_NEAR(untimed.TerminalCost(r, 1), untimed.TerminalCost(r, 0), 1e-6);
  cost.SetGoal({20.0, 0.0});  // no radius: off
  EXPECT_NEAR(cost.TerminalCost(r, 1), cost.TerminalCost(r, 0), 1e-6);
  cost.SetGoal({20.0, 0.0}, 1.0);
  cost.SetNextGoal({40.0, 0.0}, 1.0);  // through the goal: the next waypoint's lattice decides
  EXPECT_NEAR(cost.TerminalCost(r, 1), cost.TerminalCost(r, 0), 1e-6);
  EXPECT_THROW(cost.SetGoal({20.0, 0.0}, -1.0), std::invalid_argument);
  RzrCostOptions bad = o;
  bad.goal_time_weight = -1.0;
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("cost.goal_time_weight"), std::string::npos) << error;
}

TEST(CostToGoTerminal, IsTheBestTimePointOfTheMean) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  RzrCostOptions o;
  RzrCost cost(p, 0.02, o);
  terrain::GridMap map = OpenMap();
  cost.SetMap(map);
  cost.SetGoal({40.0, 0.0});
  vehicle::State<double> a{}, b{};
  a[vehicle::kPx] = 10.0;
  b[vehicle::kPx] = 20.0;
  const runtime::RolloutResult<float> r = OneStep(a, b);
  const double w = o.cost_to_go_weight;
  EXPECT_NEAR(cost.TerminalCost(r, 0), w * cost.cost_to_go().At(20.0, 0.0), 1e-4 * w);
  EXPECT_NEAR(cost.TerminalCost(r, 0), w * 20.0, w * 0.6) << "straight-line lattice cost on open ground";
}

// The heading term (cost_to_go.heading_weight): standing still facing away from the goal costs
// 2 heading_weight more (times w) than facing it; a plan that turns towards the goal pays less at
// its end; with the weight 0 the heading changes nothing.
TEST(CostToGoTerminal, TheHeadingTermChargesFacingAwayFromTheRoute) {
  const vehicle::Params<double> p = vehicle::DefaultParams();
  const terrain::GridMap map = OpenMap();
  for (const double heading_weight : {0.0, 6.0}) {
    RzrCostOptions o;
    o.cost_to_go.heading_weight = heading_weight;
    RzrCost cost(p, 0.02, o);
    cost.SetMap(map);
    cost.SetGoal({40.5, 0.5});  // node centres of the 1 m lattice: x = 69.5 - a, y = 19.5 - b
    vehicle::State<double> towards{}, away{}, turned{};
    towards[vehicle::kPx] = away[vehicle::kPx] = turned[vehicle::kPx] = 10.5;  // on the goal's row of nodes
    towards[vehicle::kPy] = away[vehicle::kPy] = turned[vehicle::kPy] = 0.5;
    away[vehicle::kYaw] = std::numbers::pi;
    turned[vehicle::kYaw] = std::numbers::pi / 2;
    const double w = o.cost_to_go_weight;
    const double facing = cost.TerminalCost(OneStep(towards, towards), 0);
    const double facing_away = cost.TerminalCost(OneStep(away, away), 0);
    EXPECT_NEAR(facing, w * cost.cost_to_go().At(10.5, 0.5), 1e-3 * w) << heading_weight;
    EXPECT_NEAR(facing_away - facing, w * 2.0 * heading_weight, 1e-3 * w) << heading_weight;
    // Standing facing away, then turned by 90 degrees: the best time point is the turned one.
    EXPECT_NEAR(cost.TerminalCost(OneStep(away, turned), 0) - facing, w * heading_weight, 1e-3 * w) << heading_weight;
  }
}

TEST(CostKernel, EveryIsaAndThreadCountMatchTheScalarTerms) {
  const runtime::BeliefModel model = runtime::BeliefModel::Load(ModelPath("bline.bdm"));
  const terrain::GridMap scene = BenchmarkScene(4);
  const runtime::TerrainView view(scene);
  BeliefRzrDynamics dyn(model, {1, runtime::Isa::kAuto});
  dyn.set_terrain(&view);
  BeliefRzrState x = MovingBeliefState(model, 6.0);
  x.x[vehicle::kPx] = kSceneStartX + 30.0;  // into the grove: trees, bushes, the speed limit
  x.history = runtime::SteadyHistory(model, x.x, x.init_control);
  const int N = 37, T = 120;  // not a multiple of any register width
  SamplingOptions so;
  ControlSampler sampler(so);
  std::vector<float> nominal(T * 3, 0.0f), controls(static_cast<std::size_t>(N) * T * 3);
  for (int t = 0; t < T; ++t) nominal[t * 3] = 0.4f;
  sampler.Sample(nominal, N, T, 11, 0, controls);
  runtime::RolloutResult<float> traj;
  dyn.Rollout(x, controls, N, T, &traj);
  std::vector<float> reference;
  for (runtime::Isa isa : {runtime::Isa::kSse2, runtime::Isa::kAvx2, runtime::Isa::kAvx512}) {
    if (!runtime::IsaSupported(isa)) continue;
    for (int threads : {1, 2}) {
      RzrCost cost(model.params(), model.config().dt, {}, threads, isa);
      cost.SetMap(scene);
      cost.SetGoal({kSceneGoalX, 0.0});
      std::vector<float> costs(N);
      cost.Evaluate(x, traj, controls, costs);
      if (reference.empty()) {
        // The scalar path (ExplainStep) summed over the steps, plus the terminal cost.
        int finite = 0;
        for (int n = 0; n < N; ++n) {
          double sum = 0.0;
          bool crashed = false;
          for (int t = 1; t <= T; ++t) {
            const RzrStepTerms s = cost.ExplainStep(traj, n, t);
            sum += s.total;
            crashed = crashed || s.mean_lethal;
          }
          const double expect = crashed ? std::numeric_limits<double>::infinity() : sum + cost.TerminalCost(traj, n);
          // ExplainPlan: the same sum, and the per-term shares bound the distributional part from
          // above (risk = max over sigma points here: the max of a sum <= the sum of the maxima).
          const RzrPlanTerms plan = cost.ExplainPlan(traj, n);
          EXPECT_EQ(plan.mean_lethal_steps > 0, crashed) << n;
          EXPECT_NEAR(plan.running, sum, 1e-6 * (1.0 + std::abs(sum))) << n;
          EXPECT_DOUBLE_EQ(plan.terminal, cost.TerminalCost(traj, n)) << n;
          const double shares = plan.body + plan.wheel + plan.speed + plan.rollover + plan.slip + plan.centering + plan.heading;
          if (!crashed) {
            EXPECT_GE(shares, plan.running - plan.force - plan.accel - 1e-3 * (1.0 + plan.running)) << n;
            EXPECT_GT(plan.distance, 0.0) << n;
          }
          if (std::isinf(expect)) {
            EXPECT_TRUE(std::isinf(costs[n])) << n;
          } else {
            ++finite;
            EXPECT_NEAR(costs[n], expect, 1e-4 * (1.0 + std::abs(expect))) << "sample " << n;
          }
        }
        EXPECT_GT(finite, N / 2);
        reference = costs;
      } else {
        for (int n = 0; n < N; ++n) {
          if (std::isinf(reference[n])) {
            EXPECT_TRUE(std::isinf(costs[n])) << runtime::IsaName(isa) << " sample " << n;
          } else {
            EXPECT_NEAR(costs[n], reference[n], 1e-4 * (1.0 + std::abs(reference[n])))
                << runtime::IsaName(isa) << " threads " << threads << " sample " << n;
          }
        }
      }
    }
  }
}

TEST(CostKernel, FusedCostingEqualsEvaluateOnTheWrittenRolloutBitForBit) {
  // RolloutAndCost (the cost consumed from the rollout's staging) against Rollout + Evaluate, per
  // ISA (the same width for both) and thread count, with the terminal cost to the goal, through
  // the goal to a next waypoint, and with a lethal mean kept finite. N and T are not multiples of
  // the register widths or the sink's chunk.
  const runtime::BeliefModel model = runtime::BeliefModel::Load(ModelPath("bline.bdm"));
  const terrain::GridMap scene = BenchmarkScene(4);
  const runtime::TerrainView view(scene);
  BeliefRzrState x = MovingBeliefState(model, 6.0);
  x.x[vehicle::kPx] = kSceneStartX + 30.0;
  x.history = runtime::SteadyHistory(model, x.x, x.init_control);
  const int N = 37, T = 61;
  SamplingOptions so;
  ControlSampler sampler(so);
  std::vector<float> nominal(T * 3, 0.0f), controls(static_cast<std::size_t>(N) * T * 3);
  for (int t = 0; t < T; ++t) nominal[t * 3] = 0.4f;
  sampler.Sample(nominal, N, T, 12, 0, controls);
  int compared = 0;
  for (runtime::Isa isa : {runtime::Isa::kSse2, runtime::Isa::kAvx2, runtime::Isa::kAvx512}) {
    if (!runtime::IsaSupported(isa)) continue;
    for (int threads : {1, 2}) {
      for (int variant = 0; variant < 3; ++variant) {
        BeliefRzrDynamics dyn(model, {threads, isa});
        dyn.set_terrain(&view);
        RzrCostOptions o;
        o.mean_lethal_is_infinite = variant != 2;
        RzrCost cost(model.params(), model.config().dt, o, threads, isa);
        cost.SetMap(scene);
        cost.SetGoal({x.x[vehicle::kPx] + 12.0, 1.0});
        if (variant == 1) cost.SetNextGoal({kSceneGoalX, 0.0}, 2.0);
        runtime::RolloutResult<float> traj, none;
        std::vector<float> written(N), fused(N);
        dyn.Rollout(x, controls, N, T, &traj);
        cost.Evaluate(x, traj, controls, written);
        dyn.RolloutAndCost(x, controls, N, T, cost, fused, &none);
        EXPECT_TRUE(none.mean.empty());
        int finite = 0;
        for (int n = 0; n < N; ++n) {
          finite += std::isfinite(written[n]) ? 1 : 0;
          EXPECT_EQ(std::bit_cast<uint32_t>(fused[n]), std::bit_cast<uint32_t>(written[n]))
              << runtime::IsaName(isa) << " threads " << threads << " variant " << variant << " sample " << n << ": "
              << fused[n] << " vs " << written[n];
        }
        EXPECT_GT(finite, 0) << variant;
        ++compared;
      }
    }
  }
  EXPECT_GE(compared, 6);
  // Through Mppi: fused and written iterations choose the same plan; fused keeps no steps.
  BeliefRzrDynamics dyn(model, {2, runtime::Isa::kAuto});
  dyn.set_terrain(&view);
  RzrCost cost(model.params(), model.config().dt, {}, 2);
  cost.SetMap(scene);
  cost.SetGoal({kSceneGoalX, 0.0});
  ExpectTheSamePlanFusedAndWritten(&dyn, &cost, BeliefMppi(64, 80), x,
                                   [](const runtime::RolloutResult<float>& t) { return t.mean.empty(); });
}

// ---------------------------------------------------------------------------------------------
// The sigma-point scale and the plan

/// The least distance [m] of the plan's mean from the centre of a 0.6 m tree 0.6 m beside the
/// straight line to the goal, after 8 iterations from 5 m/s, with `options` as the cost.
double PlanClearanceOfATreeBeside(const runtime::BeliefModel& model, const RzrCostOptions& options) {
  terrain::GridMap map = OpenMap();
  const Eigen::Vector2d tree(10.0, 0.6);
  AddDisc(map, tree.x(), tree.y(), 0.6);
  const BeliefRzrState x = MovingBeliefState(model, 5.0);
  BeliefRzrDynamics dyn(model, {2, runtime::Isa::kAuto});
  RzrCost cost(model.params(), model.config().dt, options, 2);
  cost.SetMap(map);
  cost.SetGoal({45.0, 0.0});
  MppiOptions mo = BeliefMppi(512, 150);
  mo.threads = 2;
  mo.lambda = 1.0;
  mo.initial_control = {0.3, 0.0, 0.0};
  Mppi<BeliefRzrDynamics, RzrCost> mppi(&dyn, &cost, mo);
  mppi.SetState(x, 0.0);
  for (int k = 0; k < 8; ++k) EXPECT_FALSE(mppi.Optimize().safe_stop);
  const auto& nominal = mppi.NominalTrajectory();
  double d = 1e9;
  for (int t = 0; t <= nominal.horizon; ++t)
    d = std::min(d,
                 std::hypot(nominal.Mean(t, vehicle::kPx, 0) - tree.x(), nominal.Mean(t, vehicle::kPy, 0) - tree.y()));
  return d;
}

TEST(BeliefMppi, ALargerSigmaPointScaleKeepsThePlanFartherFromALethalCell) {
  const runtime::BeliefModel model = runtime::BeliefModel::Load(ModelPath("bline.bdm"));
  auto closest = [&](double scale) {
    RzrCostOptions o;
    o.sigma_points.sigma_point_scale = scale;
    return PlanClearanceOfATreeBeside(model, o);
  };
  const double near = closest(0.5), far = closest(3.0);
  EXPECT_GT(far, near + 0.2) << "scale 0.5: " << near << " m, scale 3: " << far << " m";
}

// The halo's risk makes the plan keep farther from the tree than the margin alone does.
TEST(BeliefMppi, TheLethalHaloKeepsThePlanFartherFromALethalCell) {
  const runtime::BeliefModel model = runtime::BeliefModel::Load(ModelPath("bline.bdm"));
  auto closest = [&](double halo_m) {
    RzrCostOptions o;
    o.lethal_margin_m = 0.3;
    o.lethal_halo_m = halo_m;
    o.lethal_halo_risk = 0.5;
    return PlanClearanceOfATreeBeside(model, o);
  };
  const double without = closest(0.0), with = closest(1.0);
  EXPECT_GT(with, without + 0.2) << "without the halo: " << without << " m, with 1 m: " << with << " m";
}

// ---------------------------------------------------------------------------------------------
// Configuration

TEST(Config, TheShippedControllersLoadAndBadFieldsAreNamed) {
  int shipped = 0;
  for (const auto& entry : std::filesystem::directory_iterator(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/controllers")) {
    EXPECT_NO_THROW(LoadControllerConfig(entry.path().string())) << entry.path();
    ++shipped;
  }
  EXPECT_GE(shipped, 5);
  // The baselines differ from the default where they say.
  const std::string shipped_dir = std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/controllers/";
  const ControllerConfig def = LoadControllerConfig(shipped_dir + "default.yaml");
  EXPECT_TRUE(def.cost.unscented && !def.cost.hazard_speed_rules.enabled && def.closed_loop.enabled);
  const ControllerConfig a = LoadControllerConfig(shipped_dir + "baseline_speed_rules.yaml");
  EXPECT_TRUE(!a.cost.unscented && a.cost.hazard_speed_rules.enabled);
  EXPECT_FALSE(LoadControllerConfig(shipped_dir + "no_gains.yaml").closed_loop.enabled);
  EXPECT_EQ(LoadControllerConfig(shipped_dir + "sigma1.yaml").cost.sigma_points.sigma_point_scale, 1.0);
  // ... and share its slope-aware lattice, so that a comparison isolates what each one changes.
  EXPECT_GT(def.cost.cost_to_go.max_slope, 0.0);
  EXPECT_GT(def.cost.cost_to_go.heading_weight, 0.0);
  EXPECT_GT(def.mppi.sampling.primitive_fraction, 0.0);
  for (const char* name : {"baseline_speed_rules.yaml", "no_gains.yaml", "sigma1.yaml"}) {
    const CostToGoOptions lattice = LoadControllerConfig(shipped_dir + name).cost.cost_to_go;
    EXPECT_EQ(lattice.slope_weight, def.cost.cost_to_go.slope_weight) << name;
    EXPECT_EQ(lattice.max_slope, def.cost.cost_to_go.max_slope) << name;
    EXPECT_EQ(lattice.risk_weight, def.cost.cost_to_go.risk_weight) << name;
    EXPECT_EQ(lattice.heading_weight, def.cost.cost_to_go.heading_weight) << name;
    const SamplingOptions sampling = LoadControllerConfig(shipped_dir + name).mppi.sampling;
    EXPECT_EQ(sampling.primitives, def.mppi.sampling.primitives) << name;
    EXPECT_EQ(sampling.primitive_fraction, def.mppi.sampling.primitive_fraction) << name;
    EXPECT_EQ(sampling.primitive_below_speed, def.mppi.sampling.primitive_below_speed) << name;
    EXPECT_EQ(lattice.heading_tolerance, def.cost.cost_to_go.heading_tolerance) << name;
  }
  auto error_of = [](const std::string& text) {
    try {
      ParseControllerConfig(text, "bad.yaml");
    } catch (const io::InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(error_of("mppi:\n  lambda: -1\n").find("mppi.lambda"), std::string::npos);
  EXPECT_NE(error_of("cost:\n  risk:\n    measure: cvarr\n").find("cost.risk.measure"), std::string::npos);
  EXPECT_NE(error_of("cost:\n  terms:\n    slip: {min: 2, max: 1}\n").find("cost.slip.max"), std::string::npos);
  EXPECT_NE(error_of("cost:\n  cost_to_go:\n    heading_weight: -1\n").find("cost.cost_to_go.heading_weight"), std::string::npos);
  EXPECT_NE(error_of("sampling:\n  primitives: [[0.3, 0.0, -2.0]]\n  primitive_fraction: 0.1\n").find("primitives[0][2]"),
            std::string::npos);
  EXPECT_NE(error_of("sampling:\n  primitive_fraction: 1.0\n").find("primitive_fraction"), std::string::npos);
  // Parsed primitives reach the sampler: the samples after the zero-mean ones steer at the lock.
  const ControllerConfig with = ParseControllerConfig(
      "sampling:\n  primitives: [[0.3, 0.0, -1.0]]\n  primitive_fraction: 0.2\n  std_dev: [0.0, 0.0, 0.0]\n", "p.yaml");
  ControlSampler primitive_sampler(with.mppi.sampling);
  const int zero_mean = primitive_sampler.ZeroMeanSamples(11);
  ASSERT_EQ(primitive_sampler.PrimitiveSamples(11), 2);
  std::vector<float> nominal(30, 0.5f), samples(11 * 30);
  primitive_sampler.Sample(nominal, 11, 10, 1, 0, samples);
  EXPECT_EQ(samples[static_cast<std::size_t>(zero_mean + 1) * 30 + 2], -1.0f);
  EXPECT_EQ(samples[static_cast<std::size_t>(zero_mean + 1) * 30 + 0], 0.3f);
  EXPECT_EQ(samples[static_cast<std::size_t>(zero_mean + 3) * 30 + 2], 0.5f) << "after them, the nominal";
  EXPECT_NE(error_of("sampling:\n  std_dev: [0.1, -0.2, 0.3]\n").find("std_dev[1]"), std::string::npos);
  EXPECT_NE(error_of("mppi:\n  lamda: 2\n").find("lamda"), std::string::npos);
  EXPECT_NE(error_of("cost:\n  sigma_point_scale: 0\n").find("sigma_point_scale"), std::string::npos);
  EXPECT_NE(error_of("cost:\n  lethal_margin_m: -0.5\n").find("cost.lethal_margin_m"), std::string::npos);
  EXPECT_NE(error_of("cost:\n  hazard_speed_rules: {near_m: 5, far_m: 2}\n").find("cost.hazard_speed_rules.far_m"),
            std::string::npos);
  EXPECT_NE(error_of("cost:\n  hazard_speed_rules: {enable: true}\n").find("enable"), std::string::npos);
  // Unreadable files are named.
  io::TempDir dir("control_test");
  const std::string missing = (dir.path() / "none.yaml").string();
  try {
    LoadControllerConfig(missing);
    ADD_FAILURE() << "no error";
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("none.yaml"), std::string::npos);
  }
}

}  // namespace
}  // namespace beliefdrive::control
