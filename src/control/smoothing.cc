#include "beliefdrive/control/smoothing.h"

#include <algorithm>
#include <stdexcept>

#include <Eigen/Dense>

namespace beliefdrive::control {

bool SmoothingOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error != nullptr) *error = m;
    return false;
  };
  if (window < 3 || window % 2 == 0) return fail("smoothing.window: must be odd and >= 3, got " + std::to_string(window));
  if (order < 0 || order >= window)
    return fail("smoothing.order: must be in [0, window), got " + std::to_string(order));
  return true;
}

SavitzkyGolay::SavitzkyGolay(SmoothingOptions options) : options_(options) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
}

int SavitzkyGolay::Weights(int T, int t, std::vector<double>* weights) const {
  int window = std::min(options_.window, T % 2 == 1 ? T : T - 1);
  window = std::max(window, 1);
  const int order = std::min(options_.order, window - 1);
  const int half = window / 2;
  const int first = std::clamp(t - half, 0, std::max(T - window, 0));
  // Least squares on the local coordinate s = i - (t - first): the fitted value at s = 0 is
  // e_0^T (V^T V)^-1 V^T y, with V the Vandermonde matrix of the window.
  Eigen::MatrixXd V(window, order + 1);
  for (int i = 0; i < window; ++i) {
    const double s = static_cast<double>(i - (t - first));
    double p = 1.0;
    for (int k = 0; k <= order; ++k, p *= s) V(i, k) = p;
  }
  const Eigen::MatrixXd pinv = V.completeOrthogonalDecomposition().pseudoInverse();
  weights->assign(static_cast<std::size_t>(window), 0.0);
  for (int i = 0; i < window; ++i) (*weights)[static_cast<std::size_t>(i)] = pinv(0, i);
  return first;
}

void SavitzkyGolay::Apply(std::span<double> values, int T, int U) {
  if (!options_.enabled || T < 2) return;
  if (values.size() != static_cast<std::size_t>(T) * static_cast<std::size_t>(U))
    throw std::invalid_argument("SavitzkyGolay::Apply: values size disagrees with T x U");
  if (T != cached_T_) {
    std::vector<double> w;
    first_.assign(static_cast<std::size_t>(T), Weights(T, 0, &w));
    effective_window_ = static_cast<int>(w.size());
    weights_.assign(static_cast<std::size_t>(T) * effective_window_, 0.0);
    for (int t = 0; t < T; ++t) {
      first_[static_cast<std::size_t>(t)] = Weights(T, t, &w);
      std::copy(w.begin(), w.end(), weights_.begin() + static_cast<std::ptrdiff_t>(t) * effective_window_);
    }
    scratch_.resize(values.size());
    cached_T_ = T;
  }
  std::copy(values.begin(), values.end(), scratch_.begin());
  for (int t = 0; t < T; ++t) {
    const double* w = weights_.data() + static_cast<std::size_t>(t) * effective_window_;
    const int first = first_[static_cast<std::size_t>(t)];
    for (int k = 0; k < U; ++k) {
      double acc = 0.0;
      for (int i = 0; i < effective_window_; ++i) acc += w[i] * scratch_[static_cast<std::size_t>(first + i) * U + k];
      values[static_cast<std::size_t>(t) * U + k] = acc;
    }
  }
}

}  // namespace beliefdrive::control
