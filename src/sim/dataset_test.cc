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

TEST(Dataset, AStuckVehicleEndsItsEpisodeAndTheLogStopsAtTheOnset) {
  // An engine too weak to move the vehicle: the driver holds the throttle, the vehicle stays below
  // the stuck speed, and every episode ends as stuck once stuck_s has passed.
  const io::TempDir dir("dataset_test");
  GenerateOptions o = Small(dir.path() / "weak");
  o.minutes = 0.1;
  o.stuck_s = 1.0;
  o.plant.max_engine_torque = 0.5;
  const DatasetSummary stuck = GenerateDataset(o);
  ASSERT_FALSE(stuck.episodes.empty());
  EXPECT_GE(stuck.stuck, 2);  // at least one per stream
  for (std::size_t i = 0; i < stuck.episodes.size(); ++i) {
    const EpisodeRecord& rec = stuck.episodes[i];
    // Only the last episode of a stream, cut short by the remaining budget, may end otherwise.
    const bool last_of_stream = i + 1 == stuck.episodes.size() || stuck.episodes[i + 1].stream != rec.stream;
    if (rec.termination == "time_limit" && last_of_stream) continue;
    EXPECT_EQ(rec.termination, "stuck") << rec.file;
    EXPECT_NE(rec.detail.find("the log ends at the onset"), std::string::npos) << rec.detail;
    const io::CsvTable t = io::ReadCsv((dir.path() / "weak" / rec.file).string());
    const auto& vx = t.Column("true_v_x");
    const auto& vy = t.Column("true_v_y");
    const auto& throttle = t.Column("throttle");
    ASSERT_FALSE(vx.empty());
    // The last row is the onset: stuck (slow under throttle); the row before it is not.
    const std::size_t last = vx.size() - 1;
    EXPECT_LT(std::hypot(vx[last], vy[last]), o.stuck_speed_mps);
    EXPECT_GE(throttle[last], o.stuck_throttle);
    if (last > 0) {
      EXPECT_TRUE(std::hypot(vx[last - 1], vy[last - 1]) >= o.stuck_speed_mps || throttle[last - 1] < o.stuck_throttle);
    }
    // The episode drove stuck_s past the onset but logged none of it.
    EXPECT_LT(rec.duration_s, o.episode_max_s - o.stuck_s);
  }
  // The budget counts the time driven: 6 s of stuck episodes of >= 1 s each, not hundreds of
  // one-row logs.
  EXPECT_LE(stuck.episodes.size(), 2u * 6u);
  const std::string index = ReadFile(dir.path() / "weak" / "dataset.yaml");
  EXPECT_NE(index.find("termination: stuck"), std::string::npos);
  EXPECT_NE(index.find("stuck: {seconds: 1"), std::string::npos);

  // stuck_s = 0 turns the check off: the same weak vehicle drives to the time limit.
  GenerateOptions off = o;
  off.out_dir = (dir.path() / "off").string();
  off.stuck_s = 0.0;
  const DatasetSummary kept = GenerateDataset(off);
  EXPECT_EQ(kept.stuck, 0);
  for (const EpisodeRecord& rec : kept.episodes) EXPECT_EQ(rec.termination, "time_limit") << rec.file;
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
  o.minutes = 1.0;
  ASSERT_TRUE(o.IsValid(&error)) << error;
  o.stuck_s = -1.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("stuck_s"), std::string::npos) << error;
  o.stuck_s = 3.0;
  o.stuck_throttle = 1.5;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("stuck_throttle"), std::string::npos) << error;
}

}  // namespace
}  // namespace beliefdrive::sim
