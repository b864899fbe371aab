#include "beliefdrive/control/cost_to_go.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <functional>
#include <optional>
#include <queue>
#include <stdexcept>
#include <utility>

#include <fmt/format.h>

#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::control {
namespace {

namespace tl = terrain::layers;

constexpr float kInf = std::numeric_limits<float>::infinity();
constexpr double kInfD = std::numeric_limits<double>::infinity();

// double -> float without the undefined behaviour of an out-of-range conversion: anything beyond
// float's range is +infinity (V and c are never negative or NaN).
float ToFloat(double v) {
  return v <= static_cast<double>(std::numeric_limits<float>::max()) ? static_cast<float>(v) : kInf;
}

const float* LayerData(const terrain::GridMap& map, std::string_view layer) {
  const Eigen::MatrixXf& m = map.Get(layer);
  if (m.rows() != map.size().x() || m.cols() != map.size().y())
    throw std::logic_error(fmt::format("cost_to_go.map: layer '{}' was resized to {}x{} (map is {}x{})", layer,
                                       m.rows(), m.cols(), map.size().x(), map.size().y()));
  return m.data();
}

// Neighbour offsets (da, db): the four axis moves first, so a 4-connected lattice uses the first four.
constexpr int kDa[8] = {1, -1, 0, 0, 1, 1, -1, -1};
constexpr int kDb[8] = {0, 0, 1, -1, 1, -1, 1, -1};

}  // namespace

bool CostToGoOptions::IsValid(std::string* error) const {
  auto fail = [&](const char* field, const char* expected, double v) {
    if (error) *error = fmt::format("cost_to_go.{}: must be finite and {} (got {})", field, expected, v);
    return false;
  };
  if (!std::isfinite(lattice_resolution) || !(lattice_resolution > 0.0))
    return fail("lattice_resolution", "> 0", lattice_resolution);
  if (!std::isfinite(risk_weight) || !(risk_weight >= 0.0)) return fail("risk_weight", ">= 0", risk_weight);
  if (!std::isfinite(unknown_cost) || !(unknown_cost >= 0.0)) return fail("unknown_cost", ">= 0", unknown_cost);
  if (!std::isfinite(slope_weight) || !(slope_weight >= 0.0)) return fail("slope_weight", ">= 0", slope_weight);
  if (!std::isfinite(heading_weight) || !(heading_weight >= 0.0)) return fail("heading_weight", ">= 0", heading_weight);
  if (!std::isfinite(heading_tolerance) || !(heading_tolerance >= 0.0) || !(heading_tolerance < 3.141592653589793))
    return fail("heading_tolerance", "in [0, pi)", heading_tolerance);
  if (!std::isfinite(max_slope) || !(max_slope >= 0.0) || max_slope > 1.5707963267948966)
    return fail("max_slope", "in [0, pi/2]", max_slope);
  return true;
}

void CostToGo::Build(const terrain::GridMap& map, const Eigen::Vector2d& goal, const CostToGoOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument(error);
  if (!goal.allFinite())
    throw std::invalid_argument(fmt::format("cost_to_go.goal: non-finite ({}, {})", goal.x(), goal.y()));
  const bool has_lethal = map.Has(tl::kLethal);
  if (!has_lethal && !map.Has(tl::kElevation))
    throw std::invalid_argument("cost_to_go.map: has neither a 'lethal' nor an 'elevation' layer");

  // --- geometry ---------------------------------------------------------------------------------
  const int sx = map.size().x(), sy = map.size().y();
  const double res = map.resolution();
  // Clamped in double before the cast: one node covering the whole map is the coarsest lattice.
  const int stride = static_cast<int>(
      std::clamp(std::round(options.lattice_resolution / res), 1.0, static_cast<double>(std::max(sx, sy))));
  const int nx = (sx + stride - 1) / stride, ny = (sy + stride - 1) / stride;
  const std::size_t n = static_cast<std::size_t>(nx) * static_cast<std::size_t>(ny);
  const double spacing = stride * res;
  const double top_x = map.position().x() + map.length().x() / 2, top_y = map.position().y() + map.length().y() / 2;

  // --- block aggregation (one pass over the cells, column-major) ---------------------------------
  const float* lethal = has_lethal ? LayerData(map, tl::kLethal) : nullptr;
  const float* unknown_src = has_lethal ? lethal : LayerData(map, tl::kElevation);
  const float* risk_src = map.Has(tl::kRisk) ? LayerData(map, tl::kRisk) : nullptr;
  const bool use_slope = options.slope_weight > 0.0 || options.max_slope > 0.0;
  const float* normal_z = use_slope && map.Has(tl::kNormalZ) ? LayerData(map, tl::kNormalZ) : nullptr;
  std::vector<unsigned char> blocked(n, 0), known(n, 0);
  std::vector<float> risk(n, 0.0f);   // max(0, finite risk values): NaN compares false
  std::vector<float> slope(n, 0.0f);  // steepest finite slope [rad]
  for (int j = 0; j < sy; ++j) {
    const std::size_t row = static_cast<std::size_t>(j / stride) * static_cast<std::size_t>(nx);
    const std::size_t col = static_cast<std::size_t>(j) * static_cast<std::size_t>(sx);
    for (int a = 0, i0 = 0; a < nx; ++a, i0 += stride) {
      const int i1 = std::min(i0 + stride, sx);
      bool blk = false, kn = false;
      float rk = risk[row + a], sl = slope[row + a];
      for (int i = i0; i < i1; ++i) {
        const std::size_t k = col + static_cast<std::size_t>(i);
        if (lethal != nullptr && lethal[k] > 0.0f) blk = true;
        if (!std::isnan(unknown_src[k])) kn = true;
        if (risk_src != nullptr && risk_src[k] > rk) rk = risk_src[k];
        if (normal_z != nullptr && !std::isnan(normal_z[k])) sl = std::max(sl, std::acos(std::clamp(normal_z[k], -1.0f, 1.0f)));
      }
      if (blk) blocked[row + a] = 1;
      if (kn) known[row + a] = 1;
      risk[row + a] = rk;
      slope[row + a] = sl;
    }
  }
  std::vector<float> cost(n);
  for (std::size_t k = 0; k < n; ++k) {
    // risk_weight == 0 skips the term so that an infinite risk does not give 0 * inf = NaN.
    const double risk_term = options.risk_weight > 0.0 ? options.risk_weight * static_cast<double>(risk[k]) : 0.0;
    const double slope_term = options.slope_weight * static_cast<double>(slope[k]);
    cost[k] = ToFloat(1.0 + risk_term + slope_term + (known[k] != 0 ? 0.0 : options.unknown_cost));
    if (options.max_slope > 0.0 && static_cast<double>(slope[k]) > options.max_slope) blocked[k] = 1;
  }

  // --- seeds ------------------------------------------------------------------------------------
  using Entry = std::pair<double, int>;  // (cost to the goal, node)
  std::vector<Entry> storage;
  storage.reserve(2 * n + 8);
  std::priority_queue<Entry, std::vector<Entry>, std::greater<Entry>> heap(std::greater<Entry>{},
                                                                           std::move(storage));
  std::vector<double> dist(n, kInfD);
  auto seed = [&](int node, double d) {
    if (d < dist[static_cast<std::size_t>(node)]) {
      dist[static_cast<std::size_t>(node)] = d;
      heap.emplace(d, node);
    }
  };
  auto centre_distance = [&](int a, int b) {
    return std::hypot(top_x - (a + 0.5) * spacing - goal.x(), top_y - (b + 0.5) * spacing - goal.y());
  };
  if (const std::optional<terrain::Index> cell = map.IndexOf(goal)) {
    const int ga = cell->x() / stride, gb = cell->y() / stride;
    if (blocked[static_cast<std::size_t>(ga + gb * nx)] == 0) {
      seed(ga + gb * nx, 0.0);
    } else {
      // Blocked goal node: start from the nearest unblocked node centre(s), ties within rounding.
      double best = kInfD;
      for (int b = 0; b < ny; ++b)
        for (int a = 0; a < nx; ++a)
          if (blocked[static_cast<std::size_t>(a + b * nx)] == 0) best = std::min(best, centre_distance(a, b));
      if (std::isfinite(best)) {
        const double tie = best * (1.0 + 1e-9) + 1e-12;
        for (int b = 0; b < ny; ++b)
          for (int a = 0; a < nx; ++a)
            if (blocked[static_cast<std::size_t>(a + b * nx)] == 0) {
              const double d = centre_distance(a, b);
              if (d <= tie) seed(a + b * nx, d);
            }
      }
    }
  } else {
    for (int b = 0; b < ny; ++b)
      for (int a = 0; a < nx; ++a) {
        const bool border = a == 0 || a == nx - 1 || b == 0 || b == ny - 1;
        if (border && blocked[static_cast<std::size_t>(a + b * nx)] == 0) seed(a + b * nx, centre_distance(a, b));
      }
  }

  // --- Dijkstra (lazy deletion: stale heap entries are skipped) ---------------------------------
  const double length[8] = {spacing, spacing, spacing, spacing, spacing * std::sqrt(2.0), spacing * std::sqrt(2.0),
                            spacing * std::sqrt(2.0), spacing * std::sqrt(2.0)};
  const int moves = options.eight_connected ? 8 : 4;
  while (!heap.empty()) {
    const auto [d, node] = heap.top();
    heap.pop();
    if (d > dist[static_cast<std::size_t>(node)]) continue;
    const int a = node % nx, b = node / nx;
    const double c = cost[static_cast<std::size_t>(node)];
    for (int m = 0; m < moves; ++m) {
      const int na = a + kDa[m], nb = b + kDb[m];
      if (na < 0 || na >= nx || nb < 0 || nb >= ny) continue;
      const std::size_t next = static_cast<std::size_t>(na + nb * nx);
      if (blocked[next] != 0) continue;
      // No corner cutting: both nodes the diagonal passes must be unblocked.
      if (m >= 4 && (blocked[static_cast<std::size_t>(na + b * nx)] != 0 ||
                     blocked[static_cast<std::size_t>(a + nb * nx)] != 0))
        continue;
      const double nd = d + length[m] * (c + static_cast<double>(cost[next])) * 0.5;
      if (nd < dist[next]) {
        dist[next] = nd;
        heap.emplace(nd, static_cast<int>(next));
      }
    }
  }

  // --- gradient of V per node (the heading term) ------------------------------------------------
  // Node a grows towards -x and b towards -y, so dV/dx = (V(a-1) - V(a+1)) / (2 spacing).
  std::vector<float> grad_x(n, 0.0f), grad_y(n, 0.0f);
  auto derivative = [&](std::size_t k, int index, int count, std::ptrdiff_t step) {
    const double here = dist[k];
    const bool lower = index > 0 && std::isfinite(dist[k - static_cast<std::size_t>(step)]);   // towards +axis
    const bool upper = index + 1 < count && std::isfinite(dist[k + static_cast<std::size_t>(step)]);  // towards -axis
    if (lower && upper) return (dist[k - static_cast<std::size_t>(step)] - dist[k + static_cast<std::size_t>(step)]) / (2.0 * spacing);
    if (lower) return (dist[k - static_cast<std::size_t>(step)] - here) / spacing;
    if (upper) return (here - dist[k + static_cast<std::size_t>(step)]) / spacing;
    return 0.0;
  };
  for (int b = 0; b < ny; ++b)
    for (int a = 0; a < nx; ++a) {
      const std::size_t k = static_cast<std::size_t>(a + b * nx);
      if (!std::isfinite(dist[k])) continue;
      grad_x[k] = static_cast<float>(derivative(k, a, nx, 1));
      grad_y[k] = static_cast<float>(derivative(k, b, ny, nx));
    }

  // --- commit (nothing above touched the members: a throw keeps the previous lattice) -----------
  std::vector<float> values(n);
  for (std::size_t k = 0; k < n; ++k) values[k] = ToFloat(dist[k]);
  values_ = std::move(values);
  grad_x_ = std::move(grad_x);
  grad_y_ = std::move(grad_y);
  heading_weight_ = options.heading_weight;
  heading_cos_tolerance_ = std::cos(options.heading_tolerance);
  node_cost_ = std::move(cost);
  blocked_ = std::move(blocked);
  nodes_x_ = nx;
  nodes_y_ = ny;
  spacing_ = spacing;
  top_x_ = top_x;
  top_y_ = top_y;
  goal_ = goal;
}

CostToGo::Cell CostToGo::Locate(double x, double y) const noexcept {
  // Continuous node coordinates: node (a, b) sits at (u, v) = (a, b). A point on the map lies in
  // the block of node (round(u), round(v)), which is both in its bilinear stencil and its nearest
  // node.
  Cell c;
  c.u = (top_x_ - x) / spacing_ - 0.5;  // from the +x,+y corner
  c.v = (top_y_ - y) / spacing_ - 0.5;
  const double u_max = nodes_x_ - 1, v_max = nodes_y_ - 1;
  c.inside = c.u >= 0.0 && c.u <= u_max && c.v >= 0.0 && c.v <= v_max;
  if (c.inside) {
    c.a0 = std::min(static_cast<int>(c.u), std::max(nodes_x_ - 2, 0));
    c.b0 = std::min(static_cast<int>(c.v), std::max(nodes_y_ - 2, 0));
    c.a1 = std::min(c.a0 + 1, nodes_x_ - 1);
    c.b1 = std::min(c.b0 + 1, nodes_y_ - 1);
    c.fu = c.u - c.a0;
    c.fv = c.v - c.b0;
    c.na = std::min(static_cast<int>(c.u + 0.5), nodes_x_ - 1);
    c.nb = std::min(static_cast<int>(c.v + 0.5), nodes_y_ - 1);
    const auto finite = [&](int a, int b) { return std::isfinite(values_[static_cast<std::size_t>(a + b * nodes_x_)]); };
    c.stencil_finite = finite(c.a0, c.b0) && finite(c.a1, c.b0) && finite(c.a0, c.b1) && finite(c.a1, c.b1);
  } else {
    // The nearest node of a product grid is the per-axis nearest (the clamp in double keeps the
    // casts in range for any finite input).
    c.na = std::min(static_cast<int>(std::clamp(c.u, 0.0, u_max) + 0.5), nodes_x_ - 1);
    c.nb = std::min(static_cast<int>(std::clamp(c.v, 0.0, v_max) + 0.5), nodes_y_ - 1);
  }
  return c;
}

float CostToGo::At(double x, double y) const noexcept {
  if (values_.empty() || !std::isfinite(x) || !std::isfinite(y)) return kInf;
  auto value = [&](int a, int b) { return values_[static_cast<std::size_t>(a + b * nodes_x_)]; };
  // A blocked node holds V = +inf, so every branch returns +inf inside its block.
  const Cell c = Locate(x, y);
  if (c.inside) {
    if (!c.stencil_finite) return value(c.na, c.nb);
    return ToFloat((1.0 - c.fv) * ((1.0 - c.fu) * value(c.a0, c.b0) + c.fu * value(c.a1, c.b0)) +
                   c.fv * ((1.0 - c.fu) * value(c.a0, c.b1) + c.fu * value(c.a1, c.b1)));
  }
  // Outside the node rectangle: the nearest node plus the straight line to it.
  return ToFloat(static_cast<double>(value(c.na, c.nb)) + std::hypot((c.u - c.na) * spacing_, (c.v - c.nb) * spacing_));
}

Eigen::Vector2f CostToGo::Gradient(double x, double y) const noexcept {
  if (values_.empty() || !std::isfinite(x) || !std::isfinite(y)) return Eigen::Vector2f::Zero();
  auto grad = [&](int a, int b) {
    const std::size_t k = static_cast<std::size_t>(a + b * nodes_x_);
    return Eigen::Vector2d(grad_x_[k], grad_y_[k]);
  };
  // The same stencil and fallbacks as At.
  const Cell c = Locate(x, y);
  if (c.inside) {
    if (!c.stencil_finite) return grad(c.na, c.nb).cast<float>();
    return ((1.0 - c.fv) * ((1.0 - c.fu) * grad(c.a0, c.b0) + c.fu * grad(c.a1, c.b0)) +
            c.fv * ((1.0 - c.fu) * grad(c.a0, c.b1) + c.fu * grad(c.a1, c.b1)))
        .cast<float>();
  }
  // Outside: V = V(node) + |p - node|, whose gradient is the unit vector from the node to p.
  const Eigen::Vector2d away(x - (top_x_ - (c.na + 0.5) * spacing_), y - (top_y_ - (c.nb + 0.5) * spacing_));
  const double norm = away.norm();
  if (norm > 0.0) return (away / norm).cast<float>();
  return grad(c.na, c.nb).cast<float>();
}

float CostToGo::HeadingCost(double x, double y, double yaw) const noexcept {
  if (heading_weight_ == 0.0 || !std::isfinite(yaw)) return 0.0f;
  const Eigen::Vector2f g = Gradient(x, y);
  const float norm = g.norm();
  if (!(norm > 0.0f) || !std::isfinite(norm)) return 0.0f;
  // cos(yaw - descent) = -(g . heading) / |g|.
  const float cos_error = -(g.x() * static_cast<float>(std::cos(yaw)) + g.y() * static_cast<float>(std::sin(yaw))) / norm;
  return static_cast<float>(heading_weight_) * std::min(norm, 1.0f) *
         std::max(0.0f, static_cast<float>(heading_cos_tolerance_) - cos_error);
}

}  // namespace beliefdrive::control
