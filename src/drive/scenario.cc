// Scenario files (configs/scenarios/*.yaml; docs/drive.md lists the fields).
#include <cmath>
#include <stdexcept>

#include "beliefdrive/drive/closed_loop.h"
#include "beliefdrive/io/yaml.h"

namespace beliefdrive::drive {

bool Scenario::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error != nullptr) *error = m;
    return false;
  };
  if (waypoints.empty()) return fail("waypoints: at least one waypoint is needed");
  for (std::size_t i = 0; i < waypoints.size(); ++i)
    if (!waypoints[i].allFinite()) return fail("waypoints[" + std::to_string(i) + "]: must be finite");
  if (!start.allFinite()) return fail("start: must be finite");
  if (!std::isfinite(acceptance_m) || acceptance_m <= 0.0) return fail("acceptance_m: must be finite and > 0");
  if (!std::isfinite(waypoint_noise_m) || waypoint_noise_m < 0.0) return fail("waypoint_noise_m: must be finite and >= 0");
  if (!std::isfinite(time_limit_s) || time_limit_s <= 0.0) return fail("time_limit_s: must be finite and > 0");
  if (!std::isfinite(control_hz) || control_hz <= 0.0 || control_hz > 50.0)
    return fail("control_hz: must be in (0, 50] (the 50 Hz state estimate)");
  if (!std::isfinite(fixed_compute_s) || fixed_compute_s < 0.0) return fail("fixed_compute_s: must be finite and >= 0");
  std::string sub;
  if (world_dir.empty() && !world.IsValid(&sub)) return fail("world." + sub);
  if (!perception.IsValid(error)) return false;
  if (!sensors.IsValid(&sub)) return fail("sensors: " + sub);
  return true;
}

Scenario ParseScenario(std::string_view text, const std::string& source) {
  return ParseScenario(io::ParseYaml(text, source), source);
}

Scenario ParseScenario(const io::YamlNode& root, const std::string& source) {
  io::YamlMap top = root.Map();
  Scenario s;
  top.Get("name", s.name);
  top.Get("seed", s.seed);
  if (auto n = top.Find("world_dir")) s.world_dir = n->String();
  io::YamlMap w = top.Section("world");
  if (auto n = w.Find("type")) {
    try {
      s.world.type = sim::ParseWorldType(n->String());
    } catch (const std::invalid_argument& e) {
      n->Fail(e.what());
    }
  }
  w.Get("seed", s.world.seed);
  w.Get("size_m", s.world.size_m);
  w.Get("resolution_m", s.world.resolution_m);
  w.Finish();
  io::YamlMap st = top.Section("start");
  st.Get("x", s.start.x());
  st.Get("y", s.start.y());
  st.Get("yaw", s.start.z());
  st.Finish();
  const io::YamlNode wps = top.Required("waypoints");
  for (const io::YamlNode& p : wps.Sequence()) {
    const std::vector<io::YamlNode> xy = p.Sequence(2);
    s.waypoints.emplace_back(xy[0].Number(), xy[1].Number());
  }
  top.Get("acceptance_m", s.acceptance_m);
  top.Get("waypoint_noise_m", s.waypoint_noise_m);
  top.Get("time_limit_s", s.time_limit_s);
  io::YamlMap loop = top.Section("loop");
  loop.Get("control_hz", s.control_hz);
  if (auto n = loop.Find("compute_time"))
    s.compute_time = n->Enum<ComputeTimeModel>({{"fixed", ComputeTimeModel::kFixed}, {"measured", ComputeTimeModel::kMeasured}});
  loop.Get("fixed_compute_s", s.fixed_compute_s);
  loop.Finish();
  io::YamlMap p = top.Section("perception");
  p.Get("range_m", s.perception.range_m);
  p.Get("local_size_m", s.perception.local_size_m);
  p.Get("update_hz", s.perception.update_hz);
  p.Get("latency_s", s.perception.latency_s);
  p.Get("occlusion", s.perception.occlusion);
  p.Get("rays_per_turn", s.perception.rays_per_turn);
  p.Finish();
  top.Finish();
  std::string error;
  if (!s.IsValid(&error)) throw io::InputError(source, "", error);
  return s;
}

Scenario LoadScenario(const std::string& path) { return ParseScenario(io::LoadYamlFile(path), path); }

}  // namespace beliefdrive::drive
