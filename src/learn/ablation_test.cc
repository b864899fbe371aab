// Ablation suites: every config valid and distinct, each variant differs from bline in exactly the
// documented fields, the final suite equals the presets in configs/models, presets and errors.
#include "beliefdrive/learn/ablation.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

#include <gtest/gtest.h>

namespace beliefdrive::learn {
namespace {

ModelConfig Baseline() {
  return LoadModelConfigYaml(std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/models/bline.yaml");
}

const AblationVariant& Find(const std::vector<AblationVariant>& suite, const std::string& label) {
  const auto it = std::find_if(suite.begin(), suite.end(), [&](const AblationVariant& v) { return v.label == label; });
  if (it == suite.end()) throw std::runtime_error("no variant " + label);
  return *it;
}

std::vector<std::string> Labels(const std::vector<AblationVariant>& suite) {
  std::vector<std::string> out;
  for (const auto& v : suite) out.push_back(v.label);
  return out;
}

// YAML of `c` after renaming, so that two configs compare field by field.
std::string YamlAs(ModelConfig c, const std::string& name) {
  c.name = name;
  return ModelConfigToYaml(c);
}

// `variant` equals the baseline after `undo` restores the changed fields, and differs before.
template <typename F>
void ExpectOnlyDiffers(const ModelConfig& variant, const ModelConfig& baseline, F undo) {
  EXPECT_NE(YamlAs(variant, "x"), YamlAs(baseline, "x"));
  ModelConfig restored = variant;
  undo(restored);
  EXPECT_EQ(YamlAs(restored, "x"), YamlAs(baseline, "x"));
}

TEST(Ablation, EverySuiteIsValidDistinctAndHasTheBaseline) {
  const ModelConfig base = Baseline();
  ASSERT_EQ(AblationSuiteNames(),
            (std::vector<std::string>{"structure", "architecture", "init", "loss", "tau", "size", "final"}));
  for (const auto& name : AblationSuiteNames()) {
    SCOPED_TRACE(name);
    const auto suite = AblationSuite(name, base);
    ASSERT_GE(suite.size(), 5u);
    std::set<std::string> labels, names, yamls;
    for (const auto& v : suite) {
      std::string error;
      EXPECT_TRUE(v.config.IsValid(&error)) << v.label << ": " << error;
      EXPECT_TRUE(labels.insert(v.label).second) << "duplicate label " << v.label;
      EXPECT_TRUE(names.insert(v.config.name).second) << "duplicate name " << v.config.name;
      // Distinct in content, not just in name.
      EXPECT_TRUE(yamls.insert(YamlAs(v.config, "x")).second) << v.label << " repeats another variant";
      for (char ch : v.config.name)
        EXPECT_TRUE(std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '.') << v.config.name;
      // The export format and the YAML round trip keep it.
      EXPECT_EQ(ModelConfigToYaml(ParseModelConfigYaml(ModelConfigToYaml(v.config), v.label)),
                ModelConfigToYaml(v.config));
    }
    const AblationVariant& bline = Find(suite, "bline");
    EXPECT_EQ(YamlAs(bline.config, "x"), YamlAs(base, "x"));
    EXPECT_EQ(bline.config.name, "bline");
    if (name != "tau") {
      EXPECT_EQ(suite.front().label, "bline");
    }
  }
}

TEST(Ablation, VariantsDifferFromBlineInTheDocumentedFields) {
  const ModelConfig base = Baseline();
  const auto structure = AblationSuite("structure", base);
  EXPECT_EQ(Labels(structure), (std::vector<std::string>{"bline", "D", "No PAG", "D No PAG", "No AG", "No A", "No G",
                                                         "No Prior", "C", "Large Q", "HQ"}));
  const ModelConfig& no_a = Find(structure, "No A").config;
  EXPECT_FALSE(no_a.structure.use_A);
  ExpectOnlyDiffers(no_a, base, [](ModelConfig& c) { c.structure.use_A = true; });
  ExpectOnlyDiffers(Find(structure, "D").config, base, [](ModelConfig& c) { c.structure.force_space = true; });
  ExpectOnlyDiffers(Find(structure, "No G").config, base, [](ModelConfig& c) {
    EXPECT_FALSE(c.structure.use_G);
    EXPECT_TRUE(c.structure.use_Qprime);
    c.structure.use_G = true;
    c.structure.use_Qprime = false;
  });
  ExpectOnlyDiffers(Find(structure, "No PAG").config, base, [](ModelConfig& c) {
    EXPECT_FALSE(c.structure.parametric);
    EXPECT_FALSE(c.structure.prior_inputs);
    c.structure.parametric = c.structure.use_A = c.structure.use_G = c.structure.prior_inputs = true;
    c.structure.use_Qprime = false;
  });
  ExpectOnlyDiffers(Find(structure, "HQ").config, base, [](ModelConfig& c) { c.structure.use_Qprime = false; });
  ExpectOnlyDiffers(Find(structure, "Large Q").config, base, [](ModelConfig& c) { c.structure.large_q = false; });
  ExpectOnlyDiffers(Find(structure, "No Prior").config, base, [](ModelConfig& c) { c.structure.prior_inputs = true; });
  ExpectOnlyDiffers(Find(structure, "C").config, base, [&](ModelConfig& c) {
    EXPECT_EQ(c.sizes.predictor_hidden, 2 * base.sizes.predictor_hidden);  // doubled to compensate
    EXPECT_EQ(c.sizes.output_width, 2 * base.sizes.output_width);
    c.structure.combined = false;
    c.sizes = base.sizes;
  });

  const auto arch = AblationSuite("architecture", base);
  EXPECT_EQ(Labels(arch), (std::vector<std::string>{"bline", "M FNN", "M LSTM", "U LSTM", "All FNN", "All LSTM"}));
  ExpectOnlyDiffers(Find(arch, "M FNN").config, base, [](ModelConfig& c) {
    EXPECT_EQ(c.architecture.mean, NetKind::kFnn);
    c.architecture.mean = NetKind::kILstm;
  });
  ExpectOnlyDiffers(Find(arch, "U LSTM").config, base, [](ModelConfig& c) {
    EXPECT_EQ(c.architecture.uncertainty, NetKind::kLstm);
    c.architecture.uncertainty = NetKind::kILstm;
  });
  EXPECT_FALSE(Find(arch, "All LSTM").config.HasInitNetwork());

  const auto init = AblationSuite("init", base);
  EXPECT_EQ(Labels(init), (std::vector<std::string>{"bline", "ND Meta", "D Meta", "ND Pred", "D Pred"}));
  ExpectOnlyDiffers(Find(init, "ND Pred").config, base, [](ModelConfig& c) {
    EXPECT_EQ(c.init.p0, P0Mode::kPredicted);
    EXPECT_FALSE(c.init.p0_diagonal);
    c.init.p0 = P0Mode::kFixed;
    c.init.p0_diagonal = true;
  });
  ExpectOnlyDiffers(Find(init, "D Meta").config, base, [](ModelConfig& c) { c.init.p0 = P0Mode::kFixed; });

  const auto loss = AblationSuite("loss", base);
  EXPECT_EQ(Labels(loss), (std::vector<std::string>{"bline", "Less", "Full", "TA", "TA Full"}));
  EXPECT_EQ(Find(loss, "TA Full").config.name, "ta_full");
  ExpectOnlyDiffers(Find(loss, "TA").config, base, [](ModelConfig& c) {
    EXPECT_TRUE(c.TrainDelayModels());
    EXPECT_FALSE(c.FullRegularisation());
    c.loss.mode = LossMode::kBaseline;
  });
  ExpectOnlyDiffers(Find(loss, "Less").config, base, [](ModelConfig& c) { c.loss.mode = LossMode::kBaseline; });

  const auto tau = AblationSuite("tau", base);
  EXPECT_EQ(Labels(tau), (std::vector<std::string>{"None", "0.0", "0.1", "bline", "0.5", "1.0"}));
  EXPECT_LT(Find(tau, "None").config.init.tau, 0.0);
  EXPECT_FALSE(Find(tau, "None").config.HasInitNetwork());
  EXPECT_EQ(Find(tau, "0.5").config.name, "tau_0.5");
  ExpectOnlyDiffers(Find(tau, "1.0").config, base, [](ModelConfig& c) {
    EXPECT_DOUBLE_EQ(c.init.tau, 1.0);
    c.init.tau = 0.2;
  });
  // A baseline with another tau still appears once, in tau order.
  ModelConfig base_03 = base;
  base_03.init.tau = 0.3;
  EXPECT_EQ(Labels(AblationSuite("tau", base_03)),
            (std::vector<std::string>{"None", "0.0", "0.1", "0.2", "bline", "0.5", "1.0"}));

  const auto size = AblationSuite("size", base);
  EXPECT_EQ(Labels(size),
            (std::vector<std::string>{"bline", "hidden 2", "hidden 8", "hidden 16", "hidden 32", "width 10", "width 40",
                                      "width 80", "linear", "20_20", "20_20_20"}));
  ExpectOnlyDiffers(Find(size, "hidden 16").config, base, [](ModelConfig& c) { c.sizes.predictor_hidden = 4; });
  ExpectOnlyDiffers(Find(size, "20_20_20").config, base, [](ModelConfig& c) {
    EXPECT_EQ(c.sizes.output_depth, 3);
    c.sizes.output_depth = 1;
  });
  EXPECT_EQ(Find(size, "20_20").config.name, "depth_2");
}

TEST(Ablation, FinalSuiteEqualsTheYamlPresets) {
  const ModelConfig base = Baseline();
  const auto final_suite = AblationSuite("final", base);
  EXPECT_EQ(Labels(final_suite),
            (std::vector<std::string>{"bline", "bline+", "bline-", "bline fast", "parametric", "constant velocity"}));
  const std::string dir = std::string(BELIEFDRIVE_SOURCE_DIR) + "/configs/models/";
  for (const auto& v : final_suite) {
    SCOPED_TRACE(v.label);
    // Preset file names are the variants' names: bline_plus, bline_minus, bline_fast, constant_velocity.
    const ModelConfig preset = LoadModelConfigYaml(dir + v.config.name + ".yaml");
    EXPECT_EQ(YamlAs(v.config, "x"), YamlAs(preset, "x"));
  }
  // Training settings of the baseline carry over (a preset applied before building the suite).
  ModelConfig trained = base;
  ApplyPreset(GetAblationPreset("small"), &trained);
  for (const auto& v : AblationSuite("final", trained)) {
    EXPECT_EQ(v.config.training.epochs, GetAblationPreset("small").epochs);
    EXPECT_DOUBLE_EQ(v.config.training.lr, GetAblationPreset("small").lr);
  }
}

TEST(Ablation, NamesPresetsAndErrors) {
  EXPECT_EQ(AblationName("bline+"), "bline_plus");
  EXPECT_EQ(AblationName("bline-"), "bline_minus");
  EXPECT_EQ(AblationName("bline fast"), "bline_fast");
  EXPECT_EQ(AblationName("D No PAG"), "d_no_pag");
  EXPECT_EQ(AblationName("  a/b  "), "a_b");

  try {
    AblationSuite("bogus", Baseline());
    FAIL() << "no exception";
  } catch (const std::invalid_argument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("bogus"), std::string::npos) << what;
    for (const auto& n : AblationSuiteNames()) EXPECT_NE(what.find(n), std::string::npos) << what;
  }
  ModelConfig invalid = Baseline();
  invalid.structure.use_G = invalid.structure.use_Qprime = false;
  EXPECT_THROW(AblationSuite("loss", invalid), std::invalid_argument);

  const AblationPreset paper = GetAblationPreset("paper");
  EXPECT_EQ(paper.epochs, 50);
  EXPECT_DOUBLE_EQ(paper.horizon_s, 5.0);
  EXPECT_EQ(paper.max_train_trajectories, 0);
  EXPECT_EQ(paper.max_eval_trajectories, 0);
  const AblationPreset small = GetAblationPreset("small");
  EXPECT_LT(small.epochs, paper.epochs);
  EXPECT_GT(small.max_train_trajectories, 0);
  EXPECT_LE(small.horizon_s, paper.horizon_s);
  // Horizons are whole steps of the baseline dt.
  EXPECT_NEAR(small.horizon_s / 0.02, std::round(small.horizon_s / 0.02), 1e-9);
  EXPECT_THROW(GetAblationPreset("huge"), std::invalid_argument);

  ModelConfig c = Baseline();
  ApplyPreset(small, &c);
  EXPECT_EQ(c.training.epochs, small.epochs);
  EXPECT_EQ(c.training.batch, small.batch);
  EXPECT_DOUBLE_EQ(c.training.lr, small.lr);
  std::string error;
  EXPECT_TRUE(c.IsValid(&error)) << error;

  // medium: the paper's horizon on a subset, float32 and the cosine schedule; paper and small keep
  // the baseline's precision and schedule.
  const AblationPreset medium = GetAblationPreset("medium");
  EXPECT_DOUBLE_EQ(medium.horizon_s, paper.horizon_s);
  EXPECT_GT(medium.max_train_trajectories, small.max_train_trajectories);
  EXPECT_GT(medium.batch, small.batch);
  ModelConfig m = Baseline();
  m.training.float32 = false;
  m.training.schedule = Schedule::kStep;
  ModelConfig p = m;
  ApplyPreset(medium, &m);
  EXPECT_TRUE(m.training.float32);
  EXPECT_EQ(m.training.schedule, Schedule::kCosine);
  EXPECT_EQ(m.training.batch, medium.batch);
  EXPECT_TRUE(m.IsValid(&error)) << error;
  ApplyPreset(paper, &p);
  EXPECT_FALSE(p.training.float32);
  EXPECT_EQ(p.training.schedule, Schedule::kStep);
  // Every preset takes a fresh gradient at every step, whatever the baseline file groups.
  EXPECT_GT(Baseline().training.groups, 1);
  EXPECT_EQ(p.training.groups, 1);
  EXPECT_EQ(m.training.groups, 1);
}

}  // namespace
}  // namespace beliefdrive::learn
