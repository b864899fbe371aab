// A 2.5D grid map with named float32 layers, following the conventions of ANYbotics grid_map
// (without depending on it; no circular buffer: the map does not move). DESIGN.md 3.
//
// Geometry: frame_id, centre position c = (c_x, c_y) [m], length L = (L_x, L_y) [m] and resolution
// r [m/cell]; size = (round(L_x / r), round(L_y / r)) cells and the stored length is size * r.
//
// Index convention (grid_map's): index (0, 0) is the cell at the +x,+y corner; row index i grows
// towards -x, column index j towards -y. Seen from above with +x pointing up the page (ENU, so +y
// points left):
//
//                        +x
//                         ^
//            (0,0) ---------------- (0,sy-1)         i = 0 .. sx-1 : rows, towards -x
//              |          |          |               j = 0 .. sy-1 : columns, towards -y
//       +y <---|----------c          |
//              |                     |
//          (sx-1,0) ------------ (sx-1,sy-1)
//
// Cell (i, j) covers x in (t_x - (i+1) r, t_x - i r], y in (t_y - (j+1) r, t_y - j r], where
// t = c + L/2 is the +x,+y corner, and its centre is t - (index + 0.5) r.
// A position p is inside the map iff 0 <= t_x - p_x < L_x and 0 <= t_y - p_y < L_y (grid_map's
// half-open rule: the +x/+y borders belong to the map, the -x/-y borders do not).
//
// Layer storage: Eigen::MatrixXf of sx rows by sy columns, column-major, so cell (i, j) is
// data()[i + j * sx]. NaN means unknown.
#pragma once

#include <cstddef>
#include <limits>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::terrain {

/// Cell index (i, j): i is the row (towards -x), j the column (towards -y); as grid_map::Index.
using Index = Eigen::Array2i;

class GridMap;

/// Fast read-only queries of one layer, resolved once (no name lookups per query). Holds a pointer
/// into the map: valid while the map and the layer exist (Add on the same name overwrites in
/// place and keeps it valid; Erase or destroying the map invalidates it). Cheap to copy.
///
/// Nearest: the value of the cell containing (x, y). Interpolate: bilinear interpolation between
/// cell centres; the stencil is the 2x2 cells whose centres surround (x, y). Within half a cell of
/// the map border the stencil is clamped to the border cells (constant extension, so the result
/// is continuous up to the border). Both return NaN (unknown) if (x, y) is outside the map (see
/// IsInside) or non-finite, and Interpolate returns NaN if any of the four stencil cells is NaN,
/// even one with zero weight (conservative; NaN * 0 = NaN). Layers meant for interpolation should
/// hold finite values or NaN: an infinite cell can also give NaN (inf - inf).
/// Positions are in the map frame, metres. Arithmetic: the offset from the +x,+y corner,
/// t - (x, y), and the inside test are computed in double; the cell coordinates, weights and the
/// blend in float32 (cell-coordinate error <= ~size * 2^-24 cells, independent of how far the map
/// is from the origin). Scalar and batched forms give bit-identical results.
class LayerSampler {
 public:
  float Nearest(double x, double y) const noexcept;
  float Interpolate(double x, double y) const noexcept;

  /// out[k] = Interpolate(x[k], y[k]) for k < out.size(). SIMD over samples (xsimd, the build's
  /// baseline instruction set), no allocation, no data-dependent branches. `out` must not overlap
  /// x, y or the layer. @throws std::invalid_argument if x, y and out differ in size.
  void InterpolateBatch(std::span<const float> x, std::span<const float> y, std::span<float> out) const;
  /// out[k] = Nearest(x[k], y[k]). @throws std::invalid_argument if the sizes differ.
  void NearestBatch(std::span<const float> x, std::span<const float> y, std::span<float> out) const;

 private:
  friend class GridMap;
  LayerSampler() = default;

  // One query, from the position relative to the +x,+y corner: tx = t_x - x, ty = t_y - y [m].
  float InterpolateRelative(float tx, float ty, bool inside) const noexcept;
  float NearestRelative(float tx, float ty, bool inside) const noexcept;

  const float* data_ = nullptr;  // column-major sx x sy
  std::ptrdiff_t size_x_ = 0;
  double top_x_ = 0.0;     // t_x = c_x + L_x / 2 [m]
  double top_y_ = 0.0;     // t_y = c_y + L_y / 2 [m]
  double length_x_ = 0.0;  // L_x [m]
  double length_y_ = 0.0;  // L_y [m]
  float inv_res_ = 0.0f;   // 1 / r [cells/m]
  float max_u_ = 0.0f;     // sx - 1: largest continuous row coordinate of a cell centre
  float max_v_ = 0.0f;     // sy - 1
  float max_i0_ = 0.0f;    // max(sx - 2, 0): largest first row of a bilinear stencil
  float max_j0_ = 0.0f;    // max(sy - 2, 0)
  std::ptrdiff_t di_ = 0;  // 1 if sx > 1 else 0: row step inside the stencil (floats)
  std::ptrdiff_t dj_ = 0;  // sx if sy > 1 else 0: column step inside the stencil (floats)
};

class GridMap {
 public:
  /// @param frame_id   frame of `position` (any string without control characters)
  /// @param position   centre of the map [m]
  /// @param length     side lengths along x and y [m]; adjusted to size * resolution
  /// @param resolution cell side [m/cell]
  /// @throws std::invalid_argument for non-finite values, resolution or length <= 0, a size that
  ///         rounds to 0 cells or exceeds 2^20 cells per side, or a control character in frame_id.
  GridMap(std::string frame_id, const Eigen::Vector2d& position, const Eigen::Vector2d& length,
          double resolution);

  const std::string& frame_id() const { return frame_id_; }
  const Eigen::Vector2d& position() const { return position_; }  ///< centre [m]
  const Eigen::Vector2d& length() const { return length_; }      ///< size * resolution [m]
  double resolution() const { return resolution_; }              ///< [m/cell]
  const Index& size() const { return size_; }                    ///< (rows sx, columns sy)

  // --- layers -----------------------------------------------------------------------------------
  /// Adds (or replaces) a layer filled with `value` (default NaN = unknown).
  /// @throws std::invalid_argument naming the layer if the name is not valid (layers.h).
  void Add(std::string_view layer, float value = std::numeric_limits<float>::quiet_NaN());
  /// Adds (or replaces) a layer with the given sx x sy data.
  /// @throws std::invalid_argument for an invalid name or a data size other than size().
  void Add(std::string_view layer, const Eigen::MatrixXf& data);
  /// Adds (or replaces) a layer whose every cell holds value(centre of the cell [m]) (a float, or
  /// anything that converts to one): maps made from a function of the position.
  template <class F>
  void AddFromPosition(std::string_view layer, F value) {
    Eigen::MatrixXf data(size_.x(), size_.y());
    for (int j = 0; j < size_.y(); ++j)
      for (int i = 0; i < size_.x(); ++i) data(i, j) = static_cast<float>(value(PositionOf(Index(i, j))));
    Add(layer, data);
  }
  bool Has(std::string_view layer) const;
  /// Layer data, sx x sy. Write values freely but never resize it (Sampler and Save check).
  /// @throws std::out_of_range naming the layer if it is absent.
  Eigen::MatrixXf& Get(std::string_view layer);
  const Eigen::MatrixXf& Get(std::string_view layer) const;
  /// Removes a layer; returns false if it was absent.
  bool Erase(std::string_view layer);
  /// Layer names in insertion order (the order in which Save writes them).
  const std::vector<std::string>& layers() const { return layer_order_; }

  // --- cells and positions ----------------------------------------------------------------------
  /// True iff 0 <= t_x - x < L_x and 0 <= t_y - y < L_y, t = centre + length / 2 (false for NaN).
  bool IsInside(const Eigen::Vector2d& position) const;
  bool IsValidIndex(const Index& index) const;
  /// The cell containing `position` (same arithmetic as LayerSampler::Nearest), or nullopt if it
  /// is outside the map.
  std::optional<Index> IndexOf(const Eigen::Vector2d& position) const;
  /// Centre of a cell [m]: centre + length / 2 - (index + 0.5) * resolution.
  /// @throws std::out_of_range if the index is not valid.
  Eigen::Vector2d PositionOf(const Index& index) const;
  /// Cell value. @throws std::out_of_range for an absent layer or an invalid index.
  float& At(std::string_view layer, const Index& index);
  float At(std::string_view layer, const Index& index) const;

  // --- queries (see LayerSampler for the contract) -----------------------------------------------
  /// @throws std::out_of_range if the layer is absent; std::logic_error if it was resized.
  LayerSampler Sampler(std::string_view layer) const;
  float AtPosition(std::string_view layer, double x, double y) const { return Sampler(layer).Nearest(x, y); }
  float Interpolate(std::string_view layer, double x, double y) const { return Sampler(layer).Interpolate(x, y); }
  void InterpolateBatch(std::string_view layer, std::span<const float> x, std::span<const float> y,
                        std::span<float> out) const {
    Sampler(layer).InterpolateBatch(x, y, out);
  }

 private:
  std::string frame_id_;
  Eigen::Vector2d position_;
  Eigen::Vector2d length_;
  double resolution_;
  Index size_;
  std::map<std::string, Eigen::MatrixXf, std::less<>> data_;
  std::vector<std::string> layer_order_;
};

}  // namespace beliefdrive::terrain
