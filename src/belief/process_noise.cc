#include "beliefdrive/belief/process_noise.h"

#include <stdexcept>
#include <string>

namespace beliefdrive::belief {

std::string_view NoiseFormName(NoiseForm form) {
  switch (form) {
    case NoiseForm::kPaper:
      return "paper";
    case NoiseForm::kPsd:
      return "psd";
  }
  return "unknown";
}

NoiseForm ParseNoiseForm(std::string_view name) {
  if (name == "paper") return NoiseForm::kPaper;
  if (name == "psd") return NoiseForm::kPsd;
  throw std::invalid_argument("unknown process-noise form '" + std::string(name) + "' (expected one of: paper, psd)");
}

bool ProcessNoiseOptions::IsValid(std::string* error) const {
  if (form != NoiseForm::kPaper && form != NoiseForm::kPsd) {
    if (error != nullptr) *error = "process-noise form is not one of paper, psd";
    return false;
  }
  if (!use_structured && !use_unstructured) {
    if (error != nullptr)
      *error = "process noise needs at least one term (use_structured or use_unstructured): Q would be zero";
    return false;
  }
  return true;
}

}  // namespace beliefdrive::belief
