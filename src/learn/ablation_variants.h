// Test helpers shared by the learn tests and the runtime parity test: every ablation variant of the
// paper as a ModelConfig (one switch each from the baseline), the shipped presets, history lengths.
#pragma once

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "beliefdrive/learn_data/model_config.h"

namespace beliefdrive::learn {

inline ModelConfig Bline() { return ModelConfig{}; }

inline std::vector<std::pair<std::string, ModelConfig>> AblationVariants() {
  std::vector<std::pair<std::string, ModelConfig>> v;
  auto add = [&](const std::string& name, const std::function<void(ModelConfig&)>& f) {
    ModelConfig c = Bline();
    c.name = name;
    f(c);
    v.emplace_back(name, c);
  };
  add("bline", [](ModelConfig&) {});
  add("D", [](ModelConfig& c) { c.structure.force_space = false; });
  add("No PAG", [](ModelConfig& c) {
    c.structure.parametric = false;
    c.structure.prior_inputs = false;
    c.structure.use_A = false;
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
  });
  add("D No PAG", [](ModelConfig& c) {
    c.structure.force_space = false;
    c.structure.parametric = false;
    c.structure.prior_inputs = false;
    c.structure.use_A = false;
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
  });
  add("No A", [](ModelConfig& c) { c.structure.use_A = false; });
  add("No AG", [](ModelConfig& c) {
    c.structure.use_A = false;
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
  });
  add("No G", [](ModelConfig& c) {
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
  });
  add("HQ", [](ModelConfig& c) { c.structure.use_Qprime = true; });
  add("HQ psd", [](ModelConfig& c) {
    c.structure.use_Qprime = true;
    c.structure.noise_form = belief::NoiseForm::kPsd;
  });
  add("Large Q", [](ModelConfig& c) { c.structure.large_q = true; });
  add("pi3", [](ModelConfig& c) { c.structure.pi = {vehicle::kBaselinePi[0], vehicle::kBaselinePi[1], vehicle::kBaselinePi[3]}; });
  add("No Prior", [](ModelConfig& c) { c.structure.prior_inputs = false; });
  add("C", [](ModelConfig& c) {
    c.structure.combined = true;
    c.sizes.predictor_hidden *= 2;
    c.sizes.output_width *= 2;
  });
  add("M FNN", [](ModelConfig& c) { c.architecture.mean = NetKind::kFnn; });
  add("U LSTM", [](ModelConfig& c) { c.architecture.uncertainty = NetKind::kLstm; });
  add("All FNN", [](ModelConfig& c) {
    c.architecture.mean = c.architecture.uncertainty = NetKind::kFnn;
  });
  add("All LSTM", [](ModelConfig& c) {
    c.architecture.mean = c.architecture.uncertainty = NetKind::kLstm;
  });
  add("Meta D", [](ModelConfig& c) { c.init.p0 = P0Mode::kMeta; });
  add("Meta ND", [](ModelConfig& c) {
    c.init.p0 = P0Mode::kMeta;
    c.init.p0_diagonal = false;
  });
  add("Pred D", [](ModelConfig& c) { c.init.p0 = P0Mode::kPredicted; });
  add("Pred ND", [](ModelConfig& c) {
    c.init.p0 = P0Mode::kPredicted;
    c.init.p0_diagonal = false;
  });
  add("tau None", [](ModelConfig& c) { c.init.tau = -1.0; });
  add("tau 0", [](ModelConfig& c) { c.init.tau = 0.0; });
  add("Less", [](ModelConfig& c) { c.loss.mode = LossMode::kLess; });
  add("Full", [](ModelConfig& c) { c.loss.mode = LossMode::kFull; });
  add("TA", [](ModelConfig& c) { c.loss.mode = LossMode::kTrainAll; });
  add("TA Full", [](ModelConfig& c) { c.loss.mode = LossMode::kTrainAllFull; });
  add("depth 2", [](ModelConfig& c) { c.sizes.output_depth = 2; });
  add("linear heads", [](ModelConfig& c) {
    c.sizes.output_depth = 0;
    c.sizes.init_output = 0;
  });
  return v;
}

inline std::vector<std::string> PresetFiles() {
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::directory_iterator(BELIEFDRIVE_MODEL_CONFIG_DIR))
    if (e.path().extension() == ".yaml") files.push_back(e.path().string());
  std::sort(files.begin(), files.end());
  return files;
}

inline int64_t HistorySteps(const ModelConfig& c) { return c.init.tau < 0.0 ? 0 : std::llround(c.init.tau / c.dt); }

}  // namespace beliefdrive::learn
