// Control sampling throughput (control/sampling.h): colored and white noise batches [N][T][U] at
// the controller's sizes, one and two threads. Reported: sequences/s (one control of one sample)
// and the time per batch; docs/performance.md "Control sampling".
#include <cstdint>
#include <vector>

#include <benchmark/benchmark.h>

#include "beliefdrive/control/sampling.h"

namespace beliefdrive::control {
namespace {

void BM_Sample(benchmark::State& state, NoiseKind kind, int controls) {
  const int samples = static_cast<int>(state.range(0)), horizon = static_cast<int>(state.range(1));
  const int threads = static_cast<int>(state.range(2));
  SamplingOptions o;
  o.kind = kind;
  o.std_dev.assign(static_cast<std::size_t>(controls), 0.3);
  o.exponent.assign(static_cast<std::size_t>(controls), 1.0);
  o.u_min.assign(static_cast<std::size_t>(controls), -1.0);
  o.u_max.assign(static_cast<std::size_t>(controls), 1.0);
  ControlSampler sampler(o);
  const std::size_t step = static_cast<std::size_t>(horizon) * controls;
  std::vector<float> nominal(step, 0.1f), out(step * samples), unclamped(step * samples);
  uint64_t iteration = 0;
  for (auto _ : state) {
    sampler.Sample(nominal, samples, horizon, 7, iteration++, out, threads, unclamped);
    benchmark::DoNotOptimize(out.data());
  }
  state.counters["sequences/s"] = benchmark::Counter(static_cast<double>(samples) * controls * state.iterations(),
                                                     benchmark::Counter::kIsRate);
}

void Sizes(benchmark::internal::Benchmark* b) {
  for (int threads : {1, 2}) {
    b->Args({4096, 250, threads});
    b->Args({2048, 250, threads});
  }
  b->Unit(benchmark::kMillisecond)->UseRealTime();
}

BENCHMARK_CAPTURE(BM_Sample, colored_u2, NoiseKind::kColored, 2)->Apply(Sizes);
BENCHMARK_CAPTURE(BM_Sample, colored_u3, NoiseKind::kColored, 3)->Apply(Sizes);
BENCHMARK_CAPTURE(BM_Sample, white_u2, NoiseKind::kGaussian, 2)->Apply(Sizes);

}  // namespace
}  // namespace beliefdrive::control
