#include "beliefdrive/runtime/benchmark.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>
#include <thread>

#include "beliefdrive/math/rng.h"
#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"

namespace beliefdrive::runtime {

int DefaultThreads() { return std::max(1, static_cast<int>(std::thread::hardware_concurrency())); }

std::vector<double> RandomWalkControls(int N, int T, uint64_t seed) {
  std::vector<double> u(static_cast<std::size_t>(N) * T * 3);
  for (int n = 0; n < N; ++n) {
    math::Rng rng(seed, static_cast<uint64_t>(n));
    double th = 0.4, br = 0.0, st = 0.0;
    for (int t = 0; t < T; ++t) {
      th = std::clamp(th + 0.04 * rng.Normal(), 0.0, 1.0);
      br = std::clamp(br + 0.02 * rng.Normal() - 0.005, 0.0, 1.0);
      st = std::clamp(st + 0.05 * rng.Normal(), -1.0, 1.0);
      double* p = u.data() + (static_cast<std::size_t>(n) * T + t) * 3;
      p[0] = th;
      p[1] = br;
      p[2] = st;
    }
  }
  return u;
}

terrain::GridMap BenchmarkMap() {
  terrain::GridMap map("world", Eigen::Vector2d(0.0, 0.0), Eigen::Vector2d(200.0, 200.0), 0.2);
  map.AddFromPosition(terrain::layers::kElevation, [](const Eigen::Vector2d& p) {
    return 0.8 * std::sin(p.x() / 11.0) * std::cos(p.y() / 13.0) + 0.1 * std::sin(p.x() / 1.7);
  });
  terrain::ComputeNormals(map, {});
  return map;
}

namespace {

double MedianMs(RolloutEngine& engine, const RolloutRequest<float>& req, int repeats) {
  RolloutResult<float> res;
  engine.Rollout(req, &res);  // warm-up: workspaces, page faults
  std::vector<double> ms;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    engine.Rollout(req, &res);
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return ms[ms.size() / 2];
}

}  // namespace

ModelBenchResult BenchmarkModel(const BeliefModel& model, const ModelBenchOptions& o) {
  if (o.samples < 1 || o.horizon < 1 || o.threads < 1 || o.repeats < 1)
    throw std::invalid_argument("bench model: samples, horizon, threads and repeats must be >= 1");
  ModelBenchResult r;
  r.samples = o.samples;
  r.horizon = o.horizon;
  r.threads = o.threads;
  r.seed = o.seed;
  RolloutEngine engine(model, {o.threads, o.isa, o.compiled_structures});
  r.isa = std::string(IsaName(engine.isa()));
  r.kernel = engine.float_kernel();
  const std::vector<double> controls = RandomWalkControls(o.samples, o.horizon, o.seed);
  r.controls.assign(controls.begin(), controls.end());
  const auto view = std::make_shared<const TerrainView>(BenchmarkMap());
  const vehicle::FeedbackGains gains = vehicle::FeedbackGains::SpeedAndSteer(1.0, 0.3, 1.0);
  RolloutRequest<float> req;
  req.x0[vehicle::kVx] = 5.0;
  req.x0[vehicle::kRpm] = 3000.0;
  req.history.assign(static_cast<std::size_t>(model.history_frames()) * 22, 0.0);
  for (int k = 0; k < model.history_frames(); ++k) {
    double* row = req.history.data() + static_cast<std::size_t>(k) * 22;
    row[vehicle::kPx] = -5.0 * 0.02 * (model.history_frames() - k);
    row[vehicle::kVx] = 5.0;
    row[vehicle::kRpm] = 3000.0;
    row[16] = 0.4;
    row[21] = 1.0;
  }
  req.init_control = {0.4, 0.0, 0.0};
  req.samples = o.samples;
  req.horizon = o.horizon;
  req.controls = r.controls;
  req.gains = o.closed_loop ? &gains : nullptr;
  req.terrain = o.terrain ? view.get() : nullptr;
  r.x0 = req.x0;
  r.history = req.history;
  if (o.terrain) r.terrain = view;
  if (o.closed_loop) r.gains = gains;
  r.peak_gflops = MeasurePeakGflops(engine.isa(), o.threads);
  r.ms_per_rollout = MedianMs(engine, req, o.repeats);
  req.terrain = nullptr;
  r.ms_per_rollout_flat = MedianMs(engine, req, o.repeats);
  r.sample_steps_per_s = static_cast<double>(o.samples) * o.horizon / (r.ms_per_rollout * 1e-3);
  r.flops = CountStepFlops(model, o.closed_loop);
  CountStepFlopShares(model, o.closed_loop, &r.network_flops, &r.jacobian_flops);
  r.gflops = static_cast<double>(r.flops.arithmetic) * r.sample_steps_per_s * 1e-9;
  return r;
}

}  // namespace beliefdrive::runtime
