#include "beliefdrive/control/cost_to_go.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"
#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::control {
namespace {

namespace tl = terrain::layers;
using terrain::GridMap;
using terrain::Index;

constexpr double kInf = std::numeric_limits<double>::infinity();
const double kSqrt2 = std::sqrt(2.0);

// A map of sx x sy cells at `res`, centre `centre`, with lethal = 0 and risk = 0 (open, known).
GridMap OpenMap(int sx, int sy, double res, const Eigen::Vector2d& centre = {0.0, 0.0}) {
  GridMap m("map", centre, {sx * res, sy * res}, res);
  m.Add(tl::kLethal, 0.0f);
  m.Add(tl::kRisk, 0.0f);
  return m;
}

CostToGoOptions Options(double lattice_resolution, bool eight_connected, double risk_weight = 4.0,
                        double unknown_cost = 2.0) {
  CostToGoOptions o;
  o.lattice_resolution = lattice_resolution;
  o.eight_connected = eight_connected;
  o.risk_weight = risk_weight;
  o.unknown_cost = unknown_cost;
  return o;
}

double V(const CostToGo& ctg, int a, int b) {
  return ctg.values()[static_cast<std::size_t>(a + b * ctg.nodes_x())];
}

// Independent reference: aggregates the blocks cell by cell, lists every edge explicitly (lengths
// from the node centres) and relaxes them Bellman-Ford style until nothing changes.
struct Reference {
  int nx = 0, ny = 0;
  std::vector<double> value, cost;
  std::vector<bool> blocked, unknown;
};

Reference BruteForce(const GridMap& map, const Eigen::Vector2d& goal, const CostToGoOptions& o) {
  const int sx = map.size().x(), sy = map.size().y();
  const int stride = std::max(1, static_cast<int>(std::lround(o.lattice_resolution / map.resolution())));
  const double spacing = stride * map.resolution();
  const bool has_lethal = map.Has(tl::kLethal);
  const std::string_view unknown_layer = has_lethal ? tl::kLethal : tl::kElevation;
  Reference r;
  r.nx = (sx + stride - 1) / stride;
  r.ny = (sy + stride - 1) / stride;
  const int n = r.nx * r.ny;
  r.value.assign(n, kInf);
  r.cost.assign(n, 0.0);
  r.blocked.assign(n, false);
  r.unknown.assign(n, false);
  std::vector<Eigen::Vector2d> centre(n);
  const Eigen::Vector2d top = map.position() + map.length() / 2;
  for (int b = 0; b < r.ny; ++b)
    for (int a = 0; a < r.nx; ++a) {
      const int k = a + b * r.nx;
      centre[k] = top - (Eigen::Vector2d(a, b) + Eigen::Vector2d::Constant(0.5)) * spacing;
      double risk = 0.0;
      bool all_unknown = true, blocked = false;
      for (int i = a * stride; i < std::min((a + 1) * stride, sx); ++i)
        for (int j = b * stride; j < std::min((b + 1) * stride, sy); ++j) {
          if (has_lethal && map.At(tl::kLethal, Index(i, j)) > 0.0f) blocked = true;
          if (!std::isnan(map.At(unknown_layer, Index(i, j)))) all_unknown = false;
          if (map.Has(tl::kRisk)) {
            const double v = map.At(tl::kRisk, Index(i, j));
            if (std::isfinite(v)) risk = std::max(risk, v);
          }
        }
      r.blocked[k] = blocked;
      r.unknown[k] = all_unknown;
      r.cost[k] = 1.0 + o.risk_weight * risk + (all_unknown ? o.unknown_cost : 0.0);
    }
  auto free = [&](int a, int b) { return !r.blocked[a + b * r.nx]; };
  struct Edge {
    int from, to;
    double w;
  };
  std::vector<Edge> edges;
  for (int b = 0; b < r.ny; ++b)
    for (int a = 0; a < r.nx; ++a)
      for (int db = -1; db <= 1; ++db)
        for (int da = -1; da <= 1; ++da) {
          const int na = a + da, nb = b + db;
          const bool diagonal = da != 0 && db != 0;
          if ((da == 0 && db == 0) || (diagonal && !o.eight_connected)) continue;
          if (na < 0 || nb < 0 || na >= r.nx || nb >= r.ny) continue;
          if (!free(a, b) || !free(na, nb)) continue;
          if (diagonal && (!free(na, b) || !free(a, nb))) continue;
          const int p = a + b * r.nx, q = na + nb * r.nx;
          edges.push_back({p, q, (centre[p] - centre[q]).norm() * (r.cost[p] + r.cost[q]) / 2});
        }
  // Seeds.
  const double tx = top.x() - goal.x(), ty = top.y() - goal.y();
  if (tx >= 0 && tx < map.length().x() && ty >= 0 && ty < map.length().y()) {
    const int i = static_cast<int>(std::floor(tx / map.resolution()));
    const int j = static_cast<int>(std::floor(ty / map.resolution()));
    const int g = i / stride + (j / stride) * r.nx;
    if (!r.blocked[g]) {
      r.value[g] = 0.0;
    } else {
      double best = kInf;
      for (int k = 0; k < n; ++k)
        if (!r.blocked[k]) best = std::min(best, (centre[k] - goal).norm());
      for (int k = 0; k < n; ++k)
        if (!r.blocked[k] && (centre[k] - goal).norm() <= best * (1 + 1e-9)) r.value[k] = (centre[k] - goal).norm();
    }
  } else {
    for (int b = 0; b < r.ny; ++b)
      for (int a = 0; a < r.nx; ++a)
        if ((a == 0 || b == 0 || a == r.nx - 1 || b == r.ny - 1) && free(a, b))
          r.value[a + b * r.nx] = (centre[a + b * r.nx] - goal).norm();
  }
  for (int iter = 0; iter <= n; ++iter) {
    bool changed = false;
    for (const Edge& e : edges)
      if (r.value[e.from] + e.w < r.value[e.to]) {
        r.value[e.to] = r.value[e.from] + e.w;
        changed = true;
      }
    if (!changed) break;
  }
  return r;
}

// Compares every node; returns the number of finite values (so callers can check coverage).
int ExpectMatches(const CostToGo& ctg, const Reference& r, const std::string& what) {
  EXPECT_EQ(ctg.nodes_x(), r.nx) << what;
  EXPECT_EQ(ctg.nodes_y(), r.ny) << what;
  if (ctg.nodes_x() != r.nx || ctg.nodes_y() != r.ny) return 0;
  int finite = 0;
  for (int b = 0; b < r.ny; ++b)
    for (int a = 0; a < r.nx; ++a) {
      const int k = a + b * r.nx;
      const double v = V(ctg, a, b), ref = r.value[k];
      EXPECT_EQ(ctg.Blocked(a, b), r.blocked[k]) << what << " node " << a << "," << b;
      EXPECT_NEAR(ctg.NodeCost(a, b), r.cost[k], 1e-5 * r.cost[k]) << what << " node " << a << "," << b;
      if (std::isinf(ref)) {
        EXPECT_TRUE(std::isinf(v) && v > 0) << what << " node " << a << "," << b << ": " << v;
      } else {
        ++finite;
        EXPECT_NEAR(v, ref, 1e-4 * std::max(1.0, ref)) << what << " node " << a << "," << b;
      }
    }
  return finite;
}


std::string Label(int trial, double lattice, bool eight) {
  return "trial " + std::to_string(trial) + " lattice " + std::to_string(lattice) + (eight ? " 8-conn" : " 4-conn");
}

// Octile (8-connected) or Manhattan (4-connected) node distance [spacings].
double GridDistance(int da, int db, bool eight) {
  da = std::abs(da);
  db = std::abs(db);
  return eight ? std::max(da, db) - std::min(da, db) + kSqrt2 * std::min(da, db) : da + db;
}

Eigen::Vector2d NodeCentre(const GridMap& map, const CostToGo& ctg, int a, int b) {
  const Eigen::Vector2d top = map.position() + map.length() / 2;
  return top - Eigen::Vector2d(a + 0.5, b + 0.5) * ctg.spacing();
}

// --- 1. Dijkstra against brute force on random layouts --------------------------------------------

TEST(CostToGo, MatchesBruteForceOnRandomLayouts) {
  int finite = 0, infinite = 0, unknown_nodes = 0, blocked_goals = 0, off_map_goals = 0;
  for (int trial = 0; trial < 160; ++trial) {
    math::Rng rng(2024, static_cast<uint64_t>(trial));
    const int sx = rng.Bernoulli(0.5) ? 12 : 13, sy = 9;  // odd sizes: partial blocks at stride 2
    const double res = 0.5;
    GridMap map("map", {rng.Uniform(-20, 20), rng.Uniform(-20, 20)}, {sx * res, sy * res}, res);
    const bool elevation_only = trial % 8 == 7;  // unknown from `elevation`, nothing blocked
    const std::string_view known_layer = elevation_only ? tl::kElevation : tl::kLethal;
    map.Add(known_layer, 0.0f);
    if (trial % 5 != 4) map.Add(tl::kRisk, 0.0f);
    // Unknown patches of 2 x 2 cells (so that stride-2 blocks can be all unknown) plus single cells.
    for (int i = 0; i < sx; i += 2)
      for (int j = 0; j < sy; j += 2)
        if (rng.Bernoulli(0.2))
          for (int di = 0; di < 2 && i + di < sx; ++di)
            for (int dj = 0; dj < 2 && j + dj < sy; ++dj) map.At(known_layer, Index(i + di, j + dj)) = NAN;
    for (int i = 0; i < sx; ++i)
      for (int j = 0; j < sy; ++j) {
        float& cell = map.At(known_layer, Index(i, j));
        if (rng.Bernoulli(0.08)) cell = NAN;
        // lethal > 0 blocks; 0 and negative values do not.
        if (!elevation_only && !std::isnan(cell) && rng.Bernoulli(0.15))
          cell = rng.Bernoulli(0.7) ? static_cast<float>(rng.Uniform(0.1, 1.0)) : -0.5f;
        if (map.Has(tl::kRisk)) {
          const double u = rng.Uniform();
          map.At(tl::kRisk, Index(i, j)) =
              u < 0.05 ? NAN : u < 0.1 ? -1.0f : static_cast<float>(rng.Uniform(0.0, 1.5));
        }
      }
    const Eigen::Vector2d top = map.position() + map.length() / 2;
    Eigen::Vector2d goal;
    if (rng.Bernoulli(0.7)) {
      goal = top - Eigen::Vector2d(rng.Uniform(0, map.length().x()), rng.Uniform(0, map.length().y()));
    } else {  // off the map: beyond a side or a corner
      goal = top - Eigen::Vector2d(rng.Uniform(-4, map.length().x() + 4), rng.Uniform(-4, map.length().y() + 4));
      if (map.IsInside(goal)) goal.x() = top.x() + rng.Uniform(0.1, 3.0);
    }
    off_map_goals += map.IsInside(goal) ? 0 : 1;
    for (const double lattice : {0.5, 1.0})  // stride 1 and 2
      for (const bool eight : {true, false}) {
        const CostToGoOptions o = Options(lattice, eight, rng.Uniform(0, 5), rng.Uniform(0, 4));
        CostToGo ctg;
        ctg.Build(map, goal, o);
        EXPECT_DOUBLE_EQ(ctg.spacing(), lattice);
        const Reference r = BruteForce(map, goal, o);
        const int f = ExpectMatches(ctg, r, Label(trial, lattice, eight));
        finite += f;
        infinite += r.nx * r.ny - f;
        unknown_nodes += static_cast<int>(std::count(r.unknown.begin(), r.unknown.end(), true));
        if (!elevation_only && map.IsInside(goal) && lattice == 1.0) {
          const Index g = *map.IndexOf(goal);
          blocked_goals += r.blocked[g.x() / 2 + (g.y() / 2) * r.nx] ? 1 : 0;
        }
      }
  }
  // The layouts exercise every case.
  EXPECT_GT(finite, 10000);
  EXPECT_GT(infinite, 1000);
  EXPECT_GT(unknown_nodes, 500);
  EXPECT_GT(blocked_goals, 5);
  EXPECT_GT(off_map_goals, 20);
}

// --- 2. Closed forms on an open map ----------------------------------------------------------------

TEST(CostToGo, OpenMapGoalOnMapIsOctileOrManhattan) {
  // 20 x 15 cells at 0.5 m, 1 m lattice: stride 2, 10 x 8 nodes (the last row of blocks partial).
  const GridMap map = OpenMap(20, 15, 0.5, {3.0, -2.0});
  // Node (3, 4) has its centre at top - (3.5, 4.5) = (4.5, -2.75); the goal is in its block.
  const Eigen::Vector2d goal(4.3, -2.6);
  for (const bool eight : {true, false}) {
    CostToGo ctg;
    ctg.Build(map, goal, Options(1.0, eight));
    ASSERT_EQ(ctg.nodes_x(), 10);
    ASSERT_EQ(ctg.nodes_y(), 8);
    EXPECT_EQ(ctg.goal(), goal);
    for (int b = 0; b < 8; ++b)
      for (int a = 0; a < 10; ++a) {
        EXPECT_FLOAT_EQ(ctg.NodeCost(a, b), 1.0f);
        EXPECT_NEAR(V(ctg, a, b), GridDistance(a - 3, b - 4, eight), 1e-5) << a << "," << b << " eight " << eight;
      }
  }
}

TEST(CostToGo, OpenMapGoalOffMapBorderIsEuclidean) {
  const GridMap map = OpenMap(20, 15, 0.5, {3.0, -2.0});
  for (const Eigen::Vector2d& goal : {Eigen::Vector2d(14.0, 4.25), Eigen::Vector2d(3.5, -15.0),
                                     Eigen::Vector2d(-9.0, -1.0)})
    for (const bool eight : {true, false}) {
      CostToGo ctg;
      ctg.Build(map, goal, Options(1.0, eight));
      const int nx = ctg.nodes_x(), ny = ctg.nodes_y();
      for (int b = 0; b < ny; ++b)
        for (int a = 0; a < nx; ++a) {
          const double euclid = (NodeCentre(map, ctg, a, b) - goal).norm();
          if (a == 0 || b == 0 || a == nx - 1 || b == ny - 1) {
            EXPECT_NEAR(V(ctg, a, b), euclid, 1e-5 * euclid) << a << "," << b;
          } else {  // interior: the best border node plus the lattice distance to it
            double best = kInf;
            for (int bb = 0; bb < ny; ++bb)
              for (int aa = 0; aa < nx; ++aa)
                if (aa == 0 || bb == 0 || aa == nx - 1 || bb == ny - 1)
                  best = std::min(best, (NodeCentre(map, ctg, aa, bb) - goal).norm() +
                                            GridDistance(a - aa, b - bb, eight) * ctg.spacing());
            EXPECT_NEAR(V(ctg, a, b), best, 1e-5 * best) << a << "," << b;
            EXPECT_GE(V(ctg, a, b), euclid * (1 - 1e-6));  // equal where the goal is straight along an axis
          }
        }
    }
}

TEST(CostToGo, BlockedGoalNodeStartsFromNearestFreeNodes) {
  GridMap map = OpenMap(10, 10, 1.0);
  map.At(tl::kLethal, Index(5, 5)) = 1.0f;
  CostToGo ctg;
  ctg.Build(map, {-0.5, -0.5}, Options(1.0, true));  // the centre of the blocked cell (5, 5)
  EXPECT_TRUE(ctg.Blocked(5, 5));
  EXPECT_TRUE(std::isinf(V(ctg, 5, 5)));
  // The four axis neighbours are nearest (1 m) and start at that distance.
  EXPECT_NEAR(V(ctg, 4, 5), 1.0, 1e-6);
  EXPECT_NEAR(V(ctg, 6, 5), 1.0, 1e-6);
  EXPECT_NEAR(V(ctg, 5, 4), 1.0, 1e-6);
  EXPECT_NEAR(V(ctg, 5, 6), 1.0, 1e-6);
  EXPECT_NEAR(V(ctg, 4, 4), 2.0, 1e-6);  // not sqrt(2): only the nearest nodes are seeded
  EXPECT_NEAR(V(ctg, 0, 5), 5.0, 1e-6);
}

// --- 3. Walls and enclosures -----------------------------------------------------------------------

TEST(CostToGo, WallWithGapAndEnclosure) {
  GridMap map = OpenMap(20, 20, 1.0);
  for (int j = 0; j < 20; ++j)
    if (j != 15 && j != 16) map.At(tl::kLethal, Index(10, j)) = 1.0f;  // wall across x, gap at j = 15..16
  // A closed box behind the wall: rows 13..18, columns 1..6; its inside is rows 14..17, columns 2..5.
  for (int i = 13; i <= 18; ++i)
    for (int j = 1; j <= 6; ++j)
      if (i == 13 || i == 18 || j == 1 || j == 6) map.At(tl::kLethal, Index(i, j)) = 1.0f;
  const Eigen::Vector2d goal = map.PositionOf(Index(3, 5));
  for (const bool eight : {true, false}) {
    const CostToGoOptions o = Options(1.0, eight);
    CostToGo ctg;
    ctg.Build(map, goal, o);
    ExpectMatches(ctg, BruteForce(map, goal, o), eight ? "8-conn" : "4-conn");
    // Behind the wall, straight across from the goal: the path detours through the gap.
    const double straight = (map.PositionOf(Index(12, 10)) - goal).norm();
    EXPECT_GT(V(ctg, 12, 10), straight + 5.0);
    EXPECT_TRUE(std::isfinite(V(ctg, 12, 10)));
    EXPECT_TRUE(ctg.Blocked(10, 3));
    EXPECT_TRUE(std::isinf(V(ctg, 10, 3)));
    for (int i = 14; i <= 17; ++i)
      for (int j = 2; j <= 5; ++j) {
        EXPECT_FALSE(ctg.Blocked(i, j));
        EXPECT_TRUE(std::isinf(V(ctg, i, j))) << i << "," << j;
        const Eigen::Vector2d p = map.PositionOf(Index(i, j));
        EXPECT_TRUE(std::isinf(ctg.At(p.x() + 0.2, p.y() - 0.3)));
      }
  }
}

// --- 4. No corner cutting --------------------------------------------------------------------------

TEST(CostToGo, DiagonalWallOfTouchingBlockedNodesSeparates) {
  GridMap map = OpenMap(10, 10, 1.0);
  for (int k = 0; k < 10; ++k) map.At(tl::kLethal, Index(k, k)) = 1.0f;  // touching only at corners
  CostToGo ctg;
  ctg.Build(map, map.PositionOf(Index(7, 2)), Options(1.0, true));
  for (int b = 0; b < 10; ++b)
    for (int a = 0; a < 10; ++a) {
      // Finite on the goal's side; +inf on the wall and beyond it.
      EXPECT_EQ(std::isfinite(V(ctg, a, b)), a > b) << a << "," << b;
    }
}

TEST(CostToGo, DiagonalNeedsBothPassedNodesFree) {
  GridMap map = OpenMap(10, 10, 1.0);
  map.At(tl::kLethal, Index(4, 4)) = 1.0f;
  CostToGo ctg;
  const Eigen::Vector2d goal = map.PositionOf(Index(5, 4));
  ctg.Build(map, goal, Options(1.0, true));
  // (5, 4) -> (4, 5) would pass the corner of (4, 4): the path goes round through (5, 5).
  EXPECT_NEAR(V(ctg, 4, 5), 2.0, 1e-6);
  EXPECT_NEAR(V(ctg, 6, 5), kSqrt2, 1e-6);  // a diagonal past two free nodes is allowed
  // Two diagonally touching blocked nodes: no slipping between them.
  map.At(tl::kLethal, Index(5, 5)) = 1.0f;
  const CostToGoOptions o = Options(1.0, true);
  ctg.Build(map, goal, o);
  ExpectMatches(ctg, BruteForce(map, goal, o), "two blocked");
  EXPECT_GT(V(ctg, 4, 5), 3.0);
  EXPECT_TRUE(std::isfinite(V(ctg, 4, 5)));
}

// --- 5. Risk and unknown costs on a corridor -------------------------------------------------------

TEST(CostToGo, RiskAndUnknownCostOnCorridor) {
  // 30 x 3 cells; lethal side walls at j = 0 and j = 2 leave the corridor j = 1 along -x.
  GridMap map = OpenMap(30, 3, 1.0);
  for (int i = 0; i < 30; ++i) {
    map.At(tl::kLethal, Index(i, 0)) = 1.0f;
    map.At(tl::kLethal, Index(i, 2)) = 1.0f;
  }
  for (int i = 10; i < 20; ++i) map.At(tl::kRisk, Index(i, 1)) = 0.25f;
  for (int i = 20; i < 25; ++i) map.At(tl::kLethal, Index(i, 1)) = NAN;  // unknown
  map.At(tl::kRisk, Index(3, 1)) = NAN;    // counts as 0
  map.At(tl::kRisk, Index(4, 1)) = -1.0f;  // counts as 0
  const Eigen::Vector2d goal = map.PositionOf(Index(0, 1));
  for (const auto& [weight, unknown] : {std::pair{4.0, 2.0}, std::pair{0.0, 0.0}, std::pair{1.0, 7.0}}) {
    const double w = weight, u = unknown;  // plain copies for the lambda
    CostToGo ctg;
    ctg.Build(map, goal, Options(1.0, true, w, u));
    auto c = [&](int i) { return 1.0 + (i >= 10 && i < 20 ? w * 0.25 : 0.0) + (i >= 20 && i < 25 ? u : 0.0); };
    double expected = 0.0;
    for (int i = 0; i < 30; ++i) {
      if (i > 0) expected += (c(i - 1) + c(i)) / 2;
      EXPECT_NEAR(ctg.NodeCost(i, 1), c(i), 1e-6) << i;
      EXPECT_NEAR(V(ctg, i, 1), expected, 1e-5 * std::max(1.0, expected)) << i << " w " << w << " u " << u;
    }
    if (w == 4.0) {
      EXPECT_NEAR(V(ctg, 29, 1), 49.0, 1e-4);  // 9 + 1.5 + 18 + 2.5 + 12 + 2 + 4 (by hand)
    }
    if (w == 0.0) {
      EXPECT_NEAR(V(ctg, 29, 1), 29.0, 1e-4);
    }
  }
}

TEST(CostToGo, SlopeCostsAndBlocksSteepGround) {
  // 30 x 3 cells at 1 m: the corridor j = 1 (walls at j = 0, 2), with a bank at i = 10..12 of
  // slope 0.4 rad and a wall at i = 20 of 1.0 rad (normal_z = cos(slope)); NaN counts as flat.
  GridMap map = OpenMap(30, 3, 1.0);
  map.Add(tl::kNormalZ, 1.0f);
  for (int i = 0; i < 30; ++i) {
    map.At(tl::kLethal, Index(i, 0)) = 1.0f;
    map.At(tl::kLethal, Index(i, 2)) = 1.0f;
  }
  for (int i = 10; i < 13; ++i) map.At(tl::kNormalZ, Index(i, 1)) = std::cos(0.4f);
  map.At(tl::kNormalZ, Index(20, 1)) = std::cos(1.0f);
  map.At(tl::kNormalZ, Index(5, 1)) = NAN;
  const Eigen::Vector2d goal = map.PositionOf(Index(0, 1));
  CostToGoOptions o = Options(1.0, true, 0.0, 0.0);
  CostToGo flat;
  flat.Build(map, goal, o);  // both slope options 0: the normals are not read
  EXPECT_NEAR(V(flat, 29, 1), 29.0, 1e-4);
  o.slope_weight = 5.0;
  CostToGo weighted;
  weighted.Build(map, goal, o);
  auto c = [](int i) { return 1.0 + 5.0 * (i >= 10 && i < 13 ? 0.4 : i == 20 ? 1.0 : 0.0); };
  double expected = 0.0;
  for (int i = 1; i < 30; ++i) expected += (c(i - 1) + c(i)) / 2;
  EXPECT_NEAR(weighted.NodeCost(11, 1), c(11), 1e-5);
  EXPECT_NEAR(V(weighted, 29, 1), expected, 1e-4 * expected);
  o.max_slope = 0.6;  // the 1.0 rad wall is impassable, the 0.4 rad bank is not
  CostToGo limited;
  limited.Build(map, goal, o);
  EXPECT_TRUE(std::isfinite(V(limited, 19, 1)));
  EXPECT_EQ(V(limited, 21, 1), std::numeric_limits<double>::infinity());
  std::string error;
  o.max_slope = 2.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("cost_to_go.max_slope"), std::string::npos) << error;
  o.max_slope = 0.0;
  o.slope_weight = -1.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("cost_to_go.slope_weight"), std::string::npos) << error;
}

// --- 6. Queries ------------------------------------------------------------------------------------

TEST(CostToGo, AtInterpolatesAndExtends) {
  GridMap map = OpenMap(10, 10, 1.0);  // top = (5, 5); node (a, b) at (4.5 - a, 4.5 - b)
  map.At(tl::kLethal, Index(7, 7)) = 1.0f;
  CostToGo ctg;
  EXPECT_TRUE(std::isinf(ctg.At(0.0, 0.0)));  // before Build
  EXPECT_FALSE(ctg.built());
  ctg.Build(map, {4.5, 4.5}, Options(1.0, true));  // goal at node (0, 0)
  ASSERT_TRUE(ctg.built());
  auto octile = [](int a, int b) { return GridDistance(a, b, true); };

  // Node centres give the node values.
  EXPECT_NEAR(ctg.At(4.5 - 2, 4.5 - 3), octile(2, 3), 1e-6);
  // Between nodes (2..3, 3..4) at (u, v) = (2.25, 3.5): x = 5 - 2.75, y = 5 - 4.
  const double at_b3 = 0.75 * octile(2, 3) + 0.25 * octile(3, 3);
  const double at_b4 = 0.75 * octile(2, 4) + 0.25 * octile(3, 4);
  EXPECT_NEAR(ctg.At(2.25, 1.0), 0.5 * at_b3 + 0.5 * at_b4, 1e-5);
  EXPECT_NEAR(0.5 * at_b3 + 0.5 * at_b4, 4.431981, 1e-5);  // the same by hand

  // Inside the lethal block (7, 7): +inf anywhere in it.
  EXPECT_TRUE(std::isinf(ctg.At(-2.5, -2.5)));
  EXPECT_TRUE(std::isinf(ctg.At(-2.05, -2.95)));
  // Next to it, the stencil holds the blocked node: V of the nearest node (6, 7), not inf.
  EXPECT_EQ(ctg.At(-1.9, -2.3), static_cast<float>(V(ctg, 6, 7)));
  EXPECT_TRUE(std::isfinite(V(ctg, 6, 7)));

  // Outside the map: nearest border node plus the distance to it.
  EXPECT_NEAR(ctg.At(8.0, -0.5), octile(0, 5) + 3.5, 1e-5);     // beyond +x, level with node (0, 5)
  EXPECT_NEAR(ctg.At(8.0, 9.5), std::hypot(3.5, 5.0), 1e-5);   // beyond the +x,+y corner: node (0, 0)
  EXPECT_NEAR(ctg.At(-7.0, 0.5), V(ctg, 9, 4) + 2.5, 1e-5);    // beyond -x: node (9, 4)
  // On the map but outside the node rectangle (within half a spacing of the border): the same rule.
  EXPECT_NEAR(ctg.At(4.8, 1.2), octile(0, 3) + std::hypot(0.3, 0.3), 1e-5);

  // Non-finite input, and far-away finite input (no overflow in the index arithmetic).
  EXPECT_TRUE(std::isinf(ctg.At(NAN, 0.0)));
  EXPECT_TRUE(std::isinf(ctg.At(0.0, NAN)));
  EXPECT_TRUE(std::isinf(ctg.At(std::numeric_limits<double>::infinity(), 0.0)));
  EXPECT_TRUE(std::isinf(ctg.At(1e300, -1e300)));
  EXPECT_TRUE(std::isinf(ctg.At(-std::numeric_limits<double>::max(), 0.0)));
}

TEST(CostToGo, AtOnCoarseLatticeWithPartialBlocks) {
  // 5 x 5 cells at 1 m, 2 m lattice: 3 x 3 nodes, the last row and column of blocks 1 cell wide.
  GridMap map = OpenMap(5, 5, 1.0);  // top = (2.5, 2.5); node (a, b) at (1.5 - 2a, 1.5 - 2b)
  map.At(tl::kLethal, Index(4, 4)) = 1.0f;  // blocks the partial corner node (2, 2)
  CostToGo ctg;
  ctg.Build(map, {1.5, 1.5}, Options(2.0, true));
  ASSERT_EQ(ctg.nodes_x(), 3);
  EXPECT_DOUBLE_EQ(ctg.spacing(), 2.0);
  EXPECT_TRUE(ctg.Blocked(2, 2));
  EXPECT_TRUE(std::isinf(ctg.At(-2.0, -2.0)));  // the blocked cell, inside the partial block
  // Node (2, *) has its centre at x = -2.5, on the map's -x border: points near it are still
  // inside the node rectangle and interpolate.
  // At (u, v) = (1.75, 0.75), x = 2.5 - 4.5, y = 2.5 - 2.5; the stencil is nodes (1..2, 0..1).
  const double row0 = 0.25 * V(ctg, 1, 0) + 0.75 * V(ctg, 2, 0), row1 = 0.25 * V(ctg, 1, 1) + 0.75 * V(ctg, 2, 1);
  EXPECT_NEAR(ctg.At(-2.0, 0.0), 0.25 * row0 + 0.75 * row1, 1e-5);
  EXPECT_NEAR(V(ctg, 2, 1), 2.0 * (2.0 + kSqrt2 - 1.0), 1e-5);  // octile (2, 1) x 2 m
}

// --- 6b. Gradient and heading term -------------------------------------------------------------------

// grad V against central differences of At over one node spacing: at node centres At returns the
// node values, so the difference is the definition's own stencil computed through the public query.
TEST(CostToGo, GradientIsTheCentralDifferenceOfTheLattice) {
  GridMap map = OpenMap(24, 20, 1.0);  // top = (12, 10); node (a, b) at (11.5 - a, 9.5 - b)
  for (int j = 0; j < 20; ++j)
    if (j < 12 || j > 14) map.At(tl::kLethal, Index(9, j)) = 1.0f;  // a wall across x with a gap
  for (int i = 14; i < 20; ++i)
    for (int j = 3; j < 8; ++j) map.At(tl::kRisk, Index(i, j)) = 0.6f;
  const Eigen::Vector2d goal = map.PositionOf(Index(3, 4));
  CostToGo ctg;
  ctg.Build(map, goal, Options(1.0, true));
  const double s = ctg.spacing();
  int central = 0, one_sided = 0;
  for (int b = 0; b < ctg.nodes_y(); ++b)
    for (int a = 0; a < ctg.nodes_x(); ++a) {
      if (!std::isfinite(V(ctg, a, b))) continue;
      const double x = 12.0 - (a + 0.5) * s, y = 10.0 - (b + 0.5) * s;
      auto derivative = [&](double plus, double minus, double here) {  // the values at +s, -s and 0
        if (std::isfinite(plus) && std::isfinite(minus)) return (plus - minus) / (2.0 * s);
        if (std::isfinite(plus)) return (plus - here) / s;
        if (std::isfinite(minus)) return (here - minus) / s;
        return 0.0;
      };
      // Off the lattice (past the border nodes) At extends by distance; the gradient's stencil
      // only uses nodes, so treat those neighbours as missing.
      const double here = ctg.At(x, y);
      const double xp = a > 0 ? ctg.At(x + s, y) : kInf, xm = a + 1 < ctg.nodes_x() ? ctg.At(x - s, y) : kInf;
      const double yp = b > 0 ? ctg.At(x, y + s) : kInf, ym = b + 1 < ctg.nodes_y() ? ctg.At(x, y - s) : kInf;
      const Eigen::Vector2f g = ctg.Gradient(x, y);
      EXPECT_NEAR(g.x(), derivative(xp, xm, here), 1e-4) << a << "," << b;
      EXPECT_NEAR(g.y(), derivative(yp, ym, here), 1e-4) << a << "," << b;
      (std::isfinite(xp) && std::isfinite(xm) ? central : one_sided) += 1;
    }
  EXPECT_GT(central, 300);
  EXPECT_GT(one_sided, 20);  // beside the wall and on the border
  // Between nodes: bilinear in the node gradients (u = 4.25, v = 6.5 from the corner).
  const Eigen::Vector2f g00 = ctg.Gradient(11.5 - 4, 9.5 - 6), g10 = ctg.Gradient(11.5 - 5, 9.5 - 6);
  const Eigen::Vector2f g01 = ctg.Gradient(11.5 - 4, 9.5 - 7), g11 = ctg.Gradient(11.5 - 5, 9.5 - 7);
  const Eigen::Vector2f mid = 0.5f * (0.75f * g00 + 0.25f * g10) + 0.5f * (0.75f * g01 + 0.25f * g11);
  EXPECT_NEAR((ctg.Gradient(11.5 - 4.25, 9.5 - 6.5) - mid).norm(), 0.0, 1e-5);
  // Beyond the map: the straight-line extension's gradient, a unit vector away from the border node.
  const Eigen::Vector2f out = ctg.Gradient(20.0, 9.5 - 3);  // level with node (0, 3)
  EXPECT_NEAR(out.x(), 1.0, 1e-6);
  EXPECT_NEAR(out.y(), 0.0, 1e-6);
  const double h = 1e-3;  // and the finite difference of At there
  EXPECT_NEAR((ctg.At(20.0 + h, 6.5) - ctg.At(20.0 - h, 6.5)) / (2 * h), 1.0, 2e-2);
  // Behind the wall (x < 2.5) the descent leads to the gap (y = -2.5..-4.5), not straight at the
  // goal (8.5, 5.5): from (-9.5, 4.5) the way down has a clear -y part.
  const Eigen::Vector2f behind = ctg.Gradient(11.5 - 21, 9.5 - 5);
  EXPECT_GT(behind.y(), 0.25f * behind.norm()) << "V grows towards +y: the way down is to -y, the gap";
  EXPECT_LT(behind.x(), -0.25f * behind.norm()) << "and towards +x, below the risk patch to the gap";
  EXPECT_EQ(CostToGo{}.Gradient(0.0, 0.0), Eigen::Vector2f::Zero());
  EXPECT_EQ(ctg.Gradient(NAN, 0.0), Eigen::Vector2f::Zero());
}

TEST(CostToGo, HeadingCostIsZeroFacingTheDescentAndTwiceTheWeightFacingAway) {
  const GridMap map = OpenMap(40, 20, 1.0);  // top = (20, 10)
  CostToGoOptions o = Options(1.0, true);
  o.heading_weight = 6.0;
  CostToGo ctg;
  EXPECT_EQ(ctg.HeadingCost(0.0, 0.0, 0.0), 0.0f) << "before Build";
  ctg.Build(map, {-15.5, 0.5}, o);  // the goal node's centre; the point below lies on its row
  EXPECT_DOUBLE_EQ(ctg.heading_weight(), 6.0);
  const double x = 10.5, y = 0.5;  // along the axis the octile gradient is exactly (1, 0)
  EXPECT_NEAR(ctg.HeadingCost(x, y, std::numbers::pi), 0.0, 1e-5) << "facing the goal";
  EXPECT_NEAR(ctg.HeadingCost(x, y, 0.0), 12.0, 1e-4) << "facing away";
  EXPECT_NEAR(ctg.HeadingCost(x, y, std::numbers::pi / 2), 6.0, 1e-4);
  EXPECT_NEAR(ctg.HeadingCost(x, y, -std::numbers::pi / 2), 6.0, 1e-4);
  EXPECT_NEAR(ctg.HeadingCost(x, y, 2.0), 6.0 * (1.0 - std::cos(2.0 - std::numbers::pi)), 1e-4);
  // On the goal node V is symmetric, its central difference 0: no heading to pay for.
  EXPECT_NEAR(ctg.HeadingCost(-15.5, 0.5, 0.3), 0.0, 1e-6);
  EXPECT_EQ(ctg.HeadingCost(x, y, NAN), 0.0f);
  // A tolerance: headings within it of the descent cost nothing, the rest cos(tol) - cos(error).
  CostToGoOptions tolerant = o;
  tolerant.heading_tolerance = std::numbers::pi / 4;
  CostToGo tol;
  tol.Build(map, {-15.5, 0.5}, tolerant);
  const double c45 = std::cos(std::numbers::pi / 4);
  EXPECT_NEAR(tol.HeadingCost(x, y, std::numbers::pi - 0.7), 0.0, 1e-6) << "0.7 rad off: inside the tolerance";
  EXPECT_NEAR(tol.HeadingCost(x, y, std::numbers::pi - 1.2), 6.0 * (c45 - std::cos(1.2)), 1e-4);
  EXPECT_NEAR(tol.HeadingCost(x, y, 0.0), 6.0 * (1.0 + c45), 1e-4) << "facing away";
  EXPECT_NEAR(tol.HeadingCost(x, y, std::numbers::pi / 2), 6.0 * c45, 1e-4);
  // heading_weight 0 (the default) switches it off; At is unchanged by the weight.
  CostToGo off;
  off.Build(map, {-15.5, 0.5}, Options(1.0, true));
  EXPECT_EQ(off.HeadingCost(x, y, 0.0), 0.0f);
  EXPECT_EQ(off.At(x, y), ctg.At(x, y));
}

// --- 7. Validation ---------------------------------------------------------------------------------

TEST(CostToGo, RejectsInvalidOptionsNamingTheField) {
  std::string error;
  EXPECT_TRUE(CostToGoOptions{}.IsValid(&error));
  EXPECT_TRUE(CostToGoOptions{}.IsValid(nullptr));
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  struct Case {
    CostToGoOptions options;
    const char* field;
  };
  std::vector<Case> cases;
  for (const double v : {0.0, -1.0, nan, inf}) cases.push_back({Options(v, true), "lattice_resolution"});
  for (const double v : {-0.1, nan, inf}) cases.push_back({Options(1.0, true, v, 2.0), "risk_weight"});
  for (const double v : {-0.1, nan, inf}) cases.push_back({Options(1.0, true, 4.0, v), "unknown_cost"});
  for (const double v : {-0.1, nan, inf}) {
    cases.push_back({Options(1.0, true), "heading_weight"});
    cases.back().options.heading_weight = v;
  }
  for (const double v : {-0.1, nan, 3.2}) {
    cases.push_back({Options(1.0, true), "heading_tolerance"});
    cases.back().options.heading_tolerance = v;
  }
  const GridMap map = OpenMap(10, 10, 1.0);
  for (const Case& c : cases) {
    error.clear();
    EXPECT_FALSE(c.options.IsValid(&error)) << c.field;
    EXPECT_NE(error.find(std::string("cost_to_go.") + c.field), std::string::npos) << error;
    CostToGo ctg;
    try {
      ctg.Build(map, {0.0, 0.0}, c.options);
      ADD_FAILURE() << "no throw for " << c.field;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(c.field), std::string::npos) << e.what();
    }
    EXPECT_FALSE(ctg.built());
  }
}

TEST(CostToGo, RejectsBadGoalAndMapKeepingThePreviousLattice) {
  const GridMap map = OpenMap(10, 10, 1.0);
  CostToGo ctg;
  ctg.Build(map, {4.5, 4.5}, CostToGoOptions{});
  const std::vector<float> before(ctg.values().begin(), ctg.values().end());
  try {
    ctg.Build(map, {NAN, 0.0}, CostToGoOptions{});
    ADD_FAILURE() << "no throw for a NaN goal";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("goal"), std::string::npos) << e.what();
  }
  GridMap no_layers("map", {0.0, 0.0}, {10.0, 10.0}, 1.0);
  no_layers.Add(tl::kRisk, 0.0f);  // neither lethal nor elevation
  try {
    ctg.Build(no_layers, {0.0, 0.0}, CostToGoOptions{});
    ADD_FAILURE() << "no throw for a map without lethal and elevation";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("lethal"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("elevation"), std::string::npos) << e.what();
  }
  ASSERT_TRUE(ctg.built());
  EXPECT_EQ(std::vector<float>(ctg.values().begin(), ctg.values().end()), before);
  EXPECT_EQ(ctg.goal(), Eigen::Vector2d(4.5, 4.5));
  // An elevation-only map is accepted (nothing blocked).
  GridMap elevation_only("map", {0.0, 0.0}, {10.0, 10.0}, 1.0);
  elevation_only.Add(tl::kElevation, 0.0f);
  EXPECT_NO_THROW(ctg.Build(elevation_only, {0.0, 0.0}, CostToGoOptions{}));
}

}  // namespace
}  // namespace beliefdrive::control
