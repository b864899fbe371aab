// Numeric CSV tables: a header row of column names, then rows of finite numbers.
#pragma once

#include <string>
#include <vector>

namespace beliefdrive::io {

/// A parsed numeric CSV. Column-major storage: columns[c][r].
struct CsvTable {
  std::string source;                      ///< file name, for error messages
  std::vector<std::string> header;         ///< column names, in file order
  std::vector<std::vector<double>> columns;
  std::vector<size_t> line;                ///< 1-based file line of each data row, for messages
  size_t header_line = 0;                  ///< 1-based file line the header was read from
  bool header_commented = false;           ///< the header came from a '#' comment line
  std::string header_text;                 ///< that line as read (trimmed, without the '#')
  bool header_numeric = false;             ///< every header name reads as a number (likely data)

  /// "line 3" or "comment line 3" and the header's text, for messages about missing columns.
  std::string HeaderDescription() const;

  size_t rows() const { return columns.empty() ? 0 : columns.front().size(); }
  /// Index of a column; throws InputError naming the file and the missing column.
  size_t ColumnIndex(const std::string& name) const;
  bool HasColumn(const std::string& name) const;
  const std::vector<double>& Column(const std::string& name) const { return columns[ColumnIndex(name)]; }
};

/// Where the header row is.
enum class CsvHeader {
  /// The first non-comment line, unless that line is all numbers and the last comment line before
  /// it has as many fields, none of them a number (numpy.savetxt's `# time(s),x(m),...`): then
  /// that comment line. The default.
  kAuto,
  kFirstRow,   ///< always the first non-comment line
  kCommented,  ///< always the last '#' comment line before the first non-comment line
};

/// Options of ReadCsv/ParseCsv. The defaults give the strict behaviour documented below; every
/// option only relaxes it (a backward-compatible addition used by the driving-log loader).
struct CsvOptions {
  /// Field separator (',' by default; e.g. ';' or '\t' for other tools' exports).
  char delimiter = ',';
  /// When true, a field reading "nan"/"NaN"/"-nan", "inf"/"-inf" (any case) or an empty field is
  /// stored as a quiet NaN instead of being rejected; the caller decides what a missing value means.
  bool missing_as_nan = false;
  /// When non-empty, only these columns are parsed and stored (in file order; names absent from the
  /// header are ignored, check CsvTable::HasColumn). Fields of the other columns are not validated,
  /// so e.g. text columns of a foreign log do not stop it loading. Every row must still have as
  /// many fields as the header.
  std::vector<std::string> columns;
  CsvHeader header = CsvHeader::kAuto;
};

/// Reads a CSV file. Empty lines and lines starting with '#' are skipped (a commented header is
/// read as CsvOptions::header says).
/// @throws InputError (file, "row N" / "row N, column NAME") for an unreadable file, an empty file,
///         kCommented without a comment line before the data,
///         duplicate or empty column names, a row with the wrong number of fields, a field that is
///         not a number, or a non-finite value (NaN/Inf). Row numbers are 1-based file lines.
CsvTable ReadCsv(const std::string& path);
/// Same, from text already in memory; `source` names it in errors.
CsvTable ParseCsv(const std::string& text, const std::string& source);
/// Same, with options (CsvOptions{} gives exactly the functions above).
CsvTable ReadCsv(const std::string& path, const CsvOptions& options);
CsvTable ParseCsv(const std::string& text, const std::string& source, const CsvOptions& options);

/// Writes a header and column-major data with the shortest text that reads back to the same double.
/// Writes to `path`.tmp and renames, so a failed write never leaves a partial file behind.
/// @throws std::runtime_error if the file cannot be written or the columns differ in length.
void WriteCsv(const std::string& path, const std::vector<std::string>& header,
              const std::vector<std::vector<double>>& columns);

}  // namespace beliefdrive::io
