// The model file read and written without LibTorch (what the runtime links): round trip of a
// hand-made file, every truncation and a byte flip rejected naming the file, and the shipped
// models under models/ loading with their provenance.
#include "beliefdrive/learn_data/model_file.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/temp_dir.h"

namespace beliefdrive::learn {
namespace {

namespace fs = std::filesystem;

ModelFile HandMade() {
  ModelFile f;
  f.config.name = "hand";
  f.params = vehicle::DefaultParams();
  f.params.mass = 1234.5;
  f.provenance = "seed: 3\ndata: [a, b]\n";
  f.arrays.push_back({"mean.head.l0.weight", {2, 3}, {1, -2.5, 3e-9, 0.1, 1.0 / 3.0, -0.0}});
  f.arrays.push_back({"noise_log_c_sigma", {4}, {1, 2, 3, 4}});
  return f;
}

TEST(ModelFileData, RoundTripsExactlyWithoutLibTorch) {
  const ModelFile f = HandMade();
  const std::string text = SerializeModelFile(f);
  EXPECT_EQ(text.rfind("beliefdrive-model 2\n", 0), 0u);
  const ModelFile back = ParseModelFile(text, "hand.bdm");
  EXPECT_EQ(back.config.name, "hand");
  EXPECT_EQ(back.params.mass, 1234.5);
  EXPECT_EQ(back.provenance, f.provenance);
  ASSERT_EQ(back.arrays.size(), 2u);
  EXPECT_EQ(back.arrays[0].shape, (std::vector<int64_t>{2, 3}));
  EXPECT_EQ(back.arrays[0].values, f.arrays[0].values);  // shortest round-trip decimals: bit exact
  ASSERT_NE(back.Find("noise_log_c_sigma"), nullptr);
  EXPECT_EQ(back.Find("nothing"), nullptr);
  EXPECT_EQ(SerializeModelFile(back), text);
}

TEST(ModelFileData, RejectsEveryTruncationAndAFlippedByteNamingTheFile) {
  const std::string text = SerializeModelFile(HandMade());
  for (size_t n = 0; n < text.size(); n += 7) {
    try {
      ParseModelFile(text.substr(0, n), "cut.bdm");
      FAIL() << "accepted a file truncated to " << n << " bytes";
    } catch (const io::InputError& e) {
      EXPECT_NE(std::string(e.what()).find("cut.bdm"), std::string::npos) << e.what();
    }
  }
  std::string flipped = text;
  flipped[text.size() / 2] ^= 0x01;
  EXPECT_THROW(ParseModelFile(flipped, "flip.bdm"), io::InputError);
  EXPECT_THROW(LoadModelFile("/nonexistent/model.bdm"), io::InputError);
}

TEST(ModelFileData, TheSideSlopeGainIsOptionalAndMustBeANonNegativeScalar) {
  EXPECT_EQ(RollGain(ParseModelFile(SerializeModelFile(HandMade()), "hand.bdm")), 0.0);  // absent: off
  ModelFile f = HandMade();
  f.arrays.push_back({kRollGainArray, {1}, {42.5}});
  EXPECT_EQ(RollGain(ParseModelFile(SerializeModelFile(f), "hand.bdm")), 42.5);
  auto message = [](const ModelFile& bad) {
    try {
      ParseModelFile(SerializeModelFile(bad), "gain.bdm");
    } catch (const io::InputError& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  f.arrays.back().values = {-0.5};
  const std::string negative = message(f);
  EXPECT_NE(negative.find("gain.bdm"), std::string::npos) << negative;
  EXPECT_NE(negative.find(kRollGainArray), std::string::npos) << negative;
  EXPECT_NE(negative.find(">= 0"), std::string::npos) << negative;
  f.arrays.back() = {kRollGainArray, {2}, {1.0, 2.0}};
  EXPECT_NE(message(f).find("shape must be [1]"), std::string::npos) << message(f);
  // What the trainer would write, it must be able to read: SaveModelFile refuses the negative gain.
  f.arrays.back() = {kRollGainArray, {1}, {-1.0}};
  const io::TempDir tmp("model_file_test");
  const fs::path path = tmp.path() / "gain.bdm";
  EXPECT_THROW(SaveModelFile(f, path.string()), std::runtime_error);
  EXPECT_FALSE(fs::exists(path));
}

TEST(ModelFileData, ShippedModelsLoadWithProvenance) {
  const fs::path dir = fs::path(BELIEFDRIVE_SOURCE_DIR) / "models";
  int loaded = 0;
  for (const char* name : {"bline", "parametric", "constant_velocity"}) {
    const fs::path p = dir / (std::string(name) + ".bdm");
    ASSERT_TRUE(fs::exists(p)) << p << " is missing";
    const ModelFile f = LoadModelFile(p.string());
    EXPECT_EQ(f.config.name, name);
    EXPECT_NE(f.provenance.find("command: \"beliefdrive train"), std::string::npos) << f.provenance;
    EXPECT_NE(f.provenance.find("seed:"), std::string::npos);
    ++loaded;
  }
  EXPECT_EQ(loaded, 3);
}

}  // namespace
}  // namespace beliefdrive::learn
