// A small evaluator of the learned networks without LibTorch (DESIGN.md 6a): dense layers with tanh
// between them, the LSTM cell and the init network, evaluated on a lane type T that is one SIMD
// register of samples (xsimd::batch<S>, structure of arrays: one T holds one activation for
// batch::size samples) or a plain float/double. Weights are S (float or double), read from the
// model file by the names documented in docs/runtime.md (the torch::nn::Module parameter names).
// Evaluation never allocates: activations live in caller-provided scratch of T.
//
// Semantics (as torch::nn):
//   Dense:    y = W x + b, W [out][in] row-major
//   Mlp:      Dense, tanh, Dense, tanh, ..., Dense (no activation after the last layer)
//   LstmCell: gates = W_ih x + W_hh h + (b_ih + b_hh), chunks (i, f, g, o) of H each;
//             c' = sigmoid(f) c + sigmoid(i) tanh(g), h' = sigmoid(o) tanh(c')
//   StepNet:  LSTM: cell on x, then the Mlp head on [x, h']; FNN: the Mlp head on x
//   InitNet:  the LSTM (hidden Hi) over a sequence from h = c = 0, then the Mlp head on the last h
#pragma once

#include <algorithm>
#include <string>
#include <vector>

#include <xsimd/xsimd.hpp>

#include "beliefdrive/math/scalar.h"

namespace beliefdrive::runtime {

/// a * b + c; a fused multiply-add on SIMD batches (one rounding), two operations otherwise.
template <class T>
inline T MulAdd(const T& a, const T& b, const T& c) {
  return a * b + c;
}
template <class S, class A>
inline xsimd::batch<S, A> MulAdd(const xsimd::batch<S, A>& a, const xsimd::batch<S, A>& b, const xsimd::batch<S, A>& c) {
  return xsimd::fma(a, b, c);
}

template <class S>
struct DenseLayer {
  int in = 0, out = 0;
  std::vector<S> weight;  ///< [out][in] row-major
  std::vector<S> bias;    ///< [out]
};

template <class S>
struct Mlp {
  std::vector<DenseLayer<S>> layers;
  bool empty() const { return layers.empty(); }
  int in() const { return layers.front().in; }
  int out() const { return layers.back().out; }
  int max_width() const {
    int w = 0;
    for (const auto& l : layers) w = std::max({w, l.in, l.out});
    return w;
  }
};

template <class S>
struct LstmCell {
  int in = 0, hidden = 0;
  std::vector<S> w_ih;  ///< [4H][in]
  std::vector<S> w_hh;  ///< [4H][H]
  std::vector<S> bias;  ///< [4H]: b_ih + b_hh
};

/// zeta_mu or zeta_Q.
template <class S>
struct StepNet {
  bool present = false;
  bool recurrent = false;  ///< LSTM / I-LSTM (cell + head) or FNN (head only)
  LstmCell<S> cell;
  Mlp<S> head;
  int hidden() const { return recurrent ? cell.hidden : 0; }
  int out() const { return head.out(); }
};

template <class S>
struct InitNet {
  bool present = false;
  LstmCell<S> lstm;
  Mlp<S> head;
};

// ---- evaluation ------------------------------------------------------------------------------

/// out[o] = act(W x + b)[o]. Accumulates eight outputs at a time so each input is loaded once per
/// eight FMAs (weights are scalar broadcasts). `in` and `out` must not overlap.
template <class T, class S>
void DenseForward(const DenseLayer<S>& l, const T* in, T* out, bool apply_tanh) {
  constexpr int kChunk = 8;
  int o = 0;
  for (; o + kChunk <= l.out; o += kChunk) {
    T acc[kChunk];
    for (int k = 0; k < kChunk; ++k) acc[k] = T(l.bias[o + k]);
    const S* w = l.weight.data() + static_cast<std::ptrdiff_t>(o) * l.in;
    for (int i = 0; i < l.in; ++i) {
      const T x = in[i];
      for (int k = 0; k < kChunk; ++k) acc[k] = MulAdd(T(w[k * l.in + i]), x, acc[k]);
    }
    for (int k = 0; k < kChunk; ++k) out[o + k] = apply_tanh ? math::tanh(acc[k]) : acc[k];
  }
  for (; o < l.out; ++o) {
    T acc = T(l.bias[o]);
    const S* w = l.weight.data() + static_cast<std::ptrdiff_t>(o) * l.in;
    for (int i = 0; i < l.in; ++i) acc = MulAdd(T(w[i]), in[i], acc);
    out[o] = apply_tanh ? math::tanh(acc) : acc;
  }
}

/// Mlp forward: x (net.in()) -> out (net.out()); scratch holds 2 * max_width() lanes.
template <class T, class S>
void MlpForward(const Mlp<S>& net, const T* x, T* out, T* scratch) {
  const int width = net.max_width();
  T* buf[2] = {scratch, scratch + width};
  const T* cur = x;
  for (std::size_t i = 0; i < net.layers.size(); ++i) {
    const bool last = i + 1 == net.layers.size();
    T* dst = last ? out : buf[i % 2];
    DenseForward(net.layers[i], cur, dst, !last);
    cur = dst;
  }
}

/// One LSTM cell step: h, c (hidden lanes each) updated in place; gates holds 4 * hidden lanes.
template <class T, class S>
void LstmStep(const LstmCell<S>& cell, const T* x, T* h, T* c, T* gates) {
  const int H = cell.hidden;
  for (int g = 0; g < 4 * H; ++g) {
    T acc = T(cell.bias[g]);
    const S* wi = cell.w_ih.data() + static_cast<std::ptrdiff_t>(g) * cell.in;
    for (int i = 0; i < cell.in; ++i) acc = MulAdd(T(wi[i]), x[i], acc);
    const S* wh = cell.w_hh.data() + static_cast<std::ptrdiff_t>(g) * H;
    for (int k = 0; k < H; ++k) acc = MulAdd(T(wh[k]), h[k], acc);
    gates[g] = acc;
  }
  for (int k = 0; k < H; ++k) {
    const T i = math::sigmoid(gates[k]);
    const T f = math::sigmoid(gates[H + k]);
    const T g = math::tanh(gates[2 * H + k]);
    const T o = math::sigmoid(gates[3 * H + k]);
    c[k] = f * c[k] + i * g;
    h[k] = o * math::tanh(c[k]);
  }
}

/// Lanes of scratch StepNetForward needs.
template <class S>
int StepNetScratch(const StepNet<S>& net) {
  if (!net.present) return 0;
  const int in = net.recurrent ? net.cell.in + net.cell.hidden : net.head.in();
  return in + 4 * net.hidden() + 2 * net.head.max_width();
}

/// zeta step: features x (in lanes) -> out; h, c updated for a recurrent net.
template <class T, class S>
void StepNetForward(const StepNet<S>& net, const T* x, T* h, T* c, T* out, T* scratch) {
  if (!net.recurrent) {
    MlpForward(net.head, x, out, scratch);
    return;
  }
  const int in = net.cell.in, H = net.cell.hidden;
  T* joined = scratch;  // [x, h'] for the head
  T* gates = scratch + in + H;
  T* mlp = gates + 4 * H;
  LstmStep(net.cell, x, h, c, gates);
  for (int i = 0; i < in; ++i) joined[i] = x[i];
  for (int k = 0; k < H; ++k) joined[in + k] = h[k];
  MlpForward(net.head, joined, out, mlp);
}

}  // namespace beliefdrive::runtime
