#include "beliefdrive/io/csv.h"

#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"

namespace beliefdrive::io {
namespace {

TEST(Csv, ParsesHeaderAndRowsSkippingCommentsAndBlankLines) {
  const CsvTable t = ParseCsv("# comment\nt, a,b\n0,1.5,-2\n\n0.02,3e2,4\n", "x.csv");
  ASSERT_EQ(t.header.size(), 3u);
  EXPECT_EQ(t.header[1], "a");
  ASSERT_EQ(t.rows(), 2u);
  EXPECT_DOUBLE_EQ(t.Column("a")[1], 300.0);
  EXPECT_DOUBLE_EQ(t.Column("b")[0], -2.0);
  EXPECT_TRUE(t.HasColumn("t"));
  EXPECT_FALSE(t.HasColumn("z"));
}

void ExpectError(const std::string& text, const std::string& needle) {
  try {
    ParseCsv(text, "in.csv");
    FAIL() << "accepted: " << text;
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("in.csv"), std::string::npos) << m;
    EXPECT_NE(m.find(needle), std::string::npos) << m;
  }
}

TEST(Csv, RejectsBadInputNamingRowAndColumn) {
  ExpectError("", "empty file");
  ExpectError("a,a\n1,2\n", "duplicate column 'a'");
  ExpectError("a,,b\n", "empty column name");
  ExpectError("a,b\n1,2\n3\n", "row 3");
  ExpectError("a,b\n1,nan\n", "row 2, column b");
  ExpectError("a,b\n1,inf\n", "non-finite");
  ExpectError("a,b\n1,x2\n", "'x2' is not a number");
  ExpectError("a,b\n1,2,\n", "expected 2 fields");
  const CsvTable t = ParseCsv("a\n1\n", "in.csv");
  EXPECT_THROW(t.ColumnIndex("b"), InputError);
}

// numpy.savetxt(..., header="time(s),x(m)") writes "# time(s),x(m)" and then numbers.
TEST(Csv, ReadsACommentedHeaderAsNumpySavetxtWritesIt) {
  const std::string text = "# log of run 4\n# time(s),x(m)\n0.0,1.5\n0.04,2.5\n";
  const CsvTable t = ParseCsv(text, "np.csv");
  ASSERT_EQ(t.header, (std::vector<std::string>{"time(s)", "x(m)"}));
  ASSERT_EQ(t.rows(), 2u);  // the first numeric row is data, not the header
  EXPECT_DOUBLE_EQ(t.Column("x(m)")[0], 1.5);
  EXPECT_EQ(t.line, (std::vector<size_t>{3, 4}));
  EXPECT_TRUE(t.header_commented);
  EXPECT_EQ(t.header_line, 2u);

  // A comment whose field count differs from the data, or a non-numeric first row: not a header.
  const CsvTable other = ParseCsv("# a,b,c\nt,x\n0,1\n", "x.csv");
  EXPECT_EQ(other.header, (std::vector<std::string>{"t", "x"}));
  EXPECT_FALSE(other.header_commented);
  EXPECT_EQ(other.header_line, 2u);

  // Forced modes.
  CsvOptions first_row;
  first_row.header = CsvHeader::kFirstRow;
  const CsvTable forced = ParseCsv(text, "np.csv", first_row);
  EXPECT_EQ(forced.header, (std::vector<std::string>{"0.0", "1.5"}));
  EXPECT_EQ(forced.rows(), 1u);
  CsvOptions commented;
  commented.header = CsvHeader::kCommented;
  // kCommented takes the last comment line, with the file's delimiter; without one it is an error.
  const CsvTable c = ParseCsv("# t;x\n0;1\n", "semi.csv", [] {
    CsvOptions o;
    o.delimiter = ';';
    o.header = CsvHeader::kCommented;
    return o;
  }());
  EXPECT_EQ(c.header, (std::vector<std::string>{"t", "x"}));
  EXPECT_EQ(c.rows(), 1u);
  EXPECT_THROW(ParseCsv("t,x\n0,1\n", "none.csv", commented), InputError);
}

TEST(Csv, MissingColumnErrorNamesTheHeaderLineRead) {
  // A header that is not commented and a numeric first row taken for the header.
  CsvOptions first_row;
  first_row.header = CsvHeader::kFirstRow;
  const CsvTable t = ParseCsv("# t,x\n0,1\n2,3\n", "in.csv", first_row);
  try {
    t.ColumnIndex("t");
    FAIL() << "found";
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("missing column 't'"), std::string::npos) << m;
    EXPECT_NE(m.find("line 2: '0,1'"), std::string::npos) << m;
    EXPECT_NE(m.find("header: commented"), std::string::npos) << m;  // the hint for numeric headers
  }
  const CsvTable c = ParseCsv("# t,x\n0,1\n", "in.csv");
  try {
    c.ColumnIndex("y");
    FAIL() << "found";
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("comment line 1: 't,x'"), std::string::npos) << m;
    EXPECT_EQ(m.find("header: commented"), std::string::npos) << m;
  }
}

TEST(Csv, WriteThenReadRoundTripsExactly) {
  const TempDir dir("csv_test");
  const std::string path = dir.File("t.csv");
  const std::vector<std::vector<double>> cols = {{0.1, 1.0 / 3.0}, {-2e-300, 12345.678901234567}};
  WriteCsv(path, {"x", "y"}, cols);
  const CsvTable t = ReadCsv(path);
  EXPECT_EQ(t.columns, cols);
  EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
  EXPECT_THROW(WriteCsv(path, {"x"}, cols), std::runtime_error);
  EXPECT_THROW(ReadCsv(dir.File("missing.csv")), InputError);
}

}  // namespace
}  // namespace beliefdrive::io
