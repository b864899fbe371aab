// Column mapping: how the columns of a CSV driving log become the canonical channels
// (learn/channels.h). A YAML file describes it (docs/datasets.md gives the schema); the project's
// own simulator logs have one built in (SimulatorColumnMapping, = configs/datasets/beliefdrive_sim.yaml).
//
// For each canonical channel a mapping says one of:
//   column:  read it from a CSV column, convert  canonical = to_canonical * (scale * raw + offset)
//            where to_canonical converts `unit` into the channel's canonical unit, or, with
//            `full_scale` (normalised channels only), canonical = (scale * raw + offset) / full_scale;
//            optionally unwrap it (angles), fill `default` when an `optional` column is missing;
//   derive:  compute it on the resampled grid: `derivative` (d/dt of another channel, central
//            differences) or `body_velocity_from_position` (v_x / v_y from d/dt of p_x, p_y and yaw);
//   absent:  the vehicle does not log it; filled with `default` if one is given, else reported
//            missing so that the consumer adapts (no rpm: the engine delay model is disabled).
// A channel the mapping does not mention is not loaded; a consumer that requires it gets an
// InputError naming the log and the channel.
#pragma once

#include <array>
#include <optional>
#include <string>
#include <vector>

#include "beliefdrive/io/csv.h"
#include "beliefdrive/learn_data/channels.h"

namespace beliefdrive::learn {

enum class SourceKind { kColumn, kDerivative, kBodyVelocityFromPosition, kAbsent };

/// Where one canonical channel comes from.
struct ChannelSource {
  SourceKind kind = SourceKind::kAbsent;
  std::string column;               ///< kColumn: CSV column name
  std::string unit;                 ///< unit of (scale * raw + offset), as written (the canonical unit when not given)
  double scale = 1.0;
  double offset = 0.0;
  std::optional<double> full_scale;  ///< normalised channels: the value (in `unit`) that maps to 1
  double to_canonical = 1.0;        ///< resolved factor from `unit` to the canonical unit (1 with full_scale)
  bool unwrap = false;              ///< remove 2*pi jumps (angle channels)
  bool optional = false;            ///< kColumn: a log without the column treats the channel as absent
  std::optional<double> default_value;  ///< kAbsent, or kColumn+optional when missing: constant fill
  ChannelId derivative_of = kChannelCount;  ///< kDerivative: the channel differentiated
  Interpolation interpolation = Interpolation::kLinear;
  std::string note;                 ///< free text from the mapping, for reports

  /// canonical value of a raw column value (kColumn; geodetic p_x/p_y give radians here).
  double Convert(double raw) const {
    const double v = scale * raw + offset;
    return full_scale ? v / *full_scale : v * to_canonical;
  }
};

/// The time base: a column (converted to seconds like a channel) or a fixed sample rate (then
/// t = row / sample_rate_hz and the log has no time column).
struct TimeSource {
  std::string column = "t";
  std::string unit = "s";
  double scale = 1.0;
  double offset = 0.0;
  double to_seconds = 1.0;              ///< resolved from unit
  std::optional<double> sample_rate_hz;
  double Convert(double raw) const { return (scale * raw + offset) * to_seconds; }
};

/// p_x/p_y columns hold local metric positions, or longitude/latitude (converted to a local ENU
/// frame through WGS-84 ECEF about `origin`, or about the log's first fix).
enum class PositionFrame { kLocal, kGeodetic };
/// v_x/v_y columns hold body-frame velocities, or world-frame east/north velocities (rotated into
/// the body frame with yaw after resampling).
enum class VelocityFrame { kBody, kWorld };

struct ColumnMapping {
  std::string source;        ///< file the mapping was read from, for messages
  std::string name;
  std::string description;
  char delimiter = ',';
  io::CsvHeader header = io::CsvHeader::kAuto;  ///< csv.header: auto, first_row or commented
  TimeSource time;
  PositionFrame position_frame = PositionFrame::kLocal;
  std::optional<std::array<double, 2>> geodetic_origin;  ///< (latitude, longitude) [deg]
  VelocityFrame velocity_frame = VelocityFrame::kBody;
  /// Indexed by ChannelId; nullopt: the mapping does not mention the channel.
  std::array<std::optional<ChannelSource>, kChannelCount> channels;

  const ChannelSource* Find(ChannelId c) const {
    const auto& s = channels[static_cast<size_t>(c)];
    return s ? &*s : nullptr;
  }
  /// The CSV columns the mapping reads (time first, no duplicates).
  std::vector<std::string> Columns() const;
  /// Checks the cross-channel rules (derivative sources, frames, units). The parser calls it.
  bool IsValid(std::string* error) const;
  /// One line per mentioned channel: "v_x <- column 'speed' [km/h] x0.277778" etc.
  std::string Summary() const;
};

/// Parses a mapping from YAML text; `source` names it in errors.
/// @throws io::InputError "<source>: <key path>: <problem>" for invalid YAML, an unknown key (at
///         any level), an unknown channel or unit, a wrong type, a unit that does not convert to
///         the channel's dimension, or a broken cross-channel rule.
ColumnMapping ParseColumnMapping(const std::string& yaml_text, const std::string& source);
/// Same, from a file. @throws io::InputError also when the file cannot be read.
ColumnMapping LoadColumnMapping(const std::string& path);
/// The mapping of the project's own simulator logs (docs/dataset-format.md); identical to
/// configs/datasets/beliefdrive_sim.yaml (a test holds them equal).
const ColumnMapping& SimulatorColumnMapping();
/// Its YAML text.
const char* SimulatorColumnMappingYaml();

}  // namespace beliefdrive::learn
