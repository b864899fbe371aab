// World directories: SaveWorld, LoadWorld and the world.yaml format (docs/worlds.md, section 3).
#include <cmath>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <system_error>

#include <fmt/format.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/io/yaml.h"
#include "beliefdrive/sim/world.h"
#include "beliefdrive/terrain/grid_map_io.h"
#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::sim {
namespace {

namespace fs = std::filesystem;
namespace L = terrain::layers;
using io::InputError;

std::string PathIn(const std::string& dir, std::string_view name) { return (fs::path(dir) / fs::path(name)).string(); }

using io::WriteFileAtomically;

std::string ReadTextFile(const std::string& path) {
  std::error_code ec;
  const auto status = fs::status(path, ec);
  if (ec || !fs::exists(status)) throw InputError(path, "", "file not found");
  if (!fs::is_regular_file(status)) throw InputError(path, "", "not a regular file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path, "", "cannot open file for reading");
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw InputError(path, "", "read error");
  return bytes;
}

// [x, y], both finite.
Eigen::Vector2d Point(const io::YamlNode& node) {
  if (!node.IsSequence() || node.Sequence().size() != 2) node.Fail("expected [x, y]");
  const std::vector<io::YamlNode> xy = node.Sequence();
  return {xy[0].Number(), xy[1].Number()};
}

// The objects of the yaml, before they are checked against the map.
struct Parsed {
  WorldOptions options;
  std::vector<Tree> trees;
  std::vector<Bush> bushes;
  std::vector<Ditch> ditches;
  std::vector<Eigen::Vector2d> trail;
  std::vector<std::string> tree_where, bush_where, ditch_where, trail_where;  // for errors
};

Parsed ParseWorldYaml(const std::string& text, const std::string& file) {
  const io::YamlNode document = io::ParseYaml(text, file);
  if (!document.IsMap()) throw InputError(file, "", "expected a YAML mapping (is this a world.yaml?)");
  io::YamlMap f = document.Map();
  Parsed p;
  const io::YamlNode version = f.Required("format_version");
  if (version.Scalar() != std::to_string(kWorldFormatVersion))
    version.Fail(fmt::format("unsupported format version '{}' (this reader supports {})", version.Scalar(), kWorldFormatVersion));
  const io::YamlNode type = f.Required("type");
  try {
    p.options.type = ParseWorldType(type.String());
  } catch (const std::invalid_argument& e) {
    type.Fail(e.what());
  }
  p.options.seed = f.Required("seed").Integer<uint64_t>();
  const io::YamlNode size = f.Required("size_m");
  p.options.size_m = size.Number();
  p.options.resolution_m = f.Required("resolution_m").Number();
  std::string why;
  if (!p.options.IsValid(&why)) size.Fail(why);

  const io::YamlNode trail = f.Required("trail");
  for (const io::YamlNode& point : trail.Sequence()) {
    p.trail.push_back(Point(point));
    p.trail_where.push_back(point.Location());
  }
  if (p.trail.size() < 2) trail.Fail(fmt::format("needs at least 2 points, got {}", p.trail.size()));

  for (const io::YamlNode& node : f.Required("trees").Sequence()) {
    io::YamlMap t = node.Map();
    const io::YamlNode radius = t.Required("radius"), height = t.Required("height");
    const Tree tree{{t.Require<double>("x"), t.Require<double>("y")}, radius.Number(), height.Number()};
    t.Finish();
    if (tree.radius <= 0.0) radius.Fail(fmt::format("must be > 0 m, got {}", tree.radius));
    if (tree.height <= 0.0) height.Fail(fmt::format("must be > 0 m, got {}", tree.height));
    p.trees.push_back(tree);
    p.tree_where.push_back(node.Location());
  }
  for (const io::YamlNode& node : f.Required("bushes").Sequence()) {
    io::YamlMap b = node.Map();
    const io::YamlNode radius = b.Required("radius"), risk = b.Required("risk");
    const Bush bush{{b.Require<double>("x"), b.Require<double>("y")}, radius.Number(), risk.Number()};
    b.Finish();
    if (bush.radius <= 0.0) radius.Fail(fmt::format("must be > 0 m, got {}", bush.radius));
    if (!(bush.risk > 0.0 && bush.risk <= 1.0)) risk.Fail(fmt::format("must be in (0, 1], got {}", bush.risk));
    p.bushes.push_back(bush);
    p.bush_where.push_back(node.Location());
  }
  for (const io::YamlNode& node : f.Required("ditches").Sequence()) {
    io::YamlMap d = node.Map();
    const io::YamlNode width = d.Required("width"), depth = d.Required("depth");
    const Ditch ditch{Point(d.Required("start")), Point(d.Required("end")), width.Number(), depth.Number()};
    d.Finish();
    if (!(ditch.width > 0.0 && ditch.width <= kMaxDitchWidth))
      width.Fail(fmt::format("must be in (0, {}] m, got {}", kMaxDitchWidth, ditch.width));
    if (!(ditch.depth > 0.0 && ditch.depth <= kMaxDitchDepth))
      depth.Fail(fmt::format("must be in (0, {}] m, got {}", kMaxDitchDepth, ditch.depth));
    p.ditches.push_back(ditch);
    p.ditch_where.push_back(node.Location());
  }
  f.Finish();
  return p;
}

// The map must be the one the yaml describes, and its layers must hold values of their kind.
void CheckMap(const terrain::GridMap& m, const WorldOptions& o, const std::string& file) {
  const int n = static_cast<int>(std::lround(o.size_m / o.resolution_m));
  if (m.frame_id() != kWorldFrameId)
    throw InputError(file, "geometry", fmt::format("frame_id '{}', expected '{}'", m.frame_id(), kWorldFrameId));
  if (m.position().x() != 0.0 || m.position().y() != 0.0 || std::abs(m.resolution() - o.resolution_m) > 1e-9 * o.resolution_m ||
      m.size().x() != n || m.size().y() != n)
    throw InputError(file, "geometry",
                     fmt::format("map is {} x {} cells at {} m centred at ({}, {}); world.yaml (size_m {}, resolution_m "
                                 "{}) needs {} x {} cells centred at (0, 0)",
                                 m.size().x(), m.size().y(), m.resolution(), m.position().x(), m.position().y(), o.size_m,
                                 o.resolution_m, n, n));
  struct Rule {
    std::string_view layer;
    float lo, hi;
    bool integral;
  };
  constexpr float kBig = 1e30f;
  const Rule rules[] = {{L::kTerrainClass, 0.0f, static_cast<float>(kTerrainClassCount - 1), true},
                        {L::kLethal, 0.0f, 1.0f, false},
                        {L::kRisk, 0.0f, 1.0f, false},
                        {L::kTrail, 0.0f, 1.0f, false},
                        {L::kWater, 0.0f, kBig, false},
                        {L::kFriction, 1e-6f, kBig, false},
                        {L::kMaxSpeed, 0.0f, kBig, false}};
  for (const Rule& r : rules) {
    const Eigen::MatrixXf& v = m.Get(r.layer);
    for (Eigen::Index j = 0; j < v.cols(); ++j)
      for (Eigen::Index i = 0; i < v.rows(); ++i) {
        const float x = v(i, j);
        if (!(x >= r.lo && x <= r.hi) || (r.integral && x != std::floor(x)))
          throw InputError(file, fmt::format("layer '{}'", r.layer),
                           fmt::format("value {} at cell ({}, {}) outside {} [{}, {}]", x, i, j,
                                       r.integral ? "integer ids" : "the range", r.lo, r.hi));
      }
  }
}

}  // namespace

std::string EncodeWorldYaml(const World& w) {
  std::string out = fmt::format(
      "format_version: {}\n"
      "type: {}\n"
      "seed: {}\n"
      "size_m: {}\n"
      "resolution_m: {}\n",
      kWorldFormatVersion, WorldTypeName(w.options.type), w.options.seed, w.options.size_m, w.options.resolution_m);
  out += "trail:\n";
  for (const auto& p : w.trail) out += fmt::format("  - [{}, {}]\n", p.x(), p.y());
  out += w.trees.empty() ? "trees: []\n" : "trees:\n";
  for (const Tree& t : w.trees)
    out += fmt::format("  - {{x: {}, y: {}, radius: {}, height: {}}}\n", t.position.x(), t.position.y(), t.radius, t.height);
  out += w.bushes.empty() ? "bushes: []\n" : "bushes:\n";
  for (const Bush& b : w.bushes)
    out += fmt::format("  - {{x: {}, y: {}, radius: {}, risk: {}}}\n", b.position.x(), b.position.y(), b.radius, b.risk);
  out += w.ditches.empty() ? "ditches: []\n" : "ditches:\n";
  for (const Ditch& d : w.ditches)
    out += fmt::format("  - {{start: [{}, {}], end: [{}, {}], width: {}, depth: {}}}\n", d.start.x(), d.start.y(),
                       d.end.x(), d.end.y(), d.width, d.depth);
  return out;
}

void SaveWorld(const World& world, const std::string& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw std::runtime_error(fmt::format("{}: cannot create directory: {}", dir, ec.message()));
  terrain::SaveGridMap(world.map, PathIn(dir, kWorldMapFile));
  WriteFileAtomically(PathIn(dir, kWorldYamlFile), EncodeWorldYaml(world));
  WriteFileAtomically(PathIn(dir, kWorldPreviewFile), EncodePreviewPng(world));
}

World LoadWorld(const std::string& dir) {
  std::error_code ec;
  const auto status = fs::status(dir, ec);
  if (ec || !fs::exists(status)) throw InputError(dir, "", "world directory not found");
  if (!fs::is_directory(status)) throw InputError(dir, "", "not a directory (expected a world directory)");

  const std::string yaml_path = PathIn(dir, kWorldYamlFile);
  Parsed p = ParseWorldYaml(ReadTextFile(yaml_path), yaml_path);

  const std::string map_path = PathIn(dir, kWorldMapFile);
  terrain::LoadOptions lo;
  lo.required_complete_layers.clear();
  for (const std::string_view name : RequiredWorldLayers()) lo.required_complete_layers.emplace_back(name);
  terrain::GridMap map = terrain::LoadGridMap(map_path, lo);
  CheckMap(map, p.options, map_path);

  auto inside = [&](const Eigen::Vector2d& q, const std::string& where, const char* what) {
    if (!map.IsInside(q))
      throw InputError(yaml_path, where,
                       fmt::format("{} ({}, {}) is outside the map (x and y in [{}, {}) m)", what, q.x(), q.y(),
                                   -0.5 * map.length().x(), 0.5 * map.length().x()));
  };
  for (std::size_t k = 0; k < p.trail.size(); ++k) inside(p.trail[k], p.trail_where[k], "trail point");
  for (std::size_t k = 0; k < p.trees.size(); ++k) inside(p.trees[k].position, p.tree_where[k], "tree position");
  for (std::size_t k = 0; k < p.bushes.size(); ++k) inside(p.bushes[k].position, p.bush_where[k], "bush position");
  for (std::size_t k = 0; k < p.ditches.size(); ++k) {
    inside(p.ditches[k].start, p.ditch_where[k], "ditch start");
    inside(p.ditches[k].end, p.ditch_where[k], "ditch end");
  }
  return World{p.options, std::move(map), std::move(p.trees), std::move(p.bushes), std::move(p.ditches), std::move(p.trail)};
}

}  // namespace beliefdrive::sim
