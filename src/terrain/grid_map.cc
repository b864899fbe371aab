#include "beliefdrive/terrain/grid_map.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>

#include <fmt/format.h>
#include <xsimd/xsimd.hpp>

namespace beliefdrive::terrain {
namespace {

constexpr double kMaxCellsPerSide = 1048576.0;  // 2^20: float cell coordinates keep >= 2^-4 cell precision

void CheckLayerName(std::string_view layer) {
  if (!layers::IsValidLayerName(layer))
    throw std::invalid_argument(fmt::format(
        "GridMap: invalid layer name '{}' (expected a known layer or 'user.<name>' with [A-Za-z0-9_.-])",
        layer));
}

void CheckSizes(std::size_t nx, std::size_t ny, std::size_t nout) {
  if (nx != nout || ny != nout)
    throw std::invalid_argument(
        fmt::format("LayerSampler: batch sizes differ (x {}, y {}, out {})", nx, ny, nout));
}

}  // namespace

GridMap::GridMap(std::string frame_id, const Eigen::Vector2d& position, const Eigen::Vector2d& length,
                 double resolution)
    : frame_id_(std::move(frame_id)), position_(position), resolution_(resolution) {
  for (const char ch : frame_id_)
    if (static_cast<unsigned char>(ch) < 0x20 || ch == 0x7f)
      throw std::invalid_argument("GridMap: frame_id contains a control character");
  if (!std::isfinite(resolution) || resolution <= 0.0)
    throw std::invalid_argument(fmt::format("GridMap: resolution must be finite and > 0, got {}", resolution));
  if (!position.allFinite())
    throw std::invalid_argument(fmt::format("GridMap: position must be finite, got ({}, {})", position.x(), position.y()));
  for (int a = 0; a < 2; ++a) {
    if (!std::isfinite(length[a]) || length[a] <= 0.0)
      throw std::invalid_argument(fmt::format("GridMap: length must be finite and > 0, got ({}, {})", length.x(), length.y()));
    const double cells = std::round(length[a] / resolution);
    if (cells < 1.0 || cells > kMaxCellsPerSide)
      throw std::invalid_argument(fmt::format(
          "GridMap: length {} m at resolution {} m gives {} cells along {} (expected 1 .. 2^20)", length[a],
          resolution, cells, a == 0 ? 'x' : 'y'));
    size_[a] = static_cast<int>(cells);
    length_[a] = static_cast<double>(size_[a]) * resolution;
  }
}

void GridMap::Add(std::string_view layer, float value) {
  CheckLayerName(layer);
  Add(layer, Eigen::MatrixXf::Constant(size_.x(), size_.y(), value));
}

void GridMap::Add(std::string_view layer, const Eigen::MatrixXf& data) {
  CheckLayerName(layer);
  if (data.rows() != size_.x() || data.cols() != size_.y())
    throw std::invalid_argument(fmt::format("GridMap: layer '{}' data is {}x{}, map size is {}x{}", layer,
                                            data.rows(), data.cols(), size_.x(), size_.y()));
  auto it = data_.find(layer);
  if (it == data_.end()) {
    data_.emplace(std::string(layer), data);
    layer_order_.emplace_back(layer);
  } else {
    it->second = data;
  }
}

bool GridMap::Has(std::string_view layer) const { return data_.find(layer) != data_.end(); }

Eigen::MatrixXf& GridMap::Get(std::string_view layer) {
  auto it = data_.find(layer);
  if (it == data_.end()) throw std::out_of_range(fmt::format("GridMap: no layer '{}'", layer));
  return it->second;
}

const Eigen::MatrixXf& GridMap::Get(std::string_view layer) const {
  auto it = data_.find(layer);
  if (it == data_.end()) throw std::out_of_range(fmt::format("GridMap: no layer '{}'", layer));
  return it->second;
}

bool GridMap::Erase(std::string_view layer) {
  auto it = data_.find(layer);
  if (it == data_.end()) return false;
  data_.erase(it);
  layer_order_.erase(std::find(layer_order_.begin(), layer_order_.end(), layer));
  return true;
}

bool GridMap::IsInside(const Eigen::Vector2d& p) const {
  const double tx = position_.x() + 0.5 * length_.x() - p.x();
  const double ty = position_.y() + 0.5 * length_.y() - p.y();
  return tx >= 0.0 && tx < length_.x() && ty >= 0.0 && ty < length_.y();
}

bool GridMap::IsValidIndex(const Index& index) const {
  return index.x() >= 0 && index.y() >= 0 && index.x() < size_.x() && index.y() < size_.y();
}

std::optional<Index> GridMap::IndexOf(const Eigen::Vector2d& p) const {
  if (!IsInside(p)) return std::nullopt;
  // Same arithmetic as LayerSampler::Nearest, so IndexOf and AtPosition always agree.
  const float inv_res = static_cast<float>(1.0 / resolution_);
  const float u = static_cast<float>(position_.x() + 0.5 * length_.x() - p.x()) * inv_res;
  const float v = static_cast<float>(position_.y() + 0.5 * length_.y() - p.y()) * inv_res;
  return Index(static_cast<int>(std::min(u, static_cast<float>(size_.x() - 1))),
               static_cast<int>(std::min(v, static_cast<float>(size_.y() - 1))));
}

Eigen::Vector2d GridMap::PositionOf(const Index& index) const {
  if (!IsValidIndex(index))
    throw std::out_of_range(fmt::format("GridMap: index ({}, {}) outside size {}x{}", index.x(), index.y(),
                                        size_.x(), size_.y()));
  return {position_.x() + 0.5 * length_.x() - (index.x() + 0.5) * resolution_,
          position_.y() + 0.5 * length_.y() - (index.y() + 0.5) * resolution_};
}

float& GridMap::At(std::string_view layer, const Index& index) {
  Eigen::MatrixXf& m = Get(layer);
  if (!IsValidIndex(index))
    throw std::out_of_range(fmt::format("GridMap: index ({}, {}) outside size {}x{}", index.x(), index.y(),
                                        size_.x(), size_.y()));
  return m(index.x(), index.y());
}

float GridMap::At(std::string_view layer, const Index& index) const {
  const Eigen::MatrixXf& m = Get(layer);
  if (!IsValidIndex(index))
    throw std::out_of_range(fmt::format("GridMap: index ({}, {}) outside size {}x{}", index.x(), index.y(),
                                        size_.x(), size_.y()));
  return m(index.x(), index.y());
}

LayerSampler GridMap::Sampler(std::string_view layer) const {
  const Eigen::MatrixXf& m = Get(layer);
  if (m.rows() != size_.x() || m.cols() != size_.y())
    throw std::logic_error(fmt::format("GridMap: layer '{}' was resized to {}x{}, map size is {}x{}", layer, m.rows(),
                                       m.cols(), size_.x(), size_.y()));
  LayerSampler s;
  s.data_ = m.data();
  s.size_x_ = size_.x();
  s.top_x_ = position_.x() + 0.5 * length_.x();
  s.top_y_ = position_.y() + 0.5 * length_.y();
  s.length_x_ = length_.x();
  s.length_y_ = length_.y();
  s.inv_res_ = static_cast<float>(1.0 / resolution_);
  s.max_u_ = static_cast<float>(size_.x() - 1);
  s.max_v_ = static_cast<float>(size_.y() - 1);
  s.max_i0_ = static_cast<float>(std::max(size_.x() - 2, 0));
  s.max_j0_ = static_cast<float>(std::max(size_.y() - 2, 0));
  s.di_ = size_.x() > 1 ? 1 : 0;
  s.dj_ = size_.y() > 1 ? size_.x() : 0;
  return s;
}

// --- query kernels ---------------------------------------------------------------------------
// Continuous cell coordinates: u = tx / r - 0.5 is the row coordinate (the centre of row i is at
// u = i), v likewise for columns. Every coordinate is clamped into the map before it is converted
// to an integer (NaN -> 0), so every load is in range; outside queries are masked to NaN after.
// The scalar and SIMD kernels perform the same IEEE float operations in the same order (this file
// is compiled with -ffp-contract=off), hence bit-identical results.

float LayerSampler::NearestRelative(float tx, float ty, bool inside) const noexcept {
  float u = tx * inv_res_;
  float v = ty * inv_res_;
  u = u > 0.0f ? u : 0.0f;
  v = v > 0.0f ? v : 0.0f;
  u = u < max_u_ ? u : max_u_;
  v = v < max_v_ ? v : max_v_;
  const std::ptrdiff_t i = static_cast<std::int32_t>(u);
  const std::ptrdiff_t j = static_cast<std::int32_t>(v);
  const float value = data_[i + j * size_x_];
  return inside ? value : std::numeric_limits<float>::quiet_NaN();
}

float LayerSampler::InterpolateRelative(float tx, float ty, bool inside) const noexcept {
  float u = tx * inv_res_ - 0.5f;
  float v = ty * inv_res_ - 0.5f;
  u = u > 0.0f ? u : 0.0f;
  v = v > 0.0f ? v : 0.0f;
  u = u < max_u_ ? u : max_u_;
  v = v < max_v_ ? v : max_v_;
  // floor(min(u, max_i0)) == min(floor(u), max_i0): the stencil's first row, clamped.
  const std::int32_t i0 = static_cast<std::int32_t>(u < max_i0_ ? u : max_i0_);
  const std::int32_t j0 = static_cast<std::int32_t>(v < max_j0_ ? v : max_j0_);
  const float fu = u - static_cast<float>(i0);  // weight of row i0 + 1
  const float fv = v - static_cast<float>(j0);  // weight of column j0 + 1
  const float* p = data_ + i0 + static_cast<std::ptrdiff_t>(j0) * size_x_;
  const float a = p[0];          // (i0,   j0)
  const float b = p[di_];        // (i0+1, j0)
  const float c = p[dj_];        // (i0,   j0+1)
  const float d = p[di_ + dj_];  // (i0+1, j0+1)
  const float lo = a + fu * (b - a);
  const float hi = c + fu * (d - c);
  const float value = lo + fv * (hi - lo);
  return inside ? value : std::numeric_limits<float>::quiet_NaN();
}

float LayerSampler::Nearest(double x, double y) const noexcept {
  const double tx = top_x_ - x;
  const double ty = top_y_ - y;
  const bool inside = (tx >= 0.0) & (tx < length_x_) & (ty >= 0.0) & (ty < length_y_);
  return NearestRelative(static_cast<float>(tx), static_cast<float>(ty), inside);
}

float LayerSampler::Interpolate(double x, double y) const noexcept {
  const double tx = top_x_ - x;
  const double ty = top_y_ - y;
  const bool inside = (tx >= 0.0) & (tx < length_x_) & (ty >= 0.0) & (ty < length_y_);
  return InterpolateRelative(static_cast<float>(tx), static_cast<float>(ty), inside);
}

namespace {

using FloatBatch = xsimd::batch<float>;
using IntBatch = xsimd::batch<std::int32_t>;
constexpr std::size_t kLanes = FloatBatch::size;
static_assert(IntBatch::size == kLanes);
constexpr std::size_t kBlock = 64;  // samples per pass; a multiple of kLanes
static_assert(kBlock % kLanes == 0);

// Offsets from the +x,+y corner and the inside test of up to kBlock queries, in double exactly as
// the scalar path (written so that the compiler vectorizes it).
struct alignas(64) Relative {
  float tx[kBlock], ty[kBlock];
  float inside[kBlock];  // 1 or 0
};
void ToRelative(const float* __restrict x, const float* __restrict y, std::size_t count, double top_x, double top_y,
                double length_x, double length_y, Relative* __restrict r) {
  for (std::size_t l = 0; l < count; ++l) {
    const double tx = top_x - static_cast<double>(x[l]);
    const double ty = top_y - static_cast<double>(y[l]);
    r->tx[l] = static_cast<float>(tx);
    r->ty[l] = static_cast<float>(ty);
    const double in_x = ((tx >= 0.0) & (tx < length_x)) ? 1.0 : 0.0;
    const double in_y = ((ty >= 0.0) & (ty < length_y)) ? 1.0 : 0.0;
    r->inside[l] = static_cast<float>(in_x * in_y);
  }
}

}  // namespace

void LayerSampler::InterpolateBatch(std::span<const float> x, std::span<const float> y, std::span<float> out) const {
  CheckSizes(x.size(), y.size(), out.size());
  const std::size_t n = out.size();
  const FloatBatch zero(0.0f), half(0.5f), inv_res(inv_res_), max_u(max_u_), max_v(max_v_), max_i0(max_i0_),
      max_j0(max_j0_), nan(std::numeric_limits<float>::quiet_NaN());
  Relative r;
  alignas(64) std::int32_t i0s[kLanes], j0s[kLanes];
  alignas(64) float av[kLanes], bv[kLanes], cv[kLanes], dv[kLanes];
  for (std::size_t start = 0; start < n; start += kBlock) {
    const std::size_t count = std::min(kBlock, n - start);
    ToRelative(x.data() + start, y.data() + start, count, top_x_, top_y_, length_x_, length_y_, &r);
    std::size_t l0 = 0;
    for (; l0 + kLanes <= count; l0 += kLanes) {
      FloatBatch u = FloatBatch::load_aligned(r.tx + l0) * inv_res - half;
      FloatBatch v = FloatBatch::load_aligned(r.ty + l0) * inv_res - half;
      u = xsimd::select(u > zero, u, zero);  // NaN -> 0
      v = xsimd::select(v > zero, v, zero);
      u = xsimd::select(u < max_u, u, max_u);
      v = xsimd::select(v < max_v, v, max_v);
      const IntBatch i0 = xsimd::batch_cast<std::int32_t>(xsimd::select(u < max_i0, u, max_i0));
      const IntBatch j0 = xsimd::batch_cast<std::int32_t>(xsimd::select(v < max_j0, v, max_j0));
      const FloatBatch fu = u - xsimd::batch_cast<float>(i0);
      const FloatBatch fv = v - xsimd::batch_cast<float>(j0);
      i0.store_aligned(i0s);
      j0.store_aligned(j0s);
      // Gathers as scalar loads (the x86-64 baseline has no gather instruction).
      for (std::size_t l = 0; l < kLanes; ++l) {
        const float* p = data_ + i0s[l] + static_cast<std::ptrdiff_t>(j0s[l]) * size_x_;
        av[l] = p[0];
        bv[l] = p[di_];
        cv[l] = p[dj_];
        dv[l] = p[di_ + dj_];
      }
      const FloatBatch a = FloatBatch::load_aligned(av), b = FloatBatch::load_aligned(bv);
      const FloatBatch c = FloatBatch::load_aligned(cv), d = FloatBatch::load_aligned(dv);
      const FloatBatch lo = a + fu * (b - a);
      const FloatBatch hi = c + fu * (d - c);
      const FloatBatch value = lo + fv * (hi - lo);
      xsimd::select(FloatBatch::load_aligned(r.inside + l0) != zero, value, nan)
          .store_unaligned(out.data() + start + l0);
    }
    for (; l0 < count; ++l0) out[start + l0] = InterpolateRelative(r.tx[l0], r.ty[l0], r.inside[l0] != 0.0f);
  }
}

void LayerSampler::NearestBatch(std::span<const float> x, std::span<const float> y, std::span<float> out) const {
  CheckSizes(x.size(), y.size(), out.size());
  const std::size_t n = out.size();
  const FloatBatch zero(0.0f), inv_res(inv_res_), max_u(max_u_), max_v(max_v_),
      nan(std::numeric_limits<float>::quiet_NaN());
  Relative r;
  alignas(64) std::int32_t is[kLanes], js[kLanes];
  alignas(64) float values[kLanes];
  for (std::size_t start = 0; start < n; start += kBlock) {
    const std::size_t count = std::min(kBlock, n - start);
    ToRelative(x.data() + start, y.data() + start, count, top_x_, top_y_, length_x_, length_y_, &r);
    std::size_t l0 = 0;
    for (; l0 + kLanes <= count; l0 += kLanes) {
      FloatBatch u = FloatBatch::load_aligned(r.tx + l0) * inv_res;
      FloatBatch v = FloatBatch::load_aligned(r.ty + l0) * inv_res;
      u = xsimd::select(u > zero, u, zero);
      v = xsimd::select(v > zero, v, zero);
      u = xsimd::select(u < max_u, u, max_u);
      v = xsimd::select(v < max_v, v, max_v);
      xsimd::batch_cast<std::int32_t>(u).store_aligned(is);
      xsimd::batch_cast<std::int32_t>(v).store_aligned(js);
      for (std::size_t l = 0; l < kLanes; ++l) values[l] = data_[is[l] + static_cast<std::ptrdiff_t>(js[l]) * size_x_];
      xsimd::select(FloatBatch::load_aligned(r.inside + l0) != zero, FloatBatch::load_aligned(values), nan)
          .store_unaligned(out.data() + start + l0);
    }
    for (; l0 < count; ++l0) out[start + l0] = NearestRelative(r.tx[l0], r.ty[l0], r.inside[l0] != 0.0f);
  }
}

}  // namespace beliefdrive::terrain
