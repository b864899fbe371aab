#include "beliefdrive/belief/propagate.h"

#include <cmath>

#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"

#include "test_util.h"

namespace beliefdrive::belief {
namespace {

using testing::FromEigen;
using testing::RandomMat;
using testing::RandomSpd;
using testing::ToEigen;

TEST(Propagate, RotationClosedForm) {
  // A = R(theta), P = diag(a, b), Q = diag(q0, q1):
  //   P+ = [[a c^2 + b s^2, (a - b) c s], [(a - b) c s, a s^2 + b c^2]] + Q dt.
  const double theta = 0.7, a = 2.0, b = 0.5, q0 = 0.3, q1 = 0.1, dt = 0.02;
  const double c = std::cos(theta), s = std::sin(theta);
  const SquareMat<double, 2> A = {{{c, -s}, {s, c}}};
  const SquareMat<double, 2> P = {{{a, 0.0}, {0.0, b}}};
  const SquareMat<double, 2> Q = {{{q0, 0.0}, {0.0, q1}}};
  const auto Pn = Propagate(P, A, Q, dt);
  EXPECT_NEAR(Pn[0][0], a * c * c + b * s * s + q0 * dt, 1e-15);
  EXPECT_NEAR(Pn[0][1], (a - b) * c * s, 1e-15);
  EXPECT_NEAR(Pn[1][0], (a - b) * c * s, 1e-15);
  EXPECT_NEAR(Pn[1][1], a * s * s + b * c * c + q1 * dt, 1e-15);
  // A rotation preserves the trace and determinant of P (Q = 0).
  const auto Pr = Propagate(P, A, SquareMat<double, 2>{}, dt);
  EXPECT_NEAR(Pr[0][0] + Pr[1][1], a + b, 1e-14);
  EXPECT_NEAR(Pr[0][0] * Pr[1][1] - Pr[0][1] * Pr[1][0], a * b, 1e-14);
}

TEST(Propagate, DiagonalClosedForm) {
  // Diagonal A, P, Q: P+_ii = a_i^2 p_i + q_i dt, off-diagonal zero.
  const std::array<double, 4> av = {1.0, -0.5, 2.0, 0.9}, pv = {0.1, 0.2, 0.3, 0.4}, qv = {1.0, 2.0, 3.0, 4.0};
  SquareMat<double, 4> A{}, P{}, Q{};
  for (std::size_t i = 0; i < 4; ++i) {
    A[i][i] = av[i];
    P[i][i] = pv[i];
    Q[i][i] = qv[i];
  }
  const double dt = 0.05;
  const auto Pn = Propagate(P, A, Q, dt);
  for (std::size_t r = 0; r < 4; ++r)
    for (std::size_t c = 0; c < 4; ++c)
      EXPECT_DOUBLE_EQ(Pn[r][c], r == c ? av[r] * av[r] * pv[r] + qv[r] * dt : 0.0) << r << "," << c;
}

TEST(Propagate, MatchesEigenOnRandomInputs) {
  math::Rng rng(12345);
  for (int trial = 0; trial < 200; ++trial) {
    const auto P = RandomSpd<4>(rng);
    const auto A = RandomMat<4, 4>(rng, -2.0, 2.0);
    const auto Q = RandomSpd<4>(rng);
    const double dt = 0.02;
    const Eigen::Matrix4d ref = ToEigen(A) * ToEigen(P) * ToEigen(A).transpose() + ToEigen(Q) * dt;
    const Eigen::Matrix4d got = ToEigen(Propagate(P, A, Q, dt));
    EXPECT_LE(testing::MaxAbs(got - ref), 1e-12 * testing::MaxAbs(ref)) << "trial " << trial;
  }
}

TEST(WeightedGram, MatchesEigenOverTheUsedColumnsAndIsExactlySymmetric) {
  math::Rng rng(2024);
  for (int used : {1, 3, 6}) {
    const auto G = RandomMat<4, 6>(rng, -2.0, 2.0);
    const auto wm = RandomMat<1, 6>(rng, 0.1, 3.0);
    Vec<double, 6> w = wm[0];
    Eigen::MatrixXd g(4, used);
    Eigen::VectorXd wv(used);
    for (int r = 0; r < 4; ++r)
      for (int m = 0; m < used; ++m) g(r, m) = G[static_cast<std::size_t>(r)][static_cast<std::size_t>(m)];
    for (int m = 0; m < used; ++m) wv(m) = w[static_cast<std::size_t>(m)];
    const Eigen::Matrix4d ref = g * wv.asDiagonal() * g.transpose();
    for (std::size_t m = static_cast<std::size_t>(used); m < 6; ++m) w[m] = std::nan("");  // never read
    const auto S = WeightedGram(G, w, used);
    EXPECT_LE(testing::MaxAbs(ToEigen(S) - ref), 1e-12 * testing::MaxAbs(ref)) << "used " << used;
    for (std::size_t r = 0; r < 4; ++r)
      for (std::size_t c = 0; c < 4; ++c) ASSERT_EQ(S[r][c], S[c][r]);
  }
}

TEST(Propagate, FloatResultIsExactlySymmetric) {
  math::Rng rng(7);
  for (int trial = 0; trial < 100; ++trial) {
    const auto Pd = RandomSpd<4>(rng);
    const auto Ad = RandomMat<4, 4>(rng, -3.0, 3.0);
    SquareMat<float, 4> P, A, Q;
    for (std::size_t r = 0; r < 4; ++r)
      for (std::size_t c = 0; c < 4; ++c) {
        P[r][c] = static_cast<float>(Pd[r][c]);
        A[r][c] = static_cast<float>(Ad[r][c]);
        Q[r][c] = static_cast<float>(Pd[r][c]);
      }
    const auto Pn = Propagate(P, A, Q, 0.02);
    for (std::size_t r = 0; r < 4; ++r)
      for (std::size_t c = 0; c < 4; ++c) ASSERT_EQ(Pn[r][c], Pn[c][r]);
  }
}

TEST(Propagate, BatchMatchesScalarPerLane) {
  using testing::FloatBatch;
  using testing::kLanes;
  math::Rng rng(99);
  std::array<SquareMat<float, 4>, kLanes> P, A, Q;
  SquareMat<FloatBatch, 4> Pb, Ab, Qb;
  for (std::size_t r = 0; r < 4; ++r)
    for (std::size_t c = 0; c < 4; ++c) {
      std::array<float, kLanes> p{}, a{}, q{};
      for (std::size_t l = 0; l < kLanes; ++l) {
        math::UniformDistribution<float> u(-1.0f, 1.0f);
        p[l] = P[l][r][c] = u(rng);
        a[l] = A[l][r][c] = u(rng);
        q[l] = Q[l][r][c] = u(rng);
      }
      Pb[r][c] = testing::MakeBatch(p);
      Ab[r][c] = testing::MakeBatch(a);
      Qb[r][c] = testing::MakeBatch(q);
    }
  const auto out = Propagate(Pb, Ab, Qb, 0.02);
  for (std::size_t l = 0; l < kLanes; ++l) {
    const auto ref = Propagate(P[l], A[l], Q[l], 0.02);
    for (std::size_t r = 0; r < 4; ++r)
      for (std::size_t c = 0; c < 4; ++c) EXPECT_FLOAT_EQ(testing::Lane(out[r][c], l), ref[r][c]);
  }
}

}  // namespace
}  // namespace beliefdrive::belief
