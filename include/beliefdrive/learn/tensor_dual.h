// A forward-mode dual number over torch::Tensor whose N directional derivatives are stacked in one
// tensor, so each model operation is a handful of tensor ops instead of N + 1 (math::Dual<Tensor, N>
// keeps N separate tensors). Constants carry no derivative tensor at all (undefined d = zero).
// Evaluating the templated vehicle model with it gives the same A and G as
// vehicle::ComputeBeliefJacobians (held to 1e-12 by hybrid_model_test.cc), about 3x cheaper in the
// training loop, and autograd flows through it like any tensor expression.
//
// Layout: v has the sample shape S (e.g. [B], or [] for a fit constant); d is [N, S...] or
// undefined. Derivative semantics follow math/dual.h (select/max/min take the active branch,
// sign has zero derivative).
#pragma once

#include <torch/torch.h>

#include <vector>

#include "beliefdrive/learn/torch_scalar.h"
#include "beliefdrive/vehicle/jacobians.h"

namespace beliefdrive::learn {

struct TensorDual {
  torch::Tensor v;  ///< value
  torch::Tensor d;  ///< [N, ...] derivatives, or undefined (all zero)

  TensorDual() = default;
  explicit TensorDual(torch::Tensor value) : v(std::move(value)) {}
  TensorDual(torch::Tensor value, torch::Tensor deriv) : v(std::move(value)), d(std::move(deriv)) {}
  /// Direction k of n: d = e_k broadcast to v's shape.
  static TensorDual Seed(const torch::Tensor& value, int k, int n) {
    std::vector<int64_t> shape{n};
    for (auto s : value.sizes()) shape.push_back(s);
    torch::Tensor d = torch::zeros(shape, value.options().requires_grad(false));
    d[k].fill_(1.0);
    return {value, d};
  }
  /// Derivative k (zeros shaped like v when undefined).
  torch::Tensor D(int k) const { return d.defined() ? d[k] : torch::zeros_like(v).detach(); }
};

namespace tensor_dual_detail {
inline torch::Tensor Add(const torch::Tensor& a, const torch::Tensor& b) {
  if (!a.defined()) return b;
  if (!b.defined()) return a;
  return a + b;
}
inline torch::Tensor Neg(const torch::Tensor& a) { return a.defined() ? -a : a; }
inline torch::Tensor Scale(const torch::Tensor& d, const torch::Tensor& s) { return d.defined() ? d * s : d; }
inline TensorDual Chain(const TensorDual& a, torch::Tensor value, const torch::Tensor& slope) {
  return {std::move(value), Scale(a.d, slope)};
}
}  // namespace tensor_dual_detail

inline TensorDual operator-(const TensorDual& a) { return {-a.v, tensor_dual_detail::Neg(a.d)}; }
inline TensorDual operator+(const TensorDual& a, const TensorDual& b) {
  return {a.v + b.v, tensor_dual_detail::Add(a.d, b.d)};
}
inline TensorDual operator-(const TensorDual& a, const TensorDual& b) {
  return {a.v - b.v, tensor_dual_detail::Add(a.d, tensor_dual_detail::Neg(b.d))};
}
inline TensorDual operator*(const TensorDual& a, const TensorDual& b) {
  using namespace tensor_dual_detail;
  return {a.v * b.v, Add(Scale(a.d, b.v), Scale(b.d, a.v))};
}
inline TensorDual operator/(const TensorDual& a, const TensorDual& b) {
  using namespace tensor_dual_detail;
  const torch::Tensor inv = 1.0 / b.v;
  const torch::Tensor v = a.v * inv;
  return {v, Scale(Add(a.d, Neg(Scale(b.d, v))), inv)};
}
inline TensorDual operator+(const TensorDual& a, const torch::Tensor& b) { return {a.v + b, a.d}; }
inline TensorDual operator+(const torch::Tensor& a, const TensorDual& b) { return {a + b.v, b.d}; }
inline TensorDual operator-(const TensorDual& a, const torch::Tensor& b) { return {a.v - b, a.d}; }
inline TensorDual operator-(const torch::Tensor& a, const TensorDual& b) {
  return {a - b.v, tensor_dual_detail::Neg(b.d)};
}
inline TensorDual operator*(const TensorDual& a, const torch::Tensor& b) {
  return {a.v * b, tensor_dual_detail::Scale(a.d, b)};
}
inline TensorDual operator*(const torch::Tensor& a, const TensorDual& b) { return b * a; }
inline TensorDual operator/(const TensorDual& a, const torch::Tensor& b) { return a * (1.0 / b); }
inline TensorDual operator/(const torch::Tensor& a, const TensorDual& b) { return TensorDual(a) / b; }

}  // namespace beliefdrive::learn

namespace beliefdrive::math {

template <>
struct ScalarOps<learn::TensorDual> {
  using D = learn::TensorDual;
  using T = torch::Tensor;
  using Mask = torch::Tensor;
  static D constant(const D& like, double v) { return D(torch::full_like(like.v, v).detach()); }
  static Mask less(const D& a, const D& b) { return a.v < b.v; }
  static Mask less_equal(const D& a, const D& b) { return a.v <= b.v; }
  static Mask logical_and(const Mask& a, const Mask& b) { return torch::logical_and(a, b); }
  static Mask logical_or(const Mask& a, const Mask& b) { return torch::logical_or(a, b); }
  static D select(const Mask& m, const D& a, const D& b) {
    D r(torch::where(m, a.v, b.v));
    if (a.d.defined() || b.d.defined()) {
      const T ad = a.d.defined() ? a.d : torch::zeros_like(b.d);
      const T bd = b.d.defined() ? b.d : torch::zeros_like(a.d);
      r.d = torch::where(m, ad, bd);
    }
    return r;
  }
  static D abs(const D& x) { return learn::tensor_dual_detail::Chain(x, torch::abs(x.v), torch::sign(x.v)); }
  static D sign(const D& x) { return D(torch::sign(x.v)); }
  static D sqrt(const D& x) {
    const T s = torch::sqrt(x.v);
    return learn::tensor_dual_detail::Chain(x, s, 0.5 / s);
  }
  static D exp(const D& x) {
    const T e = torch::exp(x.v);
    return learn::tensor_dual_detail::Chain(x, e, e);
  }
  static D log(const D& x) { return learn::tensor_dual_detail::Chain(x, torch::log(x.v), 1.0 / x.v); }
  static D sin(const D& x) { return learn::tensor_dual_detail::Chain(x, torch::sin(x.v), torch::cos(x.v)); }
  static D cos(const D& x) { return learn::tensor_dual_detail::Chain(x, torch::cos(x.v), -torch::sin(x.v)); }
  static D tan(const D& x) {
    const T t = torch::tan(x.v);
    return learn::tensor_dual_detail::Chain(x, t, 1.0 + t * t);
  }
  static D tanh(const D& x) {
    const T t = torch::tanh(x.v);
    return learn::tensor_dual_detail::Chain(x, t, 1.0 - t * t);
  }
  static D atan(const D& x) { return learn::tensor_dual_detail::Chain(x, torch::atan(x.v), 1.0 / (1.0 + x.v * x.v)); }
  static D atan2(const D& y, const D& x) {
    using namespace learn::tensor_dual_detail;
    const T inv = 1.0 / (x.v * x.v + y.v * y.v);
    return {torch::atan2(y.v, x.v), Scale(Add(Scale(y.d, x.v), Neg(Scale(x.d, y.v))), inv)};
  }
  static D max(const D& a, const D& b) { return select(a.v < b.v, b, a); }
  static D min(const D& a, const D& b) { return select(b.v < a.v, b, a); }
  static T value(const D& x) { return x.v; }
};

}  // namespace beliefdrive::math

namespace beliefdrive::learn {

/// A (4 x 4) and G (4 x M) of the belief dynamics, as vehicle::ComputeBeliefJacobians computes
/// them (same seeding: x~ directions first, then pi; total derivatives; zeta_mu held fixed), for a
/// pi list of any length, with the stacked-derivative dual. G[r][m] is the m-th pi entry.
struct TensorBeliefJacobians {
  vehicle::Mat<torch::Tensor, vehicle::kBeliefSize> A;  ///< views of one [4, 4, ...] tensor (torch_math::Stack returns it)
  std::array<std::vector<torch::Tensor>, vehicle::kBeliefSize> G;  ///< views of one [4, M, ...] tensor
};

inline TensorBeliefJacobians ComputeBeliefJacobiansStacked(const vehicle::Params<torch::Tensor>& p,
                                                           const vehicle::ModelOptions& opt,
                                                           const vehicle::State<torch::Tensor>& x,
                                                           const vehicle::Controls<torch::Tensor>& u,
                                                           const vehicle::TerrainInputs<torch::Tensor>& terrain,
                                                           const vehicle::LearnedTerms<torch::Tensor>& learned,
                                                           const std::vector<vehicle::PiVariable>& pi) {
  using namespace vehicle;
  // The positions p_x, p_y enter no rate (the terrain inputs are given, not functions of the state),
  // so, as in learn::DualBeliefJacobians, only yaw and v_x of x~ are seeded: their columns of A are
  // the identity's. 2 + M derivative rows instead of 4 + M.
  constexpr int kSeeded = 2;
  const int M = static_cast<int>(pi.size());
  const int n = kSeeded + M;
  State<TensorDual> xd;
  for (int k = 0; k < kStateSize; ++k) xd[k] = TensorDual(x[k]);
  xd[kYaw] = TensorDual::Seed(x[kYaw], 0, n);
  xd[kVx] = TensorDual::Seed(x[kVx], 1, n);
  for (int m = 0; m < M; ++m)
    if (pi[m].kind == PiVariable::Kind::kState) xd[pi[m].index] = TensorDual::Seed(x[pi[m].index], kSeeded + m, n);
  const StateTrig<TensorDual> trig = StateTrigOf(p, xd);  // once, for f^ and the body transform
  Forces<TensorDual> f = ParametricForces(p, opt, xd, u, terrain, trig);
  for (int k = 0; k < kForceSize; ++k) f[k] = f[k] + learned.force[k];
  for (int m = 0; m < M; ++m)
    if (pi[m].kind == PiVariable::Kind::kForce)
      f[pi[m].index] = f[pi[m].index] + TensorDual::Seed(torch::zeros_like(x[0]).detach(), kSeeded + m, n);
  const std::array<TensorDual, 6> body = BodyTransform(p, xd, f, terrain, opt.dt, trig);
  // The four rows' derivatives as one [4, n, ...] tensor: A = I + dt d/dx~, G = dt d/dpi, each
  // split into entries that torch_math::Stack turns back into the tensor without a re-stack.
  std::vector<torch::Tensor> rows;
  for (int r = 0; r < kBeliefSize; ++r) {
    const TensorDual& row = body[kBeliefStateIndex[r]];
    if (row.d.defined()) {
      rows.push_back(row.d);  // [n, S...]
    } else {
      std::vector<int64_t> shape{n};
      for (auto size : row.v.sizes()) shape.push_back(size);
      rows.push_back(torch::zeros(shape, row.v.options()));
    }
  }
  // Scaled after the split: each part stays within ATen's serial grain size at a batch of 2048.
  const torch::Tensor d = torch_math::StackEntries(std::move(rows));  // [4, n, S...], batch last as torch_math's
  std::vector<int64_t> eye_shape(static_cast<std::size_t>(d.dim()), 1);
  eye_shape[0] = eye_shape[1] = kBeliefSize;
  const torch::Tensor eye = torch::eye(kBeliefSize, d.options()).view(eye_shape);  // [4, 4, 1...]
  std::vector<int64_t> position_shape = d.narrow(1, 0, 2).sizes().vec();            // [4, 2, S...]
  TensorBeliefJacobians J;
  static_assert(kBelPx == 0 && kBelPy == 1 && kBelYaw == 2 && kBelVx == 3, "A's column order");
  torch_math::Unsplit(torch::cat({eye.narrow(1, 0, 2).expand(position_shape),
                                  d.narrow(1, 0, kSeeded) * opt.dt + eye.narrow(1, 2, 2)}, 1),
                      kBeliefSize, &J.A);
  if (M > 0) {
    belief::Mat<torch::Tensor, kBeliefSize, kMaxPi> g;
    torch_math::Unsplit(d.narrow(1, kSeeded, M) * opt.dt, M, &g);
    for (int r = 0; r < kBeliefSize; ++r) J.G[r].assign(g[r].begin(), g[r].begin() + M);
  }
  return J;
}

}  // namespace beliefdrive::learn
