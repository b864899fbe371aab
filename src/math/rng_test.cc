#include "beliefdrive/math/rng.h"

#include <cmath>
#include <concepts>
#include <cstdint>
#include <random>
#include <set>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace beliefdrive::math {
namespace {

static_assert(std::uniform_random_bit_generator<Rng>);

TEST(Rng, IsSplitMix64) {
  // The reference SplitMix64 generator (Vigna's splitmix64.c) seeded with 1234567 returns
  // 6457827717110365317, 3203168211198807973, 9817491932198370423, 4593380528125082431,
  // 16408922859458223821. math::SplitMix64 adds the increment before mixing, so Rng(seed)'s value
  // k is the reference's value k + 1: exact on every platform.
  EXPECT_EQ(SplitMix64(1234567), 6457827717110365317ULL);
  Rng rng(1234567);
  const uint64_t expected[] = {3203168211198807973ULL, 9817491932198370423ULL, 4593380528125082431ULL,
                               16408922859458223821ULL};
  for (uint64_t e : expected) EXPECT_EQ(rng(), e);
  EXPECT_EQ(rng.count(), 4u);
  // Counter-based: value k is SplitMix64(key + k * gamma).
  Rng other(99);
  for (uint64_t k = 1; k <= 3; ++k) EXPECT_EQ(other(), SplitMix64(99 + k * kGoldenGamma));
}

TEST(Rng, StreamsAreIndependentAndNested) {
  EXPECT_EQ(StreamSeed(7, 1, 2, 3), StreamSeed(StreamSeed(StreamSeed(7, 1), 2), 3));
  EXPECT_EQ(Rng(7, 4).key(), StreamSeed(7, 4));
  std::set<uint64_t> keys;
  for (uint64_t seed = 0; seed < 20; ++seed)
    for (uint64_t stream = 0; stream < 20; ++stream) keys.insert(StreamSeed(seed, stream));
  EXPECT_EQ(keys.size(), 400u);
  // Neighbouring streams are uncorrelated: the sign of (u - 1/2) agrees about half the time.
  Rng a(5, 1), b(5, 2);
  int agree = 0;
  for (int i = 0; i < 20000; ++i) agree += (a.Uniform() < 0.5) == (b.Uniform() < 0.5);
  EXPECT_NEAR(agree / 20000.0, 0.5, 0.02);
}

TEST(Rng, ResultsDoNotDependOnTheThreadCount) {
  // Each task draws from its own stream StreamSeed(seed, task): the same numbers whether the tasks
  // run on one thread in order or on several threads in any order.
  constexpr int kTasks = 16;
  auto run = [](int threads) {
    std::vector<double> out(kTasks);
    std::vector<std::thread> pool;
    for (int t = 0; t < threads; ++t)
      pool.emplace_back([&, t] {
        for (int task = kTasks - 1 - t; task >= 0; task -= threads) {
          Rng rng(42, static_cast<uint64_t>(task));
          double s = 0.0;
          for (int i = 0; i < 1000; ++i) s += rng.Normal();
          out[static_cast<size_t>(task)] = s;
        }
      });
    for (auto& th : pool) th.join();
    return out;
  };
  EXPECT_EQ(run(1), run(3));
}

TEST(Rng, DistributionsHaveTheirMoments) {
  Rng rng(2024);
  constexpr int n = 200000;
  double su = 0.0, sn = 0.0, sn2 = 0.0, lo = 1.0, hi = 0.0;
  std::vector<int> ints(6, 0);
  int heads = 0;
  for (int i = 0; i < n; ++i) {
    const double u = rng.Uniform();
    lo = std::min(lo, u);
    hi = std::max(hi, u);
    su += u;
    const double z = rng.Normal();
    sn += z;
    sn2 += z * z;
    ++ints[static_cast<size_t>(rng.Int(0, 5))];
    heads += rng.Bernoulli(0.25);
  }
  EXPECT_GE(lo, 0.0);
  EXPECT_LT(hi, 1.0);
  EXPECT_NEAR(su / n, 0.5, 0.005);
  EXPECT_NEAR(sn / n, 0.0, 0.01);
  EXPECT_NEAR(sn2 / n, 1.0, 0.01);
  for (int c : ints) EXPECT_NEAR(c / double(n), 1.0 / 6.0, 0.005);
  EXPECT_NEAR(heads / double(n), 0.25, 0.005);
  // The std-like adapters draw the same values as the members.
  Rng a(3), b(3);
  UniformDistribution<float> uf(-1.0f, 1.0f);
  NormalDistribution<double> nd(2.0, 0.5);
  EXPECT_EQ(uf(a), static_cast<float>(b.Uniform(-1.0, 1.0)));
  EXPECT_EQ(nd(a), b.Normal(2.0, 0.5));
  EXPECT_EQ(rng.Uniform(3.0, 3.0), 3.0);
}

}  // namespace
}  // namespace beliefdrive::math
