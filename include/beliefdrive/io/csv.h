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

  size_t rows() const { return columns.empty() ? 0 : columns.front().size(); }
  /// Index of a column; throws InputError naming the file and the missing column.
  size_t ColumnIndex(const std::string& name) const;
  bool HasColumn(const std::string& name) const;
  const std::vector<double>& Column(const std::string& name) const { return columns[ColumnIndex(name)]; }
};

/// Reads a CSV file. Empty lines and lines starting with '#' are skipped.
/// @throws InputError (file, "row N" / "row N, column NAME") for an unreadable file, an empty file,
///         duplicate or empty column names, a row with the wrong number of fields, a field that is
///         not a number, or a non-finite value (NaN/Inf). Row numbers are 1-based file lines.
CsvTable ReadCsv(const std::string& path);
/// Same, from text already in memory; `source` names it in errors.
CsvTable ParseCsv(const std::string& text, const std::string& source);

/// Writes a header and column-major data with the shortest text that reads back to the same double.
/// Writes to `path`.tmp and renames, so a failed write never leaves a partial file behind.
/// @throws std::runtime_error if the file cannot be written or the columns differ in length.
void WriteCsv(const std::string& path, const std::vector<std::string>& header,
              const std::vector<std::vector<double>>& columns);

}  // namespace beliefdrive::io
