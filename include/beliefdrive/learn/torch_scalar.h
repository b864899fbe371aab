// torch::Tensor as a model scalar (DESIGN.md 2.1): the templated vehicle model, its dual-number
// Jacobians and the belief math run on batches of samples held in 1-D tensors, with autograd
// flowing through the physics so that the fit constants in Params<torch::Tensor> are trainable.
// Masks are boolean tensors; select is torch::where (both branches are evaluated, and the
// gradient flows only through the selected one).
#pragma once

#include <ATen/TensorIterator.h>
#include <ATen/record_function.h>
#include <torch/torch.h>

#include "beliefdrive/belief/propagate.h"
#include "beliefdrive/learn_data/belief_step.h"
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

// ---- the belief step's 4 x 4 algebra as batched matrix products ----------------------------------
//
// The generic belief::Propagate and belief::WeightedGram (Q's G diag(w) G^T) compute each entry
// from scalar operations: on tensors that is ~200 and ~120 operator calls per step, and as many
// autograd nodes, where a training step at batch 64 is per-operator dispatch (docs/performance.md).
// These specialisations of the two linear-algebra primitives compute the same matrices as stacked
// [4, 4, B] products (batch last); what Q and P are (belief_step.h, propagate.h) stays written
// once. Declared here, with the Tensor scalar, so that every translation unit that instantiates the
// belief step on tensors uses them. They agree with the generic form to rounding (ATen's reduction
// order) and are exactly symmetric as it is: the upper triangle is computed and mirrored.

namespace beliefdrive::learn::torch_math {

/// The [R, C, ...] tensors that the last few Unsplit calls on this thread split into entries, and
/// those entries: Stack of exactly those entries (the same tensor objects) returns the tensor itself
/// instead of stacking them again. Equal in value (the entries are its views) and in gradient; at
/// batch 64 a re-stack of 16 entries costs ~35 operator calls and as many autograd nodes. The memo
/// holds the entries themselves, so no other tensor can take an entry's address while it is
/// compared; HybridBeliefModel::forward clears it when it returns (UnstackMemo::Scope).
struct UnstackMemo {
  static constexpr int kSlots = 8;
  struct Slot {
    torch::Tensor matrix;
    int rows = 0, cols = 0;
    std::array<torch::Tensor, 4 * kMaxPi> entries;
  };
  std::array<Slot, kSlots> slots;
  int next = 0;
  static UnstackMemo& ThisThread() {
    thread_local UnstackMemo memo;
    return memo;
  }
  void Clear() {
    for (Slot& slot : slots) slot = Slot{};
  }
  /// Clears this thread's memo on leaving the scope (also by an exception).
  struct Scope {
    Scope() = default;
    Scope(const Scope&) = delete;
    Scope& operator=(const Scope&) = delete;
    ~Scope() { ThisThread().Clear(); }
  };
};

/// Tensors stacked along a new dimension 0, broadcast to a common shape first where they differ.
inline torch::Tensor StackEntries(std::vector<torch::Tensor> v) {
  for (const torch::Tensor& t : v)
    if (t.sizes() != v.front().sizes()) {
      v = torch::broadcast_tensors(v);
      break;
    }
  return torch::stack(v, 0);
}

/// The entries of m ([R, cols, S...]: batch last) as contiguous views, row-major into out[r][c],
/// remembered for Stack.
template <std::size_t R, std::size_t C>
void Unsplit(const torch::Tensor& m, int cols, belief::Mat<torch::Tensor, R, C>* out) {
  static_assert(R * C <= 4 * kMaxPi, "UnstackMemo holds up to 4 x kMaxPi entries");
  TORCH_CHECK(m.size(0) == static_cast<int64_t>(R) && m.size(1) == cols, "Unsplit: shape");
  const std::vector<torch::Tensor> e = m.flatten(0, 1).unbind(0);
  UnstackMemo& memo = UnstackMemo::ThisThread();
  UnstackMemo::Slot& slot = memo.slots[static_cast<std::size_t>(memo.next)];
  memo.next = (memo.next + 1) % UnstackMemo::kSlots;
  slot.matrix = m;
  slot.rows = static_cast<int>(R);
  slot.cols = cols;
  for (std::size_t r = 0; r < R; ++r)
    for (int c = 0; c < cols; ++c) {
      const std::size_t k = r * static_cast<std::size_t>(cols) + static_cast<std::size_t>(c);
      (*out)[r][static_cast<std::size_t>(c)] = e[k];
      slot.entries[k] = e[k];
    }
}

/// The entries of M ([0, R) x [0, cols)) stacked into [R, cols, S...] (batch last, entries
/// broadcast to a common shape S first), or the tensor they were split from (Unsplit).
template <std::size_t R, std::size_t C>
torch::Tensor Stack(const belief::Mat<torch::Tensor, R, C>& M, int cols = static_cast<int>(C)) {
  for (const UnstackMemo::Slot& slot : UnstackMemo::ThisThread().slots) {
    bool same = slot.matrix.defined() && slot.rows == static_cast<int>(R) && slot.cols == cols;
    for (std::size_t r = 0; same && r < R; ++r)
      for (int c = 0; same && c < cols; ++c)
        same = M[r][static_cast<std::size_t>(c)].unsafeGetTensorImpl() ==
               slot.entries[r * static_cast<std::size_t>(cols) + static_cast<std::size_t>(c)].unsafeGetTensorImpl();
    if (same) return slot.matrix;
  }
  std::vector<torch::Tensor> v;
  v.reserve(R * C);
  for (std::size_t r = 0; r < R; ++r)
    for (int c = 0; c < cols; ++c) v.push_back(M[r][c]);
  return StackEntries(std::move(v)).unflatten(0, {static_cast<int64_t>(R), static_cast<int64_t>(cols)});
}

/// [4, 4, S...] -> SquareMat (contiguous views of one unbind), remembered for Stack.
inline belief::SquareMat<torch::Tensor, 4> Unstack(const torch::Tensor& m) {
  belief::SquareMat<torch::Tensor, 4> out;
  Unsplit(m, 4, &out);
  return out;
}

/// The product of a [R, K, S...] and b [K, C, S...] as one broadcast multiply and one sum over K,
/// vectorised over the batch (CPU matmul would run a small GEMM per batch entry: slower than the
/// 16 separate products at a batch of thousands). The [R, K, C, B] intermediate is computed in
/// batch chunks of at most ATen's grain size (32768 elements): a larger elementwise op is split
/// over the intra-op threads, and at these sizes the fork and join cost more than the work.
inline torch::Tensor Product(const torch::Tensor& a, const torch::Tensor& b) {
  auto full = [](const torch::Tensor& x, const torch::Tensor& y) { return (x.unsqueeze(2) * y.unsqueeze(0)).sum(1); };
  if (a.dim() != 3 || b.dim() != 3) return full(a, b);
  const int64_t batch = std::max(a.size(2), b.size(2));
  const int64_t chunk = std::max<int64_t>(1, at::internal::GRAIN_SIZE / (a.size(0) * a.size(1) * b.size(1)));
  if (batch <= chunk) return full(a, b);
  std::vector<torch::Tensor> parts;
  for (int64_t s0 = 0; s0 < batch; s0 += chunk) {
    const int64_t n = std::min(chunk, batch - s0);
    auto part = [&](const torch::Tensor& x) { return x.size(2) == 1 ? x : x.narrow(2, s0, n); };
    parts.push_back(full(part(a), part(b)));
  }
  return torch::cat(parts, 2);
}

/// m^T of [R, C, S...].
inline torch::Tensor Transposed(const torch::Tensor& m) { return m.transpose(0, 1); }

/// The upper triangle of m ([N, N, S...], diagonal included) mirrored into the lower: exactly
/// symmetric.
inline torch::Tensor MirrorUpper(const torch::Tensor& m) {
  std::vector<int64_t> shape(static_cast<std::size_t>(m.dim()), 1);
  shape[0] = m.size(0);
  shape[1] = m.size(1);
  const torch::Tensor upper = torch::ones({m.size(0), m.size(1)}, m.options().dtype(torch::kBool)).triu().view(shape);
  return torch::where(upper, m, Transposed(m));
}

}  // namespace beliefdrive::learn::torch_math

namespace beliefdrive::belief {

/// P+ = A P A^T + Q dt on stacked [4, 4, B] tensors (the generic Propagate's contract: Q's lower
/// triangle is not read, the result is exactly symmetric).
template <>
inline SquareMat<torch::Tensor, 4> Propagate<torch::Tensor, 4>(const SquareMat<torch::Tensor, 4>& P,
                                                             const SquareMat<torch::Tensor, 4>& A,
                                                             const SquareMat<torch::Tensor, 4>& Q, double dt) {
  RECORD_USER_SCOPE("bd::covariance");
  namespace tm = learn::torch_math;
  const torch::Tensor a = tm::Stack(A);
  const torch::Tensor apat = tm::Product(tm::Product(a, tm::Stack(P)), tm::Transposed(a));
  return tm::Unstack(tm::MirrorUpper(apat + tm::Stack(Q) * dt));  // Q's lower triangle is dropped with apat's
}

/// WeightedGram (matrix.h) as one stacked [4, M, B] x [M, 4, B] product.
template <>
inline SquareMat<torch::Tensor, 4> WeightedGram<torch::Tensor, 4, learn::kMaxPi>(
    const Mat<torch::Tensor, 4, learn::kMaxPi>& G, const Vec<torch::Tensor, learn::kMaxPi>& w, int used) {
  RECORD_USER_SCOPE("bd::covariance");
  namespace tm = learn::torch_math;
  const torch::Tensor g = tm::Stack(G, used);  // [4, M, B]
  const torch::Tensor wm = tm::StackEntries(std::vector<torch::Tensor>(w.begin(), w.begin() + used));  // [M, B]
  return tm::Unstack(tm::MirrorUpper(tm::Product(g * wm.unsqueeze(0), tm::Transposed(g))));
}

}  // namespace beliefdrive::belief
