#include "beliefdrive/belief/sigma_points.h"

#include <cmath>
#include <limits>
#include <string>

#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"

#include "test_util.h"

namespace beliefdrive::belief {
namespace {

using testing::MaxAbs;
using testing::RandomSpd;
using testing::ToEigen;

Eigen::Vector4d ToEigenVec(const Vec<double, 4>& v) { return Eigen::Vector4d(v[0], v[1], v[2], v[3]); }

TEST(SigmaPoints, WeightsFormula) {
  const auto w = MakeUnscentedWeights(4, 2.0);
  EXPECT_DOUBLE_EQ(w.mean, 0.0);  // 1 - 4 / 4: the paper's nominal case
  EXPECT_DOUBLE_EQ(w.other, 0.125);
  const auto w1 = MakeUnscentedWeights(4, 1.0);
  EXPECT_DOUBLE_EQ(w1.mean, -3.0);
  EXPECT_DOUBLE_EQ(w1.other, 0.5);
  EXPECT_DOUBLE_EQ(w1.mean + 8 * w1.other, 1.0);
  static_assert(kNumSigmaPoints<4> == 9);
}

TEST(SigmaPoints, LayoutIsMeanPlusMinusColumns) {
  math::Rng rng(1);
  const auto P = RandomSpd<4>(rng);
  const Vec<double, 4> mean = {1.0, -2.0, 0.3, 5.0};
  const double c = 2.0;
  const auto res = ComputeSigmaPoints(mean, P);  // default options: c = 2, identity order
  ASSERT_TRUE(res.ok);
  const Eigen::Matrix4d L = Eigen::LLT<Eigen::Matrix4d>(ToEigen(P)).matrixL();
  EXPECT_EQ(res.points[kSigmaMeanIndex], mean);
  for (int j = 0; j < 4; ++j) {
    const Eigen::Vector4d plus = ToEigenVec(res.points[SigmaPlusIndex<4>(std::size_t(j))]);
    const Eigen::Vector4d minus = ToEigenVec(res.points[SigmaMinusIndex<4>(std::size_t(j))]);
    EXPECT_LE(MaxAbs(plus - (ToEigenVec(mean) + c * L.col(j))), 1e-12) << j;
    EXPECT_LE(MaxAbs(minus - (ToEigenVec(mean) - c * L.col(j))), 1e-12) << j;
  }
}

TEST(SigmaPoints, ReproduceMeanAndCovarianceForSeveralScalesAndOrders) {
  math::Rng rng(2);
  math::UniformDistribution<double> u(-10.0, 10.0);
  for (double c : {0.5, 1.0, std::sqrt(3.0), 2.0, 3.7}) {
    for (const auto& order : {IdentityOrder<4>(), CholeskyOrder<4>{3, 2, 1, 0}, CholeskyOrder<4>{1, 3, 0, 2}}) {
      for (int trial = 0; trial < 50; ++trial) {
        const auto P = RandomSpd<4>(rng);
        const Vec<double, 4> mean = {u(rng), u(rng), u(rng), u(rng)};
        SigmaPointOptions options;
        options.sigma_point_scale = c;
        const auto res = ComputeSigmaPoints(mean, P, options, order);
        ASSERT_TRUE(res.ok);
        const auto w = MakeUnscentedWeights(4, c);
        Eigen::Vector4d m = Eigen::Vector4d::Zero();
        for (std::size_t i = 0; i < res.points.size(); ++i)
          m += (i == kSigmaMeanIndex ? w.mean : w.other) * ToEigenVec(res.points[i]);
        Eigen::Matrix4d cov = Eigen::Matrix4d::Zero();
        for (std::size_t i = 0; i < res.points.size(); ++i) {
          const Eigen::Vector4d d = ToEigenVec(res.points[i]) - m;
          cov += (i == kSigmaMeanIndex ? w.mean : w.other) * d * d.transpose();
        }
        EXPECT_LE(MaxAbs(m - ToEigenVec(mean)), 1e-12 * MaxAbs(ToEigenVec(mean))) << c;
        EXPECT_LE(MaxAbs(cov - ToEigen(P)), 1e-12 * MaxAbs(ToEigen(P))) << c;
      }
    }
  }
}

TEST(SigmaPoints, RowsOfLWouldNotReproduceTheCovariance) {
  // Why columns: sum_j row_j^T row_j = L^T L, which differs from P = L L^T for a non-diagonal P.
  const SquareMat<double, 2> P = {{{4.0, 2.0}, {2.0, 5.0}}};
  const auto L = ToEigen(Cholesky(P).factor);
  const Eigen::Matrix2d rows = L.transpose() * L;  // [[5, 2], [2, 4]]
  EXPECT_GT(MaxAbs(rows - ToEigen(P)), 0.5);
  EXPECT_LE(MaxAbs(L * L.transpose() - ToEigen(P)), 1e-14);
}

TEST(SigmaPoints, NonPositiveDefiniteCollapsesToTheMean) {
  const Vec<double, 2> mean = {3.0, 4.0};
  for (const auto& P : {SquareMat<double, 2>{{{1.0, 2.0}, {2.0, 1.0}}},
                        SquareMat<double, 2>{{{std::numeric_limits<double>::quiet_NaN(), 0.0}, {0.0, 1.0}}}}) {
    const auto res = ComputeSigmaPoints(mean, P);
    EXPECT_FALSE(res.ok);
    for (const auto& p : res.points) EXPECT_EQ(p, mean);
  }
}

TEST(SigmaPoints, OptionsValidation) {
  std::string error;
  EXPECT_TRUE(SigmaPointOptions{}.IsValid(&error));
  EXPECT_DOUBLE_EQ(SigmaPointOptions{}.sigma_point_scale, 2.0);
  for (double bad : {0.0, -1.0, std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity()}) {
    SigmaPointOptions o;
    o.sigma_point_scale = bad;
    error.clear();
    EXPECT_FALSE(o.IsValid(&error)) << bad;
    EXPECT_NE(error.find("sigma_point_scale"), std::string::npos);
    EXPECT_FALSE(o.IsValid(nullptr));
  }
}

}  // namespace
}  // namespace beliefdrive::belief
