// Physical plausibility of the MuJoCo plant. Worlds are built by hand here (no world generator):
// flat, tilted, side slopes, a ramp with a mud and a dirt half, a bump, trees, bushes, water.
// Every test asserts a number; the printed values are the measurements docs/simulator.md quotes.
#include "beliefdrive/sim/plant.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::sim {
namespace {

namespace layers = terrain::layers;
using vehicle::kPitch;
using vehicle::kPx;
using vehicle::kPy;
using vehicle::kPz;
using vehicle::kRoll;
using vehicle::kVx;
using vehicle::kVy;
using vehicle::kYaw;
using vehicle::kYawRate;

constexpr double kPi = 3.14159265358979323846;
constexpr double kG = 9.81;
double Deg(double rad) { return rad * 180.0 / kPi; }
double Rad(double deg) { return deg * kPi / 180.0; }

using HeightFn = std::function<double(double, double)>;
using ClassFn = std::function<TerrainClass(double, double)>;

// A world with elevation and terrain_class layers (no friction layer: the plant maps classes
// through TerrainFriction) and optional water depth.
World MakeWorld(const Eigen::Vector2d& centre, const Eigen::Vector2d& length, double resolution, const HeightFn& z,
                const ClassFn& cls = [](double, double) { return TerrainClass::kDirt; },
                const HeightFn& water = nullptr) {
  World w{WorldOptions{}, terrain::GridMap("world", centre, length, resolution), {}, {}, {}, {}};
  terrain::GridMap& m = w.map;
  m.Add(layers::kElevation, 0.0f);
  m.Add(layers::kTerrainClass, 0.0f);
  if (water) m.Add(layers::kWater, 0.0f);
  for (int i = 0; i < m.size()(0); ++i) {
    for (int j = 0; j < m.size()(1); ++j) {
      const terrain::Index idx(i, j);
      const Eigen::Vector2d p = m.PositionOf(idx);
      m.At(layers::kElevation, idx) = static_cast<float>(z(p.x(), p.y()));
      m.At(layers::kTerrainClass, idx) = static_cast<float>(static_cast<int>(cls(p.x(), p.y())));
      if (water) m.At(layers::kWater, idx) = static_cast<float>(water(p.x(), p.y()));
    }
  }
  return w;
}

World FlatWorld(double lx, double ly, TerrainClass c = TerrainClass::kDirt) {
  return MakeWorld(Eigen::Vector2d(0, 0), Eigen::Vector2d(lx, ly), 0.25, [](double, double) { return 0.0; },
                   [c](double, double) { return c; });
}

// PI speed controller (throttle, brake towards v_target) with a steering command.
class Cruise {
 public:
  explicit Cruise(double v_target) : v_(v_target) {}
  vehicle::Controls<double> operator()(const PlantState& s, double steer) {
    const double e = v_ - s.x[kVx];
    integral_ = std::clamp(integral_ + 0.02 * 0.5 * e, 0.0, 1.0);
    return {std::clamp(0.8 * e + integral_, 0.0, 1.0), e < -1.0 ? 0.3 : 0.0, steer};
  }

 private:
  double v_;
  double integral_ = 0.0;
};

// Steering that holds the line y = y0 heading +x.
double HoldLine(const PlantState& s, double y0) {
  return std::clamp(-1.5 * s.x[kYaw] - 0.4 * (s.x[kPy] - y0), -1.0, 1.0);
}

// Drives with Cruise(v) and HoldLine(y0) until the speed has been within 0.15 m/s of v for 1 s.
PlantState ReachSpeed(Plant& plant, double v, double y0, double max_time = 20.0) {
  PlantState s = plant.state();
  Cruise cruise(v);
  double steady = 0.0;
  while (s.t < max_time && steady < 1.0) {
    s = plant.Step(cruise(s, HoldLine(s, y0)));
    steady = std::abs(s.x[kVx] - v) < 0.15 ? steady + plant.params().control_dt : 0.0;
  }
  return s;
}

// Full brake (steering holding the line) until the CG is at rest; returns the distance.
double BrakeToStop(Plant& plant, double y0, double* v0 = nullptr) {
  PlantState s = plant.state();
  const Eigen::Vector3d start = s.position;
  if (v0 != nullptr) *v0 = s.x[kVx];
  for (int k = 0; k < 1500 && (k < 5 || s.velocity_world.norm() > 0.05); ++k) {
    s = plant.Step({0.0, 1.0, HoldLine(s, y0)});
  }
  return (s.position - start).head<2>().norm();
}

// --- geometry, settling, the height-field mapping -----------------------------------------------

TEST(PlantTest, SettlesAtDesignHeightOnFlatGround) {
  const World w = FlatWorld(40, 30);
  Plant plant(w);
  plant.Reset(3.0, -2.0, 0.7);
  const PlantState& s = plant.state();
  const PlantParams& p = plant.params();
  // p_z is the point cg_height below the CG: at design height it is the ground (0).
  std::printf("flat settle: p_z %.4f m, roll %.3f deg, pitch %.3f deg, loads %.0f %.0f %.0f %.0f N\n",
              s.x[kPz], Deg(s.x[kRoll]), Deg(s.x[kPitch]), s.wheel_load[0], s.wheel_load[1], s.wheel_load[2],
              s.wheel_load[3]);
  EXPECT_NEAR(s.x[kPz], 0.0, 0.02);
  EXPECT_NEAR(s.x[kRoll], 0.0, Rad(0.2));
  EXPECT_NEAR(s.x[kPitch], 0.0, Rad(0.2));
  EXPECT_NEAR(s.x[kYaw], 0.7, 1e-3);
  EXPECT_NEAR(s.x[kPx], 3.0, 0.02);
  EXPECT_NEAR(s.x[kPy], -2.0, 0.02);
  double total = 0.0;
  for (double l : s.wheel_load) total += l;
  EXPECT_NEAR(total, p.mass * kG, 0.02 * p.mass * kG);
  // Static axle split from the CG position: front share = (wheel_base - cg_to_front) / wheel_base.
  const double front = (s.wheel_load[0] + s.wheel_load[1]) / total;
  EXPECT_NEAR(front, (p.wheel_base - p.cg_to_front) / p.wheel_base, 0.03);
  EXPECT_EQ(s.event, PlantEvent::kNone);
  EXPECT_NEAR(s.x[kVx], 0.0, 0.01);
  EXPECT_DOUBLE_EQ(s.t, 0.0);
}

// grid_map index (0, 0) is the +x,+y corner and MuJoCo's height-field row 0 the -y edge: a
// mapping error would put the ground of a tilted plane metres away from the queried elevation.
// The map is not square and not centred at the origin so that a transposed or shifted field
// fails too.
TEST(PlantTest, HeightFieldMatchesTheMapOnATiltedPlane) {
  const double gx = 0.12, gy = -0.07;  // dz/dx, dz/dy
  const World w = MakeWorld(Eigen::Vector2d(5.0, -3.0), Eigen::Vector2d(50.0, 34.0), 0.25,
                            [=](double x, double y) { return 2.0 + gx * x + gy * y; });
  Plant plant(w);
  struct Pose { double x, y, yaw; };
  for (const Pose& q : {Pose{-12.0, 6.0, 0.3}, Pose{18.0, -14.0, 2.2}, Pose{4.0, 9.0, -1.4}}) {
    plant.Reset(q.x, q.y, q.yaw);
    const PlantState& s = plant.state();
    const double ground = 2.0 + gx * s.x[kPx] + gy * s.x[kPy];
    // Expected attitude on the plane: slope along the heading and across it.
    const double along = gx * std::cos(q.yaw) + gy * std::sin(q.yaw);
    const double across = -gx * std::sin(q.yaw) + gy * std::cos(q.yaw);
    const double pitch = -std::atan(along);
    const double roll = std::atan(across * std::cos(pitch));
    std::printf("tilted plane at (%.0f, %.0f): p_z - ground %.4f m, pitch %.2f (plane %.2f) deg, roll %.2f (plane %.2f) deg\n",
                q.x, q.y, s.x[kPz] - ground, Deg(s.x[kPitch]), Deg(pitch), Deg(s.x[kRoll]), Deg(roll));
    EXPECT_NEAR(s.x[kPz], ground, 0.03);
    EXPECT_NEAR(s.x[kPitch], pitch, Rad(1.0));
    EXPECT_NEAR(s.x[kRoll], roll, Rad(1.0));
  }
}

TEST(PlantTest, RollsWithASideSlopeAndDoesNotSlideOnDirt) {
  const double slope = Rad(20.0);
  const World w = MakeWorld(Eigen::Vector2d(0, 0), Eigen::Vector2d(40, 40), 0.25,
                            [=](double, double y) { return std::tan(slope) * y; });
  Plant plant(w);
  plant.Reset(0.0, 0.0, 0.0);  // heading +x, the slope rises to the left: roll > 0
  const Eigen::Vector3d start = plant.state().position;
  PlantState s = plant.state();
  for (int k = 0; k < 150; ++k) s = plant.Step({0.0, 0.0, 0.0});  // 3 s, brake released
  const double drift = (s.position - start).head<2>().norm();
  std::printf("side slope 20 deg: roll %.2f deg, lateral drift in 3 s %.4f m, p_z - ground %.4f m\n",
              Deg(s.x[kRoll]), drift, s.x[kPz] - std::tan(slope) * s.x[kPy]);
  EXPECT_NEAR(s.x[kRoll], slope, Rad(2.0));
  EXPECT_LT(drift, 0.03);
  EXPECT_NEAR(s.x[kPz], std::tan(slope) * s.x[kPy], 0.05);
}

TEST(PlantTest, BrakeHoldsOnAFallLineSlope) {
  const double slope = Rad(15.0);
  const World w = MakeWorld(Eigen::Vector2d(0, 0), Eigen::Vector2d(40, 40), 0.25,
                            [=](double x, double) { return std::tan(slope) * x; });
  Plant plant(w);
  plant.Reset(0.0, 0.0, 0.0);  // nose uphill
  const Eigen::Vector3d start = plant.state().position;
  PlantState s = plant.state();
  for (int k = 0; k < 150; ++k) s = plant.Step({0.0, 1.0, 0.0});
  const double drift = (s.position - start).head<2>().norm();
  std::printf("fall-line slope 15 deg, full brake: pitch %.2f deg, drift in 3 s %.4f m\n", Deg(s.x[kPitch]), drift);
  EXPECT_NEAR(s.x[kPitch], -slope, Rad(2.0));
  EXPECT_LT(drift, 0.03);
}

// --- longitudinal: limiter, brakes, friction classes ------------------------------------------

TEST(PlantTest, FullThrottleReachesTheSpeedLimiter) {
  const World w = FlatWorld(240, 20);
  Plant plant(w);
  plant.Reset(-110.0, 0.0, 0.0);
  PlantState s = plant.state();
  double v_max = 0.0, t_reach = -1.0;
  while (s.t < 15.0) {
    s = plant.Step({1.0, 0.0, HoldLine(s, 0.0)});
    v_max = std::max(v_max, s.x[kVx]);
    if (t_reach < 0.0 && s.x[kVx] > plant.params().speed_limit - 0.5) t_reach = s.t;
  }
  std::printf("full throttle: 12.9 m/s after %.2f s, max %.3f m/s, after 15 s %.3f m/s, rpm %.0f\n", t_reach, v_max,
              s.x[kVx], s.rpm);
  EXPECT_GT(t_reach, 0.0);
  EXPECT_NEAR(s.x[kVx], plant.params().speed_limit, 0.5);
  EXPECT_LT(v_max, plant.params().speed_limit + 0.5);
  EXPECT_EQ(s.event, PlantEvent::kNone);
}

TEST(PlantTest, BrakingDistanceFromTenMetresPerSecondOnDirt) {
  const World w = FlatWorld(160, 20);
  Plant plant(w);
  plant.Reset(-70.0, 0.0, 0.0);
  const PlantState s = ReachSpeed(plant, 10.0, 0.0);
  ASSERT_NEAR(s.x[kVx], 10.0, 0.15);
  double v0 = 0.0;
  const double d = BrakeToStop(plant, 0.0, &v0);
  const double mu = TerrainFriction(TerrainClass::kDirt);
  const double ideal = v0 * v0 / (2.0 * mu * kG);
  std::printf("braking on dirt from %.2f m/s: %.2f m (ideal v^2/(2 mu g) = %.2f m, ratio %.2f)\n", v0, d, ideal,
              d / ideal);
  EXPECT_GE(d, ideal);
  EXPECT_LE(d, 2.0 * ideal);
  EXPECT_LT(std::abs(plant.state().x[kPy]), 0.5);
}

TEST(PlantTest, StoppingOnMudIsLongerThanOnDirt) {
  double dist[2] = {0, 0}, v0[2] = {0, 0};
  const TerrainClass classes[2] = {TerrainClass::kDirt, TerrainClass::kMud};
  for (int c = 0; c < 2; ++c) {
    const World w = FlatWorld(200, 20, classes[c]);
    Plant plant(w);
    plant.Reset(-90.0, 0.0, 0.0);
    const PlantState s = ReachSpeed(plant, 10.0, 0.0, 30.0);
    ASSERT_NEAR(s.x[kVx], 10.0, 0.15) << TerrainClassName(classes[c]);
    EXPECT_DOUBLE_EQ(s.wheel_friction[0], TerrainFriction(classes[c]));
    EXPECT_EQ(s.terrain_class_under, static_cast<int>(classes[c]));
    dist[c] = BrakeToStop(plant, 0.0, &v0[c]);
  }
  const double mud_ideal = v0[1] * v0[1] / (2.0 * TerrainFriction(TerrainClass::kMud) * kG);
  std::printf("stopping from 10 m/s: dirt %.2f m, mud %.2f m (mud ideal %.2f m)\n", dist[0], dist[1], mud_ideal);
  EXPECT_GT(dist[1], 1.5 * dist[0]);
  EXPECT_GE(dist[1], 0.9 * mud_ideal);  // aerodynamic drag (about 4 % of mu g at 10 m/s on mud) helps
  EXPECT_LE(dist[1], 2.0 * mud_ideal);
}

TEST(PlantTest, ClimbsOnDirtButNotOnMud) {
  // A 22 deg ramp from x = 0 to x = 25 (10 m high); dirt for y < 0, mud for y > 0.
  // tan(22 deg) = 0.40 > mu_mud = 0.3: mud cannot even hold the vehicle on the ramp.
  const double g = std::tan(Rad(22.0));
  const World w = MakeWorld(
      Eigen::Vector2d(5, 0), Eigen::Vector2d(60, 30), 0.25, [=](double x, double) { return g * std::clamp(x, 0.0, 25.0); },
      [](double, double y) { return y > 0.0 ? TerrainClass::kMud : TerrainClass::kDirt; });
  // Start at rest on the ramp (rear wheels 2.4 m up it), full throttle.
  double reached[2] = {0, 0}, start[2] = {0, 0}, after_3s[2] = {0, 0};
  const double lanes[2] = {-6.0, 6.0};  // dirt, mud
  for (int c = 0; c < 2; ++c) {
    Plant plant(w);
    plant.Reset(4.0, lanes[c], 0.0);
    PlantState s = plant.state();
    start[c] = s.x[kPx];  // on mud the vehicle already slid during Reset's settling
    double x_max = s.x[kPx];
    for (int k = 1; k <= 500 && s.x[kPx] < 24.0; ++k) {  // 10 s
      s = plant.Step({1.0, 0.0, HoldLine(s, lanes[c])});
      x_max = std::max(x_max, s.x[kPx]);
      if (k == 150) after_3s[c] = s.x[kPx];
    }
    reached[c] = x_max;
  }
  // (Back on the flat, the mud run gathers speed and charges the ramp again: it stays low.)
  std::printf("22 deg ramp from rest at x = 4, full throttle: dirt reaches x = %.2f m; mud starts at %.2f, "
              "is at %.2f after 3 s, max %.2f m in 10 s (foot at 0, top at 25)\n",
              reached[0], start[1], after_3s[1], reached[1]);
  EXPECT_GT(reached[0], 20.0);
  EXPECT_LT(after_3s[1], start[1] - 1.0);  // slides back down under full throttle
  EXPECT_LT(reached[1], 8.0);
}

// --- lateral: cornering, rollover -------------------------------------------------------------

TEST(PlantTest, SteadyCorneringIsBoundedByFriction) {
  const World w = FlatWorld(120, 120);
  const double mu_g = TerrainFriction(TerrainClass::kDirt) * kG;
  double a_best = 0.0;
  for (double v : {4.0, 6.0, 8.0, 10.0}) {
    Plant plant(w);
    plant.Reset(0.0, -20.0, 0.0);
    PlantState s = plant.state();
    Cruise cruise(v);
    double a_sum = 0.0, kin_err = 0.0;
    int n = 0;
    auto world_velocity = [](const PlantState& q) {
      return Eigen::Vector2d(std::cos(q.x[kYaw]) * q.x[kVx] - std::sin(q.x[kYaw]) * q.x[kVy],
                             std::sin(q.x[kYaw]) * q.x[kVx] + std::cos(q.x[kYaw]) * q.x[kVy]);
    };
    Eigen::Vector2d prev = s.position.head<2>(), prev_v = world_velocity(s);
    while (s.t < 14.0) {
      const double steer = s.t > 1.0 ? 1.0 : 0.0;
      s = plant.Step(cruise(s, steer));
      // d(p_x, p_y)/dt = R(yaw) (v_x, v_y): trapezoidal check over one control step.
      const Eigen::Vector2d now = s.position.head<2>(), now_v = world_velocity(s);
      if (s.t > 2.0) kin_err = std::max(kin_err, ((now - prev) / plant.params().control_dt - 0.5 * (now_v + prev_v)).norm());
      prev = now;
      prev_v = now_v;
      if (s.t > 10.0) {
        a_sum += std::hypot(s.x[kVx], s.x[kVy]) * s.x[kYawRate];
        ++n;
      }
    }
    const double a_lat = a_sum / n;
    a_best = std::max(a_best, a_lat);
    std::printf("full left steer at %.0f m/s: speed %.2f m/s, yaw rate %.3f rad/s, lateral accel %.2f m/s^2 (mu g %.2f), "
                "yaw %.1f rad, kinematics error %.3f m/s\n",
                v, std::hypot(s.x[kVx], s.x[kVy]), s.x[kYawRate], a_lat, mu_g, s.x[kYaw], kin_err);
    EXPECT_GT(s.x[kYawRate], 0.0);  // positive steering turns left
    EXPECT_LE(a_lat, mu_g + 0.3);
    EXPECT_LT(kin_err, 0.3);
    EXPECT_GT(s.x[kYaw], 2.0 * kPi);  // more than a full circle, yaw unwrapped
    EXPECT_EQ(s.event, PlantEvent::kNone);
  }
  EXPECT_GT(a_best, 0.6 * mu_g);  // the tyres are actually used
}

// A 0.5 m high, 1 m long bump under the uphill wheels on a 30 deg side slope: taken at 12 m/s it
// throws the vehicle over; at walking pace it tilts it (30 deg + the bump) and it comes back.
TEST(PlantTest, RollsOverOnABumpedSideSlopeAtSpeedButNotAtWalkingPace) {
  const double g = std::tan(Rad(30.0));
  const World w = MakeWorld(Eigen::Vector2d(0, 0), Eigen::Vector2d(80, 80), 0.25, [=](double x, double y) {
    double b = 0.0;
    if (x > 10.0 && x < 11.0 && y > 0.2 && y < 1.8) b = 0.5 * 0.5 * (1.0 - std::cos(2.0 * kPi * (x - 10.0)));
    return g * y + b;
  });
  struct Result { PlantEvent event; double max_roll; std::string detail; };
  auto run = [&](double v) {
    Plant plant(w);
    plant.Reset(-35.0, 0.0, 0.0);
    PlantState s = plant.state();
    Result r{PlantEvent::kNone, 0.0, ""};
    Cruise cruise(v);
    while (s.t < 40.0 && s.x[kPx] < 20.0) {
      s = plant.Step(cruise(s, HoldLine(s, 0.0)));
      r.max_roll = std::max(r.max_roll, std::abs(s.x[kRoll]));
      if (s.event != PlantEvent::kNone) {
        r.event = s.event;
        r.detail = s.event_detail;
        break;
      }
    }
    return r;
  };
  for (double v : {2.0, 5.0}) {
    const Result slow = run(v);
    std::printf("bumped 30 deg side slope at %.0f m/s: %s (max roll %.1f deg)\n", v, PlantEventName(slow.event),
                Deg(slow.max_roll));
    EXPECT_EQ(slow.event, PlantEvent::kNone) << v << " m/s: " << slow.detail;
    EXPECT_LT(slow.max_roll, Rad(50.0));
    EXPECT_GT(slow.max_roll, Rad(38.0));  // the bump did tilt it beyond the slope
  }
  for (double v : {11.0, 12.0}) {
    const Result fast = run(v);
    std::printf("bumped 30 deg side slope at %.0f m/s: %s (%s)\n", v, PlantEventName(fast.event), fast.detail.c_str());
    EXPECT_EQ(fast.event, PlantEvent::kRollover) << v << " m/s";
    EXPECT_NE(fast.detail.find("roll"), std::string::npos);
  }
}

// --- actuator delays --------------------------------------------------------------------------

TEST(PlantTest, SteeringLagsTheCommandAtItsRateLimit) {
  // Rolling at 3 m/s (at a standstill the tyre scrub resists the servo, as on the real vehicle).
  const World w = FlatWorld(80, 80);
  Plant plant(w);
  plant.Reset(-20.0, 0.0, 0.0);
  const PlantParams& p = plant.params();
  const double target = p.max_steer_rad * p.steer_can_per_rad;  // CAN units at command 1
  PlantState s = ReachSpeed(plant, 3.0, 0.0);
  ASSERT_LT(std::abs(s.steer_can), 10.0);
  double t90 = -1.0, max_rate = 0.0, at_100ms = 0.0;
  std::vector<double> history = {s.steer_can};
  const double t0 = s.t;
  Cruise cruise(3.0);
  for (int k = 0; k < 75; ++k) {
    s = plant.Step(cruise(s, 1.0));
    history.push_back(s.steer_can);
    if (k == 4) at_100ms = s.steer_can;
    // Rate over 0.1 s windows (the wheel angle carries ~0.01 rad of contact jitter).
    if (history.size() > 5) {
      max_rate = std::max(max_rate, std::abs(history.back() - history[history.size() - 6]) / (5 * p.control_dt));
    }
    if (t90 < 0.0 && s.steer_can > 0.9 * target) t90 = s.t - t0;
  }
  const double ideal = 0.9 * p.max_steer_rad / p.steer_rate_limit;
  std::printf("steering step: %.1f CAN after 0.1 s, 90%% of %.1f CAN after %.2f s (rate limit alone %.2f s), "
              "max rate %.1f CAN/s (limit %.1f), final %.1f\n",
              at_100ms, target, t90, ideal, max_rate, p.steer_rate_limit * p.steer_can_per_rad, s.steer_can);
  EXPECT_LT(at_100ms, 0.3 * target);
  EXPECT_GT(s.x[kYawRate], 0.3);  // and the vehicle turns left
  EXPECT_GE(t90, ideal);
  EXPECT_LT(t90, ideal + 0.2);
  EXPECT_LT(max_rate, 1.1 * p.steer_rate_limit * p.steer_can_per_rad);
  EXPECT_NEAR(s.steer_can, target, 0.03 * target);
  EXPECT_DOUBLE_EQ(s.steer_can, s.x[vehicle::kSteer]);
}

TEST(PlantTest, BrakePressureRisesSlowerThanItFalls) {
  const World w = FlatWorld(40, 40);
  Plant plant(w);
  plant.Reset(0.0, 0.0, 0.0);
  PlantState s = plant.state();
  for (int k = 0; k < 50; ++k) s = plant.Step({0.0, 0.0, 0.0});  // release the parking pressure
  ASSERT_LT(s.x[vehicle::kBrake], 1e-9);
  double t_rise = -1.0, t_fall = -1.0;
  const double t0 = s.t;
  while (s.t < t0 + 2.0) {
    s = plant.Step({0.0, 1.0, 0.0});
    if (t_rise < 0.0 && s.x[vehicle::kBrake] >= 0.9) t_rise = s.t - t0;
  }
  EXPECT_DOUBLE_EQ(s.brake_pressure_kpa, plant.params().max_brake_pressure_kpa);
  const double t1 = s.t;
  while (s.t < t1 + 2.0) {
    s = plant.Step({0.0, 0.0, 0.0});
    if (t_fall < 0.0 && s.x[vehicle::kBrake] <= 0.1) t_fall = s.t - t1;
  }
  std::printf("brake pressure: 0 -> 0.9 in %.3f s, 1 -> 0.1 in %.3f s\n", t_rise, t_fall);
  ASSERT_GT(t_rise, 0.0);
  ASSERT_GT(t_fall, 0.0);
  EXPECT_GT(t_rise, 1.5 * t_fall);
  EXPECT_NEAR(t_rise, 0.9 / plant.params().brake_rise_rate, 0.03);
  EXPECT_NEAR(t_fall, 0.9 / plant.params().brake_fall_rate, 0.03);
}

// --- events, resistances ----------------------------------------------------------------------

TEST(PlantTest, DrivingIntoATreeReportsACrash) {
  World w = FlatWorld(60, 40);
  w.trees.push_back(Tree{Eigen::Vector2d(10.0, 12.0), 0.3, 8.0});  // tree 0: off the path
  w.trees.push_back(Tree{Eigen::Vector2d(10.0, 0.0), 0.3, 8.0});   // tree 1: ahead
  Plant plant(w);
  plant.Reset(-10.0, 0.0, 0.0);
  PlantState s = plant.state();
  Cruise cruise(5.0);
  while (s.t < 15.0 && s.event == PlantEvent::kNone) s = plant.Step(cruise(s, 0.0));
  std::printf("tree: %s at t %.2f s, x %.2f m: %s\n", PlantEventName(s.event), s.t, s.x[kPx], s.event_detail.c_str());
  EXPECT_EQ(s.event, PlantEvent::kCrash);
  EXPECT_NE(s.event_detail.find("tree 1"), std::string::npos);
  // The chassis front (1.5 m ahead of the CG) meets the trunk surface (x = 9.7).
  EXPECT_NEAR(s.x[kPx], 10.0 - 0.3 - 1.5, 0.3);
}

TEST(PlantTest, BushesAndWaterSlowTheVehicle) {
  // Coast from 8 m/s for 2 s over dirt, through a bush, through 0.4 m of water.
  const World dry = FlatWorld(160, 20);
  World bush = FlatWorld(160, 20);
  bush.bushes.push_back(Bush{Eigen::Vector2d(0.0, 0.0), 30.0});
  const World wet = MakeWorld(Eigen::Vector2d(0, 0), Eigen::Vector2d(160, 20), 0.25, [](double, double) { return 0.0; },
                              [](double, double) { return TerrainClass::kDirt; },
                              [](double x, double) { return x > -30.0 && x < 30.0 ? 0.4 : 0.0; });
  double v_end[3] = {0, 0, 0};
  const World* worlds[3] = {&dry, &bush, &wet};
  for (int c = 0; c < 3; ++c) {
    Plant plant(*worlds[c]);
    plant.Reset(-75.0, 0.0, 0.0);
    PlantState s = ReachSpeed(plant, 8.0, 0.0);
    ASSERT_LT(s.x[kPx], -30.0);
    Cruise cruise(8.0);
    while (s.x[kPx] < -20.0) s = plant.Step(cruise(s, HoldLine(s, 0.0)));
    const double t0 = s.t;
    while (s.t < t0 + 2.0) s = plant.Step({0.0, 0.0, HoldLine(s, 0.0)});
    v_end[c] = s.x[kVx];
  }
  std::printf("coasting 2 s from 8 m/s: dry %.2f m/s, bush %.2f m/s, water 0.4 m %.2f m/s\n", v_end[0], v_end[1],
              v_end[2]);
  // Bush: 900 N on 1450 kg for 2 s removes about 1.2 m/s.
  EXPECT_NEAR(v_end[0] - v_end[1], 2.0 * 900.0 / 1450.0, 0.3);
  EXPECT_LT(v_end[2], v_end[0] - 1.0);
}

// --- determinism, errors, timing --------------------------------------------------------------

TEST(PlantTest, IsDeterministic) {
  const World w = MakeWorld(Eigen::Vector2d(0, 0), Eigen::Vector2d(60, 60), 0.25, [](double x, double y) {
    return 0.3 * std::sin(0.4 * x) * std::cos(0.3 * y);
  });
  Plant a(w), b(w);
  a.Reset(-5.0, 2.0, 0.4);
  b.Reset(-5.0, 2.0, 0.4);
  for (int k = 0; k < 250; ++k) {
    const double t = 0.02 * k;
    const vehicle::Controls<double> u = {0.5 + 0.5 * std::sin(t), t > 3.0 ? 0.6 : 0.0, std::sin(1.7 * t)};
    const PlantState& sa = a.Step(u);
    const PlantState& sb = b.Step(u);
    for (int i = 0; i < vehicle::kStateSize; ++i) ASSERT_EQ(sa.x[i], sb.x[i]) << "step " << k << " state " << i;
    for (int i = 0; i < 4; ++i) ASSERT_EQ(sa.wheel_load[i], sb.wheel_load[i]);
  }
  // Resetting replays bit for bit too.
  const PlantState first = a.state();
  a.Reset(-5.0, 2.0, 0.4);
  b.Reset(-5.0, 2.0, 0.4);
  for (int k = 0; k < 250; ++k) {
    const double t = 0.02 * k;
    a.Step({0.5 + 0.5 * std::sin(t), t > 3.0 ? 0.6 : 0.0, std::sin(1.7 * t)});
  }
  for (int i = 0; i < vehicle::kStateSize; ++i) EXPECT_EQ(a.state().x[i], first.x[i]) << "state " << i;
}

TEST(PlantTest, ReportsModelAndInputErrorsAsExceptions) {
  // Wheels too light for MuJoCo's compiler (which rejects masses below mjMINVAL): its message is
  // reported.
  PlantParams feather;
  feather.wheel_mass = 1e-20;
  ASSERT_TRUE(feather.IsValid(nullptr));
  try {
    Plant plant(FlatWorld(20, 20), feather);
    FAIL() << "expected a compile error";
  } catch (const std::runtime_error& e) {
    std::printf("compile error: %s\n", e.what());
    EXPECT_NE(std::string(e.what()).find("MuJoCo"), std::string::npos) << e.what();
  }
  World bad_tree = FlatWorld(20, 20);
  bad_tree.trees.push_back(Tree{Eigen::Vector2d(3.0, 3.0), -0.5, 5.0});
  EXPECT_THROW(Plant{bad_tree}, std::invalid_argument);
  World nan_world = FlatWorld(20, 20);
  nan_world.map.At(layers::kElevation, terrain::Index(3, 4)) = std::numeric_limits<float>::quiet_NaN();
  EXPECT_THROW(Plant{nan_world}, std::invalid_argument);
  World no_elevation = FlatWorld(20, 20);
  no_elevation.map.Erase(layers::kElevation);
  EXPECT_THROW(Plant{no_elevation}, std::invalid_argument);
  PlantParams bad;
  bad.control_dt = 0.015;  // not a multiple of 0.002
  std::string error;
  EXPECT_FALSE(bad.IsValid(&error));
  EXPECT_NE(error.find("control_dt"), std::string::npos);
  EXPECT_THROW(Plant(FlatWorld(20, 20), bad), std::invalid_argument);
  EXPECT_TRUE(PlantParams{}.IsValid(&error)) << error;
  Plant ok(FlatWorld(20, 20));
  EXPECT_THROW(ok.Reset(50.0, 0.0, 0.0), std::invalid_argument);  // outside the map
  EXPECT_NE(ok.mjcf().find("autolimits=\"true\""), std::string::npos);
}

TEST(PlantTest, FastSolverAgreesWithNewton) {
  const World w = FlatWorld(160, 20);
  PlantParams fast;
  fast.fast_solver = true;
  Plant newton(w), pgs(w, fast);
  double total_newton = 0.0, total_pgs = 0.0;
  for (int i = 0; i < 4; ++i) {
    total_newton += newton.state().wheel_load[i];
    total_pgs += pgs.state().wheel_load[i];
    EXPECT_NEAR(pgs.state().wheel_load[i], newton.state().wheel_load[i], 0.03 * newton.state().wheel_load[i]);
  }
  EXPECT_NEAR(total_pgs, total_newton, 0.015 * total_newton);
  double d[2] = {0, 0};
  Plant* plants[2] = {&newton, &pgs};
  for (int k = 0; k < 2; ++k) {
    plants[k]->Reset(-70.0, 0.0, 0.0);
    ReachSpeed(*plants[k], 10.0, 0.0);
    d[k] = BrakeToStop(*plants[k], 0.0);
  }
  std::printf("fast solver: total static load %.0f N (Newton %.0f), braking from 10 m/s %.2f m (Newton %.2f)\n",
              total_pgs, total_newton, d[1], d[0]);
  EXPECT_NEAR(d[1], d[0], 0.03 * d[0]);
}

// Cruising a rolling world with gentle steering (the workload bench/plant_bench.cc times): both
// solvers advance exactly control_dt / physics_dt physics steps per control step, hold the cruise
// speed and report no event.
TEST(PlantTest, CruisesARollingWorldAtAFixedPhysicsStepCount) {
  const World w = MakeWorld(Eigen::Vector2d(0, 0), Eigen::Vector2d(200, 200), 0.25,
                            [](double x, double y) { return 0.5 * std::sin(0.2 * x) * std::cos(0.15 * y); });
  for (bool fast_solver : {false, true}) {
    SCOPED_TRACE(fast_solver ? "PGS" : "Newton");
    PlantParams params;
    params.fast_solver = fast_solver;
    Plant plant(w, params);
    plant.Reset(-80.0, 0.0, 0.0);
    PlantState s = plant.state();
    const long steps0 = plant.physics_steps();
    Cruise cruise(8.0);
    const long control_steps = 500;  // 10 s
    double v_min = 1e9, v_max = -1e9;
    for (long k = 0; k < control_steps; ++k) {
      s = plant.Step(cruise(s, 0.3 * std::sin(0.5 * s.t)));
      ASSERT_EQ(s.event, PlantEvent::kNone) << s.event_detail;
      if (s.t > 5.0) v_min = std::min(v_min, s.x[kVx]), v_max = std::max(v_max, s.x[kVx]);
    }
    EXPECT_NEAR(s.t, 10.0, 1e-9);
    EXPECT_EQ(plant.physics_steps() - steps0, control_steps * std::lround(params.control_dt / params.physics_dt));
    std::printf("rolling world, %s: v_x in [%.2f, %.2f] m/s over the last 5 s\n", fast_solver ? "PGS" : "Newton", v_min,
                v_max);
    EXPECT_GT(v_min, 6.5);
    EXPECT_LT(v_max, 9.5);
  }
}

}  // namespace
}  // namespace beliefdrive::sim
