#include "beliefdrive/control/config.h"

#include <cmath>
#include <limits>

#include "beliefdrive/io/yaml.h"

namespace beliefdrive::control {
namespace {

void ReadVector(io::YamlMap& m, std::string_view key, std::vector<double>& out) {
  if (auto n = m.Find(key)) {
    out.clear();
    for (const io::YamlNode& e : n->Sequence()) out.push_back(e.Number());
  }
}

void ReadTerm(io::YamlMap& terms, std::string_view key, CostTerm& t) {
  if (!terms.Has(key)) return;
  io::YamlMap m = terms.Section(key);
  m.Get("weight", t.weight);
  m.Get("min", t.min);
  m.Get("max", t.max);
  m.Get("quadratic", t.quadratic);
  m.Get("above_max", t.above_max);
  m.Finish();
}

void ReadRamp(io::YamlMap& limits, std::string_view key, SpeedRamp& r) {
  if (!limits.Has(key)) return;
  io::YamlMap m = limits.Section(key);
  m.Get("angle_start", r.angle_start);
  m.Get("angle_end", r.angle_end);
  m.Get("speed_start", r.speed_start);
  m.Get("speed_end", r.speed_end);
  m.Finish();
}

}  // namespace

std::string_view DynamicsKindName(DynamicsKind kind) { return kind == DynamicsKind::kBelief ? "belief" : "bicycle"; }

bool ControllerConfig::IsValid(std::string* error) const {
  if (!mppi.IsValid(error)) return false;
  if (!cost.IsValid(error)) return false;
  if (!bicycle.IsValid(error)) return false;
  if (!recovery.IsValid(error)) return false;
  if (!bicycle_cost.IsValid(error)) return false;
  const std::pair<const char*, double> gains[] = {{"closed_loop.k_speed", closed_loop.k_speed},
                                                  {"closed_loop.k_lateral", closed_loop.k_lateral},
                                                  {"closed_loop.k_yaw", closed_loop.k_yaw}};
  for (const auto& [name, v] : gains)
    if (!std::isfinite(v) || v < 0.0) {
      if (error != nullptr) *error = std::string(name) + ": must be finite and >= 0";
      return false;
    }
  return true;
}

ControllerConfig ParseControllerConfig(std::string_view text, const std::string& source) {
  return ParseControllerConfig(io::ParseYaml(text, source), source);
}

ControllerConfig ParseControllerConfig(const io::YamlNode& root, const std::string& source) {
  ControllerConfig c;
  if (root.IsNull()) return c;
  io::YamlMap top = root.Map();
  if (auto n = top.Find("dynamics"))
    c.dynamics = n->Enum<DynamicsKind>({{"belief", DynamicsKind::kBelief}, {"bicycle", DynamicsKind::kBicycle}});

  io::YamlMap m = top.Section("mppi");
  m.Get("samples", c.mppi.samples);
  m.Get("horizon", c.mppi.horizon);
  m.Get("iterations", c.mppi.iterations);
  m.Get("lambda", c.mppi.lambda);
  m.Get("seed", c.mppi.seed);
  m.Get("threads", c.mppi.threads);
  m.Get("fused", c.mppi.fused);
  ReadVector(m, "initial_control", c.mppi.initial_control);
  if (auto n = m.Find("safe_stop_action")) {
    c.mppi.safe_stop_action.clear();
    for (const io::YamlNode& e : n->Sequence())
      c.mppi.safe_stop_action.push_back(e.IsScalar() && e.Scalar() == "hold" ? std::numeric_limits<double>::quiet_NaN()
                                                                             : e.Number());
  }
  m.Finish();

  io::YamlMap s = top.Section("sampling");
  SamplingOptions& so = c.mppi.sampling;
  if (auto n = s.Find("kind")) so.kind = n->Enum<NoiseKind>({{"colored", NoiseKind::kColored}, {"gaussian", NoiseKind::kGaussian}});
  ReadVector(s, "std_dev", so.std_dev);
  ReadVector(s, "exponent", so.exponent);
  ReadVector(s, "u_min", so.u_min);
  ReadVector(s, "u_max", so.u_max);
  s.Get("f_min", so.f_min);
  s.Get("remove_initial_offset", so.remove_initial_offset);
  s.Get("offset_decay", so.offset_decay);
  s.Get("zero_mean_fraction", so.zero_mean_fraction);
  if (auto n = s.Find("primitives")) {
    so.primitives.clear();
    for (const io::YamlNode& row : n->Sequence()) {
      std::vector<double> command;
      for (const io::YamlNode& v : row.Sequence()) command.push_back(v.Number());
      so.primitives.push_back(std::move(command));
    }
  }
  s.Get("primitive_fraction", so.primitive_fraction);
  s.Get("primitive_below_speed", so.primitive_below_speed);
  s.Finish();

  io::YamlMap sm = top.Section("smoothing");
  sm.Get("enabled", c.mppi.smoothing.enabled);
  sm.Get("window", c.mppi.smoothing.window);
  sm.Get("order", c.mppi.smoothing.order);
  sm.Finish();

  io::YamlMap cl = top.Section("closed_loop");
  cl.Get("enabled", c.closed_loop.enabled);
  cl.Get("k_speed", c.closed_loop.k_speed);
  cl.Get("k_lateral", c.closed_loop.k_lateral);
  cl.Get("k_yaw", c.closed_loop.k_yaw);
  cl.Finish();

  io::YamlMap rc = top.Section("recovery");
  rc.Get("enabled", c.recovery.enabled);
  rc.Get("window_s", c.recovery.window_s);
  rc.Get("min_progress_m", c.recovery.min_progress_m);
  rc.Get("duration_s", c.recovery.duration_s);
  rc.Get("reverse_allowance_mps", c.recovery.reverse_allowance_mps);
  rc.Get("mean_only", c.recovery.mean_only);
  rc.Finish();

  io::YamlMap co = top.Section("cost");
  RzrCostOptions& o = c.cost;
  {
    io::YamlMap r = co.Section("risk");
    if (auto n = r.Find("measure"))
      o.risk.measure = n->Enum<belief::RiskMeasure>({{"mean", belief::RiskMeasure::kMean},
                                                     {"max", belief::RiskMeasure::kMax},
                                                     {"min", belief::RiskMeasure::kMin},
                                                     {"median", belief::RiskMeasure::kMedian},
                                                     {"var", belief::RiskMeasure::kVaR},
                                                     {"cvar", belief::RiskMeasure::kCVaR},
                                                     {"cvar_exact", belief::RiskMeasure::kCVaRExact}});
    r.Get("alpha", o.risk.alpha);
    r.Finish();
  }
  co.Get("sigma_point_scale", o.sigma_points.sigma_point_scale);
  co.Get("unscented", o.unscented);
  {
    io::YamlMap h = co.Section("hazard_speed_rules");
    HazardSpeedRules& r = o.hazard_speed_rules;
    h.Get("enabled", r.enabled);
    h.Get("risk_threshold", r.risk_threshold);
    h.Get("near_m", r.near_m);
    h.Get("far_m", r.far_m);
    h.Get("near_speed", r.near_speed);
    h.Get("far_speed", r.far_speed);
    h.Get("density_radius_m", r.density_radius_m);
    h.Get("density_low", r.density_low);
    h.Get("density_high", r.density_high);
    h.Get("dense_speed", r.dense_speed);
    h.Finish();
  }
  co.Get("lethal_cost", o.lethal_cost);
  co.Get("lethal_margin_m", o.lethal_margin_m);
  co.Get("lethal_halo_m", o.lethal_halo_m);
  co.Get("lethal_halo_risk", o.lethal_halo_risk);
  co.Get("lethal_halo_speed_near", o.lethal_halo_speed_near);
  co.Get("lethal_halo_speed_far", o.lethal_halo_speed_far);
  co.Get("speed_scale_floor", o.speed_scale_floor);
  co.Get("mean_lethal_is_infinite", o.mean_lethal_is_infinite);
  co.Get("negative_speed_factor", o.negative_speed_factor);
  co.Get("reverse_allowance_mps", o.reverse_allowance_mps);
  co.Get("max_speed", o.max_speed);
  co.Get("slip_epsilon", o.slip_epsilon);
  co.Get("cost_to_go_weight", o.cost_to_go_weight);
  co.Get("terminal_stride", o.terminal_stride);
  co.Get("goal_time_weight", o.goal_time_weight);
  co.Get("wheel_query_ahead", o.wheel_query_ahead);
  io::YamlMap terms = co.Section("terms");
  ReadTerm(terms, "force_up", o.force_up);
  ReadTerm(terms, "force_front", o.force_front);
  ReadTerm(terms, "force_side", o.force_side);
  ReadTerm(terms, "accelerate", o.accelerate);
  ReadTerm(terms, "decelerate", o.decelerate);
  ReadTerm(terms, "body_risk", o.body_risk);
  ReadTerm(terms, "wheel_risk", o.wheel_risk);
  ReadTerm(terms, "speed", o.speed);
  ReadTerm(terms, "rollover", o.rollover);
  ReadTerm(terms, "slip", o.slip);
  ReadTerm(terms, "road_centering", o.road_centering);
  ReadTerm(terms, "trail_heading", o.trail_heading);
  terms.Finish();
  io::YamlMap limits = co.Section("speed_limits");
  ReadRamp(limits, "roll", o.roll_limit);
  ReadRamp(limits, "pitch_uphill", o.pitch_uphill_limit);
  ReadRamp(limits, "pitch_downhill", o.pitch_downhill_limit);
  limits.Finish();
  io::YamlMap ctg = co.Section("cost_to_go");
  ctg.Get("lattice_resolution", o.cost_to_go.lattice_resolution);
  ctg.Get("risk_weight", o.cost_to_go.risk_weight);
  ctg.Get("unknown_cost", o.cost_to_go.unknown_cost);
  ctg.Get("slope_weight", o.cost_to_go.slope_weight);
  ctg.Get("max_slope", o.cost_to_go.max_slope);
  ctg.Get("heading_weight", o.cost_to_go.heading_weight);
  ctg.Get("heading_tolerance", o.cost_to_go.heading_tolerance);
  ctg.Get("eight_connected", o.cost_to_go.eight_connected);
  ctg.Finish();
  io::YamlMap layers = co.Section("layers");
  layers.Get("body_lethal", o.body_lethal_layer);
  layers.Get("body_risk", o.body_risk_layer);
  layers.Get("wheel_lethal", o.wheel_lethal_layer);
  layers.Get("wheel_risk", o.wheel_risk_layer);
  layers.Get("max_speed", o.max_speed_layer);
  layers.Get("trail", o.trail_layer);
  layers.Get("trail_heading", o.trail_heading_layer);
  layers.Finish();
  co.Finish();

  io::YamlMap b = top.Section("bicycle");
  b.Get("wheel_base", c.bicycle.wheel_base);
  b.Get("max_accel", c.bicycle.max_accel);
  b.Get("max_decel", c.bicycle.max_decel);
  b.Get("drag", c.bicycle.drag);
  b.Get("max_steer", c.bicycle.max_steer);
  b.Get("max_speed", c.bicycle.max_speed);
  b.Get("dt", c.bicycle.dt);
  io::YamlMap bc = b.Section("cost");
  if (auto n = bc.Find("goal")) {
    const std::vector<io::YamlNode> g = n->Sequence(2);
    c.bicycle_cost.goal = {g[0].Number(), g[1].Number()};
  }
  bc.Get("target_speed", c.bicycle_cost.target_speed);
  bc.Get("speed_weight", c.bicycle_cost.speed_weight);
  bc.Get("steer_weight", c.bicycle_cost.steer_weight);
  bc.Get("lethal_cost", c.bicycle_cost.lethal_cost);
  bc.Get("goal_weight", c.bicycle_cost.goal_weight);
  bc.Finish();
  b.Finish();
  top.Finish();

  std::string error;
  if (!c.IsValid(&error)) throw io::InputError(source, "", error);
  return c;
}

ControllerConfig LoadControllerConfig(const std::string& path) { return ParseControllerConfig(io::LoadYamlFile(path), path); }

}  // namespace beliefdrive::control
