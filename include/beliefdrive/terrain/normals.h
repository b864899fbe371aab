// Surface normals, slope and roughness from the elevation layer.
#pragma once

#include <string>

#include "beliefdrive/terrain/grid_map.h"

namespace beliefdrive::terrain {

/// Options of ComputeNormals.
///
/// Smoothing is a box mean (equal weights) over a square window of half-width
/// w = round(smoothing_radius_m / resolution) cells, i.e. (2w+1) x (2w+1) cells. Near the map
/// border the half-width is reduced per axis to the distance to the border, so the window stays
/// centred on the cell and the mean of a plane is the plane itself (no border bias; the outermost
/// ring is therefore not smoothed). w = 0 means no smoothing.
struct NormalOptions {
  double smoothing_radius_m = 0.0;  ///< [m] >= 0, finite; half-width of the box window
  /// Fraction (0, 1] of the in-map window cells that must be known for a smoothed value; the cell
  /// itself must always be known. 1.0: any unknown cell in the window makes the result unknown.
  double min_known_fraction = 1.0;
  std::string elevation_layer = std::string(layers::kElevation);  ///< input layer [m]

  /// True if the options are usable; otherwise false and *error (if non-null) says why.
  bool IsValid(std::string* error) const;
};

/// What ComputeNormals did.
struct NormalSummary {
  int window_half_width_cells = 0;  ///< w
  long cells = 0;                   ///< sx * sy
  long known_elevation = 0;         ///< finite input cells
  long known_normals = 0;           ///< cells given a normal (the others are NaN in all 5 layers)
  std::string BriefReport() const;
};

/// Writes (adding or replacing) the layers normal_vectors_x/y/z, slope and roughness.
///
/// With s the smoothed elevation (see NormalOptions) and x_i = t_x - (i + 0.5) r the cell centres,
///   dz/dx = (s(i-1, j) - s(i+1, j)) / (2 r)   (row i grows towards -x; one-sided at i = 0, sx-1)
///   dz/dy = (s(i, j-1) - s(i, j+1)) / (2 r)   (column j grows towards -y; one-sided at borders)
///   n = (-dz/dx, -dz/dy, 1) / |(-dz/dx, -dz/dy, 1)|      (unit, n_z > 0)
///   slope = atan(|grad s|) = acos(n_z)                     [rad]
///   roughness = std dev over the window of e = z - s      [m] (population std dev, over known cells)
/// A cell gets NaN in all five layers when s is unknown at the cell or at a difference-stencil
/// neighbour (an axis of size 1 has zero gradient along it). Computation is in double.
/// @throws std::invalid_argument if the options are not valid; std::out_of_range if the
///         elevation layer is absent.
NormalSummary ComputeNormals(GridMap& map, const NormalOptions& options);

}  // namespace beliefdrive::terrain
