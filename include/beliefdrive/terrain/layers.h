// Registry of grid-map layer names (DESIGN.md 3). A layer name is either one of the known names
// below or a custom name "user.<suffix>", suffix = one or more of [A-Za-z0-9_.-].
#pragma once

#include <span>
#include <string_view>

namespace beliefdrive::terrain::layers {

// Geometry (grid_map names). Units in brackets; every layer is float32, NaN = unknown.
inline constexpr std::string_view kElevation = "elevation";             ///< [m] height, z up
inline constexpr std::string_view kNormalX = "normal_vectors_x";        ///< [-] unit surface normal, x
inline constexpr std::string_view kNormalY = "normal_vectors_y";        ///< [-] unit surface normal, y
inline constexpr std::string_view kNormalZ = "normal_vectors_z";        ///< [-] unit surface normal, z (> 0)
inline constexpr std::string_view kSlope = "slope";                     ///< [rad] angle of the normal from vertical
inline constexpr std::string_view kRoughness = "roughness";             ///< [m] std dev of elevation about its smoothed value
// Traversability (ours).
inline constexpr std::string_view kLethal = "lethal";                   ///< [-] > 0: trees, never traversable
inline constexpr std::string_view kRisk = "risk";                       ///< [-] soft cost: bushes, traversable slowly
inline constexpr std::string_view kTrail = "trail";                     ///< [-] trail indicator / centring cost
inline constexpr std::string_view kMaxSpeed = "max_speed";              ///< [m/s] speed limit of the cell
inline constexpr std::string_view kTerrainClass = "terrain_class";      ///< [-] integer class id stored as float
inline constexpr std::string_view kFriction = "friction";               ///< [-] friction coefficient
inline constexpr std::string_view kWater = "water";                     ///< [m] water depth (or 0/1 indicator)
inline constexpr std::string_view kCostToGo = "cost_to_go";             ///< [-] cost to the goal (planner lattice)

/// Prefix of custom layers.
inline constexpr std::string_view kUserPrefix = "user.";

/// The known (non-custom) layer names, in the order above.
std::span<const std::string_view> KnownLayers();

/// True for a known name or a well-formed "user.<suffix>" name.
bool IsValidLayerName(std::string_view name);

}  // namespace beliefdrive::terrain::layers
