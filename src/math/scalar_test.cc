// The float-batch transcendentals of math/scalar.h (what the runtime and controller kernels
// evaluate on every lane) against double-precision std:: references: accuracy bounds, the
// large-argument fallback of sincos, and NaN / inf behaviour. The Cody-Waite sincos is what
// math::sin / cos / sincos / tan use on FMA instruction sets; it is tested here through this
// (baseline) build's batch directly, as math::sin is xsimd's on SSE2.
#include "beliefdrive/math/scalar.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <gtest/gtest.h>

namespace beliefdrive::math {
namespace {

using B = xsimd::batch<float>;
constexpr std::size_t W = B::size;

/// f applied to `xs` a register at a time (xs.size() a multiple of W).
template <class F>
std::vector<float> Map(const std::vector<float>& xs, F f) {
  std::vector<float> out(xs.size());
  for (std::size_t i = 0; i < xs.size(); i += W) f(B::load_unaligned(xs.data() + i)).store_unaligned(out.data() + i);
  return out;
}

std::vector<float> Grid(double lo, double hi, std::size_t n) {
  n = n / W * W;
  std::vector<float> xs(n);
  for (std::size_t i = 0; i < n; ++i) xs[i] = static_cast<float>(lo + (hi - lo) * static_cast<double>(i) / static_cast<double>(n - 1));
  return xs;
}

// sin and cos from the one Cody-Waite reduction, over small and large arguments and across every
// quadrant boundary: within 2.5e-7 absolute of the double reference (1-2 ulp of 1); sin^2 + cos^2 = 1
// to float precision; math::sin and math::cos equal math::sincos.
TEST(FloatBatchSinCos, MatchesDoubleOnEveryQuadrantUpToTheFallback) {
  std::vector<float> xs = Grid(-8192.0, 8192.0, 400'000);
  for (int k = -40; k <= 40; ++k)  // around multiples of pi/2, where the quadrant switches
    for (float d : {-1e-3f, -1e-6f, 0.0f, 1e-6f, 1e-3f}) xs.push_back(static_cast<float>(k * M_PI / 2) + d);
  xs.resize(xs.size() / W * W);
  const std::vector<float> s = Map(xs, [](const B& x) { return detail::CodyWaiteSinCos(x).first; });
  const std::vector<float> c = Map(xs, [](const B& x) { return detail::CodyWaiteSinCos(x).second; });
  const std::vector<float> ms = Map(xs, [](const B& x) { return math::sin(x); });
  const std::vector<float> mc = Map(xs, [](const B& x) { return math::cos(x); });
  const std::vector<float> ms2 = Map(xs, [](const B& x) { return math::sincos(x).first; });
  const std::vector<float> mc2 = Map(xs, [](const B& x) { return math::sincos(x).second; });
  double worst = 0.0;
  for (std::size_t i = 0; i < xs.size(); ++i) {
    const double x = xs[i];
    worst = std::max({worst, std::abs(s[i] - std::sin(x)), std::abs(c[i] - std::cos(x))});
    ASSERT_EQ(ms[i], ms2[i]) << x;
    ASSERT_EQ(mc[i], mc2[i]) << x;
    ASSERT_NEAR(static_cast<double>(s[i]) * s[i] + static_cast<double>(c[i]) * c[i], 1.0, 1e-6) << x;
  }
  EXPECT_LT(worst, 2.5e-7) << worst;
}

// Beyond 8192 rad a lane sends the register to xsimd's large-argument reduction: the result is
// xsimd's, and still accurate.
TEST(FloatBatchSinCos, LargeArgumentsTakeXsimdsPath) {
  std::vector<float> xs = Grid(8200.0, 1e6, 4096);
  xs[0] = 0.5f;  // a small lane in the same register as large ones
  const std::vector<float> s = Map(xs, [](const B& x) { return detail::CodyWaiteSinCos(x).first; });
  const std::vector<float> ref = Map(xs, [](const B& x) { return xsimd::sin(x); });
  for (std::size_t i = 0; i < xs.size(); ++i) {
    ASSERT_EQ(s[i], ref[i]) << xs[i];
    ASSERT_NEAR(s[i], std::sin(static_cast<double>(xs[i])), 1e-6) << xs[i];
  }
}

TEST(FloatBatchSinCos, NanAndInfGiveNan) {
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  std::vector<float> xs(W, 0.25f);
  xs[0] = nan;
  xs[1] = inf;
  xs[2] = -inf;
  const std::vector<float> s = Map(xs, [](const B& x) { return detail::CodyWaiteSinCos(x).first; });
  const std::vector<float> c = Map(xs, [](const B& x) { return detail::CodyWaiteSinCos(x).second; });
  for (int i = 0; i < 3; ++i) {
    EXPECT_TRUE(std::isnan(s[i])) << xs[i];
    EXPECT_TRUE(std::isnan(c[i])) << xs[i];
  }
  EXPECT_NEAR(s[3], std::sin(0.25), 1e-7);  // the other lanes are unaffected
}

// tan as sin / cos of the shared reduction (math::tan on FMA instruction sets): relative accuracy
// over the steering angles' range.
TEST(FloatBatchTan, MatchesDoubleTan) {
  const std::vector<float> xs = Grid(-1.4, 1.4, 20'000);
  const std::vector<float> t = Map(xs, [](const B& x) {
    const auto [s, c] = detail::CodyWaiteSinCos(x);
    return s / c;
  });
  for (std::size_t i = 0; i < xs.size(); ++i) {
    const double ref = std::tan(static_cast<double>(xs[i]));
    ASSERT_LE(std::abs(t[i] - ref), 6e-7 * std::abs(ref) + 1e-12) << xs[i];
  }
}

// The float batches' sigmoid (1/2 + tanh(x/2)/2 by the tanh's rational, clamped on both sides;
// the networks' gates and the process noise use it): within 7e-7 absolute of the double logistic
// over [-40, 40], inside [0, 1], and NaN in gives NaN out. tanh propagates NaN too.
TEST(FloatBatchLogistic, MatchesDoubleAndPropagatesNan) {
  const std::vector<float> xs = Grid(-40.0, 40.0, 80'000);
  const std::vector<float> y = Map(xs, [](const B& x) { return detail::RationalLogistic(x); });
  double worst = 0.0;
  for (std::size_t i = 0; i < xs.size(); ++i) {
    const double ref = 1.0 / (1.0 + std::exp(-static_cast<double>(xs[i])));
    worst = std::max(worst, std::abs(y[i] - ref));
    ASSERT_GE(y[i], 0.0f) << xs[i];
    ASSERT_LE(y[i], 1.0f) << xs[i];
  }
  EXPECT_LT(worst, 7e-7) << worst;  // 5.9e-7 in a float evaluation of the fit
  std::vector<float> bad(W, 1.0f);
  bad[0] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_TRUE(std::isnan(Map(bad, [](const B& x) { return detail::RationalLogistic(x); })[0]));
  EXPECT_TRUE(std::isnan(Map(bad, [](const B& x) { return math::tanh(x); })[0]));
  EXPECT_NEAR(Map(bad, [](const B& x) { return detail::RationalLogistic(x); })[1], 1.0 / (1.0 + std::exp(-1.0)), 7e-7);
}

}  // namespace
}  // namespace beliefdrive::math
