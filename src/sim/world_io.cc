// World directories: SaveWorld, LoadWorld and the world.yaml format (docs/worlds.md, section 3).
#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <stdexcept>
#include <system_error>

#include <fmt/format.h>
#include <yaml-cpp/yaml.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/error.h"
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

std::string Where(const YAML::Node& node, const std::string& what) {
  const YAML::Mark m = node.Mark();
  if (m.is_null()) return what;
  return fmt::format("line {}, {}", m.line + 1, what);
}

// Reads the fields of one YAML mapping; every key must be read exactly once (Finish checks).
class Fields {
 public:
  Fields(const YAML::Node& node, const std::string& file, std::string what)
      : node_(node), file_(file), what_(std::move(what)) {
    if (!node_.IsMap()) throw InputError(file_, Where(node_, what_), "expected a YAML mapping");
  }
  YAML::Node Get(const std::string& key) {
    seen_.insert(key);
    const YAML::Node& node = node_;  // const lookup: never inserts a key
    const YAML::Node v = node[key];
    if (!v) throw InputError(file_, Where(node_, what_), fmt::format("missing field '{}'", key));
    return v;
  }
  std::string Scalar(const std::string& key) {
    const YAML::Node v = Get(key);
    if (!v.IsScalar()) throw Bad(v, key, "expected a scalar");
    return v.Scalar();
  }
  double Number(const std::string& key) { return ParseNumber(Get(key), Name(key)); }
  uint64_t Unsigned(const std::string& key) {
    const YAML::Node v = Get(key);
    const std::string s = v.IsScalar() ? v.Scalar() : std::string();
    uint64_t out = 0;
    const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), out);
    if (!v.IsScalar() || s.empty() || ec != std::errc() || end != s.data() + s.size())
      throw Bad(v, key, fmt::format("expected an unsigned 64-bit integer, got '{}'", s));
    return out;
  }
  Eigen::Vector2d Point(const std::string& key) { return ParsePoint(Get(key), Name(key)); }
  void Finish() {
    std::set<std::string> keys;
    for (const auto& kv : node_) {
      const std::string key = kv.first.IsScalar() ? kv.first.Scalar() : std::string("<non-scalar key>");
      if (!seen_.count(key)) throw InputError(file_, Where(kv.first, what_), fmt::format("unknown field '{}'", key));
      if (!keys.insert(key).second)
        throw InputError(file_, Where(kv.first, what_), fmt::format("duplicate field '{}'", key));
    }
  }
  InputError Bad(const YAML::Node& v, const std::string& key, const std::string& problem) const {
    return InputError(file_, Where(v, Name(key)), problem);
  }
  std::string Name(const std::string& key) const {
    return what_.empty() ? fmt::format("field '{}'", key) : fmt::format("{}.{}", what_, key);
  }
  double ParseNumber(const YAML::Node& v, const std::string& name) const {
    const std::string s = v.IsScalar() ? v.Scalar() : std::string();
    double out = 0.0;
    const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), out);
    if (!v.IsScalar() || s.empty() || ec != std::errc() || end != s.data() + s.size())
      throw InputError(file_, Where(v, name), fmt::format("expected a number, got '{}'", s));
    if (!std::isfinite(out)) throw InputError(file_, Where(v, name), fmt::format("must be finite, got {}", s));
    return out;
  }
  Eigen::Vector2d ParsePoint(const YAML::Node& v, const std::string& name) const {
    if (!v.IsSequence() || v.size() != 2) throw InputError(file_, Where(v, name), "expected [x, y]");
    return {ParseNumber(v[0], name), ParseNumber(v[1], name)};
  }

 private:
  YAML::Node node_;  // a handle: copies share the node
  const std::string& file_;
  std::string what_;
  std::set<std::string> seen_;
};

YAML::Node Sequence(Fields& f, const std::string& key) {
  const YAML::Node v = f.Get(key);
  if (!v.IsSequence()) throw f.Bad(v, key, "expected a sequence");
  return v;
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
  YAML::Node loaded;
  try {
    loaded = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw InputError(file, e.mark.is_null() ? std::string() : fmt::format("line {}, column {}", e.mark.line + 1, e.mark.column + 1),
                     fmt::format("malformed YAML: {}", e.msg));
  }
  const YAML::Node& root = loaded;  // const lookups from here on
  if (!root.IsMap()) throw InputError(file, "", "expected a YAML mapping (is this a world.yaml?)");
  Parsed p;
  Fields f(root, file, "");
  const std::string version = f.Scalar("format_version");
  if (version != std::to_string(kWorldFormatVersion))
    throw f.Bad(root["format_version"], "format_version",
                fmt::format("unsupported format version '{}' (this reader supports {})", version, kWorldFormatVersion));
  const std::string type = f.Scalar("type");
  try {
    p.options.type = ParseWorldType(type);
  } catch (const std::invalid_argument& e) {
    throw f.Bad(root["type"], "type", e.what());
  }
  p.options.seed = f.Unsigned("seed");
  p.options.size_m = f.Number("size_m");
  p.options.resolution_m = f.Number("resolution_m");
  std::string why;
  if (!p.options.IsValid(&why)) throw InputError(file, Where(root["size_m"], "field 'size_m'/'resolution_m'"), why);

  const YAML::Node trail = Sequence(f, "trail");
  for (std::size_t k = 0; k < trail.size(); ++k) {
    const std::string what = fmt::format("trail[{}]", k);
    p.trail.push_back(f.ParsePoint(trail[k], what));
    p.trail_where.push_back(Where(trail[k], what));
  }
  if (p.trail.size() < 2)
    throw InputError(file, Where(trail, "field 'trail'"), fmt::format("needs at least 2 points, got {}", p.trail.size()));

  const YAML::Node trees = Sequence(f, "trees");
  for (std::size_t k = 0; k < trees.size(); ++k) {
    Fields t(trees[k], file, fmt::format("trees[{}]", k));
    Tree tree{{t.Number("x"), t.Number("y")}, t.Number("radius"), t.Number("height")};
    t.Finish();
    if (tree.radius <= 0.0) throw t.Bad(trees[k]["radius"], "radius", fmt::format("must be > 0 m, got {}", tree.radius));
    if (tree.height <= 0.0) throw t.Bad(trees[k]["height"], "height", fmt::format("must be > 0 m, got {}", tree.height));
    p.trees.push_back(tree);
    p.tree_where.push_back(Where(trees[k], fmt::format("trees[{}]", k)));
  }
  const YAML::Node bushes = Sequence(f, "bushes");
  for (std::size_t k = 0; k < bushes.size(); ++k) {
    Fields b(bushes[k], file, fmt::format("bushes[{}]", k));
    Bush bush{{b.Number("x"), b.Number("y")}, b.Number("radius"), b.Number("risk")};
    b.Finish();
    if (bush.radius <= 0.0) throw b.Bad(bushes[k]["radius"], "radius", fmt::format("must be > 0 m, got {}", bush.radius));
    if (!(bush.risk > 0.0 && bush.risk <= 1.0))
      throw b.Bad(bushes[k]["risk"], "risk", fmt::format("must be in (0, 1], got {}", bush.risk));
    p.bushes.push_back(bush);
    p.bush_where.push_back(Where(bushes[k], fmt::format("bushes[{}]", k)));
  }
  const YAML::Node ditches = Sequence(f, "ditches");
  for (std::size_t k = 0; k < ditches.size(); ++k) {
    Fields d(ditches[k], file, fmt::format("ditches[{}]", k));
    Ditch ditch{d.Point("start"), d.Point("end"), d.Number("width"), d.Number("depth")};
    d.Finish();
    if (!(ditch.width > 0.0 && ditch.width <= kMaxDitchWidth))
      throw d.Bad(ditches[k]["width"], "width", fmt::format("must be in (0, {}] m, got {}", kMaxDitchWidth, ditch.width));
    if (!(ditch.depth > 0.0 && ditch.depth <= kMaxDitchDepth))
      throw d.Bad(ditches[k]["depth"], "depth", fmt::format("must be in (0, {}] m, got {}", kMaxDitchDepth, ditch.depth));
    p.ditches.push_back(ditch);
    p.ditch_where.push_back(Where(ditches[k], fmt::format("ditches[{}]", k)));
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
  Parsed p;
  try {
    p = ParseWorldYaml(ReadTextFile(yaml_path), yaml_path);
  } catch (const YAML::Exception& e) {  // anything yaml-cpp raises outside Load (e.g. a bad node access)
    throw InputError(yaml_path, "", fmt::format("malformed YAML: {}", e.what()));
  }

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
