#include "beliefdrive/learn_data/column_mapping.h"

#include <cmath>
#include <numbers>
#include <optional>
#include <stdexcept>
#include <string>

#include <fmt/format.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/yaml.h"
#include "beliefdrive/vehicle/geometry.h"

namespace beliefdrive::learn {
namespace {

using D = Dimension;
using I = Interpolation;
constexpr double kDeg = std::numbers::pi / 180.0;

std::string Lower(std::string_view s) {
  std::string out(s);
  for (char& ch : out)
    if (ch >= 'A' && ch <= 'Z') ch = static_cast<char>(ch - 'A' + 'a');
  return out;
}

struct UnitEntry {
  const char* name;  // canonical spelling
  std::vector<const char*> aliases;
  D dimension;
  double to_si;
};

const std::vector<UnitEntry>& UnitTable() {
  static const std::vector<UnitEntry> t = {
      {"s", {"sec", "second", "seconds"}, D::kTime, 1.0},
      {"ms", {"millisecond", "milliseconds"}, D::kTime, 1e-3},
      {"us", {"µs", "usec", "microsecond", "microseconds"}, D::kTime, 1e-6},
      {"ns", {"nanosecond", "nanoseconds"}, D::kTime, 1e-9},
      {"min", {"minute", "minutes"}, D::kTime, 60.0},
      {"h", {"hour", "hours"}, D::kTime, 3600.0},
      {"m", {"meter", "meters", "metre", "metres"}, D::kLength, 1.0},
      {"cm", {}, D::kLength, 1e-2},
      {"mm", {}, D::kLength, 1e-3},
      {"km", {}, D::kLength, 1e3},
      {"ft", {"feet", "foot"}, D::kLength, 0.3048},
      {"rad", {"radian", "radians"}, D::kAngle, 1.0},
      {"deg", {"degree", "degrees", "°"}, D::kAngle, kDeg},
      {"m/s", {"mps", "m s-1"}, D::kVelocity, 1.0},
      {"km/h", {"kph", "kmh", "km/hr", "kmph"}, D::kVelocity, 1.0 / 3.6},
      {"mph", {"mi/h"}, D::kVelocity, 0.44704},
      {"kn", {"kt", "knot", "knots"}, D::kVelocity, 1852.0 / 3600.0},
      {"ft/s", {"fps"}, D::kVelocity, 0.3048},
      {"rad/s", {"rad s-1"}, D::kAngularVelocity, 1.0},
      {"deg/s", {"dps", "°/s"}, D::kAngularVelocity, kDeg},
      {"RPM", {"rev/min", "1/min", "r/min"}, D::kAngularVelocity, 2.0 * std::numbers::pi / 60.0},
      {"rev/s", {"rps"}, D::kAngularVelocity, 2.0 * std::numbers::pi},
      {"1", {"-", "none", "ratio", "fraction", "unitless"}, D::kDimensionless, 1.0},
      {"percent", {"%", "pct"}, D::kDimensionless, 0.01},
      {"Pa", {"pascal"}, D::kPressure, 1.0},
      {"kPa", {}, D::kPressure, 1e3},
      {"MPa", {}, D::kPressure, 1e6},
      {"bar", {}, D::kPressure, 1e5},
      {"mbar", {}, D::kPressure, 1e2},
      {"psi", {}, D::kPressure, 6894.757293168361},
      {"id", {"class", "category"}, D::kCategory, 1.0},
  };
  return t;
}

const char* DimensionName(D d) {
  switch (d) {
    case D::kTime: return "time";
    case D::kLength: return "length";
    case D::kAngle: return "angle";
    case D::kVelocity: return "velocity";
    case D::kAngularVelocity: return "angular velocity";
    case D::kDimensionless: return "dimensionless";
    case D::kPressure: return "pressure";
    case D::kCategory: return "category";
  }
  return "?";
}

const char* InterpolationName(I i) {
  switch (i) {
    case I::kLinear: return "linear";
    case I::kPrevious: return "previous";
    case I::kNearest: return "nearest";
  }
  return "?";
}

// ---- reading a mapping (io/yaml.h: every error names the file, the line and the key path) ----

// Resolves `unit` (empty: the channel's canonical unit) of a channel into its conversion factor.
// unit_at / full_scale_at locate errors (the key when written, else the channel).
void ResolveUnit(const io::YamlNode& unit_at, const io::YamlNode& full_scale_at, ChannelId c, bool geodetic,
                 ChannelSource& s) {
  const ChannelInfo& info = Info(c);
  if (s.unit.empty()) s.unit = (geodetic && (c == kChPx || c == kChPy)) ? "deg" : info.unit;
  const auto u = FindUnit(s.unit);
  if (!u) unit_at.Fail(fmt::format("unknown unit '{}' (known: {})", s.unit, KnownUnits()));
  if (s.full_scale) {
    if (info.dimension != D::kDimensionless)
      full_scale_at.Fail(fmt::format("full_scale normalises a dimensionless channel; {} is in {}", info.name, info.unit));
    s.to_canonical = 1.0;
    return;
  }
  if (geodetic && (c == kChPx || c == kChPy)) {
    if (u->dimension != D::kAngle)
      unit_at.Fail(fmt::format("with frames.position: geodetic, {} is a {} and needs an angle unit (deg or rad), not '{}'",
                               c == kChPx ? "longitude" : "latitude", c == kChPx ? "longitude" : "latitude", s.unit));
    s.to_canonical = u->to_si;  // radians
    return;
  }
  const auto canon = FindUnit(info.unit);
  const bool category_ok = info.dimension == D::kCategory && u->dimension == D::kDimensionless && u->to_si == 1.0;
  if (u->dimension != info.dimension && !category_ok) {
    std::string hint;
    if (info.dimension == D::kDimensionless) hint = " (give full_scale to normalise it)";
    unit_at.Fail(fmt::format("unit '{}' ({}) does not convert to {} [{}] ({}){}", s.unit, DimensionName(u->dimension),
                             info.name, info.unit, DimensionName(info.dimension), hint));
  }
  s.to_canonical = category_ok ? 1.0 : u->to_si / canon->to_si;
}

ChannelSource ParseChannel(const io::YamlNode& node, ChannelId c, bool geodetic) {
  io::YamlMap n = node.Map();
  n.CheckKeys({"column", "unit", "scale", "offset", "full_scale", "unwrap", "optional", "default", "absent", "derive",
               "of", "interpolation", "note"});
  ChannelSource s;
  s.interpolation = Info(c).interpolation;
  const std::optional<io::YamlNode> column = n.Find("column"), absent_key = n.Find("absent"), derive = n.Find("derive");
  const bool absent = absent_key && absent_key->Bool();
  if (absent_key && !absent) absent_key->Fail("write `absent: true` or leave the key out");
  if (column.has_value() + absent + derive.has_value() != 1)
    node.Fail("give exactly one of `column: NAME`, `derive: ...` or `absent: true`");
  auto forbid = [&](std::initializer_list<std::string_view> keys, const char* why) {
    for (std::string_view k : keys)
      if (const auto v = n.Find(k)) v->Fail(why);
  };
  n.Get("note", s.note);
  if (const auto v = n.Find("default")) s.default_value = v->Number();
  if (const auto v = n.Find("interpolation"))
    s.interpolation = v->Enum<I>({{"linear", I::kLinear}, {"previous", I::kPrevious}, {"nearest", I::kNearest}});
  if (absent) {
    s.kind = SourceKind::kAbsent;
    forbid({"unit", "scale", "offset", "full_scale", "unwrap", "optional", "of", "interpolation"},
           "not allowed for an absent channel (only default and note)");
    return s;
  }
  if (derive) {
    forbid({"unit", "scale", "offset", "full_scale", "unwrap", "optional", "default", "interpolation"},
           "not allowed for a derived channel (only of and note)");
    const std::string how = derive->String();
    if (how == "derivative") {
      s.kind = SourceKind::kDerivative;
      const auto of_key = n.Find("of");
      if (!of_key) node.Fail("derive: derivative needs `of: CHANNEL`");
      const std::string of = of_key->String();
      const auto oc = FindChannel(of);
      if (!oc) of_key->Fail(fmt::format("unknown channel '{}'", of));
      s.derivative_of = *oc;
    } else if (how == "body_velocity_from_position") {
      s.kind = SourceKind::kBodyVelocityFromPosition;
      forbid({"of"}, "body_velocity_from_position takes no `of`");
      if (c != kChVx && c != kChVy) derive->Fail("body_velocity_from_position is for v_x and v_y only");
    } else {
      derive->Fail(fmt::format("'{}': expected derivative or body_velocity_from_position", how));
    }
    return s;
  }
  s.kind = SourceKind::kColumn;
  forbid({"of"}, "`of` belongs to derive: derivative");
  s.column = column->String();
  if (s.column.empty()) column->Fail("empty column name");
  const std::optional<io::YamlNode> unit = n.Find("unit"), full_scale = n.Find("full_scale");
  if (unit) s.unit = unit->String();
  if (const auto v = n.Find("scale")) {
    s.scale = v->Number();
    if (s.scale == 0.0) v->Fail("scale must not be 0");
  }
  n.Get("offset", s.offset);
  if (full_scale) {
    s.full_scale = full_scale->Number();
    if (*s.full_scale == 0.0) full_scale->Fail("full_scale must not be 0");
  }
  n.Get("unwrap", s.unwrap);
  n.Get("optional", s.optional);
  if (s.default_value && !s.optional)
    n.Find("default")->Fail("default applies to absent channels or `optional: true` columns");
  ResolveUnit(unit ? *unit : node, full_scale ? *full_scale : node, c, geodetic, s);
  if (s.unwrap && Info(c).dimension != D::kAngle) n.Find("unwrap")->Fail("unwrap is for angle channels");
  return s;
}

// The simulator's mapping; @BRAKE_FULL_SCALE@ stands for vehicle::geometry::kBrakeFullScaleKpa
// (SimulatorColumnMappingYaml() substitutes it).
const char* kSimulatorYamlTemplate = R"(# Built-in copy of configs/datasets/beliefdrive_sim.yaml (a test holds them equal).
format: beliefdrive_column_mapping
version: 1
name: beliefdrive_sim
description: MuJoCo RZR plant logged at 50 Hz as the vehicle computer sees it
time: {column: t, unit: s}
channels:
  p_x: {column: p_x, unit: m}
  p_y: {column: p_y, unit: m}
  yaw: {column: yaw, unit: rad}
  v_x: {column: v_x, unit: m/s}
  v_y: {column: v_y, unit: m/s}
  yaw_rate: {column: yaw_rate, unit: rad/s}
  brake: {column: brake_pressure, unit: kPa, full_scale: @BRAKE_FULL_SCALE@, note: "CAN line pressure, @BRAKE_FULL_SCALE@ kPa = full brake"}
  rpm: {column: rpm, unit: RPM}
  steer: {column: steer_can, unit: deg}
  steer_rate: {derive: derivative, of: steer, note: "not logged: central differences of steer_can"}
  p_z: {column: p_z, unit: m}
  roll: {column: roll, unit: rad}
  pitch: {column: pitch, unit: rad}
  v_z: {column: v_z, unit: m/s}
  roll_rate: {column: roll_rate, unit: rad/s}
  pitch_rate: {column: pitch_rate, unit: rad/s}
  throttle: {column: throttle, unit: "1"}
  brake_cmd: {column: brake, unit: "1"}
  steer_cmd: {column: steering, unit: "1"}
  eta_x: {column: eta_x, unit: "1"}
  eta_y: {column: eta_y, unit: "1"}
  eta_z: {column: eta_z, unit: "1"}
  ground_z_fl: {column: ground_z_fl, unit: m}
  ground_z_fr: {column: ground_z_fr, unit: m}
  ground_z_rl: {column: ground_z_rl, unit: m}
  ground_z_rr: {column: ground_z_rr, unit: m}
  normal_fl_x: {column: normal_fl_x, unit: "1"}
  normal_fl_y: {column: normal_fl_y, unit: "1"}
  normal_fl_z: {column: normal_fl_z, unit: "1"}
  normal_fr_x: {column: normal_fr_x, unit: "1"}
  normal_fr_y: {column: normal_fr_y, unit: "1"}
  normal_fr_z: {column: normal_fr_z, unit: "1"}
  normal_rl_x: {column: normal_rl_x, unit: "1"}
  normal_rl_y: {column: normal_rl_y, unit: "1"}
  normal_rl_z: {column: normal_rl_z, unit: "1"}
  normal_rr_x: {column: normal_rr_x, unit: "1"}
  normal_rr_y: {column: normal_rr_y, unit: "1"}
  normal_rr_z: {column: normal_rr_z, unit: "1"}
  wheel_speed_fl: {column: wheel_speed_fl, unit: rad/s}
  wheel_speed_fr: {column: wheel_speed_fr, unit: rad/s}
  wheel_speed_rl: {column: wheel_speed_rl, unit: rad/s}
  wheel_speed_rr: {column: wheel_speed_rr, unit: rad/s}
  true_p_x: {column: true_p_x, unit: m}
  true_p_y: {column: true_p_y, unit: m}
  true_p_z: {column: true_p_z, unit: m}
  true_yaw: {column: true_yaw, unit: rad}
  true_roll: {column: true_roll, unit: rad}
  true_pitch: {column: true_pitch, unit: rad}
  true_v_x: {column: true_v_x, unit: m/s}
  true_v_y: {column: true_v_y, unit: m/s}
  true_yaw_rate: {column: true_yaw_rate, unit: rad/s}
  true_brake: {column: true_brake, unit: "1"}
  true_steer: {column: true_steer_can, unit: deg}
  true_rpm: {column: true_rpm, unit: RPM}
  terrain_class: {column: terrain_class, unit: id, interpolation: previous}
)";

}  // namespace

// ---- channel and unit tables ----

const std::array<ChannelInfo, kChannelCount>& ChannelTable() {
  static const std::array<ChannelInfo, kChannelCount> t = {{
      {"p_x", "m", D::kLength, I::kLinear, "world x (ENU east)"},
      {"p_y", "m", D::kLength, I::kLinear, "world y (north)"},
      {"yaw", "rad", D::kAngle, I::kLinear, "yaw, counter-clockwise from world x, continuous"},
      {"v_x", "m/s", D::kVelocity, I::kLinear, "body forward velocity"},
      {"v_y", "m/s", D::kVelocity, I::kLinear, "body lateral velocity, left positive"},
      {"yaw_rate", "rad/s", D::kAngularVelocity, I::kLinear, "yaw rate"},
      {"brake", "1", D::kDimensionless, I::kLinear, "brake line pressure, normalised [0, 1] (state)"},
      {"rpm", "RPM", D::kAngularVelocity, I::kLinear, "engine speed"},
      {"steer", "deg", D::kAngle, I::kLinear, "steering angle, CAN units (steering-wheel deg)"},
      {"steer_rate", "deg/s", D::kAngularVelocity, I::kLinear, "steering rate, CAN units"},
      {"p_z", "m", D::kLength, I::kLinear, "world z of the body reference point"},
      {"roll", "rad", D::kAngle, I::kLinear, "roll, left side up positive"},
      {"pitch", "rad", D::kAngle, I::kLinear, "pitch, nose down positive"},
      {"v_z", "m/s", D::kVelocity, I::kLinear, "world vertical velocity"},
      {"roll_rate", "rad/s", D::kAngularVelocity, I::kLinear, "roll rate"},
      {"pitch_rate", "rad/s", D::kAngularVelocity, I::kLinear, "pitch rate"},
      {"throttle", "1", D::kDimensionless, I::kLinear, "throttle command [0, 1]"},
      {"brake_cmd", "1", D::kDimensionless, I::kLinear, "brake command [0, 1]"},
      {"steer_cmd", "1", D::kDimensionless, I::kLinear, "steering command [-1, 1], positive left"},
      {"eta_x", "1", D::kDimensionless, I::kLinear, "ground normal averaged over the wheels, yaw frame, x"},
      {"eta_y", "1", D::kDimensionless, I::kLinear, "same, y"},
      {"eta_z", "1", D::kDimensionless, I::kLinear, "same, z"},
      {"ground_z_fl", "m", D::kLength, I::kLinear, "perceived elevation under the front-left wheel"},
      {"ground_z_fr", "m", D::kLength, I::kLinear, "same, front right"},
      {"ground_z_rl", "m", D::kLength, I::kLinear, "same, rear left"},
      {"ground_z_rr", "m", D::kLength, I::kLinear, "same, rear right"},
      {"normal_fl_x", "1", D::kDimensionless, I::kLinear, "ground normal under the front-left wheel, yaw frame, x"},
      {"normal_fl_y", "1", D::kDimensionless, I::kLinear, "same, y"},
      {"normal_fl_z", "1", D::kDimensionless, I::kLinear, "same, z"},
      {"normal_fr_x", "1", D::kDimensionless, I::kLinear, "front right, x"},
      {"normal_fr_y", "1", D::kDimensionless, I::kLinear, "front right, y"},
      {"normal_fr_z", "1", D::kDimensionless, I::kLinear, "front right, z"},
      {"normal_rl_x", "1", D::kDimensionless, I::kLinear, "rear left, x"},
      {"normal_rl_y", "1", D::kDimensionless, I::kLinear, "rear left, y"},
      {"normal_rl_z", "1", D::kDimensionless, I::kLinear, "rear left, z"},
      {"normal_rr_x", "1", D::kDimensionless, I::kLinear, "rear right, x"},
      {"normal_rr_y", "1", D::kDimensionless, I::kLinear, "rear right, y"},
      {"normal_rr_z", "1", D::kDimensionless, I::kLinear, "rear right, z"},
      {"wheel_speed_fl", "rad/s", D::kAngularVelocity, I::kLinear, "front-left wheel spin rate"},
      {"wheel_speed_fr", "rad/s", D::kAngularVelocity, I::kLinear, "front-right wheel spin rate"},
      {"wheel_speed_rl", "rad/s", D::kAngularVelocity, I::kLinear, "rear-left wheel spin rate"},
      {"wheel_speed_rr", "rad/s", D::kAngularVelocity, I::kLinear, "rear-right wheel spin rate"},
      {"true_p_x", "m", D::kLength, I::kLinear, "ground truth p_x"},
      {"true_p_y", "m", D::kLength, I::kLinear, "ground truth p_y"},
      {"true_p_z", "m", D::kLength, I::kLinear, "ground truth p_z"},
      {"true_yaw", "rad", D::kAngle, I::kLinear, "ground truth yaw"},
      {"true_roll", "rad", D::kAngle, I::kLinear, "ground truth roll"},
      {"true_pitch", "rad", D::kAngle, I::kLinear, "ground truth pitch"},
      {"true_v_x", "m/s", D::kVelocity, I::kLinear, "ground truth v_x"},
      {"true_v_y", "m/s", D::kVelocity, I::kLinear, "ground truth v_y"},
      {"true_yaw_rate", "rad/s", D::kAngularVelocity, I::kLinear, "ground truth yaw rate"},
      {"true_brake", "1", D::kDimensionless, I::kLinear, "ground truth normalised brake pressure"},
      {"true_steer", "deg", D::kAngle, I::kLinear, "ground truth steering, CAN units"},
      {"true_rpm", "RPM", D::kAngularVelocity, I::kLinear, "ground truth engine speed"},
      {"terrain_class", "id", D::kCategory, I::kPrevious, "terrain class under the vehicle centre"},
  }};
  return t;
}

std::optional<ChannelId> FindChannel(std::string_view name) {
  const auto& t = ChannelTable();
  for (size_t i = 0; i < t.size(); ++i)
    if (name == t[i].name) return static_cast<ChannelId>(i);
  return std::nullopt;
}

std::vector<ChannelId> ParseChannelList(std::string_view names) {
  std::vector<ChannelId> out;
  size_t pos = 0;
  while (pos <= names.size()) {
    size_t end = names.find(',', pos);
    if (end == std::string_view::npos) end = names.size();
    std::string_view item = names.substr(pos, end - pos);
    while (!item.empty() && item.front() == ' ') item.remove_prefix(1);
    while (!item.empty() && item.back() == ' ') item.remove_suffix(1);
    if (!item.empty()) {
      const auto c = FindChannel(item);
      if (!c) throw std::invalid_argument(fmt::format("unknown channel '{}'", item));
      out.push_back(*c);
    }
    pos = end + 1;
  }
  return out;
}

std::vector<ChannelId> ModelChannels() {
  std::vector<ChannelId> out;
  for (int i = 0; i < vehicle::kStateSize; ++i) out.push_back(static_cast<ChannelId>(i));
  for (ChannelId c : {kChThrottle, kChBrakeCmd, kChSteerCmd, kChEtaX, kChEtaY, kChEtaZ}) out.push_back(c);
  return out;
}

std::optional<Unit> FindUnit(std::string_view name) {
  const std::string key = Lower(name);
  for (const auto& e : UnitTable()) {
    if (Lower(e.name) == key) return Unit{e.name, e.dimension, e.to_si};
    for (const char* a : e.aliases)
      if (Lower(a) == key) return Unit{e.name, e.dimension, e.to_si};
  }
  return std::nullopt;
}

std::string KnownUnits() {
  std::string out;
  for (const auto& e : UnitTable()) out += (out.empty() ? "" : ", ") + std::string(e.name);
  return out;
}

// ---- the mapping ----

std::vector<std::string> ColumnMapping::Columns() const {
  std::vector<std::string> out;
  auto add = [&](const std::string& c) {
    for (const auto& o : out)
      if (o == c) return;
    out.push_back(c);
  };
  if (!time.sample_rate_hz) add(time.column);
  for (const auto& s : channels)
    if (s && s->kind == SourceKind::kColumn) add(s->column);
  return out;
}

bool ColumnMapping::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  auto is_column = [&](ChannelId c) {
    const ChannelSource* s = Find(c);
    return s && s->kind == SourceKind::kColumn;
  };
  if (time.sample_rate_hz) {
    if (!(*time.sample_rate_hz > 0.0) || !std::isfinite(*time.sample_rate_hz))
      return fail("time.sample_rate_hz must be > 0");
  } else if (time.column.empty()) {
    return fail("time needs a column or sample_rate_hz");
  }
  for (size_t i = 0; i < channels.size(); ++i) {
    const auto& s = channels[i];
    if (!s) continue;
    const char* cname = ChannelName(static_cast<ChannelId>(i));
    if (s->kind == SourceKind::kDerivative) {
      if (s->derivative_of == static_cast<ChannelId>(i)) return fail(fmt::format("{} cannot be the derivative of itself", cname));
      if (s->derivative_of >= kChannelCount || !is_column(s->derivative_of))
        return fail(fmt::format("{}: derivative of '{}', which is not mapped to a column", cname,
                                s->derivative_of < kChannelCount ? ChannelName(s->derivative_of) : "?"));
    }
    if (s->kind == SourceKind::kBodyVelocityFromPosition) {
      if (i != kChVx && i != kChVy) return fail(fmt::format("{}: body_velocity_from_position is for v_x and v_y only", cname));
      if (!is_column(kChPx) || !is_column(kChPy) || !is_column(kChYaw))
        return fail(fmt::format("{}: body_velocity_from_position needs p_x, p_y and yaw mapped to columns", cname));
    }
    if (s->full_scale && !(std::isfinite(*s->full_scale) && *s->full_scale != 0.0))
      return fail(fmt::format("{}: full_scale must be finite and non-zero", cname));
    if (s->kind == SourceKind::kColumn && s->column.empty()) return fail(fmt::format("{}: empty column name", cname));
  }
  if (velocity_frame == VelocityFrame::kWorld) {
    if (!is_column(kChVx) || !is_column(kChVy) || !is_column(kChYaw))
      return fail("frames.velocity: world needs v_x (east), v_y (north) and yaw mapped to columns");
    if (Find(kChVx)->optional || Find(kChVy)->optional)
      return fail("frames.velocity: world: v_x and v_y cannot be optional");
  }
  if (position_frame == PositionFrame::kGeodetic) {
    if (!is_column(kChPx) || !is_column(kChPy))
      return fail("frames.position: geodetic needs p_x (longitude) and p_y (latitude) mapped to columns");
    if (Find(kChPx)->optional || Find(kChPy)->optional)
      return fail("frames.position: geodetic: p_x and p_y cannot be optional");
    if (geodetic_origin && (std::abs((*geodetic_origin)[0]) > 90.0 || std::abs((*geodetic_origin)[1]) > 360.0))
      return fail("frames.origin: latitude must be in [-90, 90] and longitude in [-360, 360] deg");
  } else if (geodetic_origin) {
    return fail("frames.origin is for frames.position: geodetic");
  }
  return true;
}

std::string ColumnMapping::Summary() const {
  std::string out = fmt::format("column mapping '{}'", name);
  if (!description.empty()) out += ": " + description;
  out += "\n";
  if (delimiter != ',') out += fmt::format("  delimiter '{}'\n", delimiter == '\t' ? std::string("\\t") : std::string(1, delimiter));
  if (header == io::CsvHeader::kFirstRow) out += "  header: the first row\n";
  if (header == io::CsvHeader::kCommented) out += "  header: the last '#' comment line before the data\n";
  if (time.sample_rate_hz)
    out += fmt::format("  time <- sample rate {} Hz\n", *time.sample_rate_hz);
  else
    out += fmt::format("  time <- column '{}' [{}] x{} {:+} -> s x{}\n", time.column, time.unit, time.scale, time.offset,
                       time.to_seconds);
  if (position_frame == PositionFrame::kGeodetic) {
    out += "  positions: geodetic (p_x = longitude, p_y = latitude) -> local ENU";
    out += geodetic_origin ? fmt::format(" about ({}, {}) deg\n", (*geodetic_origin)[0], (*geodetic_origin)[1])
                           : std::string(" about each log's first fix\n");
  }
  if (velocity_frame == VelocityFrame::kWorld) out += "  velocities: world frame (v_x = east, v_y = north) -> body\n";
  for (size_t i = 0; i < channels.size(); ++i) {
    const auto& s = channels[i];
    if (!s) continue;
    const ChannelInfo& info = ChannelTable()[i];
    std::string line = fmt::format("  {} [{}] ", info.name, info.unit);
    switch (s->kind) {
      case SourceKind::kColumn:
        line += fmt::format("<- column '{}' [{}]", s->column, s->unit);
        if (s->scale != 1.0 || s->offset != 0.0) line += fmt::format(" x{} {:+}", s->scale, s->offset);
        if (s->full_scale) line += fmt::format(" / full scale {}", *s->full_scale);
        else if (s->to_canonical != 1.0) line += fmt::format(" -> x{}", s->to_canonical);
        if (s->unwrap) line += ", unwrapped";
        if (s->optional) line += ", optional";
        if (s->optional && s->default_value) line += fmt::format(" (default {})", *s->default_value);
        if (s->interpolation != info.interpolation) line += fmt::format(", {} interpolation", InterpolationName(s->interpolation));
        break;
      case SourceKind::kDerivative:
        line += fmt::format("<- d/dt {}", ChannelName(s->derivative_of));
        break;
      case SourceKind::kBodyVelocityFromPosition:
        line += "<- body velocity from d/dt (p_x, p_y) and yaw";
        break;
      case SourceKind::kAbsent:
        line += s->default_value ? fmt::format("absent, default {}", *s->default_value) : std::string("absent");
        break;
    }
    if (!s->note.empty()) line += " (" + s->note + ")";
    out += line + "\n";
  }
  return out;
}

namespace {

ColumnMapping ColumnMappingFromYaml(const io::YamlNode& document) {
  const std::string& source = document.source();
  if (!document.IsMap()) throw io::InputError(source, "", "expected a column mapping (a YAML mapping with `channels`)");
  io::YamlMap root = document.Map();
  root.CheckKeys({"format", "version", "name", "description", "csv", "time", "frames", "channels"});
  ColumnMapping m;
  m.source = source;
  if (const auto v = root.Find("format"); v && v->String() != "beliefdrive_column_mapping")
    v->Fail("expected beliefdrive_column_mapping");
  if (const auto v = root.Find("version"); v && v->Number() != 1.0) v->Fail("only version 1 is known");
  root.Get("name", m.name);
  root.Get("description", m.description);
  {
    io::YamlMap csv = root.Section("csv");
    csv.CheckKeys({"delimiter", "header"});
    if (const auto v = csv.Find("header")) {
      const std::string h = v->String();
      if (h == "auto") m.header = io::CsvHeader::kAuto;
      else if (h == "first_row") m.header = io::CsvHeader::kFirstRow;
      else if (h == "commented") m.header = io::CsvHeader::kCommented;
      else v->Fail(fmt::format("'{}': expected auto, first_row or commented", h));
    }
    if (const auto v = csv.Find("delimiter")) {
      const std::string d = v->String();
      if (d == "tab" || d == "\t") m.delimiter = '\t';
      else if (d.size() == 1 && d != "#" && d != "\"" && d != "\n") m.delimiter = d[0];
      else v->Fail(fmt::format("'{}': expected one character (or tab)", d));
    }
  }
  if (const auto time = root.Find("time")) {
    io::YamlMap t = time->Map();
    t.CheckKeys({"column", "unit", "scale", "offset", "sample_rate_hz"});
    if (const auto v = t.Find("sample_rate_hz")) {
      if (t.Has("column")) time->Fail("give either column or sample_rate_hz");
      m.time.sample_rate_hz = v->Number();
      if (!(*m.time.sample_rate_hz > 0.0)) v->Fail("must be > 0");
      m.time.column.clear();
    }
    t.Get("column", m.time.column);
    const auto unit = t.Find("unit");
    if (unit) m.time.unit = unit->String();
    if (const auto v = t.Find("scale")) {
      m.time.scale = v->Number();
      if (!(m.time.scale > 0.0)) v->Fail("must be > 0 (time must increase)");
    }
    t.Get("offset", m.time.offset);
    const auto u = FindUnit(m.time.unit);
    if (!u || u->dimension != D::kTime)
      (unit ? *unit : *time).Fail(fmt::format("'{}' is not a time unit (s, ms, us, ns, min, h)", m.time.unit));
    m.time.to_seconds = u->to_si;
  }
  {
    io::YamlMap f = root.Section("frames");
    f.CheckKeys({"position", "velocity", "origin"});
    if (const auto v = f.Find("position"))
      m.position_frame = v->Enum<PositionFrame>({{"local", PositionFrame::kLocal}, {"geodetic", PositionFrame::kGeodetic}});
    if (const auto v = f.Find("velocity"))
      m.velocity_frame = v->Enum<VelocityFrame>({{"body", VelocityFrame::kBody}, {"world", VelocityFrame::kWorld}});
    if (const auto origin = f.Find("origin")) {
      io::YamlMap o = origin->Map();
      o.CheckKeys({"latitude", "longitude"});
      if (!o.Has("latitude") || !o.Has("longitude")) origin->Fail("needs latitude and longitude [deg]");
      m.geodetic_origin = std::array<double, 2>{o.Require<double>("latitude"), o.Require<double>("longitude")};
    }
  }
  if (!root.Has("channels")) root.node().Fail("missing field 'channels': map at least one channel");
  io::YamlMap channels = root.Required("channels").Map();
  const bool geodetic = m.position_frame == PositionFrame::kGeodetic;
  for (const auto& [key, value] : channels.Entries()) {
    const auto c = FindChannel(key);
    if (!c) {
      std::string list;
      for (const auto& info : ChannelTable()) list += (list.empty() ? "" : ", ") + std::string(info.name);
      value.Fail(fmt::format("unknown channel (channels: {})", list));
    }
    m.channels[static_cast<size_t>(*c)] = ParseChannel(value, *c, geodetic);
  }
  std::string error;
  if (!m.IsValid(&error)) throw io::InputError(source, "", error);
  return m;
}

}  // namespace

ColumnMapping ParseColumnMapping(const std::string& yaml_text, const std::string& source) {
  return ColumnMappingFromYaml(io::ParseYaml(yaml_text, source));
}

ColumnMapping LoadColumnMapping(const std::string& path) { return ColumnMappingFromYaml(io::LoadYamlFile(path)); }

const char* SimulatorColumnMappingYaml() {
  static const std::string text = [] {
    std::string t = kSimulatorYamlTemplate;
    const std::string key = "@BRAKE_FULL_SCALE@", value = fmt::format("{}", vehicle::geometry::kBrakeFullScaleKpa);
    for (std::size_t at = t.find(key); at != std::string::npos; at = t.find(key, at)) t.replace(at, key.size(), value);
    return t;
  }();
  return text.c_str();
}

const ColumnMapping& SimulatorColumnMapping() {
  static const ColumnMapping m = ParseColumnMapping(SimulatorColumnMappingYaml(), "<built-in beliefdrive_sim mapping>");
  return m;
}

}  // namespace beliefdrive::learn
