// Speed of the MuJoCo plant (DESIGN.md 2.7: timings live here, not in tests; docs/simulator.md
// 1.10 quotes it). One iteration is one 50 Hz control step (control_dt / physics_dt = 10 MuJoCo
// steps) cruising at 8 m/s with gentle steering over a 200 m rolling world, on one thread, with
// the default Newton solver (fast_solver:0) and PGS (fast_solver:1). Counters: physics_steps/s
// (per CPU second of the benchmark thread) and real_time_factor (simulated seconds per CPU second).
#include <algorithm>
#include <cmath>

#include <benchmark/benchmark.h>

#include "beliefdrive/sim/plant.h"
#include "beliefdrive/terrain/layers.h"

namespace {

using namespace beliefdrive;

// 200 m x 200 m of dirt at 0.25 m, z = 0.5 sin(0.2 x) cos(0.15 y) (sim_plant_test's rolling world).
sim::World RollingWorld() {
  sim::World w{sim::WorldOptions{}, terrain::GridMap("world", {0.0, 0.0}, {200.0, 200.0}, 0.25), {}, {}, {}, {}};
  terrain::GridMap& m = w.map;
  m.Add(terrain::layers::kElevation, 0.0f);
  m.Add(terrain::layers::kTerrainClass, static_cast<float>(static_cast<int>(sim::TerrainClass::kDirt)));
  for (int i = 0; i < m.size()(0); ++i)
    for (int j = 0; j < m.size()(1); ++j) {
      const terrain::Index idx(i, j);
      const Eigen::Vector2d p = m.PositionOf(idx);
      m.At(terrain::layers::kElevation, idx) = static_cast<float>(0.5 * std::sin(0.2 * p.x()) * std::cos(0.15 * p.y()));
    }
  return w;
}

void BM_PlantControlStep(benchmark::State& state) {
  static const sim::World world = RollingWorld();
  sim::PlantParams params;
  params.fast_solver = state.range(0) != 0;
  sim::Plant plant(world, params);
  plant.Reset(-80.0, 0.0, 0.0);
  sim::PlantState s = plant.state();
  double integral = 0.0;  // PI cruise control towards 8 m/s
  const long steps0 = plant.physics_steps();
  long reset_steps = 0;
  for (auto _ : state) {
    const double e = 8.0 - s.x[vehicle::kVx];
    integral = std::clamp(integral + 0.02 * 0.5 * e, 0.0, 1.0);
    s = plant.Step({std::clamp(0.8 * e + integral, 0.0, 1.0), e < -1.0 ? 0.3 : 0.0, 0.3 * std::sin(0.5 * s.t)});
    if (s.t >= 10.0) {  // 80 m driven: back to the start, away from the map edge
      state.PauseTiming();
      const long before = plant.physics_steps();
      plant.Reset(-80.0, 0.0, 0.0);
      reset_steps += plant.physics_steps() - before;  // the settling steps are not timed
      s = plant.state();
      integral = 0.0;
      state.ResumeTiming();
    }
  }
  const double physics_steps = static_cast<double>(plant.physics_steps() - steps0 - reset_steps);
  state.counters["physics_steps/s"] = benchmark::Counter(physics_steps, benchmark::Counter::kIsRate);
  state.counters["real_time_factor"] = benchmark::Counter(physics_steps * params.physics_dt, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_PlantControlStep)->ArgName("fast_solver")->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

}  // namespace
