#include "beliefdrive/terrain/grid_map_io.h"

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/yaml.h"

#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>
#include <set>
#include <stdexcept>
#include <system_error>

#include <fmt/format.h>
#include <zlib.h>

namespace beliefdrive::terrain {
namespace {

static_assert(std::endian::native == std::endian::little, "the map format stores little-endian floats");
static_assert(sizeof(float) == 4 && std::numeric_limits<float>::is_iec559);

using io::InputError;

constexpr std::size_t kPrefixBytes = kGridMapMagic.size() + 8;  // magic, u32 header length, u32 header CRC
constexpr std::uint32_t kMaxHeaderBytes = 1u << 20;

std::uint32_t Crc32(const void* data, std::size_t n) {
  const uLong init = crc32_z(0L, Z_NULL, 0);
  return static_cast<std::uint32_t>(crc32_z(init, static_cast<const Bytef*>(data), n));
}

void PutU32(std::string& out, std::uint32_t v) {
  for (int b = 0; b < 4; ++b) out.push_back(static_cast<char>((v >> (8 * b)) & 0xffu));
}

std::uint32_t GetU32(std::string_view bytes, std::size_t offset) {
  std::uint32_t v = 0;
  for (int b = 0; b < 4; ++b) v |= static_cast<std::uint32_t>(static_cast<unsigned char>(bytes[offset + b])) << (8 * b);
  return v;
}

std::string Quote(const std::string& s) {
  std::string q = "\"";
  for (const char ch : s) {
    if (ch == '"' || ch == '\\') q.push_back('\\');
    q.push_back(ch);
  }
  return q + "\"";
}

// --- header parsing ---------------------------------------------------------------------------

// Two numbers [a, b]; non-finite values pass (the caller checks them with its own message).
std::pair<double, double> RealPair(const io::YamlNode& node) {
  const std::vector<io::YamlNode> v = node.Sequence(2);
  return {v[0].Number(io::YamlNode::Finite::kAllowNonFinite), v[1].Number(io::YamlNode::Finite::kAllowNonFinite)};
}

std::pair<long long, long long> IntegerPair(const io::YamlNode& node) {
  const std::vector<io::YamlNode> v = node.Sequence(2);
  return {v[0].Integer<long long>(), v[1].Integer<long long>()};
}

}  // namespace

std::string EncodeGridMap(const GridMap& map) {
  const std::size_t cells = static_cast<std::size_t>(map.size().x()) * static_cast<std::size_t>(map.size().y());
  const std::size_t data_bytes = map.layers().size() * cells * sizeof(float);
  std::string data;
  data.reserve(data_bytes);
  for (const auto& name : map.layers()) {
    const Eigen::MatrixXf& m = map.Get(name);
    if (static_cast<std::size_t>(m.size()) != cells)
      throw std::logic_error(fmt::format("EncodeGridMap: layer '{}' was resized to {}x{}", name, m.rows(), m.cols()));
    data.append(reinterpret_cast<const char*>(m.data()), cells * sizeof(float));  // column-major
  }
  std::string layer_list;
  for (const auto& name : map.layers()) layer_list += (layer_list.empty() ? "" : ", ") + Quote(name);

  // Doubles are written with the shortest representation that reads back to the same value.
  const std::string header = fmt::format(
      "format_version: {}\n"
      "frame_id: {}\n"
      "position: [{}, {}]\n"
      "length: [{}, {}]\n"
      "resolution: {}\n"
      "size: [{}, {}]\n"
      "layers: [{}]\n"
      "dtype: float32\n"
      "byte_order: little\n"
      "storage_order: column_major\n"
      "data_bytes: {}\n"
      "data_crc32: {}\n",
      kGridMapFormatVersion, Quote(map.frame_id()), map.position().x(), map.position().y(), map.length().x(),
      map.length().y(), map.resolution(), map.size().x(), map.size().y(), layer_list, data_bytes,
      Crc32(data.data(), data.size()));

  std::string out(kGridMapMagic);
  PutU32(out, static_cast<std::uint32_t>(header.size()));
  PutU32(out, Crc32(header.data(), header.size()));
  out += header;
  out += data;
  return out;
}

GridMap DecodeGridMap(std::string_view bytes, const std::string& source, const LoadOptions& options) {
  // Prefix.
  if (bytes.empty()) throw InputError(source, "", "empty file (not a beliefdrive grid map)");
  const std::size_t magic_seen = std::min(bytes.size(), kGridMapMagic.size());
  if (bytes.substr(0, magic_seen) != kGridMapMagic.substr(0, magic_seen))
    throw InputError(source, "byte 0", "wrong magic (not a beliefdrive grid map file)");
  if (bytes.size() < kPrefixBytes)
    throw InputError(source, "prefix",
                     fmt::format("truncated header: file has {} bytes, the prefix needs {}", bytes.size(), kPrefixBytes));
  const std::uint32_t header_bytes = GetU32(bytes, kGridMapMagic.size());
  const std::uint32_t header_crc = GetU32(bytes, kGridMapMagic.size() + 4);
  if (header_bytes == 0 || header_bytes > kMaxHeaderBytes)
    throw InputError(source, "prefix",
                     fmt::format("header length {} outside 1 .. {} bytes", header_bytes, kMaxHeaderBytes));
  if (bytes.size() - kPrefixBytes < header_bytes)
    throw InputError(source, "header",
                     fmt::format("truncated header: declared {} bytes, file has {} after the prefix", header_bytes,
                                 bytes.size() - kPrefixBytes));
  const std::string_view header = bytes.substr(kPrefixBytes, header_bytes);
  const std::uint32_t header_crc_actual = Crc32(header.data(), header.size());
  if (header_crc_actual != header_crc)
    throw InputError(source, "header",
                     fmt::format("header checksum mismatch: prefix says crc32 {:#010x}, header has {:#010x}", header_crc,
                                 header_crc_actual));

  // YAML header: errors read "<file>: header line L, field 'k': ...".
  const io::YamlNode document = io::ParseYaml(header, source, "header");
  if (!document.IsMap()) throw InputError(source, "header", "expected a YAML mapping");
  io::YamlMap h = document.Map();
  const io::YamlNode version_node = h.Required("format_version");
  const long long version = version_node.Integer<long long>();
  if (version != kGridMapFormatVersion)
    version_node.Fail(fmt::format("unsupported format version {} (this reader supports {})", version, kGridMapFormatVersion));
  const std::string frame_id = h.Required("frame_id").Scalar();
  const io::YamlNode position = h.Required("position"), length = h.Required("length"),
                     resolution = h.Required("resolution"), size = h.Required("size"), layers_node = h.Required("layers");
  const auto [px, py] = RealPair(position);
  const auto [lx, ly] = RealPair(length);
  const double res = resolution.Number(io::YamlNode::Finite::kAllowNonFinite);
  const auto [sx, sy] = IntegerPair(size);
  std::vector<std::string> layer_names;
  for (const io::YamlNode& name : layers_node.Sequence()) layer_names.push_back(name.Scalar());
  const io::YamlNode dtype = h.Required("dtype"), byte_order = h.Required("byte_order"),
                     storage_order = h.Required("storage_order"), data_bytes_node = h.Required("data_bytes"),
                     data_crc_node = h.Required("data_crc32");
  const long long data_bytes = data_bytes_node.Integer<long long>();
  const long long data_crc = data_crc_node.Integer<long long>();
  h.Finish();

  if (dtype.Scalar() != "float32") dtype.Fail(fmt::format("unsupported dtype '{}' (expected float32)", dtype.Scalar()));
  if (byte_order.Scalar() != "little")
    byte_order.Fail(fmt::format("unsupported byte order '{}' (expected little)", byte_order.Scalar()));
  if (storage_order.Scalar() != "column_major")
    storage_order.Fail(fmt::format("unsupported storage order '{}' (expected column_major)", storage_order.Scalar()));
  if (!std::isfinite(px) || !std::isfinite(py)) position.Fail(fmt::format("must be finite, got [{}, {}]", px, py));
  if (!std::isfinite(res) || res <= 0.0) resolution.Fail(fmt::format("must be finite and > 0, got {}", res));
  if (!std::isfinite(lx) || !std::isfinite(ly) || lx <= 0.0 || ly <= 0.0)
    length.Fail(fmt::format("must be finite and > 0, got [{}, {}]", lx, ly));
  if (sx < 1 || sy < 1 || sx > (1 << 20) || sy > (1 << 20))
    size.Fail(fmt::format("must be in 1 .. 2^20 cells per side, got [{}, {}]", sx, sy));
  const double lengths[2] = {lx, ly};
  const long long sizes[2] = {sx, sy};
  for (int a = 0; a < 2; ++a) {
    const double expected = static_cast<double>(sizes[a]) * res;
    if (std::round(lengths[a] / res) != static_cast<double>(sizes[a]) || std::abs(lengths[a] - expected) > 1e-6 * res)
      size.Fail(fmt::format("size/length/resolution mismatch: size [{}, {}] at resolution {} m needs length "
                            "[{}, {}] m, header says [{}, {}] m",
                            sx, sy, res, static_cast<double>(sx) * res, static_cast<double>(sy) * res, lx, ly));
  }
  std::set<std::string> unique;
  for (const auto& name : layer_names) {
    if (!layers::IsValidLayerName(name)) layers_node.Fail(fmt::format("unknown layer name '{}'", name));
    if (!unique.insert(name).second) layers_node.Fail(fmt::format("duplicate layer name '{}'", name));
  }
  const std::size_t cells = static_cast<std::size_t>(sx) * static_cast<std::size_t>(sy);
  // sx, sy <= 2^20 and at most ~1 MiB of layer names: the product fits in 64 bits.
  const unsigned long long expected_bytes = static_cast<unsigned long long>(layer_names.size()) * cells * sizeof(float);
  if (data_bytes < 0 || static_cast<unsigned long long>(data_bytes) != expected_bytes)
    data_bytes_node.Fail(fmt::format("{} does not match {} layers x {} x {} cells x 4 bytes = {}", data_bytes,
                                     layer_names.size(), sx, sy, expected_bytes));
  if (data_crc < 0 || data_crc > 0xffffffffLL) data_crc_node.Fail(fmt::format("must be in 0 .. 2^32-1, got {}", data_crc));

  // Data.
  const std::size_t data_offset = kPrefixBytes + header_bytes;
  const std::size_t available = bytes.size() - data_offset;
  if (available < expected_bytes)
    throw InputError(source, "data",
                     fmt::format("truncated data: header declares {} bytes, file has {}", expected_bytes, available));
  if (available > expected_bytes)
    throw InputError(source, "data",
                     fmt::format("trailing garbage: {} bytes after the declared {} data bytes", available - expected_bytes,
                                 expected_bytes));
  const std::string_view data = bytes.substr(data_offset);
  const std::uint32_t data_crc_actual = Crc32(data.data(), data.size());
  if (data_crc_actual != static_cast<std::uint32_t>(data_crc))
    throw InputError(source, "data",
                     fmt::format("data checksum mismatch: header says crc32 {:#010x}, data has {:#010x}",
                                 static_cast<std::uint32_t>(data_crc), data_crc_actual));

  std::optional<GridMap> map;
  try {
    map.emplace(frame_id, Eigen::Vector2d(px, py), Eigen::Vector2d(lx, ly), res);
  } catch (const std::invalid_argument& e) {
    throw InputError(source, "header", e.what());
  }
  for (std::size_t l = 0; l < layer_names.size(); ++l) {
    Eigen::MatrixXf m(sx, sy);
    std::memcpy(m.data(), data.data() + l * cells * sizeof(float), cells * sizeof(float));
    map->Add(layer_names[l], m);
  }
  for (const auto& name : options.required_complete_layers) {
    if (!map->Has(name))
      throw InputError(source, "layers", fmt::format("required layer '{}' is missing", name));
    const Eigen::MatrixXf& m = map->Get(name);
    for (Eigen::Index j = 0; j < m.cols(); ++j)
      for (Eigen::Index i = 0; i < m.rows(); ++i)
        if (!std::isfinite(m(i, j)))
          throw InputError(source, fmt::format("layer '{}'", name),
                           fmt::format("{} at cell ({}, {}) in a layer required to be complete",
                                       std::isnan(m(i, j)) ? "NaN" : "non-finite value", i, j));
  }
  return std::move(*map);
}

void SaveGridMap(const GridMap& map, const std::string& path) { io::WriteFileAtomically(path, EncodeGridMap(map)); }

GridMap LoadGridMap(const std::string& path, const LoadOptions& options) {
  std::error_code ec;
  const auto status = std::filesystem::status(path, ec);
  if (ec || !std::filesystem::exists(status)) throw InputError(path, "", "file not found");
  if (!std::filesystem::is_regular_file(status)) throw InputError(path, "", "not a regular file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path, "", "cannot open file for reading");
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  in.seekg(0, std::ios::beg);
  if (size < 0 || !in) throw InputError(path, "", "cannot determine the file size");
  std::string bytes(static_cast<std::size_t>(size), '\0');
  in.read(bytes.data(), size);
  if (in.gcount() != size) throw InputError(path, "", "read error");
  return DecodeGridMap(bytes, path, options);
}

}  // namespace beliefdrive::terrain
