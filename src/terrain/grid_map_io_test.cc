#include "beliefdrive/terrain/grid_map_io.h"

#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

#include <gtest/gtest.h>
#include <zlib.h>

#include "beliefdrive/io/temp_dir.h"

namespace beliefdrive::terrain {
namespace {

Eigen::Vector2i V(const Index& index) { return index.matrix(); }

namespace fs = std::filesystem;

float FromBits(std::uint32_t bits) { return std::bit_cast<float>(bits); }

std::uint32_t Crc(const std::string& s) {
  return static_cast<std::uint32_t>(crc32(0L, reinterpret_cast<const Bytef*>(s.data()), static_cast<uInt>(s.size())));
}

void PutU32(std::string& out, std::uint32_t v) {
  for (int b = 0; b < 4; ++b) out.push_back(static_cast<char>((v >> (8 * b)) & 0xffu));
}

// An independent writer of the documented layout (docs/terrain-format.md), with correct CRCs.
std::string Compose(const std::string& header, const std::string& data) {
  std::string out = "beliefdrive-gridmap\n";
  PutU32(out, static_cast<std::uint32_t>(header.size()));
  PutU32(out, Crc(header));
  return out + header + data;
}

// Header fields of the reference file: 3 x 5 cells, layers elevation and user.extra.
struct Fields {
  std::string format_version = "1";
  std::string frame_id = "\"odom\"";
  std::string position = "[1.5, -2.25]";
  std::string length = "[1.5, 2.5]";
  std::string resolution = "0.5";
  std::string size = "[3, 5]";
  std::string layers = "[\"elevation\", \"user.extra\"]";
  std::string dtype = "float32";
  std::string data_bytes = "120";
  std::string extra;  // appended verbatim
  std::string Text(const std::string& data) const {
    std::ostringstream h;
    h << "format_version: " << format_version << "\nframe_id: " << frame_id << "\nposition: " << position
      << "\nlength: " << length << "\nresolution: " << resolution << "\nsize: " << size << "\nlayers: " << layers
      << "\ndtype: " << dtype << "\nbyte_order: little\nstorage_order: column_major\ndata_bytes: " << data_bytes
      << "\ndata_crc32: " << Crc(data) << "\n"
      << extra;
    return h.str();
  }
};

// Column-major data of the reference map: elevation(i, j) = i + 10 j, user.extra NaN at (2, 4).
Eigen::MatrixXf RefElevation() {
  Eigen::MatrixXf z(3, 5);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 5; ++j) z(i, j) = static_cast<float>(i + 10 * j);
  return z;
}
Eigen::MatrixXf RefExtra() {
  Eigen::MatrixXf e = Eigen::MatrixXf::Constant(3, 5, -0.5f);
  e(2, 4) = std::numeric_limits<float>::quiet_NaN();
  return e;
}
std::string RefData(const Eigen::MatrixXf& a = RefElevation(), const Eigen::MatrixXf& b = RefExtra()) {
  std::string d(reinterpret_cast<const char*>(a.data()), a.size() * 4);
  d.append(reinterpret_cast<const char*>(b.data()), b.size() * 4);
  return d;
}
GridMap RefMap() {
  GridMap m("odom", {1.5, -2.25}, {1.5, 2.5}, 0.5);
  m.Add("elevation", RefElevation());
  m.Add("user.extra", RefExtra());
  return m;
}

bool SameBits(const Eigen::MatrixXf& a, const Eigen::MatrixXf& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() && std::memcmp(a.data(), b.data(), a.size() * 4) == 0;
}

std::string ReadAll(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

class GridMapIo : public ::testing::Test {
 protected:
  void SetUp() override {
    tmp_ = std::make_unique<io::TempDir>("terrain_test");  // unique (mkdtemp), removed in TearDown
    dir_ = tmp_->path();
  }
  void TearDown() override { tmp_.reset(); }

  std::string Write(const std::string& name, const std::string& bytes) {
    const std::string path = (dir_ / name).string();
    std::ofstream(path, std::ios::binary) << bytes;
    return path;
  }
  // Loading `bytes` must fail with an InputError naming the file and containing `problem`.
  void ExpectRejected(const std::string& name, const std::string& bytes, const std::string& problem,
                      const LoadOptions& options = {}) {
    SCOPED_TRACE(name);
    const std::string path = Write(name + ".bdmap", bytes);
    ExpectLoadError(path, problem, options);
  }
  static void ExpectLoadError(const std::string& path, const std::string& problem, const LoadOptions& options = {}) {
    try {
      LoadGridMap(path, options);
      ADD_FAILURE() << "loaded " << path;
    } catch (const io::InputError& e) {
      const std::string what = e.what();
      EXPECT_EQ(what.rfind(path + ": ", 0), 0u) << what;
      EXPECT_NE(what.find(problem), std::string::npos) << "expected '" << problem << "' in: " << what;
      EXPECT_EQ(e.file(), path);
    }
  }

  std::unique_ptr<io::TempDir> tmp_;
  fs::path dir_;
};

TEST_F(GridMapIo, EncoderWritesTheDocumentedLayout) {
  const std::string expected = Compose(Fields{}.Text(RefData()), RefData());
  EXPECT_EQ(EncodeGridMap(RefMap()), expected);
  // And the independently composed file loads.
  const GridMap m = LoadGridMap(Write("ref.bdmap", expected));
  EXPECT_TRUE(SameBits(m.Get("elevation"), RefElevation()));
  EXPECT_TRUE(SameBits(m.Get("user.extra"), RefExtra()));
  EXPECT_EQ(V(m.size()), V(Index(3, 5)));
}

TEST_F(GridMapIo, RoundTripIsBitIdenticalAndDeterministic) {
  GridMap m("frame \"with\" \\quotes\\", {0.1 + 0.2, 1.0 / 3.0}, {6.1, 3.3}, 0.1);
  Eigen::MatrixXf z = Eigen::MatrixXf::Random(m.size().x(), m.size().y()) * 50.0f;
  z(0, 0) = -0.0f;
  m.Add("elevation", z);
  Eigen::MatrixXf odd = Eigen::MatrixXf::Random(m.size().x(), m.size().y());
  odd(1, 2) = FromBits(0x7fc00123u);  // NaN with a payload
  odd(3, 4) = FromBits(0xffc00000u);  // negative NaN
  odd(5, 6) = std::numeric_limits<float>::infinity();
  odd(7, 8) = std::numeric_limits<float>::denorm_min();
  m.Add("user.odd", odd);
  m.Add("lethal");  // all unknown
  const std::string path = (dir_ / "map.bdmap").string();
  SaveGridMap(m, path);
  const std::string first = ReadAll(path);
  EXPECT_FALSE(fs::exists(path + ".tmp"));
  SaveGridMap(m, path);
  EXPECT_EQ(ReadAll(path), first);
  EXPECT_EQ(first, EncodeGridMap(m));

  const GridMap back = LoadGridMap(path);
  EXPECT_EQ(back.frame_id(), m.frame_id());
  EXPECT_EQ(back.position(), m.position());  // exact
  EXPECT_EQ(back.length(), m.length());
  EXPECT_EQ(back.resolution(), m.resolution());
  EXPECT_EQ(V(back.size()), V(m.size()));
  EXPECT_EQ(back.layers(), m.layers());
  for (const auto& name : m.layers()) EXPECT_TRUE(SameBits(back.Get(name), m.Get(name))) << name;
  SaveGridMap(back, path);
  EXPECT_EQ(ReadAll(path), first);
}

TEST_F(GridMapIo, SaveFailureThrows) {
  EXPECT_THROW(SaveGridMap(RefMap(), (dir_ / "no_such_dir" / "m.bdmap").string()), std::runtime_error);
}

TEST_F(GridMapIo, RejectsMissingFileAndDirectory) {
  ExpectLoadError((dir_ / "absent.bdmap").string(), "file not found");
  ExpectLoadError(dir_.string(), "not a regular file");
}

TEST_F(GridMapIo, RejectsCorruptPrefixAndHeader) {
  const std::string data = RefData();
  const std::string good = Compose(Fields{}.Text(data), data);
  ASSERT_NO_THROW(LoadGridMap(Write("good.bdmap", good)));

  ExpectRejected("empty", "", "empty file");
  std::string bad_magic = good;
  bad_magic[18] = 'P';
  ExpectRejected("bad_magic", bad_magic, "wrong magic");
  ExpectRejected("text", "hello world, this is not a map\n", "wrong magic");
  ExpectRejected("short_magic", good.substr(0, 12), "truncated");
  ExpectRejected("short_prefix", good.substr(0, 25), "truncated header");
  ExpectRejected("short_header", good.substr(0, 28 + 40), "truncated header");
  std::string huge = good;
  huge[20] = huge[21] = huge[22] = huge[23] = '\xff';
  ExpectRejected("huge_header_length", huge, "header length");
  std::string flipped = good;
  flipped[28 + 5] ^= 0x01;  // inside the YAML header
  ExpectRejected("header_flip", flipped, "header checksum mismatch");
  ExpectRejected("malformed_yaml", Compose("format_version: [1\n", data), "malformed YAML");
  ExpectRejected("not_a_mapping", Compose("- 1\n- 2\n", data), "expected a YAML mapping");
}

TEST_F(GridMapIo, RejectsBadHeaderFields) {
  const std::string data = RefData();
  struct Case {
    const char* name;
    Fields fields;
    const char* problem;
  };
  std::vector<Case> cases;
  auto add = [&](const char* name, auto&& edit, const char* problem) {
    Fields f;
    edit(f);
    cases.push_back({name, f, problem});
  };
  add("version", [](Fields& f) { f.format_version = "2"; }, "unsupported format version 2");
  add("version_text", [](Fields& f) { f.format_version = "one"; }, "expected an integer");
  add("size_mismatch", [](Fields& f) { f.size = "[4, 5]"; }, "size/length/resolution mismatch");
  add("length_mismatch", [](Fields& f) { f.length = "[1.6, 2.5]"; }, "size/length/resolution mismatch");
  add("resolution_mismatch", [](Fields& f) { f.resolution = "0.4"; }, "size/length/resolution mismatch");
  add("resolution_zero", [](Fields& f) { f.resolution = "0"; }, "'resolution': must be finite and > 0");
  add("resolution_negative", [](Fields& f) { f.resolution = "-0.5"; }, "'resolution': must be finite and > 0");
  add("resolution_nan", [](Fields& f) { f.resolution = "nan"; }, "'resolution': must be finite and > 0");
  add("resolution_inf", [](Fields& f) { f.resolution = "inf"; }, "'resolution': must be finite and > 0");
  add("length_zero", [](Fields& f) { f.length = "[0, 2.5]"; }, "'length': must be finite and > 0");
  add("length_negative", [](Fields& f) { f.length = "[1.5, -2.5]"; }, "'length': must be finite and > 0");
  add("length_inf", [](Fields& f) { f.length = "[inf, 2.5]"; }, "'length': must be finite and > 0");
  add("length_arity", [](Fields& f) { f.length = "[1.5]"; }, "expected 2 elements");
  add("position_nan", [](Fields& f) { f.position = "[nan, 0]"; }, "'position': must be finite");
  add("size_fraction", [](Fields& f) { f.size = "[3.5, 5]"; }, "expected an integer");
  add("size_zero", [](Fields& f) { f.size = "[0, 5]"; }, "'size': must be in 1 .. 2^20");
  add("size_huge", [](Fields& f) { f.size = "[2097152, 5]"; }, "'size': must be in 1 .. 2^20");
  add("duplicate_layer", [](Fields& f) { f.layers = "[elevation, elevation]"; }, "duplicate layer name 'elevation'");
  add("unknown_layer", [](Fields& f) { f.layers = "[elevation, height]"; }, "unknown layer name 'height'");
  add("bad_user_layer", [](Fields& f) { f.layers = "[elevation, \"user.\"]"; }, "unknown layer name 'user.'");
  add("data_bytes", [](Fields& f) { f.data_bytes = "100"; }, "data_bytes");
  add("dtype", [](Fields& f) { f.dtype = "float64"; }, "unsupported dtype 'float64'");
  add("unknown_field", [](Fields& f) { f.extra = "colour: red\n"; }, "unknown field 'colour'");
  add("duplicate_field", [](Fields& f) { f.extra = "resolution: 0.5\n"; }, "'resolution'");
  for (const auto& c : cases) ExpectRejected(c.name, Compose(c.fields.Text(data), data), c.problem);

  // A missing field.
  std::string text = Fields{}.Text(data);
  const auto at = text.find("data_crc32");
  ExpectRejected("missing_field", Compose(text.substr(0, at), data), "missing field 'data_crc32'");
}

TEST_F(GridMapIo, RejectsCorruptData) {
  const std::string data = RefData();
  const std::string header = Fields{}.Text(data);
  ExpectRejected("truncated_data", Compose(header, data.substr(0, data.size() - 1)),
                 "truncated data: header declares 120 bytes, file has 119");
  ExpectRejected("no_data", Compose(header, ""), "truncated data");
  ExpectRejected("trailing", Compose(header, data + "xyz"), "trailing garbage: 3 bytes");
  std::string flipped = data;
  flipped[57] ^= 0x10;
  ExpectRejected("data_flip", Compose(header, flipped), "data checksum mismatch");
  // A flipped byte in a saved file, found by the reader's own checks.
  std::string saved = EncodeGridMap(RefMap());
  saved[saved.size() - 3] ^= 0x40;
  ExpectRejected("saved_flip", saved, "data checksum mismatch");
}

// Every single-bit flip and every truncation of a valid file is rejected with an InputError (the
// magic, the two CRCs and the size checks cover every byte), and nothing else escapes.
TEST(GridMapIoFuzz, EveryBitFlipAndTruncationIsRejected) {
  const std::string good = EncodeGridMap(RefMap());
  ASSERT_NO_THROW(DecodeGridMap(good, "mem"));
  int rejected = 0, total = 0;
  auto check = [&](const std::string& bytes) {
    ++total;
    try {
      DecodeGridMap(bytes, "mem");
    } catch (const io::InputError& e) {
      if (std::string(e.what()).rfind("mem: ", 0) == 0) ++rejected;
    }
  };
  for (std::size_t pos = 0; pos < good.size(); ++pos)
    for (int bit = 0; bit < 8; ++bit) {
      std::string bytes = good;
      bytes[pos] = static_cast<char>(bytes[pos] ^ (1 << bit));
      check(bytes);
    }
  for (std::size_t len = 0; len < good.size(); ++len) check(good.substr(0, len));
  EXPECT_EQ(rejected, total);
  EXPECT_EQ(total, static_cast<int>(good.size() * 9));
}

TEST_F(GridMapIo, RequiredLayersMustBeCompleteOthersMayBeUnknown) {
  // NaN in user.extra (not required) is fine: RefData has one.
  EXPECT_NO_THROW(LoadGridMap(Write("ok.bdmap", EncodeGridMap(RefMap()))));

  Eigen::MatrixXf z = RefElevation();
  z(1, 2) = std::numeric_limits<float>::quiet_NaN();
  const std::string data = RefData(z);
  const std::string with_nan = Compose(Fields{}.Text(data), data);
  ExpectRejected("nan_elevation", with_nan, "NaN at cell (1, 2)");
  ExpectRejected("nan_elevation_named", with_nan, "layer 'elevation'");
  z(1, 2) = -std::numeric_limits<float>::infinity();
  const std::string data_inf = RefData(z);
  ExpectRejected("inf_elevation", Compose(Fields{}.Text(data_inf), data_inf), "non-finite value at cell (1, 2)");

  LoadOptions none;
  none.required_complete_layers.clear();
  const GridMap m = LoadGridMap(Write("nan_ok.bdmap", with_nan), none);
  EXPECT_TRUE(std::isnan(m.At("elevation", Index(1, 2))));

  LoadOptions extra;
  extra.required_complete_layers = {"user.extra"};
  ExpectRejected("nan_extra", EncodeGridMap(RefMap()), "NaN at cell (2, 4)", extra);

  Fields f;
  f.layers = "[\"user.extra\", \"lethal\"]";
  ExpectRejected("no_elevation", Compose(f.Text(data), data), "required layer 'elevation' is missing");
}

}  // namespace
}  // namespace beliefdrive::terrain
