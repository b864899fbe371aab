#include "beliefdrive/vehicle/params.h"

#include <gtest/gtest.h>

#include "beliefdrive/io/error.h"

namespace beliefdrive::vehicle {
namespace {

TEST(Params, DefaultsAreValidAndRoundTripThroughYaml) {
  const Params<double> p = DefaultParams();
  std::string error;
  ASSERT_TRUE(ParamsValid(p, &error)) << error;
  Params<double> q = ParseParamsYaml(ParamsToYaml(p), "roundtrip");
  Params<double> pc = p;
  std::vector<double> a, b;
  ForEachParam(pc, [&](std::string_view, double& v) { a.push_back(v); });
  ForEachParam(q, [&](std::string_view, double& v) { b.push_back(v); });
  EXPECT_EQ(a, b);
  EXPECT_EQ(static_cast<int>(a.size()), ParamCount());
}

TEST(Params, YamlOverridesOnlyTheGivenFields) {
  const Params<double> p = ParseParamsYaml("vehicle:\n  mass: 1200\n  tire_b: 6.5\n", "v.yaml");
  EXPECT_DOUBLE_EQ(p.mass, 1200.0);
  EXPECT_DOUBLE_EQ(p.tire_b, 6.5);
  EXPECT_DOUBLE_EQ(p.wheel_base, DefaultParams().wheel_base);
}

void ExpectRejected(const std::string& yaml, const std::string& needle) {
  try {
    ParseParamsYaml(yaml, "bad.yaml");
    FAIL() << "accepted: " << yaml;
  } catch (const io::InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("bad.yaml"), std::string::npos) << m;
    EXPECT_NE(m.find(needle), std::string::npos) << m;
  }
}

TEST(Params, BadYamlIsRejectedNamingFileAndField) {
  ExpectRejected("mas: 1200\n", "mas");
  ExpectRejected("mass: heavy\n", "mass");
  ExpectRejected("mass: .nan\n", "mass");
  ExpectRejected("mass: -5\n", "mass");
  ExpectRejected("cg_to_front: 2.0\n", "wheel_base");
  ExpectRejected("mass: [1, 2\n", "invalid YAML");
  ExpectRejected("- 1\n- 2\n", "mapping");
}

TEST(Params, LoadReportsMissingFile) {
  EXPECT_THROW(LoadParamsYaml("/nonexistent/vehicle.yaml"), io::InputError);
}

TEST(Params, ParamsAsBroadcasts) {
  const Params<float> f = ParamsAs(DefaultParams(), 0.0f);
  EXPECT_FLOAT_EQ(f.mass, 1450.0f);
  EXPECT_FLOAT_EQ(f.tire_d, -5200.0f);
}

}  // namespace
}  // namespace beliefdrive::vehicle
