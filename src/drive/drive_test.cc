// Closed-loop tests: perception (range, occlusion, unknown space), a short scenario driven to its
// goal without collision, determinism under the fixed compute-time model, scenario validation.
#include <gtest/gtest.h>

#include <cmath>

#include "beliefdrive/drive/closed_loop.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"

namespace beliefdrive::drive {
namespace {

namespace L = terrain::layers;

/// A flat 100 m world with one tree (lethal disc of radius 1 m) at (10, 0).
sim::World TreeWorld() {
  sim::World w{sim::WorldOptions{}, terrain::GridMap("world", Eigen::Vector2d(0.0, 0.0), Eigen::Vector2d(100.0, 100.0), 0.25),
               {}, {}, {}, {}};
  w.map.Add(L::kElevation, 0.0f);
  w.map.Add(L::kLethal, 0.0f);
  w.map.Add(L::kRisk, 0.0f);
  w.map.Add(L::kTrail, 0.0f);
  w.map.Add(L::kMaxSpeed, 13.4f);
  auto& lethal = w.map.Get(L::kLethal);
  for (int i = 0; i < w.map.size()(0); ++i)
    for (int j = 0; j < w.map.size()(1); ++j) {
      const Eigen::Vector2d p = w.map.PositionOf(terrain::Index(i, j));
      if (std::hypot(p.x() - 10.0, p.y()) < 1.0) lethal(i, j) = 1.0f;
    }
  terrain::ComputeNormals(w.map, {});
  return w;
}

TEST(Perception, RangeAndOcclusionLeaveUnknownSpace) {
  const sim::World world = TreeWorld();
  PerceptionOptions o;
  o.range_m = 30.0;
  o.local_size_m = 80.0;
  Perception perception(world, o, {}, 5);
  const terrain::GridMap& map = perception.Update(0.0, 0.0);
  auto lethal_at = [&](double x, double y) { return map.AtPosition(L::kLethal, x, y); };
  EXPECT_EQ(lethal_at(5.0, 5.0), 0.0f) << "open ground in range is known and free";
  EXPECT_EQ(lethal_at(9.2, 0.0), 1.0f) << "the tree's near side is seen";
  EXPECT_TRUE(std::isnan(lethal_at(20.0, 0.0))) << "behind the tree";
  EXPECT_TRUE(std::isnan(lethal_at(-35.0, 0.0))) << "beyond the range";
  EXPECT_FALSE(std::isnan(lethal_at(-25.0, 0.0)));
  EXPECT_TRUE(std::isnan(map.AtPosition(L::kElevation, 20.0, 0.0))) << "every layer is unknown there";
  EXPECT_GT(perception.unknown_fraction(), 0.5);
  // Without occlusion the shadow is seen; the map follows the vehicle.
  o.occlusion = false;
  Perception open(world, o, {}, 5);
  EXPECT_EQ(open.Update(0.0, 0.0).AtPosition(L::kLethal, 20.0, 0.0), 0.0f);
  const terrain::GridMap& moved = open.Update(30.0, 0.0);
  EXPECT_EQ(moved.AtPosition(L::kLethal, 50.0, 0.0), 0.0f);
  EXPECT_TRUE(std::isnan(moved.AtPosition(L::kLethal, -5.0, 0.0)));
}

control::ControllerConfig TestController() {
  control::ControllerConfig c = control::LoadControllerConfig(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/controllers/default.yaml");
  c.mppi.samples = 256;  // smaller than the default 2048 x 250, so the test drives in seconds (also under ASan)
  c.mppi.horizon = 100;
  return c;
}

Scenario ShortScenario() {
  Scenario s;
  s.name = "short";
  s.world.type = sim::WorldType::kDesert;
  s.world.seed = 3;
  s.world.size_m = 100.0;
  s.perception.local_size_m = 70.0;  // the vehicle's 5 s horizon at up to 7 m/s stays inside
  s.perception.range_m = 35.0;
  s.waypoints = {Eigen::Vector2d(25.0, 0.0)};
  s.acceptance_m = 2.0;
  s.time_limit_s = 20.0;
  s.seed = 11;
  return s;
}

TEST(Drive, AShortScenarioReachesItsGoalWithoutCollision) {
  const runtime::BeliefModel model = runtime::BeliefModel::Load(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  const DriveResult r = RunDrive(ShortScenario(), model, TestController());
  const DriveSummary& s = r.summary;
  EXPECT_TRUE(s.goal_reached) << s.ToJson();
  EXPECT_EQ(s.collisions, 0);
  EXPECT_EQ(s.rollovers, 0);
  EXPECT_GT(s.distance_m, 20.0);
  EXPECT_GT(s.mean_speed_mps, 1.5);
  EXPECT_GT(r.log.size(), 100u);
}

TEST(Drive, TheFixedComputeTimeModelIsDeterministic) {
  const runtime::BeliefModel model = runtime::BeliefModel::Load(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  Scenario s = ShortScenario();
  s.time_limit_s = 2.5;
  control::ControllerConfig c = TestController();
  c.mppi.samples = 64;
  c.mppi.horizon = 60;
  const DriveResult a = RunDrive(s, model, c);
  const DriveResult b = RunDrive(s, model, c);
  ASSERT_EQ(a.log.size(), b.log.size());
  EXPECT_EQ(a.log, b.log);
  EXPECT_GT(a.summary.distance_m, 0.5) << "the vehicle moved";
  s.seed = 12;  // another seed: other sensor noise and samples
  EXPECT_NE(RunDrive(s, model, c).log, a.log);
}

TEST(Scenario, ShippedScenariosLoadAndABadFieldIsNamed) {
  EXPECT_NO_THROW(LoadScenario(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/short.yaml"));
  auto error_of = [](const std::string& text) {
    try {
      ParseScenario(text, "bad.yaml");
    } catch (const io::InputError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(error_of("waypoints: [[10, 0]]\nacceptance_m: -1\n").find("acceptance_m"), std::string::npos);
  EXPECT_NE(error_of("waypoints: [[10, 0]]\nperception: {range_m: 0}\n").find("perception.range_m"), std::string::npos);
  EXPECT_NE(error_of("waypoints: [[10, 0]]\nloop: {compute_time: sometimes}\n").find("loop.compute_time"), std::string::npos);
  EXPECT_NE(error_of("waypoints: [[10, 0]]\nwaypionts: 3\n").find("waypionts"), std::string::npos);
  EXPECT_NE(error_of("start: {x: 1}\n").find("waypoints"), std::string::npos);
  EXPECT_NE(error_of("waypoints: [[10, 0]]\nworld: {type: moon}\n").find("moon"), std::string::npos);
}

}  // namespace
}  // namespace beliefdrive::drive
