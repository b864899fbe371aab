#include "beliefdrive/control/benchmark.h"

#include <algorithm>
#include <cmath>

#include "beliefdrive/math/rng.h"
#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"

namespace beliefdrive::control {

terrain::GridMap BenchmarkScene(uint64_t seed) {
  terrain::GridMap map("world", Eigen::Vector2d(0.0, 0.0), Eigen::Vector2d(120.0, 80.0), 0.25);
  namespace L = terrain::layers;
  map.Add(L::kElevation);
  map.Add(L::kLethal, 0.0f);
  map.Add(L::kRisk, 0.0f);
  map.Add(L::kMaxSpeed, 12.0f);
  auto& z = map.Get(L::kElevation);
  auto& lethal = map.Get(L::kLethal);
  auto& risk = map.Get(L::kRisk);
  auto& vmax = map.Get(L::kMaxSpeed);
  struct Disc {
    double x, y, r;
  };
  // A grove in the middle third (trees: lethal discs), bushes around it (risk), kept off the start.
  std::vector<Disc> trees, bushes;
  math::Rng rng(seed, 0xC0 /* scene stream */);
  for (int k = 0; k < 40; ++k) trees.push_back({rng.Uniform(-20.0, 30.0), rng.Uniform(-30.0, 30.0), rng.Uniform(0.3, 0.8)});
  for (int k = 0; k < 30; ++k) bushes.push_back({rng.Uniform(-35.0, 40.0), rng.Uniform(-35.0, 35.0), rng.Uniform(1.0, 3.0)});
  for (int i = 0; i < map.size()(0); ++i)
    for (int j = 0; j < map.size()(1); ++j) {
      const Eigen::Vector2d p = map.PositionOf(terrain::Index(i, j));
      z(i, j) = static_cast<float>(0.6 * std::sin(p.x() / 13.0) * std::cos(p.y() / 11.0));
      for (const Disc& t : trees)
        if (std::hypot(p.x() - t.x, p.y() - t.y) < t.r) lethal(i, j) = 1.0f;
      for (const Disc& b : bushes) {
        const double d = std::hypot(p.x() - b.x, p.y() - b.y);
        if (d < b.r) risk(i, j) = std::max(risk(i, j), static_cast<float>(1.0 - d / b.r));
      }
      if (std::abs(p.x()) < 25.0) vmax(i, j) = 8.0f;  // the grove's speed limit
    }
  terrain::ComputeNormals(map, {});
  return map;
}

namespace {

struct Timing {
  std::vector<double> total, sampling, rollout, cost, update;
  void Add(const MppiStatus& s) {
    total.push_back(s.total_ms);
    sampling.push_back(s.sampling_ms);
    rollout.push_back(s.rollout_ms);
    cost.push_back(s.cost_ms);
    update.push_back(s.update_ms);
  }
};

double Quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  const std::size_t k = std::min(v.size() - 1, static_cast<std::size_t>(std::ceil(q * static_cast<double>(v.size()))) - (q > 0 ? 1 : 0));
  return v[k];
}

template <class Controller, class State>
void Drive(Controller& mppi, const State& x, int iterations, Timing* timing, int* safe_stops) {
  double t = 0.0;
  for (int k = 0; k < iterations + 2; ++k, t += 0.05) {
    mppi.SetState(x, t);
    const MppiStatus& s = mppi.Optimize();
    if (s.safe_stop) ++*safe_stops;
    if (k >= 2) timing->Add(s);  // two warm-up calls: workspaces, page faults, warm start
  }
}

}  // namespace

ControlBenchReport RunControlBenchmark(const ControlBenchOptions& o) {
  ControllerConfig config = o.config;
  if (o.samples > 0) config.mppi.samples = o.samples;
  if (o.horizon > 0) config.mppi.horizon = o.horizon;
  if (o.threads > 0) config.mppi.threads = o.threads;
  config.mppi.seed = o.seed;
  if (o.iterations < 1) throw std::invalid_argument("iterations: must be >= 1");
  const int threads = config.mppi.threads;
  const terrain::GridMap scene = BenchmarkScene(o.seed);
  ControlBenchReport r;
  r.dynamics = std::string(DynamicsKindName(config.dynamics));
  r.samples = config.mppi.samples;
  r.horizon = config.mppi.horizon;
  r.threads = threads;
  r.iterations = o.iterations;
  r.seed = o.seed;
  Timing timing;
  const double ground = scene.Interpolate(terrain::layers::kElevation, kSceneStartX, 0.0);
  if (config.dynamics == DynamicsKind::kBelief) {
    const runtime::BeliefModel model = runtime::BeliefModel::Load(o.model_path);
    r.model = o.model_path;
    const runtime::TerrainView view(scene);
    const vehicle::FeedbackGains gains = config.closed_loop.Gains();
    BeliefRzrDynamics dynamics(model, {threads, o.isa}, config.closed_loop.enabled ? &gains : nullptr);
    dynamics.set_terrain(&view);
    config.mppi.sampling.dt = dynamics.dt();
    RzrCost cost(model.params(), dynamics.dt(), config.cost, threads);
    cost.SetMap(scene);
    cost.SetGoal({kSceneGoalX, 0.0});
    Mppi<BeliefRzrDynamics, RzrCost> mppi(&dynamics, &cost, config.mppi);
    BeliefRzrState x;
    x.x[vehicle::kPx] = kSceneStartX;
    x.x[vehicle::kPz] = std::isfinite(ground) ? ground : 0.0;
    x.x[vehicle::kVx] = 5.0;
    x.x[vehicle::kRpm] = 3000.0;
    x.init_control = {0.3, 0.0, 0.0};
    x.history = runtime::SteadyHistory(model, x.x, x.init_control);
    Drive(mppi, x, o.iterations, &timing, &r.safe_stops);
    r.fused = mppi.status().fused;
    const runtime::Isa isa = o.isa == runtime::Isa::kAuto ? runtime::BestIsa() : o.isa;
    r.isa = std::string(runtime::IsaName(isa));
    r.dynamics_flops_per_sample_step = runtime::CountStepFlops(model, config.closed_loop.enabled).arithmetic;
    r.peak_gflops = runtime::MeasurePeakGflops(isa, threads);
    const auto& nominal = mppi.NominalTrajectory();
    r.final_speed_mps = nominal.Mean(nominal.horizon, vehicle::kVx, 0);
  } else {
    BicycleDynamics dynamics(config.bicycle, threads, o.isa);
    MapGoalCostOptions cost_options = config.bicycle_cost;
    cost_options.goal = {kSceneGoalX, 0.0};
    MapGoalCost cost(scene, cost_options, threads, o.isa);
    config.mppi.sampling.dt = dynamics.dt();
    Mppi<BicycleDynamics, MapGoalCost> mppi(&dynamics, &cost, config.mppi);
    BicycleState x;
    x.x = {kSceneStartX, 0.0, 0.0, 5.0};
    Drive(mppi, x, o.iterations, &timing, &r.safe_stops);
    r.fused = mppi.status().fused;
    const runtime::Isa isa = o.isa == runtime::Isa::kAuto ? runtime::BestIsa() : o.isa;  // rollout and cost kernels
    r.isa = std::string(runtime::IsaName(isa));
    // Per sample-step: yaw-rate (mul, tan argument, mul), 3 FMAs, 2 muls, the speed update
    // (fma, 2 mul, sub), braking (2 selects, max/min, sub/add), clip: about 20 flops plus the
    // three transcendental calls (sin, cos, tan), which are not counted.
    r.dynamics_flops_per_sample_step = 20;
    r.peak_gflops = runtime::MeasurePeakGflops(isa, threads);
    const auto& nominal = mppi.NominalTrajectory();
    r.final_speed_mps = nominal.At(nominal.horizon, kBv, 0);
  }
  r.median_iteration_ms = Quantile(timing.total, 0.5);
  r.p99_iteration_ms = Quantile(timing.total, 0.99);
  double sum = 0.0;
  for (double v : timing.total) sum += v;
  r.mean_iteration_ms = sum / static_cast<double>(timing.total.size());
  r.sampling_ms = Quantile(timing.sampling, 0.5);
  r.rollout_ms = Quantile(timing.rollout, 0.5);
  r.cost_ms = Quantile(timing.cost, 0.5);
  r.update_ms = Quantile(timing.update, 0.5);
  const double sample_steps = static_cast<double>(r.samples) * r.horizon * config.mppi.iterations;
  r.sample_steps_per_s = sample_steps / (r.median_iteration_ms * 1e-3);
  r.dynamics_gflops = static_cast<double>(r.dynamics_flops_per_sample_step) * sample_steps / (r.rollout_ms * 1e-3) * 1e-9;
  return r;
}

}  // namespace beliefdrive::control
