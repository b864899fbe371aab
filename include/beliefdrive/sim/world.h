// Procedural off-road worlds: terrain layers plus the objects the simulator and the controller
// need (trees, bushes, ditches, trails). A world is what `beliefdrive world generate` writes and
// what the plant drives on. Frame: ENU world frame "world", metres.
#pragma once

#include <array>
#include <cstdint>
#include <span>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "beliefdrive/terrain/grid_map.h"
#include "beliefdrive/vehicle/geometry.h"

namespace beliefdrive::sim {

/// The paper's four environments (dataset mixture desert 60, ranch 30, coastal sage 10, dunes 5).
enum class WorldType { kDesert = 0, kRanch, kSage, kDunes };
const char* WorldTypeName(WorldType t);
/// Parses desert|ranch|sage|dunes; throws std::invalid_argument naming the value.
WorldType ParseWorldType(const std::string& name);

/// Terrain classes stored in the `terrain_class` layer (as float ids) with their friction.
enum class TerrainClass : int { kDirt = 0, kSand = 1, kGrass = 2, kMud = 3, kRock = 4, kWater = 5 };
inline constexpr int kTerrainClassCount = 6;
const char* TerrainClassName(TerrainClass c);
/// Tyre-ground friction coefficient of a class (dirt 0.8, sand 0.55, grass 0.65, mud 0.3, rock 0.9, water 0.35).
double TerrainFriction(TerrainClass c);

struct Tree {
  Eigen::Vector2d position;  ///< trunk centre [m]
  double radius;             ///< trunk radius [m]; the collision cylinder
  double height;             ///< [m]
};
struct Bush {
  Eigen::Vector2d position;
  double radius;      ///< [m]; traversable, adds drag in the plant, marked in `risk`
  double risk = 1.0;  ///< (0, 1]: the `risk` value of the cells it covers (denser bush: higher)
};
struct Ditch {
  Eigen::Vector2d start, end;  ///< centre line [m]
  double width;                ///< [m]
  double depth;                ///< [m], up to vehicle size (~1.5 m)
};

/// A mud patch: a disc of class mud (friction 0.3) with a noisy edge [m].
struct MudPatch {
  Eigen::Vector2d position;
  double radius;
};
/// A smooth hill added to the elevation: height (1 - (r/radius)^2)^2 within `radius` of its centre,
/// nothing beyond (so the terrain around it is unchanged). Its steepest slope, at r = radius/sqrt(3),
/// is atan(1.54 height / radius): a designed side slope (the paper's narrow gap at roll 0.35 rad).
struct Hill {
  Eigen::Vector2d position;  ///< centre [m]
  double radius;             ///< [m], > 0
  double height;             ///< [m], negative for a hollow
};
/// A disc [m] filled with `count` random trees (a grove) or bushes (a thicket) of the world type's
/// sizes, drawn from the world's seed, clear of corridors and of each other.
struct ObjectCluster {
  Eigen::Vector2d position;
  double radius;
  int count;
};
/// A polyline and a half width [m] that the random objects keep clear of (a designed course's
/// route); the explicit features of WorldFeatures are placed regardless.
struct Corridor {
  std::vector<Eigen::Vector2d> points;
  double half_width_m = 3.0;
};

/// Bushes lining both sides of a trail (a trail through vegetation: the paper's trail course,
/// whose width limits the speed at which the uncertainty ellipse fits, docs/closed-loop.md).
struct TrailBorder {
  double offset_m = 1.8;   ///< [m] from the centre line to the bushes' near edge, (0, 50]
  double spacing_m = 2.5;  ///< [m] of arc length between bushes on one side, [0.5, 100]
  double radius_m = 0.8;   ///< [m] bush radius, (0, 10]
  double risk = 0.6;       ///< (0, 1], as Bush::risk
  double open_m = 8.0;     ///< [m] of trail left unlined at each end (the start and the goal), >= 0
  /// Empty, or what is wrong, naming the field ("offset_m: must be in (0, 50] m").
  std::string Error() const;
};

/// The bushes of `border` along the polyline `trail` (at least two points): every spacing_m of
/// arc length from open_m to the length less open_m, one on each side at offset_m + radius_m from
/// the centre line, along the normal of the segment it lies on. A bush that would come closer than
/// that to another part of the line (the inside of a bend, a loop) is left out, so no bush is
/// nearer the centre line than offset_m. Deterministic; no random numbers.
/// @throws std::invalid_argument if border.Error() is not empty or the trail has under two points.
std::vector<Bush> BushesAlongTrail(const std::vector<Eigen::Vector2d>& trail, const TrailBorder& border);

/// Designed features added to a generated world (the scenarios of configs/scenarios/): the
/// random background of the type stays (scaled by object_density), the explicit objects are
/// placed as given. The defaults change nothing: GenerateWorld gives the same world as without.
struct WorldFeatures {
  double object_density = 1.0;                  ///< scales every random object count; 0: none
  Eigen::Vector2d side_slope{0.0, 0.0};         ///< plane gradient (dz/dx, dz/dy) added to the elevation [-]
  std::vector<Tree> trees;
  std::vector<Bush> bushes;
  std::vector<Ditch> ditches;
  std::vector<Hill> hills;                      ///< added in step 1, with side_slope
  std::vector<MudPatch> mud;
  std::vector<ObjectCluster> groves, thickets;
  std::vector<Eigen::Vector2d> trail;           ///< replaces the generated trail when non-empty
  std::vector<Corridor> corridors;
  bool empty() const;
};

struct WorldOptions {
  uint64_t seed = 0;
  WorldType type = WorldType::kDesert;
  double size_m = 200.0;       ///< square side [m]
  double resolution_m = 0.25;  ///< cell size [m]
  WorldFeatures features;
  /// False with a reason (naming the feature: "features.trees[2]: outside the map") otherwise.
  bool IsValid(std::string* error) const;
};

/// Generation constants shared by the generator, the loader and their tests.
inline constexpr double kWorldSpeedLimit = vehicle::geometry::kSpeedLimit;  ///< [m/s] max_speed in the open (the vehicle limiter)
inline constexpr double kStartClearRadius = 10.0;  ///< [m] no tree, bush, ditch, pond or mud this close to (0, 0)
inline constexpr double kTrailHalfWidth = 2.0;     ///< [m] `trail` falls from 1 (within 0.5 m) to 0 here
inline constexpr double kMaxDitchWidth = 3.0;      ///< [m]
inline constexpr double kMaxDitchDepth = 1.5;      ///< [m]
inline constexpr double kMaxWaterDepth = 0.3;      ///< [m] ponds are shallow
inline constexpr int kWorldFormatVersion = 1;      ///< world.yaml format_version
inline constexpr std::string_view kWorldFrameId = "world";
inline constexpr std::string_view kWorldMapFile = "map.bdmap";
inline constexpr std::string_view kWorldYamlFile = "world.yaml";
inline constexpr std::string_view kWorldPreviewFile = "preview.png";

/// The layers every world map has, in the order they are stored. LoadWorld requires all of them,
/// complete (no NaN).
std::span<const std::string_view> RequiredWorldLayers();

/// A generated world. `map` holds at least the layers elevation, normal_vectors_x/y/z, slope,
/// roughness, terrain_class, friction, lethal, risk, trail, water, max_speed; centred at (0, 0).
struct World {
  WorldOptions options;
  terrain::GridMap map;
  std::vector<Tree> trees;
  std::vector<Bush> bushes;
  std::vector<Ditch> ditches;
  std::vector<Eigen::Vector2d> trail;  ///< trail centre-line polyline [m]
  /// Trail length [m] (sum of polyline segments).
  double TrailLength() const;
};

/// The world's base elevation at any point [m]: generation step 1 (hills, plane tilt, side-slope
/// bands, dunes, and the designed side slope and hills), before the small bumps, trail smoothing,
/// ditches and ponds, from the same streams as GenerateWorld (which evaluates it at every cell).
/// What a course generator checks a route against without generating the world.
class BaseElevation {
 public:
  /// `options` need not be valid beyond its type, seed, size and features.
  explicit BaseElevation(const WorldOptions& options);
  ~BaseElevation();
  BaseElevation(const BaseElevation&) = delete;
  BaseElevation& operator=(const BaseElevation&) = delete;
  double operator()(const Eigen::Vector2d& q) const;
  /// Slope angle [rad] at q: atan of the gradient's norm by central differences over +-h [m].
  double SlopeAt(const Eigen::Vector2d& q, double h = 0.5) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Deterministic: the same options give bit-identical worlds on the same build. Every random
/// number comes from a counter-based hash of (seed, stream, counter) mapped to doubles by integer
/// arithmetic (no std distributions, no std::random_device). docs/worlds.md describes each type.
/// @throws std::invalid_argument if !options.IsValid().
World GenerateWorld(const WorldOptions& options);

/// The bytes of DIR/world.yaml (fixed key order and formatting; doubles in their shortest
/// round-trip form). Deterministic.
std::string EncodeWorldYaml(const World& world);
/// The bytes of DIR/preview.png: 8-bit RGB, north (+y) up, east (+x) right, one pixel per cell or
/// the cell at the centre of each k x k block, k = ceil(cells / 1024). No text or time chunks,
/// fixed zlib level: deterministic. @throws std::runtime_error if libpng fails.
std::string EncodePreviewPng(const World& world);

/// Writes DIR/map.bdmap (terrain format), DIR/world.yaml (type, seed, size, objects, trail,
/// format version) and DIR/preview.png (top-down: hillshade, classes, trees, bushes, trail).
/// Byte-identical for identical worlds. Creates DIR.
void SaveWorld(const World& world, const std::string& dir);
/// Loads and validates a world directory; throws io::InputError naming the file and the problem
/// (missing/truncated/corrupt map or yaml, missing required layers, NaN elevation, objects
/// outside the map, unknown fields). preview.png is not read (it may be absent). The rules are
/// listed in docs/worlds.md.
World LoadWorld(const std::string& dir);

struct WorldSummary {
  double size_x_m, size_y_m, resolution_m;
  std::vector<std::string> layers;
  int trees, bushes, ditches;
  double trail_length_m;
  double elevation_min_m, elevation_max_m;
  // Additions beyond the basic counts.
  WorldType type = WorldType::kDesert;
  uint64_t seed = 0;
  int cells_x = 0, cells_y = 0;
  double max_slope_rad = 0.0;                          ///< largest `slope` [rad]
  double water_area_m2 = 0.0;                          ///< cells with water > 0 [m^2]
  std::array<double, kTerrainClassCount> class_fraction{};  ///< of all cells, by TerrainClass id
  std::string BriefReport() const;  ///< one line
  std::string Report() const;  ///< multi-line human-readable summary
};
WorldSummary Summarize(const World& world);

}  // namespace beliefdrive::sim
