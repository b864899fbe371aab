// The paper's ablation study ("Multistep Belief Space Dynamics Learning", section "Ablation
// Studies", figures structure_ablation_results and model_complexity_ablation) as suites of model
// configs: each variant is the baseline with the documented field(s) changed (docs/learning.md,
// "Ablation"), and every suite contains the baseline ("bline") as its reference. Run with
// `beliefdrive ablate`.
//
// This header does not depend on LibTorch.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "beliefdrive/learn_data/model_config.h"

namespace beliefdrive::learn {

/// One model of a suite.
struct AblationVariant {
  std::string label;   ///< the paper's key, e.g. "No A", "TA Full", "bline+" (box-plot label)
  ModelConfig config;  ///< config.name: filesystem-safe form of the label (output directory name)
};

/// The suites, in the paper's order: structure, architecture, init, loss, tau, size, final.
std::vector<std::string> AblationSuiteNames();

/// The variants of `suite` as modifications of `baseline` (normally configs/models/bline.yaml);
/// training settings (epochs, batch, lr, ...) are carried over from it. The first variant is the
/// baseline itself, renamed "bline", except in the tau suite, which is ordered by tau with the
/// baseline at its own tau. Every returned config is valid.
/// @throws std::invalid_argument for an unknown suite (the message lists the valid names) or a
///         baseline that is invalid.
std::vector<AblationVariant> AblationSuite(const std::string& suite, const ModelConfig& baseline);

/// Filesystem-safe name of a label: lower case, '+' -> "_plus", a trailing '-' -> "_minus",
/// every other character outside [a-z0-9._] -> '_' (runs collapsed), e.g. "bline+" -> "bline_plus",
/// "TA Full" -> "ta_full".
std::string AblationName(const std::string& label);

/// Training / evaluation budget of an ablation run.
struct AblationPreset {
  std::string name;
  int epochs = 50;
  int batch = 64;
  double lr = 1e-3;
  int max_train_trajectories = 0;  ///< 0: all; else an evenly spaced subset of the training set
  int max_eval_trajectories = 0;   ///< 0: all; same for the validation and the test sets
  double horizon_s = 5.0;          ///< prediction horizon T [s] (a multiple of dt)
  std::optional<bool> float32;       ///< training.float32; unset: the baseline's
  std::optional<Schedule> schedule;  ///< training.schedule; unset: the baseline's
  /// training.groups. The presets take the paper's fresh gradient at every step (1), so that
  /// their results do not depend on the baseline file's grouping.
  int groups = 1;
};

/// "paper" (50 epochs, batch 64, lr 1e-3, all data, T = 5 s), "small" (sized so that the
/// largest suite finishes in < 45 min on 2 CPU cores) or "medium" (the paper's 5 s horizon with
/// large float32 batches and a cosine schedule, ~3 min per variant on one core; docs/ablation.md).
/// @throws std::invalid_argument for another name (the message lists the valid ones).
AblationPreset GetAblationPreset(const std::string& name);

/// Names accepted by GetAblationPreset.
std::vector<std::string> AblationPresetNames();

/// Sets config->training.epochs, batch, lr and groups from the preset, and float32 and the
/// schedule where the preset sets them.
void ApplyPreset(const AblationPreset& preset, ModelConfig* config);

}  // namespace beliefdrive::learn
