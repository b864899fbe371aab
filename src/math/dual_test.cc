// Dual-number derivatives against closed-form derivatives and central differences.
#include "beliefdrive/math/dual.h"

#include <algorithm>
#include <cmath>
#include <functional>

#include <gtest/gtest.h>

namespace beliefdrive::math {
namespace {

using D = Dual<double, 2>;

// f(x, y) evaluated in duals; its gradient against central differences in double.
template <class F>
void ExpectGradient(F f, double x, double y) {
  const D r = f(D::Seed(x, 0), D::Seed(y, 1));
  const double h = 1e-6;
  const double gx = (f(D(x + h), D(y)).v - f(D(x - h), D(y)).v) / (2 * h);
  const double gy = (f(D(x), D(y + h)).v - f(D(x), D(y - h)).v) / (2 * h);
  EXPECT_NEAR(r.d[0], gx, 1e-7 * (1 + std::abs(gx)));
  EXPECT_NEAR(r.d[1], gy, 1e-7 * (1 + std::abs(gy)));
}

TEST(Dual, ArithmeticAndFunctionsMatchFiniteDifferences) {
  const std::vector<std::function<D(const D&, const D&)>> fs = {
      [](const D& a, const D& b) { return a * b + a / b - b; },
      [](const D& a, const D& b) { return math::sin(a) * math::cos(b) + math::tan(a * 0.3); },
      [](const D& a, const D& b) { return math::tanh(a * b) + math::atan(a - b); },
      [](const D& a, const D& b) { return math::atan2(a, b) + math::sqrt(a * a + b * b); },
      [](const D& a, const D& b) { return math::exp(a * 0.1) * math::log(b * b + 1.0); },
      [](const D& a, const D& b) { return math::signed_square(a - b) + math::sigmoid(a) * 2.0; },
      [](const D& a, const D& b) { return 3.0 - a + 2.0 / b + (a - 1.0) * 4.0; },
  };
  for (const auto& f : fs)
    for (double x : {-1.3, 0.4, 2.1})
      for (double y : {-0.7, 0.9, 1.7}) ExpectGradient(f, x, y);
}

TEST(Dual, SelectMaxMinAbsTakeTheActiveBranch) {
  const D a = D::Seed(2.0, 0), b = D::Seed(-3.0, 1);
  const D mx = math::max(a, b), mn = math::min(a, b);
  EXPECT_EQ(mx.v, 2.0);
  EXPECT_EQ(mx.d[0], 1.0);
  EXPECT_EQ(mx.d[1], 0.0);
  EXPECT_EQ(mn.d[1], 1.0);
  const D ab = math::abs(b);
  EXPECT_EQ(ab.v, 3.0);
  EXPECT_EQ(ab.d[1], -1.0);
  const D s = math::select(math::less(a, b), a * a, b * b * b);
  EXPECT_EQ(s.v, -27.0);
  EXPECT_EQ(s.d[1], 27.0);
  EXPECT_EQ(math::sign(b).d[1], 0.0);
}

TEST(Dual, WorksOverSimdBatches) {
  using B = xsimd::batch<double>;
  using DB = Dual<B, 1>;
  alignas(64) double xs[B::size];
  for (size_t i = 0; i < B::size; ++i) xs[i] = 0.3 * static_cast<double>(i) - 0.5;
  const DB r = math::sin(DB::Seed(B::load_aligned(xs), 0)) * math::tanh(DB::Seed(B::load_aligned(xs), 0));
  for (size_t i = 0; i < B::size; ++i) {
    const double x = xs[i];
    const double expected = std::cos(x) * std::tanh(x) + std::sin(x) * (1 - std::tanh(x) * std::tanh(x));
    EXPECT_NEAR(r.d[0].get(i), expected, 1e-14);
  }
}

// math::sincos: for duals (value and derivative of both through one evaluation of the value) and
// for dual batches (xsimd::sincos underneath), against sin and cos in double and their closed-form
// derivatives cos and -sin, over angles whose range reduction takes different paths (|x| > pi).
TEST(Dual, SincosMatchesSinAndCosAndTheirDerivatives) {
  for (double x : {-7.9, -2.0, -0.3, 0.0, 0.5, 1.6, 3.2, 12.5}) {
    const auto [s, c] = math::sincos(D::Seed(x, 1));
    EXPECT_NEAR(s.v, std::sin(x), 1e-15) << x;
    EXPECT_NEAR(c.v, std::cos(x), 1e-15) << x;
    EXPECT_NEAR(s.d[1], std::cos(x), 1e-15) << x;
    EXPECT_NEAR(c.d[1], -std::sin(x), 1e-15) << x;
    EXPECT_EQ(s.d[0], 0.0);
    EXPECT_EQ(c.d[0], 0.0);
  }
  using B = xsimd::batch<float>;
  using DB = Dual<B, 1>;
  alignas(64) float xs[B::size];
  for (size_t i = 0; i < B::size; ++i) xs[i] = 1.7f * static_cast<float>(i) - 6.1f;
  const auto [s, c] = math::sincos(DB::Seed(B::load_aligned(xs), 0));
  for (size_t i = 0; i < B::size; ++i) {
    const double x = xs[i];
    EXPECT_NEAR(s.v.get(i), std::sin(x), 3e-7) << x;
    EXPECT_NEAR(c.v.get(i), std::cos(x), 3e-7) << x;
    EXPECT_NEAR(s.d[0].get(i), std::cos(x), 3e-7) << x;
    EXPECT_NEAR(c.d[0].get(i), -std::sin(x), 3e-7) << x;
  }
}

// The float batches' tanh (the 7/6 rational through ScalarOps, which the tire and rolling-resistance
// terms and the networks use) against std::tanh in double over [-12, 12]: within 1.3e-6 absolute
// everywhere, exact sign symmetry, within 2e-7 relative below |x| < 4e-4 (no identity branch
// there), and never beyond +-1; also as a dual (value and derivative 1 - tanh^2).
TEST(FloatBatchTanh, MatchesDoubleTanh) {
  using B = xsimd::batch<float>;
  constexpr std::size_t W = B::size;
  double worst = 0.0;
  for (int k = -24000; k < 24000; k += static_cast<int>(W)) {
    alignas(64) float xs[W];
    for (std::size_t i = 0; i < W; ++i) xs[i] = 5e-4f * static_cast<float>(k + static_cast<int>(i)) + 1.3e-5f;
    const B x = B::load_aligned(xs);
    const B t = math::tanh(x), tn = math::tanh(-x);
    for (std::size_t i = 0; i < W; ++i) {
      const double ref = std::tanh(static_cast<double>(xs[i]));
      worst = std::max(worst, std::abs(static_cast<double>(t.get(i)) - ref));
      ASSERT_EQ(tn.get(i), -t.get(i)) << xs[i];
      ASSERT_LE(std::abs(t.get(i)), 1.0f) << xs[i];
      if (std::abs(xs[i]) < 4e-4f) {
        ASSERT_LE(std::abs(static_cast<double>(t.get(i)) - ref), 2e-7 * std::abs(ref)) << xs[i];
      }
    }
  }
  EXPECT_LT(worst, 1.3e-6) << worst;  // 1.18e-6 in a float evaluation of the fit
  alignas(64) float xs[W];
  for (std::size_t i = 0; i < W; ++i) xs[i] = 0.37f * static_cast<float>(i) - 2.9f;
  using DB = Dual<B, 1>;
  const DB r = math::tanh(DB::Seed(B::load_aligned(xs), 0));
  for (std::size_t i = 0; i < W; ++i) {
    const double t = std::tanh(static_cast<double>(xs[i]));
    EXPECT_NEAR(r.v.get(i), t, 1.3e-6);
    EXPECT_NEAR(r.d[0].get(i), 1.0 - t * t, 2.6e-6);  // 2 |tanh| times the value's error
  }
}

}  // namespace
}  // namespace beliefdrive::math
