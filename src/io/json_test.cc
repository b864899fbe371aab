#include "beliefdrive/io/json.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>

#include "beliefdrive/io/yaml.h"

namespace beliefdrive::io {
namespace {

TEST(Json, StringsAndNumbersReadBackExactly) {
  // Read back by the YAML parser the project reads JSON with (JSON is YAML 1.2 flow syntax).
  const std::string text = "a \"quoted\" back\\slash,\ttab and\nnewline";
  const std::string doc = "{\"s\": " + JsonString(text) + ", \"x\": " + JsonNumber(0.1) + ", \"y\": " +
                          JsonNumber(-1.0 / 3.0) + "}";
  YamlMap m = ParseYaml(doc, "doc.json").Map();
  EXPECT_EQ(m.Require<std::string>("s"), text);
  EXPECT_EQ(m.Require<double>("x"), 0.1);
  EXPECT_EQ(m.Require<double>("y"), -1.0 / 3.0);
  EXPECT_EQ(JsonNumber(std::numeric_limits<double>::quiet_NaN()), "null");
  EXPECT_EQ(JsonNumber(std::numeric_limits<double>::infinity()), "null");
  EXPECT_EQ(JsonString("\x01"), "\"\\u0001\"");
}

}  // namespace
}  // namespace beliefdrive::io
