#include "beliefdrive/io/yaml.h"

#include <cmath>
#include <cstdint>
#include <fstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"

namespace beliefdrive::io {
namespace {

// Expects `f` to throw InputError naming cfg.yaml and containing every needle.
template <class F>
void ExpectError(F&& f, const std::vector<std::string>& needles) {
  try {
    f();
    ADD_FAILURE() << "no InputError";
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_EQ(e.file(), "cfg.yaml") << m;
    EXPECT_EQ(m.rfind("cfg.yaml: ", 0), 0u) << m;
    for (const auto& n : needles) EXPECT_NE(m.find(n), std::string::npos) << "'" << n << "' not in: " << m;
  }
}

YamlMap Root(const std::string& text) { return ParseYaml(text, "cfg.yaml").Map(); }

TEST(Yaml, ReadsRequiredOptionalAndNestedFields) {
  YamlMap m = Root("name: rzr\ndt: 0.02\nsteps: 250\nenabled: yes\nsizes: [4, 20]\nnested:\n  k: -3\n  s: '1'\nnothing:\n");
  EXPECT_EQ(m.Require<std::string>("name"), "rzr");
  double dt = 1.0;
  EXPECT_TRUE(m.Get("dt", dt));
  EXPECT_EQ(dt, 0.02);
  EXPECT_EQ(m.Required("steps").Integer<int>(), 250);
  EXPECT_TRUE(m.Require<bool>("enabled"));
  EXPECT_EQ(m.Require<std::vector<int>>("sizes"), (std::vector<int>{4, 20}));
  // Absent and null keys keep the default.
  double absent = 7.0, nothing = 8.0;
  EXPECT_FALSE(m.Get("absent", absent));
  EXPECT_FALSE(m.Get("nothing", nothing));
  EXPECT_EQ(absent, 7.0);
  EXPECT_EQ(nothing, 8.0);
  EXPECT_TRUE(m.Contains("nothing"));
  EXPECT_FALSE(m.Has("nothing"));
  YamlMap n = m.Section("nested");
  EXPECT_EQ(n.node().path(), "nested");
  EXPECT_EQ(n.Require<int64_t>("k"), -3);
  EXPECT_EQ(n.Require<std::string>("s"), "1");  // a quoted scalar is a string
  n.Finish();
  YamlMap none = m.Section("missing_section");  // optional section: empty
  EXPECT_TRUE(none.empty());
  none.Finish();
  m.Finish();
}

TEST(Yaml, NumbersAreParsedStrictly) {
  YamlMap m = Root("a: +1.5\nb: -2e-3\nc: .inf\nd: nan\ne: 0x10\nf: 1e999\ng: 12abc\nh: 9223372036854775808\n");
  EXPECT_EQ(m.Require<double>("a"), 1.5);
  EXPECT_EQ(m.Require<double>("b"), -2e-3);
  EXPECT_TRUE(std::isinf(m.Required("c").Number(YamlNode::Finite::kAllowNonFinite)));
  EXPECT_TRUE(std::isnan(m.Required("d").Number(YamlNode::Finite::kAllowNonFinite)));
  ExpectError([&] { m.Required("e").Number(); }, {"field 'e'", "expected a number, got '0x10'"});
  ExpectError([&] { m.Required("f").Number(); }, {"field 'f'", "must be finite"});
  EXPECT_TRUE(std::isinf(m.Required("f").Number(YamlNode::Finite::kAllowNonFinite)));
  ExpectError([&] { m.Required("g").Number(); }, {"line 7", "expected a number, got '12abc'"});
  ExpectError([&] { m.Required("a").Integer<int>(); }, {"expected an integer, got '+1.5'"});
  ExpectError([&] { m.Required("h").Integer<int64_t>(); }, {"expected an integer in ["});
  EXPECT_EQ(m.Required("h").Integer<uint64_t>(), 9223372036854775808ULL);
  ExpectError([&] { m.Required("b").Integer<uint32_t>(); }, {"expected an unsigned integer"});
  ExpectError([&] { Root("x: 300\n").Required("x").Integer<uint8_t>(); }, {"in [0, 255]", "'300'"});
}

TEST(Yaml, UnknownKeyIsRejectedNamingItItsLineAndTheAllowedKeys) {
  YamlMap m = Root("dt: 0.02\nsteps: 3\ncolour: red\n");
  double dt = 0.0;
  m.Get("dt", dt);
  m.Find("steps");
  m.Allow({"seed"});
  ExpectError([&] { m.Finish(); },
              {"line 3", "field 'colour'", "unknown field 'colour'", "unknown key", "allowed keys: dt, steps, seed"});
  // CheckKeys validates the key set up front, at any depth.
  ExpectError([&] { Root("time:\n  column: t\n  units: s\n").Section("time").CheckKeys({"column", "unit"}); },
              {"line 3", "field 'time.units'", "unknown field 'units'", "allowed keys: column, unit"});
}

TEST(Yaml, WrongTypeNamesTheFieldAndTheExpectedType) {
  YamlMap m = Root("a: many\nb: [1, 2]\nc: {x: 1}\nd: maybe\ne: [1, two]\n");
  ExpectError([&] { m.Required("a").Integer<int>(); }, {"line 1, field 'a'", "expected an integer, got 'many'"});
  ExpectError([&] { m.Required("b").Number(); }, {"line 2, field 'b'", "expected a number, got a sequence"});
  ExpectError([&] { m.Required("c").String(); }, {"line 3, field 'c'", "expected a string, got a mapping"});
  ExpectError([&] { m.Required("d").Bool(); }, {"field 'd'", "expected true or false, got 'maybe'"});
  ExpectError([&] { m.Require<std::vector<int>>("e"); }, {"line 5, field 'e[1]'", "expected an integer, got 'two'"});
  ExpectError([&] { m.Required("a").Sequence(); }, {"field 'a'", "expected a sequence, got 'many'"});
  ExpectError([&] { m.Required("b").Sequence(3); }, {"field 'b'", "expected 3 elements, got 2"});
  ExpectError([&] { m.Section("a"); }, {"field 'a'", "expected a YAML mapping, got 'many'"});
  ExpectError([&] { ParseYaml("- 1\n", "cfg.yaml").Map(); }, {"expected a YAML mapping, got a sequence"});
  ExpectError([&] { ParseYaml("", "cfg.yaml").Map(); }, {"expected a YAML mapping"});
  ExpectError([&] { m.Required("a").Enum<int>({{"one", 1}, {"two", 2}}); }, {"field 'a'", "'many' is not one of: one, two"});
  EXPECT_EQ(Root("k: two\n").Required("k").Enum<int>({{"one", 1}, {"two", 2}}), 2);
}

TEST(Yaml, MissingRequiredFieldIsNamedAtItsMapping) {
  YamlMap m = Root("outer:\n  inner:\n    a: 1\n");
  YamlMap inner = m.Section("outer").Section("inner");
  EXPECT_EQ(inner.node().path(), "outer.inner");
  ExpectError([&] { inner.Required("b"); }, {"line 3, field 'outer.inner'", "missing field 'b'"});
  ExpectError([&] { Root("a: 1\nb:\n").Required("b"); }, {"missing field 'b'"});  // null counts as missing
}

TEST(Yaml, NonFiniteNumberIsRejected) {
  for (const char* text : {"x: .nan\n", "x: .inf\n", "x: -.Inf\n", "x: nan\n", "x: inf\n", "x: -1e400\n"}) {
    SCOPED_TRACE(text);
    ExpectError([&] { Root(text).Require<double>("x"); }, {"line 1, field 'x'", "must be finite"});
  }
}

TEST(Yaml, NestedPathsAndLinesInMessages) {
  const std::string text =
      "trees:\n"
      "  - {x: 1, y: 2}\n"
      "  - {x: 3, y: abc}\n"
      "structure:\n"
      "  pi: [brake, 7]\n";
  YamlMap m = Root(text);
  const std::vector<YamlNode> trees = m.Required("trees").Sequence();
  ASSERT_EQ(trees.size(), 2u);
  EXPECT_EQ(trees[1].path(), "trees[1]");
  EXPECT_EQ(trees[1].line(), 3);
  YamlMap t = trees[1].Map();
  ExpectError([&] { t.Require<double>("y"); }, {"line 3, field 'trees[1].y'", "expected a number, got 'abc'"});
  const std::vector<YamlNode> pi = m.Section("structure").Required("pi").Sequence();
  EXPECT_EQ(pi[1].Location(), "line 5, field 'structure.pi[1]'");
  EXPECT_EQ(pi[0].String(), "brake");
  ExpectError([&] { pi[1].Fail("not a name"); }, {"cfg.yaml: line 5, field 'structure.pi[1]': not a name"});
}

TEST(Yaml, DuplicateAndNonScalarKeysAreRejected) {
  ExpectError([] { Root("seed: 1\ntype: a\nseed: 2\n"); },
              {"line 3, field 'seed'", "duplicate field 'seed' (first at line 1)"});
  ExpectError([] { Root("? [a, b]\n: 1\n"); }, {"expected a scalar key"});
}

TEST(Yaml, SyntaxErrorsAndSeveralDocuments) {
  ExpectError([] { ParseYaml("a: [1, 2\n", "cfg.yaml"); }, {"line ", "column ", "malformed YAML", "invalid YAML"});
  ExpectError([] { ParseYaml("a: 1\n---\nb: 2\n", "cfg.yaml"); }, {"line 2", "expected one YAML document, found a second one"});
  // A prefix locates text embedded in another file.
  try {
    ParseYaml("a: 1\nb: x\n", "map.bdmap", "header").Map().Required("b").Number();
    ADD_FAILURE();
  } catch (const InputError& e) {
    EXPECT_STREQ(e.what(), "map.bdmap: header line 2, field 'b': expected a number, got 'x'");
  }
}

TEST(Yaml, EntriesListEveryKeyInOrder) {
  YamlMap m = Root("b: 1\na: 2\nc: 3\n");
  const auto entries = m.Entries();
  ASSERT_EQ(entries.size(), 3u);
  EXPECT_EQ(entries[0].first, "b");
  EXPECT_EQ(entries[2].second.Integer<int>(), 3);
  EXPECT_EQ(entries[1].second.path(), "a");
  m.Finish();  // every key was listed, none is unknown
}

TEST(Yaml, LoadsFilesAndNamesUnreadableOnes) {
  const TempDir dir("yaml_test");
  const std::string path = dir.File("c.yaml");
  std::ofstream(path) << "k: 2\n";
  EXPECT_EQ(LoadYamlFile(path).Map().Require<int>("k"), 2);
  try {
    LoadYamlFile(dir.File("missing.yaml"));
    ADD_FAILURE();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), dir.File("missing.yaml"));
    EXPECT_NE(std::string(e.what()).find("cannot open file"), std::string::npos) << e.what();
  }
  EXPECT_THROW(LoadYamlFile(dir.path().string()), InputError);
}

// Every one-character corruption of a small document: an InputError or success, never another
// exception, a crash or a hang (yaml-cpp 0.7's LoadAll never returns on some of these, e.g. ",").
TEST(Yaml, NoInputThrowsAnythingButInputError) {
  const std::string good = "a: 1\nb: [1, {c: 2}]\nd: {e: f}\n";
  for (std::size_t cut = 0; cut <= good.size(); ++cut)
    for (char c : std::string("[]{}:,-?&*!|>'\"%@` \n\t#")) {
      std::string text = good.substr(0, cut) + c + good.substr(cut);
      try {
        YamlMap m = ParseYaml(text, "cfg.yaml").Map();
        for (auto& [k, v] : m.Entries()) {
          (void)k;
          if (v.IsMap()) v.Map().Entries();
          if (v.IsSequence()) v.Sequence();
          if (v.IsScalar()) (void)v.String();
        }
      } catch (const InputError&) {
      }
    }
}

}  // namespace
}  // namespace beliefdrive::io
