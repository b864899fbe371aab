// Perception for the closed loop (DESIGN.md 1: "perception (local map, unknown space)"): the map
// the controller sees, built from the world as a lidar on the vehicle would see it.
//
// Each update (update_hz, from the pose of latency_s earlier, as a real pipeline delivers it):
//   - a local map of local_size_m x local_size_m centred on the vehicle, at the world's resolution;
//   - elevation and normals from the perceived world (sim::Sensors::PerceiveMap: the true
//     elevation plus a smooth error, normals of the smoothed result);
//   - the semantic layers lethal, risk, trail and max_speed copied from the world;
//   - unknown (NaN in every layer) beyond range_m of the sensor and, with occlusion, behind trees:
//     rays cast from the sensor over the lethal layer (rays_per_turn of them) stop at the first
//     lethal cell; what no ray reaches stays unknown. The tree's own cells are seen.
// Unknown space is lethal to the cost (control/rzr.h), as in the paper.
#pragma once

#include <cstdint>
#include <string>

#include <Eigen/Core>

#include "beliefdrive/sim/sensors.h"
#include "beliefdrive/sim/world.h"
#include "beliefdrive/terrain/grid_map.h"

namespace beliefdrive::drive {

struct PerceptionOptions {
  double range_m = 45.0;        ///< sensor range [m]
  double local_size_m = 100.0;  ///< side of the local map [m]
  double update_hz = 10.0;      ///< map updates per second
  double latency_s = 0.1;       ///< age of the pose a map is built from [s]
  bool occlusion = true;        ///< trees hide what is behind them
  int rays_per_turn = 2048;     ///< ray count of the occlusion sweep
  bool IsValid(std::string* error) const;  ///< fields named "perception.<field>"
};

class Perception {
 public:
  /// @param seed seeds the perceived elevation error (sim::Sensors::PerceiveMap).
  /// @throws std::invalid_argument for invalid options.
  Perception(const sim::World& world, const PerceptionOptions& options, const sim::SensorOptions& sensors,
             uint64_t seed);

  /// The local map seen from (x, y) [m, world frame]; the previous map is overwritten.
  const terrain::GridMap& Update(double x, double y);
  const terrain::GridMap& map() const { return local_; }
  /// Fraction of the last map's cells that are unknown.
  double unknown_fraction() const { return unknown_fraction_; }
  const PerceptionOptions& options() const { return options_; }

 private:
  const sim::World& world_;
  PerceptionOptions options_;
  terrain::GridMap perceived_;  ///< whole-world elevation and normals with the perception error
  terrain::GridMap local_;
  Eigen::Matrix<unsigned char, Eigen::Dynamic, Eigen::Dynamic> visible_;
  double unknown_fraction_ = 1.0;
};

}  // namespace beliefdrive::drive
