// The MuJoCo vehicle plant (docs/simulator.md, "The plant"). Layout of this file: MJCF generation,
// the actuator models that run outside MuJoCo (steering servo, engine/CVT/clutch, brakes,
// resistances), per-step friction, events, and the mapping to the 16-state.
#include "beliefdrive/sim/plant.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <fmt/format.h>
#include <mujoco/mujoco.h>

#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::sim {
namespace {

namespace layers = terrain::layers;
constexpr int kWheelCount = vehicle::kWheelCount;  // as int (no enum-float arithmetic)

constexpr double kPi = 3.14159265358979323846;
constexpr double kGravity = 9.81;                        // [m/s^2], as the MJCF <option>
constexpr double kRadPerSecToRpm = 60.0 / (2.0 * kPi);   // rad/s -> RPM
constexpr double kHfieldBase = 1.0;                      // height-field slab below its lowest point [m]
constexpr double kResetDrop = 0.02;                      // Reset places the tyres this far above ground [m]
constexpr double kRollingSmoothing = 0.5;                // rolling-resistance smoothing wheel speed [rad/s]
constexpr double kDragSmoothing = 0.5;                   // bush drag smoothing speed [m/s]
constexpr double kMinWheelSpeed = 1e-3;                  // CVT ratio guard [rad/s]
constexpr double kContactTimeConstantSteps = 2.5;       // contact solref time constant / physics_dt
constexpr int kPgsIterations = 30;                      // PlantParams::fast_solver
constexpr int kTreeSlots = 16;                           // tree cylinders in the model (nearest trees)
constexpr double kTreeReach = 6.0;                       // trees whose trunk surface is this close to the CG get a slot [m]
constexpr double kParkDepth = 1000.0;                    // unused tree slots sit this far below the ground [m]
constexpr double kSteerStopMargin = 0.1;                 // steering hinge hard stop beyond max_steer [rad]
constexpr std::array<const char*, kWheelCount> kWheelTag = {"fl", "fr", "rl", "rr"};

// Collision filtering: a pair collides iff (contype1 & conaffinity2) || (contype2 & conaffinity1).
// Static geoms (ground, trees) have contype 1, conaffinity 0; moving geoms (chassis, wheels)
// contype 0, conaffinity 1. So only moving-static pairs are tested: no wheel-chassis or
// wheel-wheel contacts, no tree-ground contacts.
constexpr int kStaticType = 1, kStaticAffinity = 0, kMovingType = 0, kMovingAffinity = 1;

struct ModelDeleter {
  void operator()(mjModel* m) const { mj_deleteModel(m); }
};
struct DataDeleter {
  void operator()(mjData* d) const { mj_deleteData(d); }
};
struct VfsDeleter {
  void operator()(mjVFS* v) const {
    mj_deleteVFS(v);
    delete v;
  }
};

// MuJoCo's default warning handler appends to MUJOCO_LOG.TXT in the working directory; the plant
// reads the warning counters in mjData instead (kSimulationFailure), so warnings are silenced.
void SilentWarning(const char* /*msg*/) {}

void InstallWarningHandler() {
  static std::once_flag once;
  std::call_once(once, [] { mju_user_warning = &SilentWarning; });
}

double Smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3.0 - 2.0 * x);
}

double WrapAngle(double a) { return std::remainder(a, 2.0 * kPi); }

std::string Num(double v) { return fmt::format("{:.9g}", v); }

// Wheel centre offsets from the CG in the chassis frame at design ride height [m].
std::array<Eigen::Vector3d, kWheelCount> WheelOffsets(const PlantParams& p) {
  const double rear = p.wheel_base - p.cg_to_front;
  const double z = -(p.cg_height - p.wheel_radius);
  return {Eigen::Vector3d(p.cg_to_front, p.half_track, z), Eigen::Vector3d(p.cg_to_front, -p.half_track, z),
          Eigen::Vector3d(-rear, p.half_track, z), Eigen::Vector3d(-rear, -p.half_track, z)};
}

bool IsFront(int w) { return w == vehicle::kFrontLeft || w == vehicle::kFrontRight; }

struct HfieldSpec {
  int nrow = 0, ncol = 0;        // MuJoCo rows along +y, columns along +x
  double radius_x = 0.0, radius_y = 0.0, elevation_z = 0.0;
  double z_min = 0.0;            // geom z: height of data value 0 [m]
  Eigen::Vector2d centre{0, 0};  // geom x, y [m]
};

// Height field from the map's elevation. Vertices sit at the grid cell centres, so the field
// spans (size - 1) * resolution and is centred at the map centre. grid_map index (i, j) has i
// towards -x and j towards -y from the +x,+y corner; MuJoCo's vertex (r, c) has r along +y from
// -y and c along +x from -x: c = sx - 1 - i, r = sy - 1 - j.
HfieldSpec MakeHfieldSpec(const terrain::GridMap& map) {
  if (!map.Has(layers::kElevation)) throw std::invalid_argument("Plant: the world map has no 'elevation' layer");
  const auto& e = map.Get(layers::kElevation);
  const int sx = map.size()(0), sy = map.size()(1);
  if (sx < 2 || sy < 2) {
    throw std::invalid_argument(fmt::format("Plant: the world map must be at least 2 x 2 cells, got {} x {}", sx, sy));
  }
  if (!e.allFinite()) throw std::invalid_argument("Plant: the world map's elevation holds NaN or Inf");
  HfieldSpec h;
  h.nrow = sy;
  h.ncol = sx;
  h.radius_x = 0.5 * (sx - 1) * map.resolution();
  h.radius_y = 0.5 * (sy - 1) * map.resolution();
  h.z_min = e.minCoeff();
  h.elevation_z = std::max(static_cast<double>(e.maxCoeff()) - h.z_min, 1e-3);
  h.centre = map.position();
  return h;
}

void FillHfield(const terrain::GridMap& map, const HfieldSpec& h, float* out) {
  const auto& e = map.Get(layers::kElevation);
  const int sx = h.ncol, sy = h.nrow;
  const double inv = 1.0 / h.elevation_z;
  for (int r = 0; r < sy; ++r) {
    const int j = sy - 1 - r;
    for (int c = 0; c < sx; ++c) {
      const int i = sx - 1 - c;
      out[static_cast<std::ptrdiff_t>(r) * sx + c] =
          static_cast<float>(std::clamp((static_cast<double>(e(i, j)) - h.z_min) * inv, 0.0, 1.0));
    }
  }
}

// Ground height for placing objects: bilinear, else the containing cell, else the lowest point.
double GroundHeight(const terrain::LayerSampler& elevation, double x, double y, double fallback) {
  const float v = elevation.Interpolate(x, y);
  if (std::isfinite(v)) return v;
  const float n = elevation.Nearest(x, y);
  return std::isfinite(n) ? n : fallback;
}

std::string BuildMjcf(const PlantParams& p, const HfieldSpec& h) {
  const double m_chassis = p.mass - kWheelCount * p.wheel_mass;
  // Chassis inertia: a 3 x 1.5 x 1 m box [kg m^2].
  const double ixx = m_chassis / 12.0 * (1.5 * 1.5 + 1.0 * 1.0);
  const double iyy = m_chassis / 12.0 * (3.0 * 3.0 + 1.0 * 1.0);
  const double izz = m_chassis / 12.0 * (3.0 * 3.0 + 1.5 * 1.5);
  // Wheel: a solid disc about its axle, a cylinder about the other axes.
  const double r = p.wheel_radius, w = p.wheel_width;
  const double i_spin = 0.5 * p.wheel_mass * r * r;
  const double i_other = p.wheel_mass * (3.0 * r * r + w * w) / 12.0;
  // Collision box 3 x 1.5 x 1 m, bottom chassis_clearance above the ground at rest.
  const double box_z = -p.cg_height + p.chassis_clearance + 0.5;
  const double rear = p.wheel_base - p.cg_to_front;

  std::string x;
  x.reserve(16384);
  x += "<mujoco model=\"beliefdrive_plant\">\n";
  x += "  <compiler autolimits=\"true\" angle=\"radian\"/>\n";
  // Elliptic friction cones: one friction circle per contact (MuJoCo's pyramid is an L1 diamond,
  // up to 29 % less grip diagonally to its axes). Newton (MuJoCo's default; its Cholesky updates
  // are ~8 % faster with the sparse Jacobian here) or PGS (faster with the dense one).
  x += fmt::format(
      "  <option timestep=\"{}\" integrator=\"Euler\" gravity=\"0 0 {}\" cone=\"elliptic\" jacobian=\"{}\" "
      "solver=\"{}\" iterations=\"{}\"/>\n",
      Num(p.physics_dt), Num(-kGravity), p.fast_solver ? "dense" : "sparse", p.fast_solver ? "PGS" : "Newton",
      p.fast_solver ? kPgsIterations : 100);
  x += "  <size nconmax=\"100\" njmax=\"400\"/>\n";
  // Stiff contacts (time constant 2.5 physics steps, impedance up to 0.999) so that a tyre does not
  // creep sideways under MuJoCo's soft friction: about 0.5 mm/s on a 30 deg side slope, against
  // 40 mm/s with MuJoCo's defaults (0.02 s, 0.9-0.95).
  x += fmt::format("  <default><geom solref=\"{} 1\" solimp=\"0.99 0.999 0.001\"/></default>\n",
                   Num(kContactTimeConstantSteps * p.physics_dt));
  x += "  <asset>\n";
  x += fmt::format("    <hfield name=\"terrain\" nrow=\"{}\" ncol=\"{}\" size=\"{} {} {} {}\"/>\n", h.nrow, h.ncol,
                   Num(h.radius_x), Num(h.radius_y), Num(h.elevation_z), Num(kHfieldBase));
  x += "  </asset>\n";
  x += "  <worldbody>\n";
  x += fmt::format(
      "    <geom name=\"ground\" type=\"hfield\" hfield=\"terrain\" pos=\"{} {} {}\" contype=\"{}\" "
      "conaffinity=\"{}\" condim=\"3\" friction=\"{} 0.005 0.0001\"/>\n",
      Num(h.centre.x()), Num(h.centre.y()), Num(h.z_min), kStaticType, kStaticAffinity, Num(p.ground_friction));
  // Tree slots: kTreeSlots static cylinders that Plant moves onto the trees nearest the vehicle
  // every control step (a geom per tree makes every MuJoCo step pay for all trees: 3000 trees cost
  // 70 % of the speed). Parked far below the ground until used.
  for (int k = 0; k < kTreeSlots; ++k) {
    x += fmt::format(
        "    <geom name=\"tree_slot{}\" type=\"cylinder\" size=\"0.1 0.1\" pos=\"{} {} {}\" contype=\"{}\" "
        "conaffinity=\"{}\" condim=\"3\" friction=\"{} 0.005 0.0001\"/>\n",
        k, Num(h.centre.x()), Num(h.centre.y()), Num(h.z_min - kParkDepth), kStaticType, kStaticAffinity,
        Num(p.ground_friction));
  }
  x += fmt::format("    <body name=\"chassis\" pos=\"{} {} {}\">\n", Num(h.centre.x()), Num(h.centre.y()),
                   Num(h.z_min + h.elevation_z + 2.0));
  x += "      <freejoint name=\"root\"/>\n";
  x += fmt::format("      <inertial pos=\"0 0 0\" mass=\"{}\" diaginertia=\"{} {} {}\"/>\n", Num(m_chassis), Num(ixx),
                   Num(iyy), Num(izz));
  x += fmt::format(
      "      <geom name=\"chassis\" type=\"box\" size=\"1.5 0.75 0.5\" pos=\"0 0 {}\" contype=\"{}\" "
      "conaffinity=\"{}\" condim=\"3\" friction=\"{} 0.005 0.0001\"/>\n",
      Num(box_z), kMovingType, kMovingAffinity, Num(p.chassis_friction));
  const auto offsets = WheelOffsets(p);
  for (int wh = 0; wh < kWheelCount; ++wh) {
    const Eigen::Vector3d& o = offsets[wh];
    // Static sprung load on this wheel: the spring preload puts the slide joint at 0 at rest.
    const double axle_share = IsFront(wh) ? rear / p.wheel_base : p.cg_to_front / p.wheel_base;
    const double preload = 0.5 * m_chassis * kGravity * axle_share;  // [N]
    const double springref = -preload / p.suspension_stiffness;
    x += fmt::format("      <body name=\"wheel_{}\" pos=\"{} {} {}\">\n", kWheelTag[wh], Num(o.x()), Num(o.y()),
                     Num(o.z()));
    x += fmt::format(
        "        <joint name=\"susp_{}\" type=\"slide\" axis=\"0 0 1\" range=\"{} {}\" stiffness=\"{}\" "
        "springref=\"{}\" damping=\"{}\"/>\n",
        kWheelTag[wh], Num(-p.suspension_travel), Num(p.suspension_travel), Num(p.suspension_stiffness),
        Num(springref), Num(p.suspension_damping));
    if (IsFront(wh)) {
      // The servo's damping is the joint's (integrated implicitly); its stiffness is applied per step.
      x += fmt::format("        <joint name=\"steer_{}\" type=\"hinge\" axis=\"0 0 1\" range=\"{} {}\" damping=\"{}\"/>\n",
                       kWheelTag[wh], Num(-p.max_steer_rad - kSteerStopMargin), Num(p.max_steer_rad + kSteerStopMargin),
                       Num(p.steer_kd));
    }
    // The brake is this joint's dry friction (frictionloss, set every step), as stiff as the contacts.
    x += fmt::format(
        "        <joint name=\"spin_{}\" type=\"hinge\" axis=\"0 1 0\" solreffriction=\"{} 1\" "
        "solimpfriction=\"0.99 0.999 0.001\"/>\n",
        kWheelTag[wh], Num(kContactTimeConstantSteps * p.physics_dt));
    x += fmt::format("        <inertial pos=\"0 0 0\" mass=\"{}\" diaginertia=\"{} {} {}\"/>\n", Num(p.wheel_mass),
                     Num(i_other), Num(i_spin), Num(i_other));
    // Cylinder axis (local z) turned onto the axle (y).
    x += fmt::format(
        "        <geom name=\"tyre_{}\" type=\"cylinder\" size=\"{} {}\" quat=\"0.70710678118654757 "
        "0.70710678118654757 0 0\" contype=\"{}\" conaffinity=\"{}\" condim=\"3\" friction=\"{} 0.005 0.0001\"/>\n",
        kWheelTag[wh], Num(r), Num(0.5 * w), kMovingType, kMovingAffinity, Num(p.default_friction));
    x += "      </body>\n";
  }
  x += "    </body>\n";
  x += "  </worldbody>\n";
  x += "</mujoco>\n";
  return x;
}

std::unique_ptr<mjModel, ModelDeleter> CompileMjcf(const std::string& xml) {
  std::unique_ptr<mjVFS, VfsDeleter> vfs(new mjVFS);
  mj_defaultVFS(vfs.get());
  const char* name = "beliefdrive_plant.xml";
  if (mj_makeEmptyFileVFS(vfs.get(), name, static_cast<int>(xml.size())) != 0) {
    throw std::runtime_error("Plant: could not create the MJCF file in MuJoCo's virtual file system");
  }
  const int idx = mj_findFileVFS(vfs.get(), name);
  std::memcpy(vfs->filedata[idx], xml.data(), xml.size());
  char error[1024] = {0};
  mjModel* m = mj_loadXML(name, vfs.get(), error, sizeof(error));
  if (m == nullptr) throw std::runtime_error(fmt::format("Plant: MuJoCo could not compile the MJCF: {}", error));
  return std::unique_ptr<mjModel, ModelDeleter>(m);
}

int RequireId(const mjModel* m, mjtObj type, const std::string& name) {
  const int id = mj_name2id(m, type, name.c_str());
  if (id < 0) throw std::logic_error("Plant: generated model lacks " + name);
  return id;
}

// A copy of the map with only the layers the plant reads (so the Plant does not reference the
// caller's World after construction).
terrain::GridMap CopyLayers(const terrain::GridMap& src) {
  terrain::GridMap out(src.frame_id(), src.position(), src.length(), src.resolution());
  for (std::string_view name : {layers::kElevation, layers::kFriction, layers::kTerrainClass, layers::kWater}) {
    if (src.Has(name)) out.Add(name, src.Get(name));
  }
  return out;
}

// Quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll).
std::array<double, 4> EulerToQuat(double roll, double pitch, double yaw) {
  const double cr = std::cos(0.5 * roll), sr = std::sin(0.5 * roll);
  const double cp = std::cos(0.5 * pitch), sp = std::sin(0.5 * pitch);
  const double cy = std::cos(0.5 * yaw), sy = std::sin(0.5 * yaw);
  return {cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
          cr * cp * sy - sr * sp * cy};
}

}  // namespace

const char* PlantEventName(PlantEvent e) {
  switch (e) {
    case PlantEvent::kNone: return "none";
    case PlantEvent::kCrash: return "crash";
    case PlantEvent::kRollover: return "rollover";
    case PlantEvent::kSimulationFailure: return "simulation_failure";
  }
  return "unknown";
}

bool PlantParams::IsValid(std::string* error) const {
  auto fail = [&](const std::string& msg) {
    if (error != nullptr) *error = "PlantParams: " + msg;
    return false;
  };
  const std::pair<const char*, double> all[] = {
      {"physics_dt", physics_dt}, {"control_dt", control_dt}, {"mass", mass}, {"wheel_base", wheel_base},
      {"half_track", half_track}, {"wheel_radius", wheel_radius}, {"cg_height", cg_height},
      {"cg_to_front", cg_to_front}, {"wheel_mass", wheel_mass}, {"wheel_width", wheel_width},
      {"chassis_clearance", chassis_clearance}, {"suspension_travel", suspension_travel},
      {"suspension_stiffness", suspension_stiffness}, {"suspension_damping", suspension_damping},
      {"max_steer_rad", max_steer_rad}, {"steer_rate_limit", steer_rate_limit}, {"steer_kp", steer_kp},
      {"steer_kd", steer_kd}, {"steer_can_per_rad", steer_can_per_rad}, {"rpm_idle", rpm_idle},
      {"rpm_max", rpm_max}, {"rpm_clutch", rpm_clutch}, {"clutch_band", clutch_band},
      {"rpm_full_throttle", rpm_full_throttle}, {"rpm_peak_torque", rpm_peak_torque},
      {"engine_time_constant", engine_time_constant}, {"max_engine_torque", max_engine_torque},
      {"cvt_ratio_low", cvt_ratio_low}, {"cvt_ratio_high", cvt_ratio_high}, {"engine_braking", engine_braking},
      {"speed_limit", speed_limit}, {"limiter_band", limiter_band}, {"brake_rise_rate", brake_rise_rate},
      {"brake_fall_rate", brake_fall_rate}, {"max_brake_torque", max_brake_torque},
      {"max_brake_pressure_kpa", max_brake_pressure_kpa}, {"rolling_resistance", rolling_resistance},
      {"aero_drag", aero_drag}, {"bush_drag", bush_drag}, {"water_drag", water_drag},
      {"ground_friction", ground_friction}, {"default_friction", default_friction},
      {"chassis_friction", chassis_friction}, {"rollover_tilt_rad", rollover_tilt_rad},
      {"settle_time", settle_time}, {"engine_inertia", engine_inertia}, {"driveline_inertia", driveline_inertia},
      {"rollover_roll_rad", rollover_roll_rad}, {"rollover_pitch_rad", rollover_pitch_rad},
      {"differential_coupling", differential_coupling}};
  for (const auto& [name, v] : all) {
    if (!std::isfinite(v)) return fail(fmt::format("{} must be finite, got {}", name, v));
  }
  const std::pair<const char*, double> positive[] = {
      {"physics_dt", physics_dt}, {"control_dt", control_dt}, {"mass", mass}, {"wheel_base", wheel_base},
      {"half_track", half_track}, {"wheel_radius", wheel_radius}, {"cg_height", cg_height},
      {"wheel_mass", wheel_mass}, {"wheel_width", wheel_width}, {"suspension_travel", suspension_travel},
      {"suspension_stiffness", suspension_stiffness}, {"max_steer_rad", max_steer_rad},
      {"steer_rate_limit", steer_rate_limit}, {"steer_kp", steer_kp}, {"steer_can_per_rad", steer_can_per_rad},
      {"rpm_idle", rpm_idle}, {"clutch_band", clutch_band}, {"engine_time_constant", engine_time_constant},
      {"max_engine_torque", max_engine_torque}, {"cvt_ratio_high", cvt_ratio_high}, {"speed_limit", speed_limit},
      {"limiter_band", limiter_band}, {"brake_rise_rate", brake_rise_rate}, {"brake_fall_rate", brake_fall_rate},
      {"max_brake_pressure_kpa", max_brake_pressure_kpa}, {"default_friction", default_friction},
      {"rollover_tilt_rad", rollover_tilt_rad}, {"rollover_roll_rad", rollover_roll_rad},
      {"rollover_pitch_rad", rollover_pitch_rad}};
  for (const auto& [name, v] : positive) {
    if (!(v > 0.0)) return fail(fmt::format("{} must be > 0, got {}", name, v));
  }
  const std::pair<const char*, double> non_negative[] = {
      {"suspension_damping", suspension_damping}, {"steer_kd", steer_kd}, {"engine_braking", engine_braking},
      {"max_brake_torque", max_brake_torque}, {"rolling_resistance", rolling_resistance}, {"aero_drag", aero_drag},
      {"bush_drag", bush_drag}, {"water_drag", water_drag}, {"ground_friction", ground_friction},
      {"chassis_friction", chassis_friction}, {"settle_time", settle_time}, {"chassis_clearance", chassis_clearance},
      {"engine_inertia", engine_inertia}, {"driveline_inertia", driveline_inertia},
      {"differential_coupling", differential_coupling}};
  for (const auto& [name, v] : non_negative) {
    if (v < 0.0) return fail(fmt::format("{} must be >= 0, got {}", name, v));
  }
  if (physics_dt > 0.01) return fail(fmt::format("physics_dt must be <= 0.01 s, got {}", physics_dt));
  const double ratio = control_dt / physics_dt;
  if (ratio < 1.0 - 1e-9 || std::abs(ratio - std::round(ratio)) > 1e-6) {
    return fail(fmt::format("control_dt ({}) must be a positive multiple of physics_dt ({})", control_dt, physics_dt));
  }
  if (!(cg_to_front > 0.0 && cg_to_front < wheel_base)) {
    return fail(fmt::format("cg_to_front must be in (0, wheel_base = {}), got {}", wheel_base, cg_to_front));
  }
  if (!(mass > kWheelCount * wheel_mass)) {
    return fail(fmt::format("mass ({}) must exceed 4 * wheel_mass ({})", mass, kWheelCount * wheel_mass));
  }
  if (!(wheel_radius < cg_height)) return fail("wheel_radius must be below cg_height");
  if (!(rpm_idle < rpm_clutch && rpm_clutch < rpm_max)) {
    return fail(fmt::format("need rpm_idle < rpm_clutch < rpm_max, got {} {} {}", rpm_idle, rpm_clutch, rpm_max));
  }
  if (!(rpm_full_throttle > rpm_clutch && rpm_full_throttle <= rpm_max)) {
    return fail("rpm_full_throttle must be in (rpm_clutch, rpm_max]");
  }
  if (cvt_ratio_high > cvt_ratio_low) return fail("cvt_ratio_high must be <= cvt_ratio_low");
  return true;
}

struct Plant::Impl {
  PlantParams p;
  terrain::GridMap map;
  std::vector<Bush> bushes;
  std::string xml;
  std::unique_ptr<mjModel, ModelDeleter> m;
  std::unique_ptr<mjData, DataDeleter> d;
  std::optional<terrain::LayerSampler> elevation, friction, terrain_class, water;
  double z_min = 0.0;
  int substeps = 10;

  // MuJoCo ids and addresses.
  int chassis_body = -1;
  // Trees: the world's list, each trunk's base height, a bucket grid over the trunk centres, and
  // which tree each MuJoCo slot geom (tree_slot_geom0 + k) holds (-1: parked).
  std::vector<Tree> trees;
  std::vector<double> tree_base;
  double tree_cell = 1.0;
  Eigen::Vector2d tree_grid_origin{0, 0};
  int tree_grid_nx = 0, tree_grid_ny = 0;
  std::vector<std::vector<int>> tree_grid;
  int tree_slot_geom0 = 0;
  std::array<int, kTreeSlots> slot_tree{};
  std::vector<std::pair<double, int>> tree_candidates;  // scratch
  std::array<int, kWheelCount> wheel_body{}, wheel_geom{}, spin_dof{};
  std::array<int, 2> steer_qpos{}, steer_dof{};

  // Actuator states outside MuJoCo.
  double brake = 0.0;          // normalised pressure [0, 1]
  double rpm = 0.0;            // [RPM]
  double steer_ref = 0.0;      // rate-limited wheel-angle reference [rad]
  double steer_ref_rate = 0.0; // [rad/s]
  double bush_factor = 0.0;    // 1 while the chassis centre is over a bush
  double water_depth = 0.0;    // [m] under the chassis centre
  std::array<double, kWheelCount> load{};       // normal force in the last physics step [N]
  std::array<double, kWheelCount> load_sum{};   // sum over the current control step's physics steps
  std::array<double, kWheelCount> load_mean{};  // mean over the last control step [N]
  std::array<double, kWheelCount> mu{};         // tyre friction set in the last physics step

  // Bookkeeping.
  long steps = 0;
  int bad_qacc_seen = 0;
  double yaw_unwrapped = 0.0;
  Eigen::Vector3d v_cg_prev{0, 0, 0};
  PlantEvent event = PlantEvent::kNone;
  std::string event_detail;
  PlantState state;

  Impl(const World& world, const PlantParams& params) : p(params), map(CopyLayers(world.map)), bushes(world.bushes) {
    std::string err;
    if (!p.IsValid(&err)) throw std::invalid_argument(err);
    InstallWarningHandler();
    for (std::size_t k = 0; k < world.trees.size(); ++k) {
      const Tree& t = world.trees[k];
      if (!t.position.allFinite() || !(t.radius > 0.0) || !(t.height > 0.0) || !std::isfinite(t.radius) ||
          !std::isfinite(t.height)) {
        throw std::invalid_argument(fmt::format("Plant: tree {} at ({}, {}) needs a finite position and a positive "
                                                "radius and height, got radius {} height {}",
                                                k, t.position.x(), t.position.y(), t.radius, t.height));
      }
    }
    const HfieldSpec h = MakeHfieldSpec(map);
    z_min = h.z_min;
    elevation.emplace(map.Sampler(layers::kElevation));
    if (map.Has(layers::kFriction)) friction.emplace(map.Sampler(layers::kFriction));
    if (map.Has(layers::kTerrainClass)) terrain_class.emplace(map.Sampler(layers::kTerrainClass));
    if (map.Has(layers::kWater)) water.emplace(map.Sampler(layers::kWater));
    substeps = static_cast<int>(std::lround(p.control_dt / p.physics_dt));

    xml = BuildMjcf(p, h);
    m = CompileMjcf(xml);
    const int hf = RequireId(m.get(), mjOBJ_HFIELD, "terrain");
    FillHfield(map, h, m->hfield_data + m->hfield_adr[hf]);
    d.reset(mj_makeData(m.get()));
    if (!d) throw std::runtime_error("Plant: MuJoCo could not allocate mjData");

    chassis_body = RequireId(m.get(), mjOBJ_BODY, "chassis");
    tree_slot_geom0 = RequireId(m.get(), mjOBJ_GEOM, "tree_slot0");
    BuildTreeIndex(world.trees);
    for (int w = 0; w < kWheelCount; ++w) {
      const std::string tag = kWheelTag[w];
      wheel_body[w] = RequireId(m.get(), mjOBJ_BODY, "wheel_" + tag);
      wheel_geom[w] = RequireId(m.get(), mjOBJ_GEOM, "tyre_" + tag);
      spin_dof[w] = m->jnt_dofadr[RequireId(m.get(), mjOBJ_JOINT, "spin_" + tag)];
      if (IsFront(w)) {
        const int steer = RequireId(m.get(), mjOBJ_JOINT, "steer_" + tag);
        steer_qpos[w] = m->jnt_qposadr[steer];
        steer_dof[w] = m->jnt_dofadr[steer];
      }
    }
    Reset(map.position().x(), map.position().y(), 0.0);
  }

  // Buckets the trunk centres on a grid of cells kTreeReach + the largest radius wide, so that the
  // 3 x 3 cells around the vehicle hold every tree that can get a slot.
  void BuildTreeIndex(const std::vector<Tree>& world_trees) {
    trees = world_trees;
    tree_base.resize(trees.size());
    double max_radius = 0.0;
    Eigen::Vector2d lo(std::numeric_limits<double>::max(), std::numeric_limits<double>::max());
    Eigen::Vector2d hi = -lo;
    for (std::size_t k = 0; k < trees.size(); ++k) {
      tree_base[k] = GroundHeight(*elevation, trees[k].position.x(), trees[k].position.y(), z_min) - 0.5;
      max_radius = std::max(max_radius, trees[k].radius);
      lo = lo.cwiseMin(trees[k].position);
      hi = hi.cwiseMax(trees[k].position);
    }
    slot_tree.fill(-1);
    if (trees.empty()) return;
    tree_cell = kTreeReach + max_radius;
    tree_grid_origin = lo;
    tree_grid_nx = static_cast<int>((hi.x() - lo.x()) / tree_cell) + 1;
    tree_grid_ny = static_cast<int>((hi.y() - lo.y()) / tree_cell) + 1;
    tree_grid.assign(static_cast<std::size_t>(tree_grid_nx) * tree_grid_ny, {});
    for (std::size_t k = 0; k < trees.size(); ++k) {
      const int cx = static_cast<int>((trees[k].position.x() - lo.x()) / tree_cell);
      const int cy = static_cast<int>((trees[k].position.y() - lo.y()) / tree_cell);
      tree_grid[static_cast<std::size_t>(cy) * tree_grid_nx + cx].push_back(static_cast<int>(k));
    }
  }

  // Puts the (at most kTreeSlots) trees whose trunk surface is within kTreeReach of the CG into
  // the slot geoms, nearest first (ties by index), and parks the other slots.
  void UpdateTreeSlots() {
    tree_candidates.clear();
    if (!trees.empty()) {
      const Eigen::Vector2d c(d->xpos[3 * chassis_body], d->xpos[3 * chassis_body + 1]);
      const int cx = static_cast<int>(std::floor((c.x() - tree_grid_origin.x()) / tree_cell));
      const int cy = static_cast<int>(std::floor((c.y() - tree_grid_origin.y()) / tree_cell));
      for (int gy = std::max(cy - 1, 0); gy <= std::min(cy + 1, tree_grid_ny - 1); ++gy) {
        for (int gx = std::max(cx - 1, 0); gx <= std::min(cx + 1, tree_grid_nx - 1); ++gx) {
          for (int k : tree_grid[static_cast<std::size_t>(gy) * tree_grid_nx + gx]) {
            const double dist = (trees[k].position - c).norm() - trees[k].radius;
            if (dist < kTreeReach) tree_candidates.emplace_back(dist, k);
          }
        }
      }
      std::sort(tree_candidates.begin(), tree_candidates.end());
    }
    for (int slot = 0; slot < kTreeSlots; ++slot) {
      const int g = tree_slot_geom0 + slot;
      mjtNum* pos = m->geom_pos + 3 * g;
      mjtNum* size = m->geom_size + 3 * g;
      if (slot < static_cast<int>(tree_candidates.size())) {
        const int k = tree_candidates[slot].second;
        const Tree& t = trees[k];
        const double half = 0.5 * (t.height + 0.5);  // from 0.5 m below the ground at the trunk
        pos[0] = t.position.x();
        pos[1] = t.position.y();
        pos[2] = tree_base[k] + half;
        size[0] = t.radius;
        size[1] = half;
        m->geom_rbound[g] = std::hypot(t.radius, half);
        slot_tree[slot] = k;
      } else if (slot_tree[slot] >= 0) {
        pos[2] = z_min - kParkDepth;
        size[0] = size[1] = 0.1;
        m->geom_rbound[g] = std::hypot(0.1, 0.1);
        slot_tree[slot] = -1;
      }
    }
  }

  // Tyre-ground friction at (x, y): the friction layer, else TerrainFriction of the class, else
  // default_friction.
  double FrictionAt(double x, double y) const {
    if (friction) {
      const float v = friction->Nearest(x, y);
      if (std::isfinite(v) && v >= 0.0f) return v;
    }
    if (terrain_class) {
      const float c = terrain_class->Nearest(x, y);
      if (std::isfinite(c)) {
        const int id = std::clamp(static_cast<int>(std::lround(c)), 0, kTerrainClassCount - 1);
        return TerrainFriction(static_cast<TerrainClass>(id));
      }
    }
    return p.default_friction;
  }

  int ClassAt(double x, double y) const {
    if (!terrain_class) return static_cast<int>(TerrainClass::kDirt);
    const float c = terrain_class->Nearest(x, y);
    if (!std::isfinite(c)) return static_cast<int>(TerrainClass::kDirt);
    return std::clamp(static_cast<int>(std::lround(c)), 0, kTerrainClassCount - 1);
  }

  // Bush and water resistance under the chassis centre (updated once per control step).
  void UpdateResistances() {
    const double x = d->xpos[3 * chassis_body], y = d->xpos[3 * chassis_body + 1];
    bush_factor = 0.0;
    for (const Bush& b : bushes) {
      const double dx = x - b.position.x(), dy = y - b.position.y();
      if (dx * dx + dy * dy < b.radius * b.radius) {
        bush_factor = 1.0;
        break;
      }
    }
    water_depth = 0.0;
    if (water) {
      const float v = water->Nearest(x, y);
      if (std::isfinite(v) && v > 0.0f) water_depth = v;
    }
  }

  // One MuJoCo step with the actuator models evaluated on the current state.
  void PhysicsStep(double throttle, double brake_cmd, double steer_cmd) {
    const double dt = p.physics_dt;
    const mjtNum* qvel = d->qvel;

    // Steering: rate-limited reference, PD servo on each front steering hinge.
    const double target = steer_cmd * p.max_steer_rad;
    const double dref = std::clamp(target - steer_ref, -p.steer_rate_limit * dt, p.steer_rate_limit * dt);
    steer_ref += dref;
    steer_ref_rate = dref / dt;
    // PD servo: stiffness and the damper's feed-forward here, the damper itself (-kd q') is the
    // joint's damping (implicit in MuJoCo's Euler integrator, so kd can be large).
    for (int k = 0; k < 2; ++k) {
      const double q = d->qpos[steer_qpos[k]];
      d->qfrc_applied[steer_dof[k]] = p.steer_kp * (steer_ref - q) + p.steer_kd * steer_ref_rate;
    }

    // Brake pressure: rate-limited, rising slower than falling.
    brake += std::clamp(brake_cmd - brake, -p.brake_fall_rate * dt, p.brake_rise_rate * dt);

    // Engine, CVT and clutch.
    double omega = 0.0;  // mean wheel spin [rad/s]
    for (int w = 0; w < kWheelCount; ++w) omega += qvel[spin_dof[w]];
    omega /= kWheelCount;
    const double wheel_ground_speed = omega * p.wheel_radius;  // what the limiter sees [m/s]
    const double limiter = std::clamp((p.speed_limit - wheel_ground_speed) / p.limiter_band, 0.0, 1.0);
    const double u = throttle * limiter;
    // The CVT holds the engine at a throttle-set RPM while its ratio can; beyond the high
    // (overdrive) ratio the wheels drive the engine.
    const double rpm_cmd = p.rpm_idle + u * (p.rpm_full_throttle - p.rpm_idle);
    const double rpm_wheels = std::max(omega, 0.0) * p.cvt_ratio_high * kRadPerSecToRpm;
    const double rpm_target = std::min(std::max(rpm_cmd, rpm_wheels), p.rpm_max);
    rpm += (rpm_target - rpm) * std::min(dt / p.engine_time_constant, 1.0);
    // Torque curve: 1 at rpm_peak_torque, falling quadratically to 0.5 at idle; cut at rpm_max.
    const double span = std::max(p.rpm_peak_torque - p.rpm_idle, 1.0);
    const double shape = std::max(0.0, 1.0 - 0.5 * std::pow((rpm - p.rpm_peak_torque) / span, 2)) *
                         std::clamp((p.rpm_max - rpm) / 200.0, 0.0, 1.0);
    const double crank_torque =
        u * p.max_engine_torque * shape - (1.0 - u) * p.engine_braking * p.max_engine_torque;  // [N m]
    const double clutch = Smoothstep((rpm - p.rpm_clutch) / p.clutch_band);
    const double omega_engine = rpm / kRadPerSecToRpm;
    const double ratio = std::clamp(omega_engine / std::max(omega, kMinWheelSpeed), p.cvt_ratio_high, p.cvt_ratio_low);
    const double wheel_torque = clutch * ratio * crank_torque / kWheelCount;  // 4WD, equal split [N m]

    // Engine inertia reflected through the CVT (shared equally by the wheels) plus the
    // driveline's own: it keeps an unloaded wheel from spinning up freely under full torque.
    const double armature = p.driveline_inertia + clutch * p.engine_inertia * ratio * ratio / kWheelCount;
    for (int w = 0; w < kWheelCount; ++w) {
      m->dof_armature[spin_dof[w]] = armature;
      const double om = qvel[spin_dof[w]];
      const double rolling = p.rolling_resistance * load_mean[w] * p.wheel_radius * std::tanh(om / kRollingSmoothing);
      // Limited-slip coupling: torque moves from a wheel spinning faster than the mean to the others.
      const double coupling = -p.differential_coupling * (om - omega);
      d->qfrc_applied[spin_dof[w]] = wheel_torque + coupling - rolling;
      // Brake: MuJoCo's dry-friction constraint on the spin hinge, so it holds at rest.
      m->dof_frictionloss[spin_dof[w]] = brake * p.max_brake_torque;
      // Friction of the terrain under the wheel (MuJoCo uses the max of the pair; the ground is low).
      mu[w] = FrictionAt(d->xpos[3 * wheel_body[w]], d->xpos[3 * wheel_body[w] + 1]);
      m->geom_friction[3 * wheel_geom[w]] = mu[w];
    }

    // Aerodynamic, bush and water drag on the chassis (world frame, at the CG, horizontal).
    const double vx = qvel[0], vy = qvel[1];
    const double speed = std::hypot(vx, vy);
    double fx = -p.aero_drag * speed * vx - p.water_drag * water_depth * vx;
    double fy = -p.aero_drag * speed * vy - p.water_drag * water_depth * vy;
    if (bush_factor > 0.0 && speed > 1e-9) {
      const double f = p.bush_drag * bush_factor * std::tanh(speed / kDragSmoothing) / speed;
      fx -= f * vx;
      fy -= f * vy;
    }
    mjtNum* xf = d->xfrc_applied + 6 * chassis_body;
    xf[0] = fx;
    xf[1] = fy;

    mj_step(m.get(), d.get());
    ++steps;
    AfterStep();
  }

  // Wheel loads and events from the contacts of the step just taken.
  void AfterStep() {
    load.fill(0.0);
    for (int i = 0; i < d->ncon; ++i) {
      const mjContact& c = d->contact[i];
      for (int w = 0; w < kWheelCount; ++w) {
        if (c.geom1 == wheel_geom[w] || c.geom2 == wheel_geom[w]) {
          mjtNum f[6];
          mj_contactForce(m.get(), d.get(), i, f);
          load[w] += f[0];
        }
      }
      if (event != PlantEvent::kNone) continue;
      for (int g : {c.geom1, c.geom2}) {
        if (g < tree_slot_geom0 || g >= tree_slot_geom0 + kTreeSlots || slot_tree[g - tree_slot_geom0] < 0) continue;
        const int other = g == c.geom1 ? c.geom2 : c.geom1;
        std::string who = "chassis";
        for (int w = 0; w < kWheelCount; ++w) {
          if (other == wheel_geom[w]) who = fmt::format("wheel {}", kWheelTag[w]);
        }
        event = PlantEvent::kCrash;
        event_detail =
            fmt::format("{} hit tree {} at ({:.2f}, {:.2f})", who, slot_tree[g - tree_slot_geom0], c.pos[0], c.pos[1]);
        break;
      }
    }
    for (int w = 0; w < kWheelCount; ++w) load_sum[w] += load[w];
    const int bad = d->warning[mjWARN_BADQACC].number + d->warning[mjWARN_BADQPOS].number +
                    d->warning[mjWARN_BADQVEL].number;
    if (bad > bad_qacc_seen) {
      bad_qacc_seen = bad;
      if (event == PlantEvent::kNone) {
        event = PlantEvent::kSimulationFailure;
        event_detail = fmt::format("MuJoCo reported non-finite state or acceleration at t = {:.3f} s", d->time);
      }
    }
    if (event == PlantEvent::kNone) {
      const mjtNum* R = d->xmat + 9 * chassis_body;  // row-major chassis-to-world
      const double pitch = std::asin(std::clamp(-R[6], -1.0, 1.0));
      const double roll = std::atan2(R[7], R[8]);
      if (R[8] < std::cos(p.rollover_tilt_rad) || std::abs(roll) > p.rollover_roll_rad ||
          std::abs(pitch) > p.rollover_pitch_rad) {
        event = PlantEvent::kRollover;
        event_detail = fmt::format("rollover: roll {:.1f} deg, pitch {:.1f} deg, up_z {:.3f} at ({:.2f}, {:.2f})",
                                   roll * 180.0 / kPi, pitch * 180.0 / kPi, R[8], d->xpos[3 * chassis_body],
                                   d->xpos[3 * chassis_body + 1]);
      }
    }
  }

  void Reset(double x, double y, double yaw) {
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(yaw) || !map.IsInside(Eigen::Vector2d(x, y))) {
      throw std::invalid_argument(fmt::format("Plant::Reset: ({}, {}, yaw {}) is not a finite pose inside the map", x, y, yaw));
    }
    mj_resetData(m.get(), d.get());
    bad_qacc_seen = 0;
    // Ground under each wheel with the vehicle level; fit the plane through them.
    const auto offsets = WheelOffsets(p);
    const double cy = std::cos(yaw), sy = std::sin(yaw);
    std::array<double, kWheelCount> zg{};
    for (int w = 0; w < kWheelCount; ++w) {
      const double wx = x + cy * offsets[w].x() - sy * offsets[w].y();
      const double wy = y + sy * offsets[w].x() + cy * offsets[w].y();
      zg[w] = GroundHeight(*elevation, wx, wy, z_min);
    }
    const double z_front = 0.5 * (zg[vehicle::kFrontLeft] + zg[vehicle::kFrontRight]);
    const double z_rear = 0.5 * (zg[vehicle::kRearLeft] + zg[vehicle::kRearRight]);
    const double z_left = 0.5 * (zg[vehicle::kFrontLeft] + zg[vehicle::kRearLeft]);
    const double z_right = 0.5 * (zg[vehicle::kFrontRight] + zg[vehicle::kRearRight]);
    const double pitch = std::atan2(z_rear - z_front, p.wheel_base);
    const double roll = std::atan2(z_left - z_right, 2.0 * p.half_track);
    const double rear = p.wheel_base - p.cg_to_front;
    const double z_ref = z_rear + (z_front - z_rear) * rear / p.wheel_base;
    const auto q = EulerToQuat(roll, pitch, yaw);
    mjtNum R[9];
    mju_quat2Mat(R, q.data());
    const double lift = p.cg_height + kResetDrop;
    d->qpos[0] = x + R[2] * lift;
    d->qpos[1] = y + R[5] * lift;
    d->qpos[2] = z_ref + R[8] * lift;
    for (int k = 0; k < 4; ++k) d->qpos[3 + k] = q[k];
    // All wheel joints at 0 (design ride height, straight, no spin): mj_resetData did that.
    brake = 1.0;
    rpm = p.rpm_idle;
    steer_ref = 0.0;
    steer_ref_rate = 0.0;
    load.fill(0.0);
    load_mean.fill(0.0);
    mj_forward(m.get(), d.get());
    const long settle = std::lround(p.settle_time / p.control_dt);
    for (long k = 0; k < settle; ++k) ControlStep(0.0, 1.0, 0.0);
    mj_forward(m.get(), d.get());
    const mjtNum* Rc = d->xmat + 9 * chassis_body;
    yaw_unwrapped = yaw + WrapAngle(std::atan2(Rc[3], Rc[0]) - yaw);
    v_cg_prev = Eigen::Vector3d(d->qvel[0], d->qvel[1], d->qvel[2]);
    event = PlantEvent::kNone;
    event_detail.clear();
    state = PlantState{};
    FillState(0.0);
  }

  const PlantState& Step(const vehicle::Controls<double>& u) {
    auto sanitize = [](double v, double lo, double hi) { return std::isfinite(v) ? std::clamp(v, lo, hi) : 0.0; };
    const double throttle = sanitize(u[vehicle::kThrottle], 0.0, 1.0);
    const double brake_cmd = sanitize(u[vehicle::kBrakeCommand], 0.0, 1.0);
    const double steer_cmd = sanitize(u[vehicle::kSteerCommand], -1.0, 1.0);
    event = PlantEvent::kNone;
    event_detail.clear();
    ControlStep(throttle, brake_cmd, steer_cmd);
    FillState(state.t + p.control_dt);
    return state;
  }

  // One control period: resistances under the chassis, then control_dt / physics_dt MuJoCo steps;
  // wheel loads are averaged over the period (a sliding contact's normal force alternates between
  // steps in MuJoCo; its mean is right).
  void ControlStep(double throttle, double brake_cmd, double steer_cmd) {
    UpdateResistances();
    UpdateTreeSlots();
    load_sum.fill(0.0);
    for (int k = 0; k < substeps; ++k) PhysicsStep(throttle, brake_cmd, steer_cmd);
    for (int w = 0; w < kWheelCount; ++w) load_mean[w] = load_sum[w] / substeps;
  }

  void FillState(double t) {
    using namespace vehicle;
    PlantState& s = state;
    s.t = t;
    const mjtNum* qpos = d->qpos;
    const mjtNum* qvel = d->qvel;
    mjtNum R[9];
    mju_quat2Mat(R, qpos + 3);
    const Eigen::Matrix3d Rm = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(R);
    const Eigen::Vector3d cg(qpos[0], qpos[1], qpos[2]);
    const Eigen::Vector3d v_cg(qvel[0], qvel[1], qvel[2]);
    const Eigen::Vector3d w_local(qvel[3], qvel[4], qvel[5]);  // free joint: body-frame angular velocity
    const Eigen::Vector3d r_ref(0.0, 0.0, -p.cg_height);
    const Eigen::Vector3d ref = cg + Rm * r_ref;
    const Eigen::Vector3d v_ref = v_cg + Rm * w_local.cross(r_ref);

    const double yaw_w = std::atan2(R[3], R[0]);
    const double pitch = std::asin(std::clamp(-R[6], -1.0, 1.0));
    const double roll = std::atan2(R[7], R[8]);
    yaw_unwrapped += WrapAngle(yaw_w - yaw_unwrapped);
    const double cyaw = std::cos(yaw_unwrapped), syaw = std::sin(yaw_unwrapped);
    // Euler-angle rates from the body angular velocity (Z-Y-X).
    const double sr = std::sin(roll), cr = std::cos(roll);
    const double cp = std::max(std::cos(pitch), 1e-6), tp = std::sin(pitch) / cp;
    const double wx = w_local.x(), wy = w_local.y(), wz = w_local.z();

    State<double>& x = s.x;
    x[kPx] = ref.x();
    x[kPy] = ref.y();
    x[kYaw] = yaw_unwrapped;
    x[kVx] = cyaw * v_ref.x() + syaw * v_ref.y();
    x[kVy] = -syaw * v_ref.x() + cyaw * v_ref.y();
    x[kYawRate] = (wy * sr + wz * cr) / cp;
    x[kBrake] = brake;
    x[kRpm] = rpm;
    const double steer = 0.5 * (qpos[steer_qpos[0]] + qpos[steer_qpos[1]]);
    const double steer_rate = 0.5 * (qvel[steer_dof[0]] + qvel[steer_dof[1]]);
    x[kSteer] = steer * p.steer_can_per_rad;
    x[kSteerRate] = steer_rate * p.steer_can_per_rad;
    x[kPz] = ref.z();
    x[kRoll] = roll;
    x[kPitch] = pitch;
    x[kVz] = v_ref.z();
    x[kRollRate] = wx + (wy * sr + wz * cr) * tp;
    x[kPitchRate] = wy * cr - wz * sr;

    s.brake_pressure_kpa = brake * p.max_brake_pressure_kpa;
    s.rpm = rpm;
    s.steer_can = x[kSteer];
    for (int w = 0; w < kWheelCount; ++w) {
      s.wheel_speed[w] = qvel[spin_dof[w]];
      s.wheel_load[w] = load_mean[w];
      s.wheel_friction[w] = mu[w];
    }
    s.position = ref;
    s.velocity_world = v_cg;
    s.acceleration_body = t > 0.0 ? Eigen::Vector3d(Rm.transpose() * (v_cg - v_cg_prev) / p.control_dt)
                                  : Eigen::Vector3d::Zero();
    v_cg_prev = v_cg;
    s.terrain_class_under = ClassAt(ref.x(), ref.y());
    s.event = event;
    s.event_detail = event_detail;
  }
};

Plant::Plant(const World& world, const PlantParams& params) : impl_(std::make_unique<Impl>(world, params)) {}
Plant::~Plant() = default;
void Plant::Reset(double x, double y, double yaw) { impl_->Reset(x, y, yaw); }
const PlantState& Plant::Step(const vehicle::Controls<double>& u) { return impl_->Step(u); }
const PlantState& Plant::state() const { return impl_->state; }
const PlantParams& Plant::params() const { return impl_->p; }
const std::string& Plant::mjcf() const { return impl_->xml; }
long Plant::physics_steps() const { return impl_->steps; }

}  // namespace beliefdrive::sim
