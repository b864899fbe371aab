#include "beliefdrive/learn/fused_physics.h"

#include <algorithm>
#include <vector>

#include "beliefdrive/math/tape.h"

namespace beliefdrive::learn::fused {

namespace {

using namespace vehicle;

int InputCount(Part part) {
  Params<int> p{};
  State<int> x{};
  Controls<int> u{};
  TerrainInputs<int> terrain{};
  StateTrig<int> trig{};
  LearnedTerms<int> learned{};
  int n = 0;
  VisitPartInputs(part, p, x, u, terrain, trig, learned, [&](int&) { ++n; });
  return n;
}

/// Records the part on `tape` from the input columns: leaves[i] is input i's node, outputs[k]
/// output k's node (OutputCount entries).
template <class F>
void Record(const StepSpec& spec, Part part, bool jacobians, int rows, const Column* inputs, math::Tape<F>* tape,
            std::vector<int32_t>* leaves, std::vector<int32_t>* outputs) {
  using V = math::TapeVar<F>;
  tape->Reset(rows);
  Params<V> p;
  State<V> x;
  Controls<V> u;
  TerrainInputs<V> terrain;
  StateTrig<V> trig;
  LearnedTerms<V> learned;
  leaves->clear();
  int i = 0;
  VisitPartInputs(part, p, x, u, terrain, trig, learned, [&](V& v) {
    const Column& c = inputs[i++];
    v = c.is_double ? tape->Leaf(static_cast<const double*>(c.data), c.stride)
                    : tape->Leaf(static_cast<const float*>(c.data), c.stride);
    leaves->push_back(v.id);
  });
  outputs->clear();
  // The functions BeliefStep calls, in its order (belief_step.h).
  const ForceModelTerms<V> terms = ParametricForceTerms(p, x, trig);
  const Forces<V> fp = ParametricForcesFromTerms(p, spec.options, x, u, terrain, terms);
  if (part == Part::kPriorForces) {
    for (const V& v : fp) outputs->push_back(v.id);
    return;
  }
  const Derivative<V> d = StateDerivativeFromForces(p, spec.options, x, u, terrain, learned, fp, trig);
  for (const V& v : d.total) outputs->push_back(v.id);
  for (const V& v : d.xdot) outputs->push_back(v.id);
  if (!jacobians) return;
  belief::SquareMat<V, 4> A;
  std::array<std::array<V, kMaxPi>, 4> G;
  AnalyticBeliefJacobians(spec, p, x, u, terrain, learned, terms, &A, &G);
  for (const auto& row : A)
    for (const V& v : row) outputs->push_back(v.id);
  for (const auto& row : G)
    for (int m = 0; m < spec.pi_count; ++m) outputs->push_back(row[static_cast<std::size_t>(m)].id);
}

template <class F>
math::Tape<F>& ThreadTape() {
  thread_local math::Tape<F> tape;  // reused: its buffers keep their capacity between calls
  return tape;
}

}  // namespace

int OutputCount(const StepSpec& spec, Part part, bool jacobians) {
  if (part == Part::kPriorForces) return kForceSize;
  return int{kForceSize} + int{kStateSize} + (jacobians ? 16 + 4 * spec.pi_count : 0);
}

template <class F>
void Forward(const StepSpec& spec, Part part, bool jacobians, int rows, const Column* inputs, F* outputs) {
  math::Tape<F>& tape = ThreadTape<F>();
  std::vector<int32_t> leaves, outs;
  Record(spec, part, jacobians, rows, inputs, &tape, &leaves, &outs);
  for (std::size_t k = 0; k < outs.size(); ++k) std::copy_n(tape.values(outs[k]), rows, outputs + k * static_cast<std::size_t>(rows));
}

template <class F>
void Backward(const StepSpec& spec, Part part, bool jacobians, int rows, const Column* inputs, const F* output_grads,
              const GradColumn<F>* grads) {
  math::Tape<F>& tape = ThreadTape<F>();
  std::vector<int32_t> leaves, outs;
  Record(spec, part, jacobians, rows, inputs, &tape, &leaves, &outs);
  thread_local std::vector<F> adjoint;
  adjoint.assign(static_cast<std::size_t>(tape.size()) * rows, F(0));
  for (std::size_t k = 0; k < outs.size(); ++k) {
    F* a = adjoint.data() + static_cast<std::size_t>(outs[k]) * rows;
    const F* g = output_grads + k * static_cast<std::size_t>(rows);
    for (int r = 0; r < rows; ++r) a[r] += g[r];
  }
  tape.Backward(&adjoint);
  const int n = InputCount(part);
  for (int i = 0; i < n; ++i) {
    const GradColumn<F>& out = grads[i];
    if (out.data == nullptr) continue;
    const F* a = adjoint.data() + static_cast<std::size_t>(leaves[static_cast<std::size_t>(i)]) * rows;
    if (out.reduce) {
      F sum = 0;
      for (int r = 0; r < rows; ++r) sum += a[r];
      out.data[0] = sum;
    } else {
      std::copy_n(a, rows, out.data);
    }
  }
}

template void Forward<float>(const StepSpec&, Part, bool, int, const Column*, float*);
template void Forward<double>(const StepSpec&, Part, bool, int, const Column*, double*);
template void Backward<float>(const StepSpec&, Part, bool, int, const Column*, const float*, const GradColumn<float>*);
template void Backward<double>(const StepSpec&, Part, bool, int, const Column*, const double*, const GradColumn<double>*);

}  // namespace beliefdrive::learn::fused
