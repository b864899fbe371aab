// Closed-loop tests: perception (range, occlusion, unknown space), a short scenario driven to its
// goal without collision, determinism under the fixed compute-time model, scenario validation.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <numbers>

#include <Eigen/Geometry>

#include "beliefdrive/drive/closed_loop.h"
#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/csv.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"
#include "beliefdrive/io/yaml.h"
#include "beliefdrive/sim/dataset.h"
#include "beliefdrive/sim/world.h"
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

// A straight drive along y = 0 past waypoints at (10, 2) (missed by 2 m), (20, 0) and the last
// one at (30, 3) (missed by 3 m), with acceptance 1 m.
TEST(WaypointTracker, ReachedWithinAcceptancePassedOnlyWithARadiusAndNeverTheLast) {
  const std::vector<Eigen::Vector2d> route = {{10.0, 2.0}, {20.0, 0.0}, {30.0, 3.0}};
  auto drive = [&](double pass_radius, std::vector<std::pair<double, WaypointTracker::Event>>* events) {
    WaypointTracker t(route, 1.0, pass_radius);
    for (double x = 0.0; x <= 40.0; x += 0.1) {
      const auto e = t.Update({x, 0.0});
      if (e != WaypointTracker::Event::kNone) events->emplace_back(x, e);
    }
    return t;
  };
  std::vector<std::pair<double, WaypointTracker::Event>> strict, lenient;
  const WaypointTracker a = drive(0.0, &strict);
  EXPECT_TRUE(strict.empty());  // the first waypoint is missed, so the route never advances
  EXPECT_EQ(a.next(), 0u);
  const WaypointTracker b = drive(5.0, &lenient);
  ASSERT_EQ(lenient.size(), 2u);
  // Passed when 1 m farther than the closest approach (2 m at x = 10): sqrt((x-10)^2 + 4) > 3.
  EXPECT_EQ(lenient[0].second, WaypointTracker::Event::kPassed);
  EXPECT_NEAR(lenient[0].first, 10.0 + std::sqrt(5.0), 0.11);
  EXPECT_EQ(lenient[1].second, WaypointTracker::Event::kReached);
  EXPECT_NEAR(lenient[1].first, 19.0, 0.11);
  EXPECT_EQ(b.passed(), 1);
  EXPECT_EQ(b.reached(), 1);
  EXPECT_FALSE(b.done());  // the last waypoint, missed by 3 m, is never passed
  EXPECT_EQ(b.next(), 2u);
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

// The clearance to a trunk by brute force: the outline's boundary sampled every millimetre in
// world coordinates, nearest sample to the trunk's centre, less its radius (0 if the centre is
// inside the rectangle or the boundary within the radius).
double BruteForceClearance(const VehicleOutline& o, const Eigen::Vector3d& pose, const sim::Tree& tree) {
  const Eigen::Rotation2Dd r(pose.z());
  const Eigen::Vector2d corners[4] = {{o.front_m, o.half_width_m},
                                      {-o.rear_m, o.half_width_m},
                                      {-o.rear_m, -o.half_width_m},
                                      {o.front_m, -o.half_width_m}};
  const Eigen::Vector2d local = r.inverse() * (tree.position - pose.head<2>());
  if (local.x() <= o.front_m && local.x() >= -o.rear_m && std::abs(local.y()) <= o.half_width_m) return 0.0;
  double best = std::numeric_limits<double>::infinity();
  for (int e = 0; e < 4; ++e) {
    const Eigen::Vector2d a = corners[e], b = corners[(e + 1) % 4];
    const int n = static_cast<int>((b - a).norm() / 1e-3);
    for (int k = 0; k <= n; ++k) {
      const Eigen::Vector2d q = pose.head<2>() + r * (a + (b - a) * (static_cast<double>(k) / n));
      best = std::min(best, (q - tree.position).norm());
    }
  }
  return std::max(best - tree.radius, 0.0);
}

TEST(Clearance, ATrunksClearanceFromTheOutlineMatchesClosedFormsAndBruteForce) {
  const VehicleOutline o = VehicleOutline::Of(sim::PlantParams{});
  const sim::PlantParams p;
  EXPECT_NEAR(o.front_m, p.cg_to_front + p.wheel_radius, 1e-12);
  EXPECT_GT(o.rear_m, 1.5);  // the chassis box's half length lies inside the wheels' footprint
  EXPECT_GT(o.half_width_m, 0.75);
  const double r = 0.2;
  // Closed forms at yaw 0 and at yaw pi/2 (the same geometry turned).
  EXPECT_NEAR(TreeClearance(o, {0, 0, 0}, {{5.0, 0.0}, r, 5.0}), 5.0 - o.front_m - r, 1e-12);
  EXPECT_NEAR(TreeClearance(o, {0, 0, 0}, {{-4.0, 0.0}, r, 5.0}), 4.0 - o.rear_m - r, 1e-12);
  EXPECT_NEAR(TreeClearance(o, {0, 0, 0}, {{0.3, -2.0}, r, 5.0}), 2.0 - o.half_width_m - r, 1e-12);
  EXPECT_NEAR(TreeClearance(o, {1, 2, 0}, {{1.0 + o.front_m + 3.0, 2.0 + o.half_width_m + 4.0}, r, 5.0}), 5.0 - r,
              1e-12);
  EXPECT_NEAR(TreeClearance(o, {0, 0, std::numbers::pi / 2}, {{0.0, 5.0}, r, 5.0}), 5.0 - o.front_m - r, 1e-12);
  EXPECT_NEAR(TreeClearance(o, {0, 0, std::numbers::pi / 2}, {{2.0, 0.0}, r, 5.0}), 2.0 - o.half_width_m - r, 1e-12);
  EXPECT_EQ(TreeClearance(o, {0, 0, 0.3}, {{0.5, 0.1}, r, 5.0}), 0.0);            // under the vehicle
  EXPECT_EQ(TreeClearance(o, {0, 0, 0}, {{o.front_m + 0.1, 0.0}, r, 5.0}), 0.0);  // touching the bumper
  // Random poses and trunks against the sampled boundary.
  std::uint64_t state = 12345;
  auto uniform = [&](double lo, double hi) {
    state = state * 6364136223846793005ULL + 1442695040888963407ULL;
    return lo + (hi - lo) * static_cast<double>(state >> 11) / 9007199254740992.0;
  };
  for (int trial = 0; trial < 200; ++trial) {
    const Eigen::Vector3d pose(uniform(-20, 20), uniform(-20, 20), uniform(-std::numbers::pi, std::numbers::pi));
    const sim::Tree tree{pose.head<2>() + Eigen::Vector2d(uniform(-6, 6), uniform(-6, 6)), uniform(0.05, 0.6), 5.0};
    EXPECT_NEAR(TreeClearance(o, pose, tree), BruteForceClearance(o, pose, tree), 1e-3) << "trial " << trial;
  }
}

TEST(Clearance, ACloseCallIsCountedOncePerApproach) {
  const std::vector<double> series = {2.0, 0.4, 0.45, 0.6, 0.3, 1.2, 0.2, 0.9};
  EpisodeCounter with_rearm(0.5, 1.0), without(0.5, 0.5);
  for (double c : series) {
    with_rearm.Add(c);
    without.Add(c);
  }
  EXPECT_EQ(with_rearm.count(), 2);  // 0.4 .. 0.3 is one approach (0.6 < 1.0), 0.2 the second
  EXPECT_EQ(without.count(), 3);     // every crossing of 0.5 from above
}

// The paper's safety speed limits (section "Safety Speed Limits"), written out: roll 0.15 -> 0.3 rad
// gives 6 -> 2 m/s, uphill pitch 0.3 -> 0.8 rad 8 -> 4 m/s, downhill 0.2 -> 0.4 rad 4 -> 2 m/s.
TEST(SafetyLimits, TheSpeedLimitAtARollAndPitchIsTheLeastOfThePapersRamps) {
  const control::RzrCostOptions o;
  const double inf = std::numeric_limits<double>::infinity();
  EXPECT_EQ(control::SafetySpeedLimit(o, 0.1, 0.0), inf);
  EXPECT_EQ(control::SafetySpeedLimit(o, 0.0, -0.25), inf);  // uphill below its ramp
  EXPECT_NEAR(control::SafetySpeedLimit(o, 0.225, 0.0), 4.0, 1e-12);
  EXPECT_NEAR(control::SafetySpeedLimit(o, -0.225, 0.0), 4.0, 1e-12);                       // either side
  EXPECT_NEAR(control::SafetySpeedLimit(o, 0.9, 0.0), 2.0, 1e-12);                          // beyond the ramp's end
  EXPECT_NEAR(control::SafetySpeedLimit(o, 0.0, -0.55), 6.0, 1e-12);                        // uphill: pitch < 0
  EXPECT_NEAR(control::SafetySpeedLimit(o, 0.0, 0.3), 3.0, 1e-12);                          // downhill
  EXPECT_NEAR(control::SafetySpeedLimit(o, 0.2, 0.3), 3.0, 1e-12);                          // min(4.67, 3)
  EXPECT_NEAR(control::SafetySpeedLimit(o, 0.28, 0.25), 2.0 + 4.0 * (0.02 / 0.15), 1e-12);  // min(2.53, 3.5)
}

// A trunk 3 m beside the straight route: the loop's clearance is that of its logged true poses.
TEST(Drive, TheSummaryReportsTheClearanceToTrunksAlongTheTruePath) {
  const runtime::BeliefModel model =
      runtime::BeliefModel::Load(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  Scenario s = ShortScenario();
  s.world.features.trees.push_back({{12.0, 3.0}, 0.3, 6.0});
  s.close_call_m = 3.0;
  // Safety ramps that bind on the desert's gentle terrain (full from 0.05 rad), so the loop's
  // limit accounting sees speeds above them.
  control::ControllerConfig c = TestController();
  const control::SpeedRamp low{0.0, 0.05, 6.0, 3.0};
  c.cost.roll_limit = c.cost.pitch_uphill_limit = c.cost.pitch_downhill_limit = low;
  s.limit_margin_mps = 0.25;
  const DriveResult r = RunDrive(s, model, c);
  const DriveSummary& sum = r.summary;
  ASSERT_TRUE(sum.goal_reached) << sum.ToJson();
  const sim::World world = sim::GenerateWorld(r.scenario.world);
  const VehicleOutline o = VehicleOutline::Of(sim::PlantParams{});
  const auto& channels = sim::DatasetChannels();
  auto column = [&](std::string_view name) {
    for (std::size_t k = 0; k < channels.size(); ++k)
      if (channels[k].name == name) return k;
    ADD_FAILURE() << name;
    return std::size_t{0};
  };
  const std::size_t cx = column("true_p_x"), cy = column("true_p_y"), cyaw = column("true_yaw");
  const std::size_t croll = column("true_roll"), cpitch = column("true_pitch"), cvx = column("true_v_x");
  double expected = std::numeric_limits<double>::infinity();
  int above = 0;
  double max_excess = 0.0;
  for (std::size_t row = 0; row + 1 < r.log.size(); ++row) {  // the last row (at the goal) ends the loop unchecked
    const Eigen::Vector3d pose(r.log[row][cx], r.log[row][cy], r.log[row][cyaw]);
    for (const sim::Tree& t : world.trees) expected = std::min(expected, BruteForceClearance(o, pose, t));
    // The ramps above written out: 6 m/s at 0 rad to 3 m/s at 0.05 rad and beyond, the least over
    // |roll|, the uphill and the downhill pitch (all three ramps are the same here).
    const double angle = std::max(std::abs(r.log[row][croll]), std::abs(r.log[row][cpitch]));
    const double limit = 6.0 - 3.0 * std::min(angle / 0.05, 1.0);
    above += r.log[row][cvx] > limit;
    max_excess = std::max(max_excess, r.log[row][cvx] - limit);
  }
  EXPECT_GT(above, 10) << "the test's ramps bind";
  EXPECT_NEAR(sum.limit_excess_s, above * 0.02, 1e-9);
  EXPECT_NEAR(sum.max_limit_excess_mps, max_excess, 1e-9);
  EXPECT_GE(sum.limit_violations, max_excess > 0.25 ? 1 : 0);
  EXPECT_LE(sum.limit_violations, above);
  EXPECT_NEAR(sum.min_tree_clearance_m, expected, 2e-3);
  EXPECT_LT(sum.min_tree_clearance_m, 3.0 - o.half_width_m);  // the trunk beside the route, passed
  EXPECT_GE(sum.close_calls, 1);
  EXPECT_NE(sum.ToJson().find("\"close_calls\": " + std::to_string(sum.close_calls)), std::string::npos);
  // Each close call is an incident at its episode's closest point: the log row there has that
  // clearance (recomputed), and the least of them is the run's least clearance.
  int close_call_incidents = 0;
  double least = std::numeric_limits<double>::infinity();
  for (const Incident& e : sum.incidents) {
    if (e.kind != "close_call") continue;
    ++close_call_incidents;
    least = std::min(least, e.clearance_m);
    EXPECT_LT(e.clearance_m, s.close_call_m);
    const std::size_t row = static_cast<std::size_t>(std::lround(e.t_s / 0.02));
    ASSERT_LT(row, r.log.size());
    EXPECT_NEAR(r.log[row][cx], e.position.x(), 1e-9);
    EXPECT_NEAR(r.log[row][cy], e.position.y(), 1e-9);
    double here = std::numeric_limits<double>::infinity();
    const Eigen::Vector3d pose(r.log[row][cx], r.log[row][cy], r.log[row][cyaw]);
    for (const sim::Tree& t : world.trees) here = std::min(here, BruteForceClearance(o, pose, t));
    EXPECT_NEAR(e.clearance_m, here, 2e-3);
  }
  EXPECT_EQ(close_call_incidents, sum.close_calls);
  EXPECT_NEAR(least, sum.min_tree_clearance_m, 1e-9);
  // summary.json lists them: read back as YAML (JSON is YAML 1.2 flow syntax).
  io::YamlMap json = io::ParseYaml(sum.ToJson(), "summary.json").Map();
  const std::vector<io::YamlNode> listed = json.Required("incidents").Sequence();
  ASSERT_EQ(listed.size(), sum.incidents.size());
  for (std::size_t k = 0; k < listed.size(); ++k) {
    io::YamlMap m = listed[k].Map();
    EXPECT_EQ(m.Require<std::string>("kind"), sum.incidents[k].kind);
    EXPECT_NEAR(m.Require<double>("t_s"), sum.incidents[k].t_s, 0.006);
    EXPECT_NEAR(m.Require<double>("x"), sum.incidents[k].position.x(), 6e-4);
  }
}

// A U-turn from standstill (docs/closed-loop.md, known failure 4): the goal 25 m behind the start.
// The shipped controller turns (the heading term of the cost-to-go and the sampling primitives);
// without both it stands: no sample near a standing nominal turns, and facing away costs nothing.
TEST(Drive, AUTurnFromStandstillReachesTheGoalBehind) {
#if defined(__SANITIZE_ADDRESS__)
  // 5.6 s in release, 316 s under ASan (the 5 s horizon it needs): the release build covers it.
  GTEST_SKIP() << "too slow under AddressSanitizer; run in the release build";
#endif
  const runtime::BeliefModel model = runtime::BeliefModel::Load(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  Scenario s = ShortScenario();
  s.start.z() = std::numbers::pi;
  s.time_limit_s = 16.0;
  control::ControllerConfig c = TestController();
  c.mppi.horizon = 250;  // the shipped 5 s: a 4 s plan does not turn far enough to pay for itself
  const DriveResult turned = RunDrive(s, model, c);
  EXPECT_TRUE(turned.summary.goal_reached) << turned.summary.ToJson();
  EXPECT_EQ(turned.summary.collisions, 0);
  control::ControllerConfig plain = c;
  plain.mppi.sampling.primitive_fraction = 0.0;
  plain.cost.cost_to_go.heading_weight = 0.0;
  s.time_limit_s = 3.0;
  const DriveResult stood = RunDrive(s, model, plain);
  EXPECT_FALSE(stood.summary.goal_reached) << stood.summary.ToJson();
  EXPECT_LT(stood.summary.distance_m, 3.0) << stood.summary.ToJson();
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

TEST(Drive, TheRiskAwareControllerSlowsInTheNarrowGap) {
  const runtime::BeliefModel model = runtime::BeliefModel::Load(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  Scenario s = LoadScenario(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/narrow_gap.yaml");
  // Through the gap to a goal 25 m past it: the zone `gap` (52..68 m) holds no stopping at the goal.
  ASSERT_EQ(s.waypoints.size(), 2u);
  s.waypoints[1] = Eigen::Vector2d(85.0, 0.0);
  s.perception.local_size_m = 70.0;
  const DriveResult r = RunDrive(s, model, TestController());
  const DriveSummary& sum = r.summary;
  ASSERT_EQ(sum.zones.size(), 2u);
  ASSERT_EQ(sum.zones[0].name, "open");
  ASSERT_EQ(sum.zones[1].name, "gap");
  EXPECT_TRUE(sum.goal_reached) << sum.ToJson();
  EXPECT_EQ(sum.collisions, 0) << sum.ToJson();
  EXPECT_GT(sum.zones[1].time_s, 0.5) << "the vehicle drove through the gap";
  EXPECT_LT(sum.zones[1].mean_speed_mps, 0.8 * sum.zones[0].mean_speed_mps) << sum.ToJson();
}

// Procedural course 13740 starts facing up a hillside steeper than the lattice climbs (pitch
// -0.47 rad): every plan that moves first rolls back, which the cost counts five times, so the
// shipped controller stood there for the whole run (docs/closed-loop.md, known failure 10). With
// the stall recovery it rolls back and turns across the slope once the stall is declared.
TEST(Drive, AStalledHillStartRecoversByRollingBack) {
#if defined(__SANITIZE_ADDRESS__)
  // The shipped 2048 x 250 controller (the smaller test controller takes other plans here):
  // about 20 s in release, many minutes under ASan. The release build covers it.
  GTEST_SKIP() << "too slow under AddressSanitizer; run in the release build";
#endif
  const runtime::BeliefModel model =
      runtime::BeliefModel::Load(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  Scenario s = LoadScenario(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/procedural.yaml");
  s.seed = 13740;
  s.time_limit_s = 20.0;
  s.prediction_times_s.clear();
  control::ControllerConfig c =
      control::LoadControllerConfig(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/controllers/default.yaml");
  c.recovery.window_s = 4.0;  // declared sooner than the shipped 8 s, to keep the test short
  const DriveResult recovered = RunDrive(s, model, c);
  EXPECT_EQ(recovered.summary.stalls, 1) << recovered.summary.ToJson();
  EXPECT_NEAR(recovered.summary.recovery_s, c.recovery.duration_s, 0.2) << recovered.summary.ToJson();
  EXPECT_EQ(recovered.summary.collisions + recovered.summary.rollovers, 0) << recovered.summary.ToJson();
  EXPECT_GT(recovered.summary.distance_m, 15.0) << recovered.summary.ToJson();
  // The true backward speed of the roll-back, from the log.
  const std::vector<sim::Channel>& channels = sim::DatasetChannels();
  const auto vx_column = static_cast<std::size_t>(
      std::find_if(channels.begin(), channels.end(),
                   [](const sim::Channel& ch) { return std::string_view(ch.name) == "true_v_x"; }) -
      channels.begin());
  ASSERT_LT(vx_column, channels.size());
  double min_vx = 0.0;
  for (const std::vector<double>& row : recovered.log) min_vx = std::min(min_vx, row[vx_column]);
  EXPECT_LT(min_vx, -0.5) << "it rolled back";

  c.recovery.enabled = false;
  s.time_limit_s = 12.0;
  const DriveResult stood = RunDrive(s, model, c);
  EXPECT_LT(stood.summary.distance_m, 2.0) << stood.summary.ToJson();
  EXPECT_EQ(stood.summary.stalls, 1) << "a disabled recovery still counts the stall";
  EXPECT_EQ(stood.summary.recovery_s, 0.0);
}

// The vehicle drives along y = 0 towards a waypoint at (10, 5) that it cannot reach, stops at
// x = 9 (closest approach ~5.1 m, inside the 8 m pass radius) and stands there: without the skip
// rule the route never advances (standing still never passes it); with stall_skip_s = 10 it is
// skipped 10 s after the closest approach last improved by 0.5 m, and the next waypoint is reached.
TEST(WaypointTracker, AnUnreachableWaypointIsSkippedAfterTheStallTime) {
  const std::vector<Eigen::Vector2d> route = {{10.0, 5.0}, {30.0, 0.0}};
  auto drive = [&](double stall_skip_s, double* skipped_at) {
    WaypointTracker tracker(route, 1.0, 8.0, stall_skip_s);
    *skipped_at = -1.0;
    double last_progress_t = -1.0, closest = 1e9, progress = 1e9;
    for (int k = 0; k <= 60 * 50; ++k) {
      const double t = k * 0.02;
      const double x = std::min(t * 3.0, 9.0);  // 3 m/s until x = 9 at t = 3 s, then stopped
      const Eigen::Vector2d p(x, 0.0);
      closest = std::min(closest, (p - route[0]).norm());
      if (closest < progress - 0.5) progress = closest, last_progress_t = t;
      if (tracker.Update(p, t) == WaypointTracker::Event::kSkipped) {
        *skipped_at = t;
        EXPECT_GE(t - last_progress_t, stall_skip_s - 1e-9);
        EXPECT_LT(t - last_progress_t, stall_skip_s + 0.021);
      }
    }
    return tracker;
  };
  double at = 0.0;
  const WaypointTracker without = drive(0.0, &at);
  EXPECT_EQ(without.next(), 0u);
  EXPECT_EQ(without.skipped(), 0);
  EXPECT_LT(at, 0.0);
  const WaypointTracker with = drive(10.0, &at);
  EXPECT_EQ(with.skipped(), 1);
  EXPECT_EQ(with.passed(), 0);
  EXPECT_EQ(with.next(), 1u);  // on to the last waypoint
  EXPECT_GT(at, 10.0);         // the approach improved until shortly before t = 3 s
  EXPECT_LT(at, 13.1);
}

// The error ParseScenario gives for a scenario text ("no error" if none).
std::string ScenarioErrorOf(const std::string& text) {
  try {
    ParseScenario(text, "bad.yaml");
  } catch (const io::InputError& e) {
    return std::string(e.what());
  }
  return std::string("no error");
}

TEST(Scenario, ShippedScenariosLoadAndABadFieldIsNamed) {
  int shipped = 0;
  for (const auto& entry : std::filesystem::directory_iterator(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios")) {
    Scenario s;
    ASSERT_NO_THROW(s = LoadScenario(entry.path().string())) << entry.path();
    const Scenario resolved = ResolveScenario(s);
    EXPECT_FALSE(resolved.waypoints.empty()) << entry.path();
    ++shipped;
  }
  EXPECT_GE(shipped, 6);
  const Scenario traverse = LoadScenario(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/long_traverse.yaml");
  double length = (traverse.waypoints.front() - traverse.start.head<2>()).norm();
  for (std::size_t k = 0; k + 1 < traverse.waypoints.size(); ++k) length += (traverse.waypoints[k + 1] - traverse.waypoints[k]).norm();
  EXPECT_GE(length, 3000.0) << "the long traverse is at least 3 km";
  Scenario outside = ShortScenario();
  outside.waypoints.push_back(Eigen::Vector2d(500.0, 0.0));
  try {
    ResolveScenario(outside);
    ADD_FAILURE() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("waypoints[1]"), std::string::npos) << e.what();
  }
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nacceptance_m: -1\n").find("acceptance_m"), std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nacceptance_m: 3\npass_radius_m: 2\n").find("pass_radius_m"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nstall_skip_s: 10\n").find("stall_skip_s: needs pass_radius_m"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\npass_radius_m: 5\nstall_skip_s: -1\n").find("stall_skip_s"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nperception: {range_m: 0}\n").find("perception.range_m"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nloop: {compute_time: sometimes}\n").find("loop.compute_time"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nwaypionts: 3\n").find("waypionts"), std::string::npos);
  EXPECT_NE(ScenarioErrorOf("start: {x: 1}\n").find("waypoints"), std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nworld: {type: moon}\n").find("moon"), std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nworld: {trees: [{x: 1, y: 20, radius: -1}]}\n")
                .find("features.trees[0].radius"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nworld: {ditches: [{start: [0, 5], end: [9, 5], widht: 2}]}\n")
                .find("widht"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nworld: {hills: [{x: 20, y: 5, radius: 10, height: 6}]}\n")
                .find("features.hills[0].height"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nworld: {hills: [{x: 20, y: 5, radius: 10}]}\n").find("height"),
            std::string::npos);
  // world.trail_border adds the lining to the explicit bushes: 50 m of trail, 8 m open at each end,
  // a bush every 5 m on each side at 1.8 + 0.8 m from the line (the defaults).
  const Scenario lined = ParseScenario(
      std::string("waypoints: [[40, 0]]\nworld: {trail: [[-20, 0], [30, 0]], trail_border: {spacing_m: 5}}\n"),
      "lined.yaml");
  ASSERT_EQ(lined.world.features.bushes.size(), 14u);
  for (std::size_t k = 0; k < 14; ++k) {
    EXPECT_NEAR(lined.world.features.bushes[k].position.x(), -12.0 + 5.0 * static_cast<double>(k / 2), 1e-12);
    EXPECT_NEAR(std::abs(lined.world.features.bushes[k].position.y()), 2.6, 1e-12);
  }
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nworld: {trail_border: {offset_m: 1.5}}\n").find("needs world.trail"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nworld: {trail: [[0, 0], [50, 0]], trail_border: {ofset_m: 1.5}}\n")
                .find("ofset_m"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nworld: {trail: [[0, 0], [50, 0]], trail_border: {risk: 2}}\n")
                .find("risk: must be"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nzones: [{name: gap, center: [1, 2], radius_m: 0}]\n")
                .find("zones[0].radius_m"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("procedural: {types: [moon]}\n").find("moon"), std::string::npos);
  EXPECT_NE(ScenarioErrorOf("procedural: {leg_m: [50, 10]}\n").find("procedural.leg_m"), std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nreport: {prediction_times_s: [-1]}\n")
                .find("report.prediction_times_s[0]"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nreport: {close_call_m: 0}\n").find("report.close_call_m"),
            std::string::npos);
  EXPECT_NE(ScenarioErrorOf("waypoints: [[10, 0]]\nreport: {limit_margin_mps: -1}\n").find("report.limit_margin_mps"),
            std::string::npos);
  EXPECT_NEAR(
      ParseScenario(std::string("waypoints: [[10, 0]]\nreport: {close_call_m: 1.25}\n"), "ok.yaml").close_call_m, 1.25,
      0.0);
}

// Seed 3333 drew a last leg up a 0.62 rad hillside that stalled every controller (docs/closed-loop.md,
// known failure 8). With max_slope_rad no leg crosses base terrain steeper than the limit, and a
// course whose legs were all drivable (seed 404, at most 0.09 rad) is drawn as before.
TEST(Scenario, AProceduralLegNeverCrossesTerrainSteeperThanItsLimit) {
  Scenario base = LoadScenario(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/procedural.yaml");
  ASSERT_TRUE(base.procedural.has_value());
  const double limit = base.procedural->max_slope_rad;
  ASSERT_GT(limit, 0.0);
  auto steepest = [](const Scenario& r) {  // the steepest leg's steepest point, as the check samples it
    const sim::BaseElevation field(r.world);
    double worst = 0.0;
    Eigen::Vector2d from = r.start.head<2>();
    for (const Eigen::Vector2d& w : r.waypoints) {
      const int n = static_cast<int>(std::ceil((w - from).norm()));
      for (int k = 0; k <= n; ++k) worst = std::max(worst, field.SlopeAt(from + (w - from) * (double(k) / n), 1.5));
      from = w;
    }
    return worst;
  };
  for (uint64_t seed : {3333u, 404u}) {
    Scenario with = base, without = base;
    with.seed = without.seed = seed;
    without.procedural->max_slope_rad = 0.0;
    const Scenario rw = ResolveScenario(with), ro = ResolveScenario(without);
    EXPECT_LE(steepest(rw), limit) << seed;
    if (seed == 3333u) {
      EXPECT_GT(steepest(ro), 0.6) << "the unchecked route climbs the hillside";
      EXPECT_NE(rw.waypoints, ro.waypoints);
    } else {
      EXPECT_EQ(rw.waypoints, ro.waypoints) << "a drivable course is unchanged";
    }
  }
  // The field is the world's step 1: the generated elevation differs from it by the small bumps
  // only, away from the trail, ditches and ponds (none with object_density 0).
  sim::WorldOptions o;
  o.type = sim::WorldType::kSage;
  o.seed = 8;
  o.size_m = 60.0;
  o.features.object_density = 0.0;
  o.features.trail = {Eigen::Vector2d(-28.0, -27.0), Eigen::Vector2d(28.0, -27.0)};
  const sim::World world = sim::GenerateWorld(o);
  const sim::BaseElevation field(o);
  double relief = 0.0, worst = 0.0;
  for (double x = -20.0; x <= 20.0; x += 2.5)
    for (double y = -20.0; y <= 20.0; y += 2.5) {
      const auto index = world.map.IndexOf(Eigen::Vector2d(x, y));
      ASSERT_TRUE(index.has_value());
      const Eigen::Vector2d c = world.map.PositionOf(*index);
      const double z = world.map.AtPosition(terrain::layers::kElevation, c.x(), c.y());
      relief = std::max(relief, std::abs(field(c) - field(Eigen::Vector2d(0.0, 0.0))));
      worst = std::max(worst, std::abs(z - field(c)));
    }
  EXPECT_GT(relief, 1.0) << "a sage world has metres of relief";
  EXPECT_LT(worst, 0.1) << "the generated elevation is the field plus the small bumps";
}

TEST(Scenario, AProceduralCourseIsDrawnFromTheSeed) {
  const Scenario base = LoadScenario(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/procedural.yaml");
  ASSERT_TRUE(base.procedural.has_value());
  Scenario a = base, b = base;
  a.seed = 101;
  b.seed = 102;
  const Scenario ra = ResolveScenario(a), ra2 = ResolveScenario(a), rb = ResolveScenario(b);
  ASSERT_EQ(ra.waypoints.size(), 5u);
  EXPECT_EQ(ra.waypoints, ra2.waypoints);
  EXPECT_EQ(ra.world.seed, ra2.world.seed);
  EXPECT_NE(ra.waypoints, rb.waypoints);
  EXPECT_NE(ra.world.seed, rb.world.seed);
  Eigen::Vector2d previous = ra.start.head<2>();
  for (const Eigen::Vector2d& w : ra.waypoints) {
    const double leg = (w - previous).norm();
    EXPECT_GE(leg, 40.0 - 1e-9);
    EXPECT_LE(leg, 80.0 + 1e-9);
    EXPECT_LE(w.cwiseAbs().maxCoeff(), 0.5 * ra.world.size_m - 20.0 + 1e-9);
    previous = w;
  }
  // Every course turns at most max_turn_rad at each waypoint, also where the walk nears the edge of
  // the world (seeds 101, 202 and 303 did, and had drawn hairpins of 1.7-2.4 rad there).
  for (uint64_t seed = 1; seed <= 400; ++seed) {
    Scenario c = base;
    c.seed = seed;
    const Scenario r = ResolveScenario(c);
    // The start faces the first waypoint; the first leg was drawn within max_turn_rad of the
    // configured yaw.
    const Eigen::Vector2d first = r.waypoints.front() - r.start.head<2>();
    EXPECT_NEAR(r.start.z(), std::atan2(first.y(), first.x()), 1e-12) << "seed " << seed;
    EXPECT_LE(std::abs(std::remainder(r.start.z() - base.start.z(), 2.0 * std::numbers::pi)),
              base.procedural->max_turn_rad + 1e-9);
    double heading = r.start.z();
    Eigen::Vector2d from = r.start.head<2>();
    for (const Eigen::Vector2d& w : r.waypoints) {
      const double h = std::atan2(w.y() - from.y(), w.x() - from.x());
      EXPECT_LE(std::abs(std::remainder(h - heading, 2.0 * std::numbers::pi)), base.procedural->max_turn_rad + 1e-9)
          << "seed " << seed;
      EXPECT_LE(w.cwiseAbs().maxCoeff(), 0.5 * r.world.size_m - 20.0 + 1e-9) << "seed " << seed;
      heading = h;
      from = w;
    }
  }
  // A world too small for the legs is refused, naming what to change.
  Scenario tiny = base;
  tiny.world.size_m = 60.0;
  try {
    ResolveScenario(tiny);
    ADD_FAILURE() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("procedural: no route"), std::string::npos) << e.what();
  }
  // The route is kept clear of the world's random objects: a corridor through start and waypoints.
  ASSERT_EQ(ra.world.features.corridors.size(), 1u);
  EXPECT_EQ(ra.world.features.corridors[0].points.size(), 6u);
  const sim::World world = sim::GenerateWorld(ra.world);
  for (const sim::Tree& t : world.trees)
    for (const Eigen::Vector2d& w : ra.waypoints) EXPECT_GT((t.position - w).norm(), 3.0);
}

// procedural_gates.yaml: procedural.yaml's courses with the paper's narrow gap on some legs. Each
// gate is checked from the features it added (the nearest trunk's edge and the ditch's bank on
// opposite sides of the leg, gap_m apart between them), and in the generated world (a trunk is a
// lethal cell, the ditch is 1.5 m deep, the gap is neither).
TEST(Scenario, AGatedCourseHasTheDrawnNarrowGapAcrossItsLegs) {
  const std::string dir = std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/scenarios/";
  const Scenario plain = LoadScenario(dir + "procedural.yaml"), gated = LoadScenario(dir + "procedural_gates.yaml");
  ASSERT_TRUE(gated.procedural.has_value());
  const ProceduralCourse::Gates& g = gated.procedural->gates;
  ASSERT_GT(g.leg_fraction, 0.0);
  auto cross = [](const Eigen::Vector2d& u, const Eigen::Vector2d& v) { return u.x() * v.y() - u.y() * v.x(); };
  auto segment_distance = [](const Eigen::Vector2d& q, const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
    const double t = std::clamp((q - a).dot(b - a) / (b - a).squaredNorm(), 0.0, 1.0);
    return (q - (a + t * (b - a))).norm();
  };
  int legs = 0, gates = 0;
  for (uint64_t seed = 1; seed <= 40; ++seed) {
    Scenario p = plain, q = gated;
    p.seed = q.seed = seed;
    const Scenario rp = ResolveScenario(p), rq = ResolveScenario(q);
    // The gates draw from their own stream: the world and the route are procedural.yaml's.
    ASSERT_EQ(rq.waypoints, rp.waypoints) << seed;
    ASSERT_EQ(rq.world.seed, rp.world.seed) << seed;
    ASSERT_EQ(rq.world.type, rp.world.type) << seed;
    EXPECT_TRUE(rp.zones.empty());
    EXPECT_TRUE(rp.world.features.trees.empty() && rp.world.features.ditches.empty());
    std::vector<Eigen::Vector2d> points{rq.start.head<2>()};
    points.insert(points.end(), rq.waypoints.begin(), rq.waypoints.end());
    legs += static_cast<int>(rq.waypoints.size());
    ASSERT_EQ(rq.world.features.ditches.size(), rq.zones.size()) << seed;
    for (std::size_t k = 0; k < rq.zones.size(); ++k) {
      ++gates;
      const Eigen::Vector2d c = rq.zones[k].center;
      EXPECT_EQ(rq.zones[k].name, "gate" + std::to_string(k + 1));
      // The leg the gate is on: within 0.5 m of the straight leg, 35-65 % along it.
      std::size_t leg = points.size();
      for (std::size_t l = 0; l + 1 < points.size(); ++l)
        if (segment_distance(c, points[l], points[l + 1]) <= 0.5 + 1e-9) leg = l;
      ASSERT_LT(leg, points.size()) << "seed " << seed << " gate " << k;
      const Eigen::Vector2d a = points[leg], b = points[leg + 1];
      const double along = (c - a).dot(b - a) / (b - a).squaredNorm();
      EXPECT_GE(along, 0.35 - 0.02);
      EXPECT_LE(along, 0.65 + 0.02);
      const sim::Ditch& ditch = rq.world.features.ditches[k];
      const double bank = segment_distance(c, ditch.start, ditch.end) - 0.5 * ditch.width;
      double trunk_edge = 1e9;
      const sim::Tree* nearest = nullptr;
      for (const sim::Tree& t : rq.world.features.trees)
        if ((t.position - c).norm() - t.radius < trunk_edge) {
          trunk_edge = (t.position - c).norm() - t.radius;
          nearest = &t;
        }
      ASSERT_NE(nearest, nullptr);
      EXPECT_GE(trunk_edge + bank, g.gap_min_m - 1e-9) << "seed " << seed << " gate " << k;
      EXPECT_LE(trunk_edge + bank, g.gap_max_m + 1e-9) << "seed " << seed << " gate " << k;
      EXPECT_NEAR(trunk_edge, bank, 1.0 + 1e-9) << "the gap's centre is within 0.5 m of the leg's line";
      EXPECT_LT(cross(b - a, nearest->position - a) * cross(b - a, ditch.start - a), 0.0) << "on opposite sides";
      // Across the leg: the barriers run barrier_m to each side, and keep 6 m from every other leg.
      EXPECT_NEAR((ditch.end - ditch.start).norm(), g.barrier_m, 1e-9);
      EXPECT_NEAR(std::abs((ditch.end - ditch.start).normalized().dot((b - a).normalized())), 0.0, 1e-9);
      for (std::size_t l = 0; l + 1 < points.size(); ++l)
        if (l != leg) {
          EXPECT_GE(segment_distance(ditch.end, points[l], points[l + 1]), 6.0 + 1.5 - 1e-9) << "seed " << seed;
        }
    }
  }
  EXPECT_GT(gates, legs / 4) << "about leg_fraction of the legs, less those a gate does not fit";
  EXPECT_LE(gates, legs);
  // In the generated world: the trunks are lethal cells and the ditch is its depth below the gap.
  Scenario one = gated;
  for (uint64_t seed = 1; one.zones.empty(); ++seed) {
    one = gated;
    one.seed = seed;
    one = ResolveScenario(one);
  }
  const sim::World world = sim::GenerateWorld(one.world);
  const Eigen::Vector2d c = one.zones[0].center;
  const sim::Ditch& ditch = one.world.features.ditches[0];
  auto at = [&](std::string_view layer, const Eigen::Vector2d& q) { return world.map.AtPosition(layer, q.x(), q.y()); };
  const Eigen::Vector2d ditch_middle = ditch.start + 0.5 * (ditch.end - ditch.start);
  const sim::BaseElevation base(one.world);  // the terrain before the ditches (and the small bumps)
  EXPECT_LT(at(terrain::layers::kElevation, ditch_middle), base(ditch_middle) - 1.0) << "the ditch is vehicle deep";
  EXPECT_NEAR(at(terrain::layers::kElevation, c), base(c), 0.2) << "the gap is at ground level";
  EXPECT_FALSE(at(terrain::layers::kLethal, c) > 0.0) << "the gap is open";
  int lethal_trunks = 0;
  for (const sim::Tree& t : one.world.features.trees)
    if ((t.position - c).norm() < g.barrier_m + 5.0) lethal_trunks += at(terrain::layers::kLethal, t.position) > 0.0;
  EXPECT_GE(lethal_trunks, static_cast<int>(g.barrier_m / 2.5));
  // Bad fields are named.
  const std::pair<const char*, const char*> bad[] = {
      {"procedural: {gates: {gap_m: [5, 3]}}\n", "procedural.gates.gap_m"},
      {"procedural: {gates: {leg_fraction: 1.5}}\n", "procedural.gates.leg_fraction"},
      {"procedural: {gates: {barrier_m: 0}}\n", "procedural.gates.barrier_m"},
      {"procedural: {gates: {hill_m: [-1, 2]}}\n", "procedural.gates.hill_m"},
      {"procedural: {gates: {leg_fracton: 0.5}}\n", "leg_fracton"}};
  for (const auto& [text, field] : bad) EXPECT_NE(ScenarioErrorOf(text).find(field), std::string::npos) << text;
}

TEST(RunReport, WritesWhatTheFiguresAndCompareRead) {
  const runtime::BeliefModel model = runtime::BeliefModel::Load(std::string(BELIEFDRIVE_SOURCE_DIR) + "/models/bline.bdm");
  Scenario s = ShortScenario();
  s.time_limit_s = 2.0;
  s.prediction_times_s = {0.4, 1.0};
  s.zones = {{"near", Eigen::Vector2d(0.0, 0.0), 3.0}};
  control::ControllerConfig c = TestController();
  c.mppi.samples = 32;
  c.mppi.horizon = 40;
  DriveResult r = RunDrive(s, model, c);
  ASSERT_EQ(r.predictions.size(), 2u);
  EXPECT_EQ(r.predictions[0].mean.size(), 41u);
  // Sigma points: the mean and mean +/- c S_j, so the points' mean is the mean (in x, y).
  const Prediction& p = r.predictions[1];
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (const Eigen::Vector2d& q : p.sigma_points[20]) centre += q / 9.0;
  EXPECT_NEAR((centre - p.mean[20].head<2>()).norm(), 0.0, 1e-9);
  EXPECT_GT(p.covariance[40](0, 0), p.covariance[1](0, 0)) << "the position uncertainty grows along the horizon";
  io::TempDir dir("drive_report");
  const std::string a = (dir.path() / "run_a").string(), b = (dir.path() / "run_b").string();
  r.summary.controller = "default";
  WriteRunReport(r, a);
  r.summary.controller = "other";
  r.summary.mean_speed_mps = 4.25;
  r.summary.safe_stops = 3;
  r.summary.stalls = 2;
  r.summary.recovery_s = 20.0;
  r.summary.close_calls = 17;
  r.summary.min_tree_clearance_m = 0.4321;
  r.summary.limit_violations = 5;
  WriteRunReport(r, b);
  for (const char* f : {"summary.json", "log.csv", "report.json", "predictions.csv", "plan_costs.csv", "world_preview.png"})
    EXPECT_TRUE(std::filesystem::exists(std::filesystem::path(a) / f)) << f;
  const io::CsvTable predictions = io::ReadCsv((std::filesystem::path(a) / "predictions.csv").string());
  EXPECT_EQ(predictions.rows(), 82u);
  // The plan and stopping instead, per prediction time: at 1 s the vehicle is starting to move
  // (from rest at 0 s), and the plan covers more ground than full brake from the same state.
  const io::CsvTable plans = io::ReadCsv((std::filesystem::path(a) / "plan_costs.csv").string());
  ASSERT_EQ(plans.rows(), 4u);
  const std::vector<double> total = plans.Column("total"), running = plans.Column("running");
  const std::vector<double> terminal = plans.Column("terminal"), distance = plans.Column("distance_m");
  for (std::size_t row = 0; row < 4; ++row) EXPECT_NEAR(total[row], running[row] + terminal[row], 1e-6 * (1 + std::abs(total[row])));
  EXPECT_EQ(plans.Column("plan")[3], 1.0);
  EXPECT_GT(distance[2], 2.0 * distance[3]) << "plan " << distance[2] << " m, stop " << distance[3] << " m";
  EXPECT_NEAR(total[2], p.plan.total(), 1e-3 * (1 + std::abs(total[2])));
  const CompareResult cmp = CompareRuns({a, b}, {}, (dir.path() / "cmp").string());
  EXPECT_NE(cmp.markdown.find("| run_a |"), std::string::npos) << cmp.markdown;
  EXPECT_NE(cmp.markdown.find("| other |"), std::string::npos) << cmp.markdown;
  EXPECT_NE(cmp.markdown.find("| 4.25 |"), std::string::npos) << cmp.markdown;
  EXPECT_NE(cmp.markdown.find("| 3 | 2 | 17 | 0.43 | 5 |"), std::string::npos)
      << cmp.markdown;  // safe stops, stalls .. limit violations
  io::YamlMap b_summary = io::LoadYamlFile((std::filesystem::path(b) / "summary.json").string()).Map();
  EXPECT_EQ(b_summary.Require<int>("stalls"), 2);
  EXPECT_DOUBLE_EQ(b_summary.Require<double>("recovery_s"), 20.0);
  EXPECT_NE(cmp.markdown.find("zone_near_mean_speed_mps"), std::string::npos) << cmp.markdown;
  EXPECT_TRUE(std::filesystem::exists(dir.path() / "cmp" / "compare.csv"));
  // A run whose summary lacks a field is named with the field.
  const std::string broken = (dir.path() / "broken").string();
  std::filesystem::create_directories(broken);
  io::WriteFileAtomically(broken + "/summary.json", "{\"scenario\": \"x\", \"goal_reached\": true}\n");
  try {
    CompareRuns({a, broken}, {}, (dir.path() / "cmp2").string());
    ADD_FAILURE() << "no error";
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("collisions"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("broken"), std::string::npos) << e.what();
  }
  EXPECT_THROW(CompareRuns({a}, {"x", "y"}, (dir.path() / "cmp3").string()), std::invalid_argument);
}

}  // namespace
}  // namespace beliefdrive::drive
