#include "beliefdrive/terrain/normals.h"

#include <cmath>
#include <stdexcept>

#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"

namespace beliefdrive::terrain {
namespace {

// 40 x 30 cells at 0.1 m, centre (3, -2).
GridMap Plane(double a, double b, double z0) {
  GridMap m("odom", {3.0, -2.0}, {4.0, 3.0}, 0.1);
  m.Add("elevation");
  for (int i = 0; i < m.size().x(); ++i)
    for (int j = 0; j < m.size().y(); ++j) {
      const Eigen::Vector2d p = m.PositionOf(Index(i, j));
      m.At("elevation", Index(i, j)) = static_cast<float>(z0 + a * (p.x() - 3.0) + b * (p.y() + 2.0));
    }
  return m;
}

class TiltedPlane : public ::testing::TestWithParam<double> {};

TEST_P(TiltedPlane, NormalsSlopeAndRoughnessAreAnalytic) {
  const double a = 0.3, b = -0.2;  // dz/dx, dz/dy
  GridMap m = Plane(a, b, 100.0);
  NormalOptions options;
  options.smoothing_radius_m = GetParam();
  const NormalSummary summary = ComputeNormals(m, options);
  EXPECT_EQ(summary.window_half_width_cells, static_cast<int>(std::round(GetParam() / 0.1)));
  EXPECT_EQ(summary.cells, 1200);
  EXPECT_EQ(summary.known_normals, 1200);
  const Eigen::Vector3d n = Eigen::Vector3d(-a, -b, 1.0).normalized();
  const double slope = std::atan(std::hypot(a, b));
  const double tol = 2e-4;  // float elevations ~100 m: ~1e-5 m rounding over 0.2 m differences
  for (int i = 0; i < m.size().x(); ++i)
    for (int j = 0; j < m.size().y(); ++j) {  // every cell, borders included
      const Index c(i, j);
      ASSERT_NEAR(m.At("normal_vectors_x", c), n.x(), tol) << i << "," << j;
      ASSERT_NEAR(m.At("normal_vectors_y", c), n.y(), tol) << i << "," << j;
      ASSERT_NEAR(m.At("normal_vectors_z", c), n.z(), tol) << i << "," << j;
      ASSERT_NEAR(m.At("slope", c), slope, tol) << i << "," << j;
      ASSERT_NEAR(std::acos(m.At("normal_vectors_z", c)), m.At("slope", c), 1e-3);
      ASSERT_LT(m.At("roughness", c), 1e-4) << i << "," << j;
      ASSERT_GE(m.At("roughness", c), 0.0f);
    }
}

INSTANTIATE_TEST_SUITE_P(Radii, TiltedPlane, ::testing::Values(0.0, 0.1, 0.3));

// Independent brute-force reference: box mean with the centred, border-shrunk window.
struct Reference {
  Eigen::MatrixXd s, rough;
};
Reference BruteForce(const Eigen::MatrixXf& z, int w) {
  const int sx = static_cast<int>(z.rows()), sy = static_cast<int>(z.cols());
  Reference r{Eigen::MatrixXd(sx, sy), Eigen::MatrixXd(sx, sy)};
  auto window = [&](int i, int j, auto&& f) {
    const int hi = std::min({w, i, sx - 1 - i}), hj = std::min({w, j, sy - 1 - j});
    for (int p = i - hi; p <= i + hi; ++p)
      for (int q = j - hj; q <= j + hj; ++q) f(p, q);
  };
  for (int i = 0; i < sx; ++i)
    for (int j = 0; j < sy; ++j) {
      double sum = 0.0;
      int n = 0;
      window(i, j, [&](int p, int q) { sum += z(p, q); ++n; });
      r.s(i, j) = sum / n;
    }
  for (int i = 0; i < sx; ++i)
    for (int j = 0; j < sy; ++j) {
      std::vector<double> e;
      window(i, j, [&](int p, int q) { e.push_back(z(p, q) - r.s(p, q)); });
      double mean = 0.0;
      for (double v : e) mean += v;
      mean /= static_cast<double>(e.size());
      double var = 0.0;
      for (double v : e) var += (v - mean) * (v - mean);
      r.rough(i, j) = std::sqrt(var / static_cast<double>(e.size()));
    }
  return r;
}

TEST(Normals, NoiseMatchesBruteForceAndIsRough) {
  GridMap m("odom", {0.0, 0.0}, {2.4, 1.8}, 0.1);  // 24 x 18
  math::Rng rng(42);
  math::NormalDistribution<float> noise(0.0f, 0.05f);
  Eigen::MatrixXf z(24, 18);
  for (int k = 0; k < z.size(); ++k) z.data()[k] = noise(rng);
  m.Add("elevation", z);
  NormalOptions options;
  options.smoothing_radius_m = 0.2;  // w = 2
  ComputeNormals(m, options);
  const Reference ref = BruteForce(z, 2);
  double mean_rough = 0.0;
  for (int i = 0; i < 24; ++i)
    for (int j = 0; j < 18; ++j) {
      const Index c(i, j);
      ASSERT_NEAR(m.At("roughness", c), ref.rough(i, j), 1e-5) << i << "," << j;
      // Gradient of the reference smoothed field, central (one-sided at the border).
      const int ip = std::max(i - 1, 0), im = std::min(i + 1, 23), jp = std::max(j - 1, 0), jm = std::min(j + 1, 17);
      const double gx = (ref.s(ip, j) - ref.s(im, j)) / (0.1 * (im - ip));
      const double gy = (ref.s(i, jp) - ref.s(i, jm)) / (0.1 * (jm - jp));
      const Eigen::Vector3d n = Eigen::Vector3d(-gx, -gy, 1.0).normalized();
      ASSERT_NEAR(m.At("normal_vectors_x", c), n.x(), 1e-5);
      ASSERT_NEAR(m.At("normal_vectors_y", c), n.y(), 1e-5);
      ASSERT_NEAR(m.At("normal_vectors_z", c), n.z(), 1e-5);
      ASSERT_NEAR(m.At("slope", c), std::atan(std::hypot(gx, gy)), 1e-5);
      if (i > 2 && i < 21 && j > 2 && j < 15) mean_rough += m.At("roughness", c);
    }
  mean_rough /= 18.0 * 12.0;
  // Residual of white noise about a 5x5 mean has std ~ 0.05 * sqrt(1 - 1/25): clearly positive.
  EXPECT_GT(mean_rough, 0.03);
  EXPECT_LT(mean_rough, 0.06);
}

TEST(Normals, UnknownElevationPropagatesAsUnknown) {
  for (const double fraction : {1.0, 0.5}) {
    GridMap m = Plane(0.1, 0.05, 1.0);
    m.At("elevation", Index(20, 15)) = std::numeric_limits<float>::quiet_NaN();
    NormalOptions options;
    options.smoothing_radius_m = 0.2;  // w = 2
    options.min_known_fraction = fraction;
    const NormalSummary summary = ComputeNormals(m, options);
    EXPECT_EQ(summary.known_elevation, 1199);
    const Eigen::Vector3d n = Eigen::Vector3d(-0.1, -0.05, 1.0).normalized();
    long unknown = 0;
    for (int i = 0; i < 40; ++i)
      for (int j = 0; j < 30; ++j) {
        const Index c(i, j);
        const bool nan = std::isnan(m.At("normal_vectors_z", c));
        // Never partially unknown: all five layers agree.
        for (const char* l : {"normal_vectors_x", "normal_vectors_y", "slope", "roughness"})
          ASSERT_EQ(std::isnan(m.At(l, c)), nan) << l << " " << i << "," << j;
        const int di = std::abs(i - 20), dj = std::abs(j - 15);
        if (fraction == 1.0) {
          // s unknown within Chebyshev distance 2, plus one cell for the difference stencil.
          const bool expect_nan = (di <= 2 && dj <= 3) || (di <= 3 && dj <= 2);
          ASSERT_EQ(nan, expect_nan) << i << "," << j;
        } else {
          const bool expect_nan = (di + dj <= 1);  // only the cell and its stencil neighbours
          ASSERT_EQ(nan, expect_nan) << i << "," << j;
        }
        unknown += nan;
        // (With fraction < 1 windows that miss a cell are biased; check away from them.)
        if (!nan && (fraction == 1.0 || di > 3 || dj > 3)) {
          ASSERT_NEAR(m.At("normal_vectors_x", c), n.x(), 1e-4) << i << "," << j;
          ASSERT_NEAR(m.At("normal_vectors_z", c), n.z(), 1e-4) << i << "," << j;
        }
      }
    EXPECT_EQ(summary.known_normals, 1200 - unknown);
  }
}

TEST(Normals, OptionsValidation) {
  std::string error;
  NormalOptions o;
  EXPECT_TRUE(o.IsValid(&error));
  o.smoothing_radius_m = -1.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("smoothing_radius_m"), std::string::npos);
  o = NormalOptions{};
  o.min_known_fraction = 0.0;
  EXPECT_FALSE(o.IsValid(nullptr));
  o = NormalOptions{};
  o.elevation_layer = "height";
  EXPECT_FALSE(o.IsValid(&error));
  GridMap m = Plane(0.0, 0.0, 0.0);
  NormalOptions bad;
  bad.smoothing_radius_m = std::nan("");
  EXPECT_THROW(ComputeNormals(m, bad), std::invalid_argument);
  m.Erase("elevation");
  EXPECT_THROW(ComputeNormals(m, NormalOptions{}), std::out_of_range);
}

}  // namespace
}  // namespace beliefdrive::terrain
