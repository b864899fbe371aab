// The project's one convention for random numbers (DESIGN.md 2.4: every random stream is seeded,
// the seed is written into every output, the same seed gives the same result bit for bit).
//
//   - Engine: math::Rng, a counter-based SplitMix64 generator. Value k (k = 1, 2, ...) of the
//     stream with key K is math::SplitMix64(K + k * 0x9e3779b97f4a7c15) (hash.h; the reference
//     splitmix64 generator seeded with K, from its second value on): exact 64-bit integer
//     arithmetic, identical on every platform and standard library (std::mt19937 is portable,
//     but std::uniform_real_distribution and std::normal_distribution are implementation-defined,
//     so they are not used).
//   - Sub-streams: every independent consumer (a world layer, an episode, a sensor, a driver)
//     draws from its own stream, keyed by StreamSeed(seed, id, ...). Results therefore do not
//     depend on the order in which threads run or on how many there are: a task derives its
//     stream from (seed, task ids), never from a generator shared between tasks. Adding a stream
//     never changes the others.
//   - Distributions: Uniform, Int, Bernoulli and Normal below, written out here (Normal is
//     Box-Muller on two uniforms; its log/sqrt/cos come from libm, so Normal is bit-identical
//     wherever libm rounds these the same way, e.g. glibc on x86-64).
//   - No std::random_device, std::rand or time-based seeds anywhere: a seed is always an input.
//   - LibTorch's own generator (learn module only) is seeded with torch::manual_seed from the
//     configured training seed (training.seed, and training.seed + epoch before each epoch's
//     shuffle); docs/learning.md.
//
// docs/simulator.md ("Random streams") lists the streams of the simulator.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>

#include "beliefdrive/math/hash.h"

namespace beliefdrive::math {

/// The SplitMix64 increment (2^64 / golden ratio, odd).
inline constexpr uint64_t kGoldenGamma = 0x9e3779b97f4a7c15ULL;

/// Key of sub-stream `stream` of `seed`: SplitMix64(SplitMix64(seed) ^ (stream * 0xd1b54a32d192ed03)).
/// Distinct (seed, stream) pairs give unrelated keys; use one stream id per independent consumer.
constexpr uint64_t StreamSeed(uint64_t seed, uint64_t stream) {
  return SplitMix64(SplitMix64(seed) ^ (stream * 0xd1b54a32d192ed03ULL));
}

/// Nested sub-streams: StreamSeed(seed, a, b, ...) = StreamSeed(StreamSeed(seed, a), b, ...),
/// e.g. StreamSeed(seed, world, stream, episode).
template <class... Ids>
constexpr uint64_t StreamSeed(uint64_t seed, uint64_t a, uint64_t b, Ids... rest) {
  return StreamSeed(StreamSeed(seed, a), b, static_cast<uint64_t>(rest)...);
}

/// Counter-based SplitMix64 stream. Satisfies std::uniform_random_bit_generator (but use the
/// member distributions, not std's, for portable results). Copying a Rng copies its position.
class Rng {
 public:
  using result_type = uint64_t;

  /// The stream with this key (a StreamSeed value, or any 64-bit seed).
  explicit constexpr Rng(uint64_t key) : key_(key) {}
  /// The stream StreamSeed(seed, stream).
  constexpr Rng(uint64_t seed, uint64_t stream) : key_(StreamSeed(seed, stream)) {}

  static constexpr result_type min() { return 0; }
  static constexpr result_type max() { return ~result_type{0}; }

  /// The next 64 random bits.
  constexpr result_type operator()() { return SplitMix64(key_ + kGoldenGamma * ++counter_); }

  /// Uniform in [0, 1), from the top 53 bits (UnitFromBits).
  constexpr double Uniform() { return UnitFromBits((*this)()); }
  /// Uniform in [lo, hi): lo + (hi - lo) * Uniform().
  constexpr double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  /// Integer in [lo, hi] (both included), lo <= hi.
  constexpr int Int(int lo, int hi) { return lo + std::min(static_cast<int>(Uniform() * (hi - lo + 1)), hi - lo); }
  /// True with probability p.
  constexpr bool Bernoulli(double p) { return Uniform() < p; }
  /// Standard normal (Box-Muller; consumes two values of the stream per call).
  double Normal() {
    const double u1 = 1.0 - Uniform();  // (0, 1]: log(u1) is finite
    const double u2 = Uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
  }
  /// Normal with the given mean and standard deviation.
  double Normal(double mean, double stddev) { return mean + stddev * Normal(); }

  uint64_t key() const { return key_; }
  /// Values drawn so far.
  uint64_t count() const { return counter_; }
  /// Skips the next `values` values (for code that computes them itself from key() and count()).
  constexpr void Discard(uint64_t values) { counter_ += values; }

 private:
  uint64_t key_;
  uint64_t counter_ = 0;
};

/// Portable stand-ins for std's distributions, called like them (`u(rng)`) on a math::Rng:
/// `math::UniformDistribution<float> u(-1.0f, 1.0f); float x = u(rng);`.
template <class T = double>
struct UniformDistribution {
  T lo = 0, hi = 1;  ///< [lo, hi)
  T operator()(Rng& rng) const { return static_cast<T>(rng.Uniform(lo, hi)); }
};
template <class T = double>
struct NormalDistribution {
  T mean = 0, stddev = 1;
  T operator()(Rng& rng) const { return static_cast<T>(rng.Normal(mean, stddev)); }
};
struct BernoulliDistribution {
  double p = 0.5;
  bool operator()(Rng& rng) const { return rng.Bernoulli(p); }
};

}  // namespace beliefdrive::math
