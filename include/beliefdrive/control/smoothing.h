// Savitzky-Golay smoothing of a control sequence along time (MPPI's optional update filter).
//
// At each step t the sequence is replaced by the value at t of the least-squares polynomial of
// degree `order` fitted to the `window` samples around t (window odd). Near the ends the window is
// shifted inside the sequence (not padded), so a polynomial of degree <= order passes through
// unchanged everywhere. The weights depend only on (window, order, T) and are computed once per T.
#pragma once

#include <span>
#include <string>
#include <vector>

namespace beliefdrive::control {

struct SmoothingOptions {
  bool enabled = false;
  int window = 9;  ///< samples, odd, >= 3
  int order = 2;   ///< polynomial degree, 0 <= order < window

  /// False with a reason naming the field (smoothing.window / smoothing.order) otherwise.
  bool IsValid(std::string* error) const;
};

class SavitzkyGolay {
 public:
  /// @throws std::invalid_argument for invalid options.
  explicit SavitzkyGolay(SmoothingOptions options);

  /// Smooths `values` [T][U] (time major) in place along t, per control. A sequence shorter than
  /// the window is fitted with the largest odd window that fits (degree reduced to fit).
  /// No-op when disabled. Allocates only when T changes.
  void Apply(std::span<double> values, int T, int U);

  /// The weights for step t of a length-T sequence: values_out[t] = sum_i w[i] values[first + i].
  /// Returns first; fills `weights` (window entries). For tests.
  int Weights(int T, int t, std::vector<double>* weights) const;

 private:
  SmoothingOptions options_;
  int cached_T_ = -1;
  int effective_window_ = 0;
  std::vector<double> weights_;  ///< [T][window]
  std::vector<int> first_;       ///< [T]
  std::vector<double> scratch_;
};

}  // namespace beliefdrive::control
