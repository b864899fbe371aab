// The batched reverse-mode tape against forward-mode duals (an independent derivative), row by
// row, and torch's gradient conventions at the kinks (ties of max/min, abs and sign at 0, select).
#include "beliefdrive/math/tape.h"

#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "beliefdrive/math/dual.h"

namespace beliefdrive::math {
namespace {

using D = Dual<double, 2>;

// f on the tape for rows (x[r], y[r]) and in duals per row: values and both partials agree.
template <class F>
void ExpectTapeMatchesDuals(F f, const std::vector<double>& x, const std::vector<double>& y) {
  Tape<double> tape;
  tape.Reset(static_cast<int>(x.size()));
  const TapeVar<double> a = tape.Leaf(x.data(), 1), b = tape.Leaf(y.data(), 1);
  const TapeVar<double> out = f(a, b);
  std::vector<double> adjoint(static_cast<std::size_t>(tape.size()) * x.size(), 0.0);
  for (std::size_t r = 0; r < x.size(); ++r) adjoint[static_cast<std::size_t>(out.id) * x.size() + r] = 1.0;
  tape.Backward(&adjoint);
  for (std::size_t r = 0; r < x.size(); ++r) {
    const D ref = f(D::Seed(x[r], 0), D::Seed(y[r], 1));
    EXPECT_NEAR(tape.values(out.id)[r], ref.v, 1e-12 * (1 + std::abs(ref.v))) << "row " << r;
    EXPECT_NEAR(adjoint[static_cast<std::size_t>(a.id) * x.size() + r], ref.d[0], 1e-12 * (1 + std::abs(ref.d[0]))) << "row " << r;
    EXPECT_NEAR(adjoint[static_cast<std::size_t>(b.id) * x.size() + r], ref.d[1], 1e-12 * (1 + std::abs(ref.d[1]))) << "row " << r;
  }
}

TEST(Tape, EveryOperationMatchesDualNumbers) {
  const std::vector<double> x = {-1.3, 0.4, 2.1, 0.9, -0.2};
  const std::vector<double> y = {-0.7, 0.9, 1.7, 0.3, 1.1};
  auto c = [](const auto& like, double v) { return math::constant(like, v); };
  ExpectTapeMatchesDuals([](auto a, auto b) { return a * b + a / b - b; }, x, y);
  ExpectTapeMatchesDuals([&](auto a, auto b) { return math::sin(a) * math::cos(b) + math::tan(a * c(a, 0.3)); }, x, y);
  ExpectTapeMatchesDuals([](auto a, auto b) { return math::tanh(a * b) + math::atan(a - b); }, x, y);
  ExpectTapeMatchesDuals([](auto a, auto b) { return math::atan2(a, b) + math::sqrt(a * a + b * b); }, x, y);
  ExpectTapeMatchesDuals([&](auto a, auto b) { return math::exp(a * c(a, 0.1)) * math::log(b * b + c(b, 1.0)); }, x, y);
  ExpectTapeMatchesDuals([](auto a, auto b) { return math::signed_square(a - b) + math::sigmoid(a) * -b; }, x, y);
  ExpectTapeMatchesDuals([](auto a, auto b) { return math::max(a, b) * math::min(a * b, b) + math::abs(a) * b; }, x, y);
  // select between two differentiable branches by a mask of both inputs
  ExpectTapeMatchesDuals(
      [](auto a, auto b) {
        using T = decltype(a);
        const auto m = math::logical_and<T>(math::less(a, b), math::less_equal(math::constant(a, 0.0), b));
        return math::select(m, a * b, a - b);
      },
      x, y);
}

TEST(Tape, KinksFollowTorchsConventions) {
  const std::vector<double> x = {1.0, 0.0, 2.0}, y = {1.0, 0.0, 3.0};
  Tape<double> tape;
  tape.Reset(3);
  const TapeVar<double> a = tape.Leaf(x.data(), 1), b = tape.Leaf(y.data(), 1);
  // max and min split the gradient between equal arguments; abs and sign pass none at 0
  const TapeVar<double> out = math::max(a, b) + math::min(a, b) * math::constant(a, 3.0) + math::abs(a) + math::sign(b);
  std::vector<double> adjoint(static_cast<std::size_t>(tape.size()) * 3, 0.0);
  for (int r = 0; r < 3; ++r) adjoint[static_cast<std::size_t>(out.id) * 3 + r] = 1.0;
  tape.Backward(&adjoint);
  auto grad = [&](const TapeVar<double>& v, int r) { return adjoint[static_cast<std::size_t>(v.id) * 3 + r]; };
  EXPECT_DOUBLE_EQ(grad(a, 0), 0.5 + 1.5 + 1.0);  // tie; abs' = sign(1)
  EXPECT_DOUBLE_EQ(grad(b, 0), 0.5 + 1.5);
  EXPECT_DOUBLE_EQ(grad(a, 1), 0.5 + 1.5 + 0.0);  // tie at 0: abs' = 0
  EXPECT_DOUBLE_EQ(grad(b, 1), 0.5 + 1.5);
  EXPECT_DOUBLE_EQ(grad(a, 2), 3.0 + 1.0);        // a < b: min's gradient to a, max's to b
  EXPECT_DOUBLE_EQ(grad(b, 2), 1.0);
}

TEST(Tape, BroadcastLeavesAndFloat) {
  // A stride-0 leaf is one value for every row; in float the values round like float arithmetic.
  Tape<float> tape;
  tape.Reset(4);
  const double k = 0.25;
  const float v[4] = {1.f, 2.f, 3.f, 4.f};
  const TapeVar<float> a = tape.Leaf(&k, 0), b = tape.Leaf(v, 1);
  const TapeVar<float> out = a * b * b;
  std::vector<float> adjoint(static_cast<std::size_t>(tape.size()) * 4, 0.f);
  for (int r = 0; r < 4; ++r) adjoint[static_cast<std::size_t>(out.id) * 4 + r] = 1.f;
  tape.Backward(&adjoint);
  for (int r = 0; r < 4; ++r) {
    EXPECT_FLOAT_EQ(tape.values(out.id)[r], 0.25f * v[r] * v[r]);
    EXPECT_FLOAT_EQ(adjoint[static_cast<std::size_t>(a.id) * 4 + r], v[r] * v[r]);  // per row; the caller sums
    EXPECT_FLOAT_EQ(adjoint[static_cast<std::size_t>(b.id) * 4 + r], 2.f * 0.25f * v[r]);
  }
}

}  // namespace
}  // namespace beliefdrive::math
