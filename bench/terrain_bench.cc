// Terrain query benchmarks (DESIGN.md 2.7: timings live here, not in tests).
// Link with benchmark::benchmark_main. Counter "queries/s" is the query throughput.
#include <cmath>
#include <random>
#include <vector>

#include <benchmark/benchmark.h>

#include "beliefdrive/terrain/grid_map.h"
#include "beliefdrive/terrain/normals.h"

namespace {

using beliefdrive::terrain::GridMap;
using beliefdrive::terrain::LayerSampler;

// A 100 m x 100 m local map at 0.2 m (500 x 500 cells) of smooth random terrain.
GridMap BenchMap() {
  GridMap m("odom", {0.0, 0.0}, {100.0, 100.0}, 0.2);
  std::mt19937 rng(1);
  std::normal_distribution<float> noise(0.0f, 0.05f);
  Eigen::MatrixXf z(m.size().x(), m.size().y());
  for (int j = 0; j < z.cols(); ++j)
    for (int i = 0; i < z.rows(); ++i) z(i, j) = 0.01f * static_cast<float>(i) + 0.3f * std::sin(0.05f * j) + noise(rng);
  m.Add("elevation", z);
  return m;
}

struct Positions {
  std::vector<float> x, y;
};
Positions RandomPositions(std::size_t n, float half_extent) {
  std::mt19937 rng(2);
  std::uniform_real_distribution<float> u(-half_extent, half_extent);
  Positions p{std::vector<float>(n), std::vector<float>(n)};
  for (std::size_t k = 0; k < n; ++k) {
    p.x[k] = u(rng);
    p.y[k] = u(rng);
  }
  return p;
}

// One bilinear query per call through GridMap::Interpolate (name lookup included), cycling over
// 4096 prepared positions.
void BM_InterpolateScalarByName(benchmark::State& state) {
  const GridMap m = BenchMap();
  const Positions p = RandomPositions(4096, 49.0f);
  std::size_t k = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(m.Interpolate("elevation", p.x[k], p.y[k]));
    k = (k + 1) & 4095;
  }
  state.counters["queries/s"] = benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_InterpolateScalarByName);

// One bilinear query per call through a resolved LayerSampler.
void BM_InterpolateScalar(benchmark::State& state) {
  const GridMap m = BenchMap();
  const LayerSampler s = m.Sampler("elevation");
  const Positions p = RandomPositions(4096, 49.0f);
  std::size_t k = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(s.Interpolate(p.x[k], p.y[k]));
    k = (k + 1) & 4095;
  }
  state.counters["queries/s"] = benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_InterpolateScalar);

// Batched bilinear queries; range(0) positions, spread over the map (arg 1: half extent 49 m) or
// concentrated as in an MPPI rollout fan (arg 1 = 10 m: caches hot).
void BM_InterpolateBatch(benchmark::State& state) {
  const GridMap m = BenchMap();
  const LayerSampler s = m.Sampler("elevation");
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  const Positions p = RandomPositions(n, static_cast<float>(state.range(1)));
  std::vector<float> out(n);
  for (auto _ : state) {
    s.InterpolateBatch(p.x, p.y, out);
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.counters["queries/s"] =
      benchmark::Counter(static_cast<double>(state.iterations() * n), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_InterpolateBatch)->Args({4096, 49})->Args({4096, 10});

void BM_NearestBatch(benchmark::State& state) {
  const GridMap m = BenchMap();
  const LayerSampler s = m.Sampler("elevation");
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  const Positions p = RandomPositions(n, 49.0f);
  std::vector<float> out(n);
  for (auto _ : state) {
    s.NearestBatch(p.x, p.y, out);
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.counters["queries/s"] =
      benchmark::Counter(static_cast<double>(state.iterations() * n), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_NearestBatch)->Arg(4096);

// Normals of the whole 500 x 500 map with a 0.6 m (w = 3) box window.
void BM_ComputeNormals(benchmark::State& state) {
  GridMap m = BenchMap();
  beliefdrive::terrain::NormalOptions options;
  options.smoothing_radius_m = 0.6;
  for (auto _ : state) benchmark::DoNotOptimize(beliefdrive::terrain::ComputeNormals(m, options));
  state.counters["cells/s"] = benchmark::Counter(static_cast<double>(state.iterations() * m.size().prod()),
                                                 benchmark::Counter::kIsRate);
}
BENCHMARK(BM_ComputeNormals)->Unit(benchmark::kMillisecond);

}  // namespace
