#include "beliefdrive/sim/world.h"


#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>

#include <gtest/gtest.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"
#include "beliefdrive/terrain/grid_map_io.h"
#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::sim {
namespace {

namespace fs = std::filesystem;
namespace L = terrain::layers;
using Eigen::Vector2d;

constexpr WorldType kTypes[] = {WorldType::kDesert, WorldType::kRanch, WorldType::kSage, WorldType::kDunes};
constexpr uint64_t kSeeds[] = {1, 2, 3};

WorldOptions Small(WorldType type, uint64_t seed) {
  WorldOptions o;
  o.type = type;
  o.seed = seed;
  o.size_m = 60.0;
  o.resolution_m = 0.5;
  return o;
}

// Small worlds are generated once per (type, seed) and shared by the tests.
const World& Cached(WorldType type, uint64_t seed) {
  static std::map<std::pair<int, uint64_t>, World> cache;
  const auto key = std::make_pair(static_cast<int>(type), seed);
  auto it = cache.find(key);
  if (it == cache.end()) it = cache.emplace(key, GenerateWorld(Small(type, seed))).first;
  return it->second;
}

std::string Name(WorldType t, uint64_t seed) { return std::string(WorldTypeName(t)) + " seed " + std::to_string(seed); }

double SegmentDistance(const Vector2d& p, const Vector2d& a, const Vector2d& b) {
  const Vector2d ab = b - a;
  const double t = std::clamp((p - a).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
  return (p - (a + t * ab)).norm();
}
double PolylineDistance(const Vector2d& p, const std::vector<Vector2d>& pts) {
  double d = std::numeric_limits<double>::infinity();
  for (std::size_t k = 0; k + 1 < pts.size(); ++k) d = std::min(d, SegmentDistance(p, pts[k], pts[k + 1]));
  return d;
}
// The documented footprint rule: the disc overlaps the cell square.
bool Touches(const Vector2d& c, double r, const Vector2d& cell, double res) {
  const double dx = std::max(std::abs(c.x() - cell.x()) - 0.5 * res, 0.0);
  const double dy = std::max(std::abs(c.y() - cell.y()) - 0.5 * res, 0.0);
  return dx * dx + dy * dy < r * r;
}

template <typename F>
void ForCells(const terrain::GridMap& m, F&& f) {
  for (int j = 0; j < m.size().y(); ++j)
    for (int i = 0; i < m.size().x(); ++i) f(i, j, m.PositionOf(terrain::Index(i, j)));
}

std::string ReadFile(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}
void WriteFile(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << bytes;
}

using io::TempDir;  // unique per test (mkdtemp), removed with it

// Expects fn() to throw io::InputError naming `file` and containing `text`.
template <typename F>
void ExpectInputError(F&& fn, const std::string& file, const std::string& text) {
  try {
    fn();
    ADD_FAILURE() << "no InputError; expected one naming " << file << " with '" << text << "'";
  } catch (const io::InputError& e) {
    EXPECT_EQ(e.file(), file) << e.what();
    EXPECT_NE(std::string(e.what()).find(file), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(text), std::string::npos) << "expected '" << text << "' in: " << e.what();
  }
}

// --- options, names, tables -----------------------------------------------------------------------

TEST(WorldOptions, Validation) {
  std::string why;
  EXPECT_TRUE(WorldOptions{}.IsValid(&why)) << why;
  EXPECT_TRUE(Small(WorldType::kSage, 1).IsValid(&why)) << why;
  auto bad = [](auto edit, const char* text) {
    WorldOptions o = Small(WorldType::kRanch, 1);
    edit(o);
    std::string error;
    EXPECT_FALSE(o.IsValid(&error)) << text;
    EXPECT_NE(error.find(text), std::string::npos) << error;
    EXPECT_THROW(GenerateWorld(o), std::invalid_argument);
  };
  bad([](WorldOptions& o) { o.size_m = 20.0; }, "size_m");
  bad([](WorldOptions& o) { o.size_m = std::numeric_limits<double>::quiet_NaN(); }, "size_m");
  bad([](WorldOptions& o) { o.resolution_m = 0.0; }, "resolution_m");
  bad([](WorldOptions& o) { o.size_m = 100.0, o.resolution_m = 0.3; }, "multiple");
  bad([](WorldOptions& o) { o.size_m = 2000.0, o.resolution_m = 0.05; }, "cells");
  bad([](WorldOptions& o) { o.type = static_cast<WorldType>(7); }, "type");
}

TEST(WorldType, NamesRoundTripAndUnknownThrows) {
  for (const WorldType t : kTypes) EXPECT_EQ(ParseWorldType(WorldTypeName(t)), t);
  try {
    ParseWorldType("moon");
    ADD_FAILURE() << "moon accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'moon'"), std::string::npos) << e.what();
  }
}

TEST(TerrainClass, FrictionTable) {
  EXPECT_EQ(TerrainFriction(TerrainClass::kDirt), 0.8);
  EXPECT_EQ(TerrainFriction(TerrainClass::kSand), 0.55);
  EXPECT_EQ(TerrainFriction(TerrainClass::kGrass), 0.65);
  EXPECT_EQ(TerrainFriction(TerrainClass::kMud), 0.3);
  EXPECT_EQ(TerrainFriction(TerrainClass::kRock), 0.9);
  EXPECT_EQ(TerrainFriction(TerrainClass::kWater), 0.35);
  EXPECT_STREQ(TerrainClassName(TerrainClass::kMud), "mud");
}

// --- determinism ------------------------------------------------------------------------------

TEST(WorldDeterminism, SameSeedGivesIdenticalBytes) {
  for (const WorldType t : kTypes) {
    const World a = GenerateWorld(Small(t, 42)), b = GenerateWorld(Small(t, 42));
    EXPECT_EQ(terrain::EncodeGridMap(a.map), terrain::EncodeGridMap(b.map)) << WorldTypeName(t);
    EXPECT_EQ(EncodeWorldYaml(a), EncodeWorldYaml(b)) << WorldTypeName(t);
    EXPECT_EQ(EncodePreviewPng(a), EncodePreviewPng(b)) << WorldTypeName(t);
  }
}

TEST(WorldDeterminism, DifferentSeedsAndTypesDiffer) {
  const World& a = Cached(WorldType::kRanch, 1);
  const World& b = Cached(WorldType::kRanch, 2);
  const World& c = Cached(WorldType::kSage, 1);
  EXPECT_NE(terrain::EncodeGridMap(a.map), terrain::EncodeGridMap(b.map));
  EXPECT_NE(EncodeWorldYaml(a), EncodeWorldYaml(b));
  EXPECT_NE(EncodePreviewPng(a), EncodePreviewPng(b));
  EXPECT_NE(a.trail.front(), b.trail.front());
  EXPECT_NE(a.trail.front(), c.trail.front());  // the type is part of every stream's key
  EXPECT_NE(a.map.Get(L::kElevation), b.map.Get(L::kElevation));
}

// --- content of every type --------------------------------------------------------------------

TEST(WorldContent, LayersAreCompleteAndInOrder) {
  for (const WorldType t : kTypes)
    for (const uint64_t s : kSeeds) {
      const World& w = Cached(t, s);
      SCOPED_TRACE(Name(t, s));
      ASSERT_EQ(w.map.layers().size(), RequiredWorldLayers().size());
      for (std::size_t k = 0; k < RequiredWorldLayers().size(); ++k) {
        EXPECT_EQ(w.map.layers()[k], RequiredWorldLayers()[k]);
        EXPECT_TRUE(w.map.Get(w.map.layers()[k]).allFinite()) << w.map.layers()[k];
      }
      EXPECT_EQ(w.map.size().x(), 120);
      EXPECT_EQ(w.map.size().y(), 120);
      EXPECT_EQ(w.map.frame_id(), kWorldFrameId);
      EXPECT_EQ(w.map.position(), Vector2d::Zero());
    }
}

TEST(WorldContent, EveryTypeHasEveryFeature) {
  std::map<WorldType, double> bushes, trees, sand, grass, risk_cells;
  for (const WorldType t : kTypes)
    for (const uint64_t s : kSeeds) {
      const World& w = Cached(t, s);
      SCOPED_TRACE(Name(t, s));
      // 60 m x 60 m = 0.36 ha.
      EXPECT_GE(w.trees.size(), 1u);
      EXPECT_LE(w.trees.size(), 12u);
      EXPECT_GE(w.bushes.size(), 2u);
      EXPECT_LE(w.bushes.size(), 400u);
      EXPECT_GE(w.ditches.size(), 1u);
      EXPECT_LE(w.ditches.size(), 15u);
      EXPECT_GE(w.trail.size(), 10u);
      EXPECT_GE(w.TrailLength(), 40.0);   // crosses the map
      EXPECT_LE(w.TrailLength(), 130.0);
      const Eigen::MatrixXf& cls = w.map.Get(L::kTerrainClass);
      const double n = static_cast<double>(cls.size());
      EXPECT_GT((cls.array() == static_cast<float>(TerrainClass::kMud)).count(), 0) << "no mud";
      EXPECT_GT((cls.array() == static_cast<float>(TerrainClass::kWater)).count(), 0) << "no water";
      EXPECT_GT((w.map.Get(L::kTrail).array() == 1.0f).count(), 0);
      const Eigen::MatrixXf& z = w.map.Get(L::kElevation);
      EXPECT_GT(z.maxCoeff() - z.minCoeff(), 1.0) << "no hills";
      EXPECT_GT(w.map.Get(L::kSlope).maxCoeff(), 0.15) << "no ditch walls or faces";
      bushes[t] += static_cast<double>(w.bushes.size());
      trees[t] += static_cast<double>(w.trees.size());
      sand[t] += (cls.array() == static_cast<float>(TerrainClass::kSand)).count() / n;
      grass[t] += (cls.array() == static_cast<float>(TerrainClass::kGrass)).count() / n;
      risk_cells[t] += (w.map.Get(L::kRisk).array() > 0.0f).count() / n;
    }
  using enum WorldType;
  // Character (sums over the three seeds): sage is bushy, ranch grassy with more trees than the
  // desert, desert and dunes sandy (dunes most).
  for (const WorldType t : {kDesert, kRanch, kDunes}) EXPECT_GT(bushes[kSage], 4.0 * bushes[t]) << WorldTypeName(t);
  EXPECT_GT(risk_cells[kSage] / 3.0, 0.05);
  EXPECT_GT(trees[kRanch], trees[kDesert]);
  EXPECT_GT(trees[kRanch], trees[kDunes]);
  EXPECT_GT(grass[kRanch] / 3.0, 0.5);
  EXPECT_GT(sand[kDesert] / 3.0, 0.25);
  EXPECT_GT(sand[kDunes] / 3.0, 0.8);
  EXPECT_GT(sand[kDunes], sand[kDesert]);
  EXPECT_EQ(sand[kRanch], 0.0);
}

TEST(WorldContent, DunesHaveSteepLeeFacesAndDesertIsGentle) {
  double dunes_steep = 0.0, desert_steep = 0.0;
  for (const uint64_t s : kSeeds) {
    const auto steep = [](const World& w) {  // fraction of cells steeper than 15 deg off the ditches
      const Eigen::MatrixXf& slope = w.map.Get(L::kSlope);
      return (slope.array() > 0.26f).count() / static_cast<double>(slope.size());
    };
    dunes_steep += steep(Cached(WorldType::kDunes, s));
    desert_steep += steep(Cached(WorldType::kDesert, s));
  }
  EXPECT_GT(dunes_steep, 3.0 * desert_steep);
  EXPECT_GT(dunes_steep / 3.0, 0.03);
}

TEST(WorldContent, LethalExactlyAtTreesAndRiskExactlyAtBushes) {
  for (const WorldType t : kTypes)
    for (const uint64_t s : kSeeds) {
      const World& w = Cached(t, s);
      SCOPED_TRACE(Name(t, s));
      const double res = w.map.resolution();
      std::vector<int> tree_cells(w.trees.size(), 0);
      ForCells(w.map, [&](int i, int j, const Vector2d& p) {
        bool tree = false;
        for (std::size_t k = 0; k < w.trees.size(); ++k)
          if (Touches(w.trees[k].position, w.trees[k].radius, p, res)) tree = true, ++tree_cells[k];
        float risk = 0.0f;
        for (const Bush& b : w.bushes)
          if (Touches(b.position, b.radius, p, res)) risk = std::max(risk, static_cast<float>(b.risk));
        const float lethal = w.map.At(L::kLethal, {i, j});
        ASSERT_EQ(lethal, tree ? 1.0f : 0.0f) << "cell " << i << ", " << j;
        ASSERT_EQ(w.map.At(L::kRisk, {i, j}), risk) << "cell " << i << ", " << j;
        ASSERT_EQ(w.map.At(L::kMaxSpeed, {i, j}) == 0.0f, tree) << "cell " << i << ", " << j;
      });
      for (std::size_t k = 0; k < w.trees.size(); ++k) EXPECT_GE(tree_cells[k], 1) << "tree " << k << " marks no cell";
      for (const Bush& b : w.bushes) {
        EXPECT_GT(b.risk, 0.0);
        EXPECT_LE(b.risk, 1.0);
      }
    }
}

TEST(WorldContent, ObjectsKeepClearOfStartAndTrail) {
  for (const WorldType t : kTypes)
    for (const uint64_t s : kSeeds) {
      const World& w = Cached(t, s);
      SCOPED_TRACE(Name(t, s));
      for (const Tree& tr : w.trees) {
        EXPECT_GE(tr.position.norm(), kStartClearRadius + tr.radius);
        EXPECT_GE(PolylineDistance(tr.position, w.trail), kTrailHalfWidth + tr.radius);
        EXPECT_GT(tr.radius, 0.0);
        EXPECT_GT(tr.height, 0.0);
      }
      for (const Bush& b : w.bushes) {
        EXPECT_GE(b.position.norm(), kStartClearRadius + b.radius);
        EXPECT_GE(PolylineDistance(b.position, w.trail), kTrailHalfWidth + b.radius);
      }
      for (const Ditch& d : w.ditches) EXPECT_GE(SegmentDistance(Vector2d::Zero(), d.start, d.end), kStartClearRadius);
      ForCells(w.map, [&](int i, int j, const Vector2d& p) {
        const terrain::Index c(i, j);
        if (w.map.At(L::kLethal, c) > 0.0f || w.map.At(L::kRisk, c) > 0.0f) {
          ASSERT_EQ(w.map.At(L::kTrail, c), 0.0f);
        }
        if (p.norm() < kStartClearRadius - w.map.resolution()) {
          ASSERT_EQ(w.map.At(L::kLethal, c), 0.0f);
          ASSERT_EQ(w.map.At(L::kRisk, c), 0.0f);
          ASSERT_EQ(w.map.At(L::kWater, c), 0.0f);
        }
      });
    }
}

TEST(WorldContent, TrailLayerFollowsTheCentreLineAndIsSmoothDirt) {
  for (const WorldType t : kTypes)
    for (const uint64_t s : kSeeds) {
      const World& w = Cached(t, s);
      SCOPED_TRACE(Name(t, s));
      for (const Vector2d& p : w.trail) ASSERT_TRUE(w.map.IsInside(p));
      double rough_on = 0.0, rough_all = 0.0;
      long on = 0;
      ForCells(w.map, [&](int i, int j, const Vector2d& p) {
        const terrain::Index c(i, j);
        const double d = PolylineDistance(p, w.trail);
        const float v = w.map.At(L::kTrail, c);
        if (d <= 0.5) {
          ASSERT_EQ(v, 1.0f) << "d " << d;
        }
        if (d >= kTrailHalfWidth) {
          ASSERT_EQ(v, 0.0f) << "d " << d;
        }
        ASSERT_GE(v, 0.0f);
        ASSERT_LE(v, 1.0f);
        if (v >= 0.5f) {
          ASSERT_EQ(w.map.At(L::kTerrainClass, c), static_cast<float>(TerrainClass::kDirt));
        }
        rough_all += w.map.At(L::kRoughness, c);
        if (v == 1.0f) rough_on += w.map.At(L::kRoughness, c), ++on;
      });
      ASSERT_GT(on, 0);
      EXPECT_LT(rough_on / on, 0.7 * rough_all / static_cast<double>(w.map.Get(L::kRoughness).size()));
    }
}

TEST(WorldContent, DitchesAreBoundedAndBelowTheirBanks) {
  int checked = 0;
  for (const WorldType t : kTypes)
    for (const uint64_t s : kSeeds) {
      const World& w = Cached(t, s);
      SCOPED_TRACE(Name(t, s));
      for (std::size_t k = 0; k < w.ditches.size(); ++k) {
        const Ditch& d = w.ditches[k];
        EXPECT_GT(d.depth, 0.0);
        EXPECT_LE(d.depth, kMaxDitchDepth);
        EXPECT_GT(d.width, 0.0);
        EXPECT_LE(d.width, kMaxDitchWidth);
        EXPECT_TRUE(w.map.IsInside(d.start) && w.map.IsInside(d.end));
        const Vector2d dir = (d.end - d.start).normalized(), nrm(-dir.y(), dir.x());
        for (const double f : {0.25, 0.5, 0.75}) {
          const Vector2d c = d.start + f * (d.end - d.start);
          const double off = 0.5 * d.width + 0.75;
          const Vector2d b1 = c + off * nrm, b2 = c - off * nrm;
          const Vector2d b3 = c + 2.0 * off * nrm, b4 = c - 2.0 * off * nrm;
          bool clear = true;  // banks inside the map and not inside another ditch
          for (const Vector2d& b : {b1, b2, b3, b4}) {
            clear = clear && w.map.IsInside(b);
            for (std::size_t o = 0; o < w.ditches.size(); ++o)
              if (o != k && SegmentDistance(b, w.ditches[o].start, w.ditches[o].end) < 0.5 * w.ditches[o].width + 0.5)
                clear = false;
          }
          if (!clear) continue;
          auto z = [&](const Vector2d& q) { return static_cast<double>(w.map.Interpolate(L::kElevation, q.x(), q.y())); };
          // The ground without the ditch, extrapolated to the centre line by the even quadratic
          // a + c s^2 through the bank means at s = off and 2 off (removes hill and dune curvature).
          const double m1 = 0.5 * (z(b1) + z(b2)), m2 = 0.5 * (z(b3) + z(b4));
          const double ground = (4.0 * m1 - m2) / 3.0;
          EXPECT_LT(z(c), m1) << "ditch " << k << " at " << f << ": centre not below its banks";
          EXPECT_LT(z(c), ground - 0.5 * d.depth) << "ditch " << k << " at " << f;
          EXPECT_GT(z(c), ground - 1.5 * d.depth) << "ditch " << k << " at " << f;
          ++checked;
        }
      }
    }
  EXPECT_GT(checked, 40);
}

TEST(WorldContent, WaterOnlyInContainedShallowPonds) {
  for (const WorldType t : kTypes)
    for (const uint64_t s : kSeeds) {
      const World& w = Cached(t, s);
      SCOPED_TRACE(Name(t, s));
      const terrain::GridMap& m = w.map;
      const int water_id = static_cast<int>(TerrainClass::kWater);
      ForCells(m, [&](int i, int j, const Vector2d&) {
        const terrain::Index c(i, j);
        const float depth = m.At(L::kWater, c);
        ASSERT_EQ(depth > 0.0f, m.At(L::kTerrainClass, c) == water_id) << i << ", " << j;
        ASSERT_GE(depth, 0.0f);
        ASSERT_LE(depth, kMaxWaterDepth + 1e-6);
        if (depth == 0.0f) return;
        // Contained: a dry neighbour is not below the water surface (a low area).
        const double surface = m.At(L::kElevation, c) + depth;
        const int di[4] = {1, -1, 0, 0}, dj[4] = {0, 0, 1, -1};
        for (int k = 0; k < 4; ++k) {
          const terrain::Index nb(i + di[k], j + dj[k]);
          ASSERT_TRUE(m.IsValidIndex(nb)) << "water at the map border";
          if (m.At(L::kWater, nb) == 0.0f) {
            ASSERT_GE(m.At(L::kElevation, nb), surface - 2e-3);
          }
          else ASSERT_NEAR(m.At(L::kElevation, nb) + m.At(L::kWater, nb), surface, 1e-4) << "surface not level";
        }
      });
    }
}

TEST(WorldContent, FrictionAndSpeedFollowTheClass) {
  for (const WorldType t : kTypes)
    for (const uint64_t s : kSeeds) {
      const World& w = Cached(t, s);
      SCOPED_TRACE(Name(t, s));
      long open = 0;
      ForCells(w.map, [&](int i, int j, const Vector2d&) {
        const terrain::Index c(i, j);
        const float id = w.map.At(L::kTerrainClass, c);
        ASSERT_EQ(id, std::floor(id));
        ASSERT_GE(id, 0.0f);
        ASSERT_LT(id, static_cast<float>(kTerrainClassCount));
        const auto cls = static_cast<TerrainClass>(static_cast<int>(id));
        ASSERT_EQ(w.map.At(L::kFriction, c), static_cast<float>(TerrainFriction(cls)));
        const float v = w.map.At(L::kMaxSpeed, c), risk = w.map.At(L::kRisk, c);
        ASSERT_GE(v, 0.0f);
        ASSERT_LE(v, static_cast<float>(kWorldSpeedLimit));
        if (risk > 0.0f) {
          ASSERT_LE(v, kWorldSpeedLimit * (1.0 - 0.8 * risk) + 1e-4);
        }
        if (cls == TerrainClass::kMud) {
          ASSERT_LE(v, 5.0f);
        }
        if (cls == TerrainClass::kWater) {
          ASSERT_LE(v, 3.0f);
        }
        if (w.map.At(L::kSlope, c) > 0.5f) {
          ASSERT_LT(v, 0.5 * kWorldSpeedLimit);
        }
        if (v == static_cast<float>(kWorldSpeedLimit)) ++open;
        const double nx = w.map.At(L::kNormalX, c), ny = w.map.At(L::kNormalY, c), nz = w.map.At(L::kNormalZ, c);
        ASSERT_NEAR(nx * nx + ny * ny + nz * nz, 1.0, 1e-5);
        ASSERT_GT(nz, 0.0);
      });
      EXPECT_GT(open, 0) << "no cell at the open-ground speed";
    }
}

TEST(WorldContent, DefaultSizeWorld) {
  WorldOptions o;
  o.seed = 5;
  o.type = WorldType::kRanch;
  const World w = GenerateWorld(o);
  EXPECT_EQ(w.map.size().x(), 800);
  EXPECT_EQ(w.map.resolution(), 0.25);
  // 4 ha of ranch: 12 trees/ha, 8 bush clusters/ha x 5, 1 ditch chain/ha, 1 pond/ha.
  EXPECT_GE(w.trees.size(), 25u);
  EXPECT_LE(w.trees.size(), 60u);
  EXPECT_GE(w.bushes.size(), 80u);
  EXPECT_LE(w.bushes.size(), 200u);
  EXPECT_GE(w.ditches.size(), 3u);
  EXPECT_GE(w.TrailLength(), 190.0);
  const WorldSummary s = Summarize(w);
  EXPECT_GT(s.water_area_m2, 20.0);
  EXPECT_GT(s.class_fraction[static_cast<int>(TerrainClass::kMud)], 0.002);
  EXPECT_GT(s.elevation_max_m - s.elevation_min_m, 3.0);
  const std::string png = EncodePreviewPng(w);
  ASSERT_GE(png.size(), 24u);
  EXPECT_EQ(png.substr(1, 3), "PNG");
  EXPECT_EQ(png.substr(16, 8), std::string("\0\0\x03\x20\0\0\x03\x20", 8));  // 800 x 800 pixels
}

TEST(WorldPreview, LargeMapsAreDownsampledTo1024Pixels) {
  World w{Small(WorldType::kDesert, 1), terrain::GridMap("world", Vector2d::Zero(), Vector2d(1100, 1100), 1.0), {}, {}, {}, {}};
  for (const std::string_view name : RequiredWorldLayers()) w.map.Add(name, 0.0f);
  w.map.Get(L::kNormalZ).setOnes();
  const std::string png = EncodePreviewPng(w);
  ASSERT_GE(png.size(), 24u);
  EXPECT_EQ(png.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8));
  EXPECT_EQ(png.substr(12, 4), "IHDR");
  EXPECT_EQ(png.substr(16, 8), std::string("\0\0\x02\x26\0\0\x02\x26", 8));  // ceil(1100 / 2) = 550
  EXPECT_EQ(png.find("tEXt"), std::string::npos);
  EXPECT_EQ(png.find("tIME"), std::string::npos);
}

// --- files ------------------------------------------------------------------------------------

TEST(WorldFiles, SaveLoadRoundTrip) {
  const World& w = Cached(WorldType::kSage, 2);
  TempDir dir("roundtrip");
  SaveWorld(w, dir.str());
  const World r = LoadWorld(dir.str());
  EXPECT_EQ(r.options.seed, w.options.seed);
  EXPECT_EQ(r.options.type, w.options.type);
  EXPECT_EQ(r.options.size_m, w.options.size_m);
  EXPECT_EQ(r.options.resolution_m, w.options.resolution_m);
  ASSERT_EQ(r.trees.size(), w.trees.size());
  for (std::size_t k = 0; k < w.trees.size(); ++k) {
    EXPECT_EQ(r.trees[k].position, w.trees[k].position);
    EXPECT_EQ(r.trees[k].radius, w.trees[k].radius);
    EXPECT_EQ(r.trees[k].height, w.trees[k].height);
  }
  ASSERT_EQ(r.bushes.size(), w.bushes.size());
  for (std::size_t k = 0; k < w.bushes.size(); ++k) {
    EXPECT_EQ(r.bushes[k].position, w.bushes[k].position);
    EXPECT_EQ(r.bushes[k].radius, w.bushes[k].radius);
    EXPECT_EQ(r.bushes[k].risk, w.bushes[k].risk);
  }
  ASSERT_EQ(r.ditches.size(), w.ditches.size());
  for (std::size_t k = 0; k < w.ditches.size(); ++k) {
    EXPECT_EQ(r.ditches[k].start, w.ditches[k].start);
    EXPECT_EQ(r.ditches[k].end, w.ditches[k].end);
    EXPECT_EQ(r.ditches[k].width, w.ditches[k].width);
    EXPECT_EQ(r.ditches[k].depth, w.ditches[k].depth);
  }
  EXPECT_EQ(r.trail, w.trail);
  EXPECT_EQ(terrain::EncodeGridMap(r.map), terrain::EncodeGridMap(w.map));
  EXPECT_EQ(EncodeWorldYaml(r), EncodeWorldYaml(w));
  EXPECT_EQ(ReadFile(dir.path() / "map.bdmap"), terrain::EncodeGridMap(w.map));
  EXPECT_EQ(ReadFile(dir.path() / "world.yaml"), EncodeWorldYaml(w));
  EXPECT_EQ(ReadFile(dir.path() / "preview.png"), EncodePreviewPng(w));
  EXPECT_FALSE(fs::exists(dir.path() / "world.yaml.tmp"));
  const WorldSummary a = Summarize(w), b = Summarize(r);
  EXPECT_EQ(a.Report(), b.Report());
}

TEST(WorldFiles, SameSeedSavesIdenticalFiles) {
  TempDir d1("same1"), d2("same2");
  SaveWorld(GenerateWorld(Small(WorldType::kDunes, 9)), d1.str());
  SaveWorld(GenerateWorld(Small(WorldType::kDunes, 9)), d2.str());
  for (const char* f : {"map.bdmap", "world.yaml", "preview.png"}) {
    const std::string a = ReadFile(d1.path() / f);
    EXPECT_FALSE(a.empty()) << f;
    EXPECT_EQ(a, ReadFile(d2.path() / f)) << f;
  }
}

TEST(WorldFiles, YamlHeaderIsFixed) {
  const std::string y = EncodeWorldYaml(Cached(WorldType::kRanch, 1));
  EXPECT_EQ(y.rfind("format_version: 1\ntype: ranch\nseed: 1\nsize_m: 60\nresolution_m: 0.5\ntrail:\n  - [", 0), 0u) << y;
  EXPECT_NE(y.find("\ntrees:\n  - {x: "), std::string::npos);
  EXPECT_NE(y.find("\nditches:\n  - {start: ["), std::string::npos);
}

// A saved world that each corruption test edits.
class WorldCorruption : public ::testing::Test {
 protected:
  void SetUp() override {
    SaveWorld(Cached(WorldType::kRanch, 3), dir_.str());
    yaml_ = (dir_.path() / "world.yaml").string();
    map_ = (dir_.path() / "map.bdmap").string();
    ASSERT_NO_THROW(LoadWorld(dir_.str()));
  }
  void EditYaml(const std::string& from, const std::string& to) {
    std::string y = ReadFile(yaml_);
    const auto at = y.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    y.replace(at, from.size(), to);
    WriteFile(yaml_, y);
  }
  // Replaces the value that follows the first occurrence of `key` (up to the next , } ] or newline).
  void SetValue(const std::string& key, const std::string& value) {
    std::string y = ReadFile(yaml_);
    const auto at = y.find(key);
    ASSERT_NE(at, std::string::npos) << key;
    const auto end = y.find_first_of(",}]\n", at + key.size());
    y.replace(at + key.size(), end - at - key.size(), value);
    WriteFile(yaml_, y);
  }
  void Load() { LoadWorld(dir_.str()); }
  TempDir dir_{"corrupt_" + std::string(::testing::UnitTest::GetInstance()->current_test_info()->name())};
  std::string yaml_, map_;
};

TEST_F(WorldCorruption, MissingDirectoryAndFiles) {
  ExpectInputError([&] { LoadWorld(dir_.str() + "/nope"); }, dir_.str() + "/nope", "not found");
  fs::remove(map_);
  ExpectInputError([&] { Load(); }, map_, "file not found");
  fs::remove(yaml_);
  ExpectInputError([&] { Load(); }, yaml_, "file not found");
}

TEST_F(WorldCorruption, MissingPreviewIsAccepted) {
  fs::remove(dir_.path() / "preview.png");
  EXPECT_NO_THROW(Load());
}

TEST_F(WorldCorruption, TruncatedMap) {
  const std::string m = ReadFile(map_);
  WriteFile(map_, m.substr(0, m.size() / 2));
  ExpectInputError([&] { Load(); }, map_, "truncated data");
  WriteFile(map_, m.substr(0, 10));
  ExpectInputError([&] { Load(); }, map_, "truncated header");
  WriteFile(map_, "");
  ExpectInputError([&] { Load(); }, map_, "empty file");
}

TEST_F(WorldCorruption, FlippedByteInMap) {
  std::string m = ReadFile(map_);
  m[m.size() - 1000] ^= 0x10;
  WriteFile(map_, m);
  ExpectInputError([&] { Load(); }, map_, "data checksum mismatch");
  m = ReadFile(map_);
  m[m.size() - 1000] ^= 0x10;
  m[40] ^= 0x01;  // in the header
  WriteFile(map_, m);
  ExpectInputError([&] { Load(); }, map_, "header checksum mismatch");
}

TEST_F(WorldCorruption, MapMissingALayerOrWithNaNElevation) {
  terrain::GridMap m = Cached(WorldType::kRanch, 3).map;
  m.Erase(L::kRisk);
  terrain::SaveGridMap(m, map_);
  ExpectInputError([&] { Load(); }, map_, "required layer 'risk' is missing");
  m = Cached(WorldType::kRanch, 3).map;
  m.At(L::kElevation, {5, 7}) = std::numeric_limits<float>::quiet_NaN();
  terrain::SaveGridMap(m, map_);
  ExpectInputError([&] { Load(); }, map_, "NaN at cell (5, 7)");
}

TEST_F(WorldCorruption, MapValuesOutOfRange) {
  terrain::GridMap m = Cached(WorldType::kRanch, 3).map;
  m.At(L::kTerrainClass, {3, 4}) = 9.0f;
  terrain::SaveGridMap(m, map_);
  ExpectInputError([&] { Load(); }, map_, "layer 'terrain_class'");
  m = Cached(WorldType::kRanch, 3).map;
  m.At(L::kRisk, {3, 4}) = -0.5f;
  terrain::SaveGridMap(m, map_);
  ExpectInputError([&] { Load(); }, map_, "layer 'risk'");
}

TEST_F(WorldCorruption, MapGeometryDisagreesWithYaml) {
  EditYaml("size_m: 60\n", "size_m: 50\n");
  ExpectInputError([&] { Load(); }, map_, "geometry");
  EditYaml("size_m: 50\n", "size_m: 60\n");
  EditYaml("resolution_m: 0.5\n", "resolution_m: 0.25\n");
  ExpectInputError([&] { Load(); }, map_, "geometry");
}

TEST_F(WorldCorruption, BadYamlSyntax) {
  EditYaml("trees:\n  - {x: ", "trees:\n  - {x: [");
  ExpectInputError([&] { Load(); }, yaml_, "malformed YAML");
  WriteFile(yaml_, "");
  ExpectInputError([&] { Load(); }, yaml_, "expected a YAML mapping");
  WriteFile(yaml_, "- 1\n- 2\n");
  ExpectInputError([&] { Load(); }, yaml_, "expected a YAML mapping");
}

TEST_F(WorldCorruption, UnknownMissingAndDuplicateFields) {
  EditYaml("seed: 3\n", "seed: 3\ncolour: red\n");
  ExpectInputError([&] { Load(); }, yaml_, "unknown field 'colour'");
  EditYaml("colour: red\n", "");
  EditYaml("seed: 3\n", "");
  ExpectInputError([&] { Load(); }, yaml_, "missing field 'seed'");
  EditYaml("type: ranch\n", "type: ranch\nseed: 3\nseed: 4\n");
  ExpectInputError([&] { Load(); }, yaml_, "duplicate field 'seed'");
  EditYaml("seed: 4\n", "");
  EditYaml(", height: ", ", age: 80, height: ");
  ExpectInputError([&] { Load(); }, yaml_, "unknown field 'age'");
}

TEST_F(WorldCorruption, BadValues) {
  EditYaml("format_version: 1\n", "format_version: 2\n");
  ExpectInputError([&] { Load(); }, yaml_, "unsupported format version");
  EditYaml("format_version: 2\n", "format_version: 1\n");
  EditYaml("type: ranch\n", "type: moon\n");
  ExpectInputError([&] { Load(); }, yaml_, "unknown world type 'moon'");
  EditYaml("type: moon\n", "type: ranch\n");
  EditYaml("seed: 3\n", "seed: -3\n");
  ExpectInputError([&] { Load(); }, yaml_, "field 'seed'");
  EditYaml("seed: -3\n", "seed: 3\n");
  SetValue(", risk: ", "0");
  ExpectInputError([&] { Load(); }, yaml_, "bushes[0].risk");
  SetValue(", risk: ", "1.5");
  ExpectInputError([&] { Load(); }, yaml_, "must be in (0, 1]");
  SetValue(", risk: ", "0.5");
  SetValue("{x: ", "nan");
  ExpectInputError([&] { Load(); }, yaml_, "trees[0].x");
  SetValue("{x: ", "1e999");
  ExpectInputError([&] { Load(); }, yaml_, "trees[0].x");
  SetValue("{x: ", "abc");
  ExpectInputError([&] { Load(); }, yaml_, "expected a number, got 'abc'");
}

TEST_F(WorldCorruption, ObjectsOutsideTheMap) {
  SetValue("trees:\n  - {x: ", "1000");
  ExpectInputError([&] { Load(); }, yaml_, "outside the map");
  ExpectInputError([&] { Load(); }, yaml_, "trees[0]");
  SetValue("trees:\n  - {x: ", "1");
  SetValue("bushes:\n  - {x: ", "-30.5");
  ExpectInputError([&] { Load(); }, yaml_, "bushes[0]");
}

TEST_F(WorldCorruption, DitchOrTrailOutsideTheMap) {
  EditYaml("ditches:\n  - {start: [", "ditches:\n  - {start: [-31, 0], end: [0, 29], width: 1, depth: 1}\n  - {start: [");
  ExpectInputError([&] { Load(); }, yaml_, "ditches[0]");
  EditYaml("  - {start: [-31, 0], end: [0, 29], width: 1, depth: 1}\n", "  - {start: [-29, 0], end: [0, 29], width: 1, depth: 1.7}\n");
  ExpectInputError([&] { Load(); }, yaml_, "ditches[0].depth");
  EditYaml("  - {start: [-29, 0], end: [0, 29], width: 1, depth: 1.7}\n", "");
  EditYaml("trail:\n", "trail:\n  - [30, 0]\n");  // x = +L/2 is inside (grid_map's half-open rule)
  EXPECT_NO_THROW(Load());
  EditYaml("trail:\n  - [30, 0]\n", "trail:\n  - [-30, 0]\n");  // x = -L/2 is not
  ExpectInputError([&] { Load(); }, yaml_, "trail[0]");
}

// --- summary ----------------------------------------------------------------------------------

TEST(WorldSummary, CountsAndReport) {
  const World& w = Cached(WorldType::kDesert, 1);
  const WorldSummary s = Summarize(w);
  EXPECT_EQ(s.trees, static_cast<int>(w.trees.size()));
  EXPECT_EQ(s.bushes, static_cast<int>(w.bushes.size()));
  EXPECT_EQ(s.ditches, static_cast<int>(w.ditches.size()));
  EXPECT_EQ(s.trail_length_m, w.TrailLength());
  EXPECT_EQ(s.size_x_m, 60.0);
  EXPECT_EQ(s.resolution_m, 0.5);
  EXPECT_EQ(s.layers, w.map.layers());
  EXPECT_EQ(s.elevation_min_m, w.map.Get(L::kElevation).minCoeff());
  EXPECT_EQ(s.elevation_max_m, w.map.Get(L::kElevation).maxCoeff());
  double total = 0.0;
  for (const double f : s.class_fraction) total += f;
  EXPECT_NEAR(total, 1.0, 1e-12);
  const std::string r = s.Report();
  EXPECT_NE(r.find("desert (seed 1)"), std::string::npos) << r;
  EXPECT_NE(r.find(std::to_string(s.trees) + " trees, " + std::to_string(s.bushes) + " bushes"), std::string::npos) << r;
  EXPECT_NE(r.find("120 x 120 cells"), std::string::npos) << r;
  EXPECT_NE(r.find("max_speed"), std::string::npos) << r;
  const std::string b = s.BriefReport();
  EXPECT_EQ(b.find('\n'), std::string::npos);
  EXPECT_NE(b.find("desert world, seed 1"), std::string::npos) << b;
}


// --- designed features (WorldFeatures) --------------------------------------------------------

TEST(WorldFeatures, ObjectDensityScalesTheRandomObjects) {
  WorldOptions o = Small(WorldType::kRanch, 2);
  const World full = GenerateWorld(o);
  o.features.object_density = 0.0;
  const World none = GenerateWorld(o);
  EXPECT_GT(full.trees.size(), 0u);
  EXPECT_TRUE(none.trees.empty());
  EXPECT_TRUE(none.bushes.empty());
  EXPECT_TRUE(none.ditches.empty());
  EXPECT_EQ(none.map.Get(L::kWater).maxCoeff(), 0.0f);
  EXPECT_EQ(none.map.Get(L::kLethal).maxCoeff(), 0.0f);
  o.features.object_density = 3.0;
  EXPECT_GT(GenerateWorld(o).trees.size(), full.trees.size());
}

TEST(WorldFeatures, ExplicitObjectsArePlacedAndMarked) {
  WorldOptions o = Small(WorldType::kDesert, 1);
  o.features.object_density = 0.0;
  o.features.trees.push_back({Vector2d(12.0, 5.0), 0.4, 6.0});
  o.features.mud.push_back({Vector2d(-15.0, -10.0), 5.0});
  o.features.ditches.push_back({Vector2d(-20.0, 15.0), Vector2d(-5.0, 15.0), 3.0, 1.2});
  o.features.bushes.push_back({Vector2d(15.0, -15.0), 2.0, 0.7});
  const World w = GenerateWorld(o);
  ASSERT_EQ(w.trees.size(), 1u);
  EXPECT_EQ(w.map.AtPosition(L::kLethal, 12.0, 5.0), 1.0f);
  EXPECT_EQ(w.map.AtPosition(L::kLethal, 12.0, 7.0), 0.0f);
  EXPECT_EQ(w.map.AtPosition(L::kTerrainClass, -15.0, -10.0), static_cast<float>(static_cast<int>(TerrainClass::kMud)));
  EXPECT_FLOAT_EQ(w.map.AtPosition(L::kFriction, -15.0, -10.0), static_cast<float>(TerrainFriction(TerrainClass::kMud)));
  EXPECT_NEAR(w.map.AtPosition(L::kRisk, 15.0, -15.0), 0.7f, 1e-6);
  ASSERT_EQ(w.ditches.size(), 1u);
  // The ditch floor lies its depth below the banks 3 m to either side.
  const double floor = w.map.AtPosition(L::kElevation, -12.5, 15.0);
  const double bank = 0.5 * (w.map.AtPosition(L::kElevation, -12.5, 18.0) + w.map.AtPosition(L::kElevation, -12.5, 12.0));
  EXPECT_NEAR(bank - floor, 1.2, 0.15);
}

TEST(WorldFeatures, GrovesAndThicketsFillTheirDiscs) {
  WorldOptions o = Small(WorldType::kRanch, 5);
  o.features.object_density = 0.0;
  o.features.groves.push_back({Vector2d(15.0, 15.0), 10.0, 6});
  o.features.thickets.push_back({Vector2d(-15.0, -15.0), 8.0, 10});
  const World w = GenerateWorld(o);
  EXPECT_GE(w.trees.size(), 3u);
  EXPECT_LE(w.trees.size(), 6u);
  for (const Tree& t : w.trees) EXPECT_LE((t.position - Vector2d(15.0, 15.0)).norm(), 10.0);
  EXPECT_GE(w.bushes.size(), 5u);
  for (const Bush& b : w.bushes) EXPECT_LE((b.position - Vector2d(-15.0, -15.0)).norm(), 8.0);
}

TEST(WorldFeatures, SideSlopeAddsAPlaneToTheElevation) {
  WorldOptions o = Small(WorldType::kDesert, 4);
  o.features.object_density = 0.0;
  const World flat = GenerateWorld(o);
  o.features.side_slope = Vector2d(0.05, -0.12);
  const World tilted = GenerateWorld(o);
  // Away from the border (the trail smoothing's box mean clamps there), the difference is g . q.
  for (const Vector2d& q : {Vector2d(10.0, 3.0), Vector2d(-17.0, 12.0), Vector2d(4.0, -20.0)}) {
    const double dz = tilted.map.AtPosition(L::kElevation, q.x(), q.y()) - flat.map.AtPosition(L::kElevation, q.x(), q.y());
    // Cell centre of q, where the plane is evaluated.
    const auto index = flat.map.IndexOf(q);
    ASSERT_TRUE(index.has_value());
    const Vector2d c = flat.map.PositionOf(*index);
    EXPECT_NEAR(dz, 0.05 * c.x() - 0.12 * c.y(), 2e-5 * (1.0 + std::abs(dz))) << q.transpose();
  }
}

// A hill adds height (1 - s^2)^2, s = r / radius, inside its disc and nothing outside; its flank
// is as steep as the closed form says (the designed side slope of the narrow gap).
TEST(WorldFeatures, AHillAddsASmoothBumpAndNothingBeyondItsRadius) {
  WorldOptions o = Small(WorldType::kDesert, 4);
  o.features.object_density = 0.0;
  o.features.trail = {Vector2d(-28.0, -26.0), Vector2d(28.0, -26.0)};  // clear of the hill: trail cells are box-smoothed
  const World flat = GenerateWorld(o);
  const Hill hill{Vector2d(5.0, -3.0), 12.0, 2.5};
  o.features.hills.push_back(hill);
  const World hilly = GenerateWorld(o);
  auto dz_at = [&](const Vector2d& q) {
    return hilly.map.AtPosition(L::kElevation, q.x(), q.y()) - flat.map.AtPosition(L::kElevation, q.x(), q.y());
  };
  for (const Vector2d& q : {Vector2d(5.0, -3.0), Vector2d(9.0, -1.0), Vector2d(-2.0, 4.0), Vector2d(20.0, -3.0), Vector2d(-15.0, 15.0)}) {
    const auto index = flat.map.IndexOf(q);
    ASSERT_TRUE(index.has_value());
    const double s2 = (flat.map.PositionOf(*index) - hill.position).squaredNorm() / (hill.radius * hill.radius);
    const double expected = s2 < 1.0 ? hill.height * (1.0 - s2) * (1.0 - s2) : 0.0;
    EXPECT_NEAR(dz_at(q), expected, 2e-5 * (1.0 + std::abs(expected))) << q.transpose();
  }
  // The steepest point of the flank, r = radius / sqrt(3): d(dz)/dr = -1.54 height / radius there.
  const double r0 = hill.radius / std::sqrt(3.0), h = 0.5;
  const double slope = (dz_at(hill.position + Vector2d(r0 + h, 0.0)) - dz_at(hill.position + Vector2d(r0 - h, 0.0))) / (2.0 * h);
  EXPECT_NEAR(slope, -8.0 / (3.0 * std::sqrt(3.0)) * hill.height / hill.radius, 0.02);
  o.features.hills[0].height = 0.5 * hill.radius;  // slope 0.77: steeper than a world allows
  std::string why;
  EXPECT_FALSE(o.IsValid(&why));
  EXPECT_NE(why.find("features.hills[0].height"), std::string::npos) << why;
}

TEST(WorldFeatures, RandomObjectsKeepClearOfCorridorsAndTheTrailCanBeGiven) {
  WorldOptions o = Small(WorldType::kRanch, 3);
  o.features.object_density = 3.0;
  Corridor c;
  c.points = {Vector2d(-25.0, -20.0), Vector2d(0.0, 0.0), Vector2d(25.0, 20.0)};
  c.half_width_m = 4.0;
  o.features.corridors.push_back(c);
  o.features.trail = {Vector2d(-28.0, 20.0), Vector2d(28.0, 22.0)};
  const World w = GenerateWorld(o);
  ASSERT_GT(w.trees.size(), 0u);
  auto corridor_distance = [&](const Vector2d& q) {
    double d = std::numeric_limits<double>::infinity();
    for (std::size_t k = 0; k + 1 < c.points.size(); ++k) {
      const Vector2d ab = c.points[k + 1] - c.points[k];
      const double u = std::clamp((q - c.points[k]).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
      d = std::min(d, (q - c.points[k] - u * ab).norm());
    }
    return d;
  };
  for (const Tree& t : w.trees) EXPECT_GE(corridor_distance(t.position), c.half_width_m + t.radius) << t.position.transpose();
  for (const Bush& b : w.bushes) EXPECT_GE(corridor_distance(b.position), c.half_width_m + b.radius) << b.position.transpose();
  ASSERT_EQ(w.trail.size(), 2u);
  EXPECT_EQ(w.map.AtPosition(L::kTrail, 0.0, 21.0), 1.0f);
  EXPECT_EQ(w.map.AtPosition(L::kTrail, 0.0, 10.0), 0.0f);
}

// A straight trail: one bush per side every spacing_m of the lined length, at offset + radius
// from the line (closed form). A right-angle bend: the bushes that would stand on the inside of
// the corner, nearer the other leg than the offset, are left out; none is nearer the line than
// offset + radius (brute force over a dense resampling of the line, not the function's distance).
TEST(WorldFeatures, TrailBorderLinesBothSidesAndLeavesTheInsideOfABendOpen) {
  TrailBorder border;
  border.offset_m = 1.5;
  border.spacing_m = 2.5;
  border.radius_m = 0.5;
  border.open_m = 8.0;
  const std::vector<Bush> straight = BushesAlongTrail({Vector2d(0.0, 0.0), Vector2d(100.0, 0.0)}, border);
  const int per_side = static_cast<int>(std::floor((100.0 - 2.0 * 8.0) / 2.5)) + 1;  // s = 8, 10.5, ..., <= 92
  ASSERT_EQ(straight.size(), static_cast<std::size_t>(2 * per_side));
  for (int i = 0; i < per_side; ++i)
    for (int side = 0; side < 2; ++side) {
      const Bush& b = straight[2 * i + side];
      EXPECT_NEAR(b.position.x(), 8.0 + 2.5 * i, 1e-12);
      EXPECT_NEAR(b.position.y(), side == 0 ? 2.0 : -2.0, 1e-12);
      EXPECT_EQ(b.radius, 0.5);
      EXPECT_EQ(b.risk, border.risk);
    }

  const std::vector<Vector2d> bend{Vector2d(0.0, 0.0), Vector2d(50.0, 0.0), Vector2d(50.0, 50.0)};
  const std::vector<Bush> lined = BushesAlongTrail(bend, border);
  auto distance_to_bend = [&](const Vector2d& q) {
    double d = std::numeric_limits<double>::infinity();
    for (int k = 0; k <= 100000; ++k) {
      const double t = k / 1000.0;  // arc length along the two legs [m]
      const Vector2d p = t <= 50.0 ? Vector2d(t, 0.0) : Vector2d(50.0, t - 50.0);
      d = std::min(d, (q - p).norm());
    }
    return d;
  };
  int inside_corner = 0;
  for (const Bush& b : lined) {
    EXPECT_GE(distance_to_bend(b.position), 2.0 - 1e-3) << b.position.transpose();
    // The corner's inner square (48, 50] x (0, 2): nearer both legs than 2 m.
    if (b.position.x() > 48.0 + 1e-6 && b.position.x() <= 50.0 && b.position.y() > 0.0 && b.position.y() < 2.0 - 1e-6)
      ++inside_corner;
  }
  EXPECT_EQ(inside_corner, 0) << "the inside of the left turn at (50, 0) stays open";
  // Same length as the straight trail, so the bend only loses the corner's inner bushes.
  EXPECT_LT(lined.size(), straight.size());
  EXPECT_GE(lined.size(), straight.size() - 4);

  TrailBorder bad = border;
  bad.radius_m = 0.0;
  EXPECT_NE(bad.Error().find("radius_m"), std::string::npos);
  EXPECT_THROW(BushesAlongTrail(bend, bad), std::invalid_argument);
  bad = border;
  bad.spacing_m = 0.1;
  EXPECT_NE(bad.Error().find("spacing_m"), std::string::npos);
  EXPECT_TRUE(border.Error().empty());
  EXPECT_THROW(BushesAlongTrail({Vector2d(0.0, 0.0)}, border), std::invalid_argument);
}

TEST(WorldFeatures, InvalidFeaturesAreNamed) {
  auto error_of = [](const WorldOptions& o) {
    std::string e;
    EXPECT_FALSE(o.IsValid(&e));
    return e;
  };
  WorldOptions o = Small(WorldType::kDesert, 1);
  o.features.trees.push_back({Vector2d(100.0, 0.0), 0.3, 5.0});
  EXPECT_NE(error_of(o).find("features.trees[0]: outside the map"), std::string::npos);
  o.features.trees[0].position = Vector2d(5.0, 5.0);
  o.features.trees[0].radius = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(error_of(o).find("features.trees[0].radius"), std::string::npos);
  o.features.trees.clear();
  o.features.ditches.push_back({Vector2d(0.0, 5.0), Vector2d(5.0, 5.0), 2.0, 3.0});
  EXPECT_NE(error_of(o).find("features.ditches[0].depth"), std::string::npos);
  o.features.ditches.clear();
  o.features.object_density = -1.0;
  EXPECT_NE(error_of(o).find("features.object_density"), std::string::npos);
  o.features.object_density = 1.0;
  o.features.trail = {Vector2d(1.0, 1.0)};
  EXPECT_NE(error_of(o).find("features.trail"), std::string::npos);
  EXPECT_THROW(GenerateWorld(o), std::invalid_argument);
}

}  // namespace
}  // namespace beliefdrive::sim
