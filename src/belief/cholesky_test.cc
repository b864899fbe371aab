#include "beliefdrive/belief/cholesky.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <gtest/gtest.h>

#include "beliefdrive/math/dual.h"
#include "beliefdrive/math/rng.h"
#include "test_util.h"

namespace beliefdrive::belief {
namespace {

using testing::MaxAbs;
using testing::RandomSpd;
using testing::ToEigen;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

template <class T, std::size_t N>
bool AllZero(const SquareMat<T, N>& m) {
  for (const auto& row : m)
    for (const T& v : row)
      if (v != T(0)) return false;
  return true;
}

TEST(Cholesky, ClosedForm2x2) {
  // [[4, 2], [2, 5]] = L L^T with L = [[2, 0], [1, 2]].
  const SquareMat<double, 2> P = {{{4.0, 2.0}, {2.0, 5.0}}};
  const auto r = Cholesky(P);
  EXPECT_TRUE(r.ok);
  EXPECT_DOUBLE_EQ(r.factor[0][0], 2.0);
  EXPECT_DOUBLE_EQ(r.factor[0][1], 0.0);
  EXPECT_DOUBLE_EQ(r.factor[1][0], 1.0);
  EXPECT_DOUBLE_EQ(r.factor[1][1], 2.0);
  // Order {1, 0}: factor [[5, 2], [2, 4]] = L' L'^T, L' = [[sqrt5, 0], [2/sqrt5, sqrt(4 - 4/5)]];
  // S = Pi^T L' puts row 0 of L' at original index 1.
  const auto s = Cholesky(P, CholeskyOrder<2>{1, 0});
  EXPECT_TRUE(s.ok);
  EXPECT_DOUBLE_EQ(s.factor[1][0], std::sqrt(5.0));
  EXPECT_DOUBLE_EQ(s.factor[1][1], 0.0);
  EXPECT_DOUBLE_EQ(s.factor[0][0], 2.0 / std::sqrt(5.0));
  EXPECT_DOUBLE_EQ(s.factor[0][1], std::sqrt(3.2));
}

TEST(Cholesky, MatchesEigenLltOnRandomSpd) {
  math::Rng rng(42);
  for (int trial = 0; trial < 500; ++trial) {
    const auto P = RandomSpd<4>(rng);
    const auto r = Cholesky(P);
    ASSERT_TRUE(r.ok) << trial;
    const Eigen::Matrix4d ref = Eigen::LLT<Eigen::Matrix4d>(ToEigen(P)).matrixL();
    EXPECT_LE(MaxAbs(ToEigen(r.factor) - ref), 1e-12 * MaxAbs(ref)) << trial;
  }
}

TEST(Cholesky, EveryOrderReproducesPAndMatchesEigenOnPermutedMatrix) {
  math::Rng rng(43);
  CholeskyOrder<4> order = IdentityOrder<4>();
  int orders = 0;
  do {
    ASSERT_TRUE(IsValidOrder(order));
    for (int trial = 0; trial < 20; ++trial) {
      const auto P = RandomSpd<4>(rng);
      const auto r = Cholesky(P, order);
      ASSERT_TRUE(r.ok);
      const Eigen::Matrix4d S = ToEigen(r.factor);
      const Eigen::Matrix4d Pe = ToEigen(P);
      EXPECT_LE(MaxAbs(S * S.transpose() - Pe), 1e-12 * MaxAbs(Pe));
      // Independent: Eigen's LLT of P[order][order]; S[order[a]][c] must equal its L[a][c].
      Eigen::Matrix4d Pp;
      for (int a = 0; a < 4; ++a)
        for (int b = 0; b < 4; ++b) Pp(a, b) = P[order[std::size_t(a)]][order[std::size_t(b)]];
      const Eigen::Matrix4d Lp = Eigen::LLT<Eigen::Matrix4d>(Pp).matrixL();
      for (int a = 0; a < 4; ++a)
        for (int c = 0; c < 4; ++c) EXPECT_NEAR(S(int(order[std::size_t(a)]), c), Lp(a, c), 1e-12 * MaxAbs(Lp));
    }
    ++orders;
  } while (std::next_permutation(order.begin(), order.end()));
  EXPECT_EQ(orders, 24);
}

TEST(Cholesky, PaperOrderIsIdentity) {
  EXPECT_EQ(kPaperCholeskyOrder, IdentityOrder<kBeliefDim>());
  EXPECT_FALSE(IsValidOrder(CholeskyOrder<4>{0, 1, 1, 3}));
  EXPECT_FALSE(IsValidOrder(CholeskyOrder<4>{0, 1, 2, 4}));
  EXPECT_TRUE(IsValidOrder(CholeskyOrder<4>{3, 0, 2, 1}));
}

TEST(Cholesky, NonPositiveDefiniteGivesZeroFactorAndFlag) {
  math::Rng rng(44);
  const auto spd = RandomSpd<4>(rng);
  std::vector<std::pair<const char*, SquareMat<double, 4>>> cases;
  SquareMat<double, 4> m{};
  cases.emplace_back("zero", m);
  m = spd;
  m[2][2] = -1.0;
  cases.emplace_back("negative diagonal", m);
  m = spd;
  m[1][3] = m[3][1] = 10.0;  // |P13| > sqrt(P11 P33): indefinite
  cases.emplace_back("indefinite", m);
  m = spd;
  m[0][0] = kNaN;
  cases.emplace_back("NaN diagonal", m);
  m = spd;
  m[3][2] = m[2][3] = kNaN;
  cases.emplace_back("NaN off-diagonal", m);
  m = spd;
  m[3][3] = kInf;
  cases.emplace_back("Inf diagonal", m);
  m = spd;
  m[1][0] = m[0][1] = kInf;
  cases.emplace_back("Inf off-diagonal", m);
  m = FilledMat<4, 4>(0.0, 1.0);  // rank one: second pivot exactly 0
  cases.emplace_back("singular", m);
  for (const auto& [name, P] : cases) {
    for (const auto& order : {IdentityOrder<4>(), CholeskyOrder<4>{3, 1, 0, 2}}) {
      const auto r = Cholesky(P, order);
      EXPECT_FALSE(r.ok) << name;
      EXPECT_TRUE(AllZero(r.factor)) << name;
    }
  }
  // Indefinite 2x2 with positive diagonal: [[1, 2], [2, 1]] (eigenvalues 3, -1).
  const auto r2 = Cholesky(SquareMat<double, 2>{{{1.0, 2.0}, {2.0, 1.0}}});
  EXPECT_FALSE(r2.ok);
  EXPECT_TRUE(AllZero(r2.factor));
}

TEST(Cholesky, BatchMatchesScalarFloatPerLane) {
  using testing::FloatBatch;
  using testing::kLanes;
  math::Rng rng(45);
  // Two batches so that every kind of input lands in some lane whatever kLanes is.
  for (int batch = 0; batch < 2; ++batch) {
    std::array<SquareMat<float, 4>, kLanes> P;
    for (std::size_t l = 0; l < kLanes; ++l) {
      const auto d = RandomSpd<4>(rng);
      for (std::size_t r = 0; r < 4; ++r)
        for (std::size_t c = 0; c < 4; ++c) P[l][r][c] = static_cast<float>(d[r][c]);
      switch ((l + std::size_t(batch)) % 4) {
        case 1:
          P[l][2][1] = P[l][1][2] = 5.0f;  // indefinite
          break;
        case 3:
          P[l][3][3] = std::numeric_limits<float>::quiet_NaN();
          break;
        default:
          break;  // positive definite
      }
    }
    for (const auto& order : {IdentityOrder<4>(), CholeskyOrder<4>{2, 3, 1, 0}}) {
      SquareMat<FloatBatch, 4> Pb;
      for (std::size_t r = 0; r < 4; ++r)
        for (std::size_t c = 0; c < 4; ++c) {
          std::array<float, kLanes> v{};
          for (std::size_t l = 0; l < kLanes; ++l) v[l] = P[l][r][c];
          Pb[r][c] = testing::MakeBatch(v);
        }
      const auto rb = Cholesky(Pb, order);
      int failed_lanes = 0;
      for (std::size_t l = 0; l < kLanes; ++l) {
        const auto rs = Cholesky(P[l], order);
        EXPECT_EQ(rb.ok.get(l), rs.ok) << "lane " << l;
        failed_lanes += rs.ok ? 0 : 1;
        for (std::size_t r = 0; r < 4; ++r)
          for (std::size_t c = 0; c < 4; ++c) EXPECT_FLOAT_EQ(testing::Lane(rb.factor[r][c], l), rs.factor[r][c]);
      }
      if (kLanes >= 4) {
        EXPECT_GT(failed_lanes, 0);
        EXPECT_LT(failed_lanes, int(kLanes));
      }
    }
  }
}

TEST(Cholesky, DualDerivativeMatchesFiniteDifference) {
  // d S / d P for a symmetric perturbation E (both (1,2) and (2,1) move), seeded through math::Dual.
  using D = math::Dual<double, 1>;
  math::Rng rng(46);
  const auto P = RandomSpd<3>(rng);
  SquareMat<D, 3> Pd;
  for (std::size_t r = 0; r < 3; ++r)
    for (std::size_t c = 0; c < 3; ++c) Pd[r][c] = D(P[r][c]);
  Pd[1][2].d[0] = Pd[2][1].d[0] = 1.0;
  Pd[0][0].d[0] = 0.5;
  const CholeskyOrder<3> order{2, 0, 1};
  const auto rd = Cholesky(Pd, order);
  EXPECT_TRUE(rd.ok);
  const double h = 1e-6;
  auto Pp = P, Pm = P;
  Pp[1][2] += h, Pp[2][1] += h, Pp[0][0] += 0.5 * h;
  Pm[1][2] -= h, Pm[2][1] -= h, Pm[0][0] -= 0.5 * h;
  const auto Sp = Cholesky(Pp, order).factor, Sm = Cholesky(Pm, order).factor;
  for (std::size_t r = 0; r < 3; ++r)
    for (std::size_t c = 0; c < 3; ++c) {
      EXPECT_NEAR(rd.factor[r][c].v, Cholesky(P, order).factor[r][c], 1e-15);
      EXPECT_NEAR(rd.factor[r][c].d[0], (Sp[r][c] - Sm[r][c]) / (2 * h), 1e-7) << r << "," << c;
    }
}

}  // namespace
}  // namespace beliefdrive::belief
