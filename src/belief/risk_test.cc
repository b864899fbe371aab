#include "beliefdrive/belief/risk.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <stdexcept>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"

#include "test_util.h"

namespace beliefdrive::belief {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

double Risk(const std::vector<double>& costs, RiskMeasure m, double alpha = 1.0) {
  return EvaluateRisk(std::span<const double>(costs), RiskOptions{m, alpha});
}

// Exact empirical CVaR computed independently of the Rockafellar-Uryasev form used by the library:
// the mean of the worst (1 - alpha) fraction of the mass, each cost carrying 1/n, walking down from
// the largest cost and taking a fraction of the boundary atom.
double ExactCvarByMass(std::vector<double> l, double alpha) {
  std::sort(l.begin(), l.end(), std::greater<>());
  const double n = static_cast<double>(l.size());
  double mass_left = 1.0 - alpha, acc = 0.0;
  if (mass_left <= 0.0) return l.front();
  for (double v : l) {
    const double take = std::min(mass_left, 1.0 / n);
    acc += take * v;
    mass_left -= take;
    if (mass_left <= 1e-15) break;
  }
  return acc / (1.0 - alpha);
}

// Brute-force minimum of v + sum_i (l_i - v)^+ / (n (1 - alpha)) over v in the costs (the objective is
// piecewise linear and convex with kinks at the costs, so its minimum is attained at one of them).
double RuMinimum(const std::vector<double>& l, double alpha) {
  double best = kInf;
  for (double v : l) {
    double excess = 0.0;
    for (double x : l) excess += std::max(x - v, 0.0);
    best = std::min(best, v + excess / (static_cast<double>(l.size()) * (1.0 - alpha)));
  }
  return best;
}

std::vector<double> RandomCosts(math::Rng& rng, std::size_t n) {
  math::UniformDistribution<double> u(0.0, 100.0);
  math::BernoulliDistribution tie(0.2);
  std::vector<double> c(n);
  for (std::size_t i = 0; i < n; ++i) c[i] = (i > 0 && tie(rng)) ? c[i - 1] : u(rng);  // some ties
  return c;
}

// The digits of pi as costs (n = 9): sorted 1, 1, 2, 3, 4, 5, 5, 6, 9; sum 36.
const std::vector<double> kPi = {3, 1, 4, 1, 5, 9, 2, 6, 5};

TEST(Risk, VaRMatchesNumpyPercentileByHand) {
  // h = (n - 1) alpha = 8 alpha; VaR = l[floor h] + (h - floor h)(l[floor h + 1] - l[floor h]).
  // Values computed by hand, and checked once with numpy 1.24 np.percentile(kPi, 100 alpha):
  //   alpha 0    h 0    -> 1
  //   alpha 0.1  h 0.8  -> 1 + 0.8 (1 - 1) = 1
  //   alpha 0.25 h 2    -> 2
  //   alpha 0.3  h 2.4  -> 2 + 0.4 (3 - 2) = 2.4
  //   alpha 0.5  h 4    -> 4
  //   alpha 0.6  h 4.8  -> 4 + 0.8 (5 - 4) = 4.8
  //   alpha 0.9  h 7.2  -> 6 + 0.2 (9 - 6) = 6.6
  //   alpha 0.95 h 7.6  -> 6 + 0.6 (9 - 6) = 7.8
  //   alpha 1    h 8    -> 9
  const std::vector<std::pair<double, double>> cases = {{0.0, 1.0}, {0.1, 1.0}, {0.25, 2.0}, {0.3, 2.4}, {0.5, 4.0},
                                                        {0.6, 4.8}, {0.9, 6.6}, {0.95, 7.8}, {1.0, 9.0}};
  for (const auto& [alpha, expected] : cases) EXPECT_NEAR(Risk(kPi, RiskMeasure::kVaR, alpha), expected, 1e-12) << alpha;
  // Even n = 4, costs 10, 20, 30, 40: h = 3 alpha; alpha 0.5 -> 20 + 0.5 * 10 = 25; alpha 0.9 -> 30 + 0.7 * 10 = 37.
  const std::vector<double> four = {40, 10, 30, 20};
  EXPECT_NEAR(Risk(four, RiskMeasure::kVaR, 0.5), 25.0, 1e-12);
  EXPECT_NEAR(Risk(four, RiskMeasure::kVaR, 0.9), 37.0, 1e-12);
}

TEST(Risk, SimpleMeasures) {
  EXPECT_DOUBLE_EQ(Risk(kPi, RiskMeasure::kMean), 4.0);
  EXPECT_DOUBLE_EQ(Risk(kPi, RiskMeasure::kMax), 9.0);
  EXPECT_DOUBLE_EQ(Risk(kPi, RiskMeasure::kMin), 1.0);
  EXPECT_DOUBLE_EQ(Risk(kPi, RiskMeasure::kMedian), 4.0);                       // odd n: l[4]
  EXPECT_DOUBLE_EQ(Risk({4, 1, 3, 2}, RiskMeasure::kMedian), 2.5);              // even n: (2 + 3) / 2
  EXPECT_DOUBLE_EQ(Risk({1, 2, 3, 4, 100, 7}, RiskMeasure::kMedian), 3.5);      // (3 + 4) / 2
  EXPECT_DOUBLE_EQ(Risk({7}, RiskMeasure::kMedian), 7.0);
  for (auto m : {RiskMeasure::kMean, RiskMeasure::kMax, RiskMeasure::kMin, RiskMeasure::kVaR, RiskMeasure::kCVaR,
                 RiskMeasure::kCVaRExact})
    EXPECT_DOUBLE_EQ(Risk({7}, m, 0.3), 7.0);
}

TEST(Risk, CvarHandValues) {
  // Paper formula, alpha 0.5: VaR 4, excess (5-4)+(5-4)+(6-4)+(9-4) = 9, CVaR = 4 + 9 / (9 * 0.5) = 6.
  EXPECT_NEAR(Risk(kPi, RiskMeasure::kCVaR, 0.5), 6.0, 1e-12);
  // Paper formula, alpha 0.9: VaR 6.6, excess 9 - 6.6 = 2.4, CVaR = 6.6 + 2.4 / 0.9 = 9.2667 > max = 9.
  EXPECT_NEAR(Risk(kPi, RiskMeasure::kCVaR, 0.9), 6.6 + 2.4 / 0.9, 1e-12);
  // Exact, alpha 0.5: worst 4.5 atoms = 9, 6, 5, 5 and half of 4: (25 + 2) / 4.5 = 6.
  EXPECT_NEAR(Risk(kPi, RiskMeasure::kCVaRExact, 0.5), 6.0, 1e-12);
  // Exact, alpha 2/3: worst 3 atoms 9, 6, 5: 20 / 3.
  EXPECT_NEAR(Risk(kPi, RiskMeasure::kCVaRExact, 2.0 / 3.0), 20.0 / 3.0, 1e-12);
  // Exact, alpha 0.9: the worst 0.9 atoms are all the 9.
  EXPECT_NEAR(Risk(kPi, RiskMeasure::kCVaRExact, 0.9), 9.0, 1e-12);
}

TEST(Risk, CvarEndpointsAreMeanAndMax) {
  math::Rng rng(3);
  for (std::size_t n : {1u, 2u, 5u, 9u, 17u, 33u, 50u}) {
    for (int trial = 0; trial < 20; ++trial) {
      const auto c = RandomCosts(rng, n);
      const double mean = std::accumulate(c.begin(), c.end(), 0.0) / double(n);
      const double max = *std::max_element(c.begin(), c.end());
      for (auto m : {RiskMeasure::kCVaR, RiskMeasure::kCVaRExact}) {
        EXPECT_NEAR(Risk(c, m, 0.0), mean, 1e-12 * max) << RiskMeasureName(m) << " n " << n;
        EXPECT_EQ(Risk(c, m, 1.0), max) << RiskMeasureName(m) << " n " << n;
      }
    }
  }
}

TEST(Risk, CvarAtLeastVarAndExactMatchesIndependentForms) {
  math::Rng rng(4);
  math::UniformDistribution<double> ua(0.0, 1.0);
  for (int trial = 0; trial < 2000; ++trial) {
    const std::size_t n = 1 + std::size_t(trial % 40);  // covers the stack and the heap path (n > 33)
    const auto c = RandomCosts(rng, n);
    const double alpha = trial % 10 == 0 ? 0.0 : ua(rng);
    const double var = Risk(c, RiskMeasure::kVaR, alpha);
    const double cvar = Risk(c, RiskMeasure::kCVaR, alpha);
    const double exact = Risk(c, RiskMeasure::kCVaRExact, alpha);
    EXPECT_GE(cvar, var - 1e-12) << trial;
    EXPECT_NEAR(exact, ExactCvarByMass(c, alpha), 1e-9) << trial << " alpha " << alpha;
    EXPECT_NEAR(exact, RuMinimum(c, alpha), 1e-9) << trial;
    EXPECT_LE(exact, *std::max_element(c.begin(), c.end()) + 1e-12);
    EXPECT_GE(exact, Risk(c, RiskMeasure::kMean) - 1e-9);
  }
}

TEST(Risk, PaperCvarIsMonotoneAtTheKnots) {
  math::Rng rng(5);
  for (std::size_t n : {2u, 3u, 9u, 17u}) {
    for (int trial = 0; trial < 200; ++trial) {
      const auto c = RandomCosts(rng, n);
      double prev = -kInf;
      for (std::size_t k = 0; k < n; ++k) {  // alpha = k / (n - 1), the last knot is alpha = 1
        const double alpha = double(k) / double(n - 1);
        const double v = Risk(c, RiskMeasure::kCVaR, alpha);
        EXPECT_GE(v, prev - 1e-12 * std::abs(prev)) << "n " << n << " k " << k;
        prev = v;
      }
    }
  }
}

TEST(Risk, ExactCvarIsMonotoneOnAFineGrid) {
  math::Rng rng(6);
  for (std::size_t n : {2u, 3u, 9u, 17u, 40u}) {
    for (int trial = 0; trial < 50; ++trial) {
      const auto c = RandomCosts(rng, n);
      double prev = -kInf;
      for (int i = 0; i <= 1000; ++i) {
        const double v = Risk(c, RiskMeasure::kCVaRExact, i / 1000.0);
        EXPECT_GE(v, prev - 1e-12 * std::abs(prev)) << "n " << n << " alpha " << i / 1000.0;
        prev = v;
      }
    }
  }
}

TEST(Risk, PaperCvarCounterexamples) {
  // Not monotone between knots: costs {0, 1 x 8}, n = 9.
  //   alpha 0.12:  h = 0.96, VaR 0.96, excess 8 * 0.04 = 0.32, CVaR = 0.96 + 0.32 / (9 * 0.88) = 1.000404
  //   alpha 0.125: h = 1 (a knot), VaR 1, no excess, CVaR = 1
  const std::vector<double> c = {0, 1, 1, 1, 1, 1, 1, 1, 1};
  EXPECT_NEAR(Risk(c, RiskMeasure::kCVaR, 0.12), 0.96 + 0.32 / 7.92, 1e-12);
  EXPECT_DOUBLE_EQ(Risk(c, RiskMeasure::kCVaR, 0.125), 1.0);
  EXPECT_GT(Risk(c, RiskMeasure::kCVaR, 0.12), Risk(c, RiskMeasure::kCVaR, 0.125));
  EXPECT_LE(Risk(c, RiskMeasure::kCVaRExact, 0.12), Risk(c, RiskMeasure::kCVaRExact, 0.125));
  // Above the maximum as alpha -> 1: costs {0 x 8, 1}, alpha 0.99: h = 7.92, VaR 0.92,
  // CVaR = 0.92 + 0.08 / 0.09 = 1.80889 > max = 1 (the limit is max + (n-1)/n (l_8 - l_7) = 1.8889).
  const std::vector<double> d = {0, 0, 0, 0, 0, 0, 0, 0, 1};
  EXPECT_NEAR(Risk(d, RiskMeasure::kCVaR, 0.99), 0.92 + 0.08 / 0.09, 1e-12);
  EXPECT_NEAR(Risk(d, RiskMeasure::kCVaR, 1.0 - 1e-9), 1.0 + 8.0 / 9.0, 1e-6);
  EXPECT_DOUBLE_EQ(Risk(d, RiskMeasure::kCVaR, 1.0), 1.0);
  EXPECT_DOUBLE_EQ(Risk(d, RiskMeasure::kCVaRExact, 0.99), 1.0);
}

TEST(Risk, NonFiniteCostsAreLethal) {
  for (double bad : {kNaN, kInf, -kInf}) {
    for (auto m : {RiskMeasure::kMean, RiskMeasure::kMax, RiskMeasure::kMin, RiskMeasure::kMedian, RiskMeasure::kVaR,
                   RiskMeasure::kCVaR, RiskMeasure::kCVaRExact}) {
      std::vector<double> c = kPi;
      c[4] = bad;
      EXPECT_EQ(Risk(c, m, 0.5), kInf) << RiskMeasureName(m) << " " << bad;
      std::vector<float> f(c.begin(), c.end());
      EXPECT_EQ(EvaluateRisk(std::span<const float>(f), RiskOptions{m, 0.5}), std::numeric_limits<float>::infinity());
      std::vector<double> big(50, 1.0);  // heap path
      big[49] = bad;
      EXPECT_EQ(Risk(big, m, 0.5), kInf);
    }
  }
  EXPECT_EQ(Risk({}, RiskMeasure::kMean), kInf);
  EXPECT_EQ(Risk(kPi, RiskMeasure::kVaR, kNaN), kInf);
  // Too small a scratch: +inf, not an out-of-bounds write.
  std::array<double, 3> scratch{};
  EXPECT_EQ(EvaluateRisk<double>(std::span<const double>(kPi), RiskOptions{RiskMeasure::kVaR, 0.5}, scratch), kInf);
}

TEST(Risk, FloatMatchesDouble) {
  const std::vector<float> f(kPi.begin(), kPi.end());
  for (auto m : {RiskMeasure::kMean, RiskMeasure::kMedian, RiskMeasure::kVaR, RiskMeasure::kCVaR, RiskMeasure::kCVaRExact})
    EXPECT_NEAR(EvaluateRisk(std::span<const float>(f), RiskOptions{m, 0.3}), Risk(kPi, m, 0.3), 1e-5);
}

TEST(Risk, BatchMatchesScalarFloatPerLane) {
  using testing::FloatBatch;
  using testing::kLanes;
  math::Rng rng(7);
  math::UniformDistribution<float> u(0.0f, 10.0f);
  constexpr std::size_t n = 9;
  std::array<std::array<float, n>, kLanes> lanes;
  for (auto& l : lanes)
    for (float& v : l) v = std::round(u(rng) * 2.0f) / 2.0f;  // coarse values: ties within a lane
  lanes[kLanes - 1][3] = std::numeric_limits<float>::quiet_NaN();
  if (kLanes > 2) lanes[1][8] = std::numeric_limits<float>::infinity();
  std::array<FloatBatch, n> costs, scratch;
  for (std::size_t i = 0; i < n; ++i) {
    std::array<float, kLanes> v{};
    for (std::size_t l = 0; l < kLanes; ++l) v[l] = lanes[l][i];
    costs[i] = testing::MakeBatch(v);
  }
  for (auto m : {RiskMeasure::kMean, RiskMeasure::kMax, RiskMeasure::kMin, RiskMeasure::kMedian, RiskMeasure::kVaR,
                 RiskMeasure::kCVaR, RiskMeasure::kCVaRExact}) {
    for (double alpha : {0.0, 0.12, 0.5, 0.75, 0.9, 1.0}) {
      const RiskOptions o{m, alpha};
      const FloatBatch r = EvaluateRisk<FloatBatch>(costs, o, scratch);
      for (std::size_t l = 0; l < kLanes; ++l) {
        const float ref = EvaluateRisk(std::span<const float>(lanes[l]), o);
        EXPECT_FLOAT_EQ(testing::Lane(r, l), ref) << RiskMeasureName(m) << " alpha " << alpha << " lane " << l;
      }
    }
  }
}

TEST(Risk, OptionsValidationAndParsing) {
  std::string error;
  for (double ok : {0.0, 0.5, 1.0}) EXPECT_TRUE((RiskOptions{RiskMeasure::kCVaR, ok}.IsValid(&error))) << ok;
  for (double bad : {-0.1, 1.1, kNaN, kInf, -kInf}) {
    error.clear();
    EXPECT_FALSE((RiskOptions{RiskMeasure::kCVaR, bad}.IsValid(&error))) << bad;
    EXPECT_NE(error.find("alpha"), std::string::npos) << error;
    EXPECT_FALSE((RiskOptions{RiskMeasure::kVaR, bad}.IsValid(nullptr)));
  }
  for (auto m : {RiskMeasure::kMean, RiskMeasure::kMax, RiskMeasure::kMin, RiskMeasure::kMedian, RiskMeasure::kVaR,
                 RiskMeasure::kCVaR, RiskMeasure::kCVaRExact})
    EXPECT_EQ(ParseRiskMeasure(RiskMeasureName(m)), m);
  EXPECT_EQ(ParseRiskMeasure("cvar_exact"), RiskMeasure::kCVaRExact);
  EXPECT_EQ(ParseRiskMeasure("var"), RiskMeasure::kVaR);
  for (const char* bad : {"CVaR", "cvar ", "", "expectation"}) {
    try {
      ParseRiskMeasure(bad);
      ADD_FAILURE() << "expected std::invalid_argument for '" << bad << "'";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("'" + std::string(bad) + "'"), std::string::npos) << e.what();
    }
  }
}

}  // namespace
}  // namespace beliefdrive::belief
