#include "beliefdrive/learn_data/dataset.h"

#include "beliefdrive/math/hash.h"

#include <algorithm>
#include <bitset>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <numbers>
#include <set>
#include <sstream>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/io/csv.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/io/yaml.h"

namespace beliefdrive::learn {
namespace {

namespace fs = std::filesystem;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kTwoPi = 2.0 * std::numbers::pi;

std::string ReadText(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw io::InputError(path, "", "cannot open file");
  std::ostringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

std::string Trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r");
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(" \t\r");
  return s.substr(b, e - b + 1);
}

std::vector<std::string> Split(const std::string& line, char delimiter) {
  std::vector<std::string> out;
  std::string field;
  std::istringstream ss(line);
  while (std::getline(ss, field, delimiter)) out.push_back(Trim(field));
  if (!line.empty() && line.back() == delimiter) out.emplace_back();
  return out;
}

std::string Lower(std::string s) {
  for (char& ch : s)
    if (ch >= 'A' && ch <= 'Z') ch = static_cast<char>(ch - 'A' + 'a');
  return s;
}

// The '# units:' comment of the simulator format: units by column name, and its line.
struct UnitsLine {
  std::vector<std::pair<std::string, std::string>> unit_of;  // (column, unit)
  size_t line = 0;
};

std::optional<UnitsLine> ReadUnitsLine(const std::string& text, const std::string& source, char delimiter) {
  std::istringstream in(text);
  std::string raw;
  size_t line_no = 0;
  std::optional<std::pair<std::vector<std::string>, size_t>> units;
  while (std::getline(in, raw)) {
    ++line_no;
    const std::string line = Trim(raw);
    if (line.empty()) continue;
    if (line[0] == '#') {
      const std::string body = Trim(line.substr(1));
      if (body.rfind("units:", 0) == 0) units = std::make_pair(Split(Trim(body.substr(6)), delimiter), line_no);
      continue;
    }
    if (!units) return std::nullopt;
    const std::vector<std::string> header = Split(line, delimiter);
    if (units->first.size() != header.size())
      throw io::InputError(source, fmt::format("row {}", units->second),
                           fmt::format("'# units:' lists {} units for the {} columns of the header", units->first.size(),
                                       header.size()));
    UnitsLine u;
    u.line = units->second;
    for (size_t c = 0; c < header.size(); ++c) u.unit_of.emplace_back(header[c], units->first[c]);
    return u;
  }
  return std::nullopt;
}

bool SameUnit(const std::string& a, const std::string& b) {
  const auto ua = FindUnit(a), ub = FindUnit(b);
  if (ua && ub) return ua->dimension == ub->dimension && ua->to_si == ub->to_si;
  return Lower(a) == Lower(b);
}

void Unwrap(std::vector<double>& x) {
  double offset = 0.0, prev = kNaN;
  for (double& v : x) {
    if (!std::isfinite(v)) continue;
    if (std::isfinite(prev)) offset -= kTwoPi * std::round((v + offset - prev) / kTwoPi);
    v += offset;
    prev = v;
  }
}

// WGS-84 longitude/latitude [rad] (height 0) -> local ENU east/north [m] about (lat0, lon0) [rad].
void GeodeticToEnu(std::vector<double>& lon, std::vector<double>& lat, double lat0, double lon0) {
  constexpr double a = 6378137.0, f = 1.0 / 298.257223563, e2 = f * (2.0 - f);
  auto ecef = [&](double la, double lo) {
    const double n = a / std::sqrt(1.0 - e2 * std::sin(la) * std::sin(la));
    return std::array<double, 3>{n * std::cos(la) * std::cos(lo), n * std::cos(la) * std::sin(lo),
                                 n * (1.0 - e2) * std::sin(la)};
  };
  const auto p0 = ecef(lat0, lon0);
  const double sl = std::sin(lat0), cl = std::cos(lat0), so = std::sin(lon0), co = std::cos(lon0);
  for (size_t i = 0; i < lon.size(); ++i) {
    if (!std::isfinite(lon[i]) || !std::isfinite(lat[i])) {
      lon[i] = lat[i] = kNaN;
      continue;
    }
    const auto p = ecef(lat[i], lon[i]);
    const double dx = p[0] - p0[0], dy = p[1] - p0[1], dz = p[2] - p0[2];
    lon[i] = -so * dx + co * dy;
    lat[i] = -sl * co * dx - sl * so * dy + cl * dz;
  }
}

// Tolerance of time comparisons at time t [s]: a few ulps, at least 1 ns.
double TimeTolerance(double t) { return 1e-9 + 8.0 * std::numeric_limits<double>::epsilon() * std::abs(t); }

double MedianStep(const std::vector<double>& t) {
  std::vector<double> d;
  for (size_t i = 1; i < t.size(); ++i) {
    const double s = t[i] - t[i - 1];
    if (std::isfinite(s) && s > 0.0) d.push_back(s);
  }
  if (d.empty()) return 0.0;
  std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(d.size() / 2), d.end());
  return d[d.size() / 2];
}

std::vector<double> Derivative(const std::vector<double>& x, double dt) {
  const size_t n = x.size();
  std::vector<double> d(n, 0.0);
  if (n < 2) return d;
  d[0] = (x[1] - x[0]) / dt;
  d[n - 1] = (x[n - 1] - x[n - 2]) / dt;
  for (size_t k = 1; k + 1 < n; ++k) d[k] = (x[k + 1] - x[k - 1]) / (2.0 * dt);
  return d;
}

std::string FormatSeconds(double s) { return fmt::format("{:.3f}", s); }

using math::SplitMix64;

template <class T>
void GatherImpl(const std::vector<Segment>& segments, const std::vector<Window>& windows, size_t first, size_t count,
                int length, const std::vector<ChannelId>& channels, T* out) {
  if (length < 1) throw std::invalid_argument("GatherWindows: length must be >= 1");
  if (first > windows.size() || count > windows.size() - first)
    throw std::invalid_argument(fmt::format("GatherWindows: windows [{}, {}) out of range ({} windows)", first,
                                            first + count, windows.size()));
  const size_t nc = channels.size(), len = static_cast<size_t>(length);
  std::vector<size_t> col(nc);
  size_t cached = std::numeric_limits<size_t>::max();
  for (size_t i = 0; i < count; ++i) {
    const Window& w = windows[first + i];
    if (w.segment >= segments.size())
      throw std::invalid_argument(fmt::format("GatherWindows: window {} names segment {} of {}", first + i, w.segment,
                                              segments.size()));
    const Segment& s = segments[w.segment];
    if (w.start + len > s.rows())
      throw std::invalid_argument(fmt::format("GatherWindows: window {} (rows {}..{}) exceeds segment {} ({} rows)",
                                              first + i, w.start, w.start + len, w.segment, s.rows()));
    if (cached != w.segment) {
      for (size_t j = 0; j < nc; ++j) {
        const int c = s.ColumnOf(channels[j]);
        if (c < 0)
          throw std::invalid_argument(fmt::format("GatherWindows: segment {} of {} has no channel '{}'", w.segment,
                                                  s.source, ChannelName(channels[j])));
        col[j] = static_cast<size_t>(c);
      }
      cached = w.segment;
    }
    const size_t sc = s.channels.size();
    T* dst = out + i * len * nc;
    for (size_t r = 0; r < len; ++r) {
      const double* src = s.data.data() + (w.start + r) * sc;
      for (size_t j = 0; j < nc; ++j) dst[r * nc + j] = static_cast<T>(src[col[j]]);
    }
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Reports

const char* DropReasonName(DropReason r) {
  switch (r) {
    case DropReason::kGap: return "gap";
    case DropReason::kNan: return "nan";
    case DropReason::kNonMonotonicTime: return "non_monotonic_time";
    case DropReason::kTooShort: return "too_short";
    case DropReason::kCount: break;
  }
  return "?";
}

const char* ChannelStatusName(ChannelStatus s) {
  switch (s) {
    case ChannelStatus::kNotLoaded: return "not_loaded";
    case ChannelStatus::kMeasured: return "measured";
    case ChannelStatus::kDerived: return "derived";
    case ChannelStatus::kDefault: return "default";
    case ChannelStatus::kAbsent: return "absent";
  }
  return "?";
}

DropTally DropReport::Total(DropReason r) const {
  DropTally t;
  for (const auto& f : files) {
    const DropTally& x = f.by_reason[static_cast<size_t>(r)];
    t.count += x.count;
    t.rows += x.rows;
    t.seconds += x.seconds;
  }
  return t;
}

double DropReport::InputSeconds() const {
  double s = 0.0;
  for (const auto& f : files) s += f.input_s;
  return s;
}

double DropReport::KeptSeconds() const {
  double s = 0.0;
  for (const auto& f : files) s += f.kept_s;
  return s;
}

void DropReport::Append(const DropReport& other) {
  files.insert(files.end(), other.files.begin(), other.files.end());
  events.insert(events.end(), other.events.begin(), other.events.end());
}

namespace {

std::string TallyText(DropReason r, const DropTally& t) {
  switch (r) {
    case DropReason::kGap: return fmt::format("gap {} ({:.2f} s)", t.count, t.seconds);
    case DropReason::kNan: return fmt::format("nan {} ({} rows, {:.2f} s)", t.count, t.rows, t.seconds);
    case DropReason::kNonMonotonicTime: return fmt::format("non_monotonic_time {} ({} rows)", t.count, t.rows);
    case DropReason::kTooShort: return fmt::format("too_short {} ({} rows, {:.2f} s)", t.count, t.rows, t.seconds);
    case DropReason::kCount: break;
  }
  return "";
}

std::string TalliesText(const std::array<DropTally, kDropReasonCount>& by) {
  std::string out;
  for (size_t r = 0; r < kDropReasonCount; ++r)
    if (by[r].count) out += (out.empty() ? "" : ", ") + TallyText(static_cast<DropReason>(r), by[r]);
  return out.empty() ? "nothing dropped" : "dropped: " + out;
}

}  // namespace

std::string DropReport::BriefReport() const {
  size_t segments = 0;
  std::array<DropTally, kDropReasonCount> by{};
  for (const auto& f : files) segments += f.segments;
  for (size_t r = 0; r < kDropReasonCount; ++r) by[r] = Total(static_cast<DropReason>(r));
  return fmt::format("{} log{}, {:.1f} s read, {:.1f} s kept in {} segment{}; {}", files.size(),
                     files.size() == 1 ? "" : "s", InputSeconds(), KeptSeconds(), segments, segments == 1 ? "" : "s",
                     TalliesText(by));
}

std::string DropReport::FullReport(size_t max_events) const {
  std::string out = BriefReport() + "\n";
  for (const auto& f : files) {
    out += fmt::format("  {}: {} rows, native dt {:.6g} s, {:.2f} s read, {:.2f} s kept in {} segments; {}", f.file,
                       f.input_rows, f.dt_native, f.input_s, f.kept_s, f.segments, TalliesText(f.by_reason));
    if (!f.channels_note.empty()) out += "; channels " + f.channels_note;
    out += "\n";
  }
  if (!events.empty()) out += "events:\n";
  for (size_t i = 0; i < events.size() && i < max_events; ++i) {
    const DropEvent& e = events[i];
    out += fmt::format("  {}:{}: {}: t {}..{} s, {} s, {} rows: {}\n", e.file, e.line, DropReasonName(e.reason),
                       FormatSeconds(e.t_begin), FormatSeconds(e.t_end), FormatSeconds(e.seconds), e.rows, e.detail);
  }
  if (events.size() > max_events) out += fmt::format("  ... and {} more\n", events.size() - max_events);
  return out;
}

// ---------------------------------------------------------------------------------------------
// Logs

Log ParseLog(const std::string& text, const std::string& source, const ColumnMapping& mapping,
             const LoadOptions& options) {
  std::string merror;
  if (!mapping.IsValid(&merror)) throw std::invalid_argument("column mapping " + mapping.source + ": " + merror);
  const std::string mapping_name =
      mapping.name.empty() ? mapping.source : fmt::format("'{}' ({})", mapping.name, mapping.source);

  // Which channels to load: the required ones (each must be mapped or declared absent), the
  // others the mapping mentions when asked, and whatever their derivations need.
  std::array<bool, kChannelCount> want{};
  for (ChannelId c : options.required) {
    if (c < 0 || c >= kChannelCount) throw std::invalid_argument("LoadOptions::required: channel id out of range");
    if (!mapping.Find(c))
      throw io::InputError(source, "",
                           fmt::format("channel '{}' is required but column mapping {} neither maps it to a column nor "
                                       "declares it absent (add `{}: {{column: NAME}}`, or `{}: {{absent: true}}` if "
                                       "the vehicle does not log it)",
                                       ChannelName(c), mapping_name, ChannelName(c), ChannelName(c)));
    want[static_cast<size_t>(c)] = true;
  }
  if (options.load_all_mapped)
    for (size_t i = 0; i < kChannelCount; ++i) want[i] = want[i] || mapping.channels[i].has_value();
  for (bool changed = true; changed;) {
    changed = false;
    auto need = [&](ChannelId c) {
      if (!want[static_cast<size_t>(c)]) want[static_cast<size_t>(c)] = changed = true;
    };
    for (size_t i = 0; i < kChannelCount; ++i) {
      const ChannelSource* s = mapping.Find(static_cast<ChannelId>(i));
      if (!want[i] || !s) continue;
      if (s->kind == SourceKind::kDerivative) need(s->derivative_of);
      if (s->kind == SourceKind::kBodyVelocityFromPosition) {
        need(kChPx);
        need(kChPy);
        need(kChYaw);
      }
    }
    if (mapping.velocity_frame == VelocityFrame::kWorld && (want[kChVx] || want[kChVy])) {
      need(kChVx);
      need(kChVy);
      need(kChYaw);
    }
    if (mapping.position_frame == PositionFrame::kGeodetic && (want[kChPx] || want[kChPy])) {
      need(kChPx);
      need(kChPy);
    }
  }

  io::CsvOptions csv;
  csv.delimiter = mapping.delimiter;
  csv.missing_as_nan = true;
  csv.header = mapping.header;
  if (!mapping.time.sample_rate_hz) csv.columns.push_back(mapping.time.column);
  for (size_t i = 0; i < kChannelCount; ++i)
    if (want[i] && mapping.channels[i] && mapping.channels[i]->kind == SourceKind::kColumn)
      csv.columns.push_back(mapping.channels[i]->column);
  const io::CsvTable table = io::ParseCsv(text, source, csv);

  // The simulator format's '# units:' line must agree with the mapping.
  if (const auto units = ReadUnitsLine(text, source, mapping.delimiter)) {
    auto check = [&](const std::string& column, const std::string& unit, const std::string& what) {
      for (const auto& [name, file_unit] : units->unit_of)
        if (name == column && !SameUnit(file_unit, unit))
          throw io::InputError(source, fmt::format("row {}, column {}", units->line, column),
                               fmt::format("the file's '# units:' line gives '{}', but column mapping {} reads it as "
                                           "'{}' for {}",
                                           file_unit, mapping_name, unit, what));
    };
    if (!mapping.time.sample_rate_hz) check(mapping.time.column, mapping.time.unit, "time");
    for (size_t i = 0; i < kChannelCount; ++i) {
      const auto& s = mapping.channels[i];
      if (want[i] && s && s->kind == SourceKind::kColumn)
        check(s->column, s->unit, fmt::format("channel {}", ChannelTable()[i].name));
    }
  }

  Log log;
  log.source = source;
  log.mapping = mapping;
  log.line = table.line;
  const size_t n = table.rows();
  if (mapping.time.sample_rate_hz) {
    log.t.resize(n);
    for (size_t r = 0; r < n; ++r) log.t[r] = static_cast<double>(r) / *mapping.time.sample_rate_hz;
  } else {
    if (!table.HasColumn(mapping.time.column))
      throw io::InputError(source, "header",
                           fmt::format("missing time column '{}' (time.column of column mapping {}; {})",
                                       mapping.time.column, mapping_name, table.HeaderDescription()));
    // Relative to the first time stamp, subtracted in the file's unit: epoch stamps (e.g. 1.7e15 us)
    // would lose their sub-microsecond digits if converted to seconds first.
    log.t = table.Column(mapping.time.column);
    double raw0 = kNaN;
    for (double v : log.t)
      if (std::isfinite(v)) {
        raw0 = v;
        break;
      }
    if (std::isfinite(raw0)) {
      log.t_start_s = mapping.time.Convert(raw0);
      for (double& v : log.t) v = mapping.time.scale * (v - raw0) * mapping.time.to_seconds;
    }
  }

  for (size_t i = 0; i < kChannelCount; ++i) {
    const auto c = static_cast<ChannelId>(i);
    const ChannelSource* s = mapping.Find(c);
    if (!want[i] || !s) continue;
    switch (s->kind) {
      case SourceKind::kColumn:
        if (table.HasColumn(s->column)) {
          log.columns[i] = table.Column(s->column);
          for (double& v : log.columns[i]) v = s->Convert(v);
          log.status[i] = ChannelStatus::kMeasured;
        } else if (s->optional) {
          log.status[i] = s->default_value ? ChannelStatus::kDefault : ChannelStatus::kAbsent;
        } else {
          throw io::InputError(source, "header",
                               fmt::format("missing column '{}' for channel '{}' (column mapping {}; {}); if the "
                                           "log does not have it, declare the channel `absent: true` in the mapping",
                                           s->column, ChannelName(c), mapping_name, table.HeaderDescription()));
        }
        break;
      case SourceKind::kAbsent:
        log.status[i] = s->default_value ? ChannelStatus::kDefault : ChannelStatus::kAbsent;
        break;
      case SourceKind::kDerivative:
      case SourceKind::kBodyVelocityFromPosition:
        break;  // below, once the sources are known
    }
  }
  auto measured = [&](ChannelId c) { return log.status[static_cast<size_t>(c)] == ChannelStatus::kMeasured; };
  for (size_t i = 0; i < kChannelCount; ++i) {
    const ChannelSource* s = mapping.Find(static_cast<ChannelId>(i));
    if (!want[i] || !s) continue;
    if (s->kind == SourceKind::kDerivative)
      log.status[i] = measured(s->derivative_of) ? ChannelStatus::kDerived : ChannelStatus::kAbsent;
    if (s->kind == SourceKind::kBodyVelocityFromPosition)
      log.status[i] = measured(kChPx) && measured(kChPy) && measured(kChYaw) ? ChannelStatus::kDerived
                                                                             : ChannelStatus::kAbsent;
  }
  if (mapping.velocity_frame == VelocityFrame::kWorld && (measured(kChVx) || measured(kChVy)) && !measured(kChYaw))
    throw io::InputError(source, "header", "frames.velocity: world needs yaw, which the log lacks");

  if (mapping.position_frame == PositionFrame::kGeodetic && measured(kChPx) && measured(kChPy)) {
    auto& lon = log.columns[kChPx];
    auto& lat = log.columns[kChPy];
    std::optional<std::array<double, 2>> origin = mapping.geodetic_origin;
    for (size_t r = 0; r < n && !origin; ++r)
      if (std::isfinite(lat[r]) && std::isfinite(lon[r]))
        origin = std::array<double, 2>{lat[r] * 180.0 / std::numbers::pi, lon[r] * 180.0 / std::numbers::pi};
    if (origin) {
      log.geodetic_origin = origin;
      GeodeticToEnu(lon, lat, (*origin)[0] * std::numbers::pi / 180.0, (*origin)[1] * std::numbers::pi / 180.0);
    }
  }
  for (size_t i = 0; i < kChannelCount; ++i) {
    const ChannelSource* s = mapping.Find(static_cast<ChannelId>(i));
    if (s && s->unwrap && log.status[i] == ChannelStatus::kMeasured) Unwrap(log.columns[i]);
  }
  log.dt_native = MedianStep(log.t);
  return log;
}

Log LoadLog(const std::string& path, const ColumnMapping& mapping, const LoadOptions& options) {
  return ParseLog(ReadText(path), path, mapping, options);
}

// ---------------------------------------------------------------------------------------------
// Resampling

bool ResampleOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (!(dt > 0.0) || !std::isfinite(dt)) return fail("dt must be > 0");
  if (!(max_gap_s > 0.0) || !std::isfinite(max_gap_s)) return fail("max_gap_s must be > 0");
  if (min_rows < 1) return fail("min_rows must be >= 1");
  return true;
}

int Segment::ColumnOf(ChannelId c) const {
  for (size_t j = 0; j < channels.size(); ++j)
    if (channels[j] == c) return static_cast<int>(j);
  return -1;
}

std::vector<double> Segment::Column(ChannelId c) const {
  const int j = ColumnOf(c);
  if (j < 0) throw std::out_of_range(fmt::format("segment of {} has no channel '{}'", source, ChannelName(c)));
  std::vector<double> out(rows());
  for (size_t k = 0; k < out.size(); ++k) out[k] = data[k * channels.size() + static_cast<size_t>(j)];
  return out;
}

ResampleResult Resample(const Log& log, const ResampleOptions& opt) {
  std::string error;
  if (!opt.IsValid(&error)) throw std::invalid_argument("resample options: " + error);
  if (log.dt_native > opt.max_gap_s)
    throw io::InputError(log.source, "",
                         fmt::format("the median time step ({} s) exceeds max_gap_s ({} s), so every step would be a "
                                     "gap; raise max_gap_s above the log's sample period",
                                     log.dt_native, opt.max_gap_s));
  const ColumnMapping& mapping = log.mapping;
  const size_t n = log.rows();
  std::vector<size_t> measured;
  for (size_t i = 0; i < kChannelCount; ++i)
    if (log.status[i] == ChannelStatus::kMeasured) measured.push_back(i);

  ResampleResult result;
  FileTally tally;
  tally.file = log.source;
  tally.input_rows = n;
  tally.dt_native = log.dt_native;
  {
    double first = kNaN, last = kNaN;
    for (double t : log.t)
      if (std::isfinite(t)) {
        if (!std::isfinite(first)) first = t;
        last = t;
      }
    tally.input_s = std::isfinite(first) ? std::max(0.0, last - first) : 0.0;
  }
  {
    std::string absent, defaulted, derived;
    auto add = [](std::string& list, const std::string& item) { list += (list.empty() ? "" : ", ") + item; };
    for (size_t i = 0; i < kChannelCount; ++i) {
      const char* name = ChannelTable()[i].name;
      switch (log.status[i]) {
        case ChannelStatus::kAbsent: add(absent, name); break;
        case ChannelStatus::kDefault: add(defaulted, fmt::format("{}={}", name, *mapping.Find(static_cast<ChannelId>(i))->default_value)); break;
        case ChannelStatus::kDerived: add(derived, name); break;
        default: break;
      }
    }
    std::string note;
    if (!absent.empty()) note += "absent: " + absent;
    if (!defaulted.empty()) note += (note.empty() ? "" : "; ") + std::string("default: ") + defaulted;
    if (!derived.empty()) note += (note.empty() ? "" : "; ") + std::string("derived: ") + derived;
    tally.channels_note = note;
  }
  auto record = [&](DropReason reason, double t_begin, double t_end, double seconds, size_t rows, size_t line,
                    std::string detail) {
    DropTally& x = tally.by_reason[static_cast<size_t>(reason)];
    x.count += 1;
    x.rows += rows;
    x.seconds += seconds;
    result.report.events.push_back({log.source, reason, t_begin, t_end, seconds, rows, line, std::move(detail)});
  };
  auto line_of = [&](size_t r) { return r < log.line.size() ? log.line[r] : 0; };

  auto valid = [&](size_t r) {
    if (!std::isfinite(log.t[r])) return false;
    for (size_t c : measured)
      if (!std::isfinite(log.columns[c][r])) return false;
    return true;
  };

  // 1. Runs of rows.
  std::vector<std::vector<size_t>> runs;
  std::vector<size_t> cur;
  double last_t = 0.0;                 // time of the last row of `cur`
  std::optional<double> last_good_t;   // time of the last valid row kept anywhere
  struct NanRun {
    size_t first = 0, rows = 0;
    double first_t = kNaN, last_t = kNaN;
    std::bitset<kChannelCount + 1> what;  // channels with NaN; bit kChannelCount: time
  };
  std::optional<NanRun> nan;
  auto close_run = [&] {
    if (!cur.empty()) runs.push_back(std::move(cur));
    cur.clear();
  };
  auto nan_detail = [&](const NanRun& r) {
    std::string names;
    if (r.what[kChannelCount]) names = mapping.time.column.empty() ? "t" : mapping.time.column;
    for (size_t c = 0; c < kChannelCount; ++c)
      if (r.what[c]) names += (names.empty() ? "" : ", ") + std::string(ChannelTable()[c].name);
    return fmt::format("missing/non-finite {} in lines {}..{}", names, line_of(r.first), line_of(r.first + r.rows - 1));
  };
  auto start_run = [&](size_t r) {
    cur.push_back(r);
    last_t = log.t[r];
    last_good_t = log.t[r];
  };
  for (size_t r = 0; r < n; ++r) {
    if (!valid(r)) {
      if (!nan) {
        close_run();
        nan = NanRun{};
        nan->first = r;
      }
      nan->rows += 1;
      if (std::isfinite(log.t[r])) {
        if (!std::isfinite(nan->first_t)) nan->first_t = log.t[r];
        nan->last_t = log.t[r];
      } else {
        nan->what.set(kChannelCount);
      }
      for (size_t c : measured)
        if (!std::isfinite(log.columns[c][r])) nan->what.set(c);
      continue;
    }
    const double t = log.t[r];
    if (nan) {
      const double begin = last_good_t ? *last_good_t : (std::isfinite(nan->first_t) ? nan->first_t : t);
      record(DropReason::kNan, begin, t, std::max(0.0, t - begin), nan->rows, line_of(nan->first), nan_detail(*nan));
      nan.reset();
      start_run(r);
      continue;
    }
    if (cur.empty()) {
      start_run(r);
      continue;
    }
    const double step = t - last_t;
    if (!(step > 0.0)) {
      size_t next = r + 1;
      while (next < n && !valid(next)) ++next;
      const bool returns = next < n && log.t[next] > last_t;
      if (last_t - t > opt.max_gap_s && !returns) {
        record(DropReason::kNonMonotonicTime, last_t, t, 0.0, 0, line_of(r),
               fmt::format("time goes back from {} to {} s and stays: a new segment starts", last_t, t));
        close_run();
        start_run(r);
      } else {
        record(DropReason::kNonMonotonicTime, t, last_t, 0.0, 1, line_of(r),
               fmt::format("time {} s does not exceed the previous row's {} s: row dropped", t, last_t));
      }
      continue;
    }
    if (step > opt.max_gap_s) {
      record(DropReason::kGap, last_t, t, step, 0, line_of(r),
             fmt::format("no data for {} s (> max_gap_s {} s) between lines {} and {}", FormatSeconds(step),
                         opt.max_gap_s, line_of(cur.back()), line_of(r)));
      close_run();
      start_run(r);
      continue;
    }
    cur.push_back(r);
    last_t = t;
    last_good_t = t;
  }
  if (nan) {
    const double begin = last_good_t ? *last_good_t : nan->first_t;
    const double end = std::isfinite(nan->last_t) ? nan->last_t : begin;
    const double seconds = std::isfinite(begin) && std::isfinite(end) ? std::max(0.0, end - begin) : 0.0;
    record(DropReason::kNan, std::isfinite(begin) ? begin : 0.0, std::isfinite(end) ? end : 0.0, seconds, nan->rows,
           line_of(nan->first), nan_detail(*nan));
  }
  close_run();
  if (n == 0) record(DropReason::kTooShort, 0.0, 0.0, 0.0, 0, 0, "the log has no data rows");

  // 2. Each run onto its grid, then derived channels and defaults.
  std::vector<ChannelId> present;
  for (size_t i = 0; i < kChannelCount; ++i)
    if (log.Has(static_cast<ChannelId>(i))) present.push_back(static_cast<ChannelId>(i));
  const double dt = opt.dt;
  for (const auto& run : runs) {
    const double t0 = log.t[run.front()], t1 = log.t[run.back()];
    const double span = t1 - t0;
    const double tol = TimeTolerance(std::max(std::abs(t0), std::abs(t1)));
    const size_t rows = static_cast<size_t>(std::floor((span + tol) / dt)) + 1;
    if (rows < opt.min_rows) {
      record(DropReason::kTooShort, t0, t1, span, run.size(), line_of(run.front()),
             fmt::format("segment of {} s ({} rows at dt {} s) is shorter than {} rows", FormatSeconds(span), rows, dt,
                         opt.min_rows));
      continue;
    }
    std::array<std::vector<double>, kChannelCount> col;
    // Linear / previous / nearest interpolation of the measured channels.
    for (size_t c : measured) {
      const auto& x = log.columns[c];
      const Interpolation how = mapping.Find(static_cast<ChannelId>(c))->interpolation;
      auto& y = col[c];
      y.resize(rows);
      size_t j = 0;  // index into run: t[run[j]] <= tg
      for (size_t k = 0; k < rows; ++k) {
        const double tg = t0 + static_cast<double>(k) * dt;
        while (j + 1 < run.size() && log.t[run[j + 1]] <= tg + tol) ++j;
        const double ta = log.t[run[j]];
        if (j + 1 == run.size() || std::abs(tg - ta) <= tol) {
          y[k] = x[run[j]];
          continue;
        }
        const double tb = log.t[run[j + 1]];
        const double w = (tg - ta) / (tb - ta);
        const double xa = x[run[j]], xb = x[run[j + 1]];
        switch (how) {
          case Interpolation::kLinear: y[k] = xa + w * (xb - xa); break;
          case Interpolation::kPrevious: y[k] = xa; break;
          case Interpolation::kNearest: y[k] = w <= 0.5 ? xa : xb; break;
        }
      }
    }
    if (mapping.velocity_frame == VelocityFrame::kWorld && !col[kChVx].empty() && !col[kChVy].empty()) {
      for (size_t k = 0; k < rows; ++k) {
        const double ve = col[kChVx][k], vn = col[kChVy][k], cy = std::cos(col[kChYaw][k]), sy = std::sin(col[kChYaw][k]);
        col[kChVx][k] = cy * ve + sy * vn;
        col[kChVy][k] = -sy * ve + cy * vn;
      }
    }
    for (size_t i = 0; i < kChannelCount; ++i) {
      if (log.status[i] != ChannelStatus::kDerived) continue;
      const ChannelSource* s = mapping.Find(static_cast<ChannelId>(i));
      if (s->kind == SourceKind::kDerivative) col[i] = Derivative(col[static_cast<size_t>(s->derivative_of)], dt);
    }
    const bool vx_pos = log.status[kChVx] == ChannelStatus::kDerived &&
                        mapping.Find(kChVx)->kind == SourceKind::kBodyVelocityFromPosition;
    const bool vy_pos = log.status[kChVy] == ChannelStatus::kDerived &&
                        mapping.Find(kChVy)->kind == SourceKind::kBodyVelocityFromPosition;
    if (vx_pos || vy_pos) {
      const auto dx = Derivative(col[kChPx], dt), dy = Derivative(col[kChPy], dt);
      if (vx_pos) col[kChVx].resize(rows);
      if (vy_pos) col[kChVy].resize(rows);
      for (size_t k = 0; k < rows; ++k) {
        const double cy = std::cos(col[kChYaw][k]), sy = std::sin(col[kChYaw][k]);
        if (vx_pos) col[kChVx][k] = cy * dx[k] + sy * dy[k];
        if (vy_pos) col[kChVy][k] = -sy * dx[k] + cy * dy[k];
      }
    }
    for (size_t i = 0; i < kChannelCount; ++i)
      if (log.status[i] == ChannelStatus::kDefault)
        col[i].assign(rows, *mapping.Find(static_cast<ChannelId>(i))->default_value);

    Segment seg;
    seg.source = log.source;
    seg.index_in_log = result.segments.size();
    seg.t0 = t0;
    seg.dt = dt;
    seg.line_begin = line_of(run.front());
    seg.line_end = line_of(run.back());
    seg.channels = present;
    const size_t nc = present.size();
    seg.data.resize(rows * nc);
    for (size_t j = 0; j < nc; ++j) {
      const auto& y = col[static_cast<size_t>(present[j])];
      for (size_t k = 0; k < rows; ++k) seg.data[k * nc + j] = y[k];
    }
    tally.kept_s += span;
    tally.segments += 1;
    result.segments.push_back(std::move(seg));
  }
  result.report.files.push_back(std::move(tally));
  return result;
}

// ---------------------------------------------------------------------------------------------
// Trajectories

bool TrajectoryOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (history_steps < 0) return fail("history_steps must be >= 0");
  if (horizon_steps < 1) return fail("horizon_steps must be >= 1");
  if (stride_steps < 1) return fail("stride_steps must be >= 1");
  for (ChannelId c : channels)
    if (c < 0 || c >= kChannelCount) return fail("channel id out of range");
  return true;
}

std::vector<Window> TrajectoryWindows(const std::vector<Segment>& segments, const TrajectoryOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("trajectory options: " + error);
  const size_t len = static_cast<size_t>(options.length()), stride = static_cast<size_t>(options.stride_steps);
  std::vector<Window> out;
  for (size_t s = 0; s < segments.size(); ++s)
    for (size_t start = 0; start + len <= segments[s].rows(); start += stride) out.push_back({s, start});
  return out;
}

int Trajectories::ColumnOf(ChannelId c) const {
  for (size_t j = 0; j < channels.size(); ++j)
    if (channels[j] == c) return static_cast<int>(j);
  return -1;
}

Trajectories CutTrajectories(const std::vector<Segment>& segments, const TrajectoryOptions& options) {
  Trajectories tr;
  tr.windows = TrajectoryWindows(segments, options);
  tr.history_steps = options.history_steps;
  tr.horizon_steps = options.horizon_steps;
  tr.length = options.length();
  tr.dt = segments.empty() ? 0.0 : segments.front().dt;
  tr.channels = options.channels;
  if (tr.channels.empty() && !segments.empty()) {
    for (ChannelId c : segments.front().channels) {
      bool everywhere = true;
      for (const auto& s : segments) everywhere = everywhere && s.Has(c);
      if (everywhere) tr.channels.push_back(c);
    }
  }
  for (const auto& s : segments) {
    if (s.dt != tr.dt)
      throw std::invalid_argument(fmt::format("CutTrajectories: segments of {} ({} s) and {} s differ in dt", s.source,
                                              s.dt, tr.dt));
    if (s.rows() < static_cast<size_t>(tr.length)) continue;
    for (ChannelId c : tr.channels)
      if (!s.Has(c))
        throw io::InputError(s.source, fmt::format("segment {}", s.index_in_log),
                             fmt::format("channel '{}' requested for the trajectories is not in the log", ChannelName(c)));
  }
  tr.data.resize(tr.windows.size() * static_cast<size_t>(tr.length) * tr.channels.size());
  GatherImpl(segments, tr.windows, 0, tr.windows.size(), tr.length, tr.channels, tr.data.data());
  return tr;
}

void GatherWindows(const std::vector<Segment>& segments, const std::vector<Window>& windows, size_t first, size_t count,
                   int length, const std::vector<ChannelId>& channels, double* out) {
  GatherImpl(segments, windows, first, count, length, channels, out);
}

void GatherWindows(const std::vector<Segment>& segments, const std::vector<Window>& windows, size_t first, size_t count,
                   int length, const std::vector<ChannelId>& channels, float* out) {
  GatherImpl(segments, windows, first, count, length, channels, out);
}

// ---------------------------------------------------------------------------------------------
// Split

EpisodeSplit SplitByEpisode(const std::vector<std::string>& episodes, double validation_fraction, uint64_t seed) {
  if (!(validation_fraction >= 0.0 && validation_fraction <= 1.0))
    throw std::invalid_argument(fmt::format("validation fraction {} is not in [0, 1]", validation_fraction));
  const size_t n = episodes.size();
  struct Key {
    uint64_t hash;
    std::string name;
    size_t index;
  };
  std::vector<Key> keys;
  for (size_t i = 0; i < n; ++i)
    keys.push_back({SplitMix64(seed ^ math::Fnv1a64(fs::path(episodes[i]).filename().string())), episodes[i], i});
  std::sort(keys.begin(), keys.end(), [](const Key& a, const Key& b) {
    if (a.hash != b.hash) return a.hash < b.hash;
    if (a.name != b.name) return a.name < b.name;
    return a.index < b.index;
  });
  auto n_val = static_cast<size_t>(std::llround(validation_fraction * static_cast<double>(n)));
  if (validation_fraction > 0.0 && validation_fraction < 1.0 && n >= 2) n_val = std::clamp<size_t>(n_val, 1, n - 1);
  EpisodeSplit split;
  for (size_t k = 0; k < n; ++k) (k < n_val ? split.validation : split.train).push_back(keys[k].index);
  std::sort(split.train.begin(), split.train.end());
  std::sort(split.validation.begin(), split.validation.end());
  return split;
}

// ---------------------------------------------------------------------------------------------
// Datasets

bool DatasetOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (!(dt > 0.0) || !std::isfinite(dt)) return fail("dt must be > 0");
  if (!(horizon_s > 0.0) || !std::isfinite(horizon_s)) return fail("horizon_s must be > 0");
  if (!(history_s >= 0.0) || !std::isfinite(history_s)) return fail("history_s must be >= 0");
  auto multiple = [&](double s) { return std::abs(s / dt - std::round(s / dt)) < 1e-6; };
  if (!multiple(horizon_s)) return fail(fmt::format("horizon_s ({}) must be a multiple of dt ({})", horizon_s, dt));
  if (!multiple(history_s)) return fail(fmt::format("history_s ({}) must be a multiple of dt ({})", history_s, dt));
  if (HorizonSteps() < 1) return fail("horizon_s must be at least one step");
  if (!(max_gap_s > 0.0) || !std::isfinite(max_gap_s)) return fail("max_gap_s must be > 0");
  if (stride_steps < 1) return fail("stride_steps must be >= 1");
  return true;
}

int DatasetOptions::HorizonSteps() const { return static_cast<int>(std::lround(horizon_s / dt)); }
int DatasetOptions::HistorySteps() const { return static_cast<int>(std::lround(history_s / dt)); }

ResampleOptions DatasetOptions::Resampling() const {
  ResampleOptions r;
  r.dt = dt;
  r.max_gap_s = max_gap_s;
  r.min_rows = static_cast<size_t>(Trajectory().length());
  return r;
}

TrajectoryOptions DatasetOptions::Trajectory() const {
  TrajectoryOptions t;
  t.history_steps = HistorySteps();
  t.horizon_steps = HorizonSteps();
  t.stride_steps = stride_steps;
  return t;
}

bool Dataset::Has(ChannelId c) const {
  if (logs.empty()) return false;
  return std::all_of(logs.begin(), logs.end(), [c](const LogInfo& l) { return l.Has(c); });
}

bool Dataset::Measured(ChannelId c) const {
  if (logs.empty()) return false;
  for (const auto& l : logs) {
    const ChannelStatus s = l.status[static_cast<size_t>(c)];
    if (s != ChannelStatus::kMeasured && s != ChannelStatus::kDerived) return false;
  }
  return true;
}

Dataset Dataset::Subset(const std::vector<size_t>& log_indices) const {
  Dataset out;
  out.mapping = mapping;
  out.options = options;
  for (size_t k = 0; k < log_indices.size(); ++k) {
    const size_t i = log_indices[k];
    if (i >= logs.size()) throw std::out_of_range(fmt::format("Dataset::Subset: log {} of {}", i, logs.size()));
    out.logs.push_back(logs[i]);
    for (const auto& s : segments)
      if (s.log_index == i) {
        out.segments.push_back(s);
        out.segments.back().log_index = k;
      }
    for (const auto& f : report.files)
      if (f.file == logs[i].source) out.report.files.push_back(f);
    for (const auto& e : report.events)
      if (e.file == logs[i].source) out.report.events.push_back(e);
  }
  return out;
}

std::pair<Dataset, Dataset> Dataset::Split(double validation_fraction, uint64_t seed) const {
  std::vector<std::string> names;
  for (const auto& l : logs) names.push_back(l.source);
  const EpisodeSplit s = SplitByEpisode(names, validation_fraction, seed);
  return {Subset(s.train), Subset(s.validation)};
}

Trajectories Dataset::Cut(const std::vector<ChannelId>& channels) const {
  TrajectoryOptions t = options.Trajectory();
  t.channels = channels;
  return CutTrajectories(segments, t);
}

std::vector<std::string> ListLogFiles(const std::vector<std::string>& paths) {
  std::vector<std::string> out;
  std::set<std::string> seen;
  auto add = [&](const fs::path& p) {
    std::error_code ec;
    const fs::path key = fs::weakly_canonical(p, ec);
    if (seen.insert(ec ? p.lexically_normal().string() : key.string()).second) out.push_back(p.string());
  };
  for (const auto& path : paths) {
    std::error_code ec;
    const fs::file_status st = fs::status(path, ec);
    if (ec || !fs::exists(st)) throw io::InputError(path, "", "no such file or directory");
    if (!fs::is_directory(st)) {
      add(path);
      continue;
    }
    const fs::path dir(path);
    const fs::path index = dir / "dataset.yaml";
    bool listed = false;
    if (fs::exists(index)) {
      // The index lists the episode logs; its other keys (worlds, seeds, ...) are not read here.
      io::YamlNode root = io::LoadYamlFile(index.string());
      if (root.IsMap() && root.Map().Contains("episodes")) {
        listed = true;
        for (const io::YamlNode& episode : root.Map().Required("episodes").Sequence()) {
          const io::YamlNode file = episode.Map().Required("file");
          const fs::path p = dir / file.String();
          if (!fs::is_regular_file(p)) file.Fail(fmt::format("listed episode log '{}' does not exist", p.string()));
          add(p);
        }
      }
    }
    if (!listed) {
      std::vector<fs::path> csvs;
      for (const auto& e : fs::directory_iterator(dir))
        if (e.is_regular_file() && e.path().extension() == ".csv") csvs.push_back(e.path());
      std::sort(csvs.begin(), csvs.end());
      for (const auto& p : csvs) add(p);
      if (csvs.empty()) throw io::InputError(path, "", "no *.csv logs in the directory");
    }
  }
  return out;
}

Dataset LoadDataset(const std::vector<std::string>& paths, const ColumnMapping& mapping, const DatasetOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("dataset options: " + error);
  Dataset ds;
  ds.mapping = mapping;
  ds.options = options;
  const ResampleOptions resampling = options.Resampling();
  for (const auto& file : ListLogFiles(paths)) {
    const Log log = LoadLog(file, mapping, options.load);
    ResampleResult r = Resample(log, resampling);
    const size_t index = ds.logs.size();
    ds.logs.push_back({log.source, log.rows(), log.dt_native, log.status});
    for (auto& s : r.segments) {
      s.log_index = index;
      ds.segments.push_back(std::move(s));
    }
    ds.report.Append(r.report);
  }
  return ds;
}

}  // namespace beliefdrive::learn
