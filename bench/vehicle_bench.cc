// Vehicle step + Jacobians for a batch of samples in float SIMD (structure of arrays, DESIGN.md
// 2.3), held against the machine's FP32 peak measured by an FMA kernel in the same run.
//
// Reported counters:
//   sample_steps/s   model steps (mean dynamics + A + G) per second
//   GFLOP/s          arithmetic flops counted by math::Counted for one sample-step (transcendental
//                    calls excluded: a lower bound) times sample_steps/s, over the timed loop
//   peak_fraction    GFLOP/s over the FMA peak measured by BM_PeakFma on the same machine/threads
#include <array>
#include <atomic>
#include <chrono>
#include <mutex>
#include <thread>
#include <vector>

#include <benchmark/benchmark.h>

#include "beliefdrive/math/flop_counter.h"
#include "beliefdrive/vehicle/jacobians.h"

namespace beliefdrive::vehicle {
namespace {

using B = xsimd::batch<float>;
constexpr size_t kLanes = B::size;

// Peak single-precision rate of one thread: independent FMA chains that fill the pipelines.
double MeasurePeakGflopsOneThread() {
  constexpr int kChains = 16;
  std::array<B, kChains> acc;
  for (int i = 0; i < kChains; ++i) acc[i] = B(1.0f + 1e-3f * static_cast<float>(i));
  const B a(0.999999f), c(1e-7f);
  const int iters = 2'000'000;
  const auto t0 = std::chrono::steady_clock::now();
  for (int it = 0; it < iters; ++it)
    for (int i = 0; i < kChains; ++i) acc[i] = xsimd::fma(acc[i], a, c);
  const auto t1 = std::chrono::steady_clock::now();
  float sink = 0.0f;
  for (int i = 0; i < kChains; ++i) sink += xsimd::hadd(acc[i]);
  benchmark::DoNotOptimize(sink);
  const double seconds = std::chrono::duration<double>(t1 - t0).count();
  return 2.0 * kLanes * kChains * static_cast<double>(iters) / seconds * 1e-9;
}

double PeakGflops(int threads) {
  static std::mutex mutex;
  static std::array<double, 8> cache{};
  std::lock_guard<std::mutex> lock(mutex);
  if (cache[threads] > 0.0) return cache[threads];
  std::vector<double> per(static_cast<size_t>(threads));
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) pool.emplace_back([&per, t] { per[t] = MeasurePeakGflopsOneThread(); });
  for (auto& th : pool) th.join();
  double sum = 0.0;
  for (double g : per) sum += g;
  return cache[threads] = sum;
}

// Arithmetic flops of one sample-step: Step + ComputeBeliefJacobians<4>, counted in double.
math::FlopCounts FlopsPerSampleStep() {
  using C = math::Counted;
  const Params<C> p = ParamsAs(DefaultParams(), C(0.0));
  State<C> x;
  for (auto& v : x) v = C(0.1);
  x[kVx] = C(6.0);
  x[kRpm] = C(3000.0);
  const Controls<C> u{C(0.5), C(0.1), C(0.2)};
  const auto terrain = TerrainInputs<C>::Flat(C(0.0));
  const auto learned = LearnedTerms<C>::Zero(C(0.0));
  math::CurrentFlopCounts() = {};
  const ModelOptions opt;
  benchmark::DoNotOptimize(Step(p, opt, x, u, terrain, learned));
  benchmark::DoNotOptimize(ComputeBeliefJacobians<4>(p, opt, x, u, terrain, learned, kBaselinePi));
  return math::CurrentFlopCounts();
}

// Structure of arrays: one array per state component, samples contiguous.
struct Batch {
  size_t n;
  std::array<std::vector<float, xsimd::aligned_allocator<float>>, kStateSize> x;
  std::array<std::vector<float, xsimd::aligned_allocator<float>>, kControlSize> u;
  std::vector<float, xsimd::aligned_allocator<float>> a_trace;  // sum of A's diagonal (keeps the work live)

  explicit Batch(size_t count) : n(count) {
    for (int k = 0; k < kStateSize; ++k) x[k].assign(n, 0.0f);
    for (int k = 0; k < kControlSize; ++k) u[k].assign(n, 0.0f);
    a_trace.assign(n, 0.0f);
    for (size_t i = 0; i < n; ++i) {
      const float f = static_cast<float>(i % 97) / 97.0f;
      x[kVx][i] = 1.0f + 10.0f * f;
      x[kVy][i] = 0.3f * (f - 0.5f);
      x[kRpm][i] = 1500.0f + 4000.0f * f;
      x[kSteer][i] = 200.0f * (f - 0.5f);
      u[kThrottle][i] = f;
      u[kBrakeCommand][i] = 0.2f * (1.0f - f);
      u[kSteerCommand][i] = 0.8f * (f - 0.5f);
    }
  }
};

void StepRange(const Params<B>& p, const ModelOptions& opt, Batch& b, size_t begin, size_t end) {
  const TerrainInputs<B> terrain = TerrainInputs<B>::Flat(B(0.0f));
  const LearnedTerms<B> learned = LearnedTerms<B>::Zero(B(0.0f));
  for (size_t i = begin; i < end; i += kLanes) {
    State<B> x;
    for (int k = 0; k < kStateSize; ++k) x[k] = B::load_aligned(&b.x[k][i]);
    Controls<B> u;
    for (int k = 0; k < kControlSize; ++k) u[k] = B::load_aligned(&b.u[k][i]);
    const State<B> next = Step(p, opt, x, u, terrain, learned);
    const auto J = ComputeBeliefJacobians<4>(p, opt, x, u, terrain, learned, kBaselinePi);
    for (int k = 0; k < kStateSize; ++k) next[k].store_aligned(&b.x[k][i]);
    B trace = J.A[0][0] + J.A[1][1] + J.A[2][2] + J.A[3][3] + J.G[3][3];
    trace.store_aligned(&b.a_trace[i]);
  }
}

void BM_VehicleStepWithJacobians(benchmark::State& state) {
  // Each benchmark thread owns n / threads samples (threads over sample blocks, DESIGN.md 2.2);
  // Google Benchmark sums the per-thread rate counters, so the totals are for all 4096 samples.
  const size_t n = 4096;
  const int threads = state.threads();
  const Params<B> p = ParamsAs(DefaultParams(), B(0.0f));
  const ModelOptions opt;
  Batch batch(n / static_cast<size_t>(threads));
  const double peak = PeakGflops(threads);  // measured before timing starts
  double seconds = 0.0;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    StepRange(p, opt, batch, 0, batch.n);
    benchmark::ClobberMemory();
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  const auto flops = FlopsPerSampleStep();
  const double steps = static_cast<double>(batch.n) * static_cast<double>(state.iterations());
  const double gflops = steps * static_cast<double>(flops.arithmetic) / seconds * 1e-9;
  state.counters["sample_steps/s"] = benchmark::Counter(steps, benchmark::Counter::kIsRate);
  state.counters["GFLOP/s"] = gflops;  // per thread; Google Benchmark sums over threads
  state.counters["peak_fraction"] = gflops / peak;  // summed over threads
  state.counters["flops/step"] = benchmark::Counter(static_cast<double>(flops.arithmetic), benchmark::Counter::kAvgThreads);
  state.counters["transc/step"] =
      benchmark::Counter(static_cast<double>(flops.transcendentals), benchmark::Counter::kAvgThreads);
  state.counters["peak_GFLOP/s"] = benchmark::Counter(peak, benchmark::Counter::kAvgThreads);
  state.counters["lanes"] = benchmark::Counter(static_cast<double>(kLanes), benchmark::Counter::kAvgThreads);
  state.SetLabel(std::string("arch=") + xsimd::default_arch::name());
}
BENCHMARK(BM_VehicleStepWithJacobians)->Threads(1)->Threads(2)->UseRealTime()->Unit(benchmark::kMicrosecond);

void BM_PeakFma(benchmark::State& state) {
  const int threads = static_cast<int>(state.range(0));
  for (auto _ : state) benchmark::DoNotOptimize(PeakGflops(threads));
  state.counters["peak_GFLOP/s"] = PeakGflops(threads);
  state.SetLabel(std::string("arch=") + xsimd::default_arch::name());
}
BENCHMARK(BM_PeakFma)->Arg(1)->Arg(2)->Iterations(1);

}  // namespace
}  // namespace beliefdrive::vehicle
