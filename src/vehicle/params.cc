#include "beliefdrive/vehicle/params.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <fmt/format.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/yaml.h"
#include "beliefdrive/vehicle/geometry.h"

namespace beliefdrive::vehicle {

Params<double> DefaultParams() {
  Params<double> p;
  // Geometry: DESIGN.md 4 (Polaris RZR S4 1000 with crew and sensors), vehicle/geometry.h.
  namespace g = geometry;
  p.mass = g::kMass;
  p.wheel_base = g::kWheelBase;
  p.cg_to_front = g::kCgToFront;
  p.cg_to_rear = g::kCgToRear;
  p.half_track = g::kHalfTrack;
  p.cg_height = g::kCgHeight;
  p.wheel_radius = g::kWheelRadius;
  p.gravity = 9.81;
  // Steering: full command = 360 steering-wheel degrees = 0.55 rad at the wheels. The linearised
  // second-order system has omega = sqrt(c0 |c2|) = 12 rad/s and damping ratio 0.8.
  p.steer_can_per_rad = g::kSteerCanPerRad;
  p.steer_command_can = g::kSteerCommandCan;
  p.steer_gamma_c0 = 0.01;
  p.steer_gamma_c1 = 0.0;
  p.steer_gamma_c2 = -14400.0;
  p.steer_damping = 19.2;
  // Brake: pressure rises at most 3/s, falls at most 5/s (the actuator is slower going up).
  p.brake_rise_c0 = 8.0;
  p.brake_rise_c1 = 0.0;
  p.brake_rise_c2 = -3.0;
  p.brake_fall_c0 = 6.0;
  p.brake_fall_c1 = 0.0;
  p.brake_fall_c2 = -5.0;
  // Engine: idle 1200 RPM, CVT raises RPM with speed.
  p.rpm_idle = 1200.0;
  p.rpm_max = 7000.0;
  p.rpm_throttle_gain = 4500.0;
  p.rpm_speed_gain = 150.0;
  p.rpm_time_constant = 0.25;
  // F_x: P(e) in kRPM times P(u_t) in N gives ~2.4 kN per axle at full throttle and 4 kRPM.
  p.engine_poly_c0 = 0.40;
  p.engine_poly_c1 = 0.35;
  p.engine_poly_c2 = -0.02;
  p.throttle_poly_c0 = 0.0;
  p.throttle_poly_c1 = 1400.0;
  p.throttle_poly_c2 = 200.0;
  // Full brake: 2 x 5700 N on 1450 kg, about 0.8 g.
  p.brake_poly_c0 = 0.0;
  p.brake_poly_c1 = 5000.0;
  p.brake_poly_c2 = 700.0;
  p.brake_stiffness = 1.5;
  p.rolling_coulomb = 120.0;
  p.rolling_speed_scale = 0.5;
  p.rolling_viscous = 15.0;
  // Tyres: peak |F_y| = 5200 N per axle (mu ~ 0.73), cornering stiffness c_B c_C c_D ~ 58 kN/rad.
  p.tire_b = 8.0;
  p.tire_c = 1.4;
  p.tire_d = -5200.0;
  p.slip_min_speed = 3.0;
  p.slip_arm_front = g::kCgToFront;
  p.slip_arm_rear = g::kCgToRear;
  // Yaw: psi-dot = F_r = c_r v delta~ / L - c_rd psi-dot_prev; c_r = 1, c_rd = 0 is the kinematic
  // yaw rate (the networks learn the deviation).
  p.yaw_gain = 1.0;
  p.yaw_damping = 0.0;
  p.drag_x = 0.012;
  p.drag_y = 0.05;
  p.gravity_x = -9.81;
  p.gravity_y = -9.81;
  // Suspension: heave 1.5 Hz, zeta 0.5; roll ~2 Hz; pitch ~1.3 Hz.
  p.spring_k = 32000.0;
  p.damper_c = 3400.0;
  p.sprung_mass = 362.0;
  p.roll_inertia = 110.0;
  p.pitch_inertia = 1065.0;
  return p;
}

int ParamCount() {
  Params<double> p = DefaultParams();
  int n = 0;
  ForEachParam(p, [&](std::string_view, double&) { ++n; });
  return n;
}

const std::vector<ParamBound>& ParamBounds() {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  static const std::vector<ParamBound> bounds = [] {
    std::vector<ParamBound> b;
    // Lengths, masses, inertias, time constants, speed scales: > 0.
    for (std::string_view name :
         {"mass", "wheel_base", "cg_to_front", "cg_to_rear", "half_track", "cg_height", "wheel_radius", "gravity",
          "steer_can_per_rad", "steer_command_can", "rpm_time_constant", "rolling_speed_scale", "slip_min_speed",
          "slip_arm_front", "slip_arm_rear", "sprung_mass", "roll_inertia", "pitch_inertia"})
      b.push_back({name, 0.0, kInf, true});
    b.push_back({"brake_stiffness", 1.0, kInf, false});  // below 1 the brake damper overshoots
    for (std::string_view name : {"spring_k", "damper_c", "steer_damping"}) b.push_back({name, 0.0, kInf, false});
    b.push_back({"yaw_damping", -1.0, 1.0, true});  // a stable yaw-rate recursion
    return b;
  }();
  return bounds;
}

const ParamBound* FindParamBound(std::string_view name) {
  for (const ParamBound& b : ParamBounds())
    if (b.name == name) return &b;
  return nullptr;
}

double ProjectIntoBound(const ParamBound& b, double v) {
  auto margin = [&](double end) { return b.strict ? 1e-3 * std::max(1.0, std::abs(end)) : 0.0; };
  const double lo = b.lo + (std::isinf(b.lo) ? 0.0 : margin(b.lo)), hi = b.hi - (std::isinf(b.hi) ? 0.0 : margin(b.hi));
  return std::clamp(v, lo, hi);
}

bool ParamsValid(const Params<double>& p, std::string* error) {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  Params<double> copy = p;
  std::string bad;
  ForEachParam(copy, [&](std::string_view name, double& v) {
    if (bad.empty() && !std::isfinite(v)) bad = fmt::format("{} is not finite", name);
  });
  if (!bad.empty()) return fail(bad);
  ForEachParam(copy, [&](std::string_view name, double& v) {
    const ParamBound* b = bad.empty() ? FindParamBound(name) : nullptr;
    if (b == nullptr) return;
    const bool below = b->strict ? !(v > b->lo) : !(v >= b->lo), above = b->strict ? !(v < b->hi) : !(v <= b->hi);
    if (!below && !above) return;
    if (std::isinf(b->hi)) bad = fmt::format("{} must be {} {} (got {})", name, b->strict ? ">" : ">=", b->lo, v);
    else bad = fmt::format("{} must lie in {}{}, {}{} (got {})", name, b->strict ? "(" : "[", b->lo, b->hi, b->strict ? ")" : "]", v);
  });
  if (!bad.empty()) return fail(bad);
  if (std::abs(p.cg_to_front + p.cg_to_rear - p.wheel_base) > 1e-3 * p.wheel_base)
    return fail(fmt::format("cg_to_front + cg_to_rear ({}) must equal wheel_base ({})",
                            p.cg_to_front + p.cg_to_rear, p.wheel_base));
  if (p.rpm_max <= p.rpm_idle) return fail("rpm_max must exceed rpm_idle");
  return true;
}

namespace {

Params<double> ParamsFromYaml(const io::YamlNode& document) {
  io::YamlMap root = document.Map();
  if (root.Contains("vehicle")) {  // the parameters may sit under a top-level `vehicle:` key
    io::YamlMap outer = root;
    root = outer.Required("vehicle").Map();
    outer.Finish();
  }
  Params<double> p = DefaultParams();
  ForEachParam(p, [&](std::string_view name, double& v) { root.Get(name, v); });
  root.Finish();
  std::string error;
  if (!ParamsValid(p, &error)) throw io::InputError(document.source(), "", error);
  return p;
}

}  // namespace

Params<double> ParseParamsYaml(const std::string& text, const std::string& source) {
  return ParamsFromYaml(io::ParseYaml(text, source));
}

Params<double> LoadParamsYaml(const std::string& path) { return ParamsFromYaml(io::LoadYamlFile(path)); }

std::string ParamsToYaml(const Params<double>& p) {
  Params<double> copy = p;
  std::string out = "# beliefdrive vehicle parameters (docs/vehicle-model.md)\n";
  ForEachParam(copy, [&](std::string_view name, double& v) { out += fmt::format("{}: {}\n", name, v); });
  return out;
}

}  // namespace beliefdrive::vehicle
