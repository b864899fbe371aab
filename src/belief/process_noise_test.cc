#include "beliefdrive/belief/process_noise.h"

#include <cmath>
#include <cstdio>
#include <limits>
#include <stdexcept>
#include <string>

#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"

#include "test_util.h"

namespace beliefdrive::belief {
namespace {

using testing::MaxAbs;
using testing::ToEigen;

double Sigmoid(double x) { return 1.0 / (1.0 + std::exp(-x)); }

// Independent unpacking: walk the packed vector with a running counter over the upper triangle in
// row-major order (does not use PackedIndex).
Eigen::Matrix4d UnpackUpperRowMajor(const Packed<double, 4>& p) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Zero();
  std::size_t k = 0;
  for (int r = 0; r < 4; ++r)
    for (int c = r; c < 4; ++c) m(r, c) = p[k++];
  return m;
}

// kappa(Q') from the paper, computed with Eigen: sigmoid on the diagonal, tanh off it, mirrored.
Eigen::Matrix4d KappaReference(const Packed<double, 4>& p) {
  const Eigen::Matrix4d u = UnpackUpperRowMajor(p);
  Eigen::Matrix4d k;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      const double v = r <= c ? u(r, c) : u(c, r);
      k(r, c) = r == c ? Sigmoid(v) : std::tanh(v);
    }
  return k;
}

// D (L L^T) D with L lower triangular from the same packed values (transposed upper triangle).
Eigen::Matrix4d PsdReference(const Packed<double, 4>& p, const Eigen::Matrix4d& kappa_scale) {
  const Eigen::Matrix4d u = UnpackUpperRowMajor(p);
  Eigen::Matrix4d L = Eigen::Matrix4d::Zero();
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c <= r; ++c) L(r, c) = r == c ? Sigmoid(u(r, r)) : std::tanh(u(c, r));
  const Eigen::Matrix4d D = kappa_scale.diagonal().cwiseAbs().cwiseSqrt().asDiagonal();
  return D * L * L.transpose() * D;
}

template <std::size_t K>
std::array<double, K> RandomArray(math::Rng& rng, double lo, double hi) {
  math::UniformDistribution<double> u(lo, hi);
  std::array<double, K> a;
  for (double& v : a) v = u(rng);
  return a;
}

SquareMat<double, 4> RandomSymmetric(math::Rng& rng, double lo, double hi) {
  auto m = testing::RandomMat<4, 4>(rng, lo, hi);
  for (std::size_t r = 0; r < 4; ++r)
    for (std::size_t c = 0; c < r; ++c) m[r][c] = m[c][r];
  return m;
}

SquareMat<double, 4> Ones() { return FilledMat<4, 4>(0.0, 1.0); }

double MinEigenvalue(const Eigen::Matrix4d& m) {
  return Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d>(m, Eigen::EigenvaluesOnly).eigenvalues().minCoeff();
}

TEST(ProcessNoise, PackedIndexIsRowMajorUpperTriangle) {
  static_assert(kPackedSize<4> == 10);
  static_assert(kPackedSize<1> == 1);
  std::size_t k = 0;
  for (std::size_t r = 0; r < 4; ++r)
    for (std::size_t c = r; c < 4; ++c) EXPECT_EQ(PackedIndex<4>(r, c), k++) << r << "," << c;
  EXPECT_EQ(PackedIndex<4>(0, 3), 3u);
  EXPECT_EQ(PackedIndex<4>(1, 1), 4u);
  EXPECT_EQ(PackedIndex<4>(2, 3), 8u);
  EXPECT_EQ(PackedIndex<4>(3, 3), 9u);
}

TEST(ProcessNoise, KappaPaperKnownValues) {
  // Q' = 0 everywhere: diagonal sigmoid(0) = 0.5, off-diagonal tanh(0) = 0; with a scale of 3 on (0,0).
  Packed<double, 4> z{};
  auto scale = Ones();
  scale[0][0] = 3.0;
  const auto K = KappaPaper(z, scale);
  EXPECT_DOUBLE_EQ(K[0][0], 1.5);
  EXPECT_DOUBLE_EQ(K[1][1], 0.5);
  EXPECT_DOUBLE_EQ(K[0][1], 0.0);
  // Entry (1, 3) is packed at index 6; tanh(atanh(0.5)) = 0.5, times kappa_scale[1][3] = 2.
  Packed<double, 4> p{};
  p[6] = std::atanh(0.5);
  scale[1][3] = scale[3][1] = 2.0;
  const auto K2 = KappaPaper(p, scale);
  EXPECT_NEAR(K2[1][3], 1.0, 1e-15);
  EXPECT_NEAR(K2[3][1], 1.0, 1e-15);
  EXPECT_DOUBLE_EQ(K2[0][3], 0.0);
}

TEST(ProcessNoise, PaperFormMatchesEigen) {
  math::Rng rng(2024);
  for (int trial = 0; trial < 200; ++trial) {
    const auto G = testing::RandomMat<4, 3>(rng, -2.0, 2.0);
    const auto q = RandomArray<3>(rng, -4.0, 4.0);
    const auto noise_scale = RandomArray<3>(rng, 0.0, 2.0);
    const auto qp = RandomArray<10>(rng, -3.0, 3.0);
    const auto kappa_scale = RandomSymmetric(rng, 0.0, 2.0);

    Eigen::Vector3d w;
    for (int m = 0; m < 3; ++m) w(m) = Sigmoid(q[std::size_t(m)]) * noise_scale[std::size_t(m)];
    const Eigen::Matrix4d structured = ToEigen(G) * w.asDiagonal() * ToEigen(G).transpose();
    const Eigen::Matrix4d unstructured = KappaReference(qp).cwiseProduct(ToEigen(kappa_scale));

    ProcessNoiseOptions both;
    const Eigen::Matrix4d got = ToEigen(StructuredProcessNoise(G, q, noise_scale, qp, kappa_scale, both));
    EXPECT_LE(MaxAbs(got - (structured + unstructured)), 1e-13) << trial;

    ProcessNoiseOptions q_only;
    q_only.use_unstructured = false;
    EXPECT_LE(MaxAbs(ToEigen(StructuredProcessNoise(G, q, noise_scale, qp, kappa_scale, q_only)) - structured),
              1e-13);

    ProcessNoiseOptions qprime_only;
    qprime_only.use_structured = false;
    EXPECT_LE(
        MaxAbs(ToEigen(StructuredProcessNoise(G, q, noise_scale, qp, kappa_scale, qprime_only)) - unstructured),
        1e-13);
  }
}

TEST(ProcessNoise, NoStructuredInputs) {
  // M = 0: only the kappa term, whatever the flags say about the structured one.
  math::Rng rng(5);
  const auto qp = RandomArray<10>(rng, -3.0, 3.0);
  const auto kappa_scale = RandomSymmetric(rng, 0.1, 1.0);
  const Mat<double, 4, 0> G{};
  const Vec<double, 0> q{}, s{};
  const auto Q = StructuredProcessNoise(G, q, s, qp, kappa_scale, ProcessNoiseOptions{});
  EXPECT_LE(MaxAbs(ToEigen(Q) - KappaReference(qp).cwiseProduct(ToEigen(kappa_scale))), 1e-14);
}

TEST(ProcessNoise, PsdFormMatchesEigen) {
  math::Rng rng(77);
  for (int trial = 0; trial < 200; ++trial) {
    const auto qp = RandomArray<10>(rng, -3.0, 3.0);
    const auto kappa_scale = RandomSymmetric(rng, -2.0, 2.0);  // negative diagonals exercise |.|
    const Eigen::Matrix4d ref = PsdReference(qp, ToEigen(kappa_scale));
    EXPECT_LE(MaxAbs(ToEigen(KappaPsd(qp, kappa_scale)) - ref), 1e-14) << trial;

    ProcessNoiseOptions psd_only;
    psd_only.form = NoiseForm::kPsd;
    psd_only.use_structured = false;
    const Mat<double, 4, 1> G = {{{1.0}, {2.0}, {3.0}, {4.0}}};
    const auto Q = StructuredProcessNoise(G, Vec<double, 1>{0.0}, Vec<double, 1>{1.0}, qp, kappa_scale, psd_only);
    EXPECT_LE(MaxAbs(ToEigen(Q) - ref), 1e-14);
  }
}

TEST(ProcessNoise, PsdFactorLayout) {
  Packed<double, 4> p{};
  p[PackedIndex<4>(0, 2)] = std::atanh(0.25);  // -> L[2][0]
  p[PackedIndex<4>(3, 3)] = 100.0;             // sigmoid -> 1
  const auto L = PsdNoiseFactor<4>(p);
  EXPECT_NEAR(L[2][0], 0.25, 1e-15);
  EXPECT_DOUBLE_EQ(L[0][2], 0.0);
  EXPECT_DOUBLE_EQ(L[0][0], 0.5);
  EXPECT_DOUBLE_EQ(L[3][3], 1.0);
  for (std::size_t r = 0; r < 4; ++r)
    for (std::size_t c = r + 1; c < 4; ++c) EXPECT_EQ(L[r][c], 0.0);
}

// 10,000 random inputs per pre-activation spread: the kPsd form is PSD every time; the paper form is
// measured (and asserted to be non-PSD sometimes, with unit kappa_scale).
TEST(ProcessNoise, PsdFormIsPsdAndPaperFormIsMeasured) {
  constexpr int kTrials = 10000;
  math::Rng rng(31337);
  for (double spread : {0.5, 1.0, 2.0}) {
    math::NormalDistribution<double> normal(0.0, spread);
    int paper_not_psd_unit = 0, paper_not_psd_scaled = 0, full_not_psd = 0, psd_violations = 0;
    double worst_psd_relative = std::numeric_limits<double>::infinity();
    for (int t = 0; t < kTrials; ++t) {
      Packed<double, 4> qp;
      for (double& v : qp) v = normal(rng);
      const auto kappa_scale = RandomSymmetric(rng, 0.0, 2.0);

      const Eigen::Matrix4d psd = ToEigen(KappaPsd(qp, kappa_scale));
      const Eigen::Matrix4d psd_unit = ToEigen(KappaPsd(qp, Ones()));
      for (const Eigen::Matrix4d* m : {&psd, &psd_unit}) {
        const double rel = MinEigenvalue(*m) / std::max(MaxAbs(*m), 1e-300);
        worst_psd_relative = std::min(worst_psd_relative, rel);
        if (rel < -1e-12) ++psd_violations;
      }

      const Eigen::Matrix4d paper_unit = ToEigen(KappaPaper(qp, Ones()));
      if (MinEigenvalue(paper_unit) < -1e-12 * MaxAbs(paper_unit)) ++paper_not_psd_unit;
      const Eigen::Matrix4d paper_scaled = ToEigen(KappaPaper(qp, kappa_scale));
      if (MinEigenvalue(paper_scaled) < -1e-12 * MaxAbs(paper_scaled)) ++paper_not_psd_scaled;
      // The full paper Q with a structured term: G (4 x 3) uniform in [-1, 1], q ~ N(0, spread^2), c_sigma = 1.
      const auto G = testing::RandomMat<4, 3>(rng);
      Vec<double, 3> q;
      for (double& v : q) v = normal(rng);
      const Eigen::Matrix4d full = ToEigen(StructuredProcessNoise(G, q, Vec<double, 3>{1.0, 1.0, 1.0}, qp, Ones(),
                                                                  ProcessNoiseOptions{}));
      if (MinEigenvalue(full) < -1e-12 * MaxAbs(full)) ++full_not_psd;
    }
    EXPECT_EQ(psd_violations, 0) << "spread " << spread << ": worst relative min eigenvalue " << worst_psd_relative;
    EXPECT_GT(paper_not_psd_unit, 0) << "spread " << spread;
    std::printf("[ measured ] Q' ~ N(0, %.1f^2), %d inputs, N = 4: paper kappa(Q') not PSD in %.2f%% (unit "
                "kappa_scale), %.2f%% (symmetric kappa_scale U[0, 2]), full paper Q with G term %.2f%%; psd form "
                "min eigenvalue / max |entry| >= %.3g\n",
                spread, kTrials, 100.0 * paper_not_psd_unit / kTrials, 100.0 * paper_not_psd_scaled / kTrials,
                100.0 * full_not_psd / kTrials, worst_psd_relative);
  }
}

TEST(ProcessNoise, KnownIndefinitePaperExample) {
  // N = 2, Q'_00 = Q'_11 = sigmoid^-1(0.1), Q'_01 = atanh(0.9): kappa = [[0.1, 0.9], [0.9, 0.1]],
  // eigenvalues 1.0 and -0.8. The psd form of the same values is PSD.
  const double d = std::log(0.1 / 0.9);
  const Packed<double, 2> qp = {d, std::atanh(0.9), d};
  const SquareMat<double, 2> ones = {{{1.0, 1.0}, {1.0, 1.0}}};
  const auto K = KappaPaper(qp, ones);
  const double det = K[0][0] * K[1][1] - K[0][1] * K[1][0];
  EXPECT_NEAR(det, 0.01 - 0.81, 1e-12);
  const auto P = KappaPsd(qp, ones);
  EXPECT_GE(P[0][0] * P[1][1] - P[0][1] * P[1][0], 0.0);
  EXPECT_GT(P[0][0], 0.0);
}

TEST(ProcessNoise, BatchMatchesScalarPerLane) {
  using testing::FloatBatch;
  using testing::kLanes;
  math::Rng rng(8);
  math::UniformDistribution<float> u(-3.0f, 3.0f);
  std::array<Packed<float, 4>, kLanes> qp;
  Packed<FloatBatch, 4> qpb;
  for (std::size_t i = 0; i < 10; ++i) {
    std::array<float, kLanes> v{};
    for (std::size_t l = 0; l < kLanes; ++l) v[l] = qp[l][i] = u(rng);
    qpb[i] = testing::MakeBatch(v);
  }
  const SquareMat<float, 4> scale = FilledMat<4, 4>(0.0f, 0.5f);
  const SquareMat<FloatBatch, 4> scaleb = FilledMat<4, 4>(FloatBatch(0.0f), 0.5);
  for (NoiseForm form : {NoiseForm::kPaper, NoiseForm::kPsd}) {
    ProcessNoiseOptions o;
    o.form = form;
    const Mat<FloatBatch, 4, 0> Gb{};
    const auto Qb = StructuredProcessNoise(Gb, Vec<FloatBatch, 0>{}, Vec<FloatBatch, 0>{}, qpb, scaleb, o);
    for (std::size_t l = 0; l < kLanes; ++l) {
      const auto Q = StructuredProcessNoise(Mat<float, 4, 0>{}, Vec<float, 0>{}, Vec<float, 0>{}, qp[l], scale, o);
      for (std::size_t r = 0; r < 4; ++r)
        for (std::size_t c = 0; c < 4; ++c)
          // The batch's tanh and logistic are rationals within 1.2e-6 and 6e-7 (math/scalar.h);
          // Q sums products of up to four of them, scaled by 0.5.
          EXPECT_NEAR(testing::Lane(Qb[r][c], l), Q[r][c], 4e-6f) << NoiseFormName(form) << " lane " << l;
    }
  }
}

TEST(ProcessNoise, OptionsAndNames) {
  std::string error;
  EXPECT_TRUE(ProcessNoiseOptions{}.IsValid(&error));
  ProcessNoiseOptions none;
  none.use_structured = false;
  none.use_unstructured = false;
  EXPECT_FALSE(none.IsValid(&error));
  EXPECT_NE(error.find("at least one term"), std::string::npos) << error;
  EXPECT_FALSE(none.IsValid(nullptr));
  EXPECT_EQ(ParseNoiseForm("paper"), NoiseForm::kPaper);
  EXPECT_EQ(ParseNoiseForm(NoiseFormName(NoiseForm::kPsd)), NoiseForm::kPsd);
  try {
    ParseNoiseForm("Psd ");
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'Psd '"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace beliefdrive::belief
