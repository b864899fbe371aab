// Scenario files (configs/scenarios/*.yaml; docs/drive.md lists the fields).
#include <algorithm>
#include <cmath>
#include <functional>
#include <memory>
#include <stdexcept>
#include <utility>

#include <fmt/format.h>

#include "beliefdrive/drive/closed_loop.h"
#include "beliefdrive/io/yaml.h"
#include "beliefdrive/math/rng.h"

namespace beliefdrive::drive {
namespace {

Eigen::Vector2d Point(const io::YamlNode& node) {
  const std::vector<io::YamlNode> xy = node.Sequence(2);
  return {xy[0].Number(), xy[1].Number()};
}
// A [min, max] pair.
void Range(const io::YamlNode& node, double& lo, double& hi) {
  const std::vector<io::YamlNode> lh = node.Sequence(2);
  lo = lh[0].Number();
  hi = lh[1].Number();
}
std::vector<Eigen::Vector2d> Points(const io::YamlNode& node) {
  std::vector<Eigen::Vector2d> pts;
  for (const io::YamlNode& p : node.Sequence()) pts.push_back(Point(p));
  return pts;
}

// world: the designed features (sim::WorldFeatures); docs/drive.md lists them.
void ParseFeatures(io::YamlMap& w, sim::WorldFeatures& f) {
  w.Get("object_density", f.object_density);
  if (auto n = w.Find("side_slope")) f.side_slope = Point(*n);
  if (auto n = w.Find("trees"))
    for (const io::YamlNode& t : n->Sequence()) {
      io::YamlMap m = t.Map();
      sim::Tree tree{{m.Require<double>("x"), m.Require<double>("y")}, 0.3, 8.0};
      m.Get("radius", tree.radius);
      m.Get("height", tree.height);
      m.Finish();
      f.trees.push_back(tree);
    }
  if (auto n = w.Find("bushes"))
    for (const io::YamlNode& t : n->Sequence()) {
      io::YamlMap m = t.Map();
      sim::Bush bush{{m.Require<double>("x"), m.Require<double>("y")}, 1.0, 0.6};
      m.Get("radius", bush.radius);
      m.Get("risk", bush.risk);
      m.Finish();
      f.bushes.push_back(bush);
    }
  if (auto n = w.Find("ditches"))
    for (const io::YamlNode& t : n->Sequence()) {
      io::YamlMap m = t.Map();
      sim::Ditch ditch{Point(m.Required("start")), Point(m.Required("end")), 2.5, 1.0};
      m.Get("width", ditch.width);
      m.Get("depth", ditch.depth);
      m.Finish();
      f.ditches.push_back(ditch);
    }
  if (auto n = w.Find("hills"))
    for (const io::YamlNode& t : n->Sequence()) {
      io::YamlMap m = t.Map();
      f.hills.push_back({{m.Require<double>("x"), m.Require<double>("y")}, m.Require<double>("radius"), m.Require<double>("height")});
      m.Finish();
    }
  if (auto n = w.Find("mud"))
    for (const io::YamlNode& t : n->Sequence()) {
      io::YamlMap m = t.Map();
      f.mud.push_back({{m.Require<double>("x"), m.Require<double>("y")}, m.Require<double>("radius")});
      m.Finish();
    }
  for (const auto& [key, list] : {std::pair{"groves", &f.groves}, std::pair{"thickets", &f.thickets}})
    if (auto n = w.Find(key))
      for (const io::YamlNode& t : n->Sequence()) {
        io::YamlMap m = t.Map();
        list->push_back({{m.Require<double>("x"), m.Require<double>("y")}, m.Require<double>("radius"), m.Require<int>("count")});
        m.Finish();
      }
  if (auto n = w.Find("trail")) f.trail = Points(*n);
  // Bushes lining the designed trail (sim::BushesAlongTrail), added to the explicit bushes.
  if (auto n = w.Find("trail_border")) {
    io::YamlMap m = n->Map();
    sim::TrailBorder border;
    m.Get("offset_m", border.offset_m);
    m.Get("spacing_m", border.spacing_m);
    m.Get("radius_m", border.radius_m);
    m.Get("risk", border.risk);
    m.Get("open_m", border.open_m);
    m.Finish();
    if (f.trail.size() < 2) n->Fail("needs world.trail, the polyline it lines (at least two points)");
    if (const std::string why = border.Error(); !why.empty()) n->Fail(why);
    const std::vector<sim::Bush> lining = sim::BushesAlongTrail(f.trail, border);
    f.bushes.insert(f.bushes.end(), lining.begin(), lining.end());
  }
  if (auto n = w.Find("corridors"))
    for (const io::YamlNode& t : n->Sequence()) {
      io::YamlMap m = t.Map();
      sim::Corridor c;
      c.points = Points(m.Required("points"));
      m.Get("half_width_m", c.half_width_m);
      m.Finish();
      f.corridors.push_back(std::move(c));
    }
}

double SegmentDistance(const Eigen::Vector2d& q, const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double t = len2 > 0.0 ? std::clamp((q - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return (q - (a + t * ab)).norm();
}

// The gates of a drawn route (ProceduralCourse::Gates) into the world's features, each with a zone
// `gateK` (K = 1, 2, ...) of 8 m radius at its centre. `points`: the start and the waypoints;
// `half`: the half side of the square the barriers stay in [m].
void AddGates(const ProceduralCourse::Gates& g, const std::vector<Eigen::Vector2d>& points, double half, math::Rng& rng,
              sim::WorldFeatures& features, std::vector<Zone>& zones) {
  // The narrow_gap scenario's sizes: 0.4 m trunks every 2.5 m, a 3 m by 1.5 m ditch, and a hill of
  // 12 m radius 7 m to the trunks' side, whose steepest slope (at radius / sqrt(3) = 6.9 m) is at the gap.
  constexpr double kTrunkRadius = 0.4, kTrunkSpacing = 2.5, kDitchWidth = 3.0, kDitchDepth = 1.5;
  constexpr double kHillOffset = 7.0, kHillRadius = 12.0;
  // [m] between a barrier and every other leg, so that a gate blocks only its own leg.
  constexpr double kOtherLegClearance = 6.0;
  constexpr int kTries = 8;  // placements per leg before the leg goes without a gate
  std::vector<Eigen::Vector2d> centres;
  for (std::size_t leg = 0; leg + 1 < points.size(); ++leg) {
    if (!rng.Bernoulli(g.leg_fraction)) continue;
    const Eigen::Vector2d a = points[leg], b = points[leg + 1];
    const Eigen::Vector2d dir = (b - a).normalized();
    const Eigen::Vector2d left(-dir.y(), dir.x());
    for (int attempt = 0; attempt < kTries; ++attempt) {
      const double along = rng.Uniform(0.35, 0.65);  // of the leg: 14 m or more from its ends
      const double gap = rng.Uniform(g.gap_min_m, g.gap_max_m);
      const double offset = rng.Uniform(-0.5, 0.5);         // [m] the gap's centre off the straight leg
      const double side = rng.Bernoulli(0.5) ? 1.0 : -1.0;  // trunks to the left (+1) or the right
      const double hill = rng.Uniform(g.hill_min_m, g.hill_max_m);
      const Eigen::Vector2d centre = a + along * (b - a) + offset * left;
      const Eigen::Vector2d out = side * left;  // from the gap towards the trunks
      const Eigen::Vector2d first_trunk = centre + (0.5 * gap + kTrunkRadius) * out;
      const Eigen::Vector2d ditch_start = centre - (0.5 * gap + 0.5 * kDitchWidth) * out;  // its bank at the gap
      bool clear = true;
      for (double d = 0.0; d <= g.barrier_m && clear; d += 1.0)
        for (const Eigen::Vector2d& q :
             {Eigen::Vector2d(first_trunk + d * out), Eigen::Vector2d(ditch_start - d * out)}) {
          if (std::abs(q.x()) > half || std::abs(q.y()) > half) clear = false;
          for (std::size_t other = 0; other + 1 < points.size(); ++other)
            if (other != leg &&
                SegmentDistance(q, points[other], points[other + 1]) < kOtherLegClearance + 0.5 * kDitchWidth)
              clear = false;
        }
      for (const Eigen::Vector2d& e : centres)
        if ((e - centre).norm() < 2.0 * (g.barrier_m + gap)) clear = false;
      if (!clear) continue;
      const int trunks = static_cast<int>(std::floor(g.barrier_m / kTrunkSpacing)) + 1;
      for (int k = 0; k < trunks; ++k)
        features.trees.push_back({first_trunk + (k * kTrunkSpacing) * out, kTrunkRadius, k % 2 == 0 ? 9.0 : 8.0});
      features.ditches.push_back({ditch_start, ditch_start - g.barrier_m * out, kDitchWidth, kDitchDepth});
      if (hill > 0.0) features.hills.push_back({centre + kHillOffset * out, kHillRadius, hill});
      centres.push_back(centre);
      zones.push_back({"gate" + std::to_string(centres.size()), centre, 8.0});
      break;
    }
  }
}

}  // namespace

bool Scenario::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error != nullptr) *error = m;
    return false;
  };
  if (waypoints.empty() && !procedural) return fail("waypoints: at least one waypoint is needed (or a procedural course)");
  if (!std::isfinite(keep_route_clear_m) || keep_route_clear_m < 0.0) return fail("world.keep_route_clear_m: must be finite and >= 0");
  for (std::size_t i = 0; i < zones.size(); ++i) {
    if (zones[i].name.empty()) return fail("zones[" + std::to_string(i) + "].name: must not be empty");
    if (!zones[i].center.allFinite()) return fail("zones[" + std::to_string(i) + "].center: must be finite");
    if (!std::isfinite(zones[i].radius_m) || zones[i].radius_m <= 0.0) return fail("zones[" + std::to_string(i) + "].radius_m: must be > 0");
  }
  if (procedural) {
    const ProceduralCourse& c = *procedural;
    if (c.types.empty()) return fail("procedural.types: at least one world type");
    if (c.waypoints < 1 || c.waypoints > 1000) return fail("procedural.waypoints: must be in [1, 1000]");
    if (!std::isfinite(c.leg_min_m) || !std::isfinite(c.leg_max_m) || c.leg_min_m <= 0.0 || c.leg_max_m < c.leg_min_m)
      return fail("procedural.leg_m: must be [min, max] with 0 < min <= max");
    if (!std::isfinite(c.max_turn_rad) || c.max_turn_rad < 0.0 || c.max_turn_rad > 3.15) return fail("procedural.max_turn_rad: must be in [0, pi]");
    if (!std::isfinite(c.max_slope_rad) || c.max_slope_rad < 0.0 || c.max_slope_rad >= 1.57)
      return fail("procedural.max_slope_rad: must be in [0, pi/2) (0: no check)");
    const ProceduralCourse::Gates& g = c.gates;
    if (!std::isfinite(g.leg_fraction) || g.leg_fraction < 0.0 || g.leg_fraction > 1.0)
      return fail("procedural.gates.leg_fraction: must be in [0, 1]");
    if (!std::isfinite(g.gap_min_m) || !std::isfinite(g.gap_max_m) || g.gap_min_m <= 0.0 || g.gap_max_m < g.gap_min_m ||
        g.gap_max_m > 20.0)
      return fail("procedural.gates.gap_m: must be [min, max] with 0 < min <= max <= 20 m");
    if (!std::isfinite(g.barrier_m) || g.barrier_m <= 0.0 || g.barrier_m > 100.0)
      return fail("procedural.gates.barrier_m: must be in (0, 100] m");
    if (!std::isfinite(g.hill_min_m) || !std::isfinite(g.hill_max_m) || g.hill_min_m < 0.0 ||
        g.hill_max_m < g.hill_min_m || g.hill_max_m > 10.0)
      return fail("procedural.gates.hill_m: must be [min, max] with 0 <= min <= max <= 10 m");
    if (!world_dir.empty()) return fail("procedural: generates its world; world_dir must not be set");
  }
  for (std::size_t i = 0; i < prediction_times_s.size(); ++i)
    if (!std::isfinite(prediction_times_s[i]) || prediction_times_s[i] < 0.0)
      return fail("report.prediction_times_s[" + std::to_string(i) + "]: must be finite and >= 0");
  if (!std::isfinite(close_call_m) || close_call_m <= 0.0 || close_call_m > 5.0)
    return fail("report.close_call_m: must be in (0, 5] m");
  if (!std::isfinite(limit_margin_mps) || limit_margin_mps <= 0.0 || limit_margin_mps > 5.0)
    return fail("report.limit_margin_mps: must be in (0, 5] m/s");
  for (std::size_t i = 0; i < waypoints.size(); ++i)
    if (!waypoints[i].allFinite()) return fail("waypoints[" + std::to_string(i) + "]: must be finite");
  if (!start.allFinite()) return fail("start: must be finite");
  if (!std::isfinite(acceptance_m) || acceptance_m <= 0.0) return fail("acceptance_m: must be finite and > 0");
  if (!std::isfinite(waypoint_noise_m) || waypoint_noise_m < 0.0) return fail("waypoint_noise_m: must be finite and >= 0");
  if (!std::isfinite(pass_radius_m) || pass_radius_m < 0.0 || (pass_radius_m > 0.0 && pass_radius_m < acceptance_m))
    return fail("pass_radius_m: must be 0 (off) or finite and >= acceptance_m");
  if (!std::isfinite(stall_skip_s) || stall_skip_s < 0.0) return fail("stall_skip_s: must be finite and >= 0");
  if (stall_skip_s > 0.0 && pass_radius_m <= 0.0) return fail("stall_skip_s: needs pass_radius_m > 0");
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
  ParseFeatures(w, s.world.features);
  w.Get("keep_route_clear_m", s.keep_route_clear_m);
  w.Finish();
  io::YamlMap st = top.Section("start");
  st.Get("x", s.start.x());
  st.Get("y", s.start.y());
  st.Get("yaw", s.start.z());
  st.Finish();
  // A procedural scenario draws its waypoints; others list them.
  if (auto wps = top.Find("waypoints"))
    for (const io::YamlNode& p : wps->Sequence()) s.waypoints.push_back(Point(p));
  top.Get("acceptance_m", s.acceptance_m);
  top.Get("waypoint_noise_m", s.waypoint_noise_m);
  top.Get("pass_radius_m", s.pass_radius_m);
  top.Get("stall_skip_s", s.stall_skip_s);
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
  if (auto zones = top.Find("zones"))
    for (const io::YamlNode& z : zones->Sequence()) {
      io::YamlMap m = z.Map();
      Zone zone;
      zone.name = m.Require<std::string>("name");
      zone.center = Point(m.Required("center"));
      m.Get("radius_m", zone.radius_m);
      m.Finish();
      s.zones.push_back(std::move(zone));
    }
  if (auto proc = top.Find("procedural")) {
    io::YamlMap m = proc->Map();
    ProceduralCourse c;
    if (auto types = m.Find("types")) {
      c.types.clear();
      for (const io::YamlNode& t : types->Sequence()) {
        try {
          c.types.push_back(sim::ParseWorldType(t.String()));
        } catch (const std::invalid_argument& e) {
          t.Fail(e.what());
        }
      }
    }
    m.Get("waypoints", c.waypoints);
    if (auto leg = m.Find("leg_m")) Range(*leg, c.leg_min_m, c.leg_max_m);
    m.Get("max_turn_rad", c.max_turn_rad);
    m.Get("max_slope_rad", c.max_slope_rad);
    if (auto gates = m.Find("gates")) {
      io::YamlMap gm = gates->Map();
      gm.Get("leg_fraction", c.gates.leg_fraction);
      if (auto gap = gm.Find("gap_m")) Range(*gap, c.gates.gap_min_m, c.gates.gap_max_m);
      gm.Get("barrier_m", c.gates.barrier_m);
      if (auto hill = gm.Find("hill_m")) Range(*hill, c.gates.hill_min_m, c.gates.hill_max_m);
      gm.Finish();
    }
    m.Finish();
    s.procedural = c;
  }
  io::YamlMap report = top.Section("report");
  if (auto times = report.Find("prediction_times_s")) {
    s.prediction_times_s.clear();
    for (const io::YamlNode& t : times->Sequence()) s.prediction_times_s.push_back(t.Number());
  }
  report.Get("close_call_m", s.close_call_m);
  report.Get("limit_margin_mps", s.limit_margin_mps);
  report.Finish();
  top.Finish();
  std::string error;
  if (!s.IsValid(&error)) throw io::InputError(source, "", error);
  return s;
}

Scenario ResolveScenario(const Scenario& in) {
  Scenario s = in;
  if (s.procedural) {
    // Streams of the scenario seed for the course (the loop's own streams are 1..4).
    enum : uint64_t {
      kCourseTypeStream = 21,
      kCourseWorldStream = 22,
      kCourseRouteStream = 23,
      kCourseGateStream = 24
    };
    const ProceduralCourse& c = *s.procedural;
    math::Rng type_rng(s.seed, kCourseTypeStream);
    s.world.type = c.types[static_cast<std::size_t>(type_rng.Int(0, static_cast<int>(c.types.size()) - 1))];
    s.world.seed = math::StreamSeed(s.seed, kCourseWorldStream);
    // Legs from the start, each turning at most max_turn_rad, kept a margin inside the world so
    // that the perceived map around each waypoint is in the world.
    math::Rng rng(s.seed, kCourseRouteStream);
    const math::Rng route_rng_start = rng;
    const double margin = std::min(20.0, 0.2 * s.world.size_m), half = 0.5 * s.world.size_m - margin;
    const auto inside = [&](const Eigen::Vector2d& v) { return std::abs(v.x()) <= half && std::abs(v.y()) <= half; };
    // Depth-first over the legs, kCandidates draws each, backtracking when a leg leaves no room for
    // the rest of the route: every turn stays within max_turn_rad (a walk that only looks at the
    // next leg runs into a corner of the world about every other seed and needs a hairpin there).
    constexpr int kCandidates = 12;
    constexpr int kMaxDraws = 20000;
    int draws = 0;
    // A leg is drivable if the world's base terrain along it is nowhere steeper than max_slope_rad
    // (side-slope bands and hills stay whatever the corridor clears; seed 3333 drew a last leg up
    // a hillside that stalled every controller, docs/closed-loop.md, known failure 8).
    constexpr double kSlopeBaseM = 1.5;  // [m] central differences over 3 m: the vehicle's wheelbase
    std::unique_ptr<sim::BaseElevation> base;
    if (c.max_slope_rad > 0.0) base = std::make_unique<sim::BaseElevation>(s.world);
    bool check_slope = base != nullptr;
    const auto drivable = [&](const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
      if (!check_slope) return true;
      const int n = std::max(1, static_cast<int>(std::ceil((b - a).norm())));
      for (int k = 0; k <= n; ++k)
        if (base->SlopeAt(a + (b - a) * (static_cast<double>(k) / n), kSlopeBaseM) > c.max_slope_rad) return false;
      return true;
    };
    std::vector<Eigen::Vector2d> route;
    const std::function<bool(const Eigen::Vector2d&, double)> extend = [&](const Eigen::Vector2d& from, double h0) {
      if (static_cast<int>(route.size()) == c.waypoints) return true;
      for (int i = 0; i < kCandidates && draws < kMaxDraws; ++i, ++draws) {
        const double h = h0 + rng.Uniform(-c.max_turn_rad, c.max_turn_rad);
        const double leg = rng.Uniform(c.leg_min_m, c.leg_max_m);
        const Eigen::Vector2d v = from + leg * Eigen::Vector2d(std::cos(h), std::sin(h));
        if (!inside(v) || !drivable(from, v)) continue;
        route.push_back(v);
        if (extend(v, h)) return true;
        route.pop_back();
      }
      return false;
    };
    bool found = extend(s.start.head<2>(), s.start.z());
    if (!found && check_slope) {
      // A world too steep for any such route (some ranch and sage worlds): the route as drawn
      // without the slope check, the same for the seed as before the check existed.
      check_slope = false;
      rng = route_rng_start;
      draws = 0;
      route.clear();
      found = extend(s.start.head<2>(), s.start.z());
    }
    if (!found)
      throw std::invalid_argument(fmt::format(
          "procedural: no route of {} legs of {}-{} m turning at most {} rad fits a {} m world (shorter legs, larger "
          "turns or a larger world)",
          c.waypoints, c.leg_min_m, c.leg_max_m, c.max_turn_rad, s.world.size_m));
    s.waypoints = std::move(route);
    // The course starts facing its first waypoint, along the corridor kept clear below: a start up
    // to max_turn_rad off the route sent the vehicle out of the corridor into the bushes of a sage
    // world (seed 303: it stopped 6 m off the route, boxed in; docs/closed-loop.md). The first
    // leg was drawn from the configured yaw, so every later turn keeps its limit.
    s.start.z() = std::atan2(s.waypoints.front().y() - s.start.y(), s.waypoints.front().x() - s.start.x());
    if (s.keep_route_clear_m == 0.0) s.keep_route_clear_m = 3.0;
    if (c.gates.leg_fraction > 0.0) {
      // Their own stream: a course without gates is the same course as before they existed.
      math::Rng gate_rng(s.seed, kCourseGateStream);
      std::vector<Eigen::Vector2d> points{s.start.head<2>()};
      points.insert(points.end(), s.waypoints.begin(), s.waypoints.end());
      AddGates(c.gates, points, half, gate_rng, s.world.features, s.zones);
    }
    s.name = s.name + "_" + sim::WorldTypeName(s.world.type) + "_seed" + std::to_string(s.seed);
  }
  if (s.keep_route_clear_m > 0.0 && s.world_dir.empty()) {
    sim::Corridor route;
    route.points.push_back(s.start.head<2>());
    route.points.insert(route.points.end(), s.waypoints.begin(), s.waypoints.end());
    route.half_width_m = s.keep_route_clear_m;
    s.world.features.corridors.push_back(std::move(route));
  }
  if (s.world_dir.empty()) {
    // Unknown space is lethal: a waypoint outside the world can never be reached.
    const double half = 0.5 * s.world.size_m;
    for (std::size_t k = 0; k < s.waypoints.size(); ++k)
      if (std::abs(s.waypoints[k].x()) >= half || std::abs(s.waypoints[k].y()) >= half)
        throw std::invalid_argument(fmt::format("waypoints[{}]: ({}, {}) lies outside the {} m world", k,
                                                s.waypoints[k].x(), s.waypoints[k].y(), s.world.size_m));
    if (std::abs(s.start.x()) >= half || std::abs(s.start.y()) >= half)
      throw std::invalid_argument(fmt::format("start: ({}, {}) lies outside the {} m world", s.start.x(), s.start.y(), s.world.size_m));
  }
  std::string error;
  if (!s.IsValid(&error)) throw std::invalid_argument(error);
  return s;
}

Scenario LoadScenario(const std::string& path) { return ParseScenario(io::LoadYamlFile(path), path); }

}  // namespace beliefdrive::drive
