// Procedural worlds: GenerateWorld and the small helpers of world.h (docs/worlds.md).
//
// Generation works on double-precision work arrays (sx x sy, cell (i, j) at the grid_map
// position t - (index + 0.5) r) and writes float32 layers at the end. Order of the steps:
//   1. smooth base elevation: hills (fBm of gradient noise), plane tilt, side-slope bands, dunes;
//   2. trail polyline and the `trail` layer;  3. ditch geometry (away from the trail and start);
//   4. small bumps (noise everywhere, discrete mounds away from ditches and the trail);
//   5. trail smoothing;  6. ditch carving;  7. ponds (basin + flood fill) and mud patches;
//   8. trees and bushes;  9. classes, friction, lethal, risk;  10. normals, slope, roughness,
//   max_speed.
#include "beliefdrive/sim/world.h"

#include "beliefdrive/math/hash.h"
#include "beliefdrive/math/rng.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"

namespace beliefdrive::sim {
namespace {

namespace L = terrain::layers;
using Eigen::MatrixXd;
using Eigen::Vector2d;

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kPi = std::numbers::pi;

// --- random numbers ---------------------------------------------------------------------------
// The project's generator and sub-streams (math/rng.h); the value noise below hashes lattice
// points with the same SplitMix64 finaliser (math/hash.h): exact integer arithmetic.
constexpr uint64_t Mix64(uint64_t z) { return math::SplitMix64(z); }
constexpr double ToUnit(uint64_t h) { return math::UnitFromBits(h); }

// Independent streams of one seed; adding a stream never changes the others.
enum class Stream : uint64_t {
  kHills = 1, kTilt, kBands, kDunes, kBumpNoise, kBumps, kTrail, kDitches, kPonds, kMud,
  kTrees, kBushes, kClassNoise, kRockNoise, kMudNoise, kGroves, kThickets,
};

// A math::Rng whose key is math::StreamSeed(seed, stream) mixed with the world type (so that two
// types of one seed differ): SplitMix64(StreamSeed(seed, stream) + type).
class Rng : public math::Rng {
 public:
  Rng(uint64_t seed, WorldType type, Stream stream)
      : math::Rng(Mix64(math::StreamSeed(seed, static_cast<uint64_t>(stream)) + static_cast<uint64_t>(type))) {}
  uint64_t Next() { return (*this)(); }
  /// Uniform in the disc of radius r about the origin.
  Vector2d InDisc(double r) {
    const double rho = r * std::sqrt(Uniform());
    const double a = Uniform(0.0, 2.0 * kPi);
    return {rho * std::cos(a), rho * std::sin(a)};
  }
};

// --- noise ------------------------------------------------------------------------------------
constexpr double Fade(double t) { return t * t * t * (t * (t * 6.0 - 15.0) + 10.0); }  // quintic, C2
constexpr double Lerp(double a, double b, double t) { return a + t * (b - a); }
// Cubic smoothstep on [0, 1] (clamped): 0 -> 0, 1 -> 1, zero slope at both ends, max slope 1.5.
constexpr double SmoothStep(double u) {
  u = std::clamp(u, 0.0, 1.0);
  return u * u * (3.0 - 2.0 * u);
}
// Compact smooth bump: 1 at u = 0, 0 with zero slope at |u| >= 1.
constexpr double Bump(double u) {
  const double a = 1.0 - u * u;
  return u * u >= 1.0 ? 0.0 : a * a;
}

// 2D gradient (Perlin) noise over the integer lattice, scaled to about [-1, 1]; 0 at lattice points.
class Noise2 {
 public:
  explicit Noise2(uint64_t key) : key_(key) {}
  double operator()(double x, double y) const {
    const double fx = std::floor(x), fy = std::floor(y);
    const auto ix = static_cast<uint64_t>(static_cast<int64_t>(fx));
    const auto iy = static_cast<uint64_t>(static_cast<int64_t>(fy));
    const double dx = x - fx, dy = y - fy;
    const double n00 = Grad(ix, iy, dx, dy), n10 = Grad(ix + 1, iy, dx - 1.0, dy);
    const double n01 = Grad(ix, iy + 1, dx, dy - 1.0), n11 = Grad(ix + 1, iy + 1, dx - 1.0, dy - 1.0);
    const double u = Fade(dx), v = Fade(dy);
    return std::numbers::sqrt2 * Lerp(Lerp(n00, n10, u), Lerp(n01, n11, u), v);
  }

 private:
  double Grad(uint64_t ix, uint64_t iy, double dx, double dy) const {
    constexpr double s = 0.70710678118654752;  // 8 unit gradients
    static constexpr double kG[8][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}, {s, s}, {-s, s}, {s, -s}, {-s, -s}};
    const uint64_t h = Mix64(key_ + ix * 0x9e3779b97f4a7c15ull + iy * 0xc2b2ae3d27d4eb4full);
    const double* g = kG[h >> 61];
    return g[0] * dx + g[1] * dy;
  }
  uint64_t key_;
};

// 1D gradient noise, about [-1, 1].
class Noise1 {
 public:
  explicit Noise1(uint64_t key) : key_(key) {}
  double operator()(double x) const {
    const double fx = std::floor(x);
    const auto ix = static_cast<uint64_t>(static_cast<int64_t>(fx));
    const double d = x - fx;
    const double g0 = 2.0 * ToUnit(Mix64(key_ + ix * 0x9e3779b97f4a7c15ull)) - 1.0;
    const double g1 = 2.0 * ToUnit(Mix64(key_ + (ix + 1) * 0x9e3779b97f4a7c15ull)) - 1.0;
    return 2.0 * Lerp(g0 * d, g1 * (d - 1.0), Fade(d));
  }

 private:
  uint64_t key_;
};

// Fractal sum of `octaves` Noise2 layers: wavelength halves and amplitude halves per octave;
// normalised by the amplitude sum, so about [-1, 1]. Each octave has its own lattice offset.
class Fbm {
 public:
  Fbm(Rng& rng, double wavelength_m, int octaves) {
    double amp = 1.0, sum = 0.0, inv = 1.0 / wavelength_m;
    for (int o = 0; o < octaves; ++o) {
      oct_.push_back({Noise2(rng.Next()), inv, amp, rng.Uniform(0.0, 1000.0), rng.Uniform(0.0, 1000.0)});
      sum += amp;
      amp *= 0.5;
      inv *= 2.0;
    }
    norm_ = 1.0 / sum;
  }
  double operator()(double x, double y) const {
    double v = 0.0;
    for (const auto& o : oct_) v += o.amp * o.noise(x * o.inv + o.ox, y * o.inv + o.oy);
    return v * norm_;
  }

 private:
  struct Octave {
    Noise2 noise;
    double inv, amp, ox, oy;
  };
  std::vector<Octave> oct_;
  double norm_ = 1.0;
};

// --- geometry ---------------------------------------------------------------------------------
double DistanceToSegment(const Vector2d& p, const Vector2d& a, const Vector2d& b) {
  const Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double t = len2 > 0.0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return (p - (a + t * ab)).norm();
}

double Cross(const Vector2d& a, const Vector2d& b) { return a.x() * b.y() - a.y() * b.x(); }

double SegmentDistance(const Vector2d& a, const Vector2d& b, const Vector2d& c, const Vector2d& d) {
  const double d1 = Cross(b - a, c - a), d2 = Cross(b - a, d - a);
  const double d3 = Cross(d - c, a - c), d4 = Cross(d - c, b - c);
  if (((d1 > 0) != (d2 > 0)) && ((d3 > 0) != (d4 > 0)) && d1 != 0 && d2 != 0 && d3 != 0 && d4 != 0) return 0.0;
  return std::min({DistanceToSegment(a, c, d), DistanceToSegment(b, c, d), DistanceToSegment(c, a, b),
                   DistanceToSegment(d, a, b)});
}

double PolylineLength(const std::vector<Vector2d>& pts) {
  double len = 0.0;
  for (std::size_t k = 0; k + 1 < pts.size(); ++k) len += (pts[k + 1] - pts[k]).norm();
  return len;
}

double DistanceToPolyline(const Vector2d& p, const std::vector<Vector2d>& pts) {
  double d = kInf;
  for (std::size_t k = 0; k + 1 < pts.size(); ++k) d = std::min(d, DistanceToSegment(p, pts[k], pts[k + 1]));
  return d;
}

// Cell geometry of the square world map centred at (0, 0), in grid_map index order.
struct Raster {
  int n;        // cells per side
  double res;   // [m]
  double half;  // L / 2 [m]
  double X(int i) const { return half - (i + 0.5) * res; }
  double Y(int j) const { return half - (j + 0.5) * res; }
  Vector2d P(int i, int j) const { return {X(i), Y(j)}; }
  // Rows whose centre x lies in [lo, hi] (inclusive, clamped to the map; empty if first > last).
  std::pair<int, int> Rows(double lo, double hi) const {
    return {std::max(0, static_cast<int>(std::ceil((half - hi) / res - 0.5))),
            std::min(n - 1, static_cast<int>(std::floor((half - lo) / res - 0.5)))};
  }
  std::pair<int, int> Cols(double lo, double hi) const { return Rows(lo, hi); }  // square map, same formula
  // Calls f(i, j, p) for every cell centre within the box [c - r, c + r].
  template <typename F>
  void ForBox(const Vector2d& c, double r, F&& f) const {
    const auto [i0, i1] = Rows(c.x() - r, c.x() + r);
    const auto [j0, j1] = Cols(c.y() - r, c.y() + r);
    for (int j = j0; j <= j1; ++j)
      for (int i = i0; i <= i1; ++i) f(i, j, P(i, j));
  }
  template <typename F>
  void ForSegmentBox(const Vector2d& a, const Vector2d& b, double r, F&& f) const {
    const auto [i0, i1] = Rows(std::min(a.x(), b.x()) - r, std::max(a.x(), b.x()) + r);
    const auto [j0, j1] = Cols(std::min(a.y(), b.y()) - r, std::max(a.y(), b.y()) + r);
    for (int j = j0; j <= j1; ++j)
      for (int i = i0; i <= i1; ++i) f(i, j, P(i, j));
  }
  bool InsideWithMargin(const Vector2d& p, double margin) const {
    return std::abs(p.x()) <= half - margin && std::abs(p.y()) <= half - margin;
  }
};

// Does the disc (c, r) overlap the square cell centred at p with side res? (The footprint rule
// of trees and bushes: every cell the disc touches, so a thin trunk still marks its cell.)
bool DiscTouchesCell(const Vector2d& c, double r, const Vector2d& p, double res) {
  const double dx = std::max(std::abs(c.x() - p.x()) - 0.5 * res, 0.0);
  const double dy = std::max(std::abs(c.y() - p.y()) - 0.5 * res, 0.0);
  return dx * dx + dy * dy < r * r;
}

// Box mean of a field over the (2w+1)^2 window, clamped at the map border.
MatrixXd BoxMean(const MatrixXd& f, int w) {
  const Eigen::Index n = f.rows(), m = f.cols();
  MatrixXd t = MatrixXd::Zero(n + 1, m + 1);
  for (Eigen::Index j = 0; j < m; ++j)
    for (Eigen::Index i = 0; i < n; ++i) t(i + 1, j + 1) = f(i, j) + t(i, j + 1) + t(i + 1, j) - t(i, j);
  MatrixXd out(n, m);
  for (Eigen::Index j = 0; j < m; ++j) {
    const Eigen::Index j0 = std::max<Eigen::Index>(0, j - w), j1 = std::min<Eigen::Index>(m - 1, j + w);
    for (Eigen::Index i = 0; i < n; ++i) {
      const Eigen::Index i0 = std::max<Eigen::Index>(0, i - w), i1 = std::min<Eigen::Index>(n - 1, i + w);
      const double s = t(i1 + 1, j1 + 1) - t(i0, j1 + 1) - t(i1 + 1, j0) + t(i0, j0);
      out(i, j) = s / static_cast<double>((i1 - i0 + 1) * (j1 - j0 + 1));
    }
  }
  return out;
}

// Distance-like clearance [m] to a set of features, rasterised at cell centres up to kReach from
// each feature (+inf beyond; reach 6 m + 2 cells). Clearance(q) is a lower bound of the true clearance at any point q
// (distance is 1-Lipschitz and q is within res / sqrt(2) of its cell centre), so placement tests
// against it are conservative and cost O(1) instead of a loop over every feature.
class ClearanceField {
 public:
  // Reach [m]: above every clearance a placement asks for (<= 4 m + 1 cell) plus one cell.
  explicit ClearanceField(const Raster& r)
      : r_(r), reach_(6.0 + 2.0 * r.res), d_(MatrixXd::Constant(r.n, r.n, kInf)) {}
  /// Distance to the segment a-b minus `offset` (e.g. the half-width of a ditch).
  void AddSegment(const Vector2d& a, const Vector2d& b, double offset) {
    r_.ForSegmentBox(a, b, offset + reach_, [&](int i, int j, const Vector2d& q) {
      d_(i, j) = std::min(d_(i, j), DistanceToSegment(q, a, b) - offset);
    });
  }
  void AddDisc(const Vector2d& c, double radius) { AddSegment(c, c, radius); }
  double Clearance(const Vector2d& q) const {
    const int i = std::clamp(static_cast<int>(std::floor((r_.half - q.x()) / r_.res)), 0, r_.n - 1);
    const int j = std::clamp(static_cast<int>(std::floor((r_.half - q.y()) / r_.res)), 0, r_.n - 1);
    return d_(i, j) - 0.70710678118654752 * r_.res;
  }
  const MatrixXd& at_cells() const { return d_; }  ///< exact clearance of each cell centre (within reach)

 private:
  Raster r_;
  double reach_;
  MatrixXd d_;
};

// --- per-type parameters ----------------------------------------------------------------------
// Densities are per hectare (1e4 m^2) or per 100 m of map side; every count is at least 1.
struct Range {
  double lo, hi;
};
struct TypeParams {
  double hill_amplitude;   // [m] half peak-to-peak of the fBm
  double hill_wavelength;  // [m] of the first octave
  int hill_octaves;
  Range tilt;              // plane gradient [-]
  double bands_per_100m;   // side-slope bands
  Range band_height;       // [m] step height
  Range band_slope;        // [-] max gradient across the band
  bool dunes;
  Range dune_height, dune_wavelength;  // [m]
  double bump_noise;       // [m] amplitude of the 2-4 m noise
  double bumps_per_ha;
  double bump_height_max;  // [m]
  bool rocky_bumps;        // discrete bumps are rocks (class rock)
  double ditches_per_ha;   // chains of 1..ditch_segments segments
  int ditch_segments;
  Range ditch_width, ditch_depth;  // [m]
  double trees_per_ha;
  int tree_group;          // trees per grove
  Range tree_radius, tree_height;  // [m]
  double bush_clusters_per_ha;
  int bushes_per_cluster;
  double bush_cluster_radius;      // [m]
  Range bush_radius, bush_risk;
  double mud_per_ha;
  Range mud_radius;        // [m]
  double ponds_per_ha;
  Range pond_radius;       // [m]
};

TypeParams ParamsFor(WorldType t) {
  TypeParams p{};
  switch (t) {
    case WorldType::kDesert:  // open, gentle hills, sand/dirt, few bushes, dry washes
      p = {2.5, 90.0, 4, {0.005, 0.02}, 0.5, {1.0, 2.5}, {0.06, 0.12}, false, {0, 0}, {1, 1},
           0.04, 30.0, 0.25, true, 2.0, 5, {1.5, 3.0}, {0.3, 0.9},
           2.0, 1, {0.15, 0.3}, {3.0, 6.0}, 6.0, 4, 6.0, {0.4, 1.0}, {0.2, 0.6},
           0.5, {2.0, 4.0}, 0.25, {3.0, 5.0}};
      break;
    case WorldType::kRanch:  // rolling hills, grass/dirt, oak trees, trails, mud patches
      p = {5.0, 70.0, 5, {0.01, 0.04}, 1.0, {1.5, 3.5}, {0.10, 0.22}, false, {0, 0}, {1, 1},
           0.03, 15.0, 0.2, false, 1.0, 3, {1.0, 2.5}, {0.4, 1.5},
           12.0, 3, {0.25, 0.6}, {6.0, 12.0}, 8.0, 5, 6.0, {0.5, 1.2}, {0.3, 0.8},
           3.0, {2.0, 6.0}, 1.0, {3.0, 7.0}};
      break;
    case WorldType::kSage:  // dense bushes, side slopes, some trees
      p = {4.0, 55.0, 5, {0.03, 0.07}, 2.0, {2.0, 5.0}, {0.18, 0.35}, false, {0, 0}, {1, 1},
           0.05, 30.0, 0.25, true, 1.0, 3, {1.0, 2.5}, {0.3, 1.2},
           5.0, 2, {0.15, 0.4}, {3.0, 7.0}, 40.0, 15, 8.0, {0.5, 1.5}, {0.4, 1.0},
           1.0, {2.0, 4.0}, 0.5, {3.0, 5.0}};
      break;
    case WorldType::kDunes:  // large smooth sand dunes, steep lee faces
      p = {1.0, 120.0, 3, {0.0, 0.01}, 0.25, {0.5, 1.0}, {0.05, 0.08}, true, {4.0, 7.0}, {35.0, 50.0},
           0.01, 3.0, 0.1, false, 0.25, 2, {1.5, 3.0}, {0.3, 0.6},
           0.5, 1, {0.15, 0.3}, {2.5, 5.0}, 3.0, 4, 5.0, {0.4, 0.9}, {0.2, 0.5},
           0.25, {2.0, 4.0}, 0.25, {3.0, 5.0}};
      break;
  }
  return p;
}

// At least 1 at full density (the type's character); `scale` is WorldFeatures::object_density.
int CountFor(double density, double amount, double scale = 1.0) {
  if (scale <= 0.0) return 0;
  return std::max(1, static_cast<int>(std::lround(density * amount * scale)));
}

// Max speed of a class on level, clear ground [m/s].
double ClassSpeed(TerrainClass c) {
  switch (c) {
    case TerrainClass::kDirt: return kWorldSpeedLimit;
    case TerrainClass::kSand: return 11.0;
    case TerrainClass::kGrass: return 12.0;
    case TerrainClass::kMud: return 5.0;
    case TerrainClass::kRock: return 8.0;
    case TerrainClass::kWater: return 3.0;
  }
  return kWorldSpeedLimit;
}

Raster MakeRaster(const WorldOptions& o) {
  const int n = static_cast<int>(std::lround(o.size_m / o.resolution_m));
  return {n, o.resolution_m, 0.5 * (static_cast<double>(n) * o.resolution_m)};  // as GridMap: L = n r
}

struct Pond {
  Vector2d centre;
  double radius;
};

}  // namespace

// Step 1 of the generator as a function of the position: hills, plane tilt, side-slope bands,
// dunes and the designed side slope and hills, with the streams and draws of the world.
struct BaseElevation::Impl {
  // Side-slope bands: a smooth step of height h across a (noise-warped) line; across the band
  // of width 2w the gradient peaks at 1.5 h / (2 w) = the drawn band slope.
  struct Band {
    Vector2d c, nrm;
    double h, w;
    Noise1 warp;
  };
  static constexpr double kWindward = 0.72;  // dunes: the windward share of the wavelength
  static constexpr double kCrestWarp = 12.0;  // [m] along-wind displacement of the crests

  explicit Impl(const WorldOptions& o)
      : p(ParamsFor(o.type)), side_slope(o.features.side_slope), designed_hills(o.features.hills), hr(o.seed, o.type, Stream::kHills), hills(hr, p.hill_wavelength, p.hill_octaves),
        dr(o.seed, o.type, Stream::kDunes), wind(dr.Uniform(0.0, 2.0 * kPi)), wd(std::cos(wind), std::sin(wind)),
        dune_h(dr.Uniform(p.dune_height.lo, p.dune_height.hi)), dune_l(dr.Uniform(p.dune_wavelength.lo, p.dune_wavelength.hi)),
        dune_phase(dr.Uniform()), crest_warp(dr, 90.0, 2), dune_amp(dr, 120.0, 2) {
    Rng tr(o.seed, o.type, Stream::kTilt);
    const double tilt = tr.Uniform(p.tilt.lo, p.tilt.hi), tilt_dir = tr.Uniform(0.0, 2.0 * kPi);
    g = tilt * Vector2d(std::cos(tilt_dir), std::sin(tilt_dir));
    const double half = MakeRaster(o).half;
    Rng br(o.seed, o.type, Stream::kBands);
    const int nb = CountFor(p.bands_per_100m, o.size_m / 100.0);
    for (int k = 0; k < nb; ++k) {
      const Vector2d c(br.Uniform(-half, half), br.Uniform(-half, half));
      const double a = br.Uniform(0.0, 2.0 * kPi);
      const double h = br.Uniform(p.band_height.lo, p.band_height.hi) * (br.Uniform() < 0.5 ? -1.0 : 1.0);
      const double slope = br.Uniform(p.band_slope.lo, p.band_slope.hi);
      bands.push_back({c, Vector2d(std::cos(a), std::sin(a)), h, 0.75 * std::abs(h) / slope, Noise1(br.Next())});
    }
  }

  double DesignedHills(const Vector2d& q) const {  // [m] the sum of the explicit hills at q
    double z = 0.0;
    for (const Hill& h : designed_hills) {
      const double s2 = (q - h.position).squaredNorm() / (h.radius * h.radius);
      if (s2 < 1.0) z += h.height * (1.0 - s2) * (1.0 - s2);
    }
    return z;
  }

  double At(const Vector2d& q) const {
    double z = p.hill_amplitude * hills(q.x(), q.y()) + g.dot(q) + side_slope.dot(q) + DesignedHills(q);
    for (const Band& b : bands) {
      const double d0 = (q - b.c).dot(b.nrm);
      if (std::abs(d0) > 1.5 * b.w) {  // the warp (|Noise1| <= 1, so <= 0.3 w) cannot reach the band
        z += d0 > 0.0 ? b.h : 0.0;
        continue;
      }
      const Vector2d along(-b.nrm.y(), b.nrm.x());
      const double d = d0 + 0.3 * b.w * b.warp(along.dot(q - b.c) / 60.0);
      z += b.h * SmoothStep((d + b.w) / (2.0 * b.w));
    }
    if (p.dunes) {
      // Asymmetric ridges across the wind: windward rise over a fraction kWindward of the
      // wavelength, lee (slip) face over the rest; both smoothsteps, so crests and troughs are round.
      const double s = wd.dot(q) + kCrestWarp * crest_warp(q.x(), q.y());
      const double ph = s / dune_l + dune_phase;
      const double fr = ph - std::floor(ph);
      const double shape = fr < kWindward ? SmoothStep(fr / kWindward) : SmoothStep((1.0 - fr) / (1.0 - kWindward));
      z += dune_h * (0.7 + 0.3 * dune_amp(q.x(), q.y())) * shape;
    }
    return z;
  }

  const TypeParams p;
  const Vector2d side_slope;         // the designed features of step 1
  const std::vector<Hill> designed_hills;
  Rng hr;
  const Fbm hills;
  Vector2d g;
  std::vector<Band> bands;
  Rng dr;
  const double wind;
  const Vector2d wd;
  const double dune_h, dune_l, dune_phase;
  const Fbm crest_warp, dune_amp;
};

BaseElevation::BaseElevation(const WorldOptions& o) : impl_(std::make_unique<Impl>(o)) {}
BaseElevation::~BaseElevation() = default;
double BaseElevation::operator()(const Eigen::Vector2d& q) const { return impl_->At(q); }
double BaseElevation::SlopeAt(const Eigen::Vector2d& q, double h) const {
  const double gx = (impl_->At(q + Vector2d(h, 0.0)) - impl_->At(q - Vector2d(h, 0.0))) / (2.0 * h);
  const double gy = (impl_->At(q + Vector2d(0.0, h)) - impl_->At(q - Vector2d(0.0, h))) / (2.0 * h);
  return std::atan(std::hypot(gx, gy));
}

namespace {

// The generator's state while one world is built.
class Generator {
 public:
  explicit Generator(const WorldOptions& o)
      : o_(o), f_(o.features), p_(ParamsFor(o.type)),
        r_{MakeRaster(o)},
        area_ha_(o.size_m * o.size_m / 1e4), trail_clear_(r_), ditch_clear_(r_), pond_clear_(r_),
        buckets_per_side_(std::max(1, static_cast<int>(std::ceil(o.size_m / kBucket)))),
        tree_buckets_(static_cast<std::size_t>(buckets_per_side_) * buckets_per_side_) {
    const int n = r_.n;
    elev_ = MatrixXd::Zero(n, n);
    trail_ = MatrixXd::Zero(n, n);
    water_ = MatrixXd::Zero(n, n);
    ditch_floor_ = MatrixXd::Zero(n, n);
    rock_ = Eigen::MatrixXi::Zero(n, n);
    mud_ = Eigen::MatrixXi::Zero(n, n);
  }

  World Run() {
    BaseElevation();
    Trail();
    DitchGeometry();
    RasteriseDitches();
    Bumps();
    SmoothTrail();
    CarveDitches();
    Ponds();
    Mud();
    Trees();
    Bushes();
    return Assemble();
  }

 private:
  Rng R(Stream s) const { return Rng(o_.seed, o_.type, s); }

  // 1. Hills, plane tilt, side-slope bands, dunes, the designed side slope and hills
  // (BaseElevation, which a course generator can also evaluate at any point).
  void BaseElevation() {
    const sim::BaseElevation field(o_);
    for (int j = 0; j < r_.n; ++j)
      for (int i = 0; i < r_.n; ++i) elev_(i, j) = field(r_.P(i, j));
  }

  // 2. Trail: a smooth polyline across the map near its centre, 2 m vertices.
  void Trail() {
    if (!f_.trail.empty()) {
      trail_pts_ = f_.trail;
    } else {
      GeneratedTrail();
    }
    // trail = 1 within 0.5 m of the centre line, smoothstep down to 0 at kTrailHalfWidth.
    for (std::size_t k = 0; k + 1 < trail_pts_.size(); ++k) trail_clear_.AddSegment(trail_pts_[k], trail_pts_[k + 1], 0.0);
    if (trail_pts_.size() == 1) trail_clear_.AddDisc(trail_pts_[0], 0.0);
    const MatrixXd& dist = trail_clear_.at_cells();
    constexpr double kCore = 0.5;  // [m]
    for (Eigen::Index c = 0; c < dist.size(); ++c)
      trail_.data()[c] = 1.0 - SmoothStep((dist.data()[c] - kCore) / (kTrailHalfWidth - kCore));
  }
  void GeneratedTrail() {
    Rng rng = R(Stream::kTrail);
    const double a = rng.Uniform(0.0, 2.0 * kPi);
    const Vector2d dir(std::cos(a), std::sin(a)), perp(-dir.y(), dir.x());
    const Vector2d c0(rng.Uniform(-0.05, 0.05) * o_.size_m, rng.Uniform(-0.05, 0.05) * o_.size_m);
    const double amp = 0.1 * o_.size_m, wavelength = std::max(60.0, 0.5 * o_.size_m);
    const Noise1 lateral(rng.Next());
    const double off = rng.Uniform(0.0, 100.0);
    constexpr double kStep = 2.0;  // [m]
    const int half_steps = static_cast<int>(std::ceil(0.75 * o_.size_m / kStep));
    auto at = [&](int k) { return Vector2d(c0 + k * kStep * dir + amp * lateral(k * kStep / wavelength + off) * perp); };
    constexpr double kMargin = 0.5;  // [m] from the map border
    int lo = 0, hi = 0;
    while (lo > -half_steps && r_.InsideWithMargin(at(lo - 1), kMargin)) --lo;
    while (hi < half_steps && r_.InsideWithMargin(at(hi + 1), kMargin)) ++hi;
    for (int k = lo; k <= hi; ++k) trail_pts_.push_back(at(k));
  }

  // Is the disc (q, rad) clear of every corridor of the features?
  bool ClearOfCorridors(const Vector2d& q, double rad) const {
    for (const Corridor& c : f_.corridors)
      if (DistanceToPolyline(q, c.points) < c.half_width_m + rad) return false;
    return true;
  }
  bool SegmentClearOfCorridors(const Vector2d& a, const Vector2d& b, double rad) const {
    for (const Corridor& c : f_.corridors) {
      if (c.points.size() == 1 && DistanceToSegment(c.points[0], a, b) < c.half_width_m + rad) return false;
      for (std::size_t k = 0; k + 1 < c.points.size(); ++k)
        if (SegmentDistance(a, b, c.points[k], c.points[k + 1]) < c.half_width_m + rad) return false;
    }
    return true;
  }

  double TrailDistance(const Vector2d& q) const { return DistanceToPolyline(q, trail_pts_); }
  double TrailDistance(const Vector2d& a, const Vector2d& b) const {
    double d = kInf;
    for (std::size_t k = 0; k + 1 < trail_pts_.size(); ++k)
      d = std::min(d, SegmentDistance(a, b, trail_pts_[k], trail_pts_[k + 1]));
    return d;
  }
  double DitchClearance(const Vector2d& q) const {  // distance to the nearest ditch bank [m] (exact)
    double d = kInf;
    for (const Ditch& t : ditches_) d = std::min(d, DistanceToSegment(q, t.start, t.end) - 0.5 * t.width);
    return d;
  }
  // Conservative O(1) forms for the many small objects (valid below the fields' reach).
  double TrailClearance(const Vector2d& q) const { return trail_clear_.Clearance(q); }
  double BankClearance(const Vector2d& q) const { return ditch_clear_.Clearance(q); }

  // 3. Ditches: chains of straight segments (washes, drainage ditches) sharing width and depth.
  void DitchGeometry() {
    ditches_ = f_.ditches;
    Rng rng = R(Stream::kDitches);
    const int chains = CountFor(p_.ditches_per_ha, area_ha_, f_.object_density);
    for (int c = 0; c < chains; ++c) {
      const double w = rng.Uniform(p_.ditch_width.lo, p_.ditch_width.hi);
      const double depth = std::min(rng.Uniform(p_.ditch_depth.lo, p_.ditch_depth.hi), 0.5 * w);  // walls <= ~57 deg
      const int segments = rng.Int(1, p_.ditch_segments);
      Vector2d start;
      double heading = 0.0;
      for (int s = 0; s < segments; ++s) {
        bool placed = false;
        for (int attempt = 0; attempt < (s == 0 ? 60 : 12) && !placed; ++attempt) {
          if (s == 0) {
            start = Vector2d(rng.Uniform(-r_.half, r_.half), rng.Uniform(-r_.half, r_.half));
            heading = rng.Uniform(0.0, 2.0 * kPi);
          }
          const double h = s == 0 ? heading : heading + rng.Uniform(-0.5, 0.5);
          const Vector2d end = start + rng.Uniform(8.0, 25.0) * Vector2d(std::cos(h), std::sin(h));
          const double margin = 0.5 * w + 1.0;
          if (!r_.InsideWithMargin(start, margin) || !r_.InsideWithMargin(end, margin)) continue;
          if (DistanceToSegment(Vector2d::Zero(), start, end) < kStartClearRadius + 0.5 * w) continue;
          if (TrailDistance(start, end) < kTrailHalfWidth + 0.5 * w + 1.0) continue;
          if (!SegmentClearOfCorridors(start, end, 0.5 * w + 1.0)) continue;
          ditches_.push_back({start, end, w, depth});
          start = end;
          heading = h;
          placed = true;
        }
        if (!placed) break;
      }
    }
  }

  void RasteriseDitches() {
    for (const Ditch& t : ditches_) ditch_clear_.AddSegment(t.start, t.end, 0.5 * t.width);
  }

  // 4. Small bumps: 2-4 m noise everywhere plus discrete mounds/rocks off ditches and the trail.
  void Bumps() {
    Rng nr = R(Stream::kBumpNoise);
    const Fbm bumps(nr, 4.0, 2);
    for (int j = 0; j < r_.n; ++j)
      for (int i = 0; i < r_.n; ++i) elev_(i, j) += p_.bump_noise * bumps(r_.X(i), r_.Y(j));
    Rng rng = R(Stream::kBumps);
    const int count = CountFor(p_.bumps_per_ha, area_ha_, f_.object_density);
    for (int k = 0; k < count; ++k) {
      const Vector2d c(rng.Uniform(-r_.half, r_.half), rng.Uniform(-r_.half, r_.half));
      const double rad = rng.Uniform(0.4, 1.2), h = rng.Uniform(0.05, p_.bump_height_max);
      if (BankClearance(c) < rad + 1.0 || TrailClearance(c) < kTrailHalfWidth + rad) continue;
      r_.ForBox(c, rad, [&](int i, int j, const Vector2d& q) {
        const double u = (q - c).norm() / rad;
        elev_(i, j) += h * Bump(u);
        if (p_.rocky_bumps && u < 0.7) rock_(i, j) = 1;
      });
    }
  }

  // 5. Trail cells are smoothed: blend towards the 1.5 m box mean with weight `trail`.
  void SmoothTrail() {
    const MatrixXd mean = BoxMean(elev_, static_cast<int>(std::lround(1.5 / r_.res)));
    elev_ += (trail_.array() * (mean - elev_).array()).matrix();
  }

  // 6. Carve: depth * Bump(d / (w/2)) below the surface, the deepest ditch winning where they meet.
  void CarveDitches() {
    MatrixXd carve = MatrixXd::Zero(r_.n, r_.n);
    for (const Ditch& t : ditches_)
      r_.ForSegmentBox(t.start, t.end, 0.5 * t.width, [&](int i, int j, const Vector2d& q) {
        const double f = Bump(DistanceToSegment(q, t.start, t.end) / (0.5 * t.width));
        carve(i, j) = std::max(carve(i, j), t.depth * f);
        ditch_floor_(i, j) = std::max(ditch_floor_(i, j), f);
      });
    elev_ -= carve;
  }

  // Elevation minus its 10 m box mean: negative in low areas. Computed once, before the ponds
  // (their bowls are local and kept apart, so it is not refreshed).
  const MatrixXd& Lowness() {
    if (lowness_.size() == 0) lowness_ = elev_ - BoxMean(elev_, static_cast<int>(std::lround(10.0 / r_.res)));
    return lowness_;
  }
  double At(const MatrixXd& f, const Vector2d& q) const {
    const int i = std::clamp(static_cast<int>(std::floor((r_.half - q.x()) / r_.res)), 0, r_.n - 1);
    const int j = std::clamp(static_cast<int>(std::floor((r_.half - q.y()) / r_.res)), 0, r_.n - 1);
    return f(i, j);
  }

  // 7a. Ponds in low areas. A site is the best of 32 admissible candidates by (dig + lowness),
  // dig = z(centre) - min z within 2 R. The ground is lowered to a bowl,
  //   bowl(d) = z_f + D (d / R)^2 for d <= R, z_f + D + 0.35 (d - R) beyond (a 0.35 bank),
  //   z = min(z, bowl), z_f = (min z within 2 R) - D - 2 cm,
  // and the water, level z_f + D, fills the bowl (depth <= D <= kMaxWaterDepth). Every cell
  // within 2 R was above the level before, so the ring R..2R dams the pond.
  void Ponds() {
    Rng rng = R(Stream::kPonds);
    const int count = CountFor(p_.ponds_per_ha, area_ha_, f_.object_density);
    for (int k = 0; k < count; ++k) {
      const double rad = rng.Uniform(p_.pond_radius.lo, p_.pond_radius.hi);
      const double depth = rng.Uniform(0.5 * kMaxWaterDepth, kMaxWaterDepth);
      // Small maps may have no room: retry smaller.
      for (const double scale : {1.0, 0.7, 0.5})
        if (PlacePond(rng, std::max(1.5, scale * rad), depth)) break;
    }
  }
  bool PlacePond(Rng& rng, double rad, double depth) {
    constexpr double kBank = 0.35;    // [-] bank gradient beyond R
    constexpr double kMaxDig = 1.0;   // [m] no deeper hollows
    auto min_near = [&](const Vector2d& c) {
      double z = kInf;
      r_.ForBox(c, 2.0 * rad, [&](int i, int j, const Vector2d& q) {
        if ((q - c).norm() <= 2.0 * rad) z = std::min(z, elev_(i, j));
      });
      return z;
    };
    Vector2d best;
    double best_score = kInf;
    for (int c = 0; c < 32; ++c) {
      const Vector2d q(rng.Uniform(-r_.half, r_.half), rng.Uniform(-r_.half, r_.half));
      if (!Admissible(q, 2.0 * rad, 2.0)) continue;
      bool clear = true;
      for (const Pond& o : ponds_) clear = clear && (q - o.centre).norm() >= 2.0 * rad + o.radius + 2.0;
      if (!clear) continue;
      const double dig = At(elev_, q) - min_near(q);
      const double score = dig + At(Lowness(), q);
      if (dig <= kMaxDig && score < best_score) best_score = score, best = q;
    }
    if (best_score == kInf) return false;
    const double floor = min_near(best) - depth - 0.02, level = floor + depth;
    auto bowl = [&](double d) { return d <= rad ? floor + depth * (d / rad) * (d / rad) : level + kBank * (d - rad); };
    // The bowl must climb out of the ground inside the box: no cliff at its edge.
    double box = 0.0;
    for (double b = rad + 6.0; b <= rad + 36.0 && box == 0.0; b += 6.0) {
      bool out = true;
      r_.ForBox(best, b, [&](int i, int j, const Vector2d& q) {
        const double d = (q - best).norm();
        if (d > b - 1.5 * r_.res && d <= b && bowl(d) < elev_(i, j)) out = false;
      });
      if (out) box = b;
    }
    if (box == 0.0) return false;
    r_.ForBox(best, box, [&](int i, int j, const Vector2d& q) {
      const double d = (q - best).norm();
      if (d <= box) elev_(i, j) = std::min(elev_(i, j), bowl(d));
    });
    if (!Fill(best, 2.0 * rad, level)) return false;
    ponds_.push_back({best, 2.0 * rad});
    pond_clear_.AddDisc(best, 2.0 * rad);
    return true;
  }
  // Is a disc of radius `rad` at q clear of the start zone, the trail, ditches and the border?
  bool Admissible(const Vector2d& q, double rad, double trail_gap) const {
    return r_.InsideWithMargin(q, rad) && q.norm() >= kStartClearRadius + rad &&
           TrailDistance(q) >= kTrailHalfWidth + rad + trail_gap && DitchClearance(q) >= rad + 1.0 &&
           ClearOfCorridors(q, rad);
  }
  // Flood-fills (4-connected) from the lowest cell near c every cell below level - 1 mm; false
  // (and nothing written) if the water would reach the disc of radius `rad`.
  bool Fill(const Vector2d& c, double rad, double level) {
    const auto [i0, i1] = r_.Rows(c.x() - rad, c.x() + rad);
    const auto [j0, j1] = r_.Cols(c.y() - rad, c.y() + rad);
    const int ni = i1 - i0 + 1, nj = j1 - j0 + 1;
    if (ni <= 0 || nj <= 0) return false;
    int mi = -1, mj = -1;
    for (int j = j0; j <= j1; ++j)
      for (int i = i0; i <= i1; ++i)
        if ((r_.P(i, j) - c).norm() < 0.25 * rad && (mi < 0 || elev_(i, j) < elev_(mi, mj))) mi = i, mj = j;
    constexpr double kMinDepth = 1e-3;  // [m] shallower is dry
    if (mi < 0 || elev_(mi, mj) >= level - kMinDepth) return false;
    std::vector<char> wet(static_cast<std::size_t>(ni) * nj, 0);
    std::vector<int> queue(1, (mi - i0) + (mj - j0) * ni);
    wet[queue[0]] = 1;
    for (std::size_t h = 0; h < queue.size(); ++h) {
      const int li = queue[h] % ni, lj = queue[h] / ni;
      const int di[4] = {1, -1, 0, 0}, dj[4] = {0, 0, 1, -1};
      for (int d = 0; d < 4; ++d) {
        const int i = i0 + li + di[d], j = j0 + lj + dj[d];
        if (i < 0 || j < 0 || i >= r_.n || j >= r_.n || elev_(i, j) >= level - kMinDepth) continue;
        if (i < i0 || i > i1 || j < j0 || j > j1 || (r_.P(i, j) - c).norm() >= rad) return false;  // would spill
        const int l = (i - i0) + (j - j0) * ni;
        if (!wet[l]) wet[l] = 1, queue.push_back(l);
      }
    }
    for (const int l : queue) {
      const int i = i0 + l % ni, j = j0 + l / ni;
      water_(i, j) = level - elev_(i, j);
    }
    return true;
  }

  // 7b. Mud patches: noise-edged blobs in low spots, off the trail core.
  void Mud() {
    Rng rng = R(Stream::kMud);
    Rng nr = R(Stream::kMudNoise);
    const Fbm edge(nr, 3.0, 2);
    auto stamp = [&](const Vector2d& c, double rad) {
      r_.ForBox(c, 1.35 * rad, [&](int i, int j, const Vector2d& q) {
        if ((q - c).norm() / rad + 0.35 * edge(q.x(), q.y()) < 1.0) mud_(i, j) = 1;
      });
    };
    for (const MudPatch& m : f_.mud) stamp(m.position, m.radius);
    const int count = CountFor(p_.mud_per_ha, area_ha_, f_.object_density);
    for (int k = 0; k < count; ++k) {
      const double rad = rng.Uniform(p_.mud_radius.lo, p_.mud_radius.hi);
      Vector2d best;
      double best_low = kInf;
      for (int c = 0; c < 8; ++c) {
        const Vector2d q(rng.Uniform(-r_.half, r_.half), rng.Uniform(-r_.half, r_.half));
        if (!r_.InsideWithMargin(q, 1.35 * rad) || q.norm() < kStartClearRadius + 1.35 * rad ||
            TrailDistance(q) < 1.35 * rad || !ClearOfCorridors(q, 1.35 * rad))
          continue;
        const double low = At(Lowness(), q);
        if (low < best_low) best_low = low, best = q;
      }
      if (best_low == kInf) continue;
      stamp(best, rad);
    }
  }

  bool ClearOfWater(const Vector2d& q, double rad) const { return pond_clear_.Clearance(q) >= rad + 1.0; }

  // Tree buckets: kBucket squares over the map, so spacing tests look at 3 x 3 buckets only.
  int Bucket(const Vector2d& q, int di, int dj) const {
    const int bi = std::clamp(static_cast<int>(std::floor((q.x() + r_.half) / kBucket)), 0, buckets_per_side_ - 1) + di;
    const int bj = std::clamp(static_cast<int>(std::floor((q.y() + r_.half) / kBucket)), 0, buckets_per_side_ - 1) + dj;
    if (bi < 0 || bj < 0 || bi >= buckets_per_side_ || bj >= buckets_per_side_) return -1;
    return bi + bj * buckets_per_side_;
  }
  // Is every trunk at least `gap` from the disc (q, rad)? (gap + radii < kBucket.)
  bool ClearOfTrees(const Vector2d& q, double rad, double gap) const {
    for (int dj = -1; dj <= 1; ++dj)
      for (int di = -1; di <= 1; ++di) {
        const int b = Bucket(q, di, dj);
        if (b < 0) continue;
        for (const int k : tree_buckets_[b])
          if ((q - trees_[k].position).norm() < rad + trees_[k].radius + gap) return false;
      }
    return true;
  }

  // 8a. Trees: groves of tree_group around random anchors; trunks clear of the start zone, the
  // trail (so no lethal cell has trail > 0), ditches, ponds and each other.
  void Trees() {
    for (const Tree& t : f_.trees) {
      tree_buckets_[Bucket(t.position, 0, 0)].push_back(static_cast<int>(trees_.size()));
      trees_.push_back(t);
    }
    Rng rng = R(Stream::kTrees);
    const int count = CountFor(p_.trees_per_ha, area_ha_, f_.object_density);
    Vector2d anchor = Vector2d::Zero();
    for (int k = 0; k < count; ++k) {
      if (k % p_.tree_group == 0) anchor = Vector2d(rng.Uniform(-r_.half, r_.half), rng.Uniform(-r_.half, r_.half));
      const double rad = rng.Uniform(p_.tree_radius.lo, p_.tree_radius.hi);
      const double height = rng.Uniform(p_.tree_height.lo, p_.tree_height.hi);
      for (int attempt = 0; attempt < 40; ++attempt) {
        const Vector2d q = anchor + rng.InDisc(p_.tree_group > 1 ? 12.0 : 0.0);
        if (!ObjectAdmissible(q, rad)) {
          if (p_.tree_group == 1 || attempt % 10 == 9)
            anchor = Vector2d(rng.Uniform(-r_.half, r_.half), rng.Uniform(-r_.half, r_.half));
          continue;
        }
        if (PlaceTree(q, rad, height)) break;
      }
    }
    Rng gr = R(Stream::kGroves);
    for (const ObjectCluster& g : f_.groves)
      for (int k = 0; k < g.count; ++k) {
        const double rad = gr.Uniform(p_.tree_radius.lo, p_.tree_radius.hi);
        const double height = gr.Uniform(p_.tree_height.lo, p_.tree_height.hi);
        for (int attempt = 0; attempt < 40; ++attempt) {
          const Vector2d q = g.position + gr.InDisc(g.radius);
          if (ObjectAdmissible(q, rad) && PlaceTree(q, rad, height)) break;
        }
      }
  }
  // A trunk at q if it keeps 2 m from every other; true if placed.
  bool PlaceTree(const Vector2d& q, double rad, double height) {
    if (!ClearOfTrees(q, rad, 2.0)) return false;
    tree_buckets_[Bucket(q, 0, 0)].push_back(static_cast<int>(trees_.size()));
    trees_.push_back({q, rad, height});
    return true;
  }
  // A bush at q if no cell of it is a trunk's (no cell both lethal and risky); true if placed.
  bool PlaceBush(const Vector2d& q, double rad, double risk) {
    if (!ClearOfTrees(q, rad, 0.5 + 1.5 * r_.res)) return false;
    bushes_.push_back({q, rad, risk});
    return true;
  }
  bool ObjectAdmissible(const Vector2d& q, double rad) const {
    return r_.InsideWithMargin(q, rad + 0.5) && q.norm() >= kStartClearRadius + rad &&
           TrailClearance(q) >= kTrailHalfWidth + rad + r_.res && BankClearance(q) >= rad + 0.5 &&
           ClearOfWater(q, rad) && ClearOfCorridors(q, rad);
  }

  // 8b. Bushes: clusters around random anchors; may overlap each other, never a trunk's cells.
  void Bushes() {
    bushes_ = f_.bushes;
    Rng rng = R(Stream::kBushes);
    const int clusters = CountFor(p_.bush_clusters_per_ha, area_ha_, f_.object_density);
    for (int c = 0; c < clusters; ++c) {
      Vector2d anchor(rng.Uniform(-r_.half, r_.half), rng.Uniform(-r_.half, r_.half));
      for (int k = 0; k < p_.bushes_per_cluster; ++k) {
        const double rad = rng.Uniform(p_.bush_radius.lo, p_.bush_radius.hi);
        const double risk = rng.Uniform(p_.bush_risk.lo, p_.bush_risk.hi);
        for (int attempt = 0; attempt < 20; ++attempt) {
          const Vector2d q = anchor + rng.InDisc(p_.bush_cluster_radius);
          if (!ObjectAdmissible(q, rad)) {
            if (attempt % 5 == 4) anchor = Vector2d(rng.Uniform(-r_.half, r_.half), rng.Uniform(-r_.half, r_.half));
            continue;
          }
          if (PlaceBush(q, rad, risk)) break;
        }
      }
    }
    Rng tr = R(Stream::kThickets);
    for (const ObjectCluster& t : f_.thickets)
      for (int k = 0; k < t.count; ++k) {
        const double rad = tr.Uniform(p_.bush_radius.lo, p_.bush_radius.hi);
        const double risk = tr.Uniform(p_.bush_risk.lo, p_.bush_risk.hi);
        for (int attempt = 0; attempt < 20; ++attempt) {
          const Vector2d q = t.position + tr.InDisc(t.radius);
          if (ObjectAdmissible(q, rad) && PlaceBush(q, rad, risk)) break;
        }
      }
  }

  // 9-10. Layers.
  World Assemble() {
    terrain::GridMap m(std::string(kWorldFrameId), Vector2d::Zero(), Vector2d(o_.size_m, o_.size_m), o_.resolution_m);
    for (const std::string_view name : RequiredWorldLayers()) m.Add(name, 0.0f);  // fixes the layer order
    m.Get(L::kElevation) = elev_.cast<float>();

    // Classes.
    Rng cr = R(Stream::kClassNoise), rr = R(Stream::kRockNoise);
    const Fbm patches(cr, 40.0, 2), rocks(rr, 25.0, 2);
    Eigen::MatrixXf& cls = m.Get(L::kTerrainClass);
    Eigen::MatrixXf& water = m.Get(L::kWater);
    Eigen::MatrixXf& trail = m.Get(L::kTrail);
    for (int j = 0; j < r_.n; ++j)
      for (int i = 0; i < r_.n; ++i) {
        const double x = r_.X(i), y = r_.Y(j);
        const double n = patches(x, y);
        TerrainClass c = TerrainClass::kDirt;
        switch (o_.type) {
          case WorldType::kDesert:
            c = n > -0.1 ? TerrainClass::kSand : TerrainClass::kDirt;
            if (rocks(x, y) > 0.45) c = TerrainClass::kRock;
            if (ditch_floor_(i, j) > 0.3) c = TerrainClass::kSand;  // dry wash bed
            break;
          case WorldType::kRanch:
            c = n > 0.3 ? TerrainClass::kDirt : TerrainClass::kGrass;
            if (ditch_floor_(i, j) > 0.3) c = TerrainClass::kDirt;
            break;
          case WorldType::kSage:
            c = n > 0.15 ? TerrainClass::kGrass : TerrainClass::kDirt;
            if (rocks(x, y) > 0.5) c = TerrainClass::kRock;
            break;
          case WorldType::kDunes:
            c = n < -0.45 ? TerrainClass::kDirt : TerrainClass::kSand;
            break;
        }
        if (rock_(i, j)) c = TerrainClass::kRock;
        if (mud_(i, j)) c = TerrainClass::kMud;
        const bool on_trail = trail_(i, j) >= 0.5;  // ponds and mud keep clear of it anyway
        const bool wet = water_(i, j) > 0.0 && !on_trail;
        if (wet) c = TerrainClass::kWater;
        if (on_trail) c = TerrainClass::kDirt;
        cls(i, j) = static_cast<float>(static_cast<int>(c));
        water(i, j) = wet ? static_cast<float>(water_(i, j)) : 0.0f;
        trail(i, j) = static_cast<float>(trail_(i, j));
      }
    Eigen::MatrixXf& friction = m.Get(L::kFriction);
    for (Eigen::Index k = 0; k < cls.size(); ++k)
      friction.data()[k] = static_cast<float>(TerrainFriction(static_cast<TerrainClass>(static_cast<int>(cls.data()[k]))));

    Eigen::MatrixXf& lethal = m.Get(L::kLethal);
    for (const Tree& t : trees_)
      r_.ForBox(t.position, t.radius + r_.res, [&](int i, int j, const Vector2d& q) {
        if (DiscTouchesCell(t.position, t.radius, q, r_.res)) lethal(i, j) = 1.0f;
      });
    Eigen::MatrixXf& risk = m.Get(L::kRisk);
    for (const Bush& b : bushes_)
      r_.ForBox(b.position, b.radius + r_.res, [&](int i, int j, const Vector2d& q) {
        if (DiscTouchesCell(b.position, b.radius, q, r_.res)) risk(i, j) = std::max(risk(i, j), static_cast<float>(b.risk));
      });

    terrain::NormalOptions no;
    no.smoothing_radius_m = 0.5;
    terrain::ComputeNormals(m, no);

    // max_speed [m/s]: the class speed, limited by water depth, slope, roughness and bushes; 0 at trees.
    const Eigen::MatrixXf& slope = m.Get(L::kSlope);
    const Eigen::MatrixXf& rough = m.Get(L::kRoughness);
    Eigen::MatrixXf& vmax = m.Get(L::kMaxSpeed);
    for (Eigen::Index k = 0; k < vmax.size(); ++k) {
      double v = ClassSpeed(static_cast<TerrainClass>(static_cast<int>(cls.data()[k])));
      if (water.data()[k] > 0.0f) v = std::min(v, 4.0 - 6.0 * water.data()[k]);
      v = std::min(v, kWorldSpeedLimit * std::clamp(1.0 - 2.0 * (slope.data()[k] - 0.15), 0.1, 1.0));  // 0.15 .. 0.6 rad
      v = std::min(v, kWorldSpeedLimit * std::clamp(1.0 - 6.0 * (rough.data()[k] - 0.03), 0.4, 1.0));   // 3 .. 13 cm
      v = std::min(v, kWorldSpeedLimit * (1.0 - 0.8 * risk.data()[k]));
      if (lethal.data()[k] > 0.0f) v = 0.0;
      vmax.data()[k] = static_cast<float>(v);
    }

    return World{o_, std::move(m), std::move(trees_), std::move(bushes_), std::move(ditches_), std::move(trail_pts_)};
  }

  const WorldOptions o_;
  const WorldFeatures& f_;
  const TypeParams p_;
  const Raster r_;
  const double area_ha_;
  ClearanceField trail_clear_, ditch_clear_, pond_clear_;  // trail centre line, ditch banks, pond dams
  static constexpr double kBucket = 8.0;                   // [m] tree bucket side (> any tree spacing test)
  int buckets_per_side_;
  std::vector<std::vector<int>> tree_buckets_;             // tree indices by bucket
  MatrixXd elev_, trail_, water_, ditch_floor_, lowness_;
  Eigen::MatrixXi rock_, mud_;
  std::vector<Vector2d> trail_pts_;
  std::vector<Ditch> ditches_;
  std::vector<Pond> ponds_;
  std::vector<Tree> trees_;
  std::vector<Bush> bushes_;
};

}  // namespace

const char* WorldTypeName(WorldType t) {
  switch (t) {
    case WorldType::kDesert: return "desert";
    case WorldType::kRanch: return "ranch";
    case WorldType::kSage: return "sage";
    case WorldType::kDunes: return "dunes";
  }
  return "unknown";
}

WorldType ParseWorldType(const std::string& name) {
  for (const WorldType t : {WorldType::kDesert, WorldType::kRanch, WorldType::kSage, WorldType::kDunes})
    if (name == WorldTypeName(t)) return t;
  throw std::invalid_argument(fmt::format("unknown world type '{}' (expected desert|ranch|sage|dunes)", name));
}

const char* TerrainClassName(TerrainClass c) {
  switch (c) {
    case TerrainClass::kDirt: return "dirt";
    case TerrainClass::kSand: return "sand";
    case TerrainClass::kGrass: return "grass";
    case TerrainClass::kMud: return "mud";
    case TerrainClass::kRock: return "rock";
    case TerrainClass::kWater: return "water";
  }
  return "unknown";
}

double TerrainFriction(TerrainClass c) {
  switch (c) {
    case TerrainClass::kDirt: return 0.8;
    case TerrainClass::kSand: return 0.55;
    case TerrainClass::kGrass: return 0.65;
    case TerrainClass::kMud: return 0.3;
    case TerrainClass::kRock: return 0.9;
    case TerrainClass::kWater: return 0.35;
  }
  return 0.8;
}

// The first problem of the designed features, named by field ("features.trees[2].radius: ..."),
// or empty. `half` is half the map side [m].
static std::string FeaturesError(const WorldFeatures& f, double half) {
  auto inside = [&](const Eigen::Vector2d& p) { return p.allFinite() && std::abs(p.x()) < half && std::abs(p.y()) < half; };
  auto in = [](double v, double lo, double hi) { return std::isfinite(v) && v > lo && v <= hi; };
  if (!std::isfinite(f.object_density) || f.object_density < 0.0 || f.object_density > 10.0)
    return fmt::format("features.object_density: must be in [0, 10], got {}", f.object_density);
  if (!f.side_slope.allFinite() || f.side_slope.norm() > 0.6)
    return "features.side_slope: must be finite with a norm <= 0.6";
  for (std::size_t k = 0; k < f.trees.size(); ++k) {
    const Tree& t = f.trees[k];
    if (!inside(t.position)) return fmt::format("features.trees[{}]: outside the map", k);
    if (!in(t.radius, 0.0, 2.0)) return fmt::format("features.trees[{}].radius: must be in (0, 2] m", k);
    if (!in(t.height, 0.0, 50.0)) return fmt::format("features.trees[{}].height: must be in (0, 50] m", k);
  }
  for (std::size_t k = 0; k < f.bushes.size(); ++k) {
    const Bush& b = f.bushes[k];
    if (!inside(b.position)) return fmt::format("features.bushes[{}]: outside the map", k);
    if (!in(b.radius, 0.0, 10.0)) return fmt::format("features.bushes[{}].radius: must be in (0, 10] m", k);
    if (!in(b.risk, 0.0, 1.0)) return fmt::format("features.bushes[{}].risk: must be in (0, 1]", k);
  }
  for (std::size_t k = 0; k < f.ditches.size(); ++k) {
    const Ditch& d = f.ditches[k];
    if (!inside(d.start) || !inside(d.end)) return fmt::format("features.ditches[{}]: outside the map", k);
    if (!in(d.width, 0.0, kMaxDitchWidth)) return fmt::format("features.ditches[{}].width: must be in (0, {}] m", k, kMaxDitchWidth);
    if (!in(d.depth, 0.0, kMaxDitchDepth)) return fmt::format("features.ditches[{}].depth: must be in (0, {}] m", k, kMaxDitchDepth);
  }
  for (std::size_t k = 0; k < f.hills.size(); ++k) {
    const Hill& h = f.hills[k];
    if (!inside(h.position)) return fmt::format("features.hills[{}]: outside the map", k);
    if (!in(h.radius, 0.0, 1000.0)) return fmt::format("features.hills[{}].radius: must be in (0, 1000] m", k);
    if (!std::isfinite(h.height) || std::abs(h.height) > 0.6 * h.radius / 1.54)
      return fmt::format("features.hills[{}].height: must be finite with |height| <= 0.39 radius (slope <= 0.6), got {}", k, h.height);
  }
  for (const auto* clusters : {&f.groves, &f.thickets})
    for (std::size_t k = 0; k < clusters->size(); ++k) {
      const ObjectCluster& c = (*clusters)[k];
      const char* name = clusters == &f.groves ? "groves" : "thickets";
      if (!inside(c.position)) return fmt::format("features.{}[{}]: outside the map", name, k);
      if (!in(c.radius, 0.0, 500.0)) return fmt::format("features.{}[{}].radius: must be in (0, 500] m", name, k);
      if (c.count < 1 || c.count > 100000) return fmt::format("features.{}[{}].count: must be in [1, 100000]", name, k);
    }
  for (std::size_t k = 0; k < f.mud.size(); ++k) {
    if (!inside(f.mud[k].position)) return fmt::format("features.mud[{}]: outside the map", k);
    if (!in(f.mud[k].radius, 0.0, 100.0)) return fmt::format("features.mud[{}].radius: must be in (0, 100] m", k);
  }
  if (f.trail.size() == 1) return "features.trail: needs at least two points";
  for (std::size_t k = 0; k < f.trail.size(); ++k)
    if (!inside(f.trail[k])) return fmt::format("features.trail[{}]: outside the map", k);
  for (std::size_t k = 0; k < f.corridors.size(); ++k) {
    const Corridor& c = f.corridors[k];
    if (c.points.empty()) return fmt::format("features.corridors[{}].points: at least one point", k);
    for (const Eigen::Vector2d& p : c.points)
      if (!p.allFinite()) return fmt::format("features.corridors[{}].points: must be finite", k);
    if (!in(c.half_width_m, 0.0, 100.0)) return fmt::format("features.corridors[{}].half_width_m: must be in (0, 100] m", k);
  }
  return {};
}

std::string TrailBorder::Error() const {
  const auto in = [](double v, double lo, double hi) { return std::isfinite(v) && v > lo && v <= hi; };
  if (!in(offset_m, 0.0, 50.0)) return fmt::format("offset_m: must be in (0, 50] m, got {}", offset_m);
  if (!std::isfinite(spacing_m) || spacing_m < 0.5 || spacing_m > 100.0)
    return fmt::format("spacing_m: must be in [0.5, 100] m, got {}", spacing_m);
  if (!in(radius_m, 0.0, 10.0)) return fmt::format("radius_m: must be in (0, 10] m, got {}", radius_m);
  if (!in(risk, 0.0, 1.0)) return fmt::format("risk: must be in (0, 1], got {}", risk);
  if (!std::isfinite(open_m) || open_m < 0.0) return fmt::format("open_m: must be finite and >= 0 m, got {}", open_m);
  return {};
}

std::vector<Bush> BushesAlongTrail(const std::vector<Vector2d>& trail, const TrailBorder& border) {
  if (const std::string why = border.Error(); !why.empty()) throw std::invalid_argument("trail border: " + why);
  if (trail.size() < 2) throw std::invalid_argument("trail border: the trail needs at least two points");
  const double length = PolylineLength(trail);
  const double centre = border.offset_m + border.radius_m;
  // A bush is kept if no part of the line is nearer than its intended distance; the tolerance
  // absorbs the rounding of the point on its own segment.
  const double keep = centre - 1e-9 * std::max(1.0, centre);
  std::vector<Bush> bushes;
  std::size_t seg = 0;
  double seg_start = 0.0;  // arc length at trail[seg]
  for (int i = 0;; ++i) {
    const double s = border.open_m + i * border.spacing_m;  // arc length [m]
    if (s > length - border.open_m) break;
    while (seg + 2 < trail.size() && seg_start + (trail[seg + 1] - trail[seg]).norm() < s) {
      seg_start += (trail[seg + 1] - trail[seg]).norm();
      ++seg;
    }
    const Vector2d a = trail[seg], b = trail[seg + 1];
    const double len = (b - a).norm();
    if (len <= 0.0) continue;
    const Vector2d along = (b - a) / len, normal(-along.y(), along.x());
    const Vector2d p = a + std::clamp(s - seg_start, 0.0, len) * along;
    for (const double side : {1.0, -1.0}) {
      const Vector2d q = p + side * centre * normal;
      if (DistanceToPolyline(q, trail) >= keep) bushes.push_back({q, border.radius_m, border.risk});
    }
  }
  return bushes;
}

std::span<const std::string_view> RequiredWorldLayers() {
  static constexpr std::string_view kLayers[] = {
      L::kElevation, L::kNormalX, L::kNormalY, L::kNormalZ, L::kSlope, L::kRoughness, L::kTerrainClass,
      L::kFriction, L::kLethal, L::kRisk, L::kTrail, L::kWater, L::kMaxSpeed};
  return kLayers;
}

bool WorldOptions::IsValid(std::string* error) const {
  std::string why;
  const double cells = size_m / resolution_m;
  const auto t = static_cast<int>(type);
  if (t < 0 || t > static_cast<int>(WorldType::kDunes))
    why = fmt::format("type must be desert|ranch|sage|dunes, got id {}", t);
  else if (!std::isfinite(size_m) || size_m < 30.0 || size_m > 2000.0)
    why = fmt::format("size_m must be in [30, 2000] m, got {}", size_m);
  else if (!std::isfinite(resolution_m) || resolution_m < 0.05 || resolution_m > 2.0)
    why = fmt::format("resolution_m must be in [0.05, 2] m, got {}", resolution_m);
  else if (std::abs(cells - std::round(cells)) > 1e-9 * cells)
    why = fmt::format("size_m {} must be a whole multiple of resolution_m {}", size_m, resolution_m);
  else if (std::round(cells) < 16 || std::round(cells) > 4096)
    why = fmt::format("size_m / resolution_m must be 16 .. 4096 cells, got {}", std::round(cells));
  if (why.empty()) why = FeaturesError(features, 0.5 * size_m);
  if (why.empty()) return true;
  if (error != nullptr) *error = why;
  return false;
}

bool WorldFeatures::empty() const {
  return object_density == 1.0 && side_slope.isZero() && trees.empty() && bushes.empty() && ditches.empty() && hills.empty() &&
         mud.empty() && groves.empty() && thickets.empty() && trail.empty() && corridors.empty();
}

double World::TrailLength() const { return PolylineLength(trail); }

World GenerateWorld(const WorldOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("GenerateWorld: " + error);
  return Generator(options).Run();
}

WorldSummary Summarize(const World& world) {
  const terrain::GridMap& m = world.map;
  WorldSummary s{};
  s.size_x_m = m.length().x();
  s.size_y_m = m.length().y();
  s.resolution_m = m.resolution();
  s.cells_x = m.size().x();
  s.cells_y = m.size().y();
  s.layers = m.layers();
  s.trees = static_cast<int>(world.trees.size());
  s.bushes = static_cast<int>(world.bushes.size());
  s.ditches = static_cast<int>(world.ditches.size());
  s.trail_length_m = world.TrailLength();
  s.type = world.options.type;
  s.seed = world.options.seed;
  s.elevation_min_m = s.elevation_max_m = std::numeric_limits<double>::quiet_NaN();
  if (m.Has(L::kElevation)) {
    const Eigen::MatrixXf& z = m.Get(L::kElevation);
    s.elevation_min_m = z.minCoeff();
    s.elevation_max_m = z.maxCoeff();
  }
  if (m.Has(L::kSlope)) s.max_slope_rad = m.Get(L::kSlope).maxCoeff();
  const double cell_area = m.resolution() * m.resolution();
  if (m.Has(L::kWater)) s.water_area_m2 = cell_area * static_cast<double>((m.Get(L::kWater).array() > 0.0f).count());
  if (m.Has(L::kTerrainClass)) {
    const Eigen::MatrixXf& c = m.Get(L::kTerrainClass);
    for (Eigen::Index k = 0; k < c.size(); ++k) {
      const int id = static_cast<int>(c.data()[k]);
      if (id >= 0 && id < kTerrainClassCount) s.class_fraction[id] += 1.0;
    }
    for (double& f : s.class_fraction) f /= static_cast<double>(c.size());
  }
  return s;
}

std::string WorldSummary::BriefReport() const {
  return fmt::format("{} world, seed {}: {:g} x {:g} m at {:g} m, {} trees, {} bushes, {} ditches, trail {:.1f} m",
                     WorldTypeName(type), seed, size_x_m, size_y_m, resolution_m, trees, bushes, ditches,
                     trail_length_m);
}

std::string WorldSummary::Report() const {
  std::string classes;
  for (int c = 0; c < kTerrainClassCount; ++c)
    classes += fmt::format("{}{} {:.1f}%", c == 0 ? "" : ", ", TerrainClassName(static_cast<TerrainClass>(c)),
                           100.0 * class_fraction[c]);
  std::string names;
  for (const auto& l : layers) names += (names.empty() ? "" : ", ") + l;
  return fmt::format(
      "world:     {} (seed {})\n"
      "map:       {:g} x {:g} m at {:g} m/cell ({} x {} cells), frame '{}'\n"
      "elevation: {:.2f} .. {:.2f} m, max slope {:.1f} deg\n"
      "objects:   {} trees, {} bushes, {} ditches, trail {:.1f} m\n"
      "terrain:   {}; water {:.1f} m^2\n"
      "layers:    {} ({})\n",
      WorldTypeName(type), seed, size_x_m, size_y_m, resolution_m, cells_x, cells_y, kWorldFrameId, elevation_min_m,
      elevation_max_m, max_slope_rad * 180.0 / kPi, trees, bushes, ditches, trail_length_m, classes, water_area_m2,
      layers.size(), names);
}

}  // namespace beliefdrive::sim
