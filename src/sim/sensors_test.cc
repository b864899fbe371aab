#include "beliefdrive/sim/sensors.h"

#include <cmath>

#include <gtest/gtest.h>

#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::sim {
namespace {

namespace tl = terrain::layers;

// A 60 m world whose ground is the plane z = gx x + gy y.
World PlaneWorld(double gx, double gy) {
  terrain::GridMap map("world", Eigen::Vector2d(0, 0), Eigen::Vector2d(60, 60), 0.5);
  map.AddFromPosition(tl::kElevation, [&](const Eigen::Vector2d& p) { return gx * p.x() + gy * p.y(); });
  terrain::ComputeNormals(map, terrain::NormalOptions{});
  return World{WorldOptions{}, std::move(map), {}, {}, {}, {}};
}

SensorOptions Noiseless() {
  SensorOptions o;
  o.position_noise_m = o.position_drift_m_per_sqrt_s = o.yaw_noise_rad = o.attitude_noise_rad = 0.0;
  o.velocity_noise_m_s = o.rate_noise_rad_s = o.height_noise_m = 0.0;
  o.steer_noise_can = o.brake_noise_kpa = o.rpm_noise = o.elevation_noise_m = 0.0;
  return o;
}

TEST(Sensors, NormalsUnderTheWheelsAreThePlaneNormalInTheYawFrame) {
  const double gx = 0.1, gy = -0.05;
  const World world = PlaneWorld(gx, gy);
  Sensors sensors(world, Noiseless(), 1);
  PlantState truth;
  truth.x[vehicle::kPx] = 3.0;
  truth.x[vehicle::kPy] = -4.0;
  const double yaw = 0.6;
  truth.x[vehicle::kYaw] = yaw;
  const Measurement m = sensors.Measure(truth);
  // World normal of z = gx x + gy y is (-gx, -gy, 1)/|.|; rotate by -yaw.
  const double norm = std::sqrt(gx * gx + gy * gy + 1.0);
  const double wx = -gx / norm, wy = -gy / norm, wz = 1.0 / norm;
  EXPECT_TRUE(m.map_known);
  EXPECT_NEAR(m.normal[0], std::cos(yaw) * wx + std::sin(yaw) * wy, 1e-5);
  EXPECT_NEAR(m.normal[1], -std::sin(yaw) * wx + std::cos(yaw) * wy, 1e-5);
  EXPECT_NEAR(m.normal[2], wz, 1e-5);
  // Ground under the front-left wheel: the plane at the wheel's world position.
  const auto q = vehicle::WheelQueryPoints(vehicle::DefaultParams(), truth.x, 0.0);
  EXPECT_NEAR(m.wheel_ground_z[vehicle::kFrontLeft], gx * q[0][0] + gy * q[0][1], 1e-4);
}

TEST(Sensors, OutOfMapQueriesAreFlaggedUnknown) {
  const World world = PlaneWorld(0.0, 0.0);
  Sensors sensors(world, Noiseless(), 1);
  PlantState truth;
  truth.x[vehicle::kPx] = 29.5;  // front wheels beyond the +x edge at 30 m
  const Measurement m = sensors.Measure(truth);
  EXPECT_FALSE(m.map_known);
  EXPECT_DOUBLE_EQ(m.normal[2], 1.0);
}

TEST(Sensors, NoiseHasTheConfiguredSpreadAndIsSeeded) {
  const World world = PlaneWorld(0.0, 0.0);
  SensorOptions o = Noiseless();
  o.velocity_noise_m_s = 0.1;
  o.rpm_noise = 20.0;
  Sensors a(world, o, 5), b(world, o, 5), c(world, o, 6);
  PlantState truth;
  truth.x[vehicle::kVx] = 4.0;
  truth.rpm = 3000.0;
  double sum = 0.0, sum2 = 0.0, rpm2 = 0.0;
  bool differs = false;
  const int n = 4000;
  for (int k = 0; k < n; ++k) {
    truth.t = 0.02 * k;
    const Measurement ma = a.Measure(truth), mb = b.Measure(truth), mc = c.Measure(truth);
    EXPECT_EQ(ma.estimate, mb.estimate);
    differs = differs || ma.estimate[vehicle::kVx] != mc.estimate[vehicle::kVx];
    const double e = ma.estimate[vehicle::kVx] - 4.0;
    sum += e;
    sum2 += e * e;
    rpm2 += (ma.rpm - 3000.0) * (ma.rpm - 3000.0);
    EXPECT_EQ(ma.estimate[vehicle::kRpm], ma.rpm);  // the estimate's RPM is the CAN channel
  }
  EXPECT_TRUE(differs);
  EXPECT_NEAR(sum / n, 0.0, 0.01);
  EXPECT_NEAR(std::sqrt(sum2 / n), 0.1, 0.01);
  EXPECT_NEAR(std::sqrt(rpm2 / n), 20.0, 2.0);
}

TEST(Sensors, PositionDriftGrowsLikeARandomWalk) {
  const World world = PlaneWorld(0.0, 0.0);
  SensorOptions o = Noiseless();
  o.position_drift_m_per_sqrt_s = 0.05;
  // Average squared bias after 100 s over several seeds: 0.05^2 * 100 = 0.25 m^2 per axis.
  double sq = 0.0;
  const int seeds = 40;
  for (int s = 0; s < seeds; ++s) {
    Sensors sensors(world, o, static_cast<uint64_t>(100 + s));
    PlantState truth;
    Measurement m;
    for (int k = 0; k <= 5000; ++k) {
      truth.t = 0.02 * k;
      m = sensors.Measure(truth);
    }
    sq += m.estimate[vehicle::kPx] * m.estimate[vehicle::kPx];
  }
  EXPECT_NEAR(sq / seeds, 0.25, 0.15);
}

TEST(Sensors, PerceivedMapIsNoisyButCloseAndDeterministic) {
  const World world = PlaneWorld(0.05, 0.0);
  SensorOptions o;
  const auto m1 = Sensors::PerceiveMap(world, o, 9), m2 = Sensors::PerceiveMap(world, o, 9);
  const auto m3 = Sensors::PerceiveMap(world, o, 10);
  const Eigen::MatrixXf& truth = world.map.Get(tl::kElevation);
  const Eigen::MatrixXf diff = m1.Get(tl::kElevation) - truth;
  const double rms = std::sqrt(diff.squaredNorm() / static_cast<double>(diff.size()));
  EXPECT_GT(rms, 0.3 * o.elevation_noise_m);
  EXPECT_LT(rms, 2.0 * o.elevation_noise_m);
  EXPECT_TRUE(m1.Get(tl::kElevation) == m2.Get(tl::kElevation));
  EXPECT_FALSE(m1.Get(tl::kElevation) == m3.Get(tl::kElevation));
  EXPECT_TRUE(m1.Has(tl::kNormalZ));
}

TEST(Sensors, InvalidOptionsAreRejected) {
  SensorOptions o;
  o.rpm_noise = -1.0;
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("rpm_noise"), std::string::npos);
  EXPECT_THROW(Sensors(PlaneWorld(0, 0), o, 1), std::invalid_argument);
}

}  // namespace
}  // namespace beliefdrive::sim
