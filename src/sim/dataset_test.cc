#include "beliefdrive/sim/dataset.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include <gtest/gtest.h>

#include "beliefdrive/io/csv.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"
#include "beliefdrive/math/rng.h"

namespace beliefdrive::sim {
namespace {

namespace fs = std::filesystem;

std::string ReadFile(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::ostringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

GenerateOptions Small(const fs::path& out) {
  GenerateOptions o;
  o.worlds = 1;
  o.minutes = 0.25;  // 15 s over 2 streams
  o.seed = 3;
  o.out_dir = out.string();
  o.world_size_m = 60.0;
  o.world_resolution_m = 0.5;
  o.episode_max_s = 10.0;
  return o;
}

TEST(Dataset, MixtureFollowsThePaperProportions) {
  std::map<WorldType, int> counts;
  const int n = 21000;
  for (int i = 0; i < n; ++i) ++counts[MixtureWorldType(99, i)];
  EXPECT_NEAR(counts[WorldType::kDesert] / double(n), 60.0 / 105.0, 0.015);
  EXPECT_NEAR(counts[WorldType::kRanch] / double(n), 30.0 / 105.0, 0.015);
  EXPECT_NEAR(counts[WorldType::kSage] / double(n), 10.0 / 105.0, 0.01);
  EXPECT_NEAR(counts[WorldType::kDunes] / double(n), 5.0 / 105.0, 0.01);
}

TEST(Dataset, MixtureTypeIsTheDocumentedFunctionOfSeedAndIndex) {
  // docs/simulator.md, "Random streams": u = 105 * UnitFromBits(StreamSeed(S, 0x776f726c64, w)),
  // desert below 60, ranch below 90, sage below 100, dunes above, computed here independently.
  std::map<WorldType, int> seen;
  for (const uint64_t seed : {0ULL, 99ULL, 0xffffffffffffffffULL})
    for (int w = 0; w < 64; ++w) {
      const double u = 105.0 * math::UnitFromBits(math::StreamSeed(seed, 0x776f726c64ULL, static_cast<uint64_t>(w)));
      const WorldType expected = u < 60.0   ? WorldType::kDesert
                                 : u < 90.0 ? WorldType::kRanch
                                 : u < 100.0 ? WorldType::kSage
                                             : WorldType::kDunes;
      EXPECT_EQ(MixtureWorldType(seed, w), expected) << "seed " << seed << " world " << w;
      ++seen[expected];
    }
  EXPECT_EQ(seen.size(), 4u);  // every type occurs
  // Another seed gives another sequence of types.
  int differ = 0;
  for (int w = 0; w < 64; ++w) differ += MixtureWorldType(1, w) != MixtureWorldType(2, w);
  EXPECT_GT(differ, 10);
}

TEST(Dataset, SmallDatasetIsCompleteFiniteAndDeterministicAcrossThreadCounts) {
  const io::TempDir dir_a("dataset_test"), dir_b("dataset_test");
  const fs::path a = dir_a.path() / "out", b = dir_b.path() / "out";
  GenerateOptions oa = Small(a), ob = Small(b);
  ob.threads = 1;
  const DatasetSummary sa = GenerateDataset(oa);
  const DatasetSummary sb = GenerateDataset(ob);
  ASSERT_FALSE(sa.episodes.empty());
  EXPECT_EQ(sa.episodes.size(), sb.episodes.size());
  EXPECT_GT(sa.simulated_s, 0.5 * 15.0);
  for (const auto& entry : fs::directory_iterator(a)) {
    const fs::path other = b / entry.path().filename();
    ASSERT_TRUE(fs::exists(other)) << other;
    EXPECT_EQ(ReadFile(entry.path()), ReadFile(other)) << entry.path().filename();
  }
  // Every channel present, in order, finite (ParseCsv rejects NaN/Inf), 50 Hz time stamps.
  const auto& channels = DatasetChannels();
  const io::CsvTable t = io::ReadCsv((a / sa.episodes.front().file).string());
  ASSERT_EQ(t.header.size(), channels.size());
  for (size_t c = 0; c < channels.size(); ++c) EXPECT_EQ(t.header[c], channels[c].name);
  const auto& time = t.Column("t");
  ASSERT_GT(time.size(), 10u);
  for (size_t r = 1; r < time.size(); ++r) EXPECT_NEAR(time[r] - time[r - 1], 0.02, 1e-9);
  // The sidecar names the log, dt and the seed.
  const std::string sidecar = ReadFile(a / (sa.episodes.front().file.substr(0, sa.episodes.front().file.size() - 4) + ".yaml"));
  EXPECT_NE(sidecar.find("dt: 0.02"), std::string::npos);
  EXPECT_NE(sidecar.find("seed: "), std::string::npos);
  EXPECT_NE(sidecar.find("termination: "), std::string::npos);
}

TEST(Dataset, BadWorldDirectoryIsAnInputErrorNamingIt) {
  const io::TempDir dir("dataset_test");
  GenerateOptions o = Small(dir.path() / "out");
  o.world_dir = (dir.path() / "beliefdrive_no_such_world").string();
  try {
    GenerateDataset(o);
    FAIL() << "accepted a missing world";
  } catch (const io::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("beliefdrive_no_such_world"), std::string::npos) << e.what();
  }
}

TEST(Dataset, InvalidOptionsAreRejected) {
  GenerateOptions o;
  o.out_dir = "x";
  o.minutes = 0.0;
  std::string error;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("minutes"), std::string::npos);
  EXPECT_THROW(GenerateDataset(o), std::invalid_argument);
}

}  // namespace
}  // namespace beliefdrive::sim
