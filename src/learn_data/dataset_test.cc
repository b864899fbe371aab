#include "beliefdrive/learn_data/dataset.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <set>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "beliefdrive/io/csv.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"

namespace beliefdrive::learn {
namespace {

namespace fs = std::filesystem;
constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;

// A scratch directory per test: unique (io::TempDir, mkdtemp) even when two builds test at once.
class TempDir {
 public:
  std::string Write(const std::string& name, const std::string& text) const {
    const std::string p = dir_.File(name);
    std::ofstream(p, std::ios::binary) << text;
    return p;
  }
  std::string str() const { return dir_.str(); }

 private:
  io::TempDir dir_{"learn_data_test"};
};

// Expects `f` to throw io::InputError whose message contains every needle.
template <class F>
void ExpectInputError(F&& f, const std::vector<std::string>& needles) {
  try {
    f();
    ADD_FAILURE() << "no InputError";
  } catch (const io::InputError& e) {
    const std::string m = e.what();
    for (const auto& n : needles) EXPECT_NE(m.find(n), std::string::npos) << "'" << n << "' not in: " << m;
  }
}

// ---------------------------------------------------------------------------------------------
// io::CsvOptions (the backward-compatible additions the loader uses)

TEST(CsvOptions, MissingAsNanSelectedColumnsAndDelimiter) {
  const std::string text = "a;b;name\n1;nan;x\n2;;y\n3;inf;z\n";
  io::CsvOptions o;
  o.delimiter = ';';
  o.missing_as_nan = true;
  o.columns = {"a", "b", "absent"};
  const io::CsvTable t = io::ParseCsv(text, "in.csv", o);
  ASSERT_EQ(t.header, (std::vector<std::string>{"a", "b"}));  // text column `name` neither stored nor checked
  ASSERT_EQ(t.rows(), 3u);
  EXPECT_DOUBLE_EQ(t.Column("a")[2], 3.0);
  for (double v : t.Column("b")) EXPECT_TRUE(std::isnan(v));
  EXPECT_EQ(t.line, (std::vector<size_t>{2, 3, 4}));
  // The defaults are unchanged: strict.
  EXPECT_THROW(io::ParseCsv("a,b\n1,nan\n", "in.csv", io::CsvOptions{}), io::InputError);
  EXPECT_THROW(io::ParseCsv("a,b\n1,\n", "in.csv"), io::InputError);
  // Field counts are still checked with a column selection.
  o.delimiter = ',';
  o.columns = {"a"};
  EXPECT_THROW(io::ParseCsv("a,b\n1,2,3\n", "in.csv", o), io::InputError);
  // Tab-separated rows keep empty trailing fields.
  o.delimiter = '\t';
  o.columns = {};
  const io::CsvTable tab = io::ParseCsv("a\tb\n1\t\n", "in.tsv", o);
  EXPECT_TRUE(std::isnan(tab.Column("b")[0]));
}

// ---------------------------------------------------------------------------------------------
// Channels and units

TEST(Channels, StateChannelsFollowTheVehicleLayoutAndUnitsResolve) {
  for (int i = 0; i < vehicle::kStateSize; ++i)
    EXPECT_STREQ(ChannelName(static_cast<ChannelId>(i)), vehicle::kStateNames[static_cast<size_t>(i)]);
  EXPECT_EQ(ControlChannel(vehicle::kBrakeCommand), kChBrakeCmd);
  EXPECT_EQ(FindChannel("terrain_class"), kChTerrainClass);
  EXPECT_FALSE(FindChannel("speed").has_value());
  EXPECT_EQ(ModelChannels().size(), 22u);
  EXPECT_EQ(ParseChannelList("rpm, v_x"), (std::vector<ChannelId>{kChRpm, kChVx}));
  EXPECT_THROW(ParseChannelList("rpm,engine"), std::invalid_argument);
  EXPECT_NEAR(FindUnit("KPH")->to_si, 1.0 / 3.6, 1e-15);
  EXPECT_NEAR(FindUnit("%")->to_si, 0.01, 1e-15);
  EXPECT_NEAR(FindUnit("rpm")->to_si, 2.0 * kPi / 60.0, 1e-15);
  EXPECT_FALSE(FindUnit("furlong").has_value());
  for (const auto& info : ChannelTable()) EXPECT_TRUE(FindUnit(info.unit).has_value()) << info.name;
}

// ---------------------------------------------------------------------------------------------
// Column mappings

TEST(ColumnMapping, ConfigFileEqualsTheBuiltInSimulatorMapping) {
  const ColumnMapping file =
      LoadColumnMapping(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/datasets/beliefdrive_sim.yaml");
  EXPECT_EQ(file.Summary(), SimulatorColumnMapping().Summary());
  EXPECT_EQ(SimulatorColumnMapping().Find(kChBrake)->Convert(4000.0), 0.5);
  EXPECT_EQ(SimulatorColumnMapping().Find(kChSteerRate)->kind, SourceKind::kDerivative);
  EXPECT_EQ(SimulatorColumnMapping().Find(kChTerrainClass)->interpolation, Interpolation::kPrevious);
}

TEST(ColumnMapping, ExampleCarMappingParses) {
  const ColumnMapping m =
      LoadColumnMapping(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/datasets/example_car_25hz.yaml");
  EXPECT_EQ(m.Find(kChRpm)->kind, SourceKind::kAbsent);
  EXPECT_NEAR(m.Find(kChVx)->Convert(36.0), 10.0, 1e-12);
  EXPECT_NEAR(m.Find(kChBrake)->Convert(50.0), 0.5, 1e-12);
  EXPECT_EQ(m.position_frame, PositionFrame::kGeodetic);
  EXPECT_FALSE(m.Summary().empty());
}

TEST(ColumnMapping, UnknownKeysChannelsAndUnitsAreErrorsNamingFileAndKey) {
  auto parse = [](const std::string& text) { return [text] { ParseColumnMapping(text, "map.yaml"); }; };
  ExpectInputError(parse("channels: {v_x: {column: v}}\ncolums: 3\n"), {"map.yaml", "line 2", "colums", "unknown key"});
  ExpectInputError(parse("channels:\n  v_x: {column: v, scael: 2}\n"), {"map.yaml", "channels.v_x.scael", "unknown key"});
  ExpectInputError(parse("time: {column: t, units: s}\nchannels: {v_x: {column: v}}\n"), {"time.units"});
  ExpectInputError(parse("channels: {speed: {column: v}}\n"), {"channels.speed", "unknown channel"});
  ExpectInputError(parse("channels: {v_x: {column: v, unit: furlong}}\n"), {"channels.v_x.unit", "unknown unit"});
  ExpectInputError(parse("channels: {v_x: {column: v, unit: deg}}\n"), {"channels.v_x.unit", "does not convert"});
  ExpectInputError(parse("channels: {brake: {column: b, unit: kPa}}\n"), {"full_scale"});
  ExpectInputError(parse("channels: {v_x: {column: v, absent: true}}\n"), {"exactly one"});
  ExpectInputError(parse("channels: {rpm: {absent: true, unit: RPM}}\n"), {"channels.rpm.unit"});
  ExpectInputError(parse("channels: {steer_rate: {derive: derivative, of: steer}}\n"), {"steer", "not mapped"});
  ExpectInputError(parse("channels: {v_x: {column: v, scale: fast}}\n"), {"channels.v_x.scale", "expected a number"});
  ExpectInputError(parse("channels: [1, 2\n"), {"map.yaml", "invalid YAML"});
  ExpectInputError([] { LoadColumnMapping("/nonexistent/map.yaml"); }, {"/nonexistent/map.yaml", "cannot open"});
}

// ---------------------------------------------------------------------------------------------
// A full-size car at 25 Hz with its own names and units, no RPM.

const char* kCarMapping = R"(
name: car25
time: {column: time_us, unit: us}
channels:
  p_x: {column: x, unit: m}
  p_y: {column: y, unit: m}
  yaw: {column: heading_deg, unit: deg, unwrap: true}
  v_x: {column: speed_kmh, unit: km/h}
  v_y: {absent: true, default: 0}
  yaw_rate: {column: yaw_rate_dps, unit: deg/s}
  steer: {column: swa_deg, unit: deg, scale: 0.7370305345665203}
  brake: {column: brake_pedal_pct, unit: percent}
  brake_cmd: {column: brake_pedal_pct, unit: percent}
  throttle: {column: accel_pct, unit: "%"}
  steer_cmd: {column: swa_deg, unit: deg, full_scale: 540}
  rpm: {absent: true}
  eta_z: {absent: true, default: 1}
)";

std::string CarLog(int rows) {
  std::string text = "time_us,x,y,heading_deg,speed_kmh,yaw_rate_dps,swa_deg,brake_pedal_pct,accel_pct,gear\n";
  for (int i = 0; i < rows; ++i) {
    const double t = 0.04 * i;
    // heading wraps at 180 deg: 170, 175, -180 (= 180), -175, ...
    double heading = 170.0 + 5.0 * i;
    if (heading > 180.0) heading -= 360.0;
    text += fmt::format("{},{},{},{},{},{},{},{},{},D\n", 1'600'000'000'000'000LL + 40'000LL * i, 2.0 * t, -t, heading,
                        36.0 + i, 3.0, 90.0 - i, 10.0 * (i % 3), 50.0);
  }
  return text;
}

TEST(LoadLog, MapsNamesAndUnitsOfA25HzCarLogWithRpmDeclaredAbsent) {
  const ColumnMapping m = ParseColumnMapping(kCarMapping, "car25.yaml");
  LoadOptions opt;
  opt.required = ModelChannels();
  opt.required.resize(8);  // p_x .. rpm
  opt.required.push_back(kChEtaZ);
  opt.load_all_mapped = true;
  // `gear` is a text column: not mapped, so not read and not an error.
  const Log log = ParseLog(CarLog(12), "car.csv", m, opt);
  ASSERT_EQ(log.rows(), 12u);
  EXPECT_NEAR(log.t[1] - log.t[0], 0.04, 1e-6);  // epoch microseconds: ~1e-7 s resolution in double
  EXPECT_NEAR(log.dt_native, 0.04, 1e-6);
  EXPECT_NEAR(log.columns[kChVx][0], 10.0, 1e-12);           // 36 km/h
  EXPECT_NEAR(log.columns[kChVx][4], 40.0 / 3.6, 1e-12);
  EXPECT_NEAR(log.columns[kChYawRate][0], 3.0 * kDeg, 1e-15);
  EXPECT_NEAR(log.columns[kChBrake][1], 0.1, 1e-15);         // 10 %
  EXPECT_NEAR(log.columns[kChBrakeCmd][2], 0.2, 1e-15);
  EXPECT_NEAR(log.columns[kChThrottle][0], 0.5, 1e-15);
  EXPECT_NEAR(log.columns[kChSteer][0], 90.0 * 0.7370305345665203, 1e-12);
  EXPECT_NEAR(log.columns[kChSteerCmd][0], 90.0 / 540.0, 1e-15);
  // Heading unwrapped through +-180 deg: 170, 175, 180, 185, ... deg.
  for (size_t i = 0; i < log.rows(); ++i) EXPECT_NEAR(log.columns[kChYaw][i], (170.0 + 5.0 * i) * kDeg, 1e-12) << i;
  EXPECT_EQ(log.status[kChRpm], ChannelStatus::kAbsent);
  EXPECT_FALSE(log.Has(kChRpm));
  EXPECT_EQ(log.status[kChVy], ChannelStatus::kDefault);
  EXPECT_EQ(log.status[kChEtaZ], ChannelStatus::kDefault);
  EXPECT_EQ(log.status[kChEtaX], ChannelStatus::kNotLoaded);

  ResampleOptions ro;
  ro.dt = 0.02;
  const ResampleResult r = Resample(log, ro);
  ASSERT_EQ(r.segments.size(), 1u);
  const Segment& s = r.segments[0];
  EXPECT_FALSE(s.Has(kChRpm));
  EXPECT_TRUE(s.Has(kChVy));
  EXPECT_EQ(s.rows(), 23u);  // 0 .. 0.44 s at 0.02
  EXPECT_EQ(s.at(5, kChVy), 0.0);
  EXPECT_EQ(s.at(5, kChEtaZ), 1.0);
  EXPECT_NE(r.report.files[0].channels_note.find("absent: rpm"), std::string::npos) << r.report.files[0].channels_note;
}

TEST(LoadLog, RequiredChannelNeitherMappedNorAbsentIsRejectedNamingChannelAndFile) {
  std::string yaml = kCarMapping;
  yaml.erase(yaml.find("  rpm: {absent: true}\n"), std::string("  rpm: {absent: true}\n").size());
  const ColumnMapping m = ParseColumnMapping(yaml, "car25.yaml");
  LoadOptions opt;
  opt.required = {kChVx, kChRpm};
  ExpectInputError([&] { ParseLog(CarLog(5), "drive_07.csv", m, opt); }, {"drive_07.csv", "'rpm'", "absent: true"});
  // Without requiring it, the log loads and rpm is simply not there.
  opt.required = {kChVx};
  EXPECT_EQ(ParseLog(CarLog(5), "drive_07.csv", m, opt).status[kChRpm], ChannelStatus::kNotLoaded);
  // A mapped column the log lacks names the column and the channel.
  const ColumnMapping m2 = ParseColumnMapping("channels: {rpm: {column: engine_speed, unit: RPM}}\ntime: {column: time_us, unit: us}\n", "m2.yaml");
  ExpectInputError([&] { ParseLog(CarLog(5), "drive_07.csv", m2, {}); }, {"drive_07.csv", "engine_speed", "'rpm'"});
  // ... unless it is optional.
  const ColumnMapping m3 = ParseColumnMapping(
      "channels: {rpm: {column: engine_speed, unit: RPM, optional: true, default: 900}}\ntime: {column: time_us, unit: us}\n", "m3.yaml");
  EXPECT_EQ(ParseLog(CarLog(5), "drive_07.csv", m3, {}).status[kChRpm], ChannelStatus::kDefault);
}

// ---------------------------------------------------------------------------------------------
// Resampling

const char* kSimpleMapping = R"(
name: simple
time: {column: t}
channels:
  v_x: {column: v}
  steer: {column: s, unit: deg}
  steer_rate: {derive: derivative, of: steer}
  terrain_class: {column: c}
)";

// Rows t, v, steer = 10 t deg (left empty for rows in `empty_steer`), terrain class 0/1.
std::string SimpleLog(const std::vector<double>& t, const std::vector<double>& v,
                      const std::set<size_t>& empty_steer = {}) {
  std::string text = "t,v,s,c\n";
  for (size_t i = 0; i < t.size(); ++i)
    text += fmt::format("{},{},{},{}\n", t[i], std::isnan(v[i]) ? std::string("nan") : fmt::format("{}", v[i]),
                        empty_steer.count(i) ? std::string() : fmt::format("{}", 10.0 * t[i]),
                        static_cast<int>(t[i] / 0.1) % 2);
  return text;
}

Log Simple(const std::vector<double>& t, const std::vector<double>& v) {
  return ParseLog(SimpleLog(t, v), "simple.csv", ParseColumnMapping(kSimpleMapping, "simple.yaml"));
}

// A log written by numpy.savetxt(..., header="t,v,s,c"): the header is a comment line.
TEST(LoadLog, CommentedHeaderLineIsReadAndTheMappingCanForceTheHeaderMode) {
  const std::vector<double> t = {0.0, 0.04, 0.08, 0.12}, v = {1.0, 2.0, 3.0, 4.0};
  const std::string plain = SimpleLog(t, v);
  const std::string commented = "# " + plain;  // "# t,v,s,c\n0,1,..."
  const ColumnMapping m = ParseColumnMapping(kSimpleMapping, "simple.yaml");
  const Log a = ParseLog(plain, "plain.csv", m), b = ParseLog(commented, "np.csv", m);
  ASSERT_EQ(b.rows(), t.size());  // the first data row is not lost to the header
  EXPECT_EQ(b.columns[kChVx], a.columns[kChVx]);
  EXPECT_EQ(b.t, a.t);

  // csv.header: first_row reproduces the old behaviour, and the error says which line was read.
  const ColumnMapping first_row = ParseColumnMapping(std::string(kSimpleMapping) + "csv: {header: first_row}\n", "fr.yaml");
  ExpectInputError([&] { ParseLog(commented, "np.csv", first_row); },
                   {"np.csv", "line 2: '0,1,0,0'", "header: commented"});
  // csv.header: commented on a file without a comment line.
  const ColumnMapping forced = ParseColumnMapping(std::string(kSimpleMapping) + "csv: {header: commented}\n", "c.yaml");
  ExpectInputError([&] { ParseLog(plain, "plain.csv", forced); }, {"plain.csv", "row 1", "no '#' line"});
  EXPECT_EQ(ParseLog(commented, "np.csv", forced).columns[kChVx], a.columns[kChVx]);
  ExpectInputError([&] { ParseColumnMapping(std::string(kSimpleMapping) + "csv: {header: second}\n", "bad.yaml"); },
                   {"bad.yaml", "csv.header", "first_row"});
}

TEST(Resample, From25HzTo50HzMatchesAnalyticLinearInterpolation) {
  std::vector<double> t, v;
  for (int i = 0; i <= 50; ++i) {
    t.push_back(0.04 * i);
    v.push_back(std::sin(3.0 * t.back()) + t.back() * t.back());
  }
  const ResampleResult r = Resample(Simple(t, v), ResampleOptions{});
  ASSERT_EQ(r.segments.size(), 1u);
  const Segment& s = r.segments[0];
  ASSERT_EQ(s.rows(), 101u);
  EXPECT_EQ(s.t0, 0.0);
  EXPECT_EQ(s.dt, 0.02);
  for (size_t k = 0; k < s.rows(); ++k) {
    const double tg = 0.02 * static_cast<double>(k);
    const size_t j = std::min<size_t>(static_cast<size_t>(std::floor(tg / 0.04 + 1e-9)), 49);
    const double w = (tg - t[j]) / (t[j + 1] - t[j]);
    EXPECT_NEAR(s.at(k, kChVx), v[j] + w * (v[j + 1] - v[j]), 1e-12) << k;
  }
  // Derived steering rate: steer = 10 t deg, so 10 deg/s everywhere.
  for (size_t k = 0; k < s.rows(); ++k) EXPECT_NEAR(s.at(k, kChSteerRate), 10.0, 1e-9);
  // Terrain class is held (previous), never blended: 0/1 only, switching every 0.1 s.
  for (size_t k = 0; k < s.rows(); ++k) {
    const double c = s.at(k, kChTerrainClass);
    EXPECT_TRUE(c == 0.0 || c == 1.0);
  }
  EXPECT_EQ(r.report.Total(DropReason::kGap).count, 0u);
  EXPECT_NE(r.report.BriefReport().find("nothing dropped"), std::string::npos) << r.report.BriefReport();
}

std::vector<double> Steps(double t0, double dt, int n) {
  std::vector<double> t;
  for (int i = 0; i < n; ++i) t.push_back(t0 + dt * i);
  return t;
}

std::vector<double> Concat(std::vector<double> a, const std::vector<double>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

TEST(Resample, AGapSplitsTheLogAndIsReportedWithItsSeconds) {
  // 0 .. 1.00 s, then nothing until 1.36 s, then 1.36 .. 2.36 s (50 Hz).
  const auto t = Concat(Steps(0.0, 0.02, 51), Steps(1.36, 0.02, 51));
  const ResampleResult r = Resample(Simple(t, std::vector<double>(t.size(), 1.0)), ResampleOptions{});
  ASSERT_EQ(r.segments.size(), 2u);
  EXPECT_EQ(r.segments[0].rows(), 51u);
  EXPECT_NEAR(r.segments[1].t0, 1.36, 1e-12);
  EXPECT_EQ(r.segments[1].index_in_log, 1u);
  EXPECT_EQ(r.segments[1].line_begin, 53u);  // header on line 1, row 52 of data
  const DropTally g = r.report.Total(DropReason::kGap);
  EXPECT_EQ(g.count, 1u);
  EXPECT_NEAR(g.seconds, 0.36, 1e-12);
  ASSERT_EQ(r.report.events.size(), 1u);
  EXPECT_EQ(r.report.events[0].line, 53u);
  EXPECT_NEAR(r.report.events[0].t_begin, 1.0, 1e-12);
  EXPECT_NEAR(r.report.InputSeconds(), r.report.KeptSeconds() + g.seconds, 1e-9);
  EXPECT_NE(r.report.BriefReport().find("gap 1 (0.36 s)"), std::string::npos) << r.report.BriefReport();
  EXPECT_NE(r.report.FullReport().find("simple.csv:53: gap"), std::string::npos) << r.report.FullReport();
  // A 0.08 s hole (below max_gap 0.1 s) is interpolated over, not split.
  const auto t2 = Concat(Steps(0.0, 0.02, 10), Steps(0.26, 0.02, 10));
  EXPECT_EQ(Resample(Simple(t2, std::vector<double>(t2.size(), 1.0)), ResampleOptions{}).segments.size(), 1u);
}

TEST(Resample, NanRowsAreDroppedAndReported) {
  const auto t = Steps(0.0, 0.02, 40);
  std::vector<double> v(t.size(), 2.0);
  v[10] = v[11] = v[12] = std::numeric_limits<double>::quiet_NaN();  // t = 0.20 .. 0.24
  v[39] = std::numeric_limits<double>::quiet_NaN();                   // last row
  // An empty field is missing too: steer left empty in row 25 (t = 0.5 s).
  const std::string text = SimpleLog(t, v, {25});
  const ResampleResult r = Resample(ParseLog(text, "nan.csv", ParseColumnMapping(kSimpleMapping, "s.yaml")),
                                    ResampleOptions{});
  ASSERT_EQ(r.segments.size(), 3u);  // [0, 0.18], [0.26, 0.48], [0.52, 0.76]
  EXPECT_NEAR(r.segments[1].t0, 0.26, 1e-12);
  for (const auto& s : r.segments)
    for (double x : s.data) EXPECT_TRUE(std::isfinite(x));
  const DropTally nan = r.report.Total(DropReason::kNan);
  EXPECT_EQ(nan.count, 3u);
  EXPECT_EQ(nan.rows, 5u);
  EXPECT_NEAR(nan.seconds, 0.08 + 0.04 + 0.02, 1e-12);
  EXPECT_EQ(r.report.events[0].line, 12u);
  EXPECT_NE(r.report.events[0].detail.find("v_x"), std::string::npos) << r.report.events[0].detail;
  EXPECT_NE(r.report.events[1].detail.find("steer"), std::string::npos) << r.report.events[1].detail;
  EXPECT_NEAR(r.report.InputSeconds(), r.report.KeptSeconds() + nan.seconds, 1e-9);
}

TEST(Resample, NonMonotonicTimeIsReported) {
  // 0.00 .. 0.40, a duplicate stamp, a single wild stamp, then a reset to 0 that stays.
  std::vector<double> t = Steps(0.0, 0.02, 21);  // .. 0.40
  t.push_back(0.40);                             // duplicate: dropped
  t.push_back(0.42);
  t.push_back(0.05);                             // wild: back 0.37 s but the next row returns: dropped
  t.push_back(0.44);
  const auto reset = Steps(0.0, 0.02, 21);       // time base restarts: new segment
  t.insert(t.end(), reset.begin(), reset.end());
  const ResampleResult r = Resample(Simple(t, std::vector<double>(t.size(), 1.0)), ResampleOptions{});
  const DropTally nm = r.report.Total(DropReason::kNonMonotonicTime);
  EXPECT_EQ(nm.count, 3u);
  EXPECT_EQ(nm.rows, 2u);
  ASSERT_EQ(r.segments.size(), 2u);
  EXPECT_EQ(r.segments[0].rows(), 23u);  // 0 .. 0.44
  EXPECT_EQ(r.segments[1].t0, 0.0);
  EXPECT_EQ(r.segments[1].rows(), 21u);
  EXPECT_NE(r.report.BriefReport().find("non_monotonic_time 3 (2 rows)"), std::string::npos) << r.report.BriefReport();
  EXPECT_NE(r.report.FullReport().find("a new segment starts"), std::string::npos);
}

TEST(Resample, TooShortSegmentsAreReported) {
  // 0 .. 0.98 s (50 rows), a gap, 2.00 .. 2.10 s (6 rows), a gap, 3.00 .. 4.00 s.
  const auto t = Concat(Concat(Steps(0.0, 0.02, 50), Steps(2.0, 0.02, 6)), Steps(3.0, 0.02, 51));
  ResampleOptions o;
  o.min_rows = 20;
  const ResampleResult r = Resample(Simple(t, std::vector<double>(t.size(), 1.0)), o);
  ASSERT_EQ(r.segments.size(), 2u);
  EXPECT_NEAR(r.segments[1].t0, 3.0, 1e-12);
  const DropTally s = r.report.Total(DropReason::kTooShort);
  EXPECT_EQ(s.count, 1u);
  EXPECT_EQ(s.rows, 6u);
  EXPECT_NEAR(s.seconds, 0.10, 1e-12);
  const DropTally g = r.report.Total(DropReason::kGap);
  EXPECT_EQ(g.count, 2u);
  EXPECT_NEAR(g.seconds, (2.0 - 0.98) + (3.0 - 2.10), 1e-12);
  // Every second of the log is either kept or accounted for.
  EXPECT_NEAR(r.report.InputSeconds(), r.report.KeptSeconds() + s.seconds + g.seconds, 1e-9);
  // An empty log is reported, not an error.
  const ResampleResult e = Resample(Simple({}, {}), o);
  EXPECT_TRUE(e.segments.empty());
  EXPECT_EQ(e.report.Total(DropReason::kTooShort).count, 1u);
}

TEST(Resample, RejectsALogSampledSlowerThanMaxGap) {
  const auto t = Steps(0.0, 0.2, 10);
  ExpectInputError([&] { Resample(Simple(t, std::vector<double>(t.size(), 1.0)), ResampleOptions{}); },
                   {"simple.csv", "max_gap_s"});
  ResampleOptions bad;
  bad.dt = 0.0;
  EXPECT_THROW(Resample(Simple(Steps(0, 0.02, 3), {1, 1, 1}), bad), std::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// Frames: geodetic positions, world velocities, body velocity from positions.

TEST(Resample, GeodeticPositionsAndVelocityFrames) {
  // Driving north-east at 45 deg latitude: 10 m/s east, 5 m/s north, yaw = atan2(5, 10).
  const double lat0 = 45.0, lon0 = 7.0;
  const double a = 6378137.0, f = 1.0 / 298.257223563, e2 = f * (2 - f);
  const double sl = std::sin(lat0 * kDeg);
  const double n_radius = a / std::sqrt(1 - e2 * sl * sl), m_radius = n_radius * (1 - e2) / (1 - e2 * sl * sl);
  const double yaw = std::atan2(5.0, 10.0);
  std::string text = "t,lon,lat,heading,ve,vn\n";
  for (int i = 0; i < 50; ++i) {
    const double t = 0.04 * i;
    text += fmt::format("{},{},{},{},{},{}\n", t, lon0 + 10.0 * t / (n_radius * std::cos(lat0 * kDeg)) / kDeg,
                        lat0 + 5.0 * t / m_radius / kDeg, 90.0 - yaw / kDeg, 10.0, 5.0);
  }
  const ColumnMapping m = ParseColumnMapping(R"(
time: {column: t}
frames: {position: geodetic, velocity: world}
channels:
  p_x: {column: lon}
  p_y: {column: lat, unit: deg}
  yaw: {column: heading, unit: deg, scale: -1, offset: 90}
  v_x: {column: ve}
  v_y: {column: vn}
)", "geo.yaml");
  const Log log = ParseLog(text, "geo.csv", m);
  ASSERT_TRUE(log.geodetic_origin.has_value());
  EXPECT_NEAR((*log.geodetic_origin)[0], lat0, 1e-12);
  EXPECT_NEAR(log.columns[kChPx].back(), 10.0 * 0.04 * 49, 2e-3);  // east [m]
  EXPECT_NEAR(log.columns[kChPy].back(), 5.0 * 0.04 * 49, 2e-3);   // north [m]
  const ResampleResult r = Resample(log, ResampleOptions{});
  ASSERT_EQ(r.segments.size(), 1u);
  const Segment& s = r.segments[0];
  EXPECT_NEAR(s.at(7, kChVx), std::hypot(10.0, 5.0), 1e-12);  // world -> body
  EXPECT_NEAR(s.at(7, kChVy), 0.0, 1e-12);
  EXPECT_NEAR(s.at(7, kChYaw), yaw, 1e-12);

  const ColumnMapping from_position = ParseColumnMapping(R"(
time: {column: t}
frames: {position: geodetic, origin: {latitude: 45, longitude: 7}}
channels:
  p_x: {column: lon}
  p_y: {column: lat}
  yaw: {column: heading, unit: deg, scale: -1, offset: 90}
  v_x: {derive: body_velocity_from_position}
  v_y: {derive: body_velocity_from_position}
)", "pos.yaml");
  const ResampleResult rp = Resample(ParseLog(text, "geo.csv", from_position), ResampleOptions{});
  const Segment& sp = rp.segments[0];
  for (size_t k = 0; k < sp.rows(); ++k) {
    EXPECT_NEAR(sp.at(k, kChVx), std::hypot(10.0, 5.0), 5e-3) << k;
    EXPECT_NEAR(sp.at(k, kChVy), 0.0, 5e-3) << k;
  }
}

// ---------------------------------------------------------------------------------------------
// The simulator's own format, written by hand from docs/dataset-format.md.

std::string SimHeader() {
  std::vector<std::pair<std::string, std::string>> cols = {
      {"t", "s"},         {"p_x", "m"},          {"p_y", "m"},           {"p_z", "m"},
      {"yaw", "rad"},     {"roll", "rad"},       {"pitch", "rad"},       {"v_x", "m/s"},
      {"v_y", "m/s"},     {"v_z", "m/s"},        {"yaw_rate", "rad/s"},  {"roll_rate", "rad/s"},
      {"pitch_rate", "rad/s"}, {"steer_can", "deg"}, {"brake_pressure", "kPa"}, {"rpm", "RPM"},
      {"throttle", "1"},  {"brake", "1"},        {"steering", "1"},      {"eta_x", "1"},
      {"eta_y", "1"},     {"eta_z", "1"}};
  for (const char* w : {"fl", "fr", "rl", "rr"}) cols.push_back({fmt::format("ground_z_{}", w), "m"});
  for (const char* w : {"fl", "fr", "rl", "rr"})
    for (const char* x : {"x", "y", "z"}) cols.push_back({fmt::format("normal_{}_{}", w, x), "1"});
  for (const char* w : {"fl", "fr", "rl", "rr"}) cols.push_back({fmt::format("wheel_speed_{}", w), "rad/s"});
  for (const auto& [n, u] : std::vector<std::pair<const char*, const char*>>{
           {"true_p_x", "m"}, {"true_p_y", "m"}, {"true_p_z", "m"}, {"true_yaw", "rad"}, {"true_roll", "rad"},
           {"true_pitch", "rad"}, {"true_v_x", "m/s"}, {"true_v_y", "m/s"}, {"true_yaw_rate", "rad/s"},
           {"true_brake", "1"}, {"true_steer_can", "deg"}, {"true_rpm", "RPM"}, {"terrain_class", "id"}})
    cols.push_back({n, u});
  std::string units = "# units:", header;
  for (size_t i = 0; i < cols.size(); ++i) {
    units += (i ? "," : " ") + cols[i].second;
    header += (i ? "," : "") + cols[i].first;
  }
  return units + "\n" + header + "\n";
}

// One row at time t: every column a recognisable value; the 55 columns of SimHeader.
std::string SimRow(double t) {
  std::vector<double> v = {t, 1.0 + t, 2.0, 0.1, 0.3 + t, 0.01, -0.02, 5.0, 0.2, 0.0, 0.05, 0.0, 0.0,
                           30.0 + 100.0 * t, 2000.0, 2500.0, 0.4, 0.25, 0.1, 0.05, -0.02, 0.998};
  for (int i = 0; i < 4; ++i) v.push_back(0.1 * i);
  for (int i = 0; i < 4; ++i) {
    v.push_back(0.0);
    v.push_back(0.0);
    v.push_back(1.0);
  }
  for (int i = 0; i < 4; ++i) v.push_back(15.0);
  for (double x : {1.0 + t, 2.0, 0.1, 0.3 + t, 0.01, -0.02, 5.0, 0.2, 0.05, 0.26, 30.5, 2490.0, 4.0}) v.push_back(x);
  std::string row;
  for (size_t i = 0; i < v.size(); ++i) row += fmt::format("{}{}", i ? "," : "", v[i]);
  return row + "\n";
}

TEST(LoadLog, ReadsTheSimulatorFormat) {
  TempDir dir;
  std::string text = SimHeader();
  for (int i = 0; i < 30; ++i) text += SimRow(0.02 * i);
  const std::string path = dir.Write("episode_000_0_000.csv", text);
  LoadOptions opt;
  opt.required = ModelChannels();
  const Log log = LoadLog(path, SimulatorColumnMapping(), opt);
  ASSERT_EQ(log.rows(), 30u);
  for (ChannelId c : ModelChannels()) EXPECT_TRUE(log.Has(c)) << ChannelName(c);
  EXPECT_EQ(log.status[kChSteerRate], ChannelStatus::kDerived);
  EXPECT_EQ(log.status[kChTrueRpm], ChannelStatus::kMeasured);
  EXPECT_NEAR(log.dt_native, 0.02, 1e-12);
  const ResampleResult r = Resample(log, ResampleOptions{});
  ASSERT_EQ(r.segments.size(), 1u);
  const Segment& s = r.segments[0];
  EXPECT_EQ(s.rows(), 30u);
  EXPECT_NEAR(s.at(0, kChBrake), 0.25, 1e-15);      // 2000 kPa / 8000
  EXPECT_EQ(s.at(3, kChBrakeCmd), 0.25);            // the CSV's `brake` is the command
  EXPECT_EQ(s.at(3, kChRpm), 2500.0);
  EXPECT_NEAR(s.at(3, kChSteer), 36.0, 1e-12);
  EXPECT_NEAR(s.at(3, kChSteerRate), 100.0, 1e-9);  // d/dt of steer_can
  EXPECT_NEAR(s.at(3, kChPx), 1.06, 1e-12);
  EXPECT_EQ(s.at(3, kChEtaZ), 0.998);
  EXPECT_EQ(s.at(3, kChNormalRrZ), 1.0);
  EXPECT_EQ(s.at(3, kChWheelSpeedRl), 15.0);
  EXPECT_EQ(s.at(3, kChTrueSteer), 30.5);
  EXPECT_EQ(s.at(3, kChTerrainClass), 4.0);
  EXPECT_EQ(s.channels.size(), static_cast<size_t>(kChannelCount));  // the simulator logs everything

  // The '# units:' line is checked against the mapping.
  std::string wrong = text;
  wrong.replace(wrong.find(",RPM,"), 5, ",rad/s,");
  ExpectInputError([&] { ParseLog(wrong, "episode_bad.csv", SimulatorColumnMapping(), opt); },
                   {"episode_bad.csv", "row 1, column rpm", "'rad/s'", "RPM"});
  // A log without rpm is rejected by the simulator mapping (which maps it), naming column and channel.
  std::string no_rpm = SimHeader();
  no_rpm.replace(no_rpm.find(",rpm,"), 5, ",engine,");
  for (int i = 0; i < 3; ++i) no_rpm += SimRow(0.02 * i);
  ExpectInputError([&] { ParseLog(no_rpm, "episode_norpm.csv", SimulatorColumnMapping(), opt); },
                   {"episode_norpm.csv", "column 'rpm'", "channel 'rpm'"});
}

// ---------------------------------------------------------------------------------------------
// Trajectories

Segment CountingSegment(size_t rows, const std::string& source = "seg.csv") {
  Segment s;
  s.source = source;
  s.dt = 0.02;
  s.channels = {kChVx, kChRpm, kChSteer};
  for (size_t k = 0; k < rows; ++k)
    for (size_t j = 0; j < 3; ++j) s.data.push_back(100.0 * static_cast<double>(k) + static_cast<double>(j));
  return s;
}

TEST(Trajectories, WindowsAndLayoutMatchHandComputedIndices) {
  const std::vector<Segment> segs = {CountingSegment(30), CountingSegment(7), CountingSegment(8)};
  TrajectoryOptions o;
  o.history_steps = 2;
  o.horizon_steps = 5;
  o.stride_steps = 3;
  o.channels = {kChSteer, kChVx};
  ASSERT_EQ(o.length(), 8);
  const Trajectories tr = CutTrajectories(segs, o);
  // Segment 0: starts 0, 3, ..., 21 ((30 - 8) / 3 + 1 = 8); segment 1 too short; segment 2 one window.
  ASSERT_EQ(tr.size(), 9u);
  for (size_t i = 0; i < 8; ++i) {
    EXPECT_EQ(tr.windows[i].segment, 0u);
    EXPECT_EQ(tr.windows[i].start, 3 * i);
  }
  EXPECT_EQ(tr.windows[8].segment, 2u);
  EXPECT_EQ(tr.windows[8].start, 0u);
  EXPECT_EQ(tr.shape(), (std::array<size_t, 3>{9, 8, 2}));
  ASSERT_EQ(tr.data.size(), 9u * 8u * 2u);
  // Trajectory 4 starts at row 12: row r holds segment row 12 + r; channel order steer, v_x.
  for (int r = 0; r < 8; ++r) {
    EXPECT_EQ(tr.at(4, r, kChSteer), 100.0 * (12 + r) + 2.0);
    EXPECT_EQ(tr.data[(4 * 8 + static_cast<size_t>(r)) * 2 + 1], 100.0 * (12 + r) + 0.0);
  }
  // The initial state x_0 is row history_steps = 2: segment row 14.
  EXPECT_EQ(tr.at(4, tr.history_steps, kChVx), 1400.0);
  // Default channels: those every segment has, in segment order.
  o.channels.clear();
  EXPECT_EQ(CutTrajectories(segs, o).channels, (std::vector<ChannelId>{kChVx, kChRpm, kChSteer}));
  // Gather into float, a sub-range.
  std::vector<float> batch(2 * 8 * 1);
  GatherWindows(segs, tr.windows, 7, 2, 8, {kChRpm}, batch.data());
  EXPECT_EQ(batch[0], 2101.0f);  // window 7 starts at row 21
  EXPECT_EQ(batch[8], 1.0f);     // window 8: segment 2 row 0
  EXPECT_THROW(GatherWindows(segs, tr.windows, 8, 2, 8, {kChRpm}, batch.data()), std::invalid_argument);
  // A channel the segments lack names the file.
  o.channels = {kChEtaZ};
  ExpectInputError([&] { CutTrajectories(segs, o); }, {"seg.csv", "eta_z"});
  o.stride_steps = 0;
  EXPECT_THROW(CutTrajectories(segs, o), std::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// Split

TEST(Split, DeterministicWholeEpisodesIndependentOfOrderAndDirectory) {
  std::vector<std::string> names;
  for (int i = 0; i < 20; ++i) names.push_back(fmt::format("/data/a/episode_{:03d}_0_000.csv", i));
  const EpisodeSplit a = SplitByEpisode(names, 0.25, 7);
  const EpisodeSplit b = SplitByEpisode(names, 0.25, 7);
  EXPECT_EQ(a.train, b.train);
  EXPECT_EQ(a.validation, b.validation);
  EXPECT_EQ(a.validation.size(), 5u);
  EXPECT_EQ(a.train.size(), 15u);
  std::set<size_t> all(a.train.begin(), a.train.end());
  for (size_t v : a.validation) EXPECT_TRUE(all.insert(v).second) << "episode on both sides";
  EXPECT_EQ(all.size(), 20u);
  // Reversed order and another directory: the same episodes go to validation.
  std::vector<std::string> moved;
  for (auto it = names.rbegin(); it != names.rend(); ++it)
    moved.push_back("/elsewhere/" + fs::path(*it).filename().string());
  const EpisodeSplit c = SplitByEpisode(moved, 0.25, 7);
  std::set<std::string> va, vc;
  for (size_t i : a.validation) va.insert(fs::path(names[i]).filename().string());
  for (size_t i : c.validation) vc.insert(fs::path(moved[i]).filename().string());
  EXPECT_EQ(va, vc);
  // Another seed gives another split; edge fractions.
  EXPECT_NE(SplitByEpisode(names, 0.25, 8).validation, a.validation);
  EXPECT_EQ(SplitByEpisode(names, 0.0, 7).validation.size(), 0u);
  EXPECT_EQ(SplitByEpisode(names, 1.0, 7).train.size(), 0u);
  EXPECT_EQ(SplitByEpisode({"x.csv", "y.csv"}, 0.01, 7).validation.size(), 1u);
  EXPECT_EQ(SplitByEpisode({"x.csv", "y.csv"}, 0.99, 7).train.size(), 1u);
  EXPECT_THROW(SplitByEpisode(names, 1.5, 7), std::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// Datasets

TEST(LoadDataset, SimulatorDirectoryWithIndexSplitsByEpisodeAndReports) {
  TempDir dir;
  std::string index = "format_version: 1\nseed: 3\nepisodes:\n";
  for (int e = 0; e < 6; ++e) {
    const std::string name = fmt::format("episode_000_{}_{:03d}.csv", e % 2, e);
    std::string text = SimHeader();
    const int rows = e == 5 ? 20 : 80;  // episode 5 is too short for one trajectory
    for (int i = 0; i < rows; ++i)
      if (e != 2 || i != 40) text += SimRow(0.02 * i);  // one missing row (a 0.04 s step) is interpolated over
    dir.Write(name, text);
    index += fmt::format("  - {{file: {}, world: 0, stream: {}, episode: {}}}\n", name, e % 2, e);
  }
  dir.Write("dataset.yaml", index);
  dir.Write("notes.csv", "not,a,log\n");  // not listed in dataset.yaml: ignored
  DatasetOptions o;
  o.horizon_s = 1.0;
  o.history_s = 0.2;
  o.stride_steps = 10;
  o.load.required = ModelChannels();
  const Dataset ds = LoadDataset({dir.str()}, SimulatorColumnMapping(), o);
  ASSERT_EQ(ds.logs.size(), 6u);
  EXPECT_EQ(ds.segments.size(), 5u);
  EXPECT_TRUE(ds.Has(kChRpm));
  EXPECT_TRUE(ds.Measured(kChSteerRate));
  EXPECT_EQ(ds.report.Total(DropReason::kTooShort).count, 1u);
  EXPECT_NE(ds.report.BriefReport().find("6 logs"), std::string::npos) << ds.report.BriefReport();
  // 80 rows, L = 10 + 1 + 50 = 61, stride 10: 2 windows per log.
  const Trajectories all = ds.Cut(ModelChannels());
  EXPECT_EQ(all.size(), 10u);
  EXPECT_EQ(all.length, 61);
  EXPECT_EQ(all.channels.size(), 22u);

  const auto [train, val] = ds.Split(0.34, 11);
  EXPECT_EQ(train.logs.size() + val.logs.size(), 6u);
  EXPECT_EQ(val.logs.size(), 2u);
  std::set<std::string> train_files, val_files;
  for (const auto& s : train.segments) {
    train_files.insert(s.source);
    EXPECT_EQ(train.logs[s.log_index].source, s.source);
  }
  for (const auto& s : val.segments) val_files.insert(s.source);
  for (const auto& f : val_files) EXPECT_EQ(train_files.count(f), 0u) << f;
  EXPECT_EQ(train.report.files.size() + val.report.files.size(), 6u);
  const auto [train2, val2] = ds.Split(0.34, 11);
  ASSERT_EQ(val2.logs.size(), val.logs.size());
  for (size_t i = 0; i < val.logs.size(); ++i) EXPECT_EQ(val2.logs[i].source, val.logs[i].source);

  // Files by name work too; a missing one is an error naming it.
  EXPECT_EQ(ListLogFiles({dir.str() + "/episode_000_0_000.csv", dir.str() + "/episode_000_0_000.csv"}).size(), 1u);
  ExpectInputError([&] { ListLogFiles({dir.str() + "/nope.csv"}); }, {"nope.csv", "no such file"});
  dir.Write("dataset.yaml", index + "  - {file: episode_missing.csv}\n");
  ExpectInputError([&] { ListLogFiles({dir.str()}); }, {"dataset.yaml", "episode_missing.csv"});
  DatasetOptions bad = o;
  bad.horizon_s = 1.01;
  EXPECT_THROW(LoadDataset({dir.str()}, SimulatorColumnMapping(), bad), std::invalid_argument);
}

TEST(LoadDataset, UsersCarLogsThroughTheExampleMapping) {
  // Column names of configs/datasets/example_car_25hz.yaml: 25 Hz, GNSS, km/h, degrees, percent, no RPM.
  TempDir dir;
  const ColumnMapping m =
      LoadColumnMapping(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/datasets/example_car_25hz.yaml");
  std::vector<std::string> header = m.Columns();
  for (int d = 0; d < 2; ++d) {
    std::string text;
    for (size_t c = 0; c < header.size(); ++c) text += (c ? "," : "") + header[c];
    text += "\n";
    for (int i = 0; i < 200; ++i) {
      for (size_t c = 0; c < header.size(); ++c) {
        const std::string& h = header[c];
        double v = 1.0;
        if (h == m.time.column) v = 1.7e15 + 40000.0 * i;  // microseconds
        if (h == m.Find(kChPx)->column) v = 7.0 + 1e-6 * i;
        if (h == m.Find(kChPy)->column) v = 45.0;
        if (d == 1 && i == 100 && h == m.Find(kChVx)->column) {
          text += (c ? "," : "");  // a missing speed value
          continue;
        }
        text += fmt::format("{}{}", c ? "," : "", v);
      }
      text += "\n";
    }
    dir.Write(fmt::format("drive_{}.csv", d), text);
  }
  DatasetOptions o;
  o.horizon_s = 2.0;
  o.load.required = ModelChannels();
  const Dataset ds = LoadDataset({dir.str()}, m, o);
  ASSERT_EQ(ds.logs.size(), 2u);
  EXPECT_FALSE(ds.Has(kChRpm));  // the consumer disables the engine delay model
  EXPECT_TRUE(ds.Has(kChEtaZ));
  EXPECT_FALSE(ds.Measured(kChEtaZ));
  EXPECT_EQ(ds.report.Total(DropReason::kNan).count, 1u);
  EXPECT_EQ(ds.segments.size(), 3u);
  EXPECT_NE(ds.report.FullReport().find("absent: rpm"), std::string::npos) << ds.report.FullReport();
}

}  // namespace
}  // namespace beliefdrive::learn
