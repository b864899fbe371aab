#include "beliefdrive/terrain/grid_map.h"

#include <cmath>
#include <cstring>
#include <algorithm>
#include <span>
#include <stdexcept>
#include <vector>

#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"

namespace beliefdrive::terrain {
namespace {

Eigen::Vector2i V(const Index& index) { return index.matrix(); }

const float kNaN = std::numeric_limits<float>::quiet_NaN();

bool SameBits(float a, float b) { return std::memcmp(&a, &b, sizeof(float)) == 0; }

// A non-square map: centre (1, 2), 4 m x 6 m at 1 m -> 4 x 6 cells.
GridMap SmallMap() { return GridMap("odom", {1.0, 2.0}, {4.0, 6.0}, 1.0); }

TEST(GridMapGeometry, SizeIsRoundedLengthOverResolution) {
  const GridMap m("map", {0.0, 0.0}, {10.04, 4.96}, 0.1);
  EXPECT_EQ(m.size().x(), 100);
  EXPECT_EQ(m.size().y(), 50);
  EXPECT_DOUBLE_EQ(m.length().x(), 100 * 0.1);  // adjusted to size * resolution
  EXPECT_DOUBLE_EQ(m.length().y(), 50 * 0.1);
  EXPECT_EQ(m.frame_id(), "map");
  EXPECT_DOUBLE_EQ(m.resolution(), 0.1);
}

TEST(GridMapGeometry, RejectsBadGeometry) {
  const double inf = std::numeric_limits<double>::infinity();
  const double nan = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(GridMap("m", {0, 0}, {1, 1}, 0.0), std::invalid_argument);
  EXPECT_THROW(GridMap("m", {0, 0}, {1, 1}, -0.1), std::invalid_argument);
  EXPECT_THROW(GridMap("m", {0, 0}, {1, 1}, nan), std::invalid_argument);
  EXPECT_THROW(GridMap("m", {0, 0}, {0, 1}, 0.1), std::invalid_argument);
  EXPECT_THROW(GridMap("m", {0, 0}, {1, inf}, 0.1), std::invalid_argument);
  EXPECT_THROW(GridMap("m", {0, 0}, {0.04, 1}, 0.1), std::invalid_argument);  // rounds to 0 cells
  EXPECT_THROW(GridMap("m", {nan, 0}, {1, 1}, 0.1), std::invalid_argument);
  EXPECT_THROW(GridMap("a\nb", {0, 0}, {1, 1}, 0.1), std::invalid_argument);
  EXPECT_THROW(GridMap("m", {0, 0}, {2097152.0, 1.0}, 1.0), std::invalid_argument);  // > 2^20 cells a side
  EXPECT_NO_THROW(GridMap("m", {0, 0}, {1048576.0, 1.0}, 1.0));
}

TEST(GridMapGeometry, CornerConvention) {
  const GridMap m = SmallMap();
  ASSERT_EQ(m.size().x(), 4);
  ASSERT_EQ(m.size().y(), 6);
  // +x,+y corner is (1 + 2, 2 + 3) = (3, 5); cell (0,0) centre is half a cell inside it.
  EXPECT_EQ(m.PositionOf(Index(0, 0)), Eigen::Vector2d(2.5, 4.5));
  EXPECT_EQ(m.PositionOf(Index(1, 0)), Eigen::Vector2d(1.5, 4.5));   // row grows towards -x
  EXPECT_EQ(m.PositionOf(Index(0, 1)), Eigen::Vector2d(2.5, 3.5));   // column grows towards -y
  EXPECT_EQ(m.PositionOf(Index(3, 5)), Eigen::Vector2d(-0.5, -0.5));  // the -x,-y corner cell
  EXPECT_EQ(V(*m.IndexOf({2.9, 4.9})), V(Index(0, 0)));
  EXPECT_EQ(V(*m.IndexOf({-0.9, -0.9})), V(Index(3, 5)));
  EXPECT_EQ(V(*m.IndexOf({2.9, -0.9})), V(Index(0, 5)));
  EXPECT_THROW(m.PositionOf(Index(4, 0)), std::out_of_range);
  EXPECT_THROW(m.PositionOf(Index(0, -1)), std::out_of_range);
}

TEST(GridMapGeometry, InsideIsHalfOpenLikeGridMap) {
  const GridMap m = SmallMap();  // x in (-1, 3], y in (-1, 5]
  EXPECT_TRUE(m.IsInside({3.0, 5.0}));     // +x,+y border belongs to the map
  GridMap with_layer = m;
  with_layer.Add("trail", 0.0f);
  with_layer.At("trail", Index(0, 0)) = 4.0f;
  EXPECT_EQ(with_layer.AtPosition("trail", 3.0, 5.0), 4.0f);
  EXPECT_EQ(with_layer.Interpolate("trail", 3.0, 5.0), 4.0f);
  EXPECT_TRUE(std::isnan(with_layer.AtPosition("trail", -1.0, 0.0)));
  EXPECT_EQ(V(*m.IndexOf({3.0, 5.0})), V(Index(0, 0)));
  EXPECT_FALSE(m.IsInside({-1.0, 0.0}));   // -x border does not
  EXPECT_FALSE(m.IsInside({0.0, -1.0}));
  EXPECT_TRUE(m.IsInside({-0.999, -0.999}));
  EXPECT_FALSE(m.IsInside({3.001, 0.0}));
  EXPECT_FALSE(m.IsInside({0.0, 5.001}));
  EXPECT_FALSE(m.IsInside({std::nan(""), 0.0}));
  EXPECT_FALSE(m.IndexOf({-1.0, 0.0}).has_value());
}

TEST(GridMapGeometry, IndexPositionRoundTrips) {
  const GridMap m("odom", {-12.3, 45.6}, {7.3, 3.1}, 0.1);
  for (int i = 0; i < m.size().x(); ++i)
    for (int j = 0; j < m.size().y(); ++j) {
      const auto back = m.IndexOf(m.PositionOf(Index(i, j)));
      ASSERT_TRUE(back.has_value());
      ASSERT_EQ(V(*back), V(Index(i, j)));
    }
  math::Rng rng(7);
  math::UniformDistribution<double> ux(-12.3 - 3.6, -12.3 + 3.6), uy(45.6 - 1.5, 45.6 + 1.5);
  for (int k = 0; k < 1000; ++k) {
    const Eigen::Vector2d p(ux(rng), uy(rng));
    const auto idx = m.IndexOf(p);
    ASSERT_TRUE(idx.has_value());
    const Eigen::Vector2d c = m.PositionOf(*idx);
    EXPECT_LE(std::abs(c.x() - p.x()), 0.05 + 1e-9);
    EXPECT_LE(std::abs(c.y() - p.y()), 0.05 + 1e-9);
  }
}

TEST(GridMapLayers, AddGetHasEraseAndOrder) {
  GridMap m = SmallMap();
  m.Add("elevation", 1.5f);
  m.Add("user.my_layer-2.b");
  m.Add("lethal", 0.0f);
  EXPECT_TRUE(m.Has("elevation"));
  EXPECT_FALSE(m.Has("slope"));
  EXPECT_EQ(m.layers(), (std::vector<std::string>{"elevation", "user.my_layer-2.b", "lethal"}));
  EXPECT_EQ(m.Get("elevation")(3, 5), 1.5f);
  EXPECT_TRUE(std::isnan(m.Get("user.my_layer-2.b")(0, 0)));  // default fill: unknown
  m.At("elevation", Index(2, 3)) = 7.0f;
  EXPECT_EQ(m.Get("elevation")(2, 3), 7.0f);
  EXPECT_EQ(m.Get("elevation").data()[2 + 3 * 4], 7.0f);  // column-major, sx = 4 rows
  EXPECT_TRUE(m.Erase("user.my_layer-2.b"));
  EXPECT_FALSE(m.Erase("user.my_layer-2.b"));
  EXPECT_EQ(m.layers(), (std::vector<std::string>{"elevation", "lethal"}));
  m.Add("elevation", 2.0f);  // replace keeps the position in the order
  EXPECT_EQ(m.layers().front(), "elevation");
  EXPECT_EQ(m.Get("elevation")(2, 3), 2.0f);
  EXPECT_THROW(m.Get("slope"), std::out_of_range);
  EXPECT_THROW(m.At("elevation", Index(4, 0)), std::out_of_range);
  EXPECT_THROW(m.Add("elevation", Eigen::MatrixXf::Zero(6, 4)), std::invalid_argument);  // transposed size
  m.Get("lethal").resize(2, 2);  // breaks the invariant: queries refuse the layer
  EXPECT_THROW(m.Sampler("lethal"), std::logic_error);
}

TEST(GridMapLayers, RejectsUnknownNamesNamingTheLayer) {
  GridMap m = SmallMap();
  for (const char* bad : {"Elevation", "height", "user.", "user", "user.a b", "", "normal_vectors"}) {
    try {
      m.Add(bad, 0.0f);
      ADD_FAILURE() << "accepted '" << bad << "'";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(std::string("'") + bad + "'"), std::string::npos) << e.what();
    }
  }
  for (const auto name : layers::KnownLayers()) {
    EXPECT_NO_THROW(m.Add(name, 0.0f)) << name;
  }
  EXPECT_EQ(m.layers().size(), 14u);
}

// Plane f(x, y) = a + b x + c y sampled at cell centres.
GridMap PlaneMap(double a, double b, double c) {
  GridMap m("odom", {0.7, -1.1}, {3.0, 2.0}, 0.1);  // 30 x 20 cells
  m.Add("elevation");
  for (int i = 0; i < m.size().x(); ++i)
    for (int j = 0; j < m.size().y(); ++j) {
      const Eigen::Vector2d p = m.PositionOf(Index(i, j));
      m.At("elevation", Index(i, j)) = static_cast<float>(a + b * p.x() + c * p.y());
    }
  return m;
}

TEST(GridMap, AddFromPositionEvaluatesTheFunctionAtEveryCellCentre) {
  // 30 x 20 cells (not square: a transposed fill would not fit or would differ).
  const GridMap hand = PlaneMap(0.5, 2.0, -3.0);
  GridMap m("odom", {0.7, -1.1}, {3.0, 2.0}, 0.1);
  m.AddFromPosition("elevation", [](const Eigen::Vector2d& p) { return 0.5 + 2.0 * p.x() - 3.0 * p.y(); });
  ASSERT_EQ(m.Get("elevation").rows(), 30);
  ASSERT_EQ(m.Get("elevation").cols(), 20);
  EXPECT_EQ(m.Get("elevation"), hand.Get("elevation"));
  // Cell (0, 0) is the +x, +y corner: centre (0.7 + 1.5 - 0.05, -1.1 + 1.0 - 0.05).
  EXPECT_NEAR(m.Get("elevation")(0, 0), 0.5 + 2.0 * 2.15 - 3.0 * -0.15, 1e-5);
}

TEST(GridMapQuery, BilinearReproducesAPlane) {
  const double a = 2.0, b = 0.8, c = -1.3;
  const GridMap m = PlaneMap(a, b, c);
  math::Rng rng(3);
  // Interior: more than half a cell from the border, where the stencil is not clamped.
  math::UniformDistribution<double> ux(0.7 - 1.45, 0.7 + 1.45), uy(-1.1 - 0.95, -1.1 + 0.95);
  for (int k = 0; k < 2000; ++k) {
    const double x = ux(rng), y = uy(rng);
    EXPECT_NEAR(m.Interpolate("elevation", x, y), a + b * x + c * y, 2e-5) << x << " " << y;
  }
  // Border band: clamped to the border cells along x, still linear along y.
  const double x_top_centre = 0.7 + 1.5 - 0.05;
  EXPECT_NEAR(m.Interpolate("elevation", 0.7 + 1.49, -1.0), a + b * x_top_centre + c * -1.0, 2e-5);
  EXPECT_NEAR(m.Interpolate("elevation", 0.7 + 1.5, -1.0), a + b * x_top_centre + c * -1.0, 2e-5);
}

TEST(GridMapQuery, BilinearHandComputed2x2) {
  GridMap m("odom", {0.0, 0.0}, {2.0, 2.0}, 1.0);
  // centres: (0,0) at (0.5, 0.5), (1,0) at (-0.5, 0.5), (0,1) at (0.5, -0.5), (1,1) at (-0.5, -0.5)
  Eigen::MatrixXf v(2, 2);
  v << 1.0f, 3.0f,   // row 0: (0,0)=1, (0,1)=3
      2.0f, 5.0f;    // row 1: (1,0)=2, (1,1)=5
  m.Add("risk", v);
  EXPECT_FLOAT_EQ(m.Interpolate("risk", 0.5, 0.5), 1.0f);
  EXPECT_FLOAT_EQ(m.Interpolate("risk", -0.5, -0.5), 5.0f);
  EXPECT_FLOAT_EQ(m.Interpolate("risk", 0.0, 0.0), 2.75f);  // mean of the four
  // (0.25, 0): weight of row 1 is 0.25, of column 1 is 0.5:
  // 0.75*0.5*1 + 0.25*0.5*2 + 0.75*0.5*3 + 0.25*0.5*5 = 2.375
  EXPECT_FLOAT_EQ(m.Interpolate("risk", 0.25, 0.0), 2.375f);
  // (0, 0.5): halfway between rows, on column 0: (1 + 2) / 2
  EXPECT_FLOAT_EQ(m.Interpolate("risk", 0.0, 0.5), 1.5f);
  // Nearest: the containing cell.
  EXPECT_EQ(m.AtPosition("risk", 0.1, 0.9), 1.0f);
  EXPECT_EQ(m.AtPosition("risk", -0.1, 0.9), 2.0f);
  EXPECT_EQ(m.AtPosition("risk", 0.1, -0.9), 3.0f);
  EXPECT_EQ(m.AtPosition("risk", -0.9, -0.1), 5.0f);
}

TEST(GridMapQuery, OutsideAndNaNNeighboursAreUnknown) {
  GridMap m("odom", {0.0, 0.0}, {3.0, 3.0}, 1.0);  // centres at 1, 0, -1
  m.Add("elevation", 1.0f);
  m.At("elevation", Index(2, 2)) = kNaN;  // centre (-1, -1)
  // Outside (including exactly on the -x border) and non-finite queries.
  for (const auto& [x, y] : std::vector<std::pair<double, double>>{
           {1.6, 0.0}, {0.0, -1.5}, {-1.5, 0.0}, {100.0, 100.0}, {std::nan(""), 0.0}, {0.0, INFINITY}}) {
    EXPECT_TRUE(std::isnan(m.Interpolate("elevation", x, y))) << x << " " << y;
    EXPECT_TRUE(std::isnan(m.AtPosition("elevation", x, y))) << x << " " << y;
  }
  // Stencil {rows 0,1} x {cols 0,1} does not touch (2,2).
  EXPECT_FLOAT_EQ(m.Interpolate("elevation", 0.5, 0.5), 1.0f);
  EXPECT_FLOAT_EQ(m.Interpolate("elevation", 0.01, 0.01), 1.0f);
  // Stencil {1,2} x {1,2} touches it, even with a small weight.
  EXPECT_TRUE(std::isnan(m.Interpolate("elevation", -0.01, -0.01)));
  EXPECT_TRUE(std::isnan(m.Interpolate("elevation", -0.5, -0.9)));
  // In the border band next to the NaN cell.
  EXPECT_TRUE(std::isnan(m.Interpolate("elevation", -1.4, -1.4)));
  EXPECT_TRUE(std::isnan(m.AtPosition("elevation", -1.2, -0.8)));
  EXPECT_EQ(m.AtPosition("elevation", -0.4, -0.4), 1.0f);
  // Clamped -x border band: the stencil is rows {1, 2}, so a NaN at (0, 1) is not touched.
  m.At("elevation", Index(0, 1)) = kNaN;
  EXPECT_FLOAT_EQ(m.Interpolate("elevation", -1.4, 1.0), 1.0f);
  EXPECT_FLOAT_EQ(m.Interpolate("elevation", -1.0, 1.4), 1.0f);
}

TEST(GridMapQuery, SingleCellAxis) {
  GridMap m("odom", {0.0, 0.0}, {1.0, 3.0}, 1.0);  // 1 x 3
  Eigen::MatrixXf v(1, 3);
  v << 1.0f, 2.0f, 4.0f;  // columns at y = 1, 0, -1
  m.Add("trail", v);
  EXPECT_FLOAT_EQ(m.Interpolate("trail", 0.3, 0.5), 1.5f);
  EXPECT_FLOAT_EQ(m.Interpolate("trail", -0.4, -0.5), 3.0f);
  EXPECT_FLOAT_EQ(m.Interpolate("trail", 0.0, 1.4), 1.0f);
  EXPECT_TRUE(std::isnan(m.Interpolate("trail", 0.6, 0.0)));
}

TEST(GridMapQuery, BatchEqualsScalarBitForBit) {
  GridMap m("odom", {5.0, -3.0}, {6.4, 4.0}, 0.2);  // 32 x 20
  math::Rng rng(11);
  math::NormalDistribution<float> noise(0.0f, 1.0f);
  Eigen::MatrixXf z(32, 20);
  for (int k = 0; k < z.size(); ++k) z.data()[k] = noise(rng);
  z(5, 7) = kNaN;
  z(31, 19) = kNaN;
  z(0, 10) = kNaN;
  m.Add("elevation", z);
  const int n = 4099;  // not a multiple of any vector width
  std::vector<float> xs(n), ys(n), out(n), out_nearest(n);
  math::UniformDistribution<float> ux(5.0f - 4.0f, 5.0f + 4.0f), uy(-3.0f - 2.5f, -3.0f + 2.5f);
  for (int k = 0; k < n; ++k) {
    xs[k] = ux(rng);
    ys[k] = uy(rng);
  }
  xs[0] = std::nanf("");
  ys[1] = INFINITY;
  const LayerSampler s = m.Sampler("elevation");
  // Sizes around the SIMD width and the internal block of 64 samples, and a large one.
  for (const int count : {0, 1, 7, 16, 63, 64, 70, 130, n}) {
    std::span<const float> x(xs.data(), count), y(ys.data(), count);
    std::fill(out.begin(), out.end(), -1.0f);
    std::fill(out_nearest.begin(), out_nearest.end(), -1.0f);
    s.InterpolateBatch(x, y, std::span<float>(out.data(), count));
    s.NearestBatch(x, y, std::span<float>(out_nearest.data(), count));
    for (int k = 0; k < count; ++k) {
      const float scalar = m.Interpolate("elevation", xs[k], ys[k]);
      ASSERT_TRUE(SameBits(out[k], scalar)) << count << "/" << k << ": " << out[k] << " vs " << scalar;
      ASSERT_TRUE(SameBits(out_nearest[k], m.AtPosition("elevation", xs[k], ys[k]))) << count << "/" << k;
    }
    if (count < n) {
      ASSERT_EQ(out[count], -1.0f);  // nothing written past the end
    }
  }
  int n_nan = 0, n_inside = 0;
  for (int k = 0; k < n; ++k) {
    n_nan += std::isnan(out[k]);
    n_inside += m.IsInside({xs[k], ys[k]});
  }
  std::vector<float> short_out(n - 1);
  EXPECT_THROW(s.InterpolateBatch(xs, ys, short_out), std::invalid_argument);
  EXPECT_THROW(m.Sampler("slope"), std::out_of_range);
}

TEST(GridMapQuery, NearestMatchesIndexOf) {
  GridMap m("odom", {0.3, 0.4}, {2.0, 3.0}, 0.25);
  Eigen::MatrixXf v(8, 12);
  for (int k = 0; k < v.size(); ++k) v.data()[k] = static_cast<float>(k);
  m.Add("max_speed", v);
  math::Rng rng(5);
  math::UniformDistribution<double> ux(-0.8, 1.4), uy(-1.2, 2.0);
  for (int k = 0; k < 1000; ++k) {
    const double x = ux(rng), y = uy(rng);
    const auto idx = m.IndexOf({x, y});
    const float got = m.AtPosition("max_speed", x, y);
    if (idx) {
      EXPECT_EQ(got, m.At("max_speed", *idx));
    } else {
      EXPECT_TRUE(std::isnan(got));
    }
  }
}

}  // namespace
}  // namespace beliefdrive::terrain
