// A batched reverse-mode scalar for the templated model code: math::TapeVar<F> is one value per
// row of a batch (F = float or double), and every operation on it appends a node to a Tape that
// stores the node's values for all rows. Tape::Backward then sweeps the nodes in reverse and
// accumulates the adjoints, so one recorded evaluation gives the vector-Jacobian product of any
// outputs with respect to every input.
//
// Why: training runs the vehicle physics and its written-out Jacobians (vehicle/model.h,
// vehicle/jacobians.h) on torch tensors, one operator call per scalar operation, ~1,100 calls
// forward and ~2,000 backward per horizon step, each costing ~0.8 us of dispatch and autograd
// bookkeeping for a few hundred rows of work (docs/performance.md). On the tape the same operation
// costs a loop over the rows; learn/fused_physics.h wraps it in one autograd function per step
// part. Gradients follow torch's conventions where those are a choice: max/min split the gradient
// between equal arguments, abs and sign have zero gradient at 0, select passes it to the chosen
// branch only.
//
// No LibTorch. Not thread-safe: a tape and its variables belong to one thread.
#pragma once

#include <cassert>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <utility>
#include <vector>

#include "beliefdrive/math/scalar.h"

namespace beliefdrive::math {

template <class F>
class Tape;

/// A value of every row of the tape's batch: a node index on `tape`.
template <class F>
struct TapeVar {
  Tape<F>* tape = nullptr;
  int32_t id = -1;
};

/// A boolean of every row (comparisons; not differentiable).
template <class F>
struct TapeMask {
  Tape<F>* tape = nullptr;
  int32_t id = -1;
};

template <class F>
class Tape {
 public:
  enum class Op : uint8_t {
    kLeaf, kAdd, kSub, kMul, kDiv, kNeg, kAbs, kSign, kSqrt, kExp, kLog, kSin, kCos, kTan, kTanh, kAtan,
    kAtan2, kMax, kMin, kSelect,
  };

  /// Clears the tape for `rows` rows, keeping its memory.
  void Reset(int rows) {
    assert(rows >= 1);
    rows_ = rows;
    nodes_.clear();
    values_.clear();
    masks_.clear();
    mask_count_ = 0;
  }
  int rows() const { return rows_; }
  int32_t size() const { return static_cast<int32_t>(nodes_.size()); }
  const F* values(int32_t id) const { return values_.data() + static_cast<std::size_t>(id) * rows_; }

  /// A leaf from rows values at `data` with element stride `stride` (0: one value for all rows).
  template <class Src>
  TapeVar<F> Leaf(const Src* data, int64_t stride) {
    const int32_t id = Push(Op::kLeaf, -1, -1, -1);
    F* v = Values(id);
    for (int r = 0; r < rows_; ++r) v[r] = static_cast<F>(data[r * stride]);
    return {this, id};
  }
  TapeVar<F> Constant(double value) {
    const int32_t id = Push(Op::kLeaf, -1, -1, -1);
    F* v = Values(id);
    const F c = static_cast<F>(value);
    for (int r = 0; r < rows_; ++r) v[r] = c;
    return {this, id};
  }

  TapeVar<F> Binary(Op op, TapeVar<F> a, TapeVar<F> b) {
    const int32_t id = Push(op, a.id, b.id, -1);
    F* o = Values(id);
    const F* x = values(a.id);
    const F* y = values(b.id);
    const int n = rows_;
    switch (op) {
      case Op::kAdd: for (int r = 0; r < n; ++r) o[r] = x[r] + y[r]; break;
      case Op::kSub: for (int r = 0; r < n; ++r) o[r] = x[r] - y[r]; break;
      case Op::kMul: for (int r = 0; r < n; ++r) o[r] = x[r] * y[r]; break;
      case Op::kDiv: for (int r = 0; r < n; ++r) o[r] = x[r] / y[r]; break;
      case Op::kAtan2: for (int r = 0; r < n; ++r) o[r] = std::atan2(x[r], y[r]); break;
      case Op::kMax: for (int r = 0; r < n; ++r) o[r] = std::isnan(x[r]) || x[r] > y[r] ? x[r] : y[r]; break;
      case Op::kMin: for (int r = 0; r < n; ++r) o[r] = std::isnan(x[r]) || x[r] < y[r] ? x[r] : y[r]; break;
      default: assert(false);
    }
    return {this, id};
  }

  TapeVar<F> Unary(Op op, TapeVar<F> a) {
    const int32_t id = Push(op, a.id, -1, -1);
    F* o = Values(id);
    const F* x = values(a.id);
    const int n = rows_;
    switch (op) {
      case Op::kNeg: for (int r = 0; r < n; ++r) o[r] = -x[r]; break;
      case Op::kAbs: for (int r = 0; r < n; ++r) o[r] = std::abs(x[r]); break;
      case Op::kSign: for (int r = 0; r < n; ++r) o[r] = static_cast<F>((x[r] > 0) - (x[r] < 0)); break;
      case Op::kSqrt: for (int r = 0; r < n; ++r) o[r] = std::sqrt(x[r]); break;
      case Op::kExp: for (int r = 0; r < n; ++r) o[r] = std::exp(x[r]); break;
      case Op::kLog: for (int r = 0; r < n; ++r) o[r] = std::log(x[r]); break;
      case Op::kSin: for (int r = 0; r < n; ++r) o[r] = std::sin(x[r]); break;
      case Op::kCos: for (int r = 0; r < n; ++r) o[r] = std::cos(x[r]); break;
      case Op::kTan: for (int r = 0; r < n; ++r) o[r] = std::tan(x[r]); break;
      case Op::kTanh: for (int r = 0; r < n; ++r) o[r] = std::tanh(x[r]); break;
      case Op::kAtan: for (int r = 0; r < n; ++r) o[r] = std::atan(x[r]); break;
      default: assert(false);
    }
    return {this, id};
  }

  TapeVar<F> Select(TapeMask<F> m, TapeVar<F> a, TapeVar<F> b) {
    const int32_t id = Push(Op::kSelect, a.id, b.id, m.id);
    F* o = Values(id);
    const uint8_t* k = mask(m.id);
    const F* x = values(a.id);
    const F* y = values(b.id);
    for (int r = 0; r < rows_; ++r) o[r] = k[r] ? x[r] : y[r];
    return {this, id};
  }

  enum class Compare : uint8_t { kLess, kLessEqual, kAnd, kOr };
  /// a < b, a <= b on values; and / or on masks (then a, b are mask ids).
  TapeMask<F> MaskOf(Compare c, int32_t a, int32_t b) {
    const int32_t id = mask_count_++;
    masks_.resize(static_cast<std::size_t>(mask_count_) * rows_);
    uint8_t* o = masks_.data() + static_cast<std::size_t>(id) * rows_;
    const int n = rows_;
    if (c == Compare::kLess || c == Compare::kLessEqual) {
      const F* x = values(a);
      const F* y = values(b);
      if (c == Compare::kLess) for (int r = 0; r < n; ++r) o[r] = x[r] < y[r];
      else for (int r = 0; r < n; ++r) o[r] = x[r] <= y[r];
    } else {
      const uint8_t* x = mask(a);
      const uint8_t* y = mask(b);
      if (c == Compare::kAnd) for (int r = 0; r < n; ++r) o[r] = x[r] && y[r];
      else for (int r = 0; r < n; ++r) o[r] = x[r] || y[r];
    }
    return {this, id};
  }

  /// Reverse sweep: on entry adjoint[id * rows + r] holds d(loss)/d(node id, row r) for the seeded
  /// outputs (zero elsewhere; sized size() * rows()); on return it holds it for every node.
  void Backward(std::vector<F>* adjoint) {
    assert(adjoint->size() == values_.size());
    F* adj = adjoint->data();
    const int n = rows_;
    std::vector<uint8_t>& touched = touched_;  // whether a node has received an adjoint
    touched.assign(nodes_.size(), 0);
    for (int32_t id = size() - 1; id >= 0; --id) {
      const Node& nd = nodes_[static_cast<std::size_t>(id)];
      if (nd.op == Op::kLeaf) continue;
      const F* g = adj + static_cast<std::size_t>(id) * n;
      if (!touched[static_cast<std::size_t>(id)]) {
        bool any = false;
        for (int r = 0; r < n && !any; ++r) any = g[r] != F(0);
        if (!any) continue;
      }
      const F* out = values(id);
      F* ga = adj + static_cast<std::size_t>(nd.a) * n;
      const F* x = values(nd.a);
      touched[static_cast<std::size_t>(nd.a)] = 1;
      F* gb = nullptr;
      const F* y = nullptr;
      if (nd.b >= 0) {
        gb = adj + static_cast<std::size_t>(nd.b) * n;
        y = values(nd.b);
        touched[static_cast<std::size_t>(nd.b)] = 1;
      }
      switch (nd.op) {
        case Op::kAdd: for (int r = 0; r < n; ++r) { ga[r] += g[r]; gb[r] += g[r]; } break;
        case Op::kSub: for (int r = 0; r < n; ++r) { ga[r] += g[r]; gb[r] -= g[r]; } break;
        case Op::kMul: for (int r = 0; r < n; ++r) { ga[r] += g[r] * y[r]; gb[r] += g[r] * x[r]; } break;
        case Op::kDiv:
          for (int r = 0; r < n; ++r) {
            const F q = g[r] / y[r];
            ga[r] += q;
            gb[r] -= q * out[r];
          }
          break;
        case Op::kAtan2:
          for (int r = 0; r < n; ++r) {
            const F d = x[r] * x[r] + y[r] * y[r];
            ga[r] += g[r] * y[r] / d;
            gb[r] -= g[r] * x[r] / d;
          }
          break;
        case Op::kMax:
        case Op::kMin:
          for (int r = 0; r < n; ++r) {
            if (x[r] == y[r]) {
              ga[r] += g[r] / 2;
              gb[r] += g[r] / 2;
            } else if ((nd.op == Op::kMax) == (x[r] > y[r])) {
              ga[r] += g[r];
            } else {
              gb[r] += g[r];
            }
          }
          break;
        case Op::kSelect: {
          const uint8_t* k = mask(nd.mask);
          for (int r = 0; r < n; ++r) (k[r] ? ga[r] : gb[r]) += g[r];
          break;
        }
        case Op::kNeg: for (int r = 0; r < n; ++r) ga[r] -= g[r]; break;
        case Op::kAbs: for (int r = 0; r < n; ++r) ga[r] += g[r] * static_cast<F>((x[r] > 0) - (x[r] < 0)); break;
        case Op::kSign: break;
        case Op::kSqrt: for (int r = 0; r < n; ++r) ga[r] += g[r] / (2 * out[r]); break;
        case Op::kExp: for (int r = 0; r < n; ++r) ga[r] += g[r] * out[r]; break;
        case Op::kLog: for (int r = 0; r < n; ++r) ga[r] += g[r] / x[r]; break;
        case Op::kSin: for (int r = 0; r < n; ++r) ga[r] += g[r] * std::cos(x[r]); break;
        case Op::kCos: for (int r = 0; r < n; ++r) ga[r] -= g[r] * std::sin(x[r]); break;
        case Op::kTan: for (int r = 0; r < n; ++r) ga[r] += g[r] * (1 + out[r] * out[r]); break;
        case Op::kTanh: for (int r = 0; r < n; ++r) ga[r] += g[r] * (1 - out[r] * out[r]); break;
        case Op::kAtan: for (int r = 0; r < n; ++r) ga[r] += g[r] / (1 + x[r] * x[r]); break;
        case Op::kLeaf: break;
      }
    }
  }

 private:
  struct Node {
    Op op;
    int32_t a, b, mask;
  };
  int32_t Push(Op op, int32_t a, int32_t b, int32_t m) {
    nodes_.push_back({op, a, b, m});
    values_.resize(nodes_.size() * static_cast<std::size_t>(rows_));
    return static_cast<int32_t>(nodes_.size()) - 1;
  }
  F* Values(int32_t id) { return values_.data() + static_cast<std::size_t>(id) * rows_; }
  const uint8_t* mask(int32_t id) const { return masks_.data() + static_cast<std::size_t>(id) * rows_; }

  int rows_ = 1;
  std::vector<Node> nodes_;
  std::vector<F> values_;   ///< node-major: node id's rows at [id * rows, (id + 1) * rows)
  std::vector<uint8_t> masks_;
  int32_t mask_count_ = 0;
  std::vector<uint8_t> touched_;  ///< Backward's scratch, kept for its capacity
};

template <class F>
TapeVar<F> operator+(TapeVar<F> a, TapeVar<F> b) { return a.tape->Binary(Tape<F>::Op::kAdd, a, b); }
template <class F>
TapeVar<F> operator-(TapeVar<F> a, TapeVar<F> b) { return a.tape->Binary(Tape<F>::Op::kSub, a, b); }
template <class F>
TapeVar<F> operator*(TapeVar<F> a, TapeVar<F> b) { return a.tape->Binary(Tape<F>::Op::kMul, a, b); }
template <class F>
TapeVar<F> operator/(TapeVar<F> a, TapeVar<F> b) { return a.tape->Binary(Tape<F>::Op::kDiv, a, b); }
template <class F>
TapeVar<F> operator-(TapeVar<F> a) { return a.tape->Unary(Tape<F>::Op::kNeg, a); }
template <class F>
TapeVar<F>& operator+=(TapeVar<F>& a, TapeVar<F> b) { return a = a + b; }
template <class F>
TapeVar<F>& operator-=(TapeVar<F>& a, TapeVar<F> b) { return a = a - b; }
template <class F>
TapeVar<F>& operator*=(TapeVar<F>& a, TapeVar<F> b) { return a = a * b; }

template <class F>
struct ScalarOps<TapeVar<F>> {
  using T = TapeVar<F>;
  using Mask = TapeMask<F>;
  using Op = typename Tape<F>::Op;
  using Compare = typename Tape<F>::Compare;
  static T constant(const T& like, double v) { return like.tape->Constant(v); }
  static Mask less(const T& a, const T& b) { return a.tape->MaskOf(Compare::kLess, a.id, b.id); }
  static Mask less_equal(const T& a, const T& b) { return a.tape->MaskOf(Compare::kLessEqual, a.id, b.id); }
  static Mask logical_and(const Mask& a, const Mask& b) { return a.tape->MaskOf(Compare::kAnd, a.id, b.id); }
  static Mask logical_or(const Mask& a, const Mask& b) { return a.tape->MaskOf(Compare::kOr, a.id, b.id); }
  static T select(const Mask& m, const T& a, const T& b) { return a.tape->Select(m, a, b); }
  static T abs(const T& x) { return x.tape->Unary(Op::kAbs, x); }
  static T sign(const T& x) { return x.tape->Unary(Op::kSign, x); }
  static T sqrt(const T& x) { return x.tape->Unary(Op::kSqrt, x); }
  static T exp(const T& x) { return x.tape->Unary(Op::kExp, x); }
  static T log(const T& x) { return x.tape->Unary(Op::kLog, x); }
  static T sin(const T& x) { return x.tape->Unary(Op::kSin, x); }
  static T cos(const T& x) { return x.tape->Unary(Op::kCos, x); }
  static T tan(const T& x) { return x.tape->Unary(Op::kTan, x); }
  static T tanh(const T& x) { return x.tape->Unary(Op::kTanh, x); }
  static T atan(const T& x) { return x.tape->Unary(Op::kAtan, x); }
  static T atan2(const T& y, const T& x) { return y.tape->Binary(Op::kAtan2, y, x); }
  static T max(const T& a, const T& b) { return a.tape->Binary(Op::kMax, a, b); }
  static T min(const T& a, const T& b) { return a.tape->Binary(Op::kMin, a, b); }
  static T value(const T& x) { return x; }
};

}  // namespace beliefdrive::math
