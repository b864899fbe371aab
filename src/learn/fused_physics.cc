#include "beliefdrive/learn/fused_physics.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Dense>

#include "beliefdrive/math/tape.h"

namespace beliefdrive::learn::fused {

namespace {

using namespace vehicle;

int InputCount(const StepSpec& spec, Part part, const PartOptions& options) {
  if (part == Part::kCovariance) {
    belief::SquareMat<int, 4> P{}, A{};
    std::array<std::array<int, kMaxPi>, 4> G{};
    std::array<int, kMaxPi> q{};
    std::array<int, kPacked4> qprime{};
    NoiseConstants<int> noise{};
    int lateral = 0, n = 0;
    VisitCovarianceInputs(spec, options.roll_gain > 0.0, P, A, G, q, qprime, noise, lateral, [&](int&) { ++n; });
    return n;
  }
  Params<int> p{};
  State<int> x{};
  Controls<int> u{};
  TerrainInputs<int> terrain{};
  StateTrig<int> trig{};
  LearnedTerms<int> learned{};
  int n = 0;
  VisitPartInputs(part, options.trig_from_state, p, x, u, terrain, trig, learned, [&](int&) { ++n; });
  return n;
}

/// Records the part on `tape` from the input columns: leaves[i] is input i's node, outputs[k]
/// output k's node (OutputCount entries).
template <class F>
void Record(const StepSpec& spec, Part part, const PartOptions& options, int rows, const Column* inputs,
            math::Tape<F>* tape, std::vector<int32_t>* leaves, std::vector<int32_t>* outputs) {
  const bool jacobians = options.jacobians;
  const double roll_gain = options.roll_gain;
  using V = math::TapeVar<F>;
  tape->Reset(rows);
  leaves->clear();
  outputs->clear();
  int i = 0;
  auto leaf = [&](V& v) {
    const Column& c = inputs[i++];
    v = c.is_double ? tape->Leaf(static_cast<const double*>(c.data), c.stride)
                    : tape->Leaf(static_cast<const float*>(c.data), c.stride);
    leaves->push_back(v.id);
  };
  if (part == Part::kCovariance) {
    const V zero = tape->Constant(0.0);
    belief::SquareMat<V, 4> P, A;
    std::array<std::array<V, kMaxPi>, 4> G;
    std::array<V, kMaxPi> q;
    std::array<V, kPacked4> qprime;
    NoiseConstants<V> noise;
    q.fill(zero);
    qprime.fill(zero);
    noise.c_sigma.fill(zero);
    for (auto& row : noise.c_kappa) row.fill(zero);
    noise.roll_gain = roll_gain;
    V lateral = zero;
    VisitCovarianceInputs(spec, roll_gain > 0.0, P, A, G, q, qprime, noise, lateral, leaf);
    const belief::SquareMat<V, 4> next = CovarianceStep(spec, noise, G, q, qprime, lateral, A, P);
    for (const auto& row : next)
      for (const V& v : row) outputs->push_back(v.id);
    return;
  }
  Params<V> p;
  State<V> x;
  Controls<V> u;
  TerrainInputs<V> terrain;
  StateTrig<V> trig;
  LearnedTerms<V> learned;
  VisitPartInputs(part, options.trig_from_state, p, x, u, terrain, trig, learned, leaf);
  if (options.trig_from_state) trig = StateTrigOf(p, x);
  // The functions BeliefStep calls, in its order (belief_step.h).
  const ForceModelTerms<V> terms = ParametricForceTerms(p, x, trig);
  const Forces<V> fp = ParametricForcesFromTerms(p, spec.options, x, u, terrain, terms);
  // A network's features, as BeliefStep builds them.
  auto push_features = [&](const Forces<V>& forces) {
    StepFeatures<V> f = BaseFeatures(x, u, terrain.normal);
    if (spec.prior_inputs) AppendForceFeatures(forces, &f);
    for (int k = 0; k < spec.feature_count(); ++k) outputs->push_back(f[static_cast<std::size_t>(k)].id);
  };
  if (part == Part::kPriorForces) {
    for (const V& v : fp) outputs->push_back(v.id);
    if (spec.has_mean_net) push_features(fp);
    return;
  }
  const Derivative<V> d = StateDerivativeFromForces(p, spec.options, x, u, terrain, learned, fp, trig);
  for (const V& v : d.total) outputs->push_back(v.id);
  for (const V& v : EulerStep(x, d.xdot, spec.dt)) outputs->push_back(v.id);
  if (jacobians) {
    belief::SquareMat<V, 4> A;
    std::array<std::array<V, kMaxPi>, 4> G;
    AnalyticBeliefJacobians(spec, p, x, u, terrain, learned, terms, &A, &G);
    for (const auto& row : A)
      for (const V& v : row) outputs->push_back(v.id);
    for (const auto& row : G)
      for (int m = 0; m < spec.pi_count; ++m) outputs->push_back(row[static_cast<std::size_t>(m)].id);
  }
  if (spec.has_unc_net) push_features(d.total);
}

template <class F>
math::Tape<F>& ThreadTape() {
  thread_local math::Tape<F> tape;  // reused: its buffers keep their capacity between calls
  return tape;
}

}  // namespace

int OutputCount(const StepSpec& spec, Part part, const PartOptions& options) {
  const bool jacobians = options.jacobians;
  if (part == Part::kPriorForces) return kForceSize + (spec.has_mean_net ? spec.feature_count() : 0);
  if (part == Part::kCovariance) return 16;
  return int{kForceSize} + int{kStateSize} + (jacobians ? 16 + 4 * spec.pi_count : 0) +
         (spec.has_unc_net ? spec.feature_count() : 0);
}

template <class F>
void Forward(const StepSpec& spec, Part part, const PartOptions& options, int rows, const Column* inputs, F* outputs) {
  math::Tape<F>& tape = ThreadTape<F>();
  std::vector<int32_t> leaves, outs;
  Record(spec, part, options, rows, inputs, &tape, &leaves, &outs);
  for (std::size_t k = 0; k < outs.size(); ++k) std::copy_n(tape.values(outs[k]), rows, outputs + k * static_cast<std::size_t>(rows));
}

template <class F>
void Backward(const StepSpec& spec, Part part, const PartOptions& options, int rows, const Column* inputs,
              const F* output_grads, const GradColumn<F>* grads) {
  math::Tape<F>& tape = ThreadTape<F>();
  std::vector<int32_t> leaves, outs;
  Record(spec, part, options, rows, inputs, &tape, &leaves, &outs);
  thread_local std::vector<F> adjoint;
  adjoint.assign(static_cast<std::size_t>(tape.size()) * rows, F(0));
  for (std::size_t k = 0; k < outs.size(); ++k) {
    F* a = adjoint.data() + static_cast<std::size_t>(outs[k]) * rows;
    const F* g = output_grads + k * static_cast<std::size_t>(rows);
    for (int r = 0; r < rows; ++r) a[r] += g[r];
  }
  tape.Backward(&adjoint);
  const int n = InputCount(spec, part, options);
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

// ---- networks ----------------------------------------------------------------------------------

namespace {

template <class F>
using Mat = Eigen::Matrix<F, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <class F>
using RowVec = Eigen::Matrix<F, 1, Eigen::Dynamic>;

template <class F>
Eigen::Map<const Mat<F>> Weight(const NetParam<F>& p, int g, int out, int in) {
  return {p.data + (p.grouped ? static_cast<std::ptrdiff_t>(g) * out * in : 0), out, in};
}
template <class F>
Eigen::Map<const RowVec<F>> Bias(const NetParam<F>& p, int g, int out) {
  return {p.data + (p.grouped ? static_cast<std::ptrdiff_t>(g) * out : 0), out};
}
// Eigen's vectorised exp and (float) tanh: libm's scalar tanhf took a fifth of a training step.
template <class F>
Mat<F> Sigmoid(const Mat<F>& a) {
  return (F(1) + (-a.array()).exp()).inverse().matrix();  // torch's 1 / (1 + exp(-a))
}
template <class F>
Mat<F> Tanh(const Mat<F>& a) {
  return a.array().tanh().matrix();
}

/// One group's activations: the gates (after their activations), the new cell state, its tanh,
/// the new h, and each head layer's input u[l] (u.back(): the output).
template <class F>
struct GroupPass {
  Mat<F> i, f, g, o, c_new, tc, h_new;
  std::vector<Mat<F>> u;
};

template <class F>
void GroupForward(const NetLayout& L, const NetParams<F>& P, int grp, const Eigen::Ref<const Mat<F>>& X,
                  const Eigen::Ref<const Mat<F>>& H, const Eigen::Ref<const Mat<F>>& C, GroupPass<F>* a) {
  const int n = static_cast<int>(X.rows()), h = L.hidden;
  a->u.assign(L.widths.size() + 1, Mat<F>());
  if (L.recurrent) {
    Mat<F> pre = X * Weight(P.w_ih, grp, 4 * h, L.in).transpose() + H * Weight(P.w_hh, grp, 4 * h, h).transpose();
    pre.rowwise() += Bias(P.b_ih, grp, 4 * h) + Bias(P.b_hh, grp, 4 * h);
    a->i = Sigmoid<F>(pre.middleCols(0, h));
    a->f = Sigmoid<F>(pre.middleCols(h, h));
    a->g = Tanh<F>(pre.middleCols(2 * h, h));
    a->o = Sigmoid<F>(pre.middleCols(3 * h, h));
    a->c_new = a->f.cwiseProduct(C) + a->i.cwiseProduct(a->g);
    a->tc = Tanh<F>(a->c_new);
    a->h_new = a->o.cwiseProduct(a->tc);
    a->u[0].resize(n, L.in + h);
    a->u[0] << X, a->h_new;
  } else {
    a->u[0] = X;
  }
  int width = L.head_in();
  for (std::size_t l = 0; l < L.widths.size(); ++l) {
    const int out = L.widths[l];
    Mat<F> z = a->u[l] * Weight(P.w[l], grp, out, width).transpose();
    z.rowwise() += Bias(P.b[l], grp, out);
    a->u[l + 1] = l + 1 < L.widths.size() ? Tanh<F>(z) : z;
    width = out;
  }
}

/// dst (+)= src into parameter buffer `out` ([G, size] when grouped: group grp's slice).
template <class F>
void AddInto(F* out, bool grouped, int grp, const F* src, std::ptrdiff_t size) {
  if (out == nullptr) return;
  F* d = out + (grouped ? grp * size : 0);
  for (std::ptrdiff_t k = 0; k < size; ++k) d[k] += src[k];
}

std::ptrdiff_t GradSize(const NetLayout& L, bool grouped, std::ptrdiff_t per_group) {
  return grouped ? L.groups * per_group : per_group;
}

}  // namespace

/// Rows [r0, r0 + n) of x ([rows, F] in place; [F, rows] when feature-major, then gathered into
/// *scratch).
template <class F>
Eigen::Map<const Mat<F>> InputRows(const NetLayout& L, const F* x, int rows, std::ptrdiff_t r0, int n, Mat<F>* scratch) {
  if (!L.x_feature_major) return Eigen::Map<const Mat<F>>(x + r0 * L.in, n, L.in);
  using ColMajor = Eigen::Matrix<F, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor>;
  *scratch = Eigen::Map<const ColMajor, 0, Eigen::OuterStride<>>(x + r0, n, L.in, Eigen::OuterStride<>(rows));
  return Eigen::Map<const Mat<F>>(scratch->data(), n, L.in);
}
template <class F>
void WriteInputRows(const NetLayout& L, const Mat<F>& d, int rows, std::ptrdiff_t r0, F* dx) {
  const int n = static_cast<int>(d.rows());
  if (!L.x_feature_major) {
    Eigen::Map<Mat<F>>(dx + r0 * L.in, n, L.in) = d;
    return;
  }
  using ColMajor = Eigen::Matrix<F, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor>;
  Eigen::Map<ColMajor, 0, Eigen::OuterStride<>>(dx + r0, n, L.in, Eigen::OuterStride<>(rows)) = d;
}

template <class F>
void NetForward(const NetLayout& L, const NetParams<F>& P, int rows, const F* x, const F* h, const F* c, F* y, F* h_out,
                F* c_out) {
  const int n = rows / L.groups, H = L.hidden, out = L.widths.back();
  GroupPass<F> a;
  for (int grp = 0; grp < L.groups; ++grp) {
    const std::ptrdiff_t r0 = static_cast<std::ptrdiff_t>(grp) * n;
    Mat<F> x_rows;
    const Eigen::Map<const Mat<F>> X = InputRows(L, x, rows, r0, n, &x_rows);
    const Mat<F> empty;
    if (L.recurrent) {
      const Eigen::Map<const Mat<F>> Hm(h + r0 * H, n, H), Cm(c + r0 * H, n, H);
      GroupForward<F>(L, P, grp, X, Hm, Cm, &a);
      Eigen::Map<Mat<F>>(h_out + r0 * H, n, H) = a.h_new;
      Eigen::Map<Mat<F>>(c_out + r0 * H, n, H) = a.c_new;
    } else {
      GroupForward<F>(L, P, grp, X, empty, empty, &a);
    }
    Eigen::Map<Mat<F>>(y + r0 * out, n, out) = a.u.back();
  }
}

template <class F>
void NetBackward(const NetLayout& L, const NetParams<F>& P, int rows, const F* x, const F* h, const F* c, const F* dy,
                 const F* dh_out, const F* dc_out, F* dx, F* dh, F* dc, const NetGrads<F>& G) {
  const int n = rows / L.groups, H = L.hidden, out = L.widths.back();
  const std::size_t layers = L.widths.size();
  // Zero the parameter gradients (shared ones accumulate over the groups).
  auto zero = [&](F* d, bool grouped, std::ptrdiff_t per_group) {
    if (d != nullptr) std::fill_n(d, GradSize(L, grouped, per_group), F(0));
  };
  if (L.recurrent) {
    zero(G.w_ih, P.w_ih.grouped, 4 * H * L.in);
    zero(G.w_hh, P.w_hh.grouped, 4 * H * H);
    zero(G.b_ih, P.b_ih.grouped, 4 * H);
    zero(G.b_hh, P.b_hh.grouped, 4 * H);
  }
  {
    int width = L.head_in();
    for (std::size_t l = 0; l < layers; ++l) {
      zero(G.w[l], P.w[l].grouped, static_cast<std::ptrdiff_t>(L.widths[l]) * width);
      zero(G.b[l], P.b[l].grouped, L.widths[l]);
      width = L.widths[l];
    }
  }
  GroupPass<F> a;
  for (int grp = 0; grp < L.groups; ++grp) {
    const std::ptrdiff_t r0 = static_cast<std::ptrdiff_t>(grp) * n;
    Mat<F> x_rows;
    const Eigen::Map<const Mat<F>> X = InputRows(L, x, rows, r0, n, &x_rows);
    const Mat<F> empty;
    Mat<F> Hm, Cm;
    if (L.recurrent) {
      Hm = Eigen::Map<const Mat<F>>(h + r0 * H, n, H);
      Cm = Eigen::Map<const Mat<F>>(c + r0 * H, n, H);
    }
    GroupForward<F>(L, P, grp, X, L.recurrent ? Hm : empty, L.recurrent ? Cm : empty, &a);  // recomputed
    Mat<F> dU = Eigen::Map<const Mat<F>>(dy + r0 * out, n, out);
    for (std::size_t l = layers; l-- > 0;) {
      const int o = L.widths[l];
      const int in = l == 0 ? L.head_in() : L.widths[l - 1];
      Mat<F> dZ = l + 1 < layers ? Mat<F>(dU.cwiseProduct((F(1) - a.u[l + 1].array().square()).matrix())) : dU;
      if (G.w[l] != nullptr) {
        const Mat<F> dW = dZ.transpose() * a.u[l];
        AddInto(G.w[l], P.w[l].grouped, grp, dW.data(), static_cast<std::ptrdiff_t>(o) * in);
      }
      if (G.b[l] != nullptr) {
        const RowVec<F> db = dZ.colwise().sum();
        AddInto(G.b[l], P.b[l].grouped, grp, db.data(), o);
      }
      dU = dZ * Weight(P.w[l], grp, o, in);
    }
    if (!L.recurrent) {
      if (dx != nullptr) WriteInputRows<F>(L, dU, rows, r0, dx);
      continue;
    }
    const Mat<F> dHn = dU.rightCols(H) + Eigen::Map<const Mat<F>>(dh_out + r0 * H, n, H);
    const Mat<F> dCn = Eigen::Map<const Mat<F>>(dc_out + r0 * H, n, H) +
                       dHn.cwiseProduct(a.o).cwiseProduct((F(1) - a.tc.array().square()).matrix());
    Mat<F> dA(n, 4 * H);
    dA.middleCols(0, H) = dCn.cwiseProduct(a.g).cwiseProduct(a.i).cwiseProduct((F(1) - a.i.array()).matrix());
    dA.middleCols(H, H) = dCn.cwiseProduct(Cm).cwiseProduct(a.f).cwiseProduct((F(1) - a.f.array()).matrix());
    dA.middleCols(2 * H, H) = dCn.cwiseProduct(a.i).cwiseProduct((F(1) - a.g.array().square()).matrix());
    dA.middleCols(3 * H, H) = dHn.cwiseProduct(a.tc).cwiseProduct(a.o).cwiseProduct((F(1) - a.o.array()).matrix());
    if (G.w_ih != nullptr) {
      const Mat<F> d = dA.transpose() * X;
      AddInto(G.w_ih, P.w_ih.grouped, grp, d.data(), static_cast<std::ptrdiff_t>(4 * H) * L.in);
    }
    if (G.w_hh != nullptr) {
      const Mat<F> d = dA.transpose() * Hm;
      AddInto(G.w_hh, P.w_hh.grouped, grp, d.data(), static_cast<std::ptrdiff_t>(4 * H) * H);
    }
    const RowVec<F> db = dA.colwise().sum();
    AddInto(G.b_ih, P.b_ih.grouped, grp, db.data(), 4 * H);
    AddInto(G.b_hh, P.b_hh.grouped, grp, db.data(), 4 * H);
    if (dx != nullptr) WriteInputRows<F>(L, dU.leftCols(L.in) + dA * Weight(P.w_ih, grp, 4 * H, L.in), rows, r0, dx);
    if (dh != nullptr) Eigen::Map<Mat<F>>(dh + r0 * H, n, H) = dA * Weight(P.w_hh, grp, 4 * H, H);
    if (dc != nullptr) Eigen::Map<Mat<F>>(dc + r0 * H, n, H) = dCn.cwiseProduct(a.f);
  }
}

template void NetForward<float>(const NetLayout&, const NetParams<float>&, int, const float*, const float*, const float*,
                                float*, float*, float*);
template void NetForward<double>(const NetLayout&, const NetParams<double>&, int, const double*, const double*,
                                 const double*, double*, double*, double*);
template void NetBackward<float>(const NetLayout&, const NetParams<float>&, int, const float*, const float*, const float*,
                                 const float*, const float*, const float*, float*, float*, float*, const NetGrads<float>&);
template void NetBackward<double>(const NetLayout&, const NetParams<double>&, int, const double*, const double*,
                                  const double*, const double*, const double*, const double*, double*, double*, double*,
                                  const NetGrads<double>&);

template void Forward<float>(const StepSpec&, Part, const PartOptions&, int, const Column*, float*);
template void Forward<double>(const StepSpec&, Part, const PartOptions&, int, const Column*, double*);
template void Backward<float>(const StepSpec&, Part, const PartOptions&, int, const Column*, const float*,
                              const GradColumn<float>*);
template void Backward<double>(const StepSpec&, Part, const PartOptions&, int, const Column*, const double*,
                               const GradColumn<double>*);

}  // namespace beliefdrive::learn::fused
