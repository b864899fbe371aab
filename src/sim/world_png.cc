// DIR/preview.png: a top-down picture of a world (docs/worlds.md, section 3). Hillshaded
// elevation tinted by terrain class, water blue by depth, trail light brown, bushes as green dots,
// trees as dark green discs (drawn at canopy size, max(2.5 trunk radius, 1 m); the lethal
// footprint is the trunk). North (+y) up, east (+x) right.
#include <png.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/sim/world.h"
#include "beliefdrive/terrain/layers.h"

namespace beliefdrive::sim {
namespace {

namespace L = terrain::layers;
using Rgb = std::array<double, 3>;

constexpr int kMaxPixels = 1024;   // per side
constexpr int kZlibLevel = 6;      // fixed, so the bytes are reproducible

Rgb ClassColour(int c) {
  switch (static_cast<TerrainClass>(c)) {
    case TerrainClass::kDirt: return {150, 120, 85};
    case TerrainClass::kSand: return {226, 202, 145};
    case TerrainClass::kGrass: return {118, 158, 78};
    case TerrainClass::kMud: return {92, 72, 52};
    case TerrainClass::kRock: return {138, 138, 134};
    case TerrainClass::kWater: return {60, 110, 200};
  }
  return {255, 0, 255};
}
Rgb Mix(const Rgb& a, const Rgb& b, double t) {
  return {a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])};
}

// --- libpng, C style: no object with a destructor lives across setjmp/longjmp ------------------
struct PngSink {
  std::string* out;
  char message[256];
};
void PngWrite(png_structp png, png_bytep data, size_t n) {
  static_cast<PngSink*>(png_get_io_ptr(png))->out->append(reinterpret_cast<const char*>(data), n);
}
void PngFlush(png_structp) {}
void PngError(png_structp png, png_const_charp msg) {
  auto* sink = static_cast<PngSink*>(png_get_error_ptr(png));
  std::snprintf(sink->message, sizeof(sink->message), "%s", msg);
  png_longjmp(png, 1);
}
void PngWarning(png_structp, png_const_charp) {}

bool WritePng(const unsigned char* rgb, int width, int height, PngSink* sink) {
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, sink, PngError, PngWarning);
  if (png == nullptr) return false;
  png_infop info = png_create_info_struct(png);
  if (info == nullptr) {
    png_destroy_write_struct(&png, nullptr);
    return false;
  }
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return false;
  }
  png_set_write_fn(png, sink, PngWrite, PngFlush);
  png_set_compression_level(png, kZlibLevel);
  png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_ALL_FILTERS);
  png_set_IHDR(png, info, static_cast<png_uint_32>(width), static_cast<png_uint_32>(height), 8, PNG_COLOR_TYPE_RGB,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  for (int r = 0; r < height; ++r) png_write_row(png, rgb + static_cast<std::size_t>(r) * width * 3);
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return true;
}

}  // namespace

std::string EncodePreviewPng(const World& world) {
  const terrain::GridMap& m = world.map;
  const int k = (std::max(m.size().x(), m.size().y()) + kMaxPixels - 1) / kMaxPixels;  // cells per pixel
  const int width = (m.size().x() + k - 1) / k, height = (m.size().y() + k - 1) / k;
  const double res = m.resolution(), px = k * res;  // [m], [m/pixel]
  const double x0 = m.position().x() - 0.5 * m.length().x(), y1 = m.position().y() + 0.5 * m.length().y();
  const Eigen::MatrixXf &cls = m.Get(L::kTerrainClass), &water = m.Get(L::kWater), &trail = m.Get(L::kTrail);
  const Eigen::MatrixXf &nx = m.Get(L::kNormalX), &ny = m.Get(L::kNormalY), &nz = m.Get(L::kNormalZ);

  // Pixel (row r, column c) shows the cell under its centre: x = x0 + (c + 0.5) px, y = y1 - (r + 0.5) px.
  std::vector<Rgb> img(static_cast<std::size_t>(width) * height);
  auto centre = [&](int r, int c) { return Eigen::Vector2d(x0 + (c + 0.5) * px, y1 - (r + 0.5) * px); };
  const Eigen::Vector3d light = Eigen::Vector3d(-0.5, 0.5, std::sqrt(0.5));  // from the north-west, 45 deg up
  for (int r = 0; r < height; ++r)
    for (int c = 0; c < width; ++c) {
      const Eigen::Vector2d q = centre(r, c);
      const int i = std::clamp(static_cast<int>(std::floor((x0 + m.length().x() - q.x()) / res)), 0, m.size().x() - 1);
      const int j = std::clamp(static_cast<int>(std::floor((y1 - q.y()) / res)), 0, m.size().y() - 1);
      const int id = static_cast<int>(cls(i, j));
      Rgb col = ClassColour(id);
      if (id == static_cast<int>(TerrainClass::kWater)) {
        col = Mix({95, 155, 225}, {25, 65, 165}, std::clamp(water(i, j) / kMaxWaterDepth, 0.0, 1.0));
      } else {
        col = Mix(col, {208, 178, 128}, 0.75 * std::clamp(static_cast<double>(trail(i, j)), 0.0, 1.0));
        const double shade = std::clamp(light.dot(Eigen::Vector3d(nx(i, j), ny(i, j), nz(i, j))), 0.0, 1.0);
        const double b = std::clamp(0.3 + 0.7 * shade / std::sqrt(0.5), 0.2, 1.2);
        col = {col[0] * b, col[1] * b, col[2] * b};
      }
      img[static_cast<std::size_t>(r) * width + c] = col;
    }
  auto disc = [&](const Eigen::Vector2d& p, double radius, const Rgb& col) {
    radius = std::max(radius, 0.5 * px);  // at least the pixel under the centre
    const int c0 = std::max(0, static_cast<int>(std::floor((p.x() - radius - x0) / px)));
    const int c1 = std::min(width - 1, static_cast<int>(std::floor((p.x() + radius - x0) / px)));
    const int r0 = std::max(0, static_cast<int>(std::floor((y1 - p.y() - radius) / px)));
    const int r1 = std::min(height - 1, static_cast<int>(std::floor((y1 - p.y() + radius) / px)));
    for (int r = r0; r <= r1; ++r)
      for (int c = c0; c <= c1; ++c)
        if ((centre(r, c) - p).norm() <= radius) img[static_cast<std::size_t>(r) * width + c] = col;
  };
  for (const Bush& b : world.bushes) disc(b.position, b.radius, Mix({70, 150, 55}, {35, 115, 35}, b.risk));
  for (const Tree& t : world.trees) disc(t.position, std::max(2.5 * t.radius, 1.0), {22, 72, 30});

  std::vector<unsigned char> rgb(img.size() * 3);
  for (std::size_t p = 0; p < img.size(); ++p)
    for (int ch = 0; ch < 3; ++ch)
      rgb[3 * p + ch] = static_cast<unsigned char>(std::clamp(std::lround(img[p][ch]), 0L, 255L));

  std::string out;
  out.reserve(rgb.size() / 2 + 1024);
  PngSink sink{&out, {0}};
  if (!WritePng(rgb.data(), width, height, &sink))
    throw std::runtime_error(fmt::format("EncodePreviewPng: libpng failed: {}", sink.message));
  return out;
}

}  // namespace beliefdrive::sim
