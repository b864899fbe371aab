// A double that counts the floating-point operations performed on it, used by benchmarks to
// state achieved GFLOP/s from the model's real operation count rather than a guess.
// Counting: + - * / min max abs sign select negation: 1 each; sqrt: 1; transcendental functions
// (sin cos tan tanh atan atan2 exp log) are counted separately in `transcendentals` because
// their cost depends on the math library (xsimd evaluates each as a polynomial of ~10-30 flops).
#pragma once

#include <cmath>
#include <cstdint>

#include "beliefdrive/math/scalar.h"

namespace beliefdrive::math {

struct FlopCounts {
  uint64_t arithmetic = 0;
  uint64_t transcendentals = 0;
};

/// Thread-local counters; reset before, read after the evaluation to count.
inline FlopCounts& CurrentFlopCounts() {
  static thread_local FlopCounts counts;
  return counts;
}

struct Counted {
  double v = 0.0;
  Counted() = default;
  explicit Counted(double x) : v(x) {}
};

inline Counted CountArith(double x) {
  ++CurrentFlopCounts().arithmetic;
  return Counted(x);
}
inline Counted CountTrans(double x) {
  ++CurrentFlopCounts().transcendentals;
  return Counted(x);
}

inline Counted operator+(Counted a, Counted b) { return CountArith(a.v + b.v); }
inline Counted operator-(Counted a, Counted b) { return CountArith(a.v - b.v); }
inline Counted operator*(Counted a, Counted b) { return CountArith(a.v * b.v); }
inline Counted operator/(Counted a, Counted b) { return CountArith(a.v / b.v); }
inline Counted operator-(Counted a) { return CountArith(-a.v); }

template <>
struct ScalarOps<Counted> {
  using C = Counted;
  using Mask = bool;
  static C constant(const C&, double v) { return C(v); }
  static Mask less(C a, C b) { ++CurrentFlopCounts().arithmetic; return a.v < b.v; }
  static Mask less_equal(C a, C b) { ++CurrentFlopCounts().arithmetic; return a.v <= b.v; }
  static Mask logical_and(Mask a, Mask b) { return a && b; }
  static Mask logical_or(Mask a, Mask b) { return a || b; }
  static C select(Mask m, C a, C b) { return CountArith(m ? a.v : b.v); }
  static C abs(C x) { return CountArith(std::abs(x.v)); }
  static C sign(C x) { return CountArith(static_cast<double>((0.0 < x.v) - (x.v < 0.0))); }
  static C sqrt(C x) { return CountArith(std::sqrt(x.v)); }
  static C exp(C x) { return CountTrans(std::exp(x.v)); }
  static C log(C x) { return CountTrans(std::log(x.v)); }
  static C sin(C x) { return CountTrans(std::sin(x.v)); }
  static C cos(C x) { return CountTrans(std::cos(x.v)); }
  static C tan(C x) { return CountTrans(std::tan(x.v)); }
  static C tanh(C x) { return CountTrans(std::tanh(x.v)); }
  static C atan(C x) { return CountTrans(std::atan(x.v)); }
  static C atan2(C y, C x) { return CountTrans(std::atan2(y.v, x.v)); }
  static C max(C a, C b) { return CountArith(a.v > b.v ? a.v : b.v); }
  static C min(C a, C b) { return CountArith(a.v < b.v ? a.v : b.v); }
  static C value(C x) { return x; }
};

}  // namespace beliefdrive::math
