#include "beliefdrive/belief/risk.h"

#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

namespace beliefdrive::belief {

namespace {

struct NamedMeasure {
  RiskMeasure measure;
  std::string_view name;
};

constexpr std::array<NamedMeasure, 7> kMeasureNames = {{
    {RiskMeasure::kMean, "mean"},
    {RiskMeasure::kMax, "max"},
    {RiskMeasure::kMin, "min"},
    {RiskMeasure::kMedian, "median"},
    {RiskMeasure::kVaR, "var"},
    {RiskMeasure::kCVaR, "cvar"},
    {RiskMeasure::kCVaRExact, "cvar_exact"},
}};

// Stack buffer for n <= kRiskStackCapacity (the hot path); heap only beyond it.
template <class T>
T EvaluateRiskBuffered(std::span<const T> costs, const RiskOptions& options) noexcept {
  if (costs.size() <= kRiskStackCapacity) {
    std::array<T, kRiskStackCapacity> buffer;
    return EvaluateRisk<T>(costs, options, std::span<T>(buffer.data(), costs.size()));
  }
  try {
    std::vector<T> buffer(costs.size());
    return EvaluateRisk<T>(costs, options, std::span<T>(buffer));
  } catch (...) {  // allocation failure: fail safe (lethal), never throw from the hot path
    return std::numeric_limits<T>::infinity();
  }
}

}  // namespace

std::string_view RiskMeasureName(RiskMeasure measure) {
  for (const NamedMeasure& m : kMeasureNames)
    if (m.measure == measure) return m.name;
  return "unknown";
}

RiskMeasure ParseRiskMeasure(std::string_view name) {
  for (const NamedMeasure& m : kMeasureNames)
    if (m.name == name) return m.measure;
  std::string expected;
  for (const NamedMeasure& m : kMeasureNames) expected += (expected.empty() ? "" : ", ") + std::string(m.name);
  throw std::invalid_argument("unknown risk measure '" + std::string(name) + "' (expected one of: " + expected + ")");
}

bool RiskOptions::IsValid(std::string* error) const {
  if (!std::isfinite(alpha) || alpha < 0.0 || alpha > 1.0) {
    if (error != nullptr) *error = "risk alpha must be finite and in [0, 1], got " + std::to_string(alpha);
    return false;
  }
  return true;
}

double EvaluateRisk(std::span<const double> costs, const RiskOptions& options) noexcept {
  return EvaluateRiskBuffered(costs, options);
}

float EvaluateRisk(std::span<const float> costs, const RiskOptions& options) noexcept {
  return EvaluateRiskBuffered(costs, options);
}

}  // namespace beliefdrive::belief
