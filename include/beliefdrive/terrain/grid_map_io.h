// Single-file on-disk format of GridMap (".bdmap"); specified byte by byte in docs/terrain-format.md:
//
//   offset 0   20 bytes  magic "beliefdrive-gridmap\n"
//   offset 20  u32 LE    H, header byte count (1 .. 1 MiB)
//   offset 24  u32 LE    CRC32 (zlib) of the H header bytes
//   offset 28  H bytes   YAML header (format_version, frame_id, position, length, resolution, size,
//                        layers, dtype, byte_order, storage_order, data_bytes, data_crc32)
//   offset 28+H          data: per layer in header order, sx*sy float32 little-endian, column-major
//                        (cell (i, j) at float i + j*sx of its layer); exactly data_bytes bytes, EOF.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "beliefdrive/io/error.h"
#include "beliefdrive/terrain/grid_map.h"

namespace beliefdrive::terrain {

inline constexpr std::string_view kGridMapMagic = "beliefdrive-gridmap\n";
inline constexpr int kGridMapFormatVersion = 1;

struct LoadOptions {
  /// Layers that must be present and contain no NaN (NaN elsewhere is legal: it means unknown).
  std::vector<std::string> required_complete_layers = {std::string(layers::kElevation)};
};

/// The file bytes of a map. Deterministic: the same map gives the same bytes.
/// @throws std::logic_error if a layer was resized through GridMap::Get.
std::string EncodeGridMap(const GridMap& map);

/// Parses file bytes; `source` names the input in errors.
/// @throws io::InputError ("<source>: <location>: <problem>") for: wrong magic, truncated header
///         prefix or header, header checksum mismatch, malformed YAML or a missing/ill-typed field,
///         unsupported format_version, dtype/byte_order/storage_order other than float32/little/
///         column_major, non-finite position, non-positive or non-finite resolution/length,
///         size != round(length / resolution) or length != size * resolution, duplicate or unknown
///         layer names, data_bytes != layers * sx * sy * 4, truncated data, trailing bytes after
///         the data, data checksum mismatch, a required layer absent or containing NaN.
GridMap DecodeGridMap(std::string_view bytes, const std::string& source, const LoadOptions& options = {});

/// Writes EncodeGridMap(map) to `path` via `path`.tmp and a rename, so readers never see a
/// partial file. @throws std::runtime_error if the file cannot be written.
void SaveGridMap(const GridMap& map, const std::string& path);

/// Reads and decodes a map file. @throws io::InputError as DecodeGridMap, and for a missing or
///         unreadable file.
GridMap LoadGridMap(const std::string& path, const LoadOptions& options = {});

}  // namespace beliefdrive::terrain
