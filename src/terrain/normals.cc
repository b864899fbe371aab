#include "beliefdrive/terrain/normals.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include <Eigen/Core>
#include <fmt/format.h>

namespace beliefdrive::terrain {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Summed-area table of an sx x sy field: T(i, j) = sum of f over rows < i and columns < j,
// (sx+1) x (sy+1), so the sum over rows [i0, i1] and columns [j0, j1] is
// T(i1+1, j1+1) - T(i0, j1+1) - T(i1+1, j0) + T(i0, j0).
class SummedArea {
 public:
  template <typename F>
  SummedArea(Eigen::Index sx, Eigen::Index sy, F&& f) : t_(Eigen::MatrixXd::Zero(sx + 1, sy + 1)) {
    for (Eigen::Index j = 0; j < sy; ++j)
      for (Eigen::Index i = 0; i < sx; ++i) t_(i + 1, j + 1) = f(i, j) + t_(i, j + 1) + t_(i + 1, j) - t_(i, j);
  }
  double Sum(Eigen::Index i0, Eigen::Index i1, Eigen::Index j0, Eigen::Index j1) const {
    return t_(i1 + 1, j1 + 1) - t_(i0, j1 + 1) - t_(i1 + 1, j0) + t_(i0, j0);
  }

 private:
  Eigen::MatrixXd t_;
};

}  // namespace

bool NormalOptions::IsValid(std::string* error) const {
  std::string why;
  if (!std::isfinite(smoothing_radius_m) || smoothing_radius_m < 0.0)
    why = fmt::format("smoothing_radius_m must be finite and >= 0, got {}", smoothing_radius_m);
  else if (!std::isfinite(min_known_fraction) || min_known_fraction <= 0.0 || min_known_fraction > 1.0)
    why = fmt::format("min_known_fraction must be in (0, 1], got {}", min_known_fraction);
  else if (!layers::IsValidLayerName(elevation_layer))
    why = fmt::format("elevation_layer '{}' is not a valid layer name", elevation_layer);
  if (why.empty()) return true;
  if (error != nullptr) *error = why;
  return false;
}

std::string NormalSummary::BriefReport() const {
  return fmt::format("normals: window half-width {} cells, {} cells, {} known elevation, {} known normals",
                     window_half_width_cells, cells, known_elevation, known_normals);
}

NormalSummary ComputeNormals(GridMap& map, const NormalOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("ComputeNormals: " + error);
  const Eigen::MatrixXf& z = map.Get(options.elevation_layer);
  const Eigen::Index sx = z.rows();
  const Eigen::Index sy = z.cols();
  const double res = map.resolution();
  const double cells_per_side = std::round(options.smoothing_radius_m / res);
  const Eigen::Index w = static_cast<Eigen::Index>(std::min(cells_per_side, static_cast<double>(std::max(sx, sy))));

  NormalSummary summary;
  summary.window_half_width_cells = static_cast<int>(w);
  summary.cells = static_cast<long>(sx * sy);

  // Elevations relative to a reference known value, so the summed-area tables stay small.
  double z_ref = 0.0;
  for (Eigen::Index k = 0; k < z.size(); ++k)
    if (std::isfinite(z.data()[k])) {
      z_ref = z.data()[k];
      break;
    }
  auto known = [&](Eigen::Index i, Eigen::Index j) { return std::isfinite(z(i, j)); };
  const SummedArea count(sx, sy, [&](Eigen::Index i, Eigen::Index j) { return known(i, j) ? 1.0 : 0.0; });
  const SummedArea sum(sx, sy, [&](Eigen::Index i, Eigen::Index j) { return known(i, j) ? z(i, j) - z_ref : 0.0; });

  // Centred window of a cell, shrunk per axis at the border.
  auto half_i = [&](Eigen::Index i) { return std::min({w, i, sx - 1 - i}); };
  auto half_j = [&](Eigen::Index j) { return std::min({w, j, sy - 1 - j}); };

  // Smoothed elevation s (relative to z_ref); NaN where unknown.
  Eigen::MatrixXd s(sx, sy);
  for (Eigen::Index j = 0; j < sy; ++j) {
    const Eigen::Index hj = half_j(j);
    for (Eigen::Index i = 0; i < sx; ++i) {
      if (!known(i, j)) {
        s(i, j) = kNaN;
        continue;
      }
      ++summary.known_elevation;
      const Eigen::Index hi = half_i(i);
      const double n_total = static_cast<double>((2 * hi + 1) * (2 * hj + 1));
      const double n_known = count.Sum(i - hi, i + hi, j - hj, j + hj);
      s(i, j) = n_known >= options.min_known_fraction * n_total - 1e-9
                    ? sum.Sum(i - hi, i + hi, j - hj, j + hj) / n_known
                    : kNaN;
    }
  }

  // Residual e = z - s and its windowed moments.
  auto e = [&](Eigen::Index i, Eigen::Index j) { return (z(i, j) - z_ref) - s(i, j); };  // NaN if unknown
  const SummedArea e_count(sx, sy, [&](Eigen::Index i, Eigen::Index j) { return std::isnan(e(i, j)) ? 0.0 : 1.0; });
  const SummedArea e_sum(sx, sy, [&](Eigen::Index i, Eigen::Index j) {
    const double v = e(i, j);
    return std::isnan(v) ? 0.0 : v;
  });
  const SummedArea e_sq(sx, sy, [&](Eigen::Index i, Eigen::Index j) {
    const double v = e(i, j);
    return std::isnan(v) ? 0.0 : v * v;
  });

  Eigen::MatrixXf nx(sx, sy), ny(sx, sy), nz(sx, sy), slope(sx, sy), rough(sx, sy);
  const float nan_f = std::numeric_limits<float>::quiet_NaN();
  // Derivative of s along one axis at position k of n samples; `at(m)` reads s at index m.
  // Index growth is towards -x (-y), hence (s(k-1) - s(k+1)) for d/dx (d/dy).
  auto derivative = [&](Eigen::Index k, Eigen::Index n, auto&& at) {
    if (n == 1) return 0.0;
    if (k == 0) return (at(0) - at(1)) / res;
    if (k == n - 1) return (at(n - 2) - at(n - 1)) / res;
    return (at(k - 1) - at(k + 1)) / (2.0 * res);
  };
  for (Eigen::Index j = 0; j < sy; ++j) {
    for (Eigen::Index i = 0; i < sx; ++i) {
      const double gx = derivative(i, sx, [&](Eigen::Index m) { return s(m, j); });
      const double gy = derivative(j, sy, [&](Eigen::Index m) { return s(i, m); });
      if (std::isnan(s(i, j)) || std::isnan(gx) || std::isnan(gy)) {
        nx(i, j) = ny(i, j) = nz(i, j) = slope(i, j) = rough(i, j) = nan_f;
        continue;
      }
      ++summary.known_normals;
      const double g = std::hypot(gx, gy);
      const double inv_norm = 1.0 / std::sqrt(1.0 + g * g);
      nx(i, j) = static_cast<float>(-gx * inv_norm);
      ny(i, j) = static_cast<float>(-gy * inv_norm);
      nz(i, j) = static_cast<float>(inv_norm);
      slope(i, j) = static_cast<float>(std::atan(g));
      const Eigen::Index hi = half_i(i);
      const Eigen::Index hj = half_j(j);
      const double m = e_count.Sum(i - hi, i + hi, j - hj, j + hj);  // >= 1: e(i, j) is known
      const double mean = e_sum.Sum(i - hi, i + hi, j - hj, j + hj) / m;
      const double var = e_sq.Sum(i - hi, i + hi, j - hj, j + hj) / m - mean * mean;
      rough(i, j) = static_cast<float>(std::sqrt(std::max(var, 0.0)));
    }
  }
  map.Add(layers::kNormalX, nx);
  map.Add(layers::kNormalY, ny);
  map.Add(layers::kNormalZ, nz);
  map.Add(layers::kSlope, slope);
  map.Add(layers::kRoughness, rough);
  return summary;
}

}  // namespace beliefdrive::terrain
