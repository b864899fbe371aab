#include "beliefdrive/io/csv.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <set>
#include <sstream>
#include <system_error>

#include <fmt/format.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/error.h"

namespace beliefdrive::io {
namespace {

// White space trimmed around lines and fields; never the delimiter itself (a tab-separated row
// keeps its empty leading/trailing fields).
std::string Trim(const std::string& s, char delimiter) {
  const char* blanks = delimiter == '\t' ? " \r" : " \t\r";
  const auto b = s.find_first_not_of(blanks);
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(blanks);
  return s.substr(b, e - b + 1);
}

std::vector<std::string> SplitFields(const std::string& line, char delimiter) {
  std::vector<std::string> out;
  std::string field;
  std::istringstream ss(line);
  while (std::getline(ss, field, delimiter)) out.push_back(Trim(field, delimiter));
  if (!line.empty() && line.back() == delimiter) out.emplace_back();
  return out;
}

bool IsMissingText(const std::string& f) {
  if (f.empty()) return true;
  std::string lower;
  for (char ch : f) lower += static_cast<char>(ch >= 'A' && ch <= 'Z' ? ch - 'A' + 'a' : ch);
  return lower == "nan" || lower == "-nan" || lower == "+nan" || lower == "inf" || lower == "-inf" ||
         lower == "+inf" || lower == "infinity" || lower == "-infinity";
}

bool IsNumberText(const std::string& f) {
  double v = 0.0;
  const char* end = f.data() + f.size();
  const auto res = std::from_chars(f.data(), end, v);
  return res.ec == std::errc() && res.ptr == end;
}

// numpy.savetxt and similar tools write the header as a comment: a numeric first row after a
// comment line of as many non-numeric names is data, and the comment is the header.
bool LooksLikeCommentedHeader(const std::vector<std::string>& comment_fields, const std::vector<std::string>& row) {
  if (comment_fields.size() != row.size() || row.empty()) return false;
  bool any_number = false;
  for (const auto& f : row) {
    if (IsNumberText(f)) any_number = true;
    else if (!IsMissingText(f)) return false;
  }
  if (!any_number) return false;
  for (const auto& f : comment_fields)
    if (f.empty() || IsNumberText(f)) return false;
  return true;
}

}  // namespace

std::string CsvTable::HeaderDescription() const {
  std::string text = header_text.size() > 80 ? header_text.substr(0, 77) + "..." : header_text;
  std::string out = fmt::format("header read from {}line {}: '{}'", header_commented ? "comment " : "", header_line, text);
  if (header_numeric)
    out += "; that row is numbers: if the file's header is a '#' comment line, set `csv: {header: commented}` in "
           "the column mapping";
  return out;
}

size_t CsvTable::ColumnIndex(const std::string& name) const {
  for (size_t i = 0; i < header.size(); ++i)
    if (header[i] == name) return i;
  throw InputError(source, "header", fmt::format("missing column '{}' ({})", name, HeaderDescription()));
}

bool CsvTable::HasColumn(const std::string& name) const {
  for (const auto& h : header)
    if (h == name) return true;
  return false;
}

CsvTable ParseCsv(const std::string& text, const std::string& source) { return ParseCsv(text, source, CsvOptions{}); }

CsvTable ParseCsv(const std::string& text, const std::string& source, const CsvOptions& options) {
  const char delimiter = options.delimiter;
  CsvTable t;
  std::vector<size_t> field_of;  // file field index of each stored column
  size_t header_fields = 0;
  t.source = source;
  std::istringstream in(text);
  std::string line;
  size_t line_no = 0;
  bool have_header = false;
  std::string last_comment;  // the last '#' line before the header, without the '#'
  size_t last_comment_line = 0;
  while (std::getline(in, line)) {
    ++line_no;
    const std::string trimmed = Trim(line, delimiter);
    if (trimmed.empty()) continue;
    if (trimmed[0] == '#') {
      if (!have_header) {
        last_comment = Trim(trimmed.substr(1), delimiter);
        last_comment_line = line_no;
      }
      continue;
    }
    auto fields = SplitFields(trimmed, delimiter);
    if (!have_header) {
      bool from_comment = options.header == CsvHeader::kCommented;
      if (from_comment && last_comment_line == 0)
        throw InputError(source, fmt::format("row {}", line_no),
                         "the header is set to be a comment line (csv header: commented), but no '#' line "
                         "precedes the first row");
      if (options.header == CsvHeader::kAuto && last_comment_line != 0)
        from_comment = LooksLikeCommentedHeader(SplitFields(last_comment, delimiter), fields);
      const auto data_fields = fields;
      const size_t data_line = line_no;
      if (from_comment) {
        fields = SplitFields(last_comment, delimiter);
        line_no = last_comment_line;
        t.header_text = last_comment;
      } else {
        t.header_text = trimmed;
      }
      t.header_line = line_no;
      t.header_commented = from_comment;
      t.header_numeric = true;
      for (const auto& f : fields) t.header_numeric = t.header_numeric && IsNumberText(f);
      std::set<std::string> seen;
      for (const auto& f : fields) {
        if (f.empty())
          throw InputError(source, fmt::format("row {}", line_no), "empty column name in header (" + t.HeaderDescription() + ")");
        if (!seen.insert(f).second)
          throw InputError(source, fmt::format("row {}", line_no),
                           fmt::format("duplicate column '{}' ({})", f, t.HeaderDescription()));
      }
      header_fields = fields.size();
      for (size_t c = 0; c < fields.size(); ++c) {
        bool keep = options.columns.empty();
        for (const auto& want : options.columns) keep = keep || want == fields[c];
        if (!keep) continue;
        t.header.push_back(fields[c]);
        field_of.push_back(c);
      }
      t.columns.assign(t.header.size(), {});
      have_header = true;
      line_no = data_line;
      if (!from_comment) continue;
      fields = data_fields;  // the first row is data
    }
    if (fields.size() != header_fields)
      throw InputError(source, fmt::format("row {}", line_no),
                       fmt::format("expected {} fields, found {}", header_fields, fields.size()));
    for (size_t c = 0; c < t.header.size(); ++c) {
      const std::string& f = fields[field_of[c]];
      if (options.missing_as_nan && IsMissingText(f)) {
        t.columns[c].push_back(std::numeric_limits<double>::quiet_NaN());
        continue;
      }
      double v = 0.0;
      const char* end = f.data() + f.size();
      const auto res = std::from_chars(f.data(), end, v);
      const bool is_nan_text = f == "nan" || f == "NaN" || f == "NAN" || f == "-nan";
      if (is_nan_text || (res.ec == std::errc() && res.ptr == end && !std::isfinite(v))) {
        if (options.missing_as_nan) {
          t.columns[c].push_back(std::numeric_limits<double>::quiet_NaN());
          continue;
        }
        throw InputError(source, fmt::format("row {}, column {}", line_no, t.header[c]),
                         fmt::format("non-finite value '{}'", f));
      }
      if (res.ec != std::errc() || res.ptr != end)
        throw InputError(source, fmt::format("row {}, column {}", line_no, t.header[c]),
                         fmt::format("'{}' is not a number", f));
      t.columns[c].push_back(v);
    }
    t.line.push_back(line_no);
  }
  if (!have_header) throw InputError(source, "", "empty file: no header row");
  return t;
}

CsvTable ReadCsv(const std::string& path) { return ReadCsv(path, CsvOptions{}); }

CsvTable ReadCsv(const std::string& path, const CsvOptions& options) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw InputError(path, "", "cannot open file");
  std::ostringstream ss;
  ss << f.rdbuf();
  return ParseCsv(ss.str(), path, options);
}

void WriteCsv(const std::string& path, const std::vector<std::string>& header,
              const std::vector<std::vector<double>>& columns) {
  if (header.size() != columns.size())
    throw std::runtime_error(fmt::format("{}: {} header names for {} columns", path, header.size(), columns.size()));
  const size_t rows = columns.empty() ? 0 : columns.front().size();
  for (size_t c = 0; c < columns.size(); ++c)
    if (columns[c].size() != rows)
      throw std::runtime_error(fmt::format("{}: column '{}' has {} rows, expected {}", path, header[c],
                                           columns[c].size(), rows));
  std::string text;
  for (size_t c = 0; c < header.size(); ++c) text += (c ? "," : "") + header[c];
  text += '\n';
  for (size_t r = 0; r < rows; ++r) {
    for (size_t c = 0; c < columns.size(); ++c) text += fmt::format("{}{}", c ? "," : "", columns[c][r]);
    text += '\n';
  }
  WriteFileAtomically(path, text);
}

}  // namespace beliefdrive::io
