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
