// torch::Tensor as a model scalar (DESIGN.md 2.1): the templated vehicle model, its dual-number
// Jacobians and the belief math run on batches of samples held in 1-D tensors, with autograd
// flowing through the physics so that the fit constants in Params<torch::Tensor> are trainable.
// Masks are boolean tensors; select is torch::where (both branches are evaluated, and the
// gradient flows only through the selected one).
#pragma once

#include <torch/torch.h>

#include "beliefdrive/math/scalar.h"
#include "beliefdrive/vehicle/params.h"

namespace beliefdrive::math {

template <>
struct ScalarOps<torch::Tensor> {
  using T = torch::Tensor;
  using Mask = torch::Tensor;
  static T constant(const T& like, double v) { return torch::full_like(like, v).detach(); }
  static Mask less(const T& a, const T& b) { return a < b; }
  static Mask less_equal(const T& a, const T& b) { return a <= b; }
  static Mask logical_and(const Mask& a, const Mask& b) { return torch::logical_and(a, b); }
  static Mask logical_or(const Mask& a, const Mask& b) { return torch::logical_or(a, b); }
  static T select(const Mask& m, const T& a, const T& b) { return torch::where(m, a, b); }
  static T abs(const T& x) { return torch::abs(x); }
  static T sign(const T& x) { return torch::sign(x); }
  static T sqrt(const T& x) { return torch::sqrt(x); }
  static T exp(const T& x) { return torch::exp(x); }
  static T log(const T& x) { return torch::log(x); }
  static T sin(const T& x) { return torch::sin(x); }
  static T cos(const T& x) { return torch::cos(x); }
  static T tan(const T& x) { return torch::tan(x); }
  static T tanh(const T& x) { return torch::tanh(x); }
  static T atan(const T& x) { return torch::atan(x); }
  static T atan2(const T& y, const T& x) { return torch::atan2(y, x); }
  static T max(const T& a, const T& b) { return torch::maximum(a, b); }
  static T min(const T& a, const T& b) { return torch::minimum(a, b); }
  static T value(const T& x) { return x; }
};

}  // namespace beliefdrive::math

namespace beliefdrive::learn {

/// Params as 0-d tensors (broadcast against any batch), each a leaf that requires grad when
/// `trainable`: the fit constants the learn module optimises.
inline vehicle::Params<torch::Tensor> TensorParams(const vehicle::Params<double>& p, torch::Dtype dtype,
                                                   bool trainable) {
  vehicle::Params<torch::Tensor> out;
  vehicle::Params<double> copy = p;
  std::vector<double> values;
  vehicle::ForEachParam(copy, [&](std::string_view, double& v) { values.push_back(v); });
  size_t k = 0;
  vehicle::ForEachParam(out, [&](std::string_view, torch::Tensor& v) {
    v = torch::tensor(values[k++], torch::TensorOptions().dtype(dtype)).requires_grad_(trainable);
  });
  return out;
}

}  // namespace beliefdrive::learn
