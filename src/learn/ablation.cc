// Ablation suites of the paper (section "Ablation Studies"): each variant is the baseline with the
// fields that docs/learning.md ("Configuration keys and the paper's ablation keys") maps its key to.
#include "beliefdrive/learn/ablation.h"

#include <cctype>
#include <cmath>
#include <functional>
#include <stdexcept>

#include <fmt/format.h>
#include <fmt/ranges.h>

namespace beliefdrive::learn {
namespace {

using Edit = std::function<void(ModelConfig&)>;

// Collects variants of one suite: Add(label, edit) applies `edit` to a copy of the baseline.
class SuiteBuilder {
 public:
  explicit SuiteBuilder(const ModelConfig& baseline) : baseline_(baseline) {}

  void Add(const std::string& label, const Edit& edit, const std::string& name = {}) {
    ModelConfig c = baseline_;
    edit(c);
    c.name = name.empty() ? AblationName(label) : name;
    std::string error;
    if (!c.IsValid(&error)) throw std::logic_error(fmt::format("ablation variant '{}' is invalid: {}", label, error));
    variants_.push_back({label, std::move(c)});
  }
  void AddBaseline() {
    Add("bline", [](ModelConfig&) {});
  }
  std::vector<AblationVariant> Take() { return std::move(variants_); }

 private:
  const ModelConfig& baseline_;
  std::vector<AblationVariant> variants_;
};

// "No PAG": no parametric forces, A = I, Q' only (the paper only shows No P together with No A, No G).
// Without a parametric component there are no parametric forces F' to feed the networks either.
void NoPag(ModelConfig& c) {
  c.structure.parametric = false;
  c.structure.prior_inputs = false;
  c.structure.use_A = false;
  c.structure.use_G = false;
  c.structure.use_Qprime = true;
}

// bline+ (paper, "Recommendations" 1-4): TA, HQ, P0 predicted (diagonal), init network 8 hidden, linear output.
void BlinePlus(ModelConfig& c) {
  c.loss.mode = LossMode::kTrainAll;
  c.structure.use_G = true;
  c.structure.use_Qprime = true;
  c.init.p0 = P0Mode::kPredicted;
  c.init.p0_diagonal = true;
  c.sizes.init_hidden = 8;
  c.sizes.init_output = 0;
}

// Figures structure_bad / structure_good.
void StructureSuite(SuiteBuilder& s) {
  s.AddBaseline();
  s.Add("D", [](ModelConfig& c) { c.structure.force_space = false; });
  s.Add("No PAG", NoPag);
  s.Add("D No PAG", [](ModelConfig& c) {
    NoPag(c);
    c.structure.force_space = false;
  });
  s.Add("No AG", [](ModelConfig& c) {
    c.structure.use_A = false;
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
  });
  s.Add("No A", [](ModelConfig& c) { c.structure.use_A = false; });
  s.Add("No G", [](ModelConfig& c) {
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
  });
  s.Add("No Prior", [](ModelConfig& c) { c.structure.prior_inputs = false; });
  // "C": one network for mean and uncertainty "with doubled model size to compensate": the predictor
  // hidden size and output width doubled (the init network already serves both networks in bline).
  s.Add("C", [](ModelConfig& c) {
    c.structure.combined = true;
    c.architecture.uncertainty = c.architecture.mean;
    c.sizes.predictor_hidden *= 2;
    c.sizes.output_width *= 2;
  });
  s.Add("Large Q", [](ModelConfig& c) { c.structure.large_q = true; });
  s.Add("HQ", [](ModelConfig& c) {
    c.structure.use_G = true;
    c.structure.use_Qprime = true;
  });
}

// Figure architecture: M = mean network zeta_mu, U = uncertainty network zeta_Q, All = both; FNN widths
// sizes.fnn_widths (128, 64 in the paper); LSTM = not initialised (h0 = c0 = 0).
void ArchitectureSuite(SuiteBuilder& s) {
  s.AddBaseline();
  s.Add("M FNN", [](ModelConfig& c) { c.architecture.mean = NetKind::kFnn; });
  s.Add("M LSTM", [](ModelConfig& c) { c.architecture.mean = NetKind::kLstm; });
  s.Add("U LSTM", [](ModelConfig& c) { c.architecture.uncertainty = NetKind::kLstm; });
  s.Add("All FNN", [](ModelConfig& c) { c.architecture.mean = c.architecture.uncertainty = NetKind::kFnn; });
  s.Add("All LSTM", [](ModelConfig& c) { c.architecture.mean = c.architecture.uncertainty = NetKind::kLstm; });
}

// Figure init_ablation: ND = full P0, D = diagonal; Meta = one learned P0, Pred = from the init network.
void InitSuite(SuiteBuilder& s) {
  s.AddBaseline();
  const auto p0 = [](P0Mode mode, bool diagonal) {
    return [mode, diagonal](ModelConfig& c) {
      c.init.p0 = mode;
      c.init.p0_diagonal = diagonal;
    };
  };
  s.Add("ND Meta", p0(P0Mode::kMeta, false));
  s.Add("D Meta", p0(P0Mode::kMeta, true));
  s.Add("ND Pred", p0(P0Mode::kPredicted, false));
  s.Add("D Pred", p0(P0Mode::kPredicted, true));
}

// Figure structure_loss.
void LossSuite(SuiteBuilder& s) {
  s.AddBaseline();
  const auto mode = [](LossMode m) { return [m](ModelConfig& c) { c.loss.mode = m; }; };
  s.Add("Less", mode(LossMode::kLess));
  s.Add("Full", mode(LossMode::kFull));
  s.Add("TA", mode(LossMode::kTrainAll));
  s.Add("TA Full", mode(LossMode::kTrainAllFull));
}

// Figure tau_ablation, ordered by tau [s]; the baseline (tau = 0.2 in the paper) keeps its own tau and
// its label "bline"; a listed tau equal to the baseline's is not repeated.
void TauSuite(SuiteBuilder& s, const ModelConfig& baseline) {
  const auto tau = [](double t) { return [t](ModelConfig& c) { c.init.tau = t; }; };
  s.Add("None", tau(-1.0), "tau_none");
  bool baseline_added = baseline.init.tau < 0.0;
  if (baseline_added) s.AddBaseline();
  for (const auto& [label, value] : std::vector<std::pair<std::string, double>>{
           {"0.0", 0.0}, {"0.1", 0.1}, {"0.2", 0.2}, {"0.5", 0.5}, {"1.0", 1.0}}) {
    if (!baseline_added && baseline.init.tau <= value + 1e-9) {
      s.AddBaseline();
      baseline_added = true;
      if (std::abs(baseline.init.tau - value) < 1e-9) continue;
    }
    s.Add(label, tau(value), "tau_" + label);
  }
  if (!baseline_added) s.AddBaseline();
}

// Figures pred_hidden_ablation, pred_output_width, pred_output_depth (predictor of both zeta_mu and
// zeta_Q). The paper's figures give the values only as axis labels; these bracket the baseline
// (hidden 4, one output layer of 20) by factors of 2: hidden 2 .. 32, width 10 .. 80, and depth as
// layers of 20 joined by '_' ("linear" = no hidden layer).
void SizeSuite(SuiteBuilder& s) {
  s.AddBaseline();
  for (int h : {2, 8, 16, 32})
    s.Add(fmt::format("hidden {}", h), [h](ModelConfig& c) { c.sizes.predictor_hidden = h; });
  for (int w : {10, 40, 80}) s.Add(fmt::format("width {}", w), [w](ModelConfig& c) { c.sizes.output_width = w; });
  const Edit linear = [](ModelConfig& c) { c.sizes.output_depth = 0; };
  s.Add("linear", linear, "depth_0");
  for (int d : {2, 3}) {
    std::string label = "20";
    for (int i = 1; i < d; ++i) label += "_20";
    const Edit depth = [d](ModelConfig& c) { c.sizes.output_depth = d; };
    s.Add(label, depth, fmt::format("depth_{}", d));
  }
}

// Figure final_comparisons (without "HW", the older hardware model) plus the two baselines of
// configs/models: parametric and constant velocity.
void FinalSuite(SuiteBuilder& s) {
  s.AddBaseline();
  s.Add("bline+", BlinePlus);
  // bline- = bline+ with the simplifications: No G (Q' only) and No Prior.
  s.Add("bline-", [](ModelConfig& c) {
    BlinePlus(c);
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
    c.structure.prior_inputs = false;
  });
  // bline fast = bline+ with tau 0.1 s, every output network linear, and the paper's sizes: init
  // network hidden 4, predictor hidden 2.
  s.Add("bline fast", [](ModelConfig& c) {
    BlinePlus(c);
    c.init.tau = 0.1;
    c.sizes.output_depth = 0;
    c.sizes.init_output = 0;
    c.sizes.init_hidden = 4;
    c.sizes.predictor_hidden = 2;
  });
  // bline without networks: trained fit constants, a constant q through G, P0 fixed as bline.
  s.Add("parametric", [](ModelConfig& c) {
    c.architecture.mean = c.architecture.uncertainty = NetKind::kNone;
    c.init.tau = -1.0;
  });
  s.Add("constant velocity", [](ModelConfig& c) {
    c.structure.dynamics = Dynamics::kConstantVelocity;
    c.structure.use_A = true;
    c.structure.use_G = false;
    c.structure.use_Qprime = true;
    c.structure.noise_form = belief::NoiseForm::kPsd;
    c.architecture.mean = c.architecture.uncertainty = NetKind::kNone;
    c.init.p0 = P0Mode::kMeta;
    c.init.p0_diagonal = true;
    c.init.tau = -1.0;
  });
}

// Small preset, sized in docs/learning.md ("Ablation", small preset arithmetic).
constexpr int kSmallEpochs = 10;
constexpr int kSmallBatch = 32;
constexpr double kSmallLr = 2e-3;
constexpr int kSmallTrain = 192;
constexpr int kSmallEval = 64;
constexpr double kSmallHorizonS = 2.5;
// Medium preset (docs/ablation.md, "Preset"): a training step costs ~3 s at any batch up to ~512 on
// 2 cores (dispatch-bound, docs/performance.md), so the budget is counted in Adam steps: 1,024
// trajectories of 5 s in batches of 256 for 10 epochs = 40 steps, float32, lr scaled with the batch
// (4e-3) and annealed by the cosine schedule.
constexpr int kMediumEpochs = 10;
constexpr int kMediumBatch = 256;
constexpr double kMediumLr = 4e-3;
constexpr int kMediumTrain = 1024;
constexpr int kMediumEval = 256;

}  // namespace

std::vector<std::string> AblationSuiteNames() {
  return {"structure", "architecture", "init", "loss", "tau", "size", "final"};
}

std::string AblationName(const std::string& label) {
  std::string out;
  for (size_t i = 0; i < label.size(); ++i) {
    const char ch = label[i];
    const auto u = static_cast<unsigned char>(ch);
    std::string piece;
    if (std::isalnum(u) || ch == '.') {
      piece = std::string(1, static_cast<char>(std::tolower(u)));
    } else if (ch == '+') {
      piece = "_plus";
    } else if (ch == '-' && i + 1 == label.size()) {
      piece = "_minus";
    } else {
      piece = "_";
    }
    for (char p : piece) {
      if (p == '_' && (out.empty() || out.back() == '_')) continue;  // collapse runs, no leading '_'
      out += p;
    }
  }
  while (!out.empty() && out.back() == '_') out.pop_back();
  return out.empty() ? "model" : out;
}

std::vector<AblationVariant> AblationSuite(const std::string& suite, const ModelConfig& baseline) {
  std::string error;
  if (!baseline.IsValid(&error)) throw std::invalid_argument("ablation baseline config is invalid: " + error);
  SuiteBuilder s(baseline);
  if (suite == "structure") {
    StructureSuite(s);
  } else if (suite == "architecture") {
    ArchitectureSuite(s);
  } else if (suite == "init") {
    InitSuite(s);
  } else if (suite == "loss") {
    LossSuite(s);
  } else if (suite == "tau") {
    TauSuite(s, baseline);
  } else if (suite == "size") {
    SizeSuite(s);
  } else if (suite == "final") {
    FinalSuite(s);
  } else {
    throw std::invalid_argument(
        fmt::format("unknown ablation suite '{}' (valid: {})", suite, fmt::join(AblationSuiteNames(), ", ")));
  }
  return s.Take();
}

std::vector<std::string> AblationPresetNames() { return {"small", "medium", "paper"}; }

AblationPreset GetAblationPreset(const std::string& name) {
  if (name == "paper") return {"paper", 50, 64, 1e-3, 0, 0, 5.0, std::nullopt, std::nullopt};
  if (name == "small")
    return {"small", kSmallEpochs, kSmallBatch, kSmallLr, kSmallTrain, kSmallEval, kSmallHorizonS, std::nullopt,
            std::nullopt};
  if (name == "medium")
    return {"medium", kMediumEpochs, kMediumBatch, kMediumLr, kMediumTrain, kMediumEval, 5.0, true, Schedule::kCosine};
  throw std::invalid_argument(
      fmt::format("unknown ablation preset '{}' (valid: {})", name, fmt::join(AblationPresetNames(), ", ")));
}

void ApplyPreset(const AblationPreset& preset, ModelConfig* config) {
  config->training.epochs = preset.epochs;
  config->training.batch = preset.batch;
  config->training.lr = preset.lr;
  config->training.groups = preset.groups;
  if (preset.float32) config->training.float32 = *preset.float32;
  if (preset.schedule) config->training.schedule = *preset.schedule;
}

}  // namespace beliefdrive::learn
