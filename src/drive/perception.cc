#include "beliefdrive/drive/perception.h"

#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>

#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::drive {
namespace L = terrain::layers;

bool PerceptionOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error != nullptr) *error = m;
    return false;
  };
  if (!std::isfinite(range_m) || range_m <= 0.0) return fail("perception.range_m: must be finite and > 0");
  if (!std::isfinite(local_size_m) || local_size_m <= 0.0) return fail("perception.local_size_m: must be finite and > 0");
  if (!std::isfinite(update_hz) || update_hz <= 0.0) return fail("perception.update_hz: must be finite and > 0");
  if (!std::isfinite(latency_s) || latency_s < 0.0) return fail("perception.latency_s: must be finite and >= 0");
  if (rays_per_turn < 8) return fail("perception.rays_per_turn: must be >= 8");
  return true;
}

Perception::Perception(const sim::World& world, const PerceptionOptions& options, const sim::SensorOptions& sensors,
                       uint64_t seed)
    : world_(world),
      options_(options),
      perceived_(sim::Sensors::PerceiveMap(world, sensors, seed)),
      local_(world.map.frame_id(), Eigen::Vector2d(0.0, 0.0), Eigen::Vector2d(options.local_size_m, options.local_size_m),
             world.map.resolution()) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
  for (std::string_view l : {L::kElevation, L::kNormalX, L::kNormalY, L::kNormalZ, L::kLethal, L::kRisk, L::kTrail,
                             L::kMaxSpeed})
    local_.Add(l);
  visible_.resize(local_.size()(0), local_.size()(1));
}

const terrain::GridMap& Perception::Update(double x, double y) {
  const double res = local_.resolution();
  // Snap the centre to the world's cell grid so local cells coincide with world cells.
  const Eigen::Vector2d wtop = world_.map.position() + 0.5 * world_.map.length();
  const double half = 0.5 * local_.length().x();
  const double cx = wtop.x() - (std::round((wtop.x() - x - half) / res) * res + half);
  const double cy = wtop.y() - (std::round((wtop.y() - y - half) / res) * res + half);
  terrain::GridMap moved(local_.frame_id(), Eigen::Vector2d(cx, cy), local_.length(), res);
  const int sx = moved.size()(0), sy = moved.size()(1);
  // World index of local cell (0, 0): the local top corner in world cells.
  const Eigen::Vector2d ltop = moved.position() + 0.5 * moved.length();
  const int di = static_cast<int>(std::lround((wtop.x() - ltop.x()) / res));
  const int dj = static_cast<int>(std::lround((wtop.y() - ltop.y()) / res));
  const int wx = world_.map.size()(0), wy = world_.map.size()(1);
  const Eigen::MatrixXf& lethal_w = world_.map.Get(L::kLethal);

  // Visibility: every cell within range, or with occlusion the cells a ray reaches.
  visible_.setZero();
  const double range = options_.range_m;
  auto world_cell = [&](int i, int j, int* a, int* b) {
    *a = i + di;
    *b = j + dj;
    return *a >= 0 && *b >= 0 && *a < wx && *b < wy;
  };
  if (!options_.occlusion) {
    for (int j = 0; j < sy; ++j)
      for (int i = 0; i < sx; ++i) {
        const Eigen::Vector2d p = moved.PositionOf(terrain::Index(i, j));
        visible_(i, j) = std::hypot(p.x() - x, p.y() - y) <= range ? 1 : 0;
      }
  } else {
    const Eigen::Vector2d mtop = ltop;
    const double step = 0.5 * res;
    const int steps = static_cast<int>(range / step);
    for (int r = 0; r < options_.rays_per_turn; ++r) {
      const double a = 2.0 * std::numbers::pi * r / options_.rays_per_turn;
      const double c = std::cos(a), s = std::sin(a);
      for (int k = 0; k <= steps; ++k) {
        const double px = x + c * k * step, py = y + s * k * step;
        const double u = (mtop.x() - px) / res, v = (mtop.y() - py) / res;
        if (u < 0 || v < 0 || u >= sx || v >= sy) break;
        const int i = static_cast<int>(u), j = static_cast<int>(v);
        visible_(i, j) = 1;
        int a_w, b_w;
        if (world_cell(i, j, &a_w, &b_w) && lethal_w(a_w, b_w) > 0.0f && k * step > 1.0) break;  // a tree: shadow behind
      }
    }
  }

  const float nan = std::numeric_limits<float>::quiet_NaN();
  long unknown = 0;
  for (std::string_view l : {L::kElevation, L::kNormalX, L::kNormalY, L::kNormalZ, L::kLethal, L::kRisk, L::kTrail,
                             L::kMaxSpeed}) {
    const bool geometric = l == L::kElevation || l == L::kNormalX || l == L::kNormalY || l == L::kNormalZ;
    const Eigen::MatrixXf& src = geometric ? perceived_.Get(l) : world_.map.Get(l);
    Eigen::MatrixXf dst(sx, sy);
    for (int j = 0; j < sy; ++j)
      for (int i = 0; i < sx; ++i) {
        int a, b;
        dst(i, j) = visible_(i, j) != 0 && world_cell(i, j, &a, &b) ? src(a, b) : nan;
      }
    if (l == L::kLethal) unknown = (dst.array().isNaN()).count();
    moved.Add(l, dst);
  }
  unknown_fraction_ = static_cast<double>(unknown) / (static_cast<double>(sx) * sy);
  local_ = std::move(moved);
  return local_;
}

}  // namespace beliefdrive::drive
