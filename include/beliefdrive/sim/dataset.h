// Driving datasets: episodes of the MuJoCo plant driven by the data-collection drivers in
// procedural (or given) worlds, logged as the vehicle computer sees them (docs/simulator.md,
// "Dataset format").
//
// Layout of DIR:
//   dataset.yaml                       index: seed, options, worlds, episodes, totals
//   episode_<w>_<s>_<k>.csv            one log per episode, 50 Hz, header = channel names,
//                                      a leading '# units:' comment line gives each unit
//   episode_<w>_<s>_<k>.yaml           sidecar: vehicle, world, seed, dt, channels with units,
//                                      termination (time_limit | crash | rollover | stuck |
//                                      simulation_failure), driver
// w = world index, s = stream within the world, k = episode within the stream.
#pragma once

#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "beliefdrive/sim/driver.h"
#include "beliefdrive/sim/plant.h"
#include "beliefdrive/sim/sensors.h"
#include "beliefdrive/sim/world.h"

namespace beliefdrive::sim {

struct GenerateOptions {
  int worlds = 2;                 ///< procedural worlds (ignored when world_dir is set: one world)
  double minutes = 3.0;           ///< total driving time over all worlds [min]
  uint64_t seed = 1;
  std::string out_dir;
  std::optional<std::string> world_dir;  ///< drive in this world instead of generated ones
  double world_size_m = 200.0;    ///< side of generated worlds [m]
  double world_resolution_m = 0.25;
  double episode_max_s = 90.0;    ///< an episode ends at this time limit (or on crash/rollover/stuck)
  /// A stuck vehicle (bogged in sand or mud, or hung on a slope): ground speed below
  /// stuck_speed_mps while the driver holds the throttle at stuck_throttle or more, for stuck_s.
  /// The episode then ends (termination `stuck`) and its log stops at the onset, as a test driver
  /// would stop and recover the vehicle: what follows is wheel spin in place, which no input of
  /// the model explains (docs/learning.md, "Coverage"). stuck_s = 0 never ends an episode so.
  double stuck_s = 3.0;
  double stuck_speed_mps = 1.0;
  double stuck_throttle = 0.2;
  int streams_per_world = 2;      ///< independent episode streams per world (fixed: output does not depend on threads)
  int threads = 2;                ///< worker threads
  PlantParams plant;
  SensorOptions sensors;
  bool IsValid(std::string* error) const;
};

/// The paper's environment mixture (desert 60, ranch 30, coastal sage 10, dunes 5, normalised),
/// drawn deterministically for world `index` of a dataset with `seed`.
WorldType MixtureWorldType(uint64_t seed, int index);

/// Channel names of the episode CSV, in column order, with their units.
struct Channel {
  const char* name;
  const char* unit;
  const char* description;
};
const std::vector<Channel>& DatasetChannels();

/// One CSV row in DatasetChannels() order: the measurement, the applied controls and the plant's
/// ground truth (the closed loop writes its log with it, so a run can be trained on).
std::vector<double> DatasetRow(const Measurement& m, const vehicle::Controls<double>& u, const PlantState& state);

struct EpisodeRecord {
  std::string file;        ///< CSV file name inside the dataset directory
  int world = 0, stream = 0, index = 0;
  uint64_t seed = 0;
  double duration_s = 0.0;
  std::string termination;  ///< time_limit | crash | rollover | stuck | simulation_failure
  std::string detail;       ///< event detail for crash/rollover/stuck
  double aggressiveness = 0.0;
};

struct DatasetSummary {
  std::vector<EpisodeRecord> episodes;
  double simulated_s = 0.0;
  double wall_s = 0.0;
  int crashes = 0, rollovers = 0, stuck = 0;
  double RealTimeFactor() const { return wall_s > 0.0 ? simulated_s / wall_s : 0.0; }
  std::string Report() const;
};

/// Progress: called from worker threads (serialised) with simulated seconds done and total.
using ProgressFn = std::function<void(double done_s, double total_s)>;

/// Generates the dataset. Deterministic for (options without threads): the same seed gives
/// byte-identical files whatever the number of threads.
/// @throws std::invalid_argument for invalid options; io::InputError for a bad world_dir.
DatasetSummary GenerateDataset(const GenerateOptions& options, const ProgressFn& progress = {});

}  // namespace beliefdrive::sim
