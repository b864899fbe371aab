#include "beliefdrive/learn/hybrid_model.h"

#include <dlfcn.h>
#include <malloc.h>

#include <algorithm>
#include <chrono>
#include <limits>
#include <optional>
#include <cmath>
#include <set>
#include <stdexcept>
#include <string_view>
#include <unordered_map>

#include <fmt/format.h>

#include "beliefdrive/belief/process_noise.h"
#include "beliefdrive/belief/propagate.h"
#include "beliefdrive/learn/fused_physics.h"
#include "beliefdrive/learn/tensor_dual.h"
#include "beliefdrive/learn/torch_scalar.h"
#include "beliefdrive/vehicle/jacobians.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::learn {

namespace {
// Debian's libtorch calls the BLAS behind libblas.so.3, which scripts/install-deps makes
// OpenBLAS's pthread build. Its serial build has no locks (USE_LOCKING off), and calls from
// several threads at once (the trainer's worker threads, LibTorch's intra-op threads) corrupted
// each other's results: two runs with 3 workers gave different parameters. The pthread build locks
// its buffers; LibTorch parallelises itself, so OpenBLAS is held to one thread of its own. A no-op
// with another BLAS (the symbol is then absent).
[[maybe_unused]] const bool kBlasHeldToOneThread = [] {
  using SetThreads = void (*)(int);
  if (auto set = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads"))) set(1);
  return true;
}();

// A training step allocates and frees thousands of tensors per horizon step (every operator's
// output and autograd's buffers). With glibc's default thresholds the freed top of the heap goes
// back to the kernel and the next step faults the same pages in again: at batch 1024 a perf profile
// had 14 % of the time in page faults and 18 % in malloc/free. Keeping freed memory in the
// process (trim above 256 MiB, 64 MiB of top padding, mmap only from 32 MiB, glibc's maximum for
// that threshold) made bline fwd + bwd ~10 % faster there (docs/performance.md). Process-wide, like
// the BLAS setting above; the memory stays reusable by any allocation, it is only not returned.
// glibc only: the executables that link tcmalloc (CMake beliefdrive_link_allocator) ignore it, and
// the learn tests and other embedders on glibc keep it.
[[maybe_unused]] const bool kMallocKeepsFreedMemory = [] {
  mallopt(M_TRIM_THRESHOLD, 256 << 20);
  mallopt(M_TOP_PAD, 64 << 20);
  mallopt(M_MMAP_THRESHOLD, 32 << 20);
  return true;
}();
}  // namespace

using torch::Tensor;
using namespace vehicle;

// ---------------------------------------------------------------------------------------------
// TrajectoryBatch

bool TrajectoryBatch::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error != nullptr) *error = m;
    return false;
  };
  if (!x0.defined() || !history.defined() || !controls.defined() || !normal.defined() || !targets.defined())
    return fail("TrajectoryBatch: every tensor must be defined");
  if (x0.dim() != 2 || x0.size(1) != kStateSize) return fail("x0 must be [B, 16]");
  const int64_t B = x0.size(0);
  if (B < 1) return fail("batch is empty");
  if (history.dim() != 3 || history.size(0) != B || history.size(2) != kHistoryChannels)
    return fail("history must be [B, H, 22] (16 states, 3 controls, 3 normal)");
  if (controls.dim() != 3 || controls.size(0) != B || controls.size(2) != kControlSize)
    return fail("controls must be [B, T, 3]");
  const int64_t T = controls.size(1);
  if (T < 1) return fail("horizon T must be >= 1");
  if (normal.dim() != 3 || normal.size(0) != B || normal.size(1) != T || normal.size(2) != 3)
    return fail("normal must be [B, T, 3]");
  if (targets.dim() != 3 || targets.size(0) != B || targets.size(1) != T + 1 || targets.size(2) != kStateSize)
    return fail("targets must be [B, T+1, 16]");
  for (const Tensor* t : {&history, &x0, &controls, &normal, &targets}) {
    if (t->scalar_type() != x0.scalar_type() || t->device() != x0.device())
      return fail("all tensors must share x0's dtype and device");
    if (!torch::isfinite(*t).all().item<bool>()) return fail("a tensor holds a non-finite value");
  }
  if (x0.scalar_type() != torch::kFloat32 && x0.scalar_type() != torch::kFloat64)
    return fail("dtype must be float32 or float64");
  return true;
}

TrajectoryBatch TrajectoryBatch::To(torch::Device device, torch::Dtype dtype) const {
  auto c = [&](const Tensor& t) { return t.to(device, dtype); };
  return {c(history), c(x0), c(controls), c(normal), c(targets), rpm_measured};
}

TrajectoryBatch TrajectoryBatch::Slice(int64_t begin, int64_t end) const {
  auto s = [&](const Tensor& t) { return t.slice(0, begin, end); };
  return {s(history), s(x0), s(controls), s(normal), s(targets), rpm_measured};
}

TrajectoryBatch TrajectoryBatch::Index(const Tensor& rows) const {
  auto s = [&](const Tensor& t) { return t.index_select(0, rows.to(t.device())); };
  return {s(history), s(x0), s(controls), s(normal), s(targets), rpm_measured};
}

// ---------------------------------------------------------------------------------------------
// NLL

Tensor GaussianNll(const Tensor& P, const Tensor& e, double jitter, int64_t* jittered, double* max_jitter) {
  const int64_t n = P.size(-1);
  const auto batch_shape = e.sizes().slice(0, e.dim() - 1).vec();
  Tensor Pf = P.reshape({-1, n, n});
  const Tensor ef = e.reshape({-1, n, 1});
  auto [L, info] = torch::linalg_cholesky_ex(Pf);
  Tensor bad = info != 0;
  int64_t count = bad.sum().item<int64_t>();
  if (jittered != nullptr) *jittered = count;
  double used = 0.0;
  if (count > 0) {
    // Jitter relative to each matrix's scale (n * max |P_ij|, which bounds |lambda_min|): jitter,
    // 10 jitter, ... up to 1e12 jitter times that scale, which makes any finite P definite.
    const Tensor eye = torch::eye(n, Pf.options());
    const Tensor scale = (Pf.detach().abs().amax({-2, -1}) * static_cast<double>(n)).clamp_min(1e-12);  // 1e-12: representable in float32
    Tensor added = torch::zeros({Pf.size(0)}, Pf.options());
    for (int k = 0; count > 0 && k <= 12; ++k) {
      const double j = jitter * std::pow(10.0, k);
      added = torch::where(bad, scale * j, added);
      auto res = torch::linalg_cholesky_ex(Pf + added.view({-1, 1, 1}) * eye);
      L = std::get<0>(res);
      bad = std::get<1>(res) != 0;
      count = bad.sum().item<int64_t>();
    }
    used = added.max().item<double>();
  }
  if (max_jitter != nullptr) *max_jitter = used;
  const Tensor z = torch::linalg_solve_triangular(L, ef, /*upper=*/false);
  const Tensor maha = z.square().sum({-2, -1});
  const Tensor logdet = 2.0 * torch::log(torch::diagonal(L, 0, -2, -1)).sum(-1);
  return (0.5 * maha + 0.5 * logdet).reshape(batch_shape);
}

// ---------------------------------------------------------------------------------------------
// Fit constants

namespace {

bool StartsWith(std::string_view s, std::string_view p) { return s.substr(0, p.size()) == p; }

bool IsDelayConstant(std::string_view name) {
  return StartsWith(name, "brake_rise") || StartsWith(name, "brake_fall") || StartsWith(name, "steer_gamma") ||
         name == "steer_damping";
}

bool IsForceConstant(std::string_view name) {
  for (std::string_view p : {"engine_poly", "throttle_poly", "brake_poly", "rolling_", "tire_", "slip_", "yaw_", "drag_"})
    if (StartsWith(name, p)) return true;
  return name == "gravity_x" || name == "gravity_y";
}

}  // namespace

std::vector<std::string> DelayFitConstantNames() {
  std::vector<std::string> out;
  Params<double> p = DefaultParams();
  ForEachParam(p, [&](std::string_view name, double&) {
    if (IsDelayConstant(name)) out.emplace_back(name);
  });
  return out;
}

std::vector<std::string> TrainableFitConstants(const ModelConfig& config) {
  std::vector<std::string> out;
  Params<double> p = DefaultParams();
  const bool vehicle_dyn = config.structure.dynamics == Dynamics::kVehicle;
  ForEachParam(p, [&](std::string_view name, double&) {
    if (!vehicle_dyn) return;
    const bool force = config.training.train_fit_constants && config.structure.parametric && IsForceConstant(name);
    const bool delay = config.TrainDelayModels() && IsDelayConstant(name);
    if (force || delay) out.emplace_back(name);
  });
  return out;
}

// ---------------------------------------------------------------------------------------------
// Grouped parameters (BeginGroups)

struct ParameterGroups {
  int64_t groups = 1;
  std::unordered_map<const c10::TensorImpl*, Tensor> leaf;  ///< [groups, shape...] per trainable parameter

  /// The leaf of p, or an undefined tensor when p is shared by all groups.
  Tensor Of(const Tensor& p) const {
    const auto it = leaf.find(p.unsafeGetTensorImpl());
    return it == leaf.end() ? Tensor() : it->second;
  }
  /// p for every row of a batch of `rows`: the leaf's group g repeated for its rows ([rows,
  /// shape...]), or p itself when shared (broadcasting then does the rest).
  Tensor PerRow(const Tensor& p, int64_t rows) const {
    const Tensor l = Of(p);
    return l.defined() ? l.repeat_interleave(rows / groups, 0) : p;
  }
};

namespace {

/// x [B, in] times w^T plus b; under groups with a grouped w, group g's rows take group g's
/// weight and bias (one batched matmul over [groups, B / groups, in]).
Tensor GroupedLinear(const Tensor& x, const Tensor& w, const Tensor& b, const ParameterGroups* groups) {
  const Tensor gw = groups != nullptr ? groups->Of(w) : Tensor();
  if (!gw.defined()) return torch::nn::functional::linear(x, w, b);
  const Tensor gb = groups->Of(b);
  const int64_t G = groups->groups, out = w.size(0);
  const Tensor bias = (gb.defined() ? gb : b.expand({G, out})).unsqueeze(1);  // [G, 1, out]
  return torch::baddbmm(bias, x.reshape({G, -1, x.size(-1)}), gw.transpose(1, 2)).reshape({-1, out});
}

/// One LSTM cell step (PyTorch's gate order i, f, g, o) from its four parameters, grouped.
std::tuple<Tensor, Tensor> GroupedLstmCell(const Tensor& x, const Tensor& h, const Tensor& c, const Tensor& w_ih,
                                           const Tensor& w_hh, const Tensor& b_ih, const Tensor& b_hh,
                                           const ParameterGroups& groups) {
  const auto gates = (GroupedLinear(x, w_ih, b_ih, &groups) + GroupedLinear(h, w_hh, b_hh, &groups)).chunk(4, 1);
  const Tensor c_next = torch::sigmoid(gates[1]) * c + torch::sigmoid(gates[0]) * torch::tanh(gates[2]);
  return {torch::sigmoid(gates[3]) * torch::tanh(c_next), c_next};
}


struct MlpImpl : torch::nn::Module {
  MlpImpl(int64_t in, const std::vector<int64_t>& hidden, int64_t out, double last_scale) {
    int64_t prev = in;
    for (std::size_t i = 0; i <= hidden.size(); ++i) {
      const int64_t next = i < hidden.size() ? hidden[i] : out;
      layers.push_back(register_module(fmt::format("l{}", i), torch::nn::Linear(prev, next)));
      prev = next;
    }
    torch::NoGradGuard guard;
    layers.back()->weight.mul_(last_scale);
    layers.back()->bias.mul_(last_scale);
  }
  Tensor forward(Tensor x, const ParameterGroups* groups = nullptr) {
    for (std::size_t i = 0; i < layers.size(); ++i) {
      x = GroupedLinear(x, layers[i]->weight, layers[i]->bias, groups);
      if (i + 1 < layers.size()) x = torch::tanh(x);
    }
    return x;
  }
  std::vector<torch::nn::Linear> layers;
};
TORCH_MODULE(Mlp);

/// zeta_mu or zeta_Q: an LSTM cell with an output network on (features, h), or an FNN.
struct StepNetImpl : torch::nn::Module {
  StepNetImpl(NetKind kind_, int64_t in, int64_t out, const ModelConfig::Sizes& s, double last_scale)
      : kind(kind_), hidden(s.predictor_hidden) {
    if (kind == NetKind::kFnn) {
      head = register_module("head", Mlp(in, std::vector<int64_t>(s.fnn_widths.begin(), s.fnn_widths.end()), out, last_scale));
    } else {
      cell = register_module("cell", torch::nn::LSTMCell(in, hidden));
      std::vector<int64_t> widths(static_cast<std::size_t>(s.output_depth), s.output_width);
      head = register_module("head", Mlp(in + hidden, widths, out, last_scale));
    }
  }
  bool recurrent() const { return kind != NetKind::kFnn; }
  /// One step; h, c are updated in place for recurrent nets.
  Tensor forward(const Tensor& features, Tensor& h, Tensor& c, const ParameterGroups* groups = nullptr) {
    if (!recurrent()) return head->forward(features, groups);
    if (groups != nullptr && groups->Of(cell->weight_ih).defined())
      std::tie(h, c) = GroupedLstmCell(features, h, c, cell->weight_ih, cell->weight_hh, cell->bias_ih, cell->bias_hh, *groups);
    else
      std::tie(h, c) = cell->forward(features, std::make_tuple(h, c));
    return head->forward(torch::cat({features, h}, 1), groups);
  }
  NetKind kind;
  int64_t hidden;
  torch::nn::LSTMCell cell{nullptr};
  Mlp head{nullptr};
};
TORCH_MODULE(StepNet);

/// The initialisation network: an LSTM over the history (+ the frame at t0), then the output layer.
struct InitNetImpl : torch::nn::Module {
  InitNetImpl(int64_t in, int64_t out, const ModelConfig::Sizes& s) {
    lstm = register_module("lstm", torch::nn::LSTM(torch::nn::LSTMOptions(in, s.init_hidden).batch_first(true)));
    std::vector<int64_t> widths;
    if (s.init_output > 0) widths.push_back(s.init_output);
    head = register_module("head", Mlp(s.init_hidden, widths, out, 0.1));
  }
  Tensor forward(const Tensor& seq, const ParameterGroups* groups = nullptr) {
    // Grouped: the same recurrence step by step, each group with its own weights (the ungrouped
    // pass looks nothing up).
    if (groups != nullptr) {
      const auto named = lstm->named_parameters(false);
      const Tensor& w_ih = named["weight_ih_l0"];
      if (groups->Of(w_ih).defined()) {
        const int64_t B = seq.size(0), hidden = lstm->options.hidden_size();
        Tensor h = torch::zeros({B, hidden}, seq.options()), c = torch::zeros({B, hidden}, seq.options());
        for (int64_t t = 0; t < seq.size(1); ++t)
          std::tie(h, c) = GroupedLstmCell(seq.select(1, t), h, c, w_ih, named["weight_hh_l0"], named["bias_ih_l0"],
                                           named["bias_hh_l0"], *groups);
        return head->forward(h, groups);
      }
    }
    auto res = lstm->forward(seq);
    const Tensor h = std::get<0>(std::get<1>(res));  // [1, B, hidden]
    return head->forward(h[0]);
  }
  torch::nn::LSTM lstm{nullptr};
  Mlp head{nullptr};
};
TORCH_MODULE(InitNet);

/// The delay networks: zeta_e ("engine", 3 inputs) and zeta_delta ("steer", 4 inputs), each a tanh
/// FNN of delay.widths with one output, the last layer at 0.1 x the default init (so a new model is
/// close to the parametric delay models, which are the priors).
struct DelayNetImpl : torch::nn::Module {
  explicit DelayNetImpl(const ModelConfig::Delay& d) {
    const std::vector<int64_t> widths(d.widths.begin(), d.widths.end());
    if (d.engine == EngineDelay::kLearned) engine = register_module("engine", Mlp(3, widths, 1, 0.1));
    if (d.steer == SteerDelay::kLearned) steer = register_module("steer", Mlp(4, widths, 1, 0.1));
  }
  Mlp engine{nullptr};
  Mlp steer{nullptr};
};
TORCH_MODULE(DelayNet);

/// Initial c_sigma of a pi variable (state units^2 or N^2 per second through a discrete G): an
/// order of magnitude that makes each term visible at the start; trained from there.
double InitialNoiseScale(const PiVariable& v) {
  if (v.kind == PiVariable::Kind::kForce) return v.index == kFr ? 1.0 : 1e7;
  switch (v.index) {
    case kVy: return 1e2;
    case kYawRate: return 1e1;
    case kBrake: return 1.0;
    case kRpm: return 1e6;
    case kSteer: return 1e4;
    case kSteerRate: return 1e4;
    default: return 1.0;
  }
}

/// Initial c_kappa diagonal for (p_x, p_y, yaw, v_x) [units^2 / s].
constexpr std::array<double, 4> kInitialKappa = {1.0, 1.0, 0.1, 1.0};

}  // namespace

struct HybridBeliefModelImpl::Nets {
  DelayNet delay{nullptr};
  InitNet init{nullptr};
  StepNet mean{nullptr};
  StepNet unc{nullptr};
  int64_t mean_out = 0;   ///< width of the mean compensation (4 forces or 6 derivatives; 0 for none)
  int64_t unc_out = 0;    ///< q (M if use_G) + Q' (10 if use_Qprime)
  int64_t init_out = 0;
  bool init_mean = false, init_unc = false;
  int64_t p0_size = 0;    ///< predicted P0 width (4 or 10) in the init output
};

namespace {

// ---- the step's physics as fused autograd nodes (learn/fused_physics.h) ------------------------

/// The columns of a part's inputs when they can take the fused path: defined CPU tensors of float
/// or double, each one value or `rows` values (1-D, any stride). With `param_columns` > 0,
/// inputs[0] is the params as one matrix (ParamMatrix: [P] or [P, rows], contiguous) and gives
/// the first P columns. False otherwise.
bool FusedColumns(const std::vector<Tensor>& inputs, int64_t param_columns, int64_t* rows,
                  std::vector<fused::Column>* columns) {
  int64_t n = 1;
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    const Tensor& t = inputs[i];
    if (!t.defined() || !t.device().is_cpu()) return false;
    if (t.scalar_type() != torch::kFloat32 && t.scalar_type() != torch::kFloat64) return false;
    const bool matrix = i == 0 && param_columns > 0;
    if (matrix) {
      if (!t.is_contiguous() || t.size(0) != param_columns || t.dim() > 2) return false;
      if (t.dim() == 1) continue;
    } else if (t.dim() > 1) {
      return false;
    }
    const int64_t r = matrix ? t.size(1) : t.numel();
    if (r == 1) continue;
    if (n != 1 && r != n) return false;
    n = r;
  }
  if (n > std::numeric_limits<int>::max()) return false;
  columns->clear();
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    const Tensor& t = inputs[i];
    const bool f64 = t.scalar_type() == torch::kFloat64;
    if (i == 0 && param_columns > 0) {
      const int64_t width = t.dim() == 2 ? t.size(1) : 1;
      for (int64_t k = 0; k < param_columns; ++k)
        columns->push_back({static_cast<const char*>(t.data_ptr()) + k * width * t.element_size(), width == 1 ? 0 : 1, f64});
      continue;
    }
    columns->push_back({t.data_ptr(), t.numel() == 1 ? 0 : t.stride(0), f64});
  }
  *rows = n;
  return true;
}

/// The params as one tensor for the fused parts: [P] when every one is a single value, else
/// [P, rows] (grouped ones per row, the others expanded): one input, one gradient buffer and one
/// accumulation per part and step instead of one per fit constant.
Tensor ParamMatrix(const Params<Tensor>& p) {
  std::vector<Tensor> v;
  int64_t rows = 1;
  ForEachParam(p, [&](std::string_view, const Tensor& t) {
    v.push_back(t.reshape({-1}));
    rows = std::max(rows, t.numel());
  });
  if (rows == 1) return torch::cat(v);
  for (Tensor& t : v) t = t.expand({rows});
  return torch::stack(v);
}

/// Number of vehicle::Params fields.
std::size_t ParamCount() {
  static const std::size_t n = [] {
    Params<int> p{};
    std::size_t k = 0;
    ForEachParam(p, [&](std::string_view, int&) { ++k; });
    return k;
  }();
  return n;
}

/// The StepSpec a FusedPart node evaluates, kept alive by every node that needs it for its
/// backward (the model may be gone before the graph is).
struct SpecHolder : torch::CustomClassHolder {
  explicit SpecHolder(const StepSpec& s) : spec(s) {}
  StepSpec spec;
};

/// One part of one step as an autograd node: forward evaluates it (fused::Forward), backward
/// re-evaluates it and returns the vector-Jacobian product (fused::Backward). Output: [K, rows]
/// (fused::OutputCount rows) in `dtype`.
struct FusedPart : torch::autograd::Function<FusedPart> {
  static fused::PartOptions Options(bool jacobians, double roll_gain, bool trig_from_state) {
    fused::PartOptions o;
    o.jacobians = jacobians;
    o.roll_gain = roll_gain;
    o.trig_from_state = trig_from_state;
    return o;
  }

  static torch::autograd::variable_list forward(torch::autograd::AutogradContext* ctx, torch::TensorList inputs,
                                                const c10::intrusive_ptr<SpecHolder>& holder, int64_t part,
                                                bool jacobians, double roll_gain, bool trig_from_state,
                                                int64_t param_columns, int64_t rows, int64_t dtype) {
    const StepSpec* spec = &holder->spec;
    const std::vector<Tensor> in(inputs.begin(), inputs.end());
    std::vector<fused::Column> columns;
    int64_t n = 0;
    TORCH_CHECK(FusedColumns(in, param_columns, &n, &columns) && n == rows, "FusedPart: inputs changed shape");
    const auto type = static_cast<torch::ScalarType>(dtype);
    const auto p = static_cast<fused::Part>(part);
    const fused::PartOptions options = Options(jacobians, roll_gain, trig_from_state);
    Tensor out = torch::empty({fused::OutputCount(*spec, p, options), rows}, torch::TensorOptions().dtype(type));
    if (type == torch::kFloat64)
      fused::Forward<double>(*spec, p, options, static_cast<int>(rows), columns.data(), out.data_ptr<double>());
    else
      fused::Forward<float>(*spec, p, options, static_cast<int>(rows), columns.data(), out.data_ptr<float>());
    ctx->save_for_backward(in);
    ctx->saved_data["spec"] = c10::IValue::make_capsule(holder);
    ctx->saved_data["part"] = part;
    ctx->saved_data["jacobians"] = jacobians;
    ctx->saved_data["roll_gain"] = roll_gain;
    ctx->saved_data["trig_from_state"] = trig_from_state;
    ctx->saved_data["param_columns"] = param_columns;
    ctx->saved_data["rows"] = rows;
    ctx->saved_data["dtype"] = dtype;
    return {out};
  }

  template <class F>
  static std::vector<Tensor> Gradients(torch::autograd::AutogradContext* ctx, const Tensor& grad) {
    const c10::intrusive_ptr<torch::CustomClassHolder> capsule = ctx->saved_data["spec"].toCapsule();
    const StepSpec* spec = &static_cast<const SpecHolder*>(capsule.get())->spec;
    const auto part = static_cast<fused::Part>(ctx->saved_data["part"].toInt());
    const bool jacobians = ctx->saved_data["jacobians"].toBool();
    const fused::PartOptions options = Options(jacobians, ctx->saved_data["roll_gain"].toDouble(),
                                               ctx->saved_data["trig_from_state"].toBool());
    const int64_t param_columns = ctx->saved_data["param_columns"].toInt();
    const int64_t rows = ctx->saved_data["rows"].toInt();
    const auto type = static_cast<torch::ScalarType>(ctx->saved_data["dtype"].toInt());
    const std::vector<Tensor> in = ctx->get_saved_variables();
    std::vector<fused::Column> columns;
    int64_t n = 0;
    TORCH_CHECK(FusedColumns(in, param_columns, &n, &columns) && n == rows, "FusedPart: saved inputs changed shape");
    const Tensor g = grad.to(type).contiguous();
    std::vector<Tensor> out(in.size());
    std::vector<fused::GradColumn<F>> targets(columns.size());  // per column
    const auto opts = torch::TensorOptions().dtype(type);
    std::size_t column = 0;
    for (std::size_t i = 0; i < in.size(); ++i) {
      const bool matrix = i == 0 && param_columns > 0;
      const int64_t width = matrix ? param_columns : 1;
      if (ctx->needs_input_grad(i)) {
        if (matrix) {
          out[i] = torch::empty(in[i].sizes(), opts);  // [P] (summed over the rows) or [P, rows]
          const bool reduce = in[i].dim() == 1;
          for (int64_t k = 0; k < width; ++k)
            targets[column + static_cast<std::size_t>(k)] = {out[i].data_ptr<F>() + k * (reduce ? 1 : rows), reduce};
        } else {
          const bool reduce = in[i].numel() == 1;
          out[i] = reduce ? torch::empty(in[i].sizes(), opts) : torch::empty({rows}, opts);
          targets[column] = {out[i].data_ptr<F>(), reduce};
        }
      }
      column += static_cast<std::size_t>(width);
    }
    fused::Backward<F>(*spec, part, options, static_cast<int>(rows), columns.data(), g.data_ptr<F>(), targets.data());
    for (std::size_t i = 0; i < in.size(); ++i)
      if (out[i].defined() && out[i].scalar_type() != in[i].scalar_type()) out[i] = out[i].to(in[i].scalar_type());
    return out;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto type = static_cast<torch::ScalarType>(ctx->saved_data["dtype"].toInt());
    std::vector<Tensor> out = type == torch::kFloat64 ? Gradients<double>(ctx, grads[0]) : Gradients<float>(ctx, grads[0]);
    out.resize(out.size() + 8);  // spec, part, jacobians, roll_gain, trig_from_state, param_columns, rows, dtype
    return out;
  }
};

/// A step network (an LSTM cell and a tanh MLP head, or the MLP alone) as one autograd node
/// (fused::NetForward / NetBackward). Inputs: x [rows, F], then recurrent h, c [rows, H] and
/// w_ih, w_hh, b_ih, b_hh, then each head layer's weight and bias; each parameter shared ([out,
/// in], [out]) or a group leaf ([G, out, in], [G, out]). Outputs: y, and recurrent h', c'.
struct FusedNet : torch::autograd::Function<FusedNet> {
  /// feature_major: x is [F, rows] (a fused part's feature rows) instead of [rows, F].
  static std::vector<Tensor> Apply(std::vector<Tensor> in, bool recurrent, int64_t hidden, bool feature_major = false) {
    for (Tensor& t : in)
      if (!t.is_contiguous()) t = t.contiguous();
    return apply(torch::TensorList(in), recurrent, hidden, feature_major);
  }
  static int64_t Rows(const std::vector<Tensor>& in, bool feature_major) { return in[0].size(feature_major ? 1 : 0); }

  /// Whether input k (a parameter) is a weight (2 dims shared) or a bias (1 dim shared).
  static bool IsWeight(std::size_t k, bool recurrent) {
    if (recurrent && k < 7) return k < 5;  // w_ih, w_hh, b_ih, b_hh at 3..6
    return (k - (recurrent ? 7 : 1)) % 2 == 0;
  }

  template <class F>
  static fused::NetParams<F> ParamsOf(const fused::NetLayout& L, const std::vector<Tensor>& in) {
    fused::NetParams<F> p;
    std::size_t k = L.recurrent ? 3 : 1;
    auto param = [&] {
      const Tensor& t = in[k];
      const bool grouped = t.dim() == (IsWeight(k, L.recurrent) ? 3 : 2);
      ++k;
      return fused::NetParam<F>{t.data_ptr<F>(), grouped};
    };
    if (L.recurrent) {
      p.w_ih = param();
      p.w_hh = param();
      p.b_ih = param();
      p.b_hh = param();
    }
    for (std::size_t l = 0; l < L.widths.size(); ++l) {
      p.w.push_back(param());
      p.b.push_back(param());
    }
    return p;
  }

  static fused::NetLayout Layout(const std::vector<Tensor>& in, bool recurrent, int64_t hidden, bool feature_major) {
    fused::NetLayout L;
    L.recurrent = recurrent;
    L.x_feature_major = feature_major;
    L.in = static_cast<int>(in[0].size(feature_major ? 0 : 1));
    L.hidden = static_cast<int>(hidden);
    for (std::size_t k = recurrent ? 7 : 1; k < in.size(); k += 2) L.widths.push_back(static_cast<int>(in[k].size(-2)));
    for (std::size_t k = recurrent ? 3 : 1; k < in.size(); ++k)
      if (in[k].dim() == (IsWeight(k, recurrent) ? 3 : 2)) L.groups = static_cast<int>(in[k].size(0));
    return L;
  }

  template <class F>
  static std::vector<Tensor> Forward(const std::vector<Tensor>& in, bool recurrent, int64_t hidden, bool feature_major) {
    const fused::NetLayout L = Layout(in, recurrent, hidden, feature_major);
    const int64_t rows = Rows(in, feature_major);
    const auto opt = in[0].options();
    Tensor y = torch::empty({rows, L.widths.back()}, opt);
    std::vector<Tensor> out = {y};
    F *h_out = nullptr, *c_out = nullptr;
    if (recurrent) {
      out.push_back(torch::empty({rows, hidden}, opt));
      out.push_back(torch::empty({rows, hidden}, opt));
      h_out = out[1].data_ptr<F>();
      c_out = out[2].data_ptr<F>();
    }
    fused::NetForward<F>(L, ParamsOf<F>(L, in), static_cast<int>(rows), in[0].data_ptr<F>(),
                         recurrent ? in[1].data_ptr<F>() : nullptr, recurrent ? in[2].data_ptr<F>() : nullptr,
                         y.data_ptr<F>(), h_out, c_out);
    return out;
  }

  static torch::autograd::variable_list forward(torch::autograd::AutogradContext* ctx, torch::TensorList inputs,
                                                bool recurrent, int64_t hidden, bool feature_major) {
    const std::vector<Tensor> in(inputs.begin(), inputs.end());
    for (const Tensor& t : in)
      TORCH_CHECK(t.device().is_cpu() && t.is_contiguous() && t.scalar_type() == in[0].scalar_type(),
                  "FusedNet: inputs must be contiguous CPU tensors of one dtype");
    ctx->save_for_backward(in);
    ctx->saved_data["recurrent"] = recurrent;
    ctx->saved_data["hidden"] = hidden;
    ctx->saved_data["feature_major"] = feature_major;
    return in[0].scalar_type() == torch::kFloat64 ? Forward<double>(in, recurrent, hidden, feature_major)
                                                  : Forward<float>(in, recurrent, hidden, feature_major);
  }

  template <class F>
  static std::vector<Tensor> Backward(torch::autograd::AutogradContext* ctx, const torch::autograd::variable_list& grads) {
    const bool recurrent = ctx->saved_data["recurrent"].toBool();
    const int64_t hidden = ctx->saved_data["hidden"].toInt();
    const bool feature_major = ctx->saved_data["feature_major"].toBool();
    const std::vector<Tensor> in = ctx->get_saved_variables();
    const fused::NetLayout L = Layout(in, recurrent, hidden, feature_major);
    const int64_t rows = Rows(in, feature_major);
    std::vector<Tensor> out(in.size());
    auto buffer = [&](std::size_t i) -> F* {
      if (!ctx->needs_input_grad(i)) return nullptr;
      out[i] = torch::empty_like(in[i]);
      return out[i].data_ptr<F>();
    };
    F* dx = buffer(0);
    F *dh = nullptr, *dc = nullptr;
    fused::NetGrads<F> g;
    std::size_t k = 1;
    if (recurrent) {
      dh = buffer(1);
      dc = buffer(2);
      g.w_ih = buffer(3);
      g.w_hh = buffer(4);
      g.b_ih = buffer(5);
      g.b_hh = buffer(6);
      k = 7;
    }
    for (; k < in.size(); k += 2) {
      g.w.push_back(buffer(k));
      g.b.push_back(buffer(k + 1));
    }
    const Tensor dy = grads[0].contiguous();
    const Tensor dh_out = recurrent ? grads[1].contiguous() : Tensor();
    const Tensor dc_out = recurrent ? grads[2].contiguous() : Tensor();
    fused::NetBackward<F>(L, ParamsOf<F>(L, in), static_cast<int>(rows), in[0].data_ptr<F>(),
                          recurrent ? in[1].data_ptr<F>() : nullptr, recurrent ? in[2].data_ptr<F>() : nullptr,
                          dy.data_ptr<F>(), recurrent ? dh_out.data_ptr<F>() : nullptr,
                          recurrent ? dc_out.data_ptr<F>() : nullptr, dx, dh, dc, g);
    return out;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const bool f64 = ctx->get_saved_variables()[0].scalar_type() == torch::kFloat64;
    std::vector<Tensor> out = f64 ? Backward<double>(ctx, grads) : Backward<float>(ctx, grads);
    out.resize(out.size() + 3);  // recurrent, hidden, feature_major: not tensors
    return out;
  }
};

/// A part's inputs in fused::VisitPartInputs order, the params as one matrix (ParamMatrix) first.
/// (`p` is not visited: param_matrix holds it.)
std::vector<Tensor> PartInputs(fused::Part part, bool trig_from_state, const Tensor& param_matrix,
                               const Params<Tensor>& p, const State<Tensor>& x, const Controls<Tensor>& u,
                               const TerrainInputs<Tensor>& terrain, const vehicle::StateTrig<Tensor>& trig,
                               const LearnedTerms<Tensor>& learned) {
  std::vector<Tensor> in = {param_matrix};
  in.reserve(72);
  fused::VisitPartInputs(part, trig_from_state, p, x, u, terrain, trig, learned,
                         [&](const Tensor& t) { in.push_back(t); }, false);
  return in;
}

/// The Nets policy of learn::BeliefStep (belief_step.h) for the torch model: features stacked into
/// [B, F], outputs split back into [B] columns. With `fused` (CPU passes) the networks, the
/// physics, the Euler step and the covariance step are FusedNet / FusedPart nodes; otherwise the
/// torch modules and the tensor operations of the generic functions (A and G written out).
struct TorchStepNets {
  StepNet mean, unc;
  DelayNet delay;
  const StepSpec* spec;
  const std::vector<PiVariable>* pi;
  Tensor *hm, *cm, *hu, *cu;
  const ParameterGroups* groups = nullptr;

  static Tensor Stack(const StepFeatures<Tensor>& f, int count) {
    return torch::stack(std::vector<Tensor>(f.begin(), f.begin() + count), 1);
  }
  static void Split(const Tensor& out, Tensor* dst) {
    for (int64_t k = 0; k < out.size(1); ++k) dst[k] = out.select(1, k);
  }
  // RECORD_USER_SCOPE: the scopes of torch's profiler (and of train_bench's BM_TrainOps); a flag
  // check when no profiler is attached.
  // With fused parts the features are rows of the part that computed their forces ([F, rows]).
  void Mean(const StepFeatures<Tensor>& f, Tensor* out) {
    RECORD_USER_SCOPE("bd::networks");
    const bool rows = mean_features.defined();
    Split(StepNetOutput(mean, rows ? mean_features : Stack(f, spec->feature_count()), hm, cm, rows), out);
    mean_features = Tensor();
  }
  void Uncertainty(const StepFeatures<Tensor>& f, Tensor* out) {
    RECORD_USER_SCOPE("bd::networks");
    const bool rows = unc_features.defined();
    Split(StepNetOutput(unc, rows ? unc_features : Stack(f, spec->feature_count()), hu, cu, rows), out);
    unc_features = Tensor();
  }
  // The features on the vehicle dynamics come from the fused parts (no tensor operations here).
  StepFeatures<Tensor> BaseFeatures(const StepSpec& s, const State<Tensor>& x, const Controls<Tensor>& u,
                                    const vehicle::Vec3<Tensor>& eta) const {
    if (fused && s.vehicle()) return {};
    return learn::BaseFeatures(x, u, eta);
  }
  void AppendForceFeatures(const Forces<Tensor>& F, StepFeatures<Tensor>* f) const {
    if (!fused) learn::AppendForceFeatures(F, f);
  }
  Tensor Engine(const std::array<Tensor, 3>& in) {
    RECORD_USER_SCOPE("bd::networks");
    return MlpOutput(delay->engine, torch::stack({in[0], in[1] + torch::zeros_like(in[0]), in[2]}, 1)).select(1, 0);
  }
  Tensor Steer(const std::array<Tensor, 4>& in) {
    RECORD_USER_SCOPE("bd::networks");
    return MlpOutput(delay->steer, torch::stack({in[0], in[1], in[2], in[3] + torch::zeros_like(in[0])}, 1)).select(1, 0);
  }
  /// p, or its group leaf under grouped evaluation.
  Tensor Param(const Tensor& p) const {
    if (groups != nullptr)
      if (Tensor l = groups->Of(p); l.defined()) return l;
    return p;
  }
  void AppendHead(const Mlp& head, std::vector<Tensor>* in) const {
    for (const auto& layer : head->layers) {
      in->push_back(Param(layer->weight));
      in->push_back(Param(layer->bias));
    }
  }
  Tensor StepNetOutput(StepNet& net, const Tensor& x, Tensor* h, Tensor* c, bool feature_major = false) {
    if (!fused) return net->forward(x, *h, *c, groups);
    std::vector<Tensor> in = {x};
    if (net->recurrent()) {
      in.insert(in.end(), {*h, *c, Param(net->cell->weight_ih), Param(net->cell->weight_hh), Param(net->cell->bias_ih),
                           Param(net->cell->bias_hh)});
    }
    AppendHead(net->head, &in);
    const std::vector<Tensor> out = FusedNet::Apply(std::move(in), net->recurrent(), net->hidden, feature_major);
    if (net->recurrent()) {
      *h = out[1];
      *c = out[2];
    }
    return out[0];
  }
  Tensor MlpOutput(Mlp& net, const Tensor& x) {
    if (!fused) return net->forward(x, groups);
    std::vector<Tensor> in = {x};
    AppendHead(net, &in);
    return FusedNet::Apply(std::move(in), false, 0)[0];
  }
  // The terms are unset (undefined tensors) when the fused parts run: Rates evaluates A and G.
  vehicle::ForceModelTerms<Tensor> ForceTerms(const Params<Tensor>& p, const State<Tensor>& x,
                                              const vehicle::StateTrig<Tensor>& trig) {
    if (fused) return {};
    return vehicle::ParametricForceTerms(p, x, trig);
  }
  Forces<Tensor> PriorForces(const StepSpec& s, const Params<Tensor>& p, const State<Tensor>& x,
                             const Controls<Tensor>& u, const TerrainInputs<Tensor>& terrain,
                             const vehicle::StateTrig<Tensor>& trig, const vehicle::ForceModelTerms<Tensor>& terms) {
    if (fused) {
      RECORD_USER_SCOPE("bd::physics");
      const Tensor out = Fused(fused::Part::kPriorForces, false,
                               PartInputs(fused::Part::kPriorForces, trig_from_state, param_matrix, p, x, u, terrain, trig, LearnedTerms<Tensor>{}));
      const std::vector<Tensor> e = out.narrow(0, 0, kForceSize).unbind(0);
      if (s.has_mean_net) mean_features = out.narrow(0, kForceSize, s.feature_count());
      return {e[0], e[1], e[2], e[3]};
    }
    return vehicle::ParametricForcesFromTerms(p, s.options, x, u, terrain, terms);
  }
  vehicle::Derivative<Tensor> Rates(const StepSpec& s, const Params<Tensor>& p, const State<Tensor>& x,
                                    const Controls<Tensor>& u, const TerrainInputs<Tensor>& terrain,
                                    const LearnedTerms<Tensor>& learned, const Forces<Tensor>& fp,
                                    const vehicle::StateTrig<Tensor>& trig) {
    if (fused) {
      RECORD_USER_SCOPE("bd::physics");
      const bool jacobians = s.use_A || s.use_G;
      const Tensor out = Fused(fused::Part::kRates, jacobians, PartInputs(fused::Part::kRates, trig_from_state, param_matrix, p, x, u, terrain, trig, learned));
      vehicle::Derivative<Tensor> d;  // total and parametric; xdot stays unset (Euler takes the step)
      d.parametric = fp;
      const std::vector<Tensor> e = out.narrow(0, 0, kForceSize).unbind(0);  // F; Euler takes the state rows
      for (int k = 0; k < kForceSize; ++k) d.total[k] = e[static_cast<std::size_t>(k)];
      state_rows = out.narrow(0, kForceSize, kStateSize);
      if (jacobians) {
        const int64_t rows = out.size(1), M = s.pi_count, at = int{kForceSize} + int{kStateSize};
        belief::SquareMat<Tensor, 4> A;
        torch_math::Unsplit(out.narrow(0, at, 16).view({4, 4, rows}), 4, &A);
        std::array<std::array<Tensor, kMaxPi>, 4> G;
        if (M > 0) torch_math::Unsplit(out.narrow(0, at + 16, 4 * M).view({4, M, rows}), static_cast<int>(M), &G);
        fused_jacobians = {A, G};
      }
      if (s.has_unc_net) {
        const int64_t at = int{kForceSize} + int{kStateSize} + (jacobians ? 16 + 4 * s.pi_count : 0);
        unc_features = out.narrow(0, at, s.feature_count());
      }
      return d;
    }
    return vehicle::StateDerivativeFromForces(p, s.options, x, u, terrain, learned, fp, trig);
  }
  void Euler(const State<Tensor>& x, const vehicle::Derivative<Tensor>& d, double dt, State<Tensor>* next) {
    if (state_rows.defined()) {  // evaluated by Rates
      const std::vector<Tensor> rows = state_rows.unbind(0);
      for (int k = 0; k < kStateSize; ++k) (*next)[k] = rows[static_cast<std::size_t>(k)];
      return;
    }
    *next = EulerStep(x, d.xdot, dt);
  }
  void Covariance(const StepSpec& s, const NoiseConstants<Tensor>& noise, const std::array<std::array<Tensor, kMaxPi>, 4>& G,
                  const std::array<Tensor, kMaxPi>& q, const std::array<Tensor, kPacked4>& qprime, const Tensor& lateral,
                  const belief::SquareMat<Tensor, 4>& A, belief::SquareMat<Tensor, 4>* P) {
    if (!fused) {
      *P = CovarianceStep(s, noise, G, q, qprime, lateral, A, *P);
      return;
    }
    RECORD_USER_SCOPE("bd::covariance");
    std::vector<Tensor> in;
    in.reserve(96);
    const belief::SquareMat<Tensor, 4>& p = *P;
    fused::VisitCovarianceInputs(s, noise.roll_gain > 0.0, p, A, G, q, qprime, noise, lateral,
                                 [&](const Tensor& t) { in.push_back(t); });
    const Tensor out = ApplyPart(fused::Part::kCovariance, false, noise.roll_gain, false, 0, in,
                                 lateral.scalar_type());
    torch_math::Unsplit(out.view({4, 4, out.size(1)}), 4, P);
  }
  /// A physics part as a FusedPart node; `in` from PartInputs (the params as one matrix first).
  Tensor Fused(fused::Part part, bool jacobians, const std::vector<Tensor>& in) const {
    const torch::ScalarType type = in[1 + kPx].scalar_type();  // the state's (after the params)
    return ApplyPart(part, jacobians, 0.0, trig_from_state, static_cast<int64_t>(ParamCount()), in, type);
  }
  /// Any part as a FusedPart node with outputs in `type`; `param_columns` as FusedColumns takes it.
  Tensor ApplyPart(fused::Part part, bool jacobians, double roll_gain, bool trig, int64_t param_columns,
                   const std::vector<Tensor>& in, torch::ScalarType type) const {
    int64_t rows = 0;
    std::vector<fused::Column> columns;
    if (!FusedColumns(in, param_columns, &rows, &columns))
      throw std::logic_error("fused step: the part's tensors are not CPU float/double scalars or [rows]");
    return FusedPart::apply(torch::TensorList(in), spec_holder, static_cast<int64_t>(part), jacobians, roll_gain, trig,
                            param_columns, rows, static_cast<int64_t>(type))[0];
  }
  void Jacobians(const StepSpec& s, const Params<Tensor>& p, const State<Tensor>& x, const Controls<Tensor>& u,
                 const TerrainInputs<Tensor>& terrain, const LearnedTerms<Tensor>& learned,
                 const vehicle::ForceModelTerms<Tensor>& terms, belief::SquareMat<Tensor, 4>* A,
                 std::array<std::array<Tensor, kMaxPi>, 4>* G) {
    if (fused_jacobians) {  // evaluated by Rates with the same inputs
      *A = fused_jacobians->first;
      for (int r = 0; r < 4; ++r)
        for (int m = 0; m < s.pi_count; ++m) (*G)[r][m] = fused_jacobians->second[r][m];
      fused_jacobians.reset();
      return;
    }
    RECORD_USER_SCOPE("bd::jacobians");
    AnalyticBeliefJacobians(s, p, x, u, terrain, learned, terms, A, G);
  }
  /// The physics and the networks as fused nodes (HybridBeliefModelImpl::fused_physics() and the
  /// pass on the CPU); else the tensor operations of the generic functions and modules.
  bool fused = false;
  /// The physics parts evaluate the state's trigonometry themselves (set with fused when nothing
  /// else of the step reads it: no map, no gains, vehicle dynamics); the step's trig is then unset.
  bool trig_from_state = false;
  /// [16, rows]: the fused step's next state (Rates sets it, Euler hands out its rows, the pass
  /// keeps it as the step's mean and clears it).
  Tensor state_rows = {};
  Tensor param_matrix = {};  ///< ParamMatrix of the pass's params (set with fused)
  c10::intrusive_ptr<SpecHolder> spec_holder = {};  ///< a copy of *spec for the fused nodes (set with fused)
  Tensor mean_features = {}, unc_features = {};  ///< [F, rows] from PriorForces / Rates, for the next Mean / Uncertainty
  std::optional<std::pair<belief::SquareMat<Tensor, 4>, std::array<std::array<Tensor, kMaxPi>, 4>>> fused_jacobians = std::nullopt;
  // Training is open loop; a RolloutEnvironment's gains give the runtime's A - B K E.
  void ClosedLoop(const State<Tensor>& x, const vehicle::StateTrig<Tensor>& trig, belief::SquareMat<Tensor, 4>* A) {
    if (gains != nullptr) *A = vehicle::ClosedLoopA(*params, spec->options, x, *A, *gains, trig);
  }
  const vehicle::FeedbackGains* gains = nullptr;
  const Params<Tensor>* params = nullptr;
};

// The terrain under the wheels of states x from the environment's map: runtime::TerrainAt (and the
// kernels' QueryTerrain) in tensor ops, the same arithmetic in the same order, batched over the
// four wheels ([4, B] tensors) so that all 16 corner cells are one index_select.
TerrainInputs<Tensor> MapTerrain(const RolloutEnvironment& env, const Params<Tensor>& p, const State<Tensor>& x,
                                 const vehicle::StateTrig<Tensor>& trig) {
  const Tensor zero = torch::zeros_like(x[kYaw]);
  const auto wheels = vehicle::WheelQueryPoints(p, x, zero, trig);
  const Tensor &cy = trig.cos_yaw, &sy = trig.sin_yaw;
  const double lx = static_cast<double>(env.size_x) * env.resolution, ly = static_cast<double>(env.size_y) * env.resolution;
  const int64_t di = env.size_x > 1 ? 1 : 0, dj = env.size_y > 1 ? env.size_x : 0;
  const Tensor wx = torch::stack({wheels[0][0], wheels[1][0], wheels[2][0], wheels[3][0]});  // [4, B]
  const Tensor wy = torch::stack({wheels[0][1], wheels[1][1], wheels[2][1], wheels[3][1]});
  const Tensor tx = env.top_x - wx, ty = env.top_y - wy;
  const Tensor inside = (tx >= 0.0) & (tx < lx) & (ty >= 0.0) & (ty < ly);
  // Outside wheels read cell (0, 0) (any valid index) and are replaced below.
  const Tensor u = torch::where(inside, torch::clamp(tx / env.resolution - 0.5, 0.0, static_cast<double>(env.size_x - 1)), 0.0);
  const Tensor v = torch::where(inside, torch::clamp(ty / env.resolution - 0.5, 0.0, static_cast<double>(env.size_y - 1)), 0.0);
  const Tensor i0 = torch::clamp_max(torch::floor(u), static_cast<double>(std::max<int64_t>(env.size_x - 2, 0)));
  const Tensor j0 = torch::clamp_max(torch::floor(v), static_cast<double>(std::max<int64_t>(env.size_y - 2, 0)));
  const Tensor a = (u - i0).unsqueeze(2), b = (v - j0).unsqueeze(2);  // [4, B, 1]
  const Tensor base = i0.to(torch::kLong) + j0.to(torch::kLong) * env.size_x;
  const Tensor corners = env.cells.index_select(0, torch::stack({base, base + di, base + dj, base + di + dj}).flatten())
                             .view({4, 4, -1, 4});  // [corner, wheel, B, (z, nx, ny, nz)]
  const Tensor comp = (1 - a) * (1 - b) * corners[0] + a * (1 - b) * corners[1] + (1 - a) * b * corners[2] + a * b * corners[3];
  const Tensor known = inside & torch::isfinite(comp).all(2);  // [4, B]
  const Tensor nx = torch::where(known, comp.select(2, 1), 0.0), ny = torch::where(known, comp.select(2, 2), 0.0);
  const Tensor nz = torch::where(known, comp.select(2, 3), 1.0);
  const Tensor gz = torch::where(known, comp.select(2, 0), x[kPz].unsqueeze(0));
  const Tensor bx = cy * nx + sy * ny, by = cy * ny - sy * nx;  // rotated into the yaw-aligned body frame
  TerrainInputs<Tensor> out;
  Vec3<Tensor> mean{zero, zero, zero};
  for (int w = 0; w < kWheelCount; ++w) {
    out.ground_z[w] = gz[w];
    out.wheel_normal[w] = {bx[w], by[w], nz[w]};
    for (int k = 0; k < 3; ++k) mean[k] = mean[k] + out.wheel_normal[w][k];
  }
  const Tensor norm = torch::sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2]);
  for (int k = 0; k < 3; ++k) out.normal[k] = mean[k] / norm;
  return out;
}

}  // namespace

HybridBeliefModelImpl::HybridBeliefModelImpl(const ModelConfig& config, const Params<double>& params)
    : config_(config), pi_(config.EffectivePi()), nets_(std::make_shared<Nets>()) {
  std::string error;
  if (!config_.IsValid(&error)) throw std::invalid_argument("invalid model config: " + error);
  spec_ = MakeStepSpec(config_);
  if (!ParamsValid(params, &error)) throw std::invalid_argument("invalid vehicle params: " + error);
  const auto opts = torch::TensorOptions().dtype(torch::kFloat64);
  const auto trainable = TrainableFitConstants(config_);
  const std::set<std::string> train_set(trainable.begin(), trainable.end());
  Params<double> copy = params;
  std::vector<double> values;
  ForEachParam(copy, [&](std::string_view, double& v) { values.push_back(v); });
  std::size_t k = 0;
  ForEachParam(params_, [&](std::string_view name, Tensor& t) {
    Tensor v = torch::tensor(values[k++], opts);
    const std::string n = fmt::format("fit_{}", name);
    t = train_set.count(std::string(name)) ? register_parameter(n, v, true) : register_buffer(n, v);
  });

  const auto& s = config_.structure;
  const auto& a = config_.architecture;
  const int64_t M = static_cast<int64_t>(pi_.size());
  // Noise constants.
  if (s.use_G) {
    std::vector<double> init;
    for (const auto& v : pi_) init.push_back(std::log(InitialNoiseScale(v)));
    log_noise_scale_ = register_parameter("noise_log_c_sigma", torch::tensor(init, opts));
  }
  if (s.use_Qprime) {
    std::vector<double> init(belief::kPackedSize<4>);
    for (std::size_t r = 0; r < 4; ++r)
      for (std::size_t c = r; c < 4; ++c)
        init[belief::PackedIndex<4>(r, c)] =
            std::log(r == c ? kInitialKappa[r] : 0.1 * std::sqrt(kInitialKappa[r] * kInitialKappa[c]));
    log_kappa_scale_ = register_parameter("noise_log_c_kappa", torch::tensor(init, opts));
  }
  const int64_t q_out = s.use_G ? M : 0;
  const int64_t qp_out = s.use_Qprime ? static_cast<int64_t>(belief::kPackedSize<4>) : 0;
  if (a.uncertainty == NetKind::kNone) {
    if (q_out > 0) const_q_ = register_parameter("noise_q", torch::zeros({q_out}, opts));
    if (qp_out > 0) {
      // Start the off-diagonals at tanh^-1(0) = 0, the diagonals at sigmoid(0) = 0.5.
      const_qprime_ = register_parameter("noise_qprime", torch::zeros({qp_out}, opts));
    }
  }
  const int64_t p0_size = config_.init.p0_diagonal ? 4 : static_cast<int64_t>(belief::kPackedSize<4>);
  if (config_.init.p0 == P0Mode::kMeta) meta_p0_ = register_parameter("noise_meta_p0", torch::full({p0_size}, -2.0, opts));

  // Networks.
  Nets& n = *nets_;
  const bool has_init = config_.HasInitNetwork();
  n.mean_out = a.mean == NetKind::kNone ? 0 : (s.force_space ? kForceSize : 6);
  n.unc_out = a.uncertainty == NetKind::kNone ? 0 : q_out + qp_out;
  const int64_t mean_in = kBaseFeatures + (s.prior_inputs && s.dynamics == Dynamics::kVehicle ? kForceSize : 0);
  const int64_t unc_in = mean_in;
  const ModelConfig::Sizes& z = config_.sizes;
  if (s.combined) {
    n.mean = register_module("mean", StepNet(a.mean, mean_in, n.mean_out + n.unc_out, z, 0.1));
  } else {
    if (a.mean != NetKind::kNone) n.mean = register_module("mean", StepNet(a.mean, mean_in, n.mean_out, z, 0.1));
    if (a.uncertainty != NetKind::kNone) n.unc = register_module("unc", StepNet(a.uncertainty, unc_in, n.unc_out, z, 1.0));
  }
  n.init_mean = has_init && a.mean == NetKind::kILstm;
  n.init_unc = has_init && !s.combined && a.uncertainty == NetKind::kILstm;
  n.p0_size = config_.init.p0 == P0Mode::kPredicted ? p0_size : 0;
  n.init_out = (n.init_mean ? 2 * z.predictor_hidden : 0) + (n.init_unc ? 2 * z.predictor_hidden : 0) + n.p0_size;
  if (has_init && n.init_out > 0) n.init = register_module("init", InitNet(kBaseFeatures, n.init_out, z));
  if (config_.HasDelayNetworks()) {
    n.delay = register_module("delay", DelayNet(config_.delay));
    // Fixed during Train() unless TA / TA Full (paper: the delay models "remain fixed during
    // training of the other networks unless otherwise noted"); FitDelayModels trains them.
    for (auto& t : n.delay->parameters()) t.requires_grad_(config_.TrainDelayModels());
  }
  to(torch::kFloat64);  // networks are created in the default dtype; the model starts in float64
}

ModelOptions HybridBeliefModelImpl::DynamicsOptions() const {
  ModelOptions opt;
  opt.dt = config_.dt;
  opt.learned_engine = config_.delay.engine != EngineDelay::kParametric;
  opt.learned_steer = config_.delay.steer == SteerDelay::kLearned;
  return opt;
}

void HybridBeliefModelImpl::SetDelayTerms(const Params<Tensor>& p, const State<Tensor>& x, const Controls<Tensor>& u,
                                          LearnedTerms<Tensor>* learned) {
  Nets& n = *nets_;
  TorchStepNets nets{n.mean, n.unc, n.delay, &spec_, &pi_, nullptr, nullptr, nullptr, nullptr};
  switch (config_.delay.engine) {
    case EngineDelay::kParametric: break;
    case EngineDelay::kNone: learned->rpm_rate = torch::zeros_like(x[kVx]); break;
    case EngineDelay::kLearned: learned->rpm_rate = EngineRate(p, x, u, nets.Engine(EngineNetInputs(x, u))); break;
  }
  if (config_.delay.steer == SteerDelay::kLearned) learned->steer_accel = SteerAccel(p, x, nets.Steer(SteerNetInputs(x, u)));
}

std::vector<Tensor> HybridBeliefModelImpl::DelayNetworkParameters() {
  if (!nets_->delay) return {};
  return nets_->delay->parameters();
}

Params<double> HybridBeliefModelImpl::FitConstants() const {
  Params<double> out;
  std::vector<double> values;
  Params<Tensor> copy = params_;
  ForEachParam(copy, [&](std::string_view, Tensor& t) { values.push_back(t.detach().to(torch::kCPU).item<double>()); });
  std::size_t k = 0;
  ForEachParam(out, [&](std::string_view, double& v) { v = values[k++]; });
  return out;
}

int HybridBeliefModelImpl::ProjectFitConstants() {
  torch::NoGradGuard guard;
  int moved = 0;
  ForEachParam(params_, [&](std::string_view name, Tensor& t) {
    const vehicle::ParamBound* b = vehicle::FindParamBound(name);
    if (b == nullptr || !t.requires_grad()) return;  // buffers are fixed and were valid at load
    const double v = t.item<double>(), projected = vehicle::ProjectIntoBound(*b, v);
    if (projected == v) return;
    t.fill_(projected);
    ++moved;
  });
  return moved;
}

int64_t HybridBeliefModelImpl::NetworkParameterCount() const {
  int64_t count = 0;
  for (const auto& item : named_parameters(true)) {
    const std::string& key = item.key();
    if (StartsWith(key, "fit_") || StartsWith(key, "noise_")) continue;
    count += item.value().numel();
  }
  return count;
}

std::vector<Tensor> HybridBeliefModelImpl::BeginGroups(int64_t groups, const std::vector<Tensor>& step) {
  if (groups < 1) throw std::invalid_argument(fmt::format("BeginGroups: groups must be >= 1 (got {})", groups));
  std::unordered_map<const c10::TensorImpl*, const vehicle::ParamBound*> bounds;
  ForEachParam(params_, [&](std::string_view name, Tensor& t) {
    if (const vehicle::ParamBound* b = vehicle::FindParamBound(name)) bounds.emplace(t.unsafeGetTensorImpl(), b);
  });
  auto g = std::make_shared<ParameterGroups>();
  g->groups = groups;
  std::vector<Tensor> leaves;
  std::size_t index = 0;
  torch::NoGradGuard no_grad;
  for (const auto& p : parameters()) {
    if (!p.requires_grad()) continue;
    std::vector<int64_t> reps(static_cast<std::size_t>(p.dim()) + 1, 1);
    reps[0] = groups;
    Tensor value = p.detach().unsqueeze(0).repeat(reps);
    if (!step.empty()) {
      if (index >= step.size()) throw std::invalid_argument("BeginGroups: fewer steps than trainable parameters");
      const Tensor& d = step[index];
      if (d.defined()) {
        if (d.sizes() != p.sizes()) throw std::invalid_argument(fmt::format("BeginGroups: step {} has the wrong shape", index));
        const Tensor k = torch::arange(groups, p.options()).view(reps);  // [groups, 1, ...]: group g moves g steps
        value = value + k * d.unsqueeze(0);
      }
      if (const auto b = bounds.find(p.unsafeGetTensorImpl()); b != bounds.end() && d.defined()) {
        Tensor host = value.to(torch::kCPU, torch::kFloat64).contiguous();  // [groups]: a fit constant is a scalar
        double* v = host.data_ptr<double>();
        for (int64_t k = 0; k < host.numel(); ++k) v[k] = vehicle::ProjectIntoBound(*b->second, v[k]);
        value = host.to(p.options());
      }
    }
    ++index;
    Tensor leaf = value.requires_grad_(true);
    g->leaf.emplace(p.unsafeGetTensorImpl(), leaf);
    leaves.push_back(leaf);
  }
  if (!step.empty() && index != step.size()) throw std::invalid_argument("BeginGroups: more steps than trainable parameters");
  groups_ = std::move(g);
  return leaves;
}

void HybridBeliefModelImpl::EndGroups() { groups_.reset(); }

ModelFile HybridBeliefModelImpl::Export() {
  ModelFile f;
  f.config = config_;
  f.params = FitConstants();
  for (const auto& item : named_parameters(true)) {
    if (StartsWith(item.key(), "fit_")) continue;
    NamedArray a;
    a.name = item.key();
    const Tensor t = item.value().detach().to(torch::kCPU, torch::kFloat64).contiguous();
    a.shape = t.sizes().vec();
    a.values.assign(t.data_ptr<double>(), t.data_ptr<double>() + t.numel());
    f.arrays.push_back(std::move(a));
  }
  if (roll_gain_ > 0.0) f.arrays.push_back({kRollGainArray, {1}, {roll_gain_}});
  return f;
}

void HybridBeliefModelImpl::set_roll_gain(double gain) {
  if (!(std::isfinite(gain) && gain >= 0.0))
    throw std::invalid_argument(fmt::format("roll_gain must be finite and >= 0 (got {})", gain));
  roll_gain_ = gain;
}

HybridBeliefModel ImportModel(const ModelFile& file) {
  HybridBeliefModel model(file.config, file.params);
  torch::NoGradGuard guard;
  std::size_t used = 0;
  for (auto& item : model->named_parameters(true)) {
    if (StartsWith(item.key(), "fit_")) continue;
    const NamedArray* a = file.Find(item.key());
    if (a == nullptr) throw std::invalid_argument("model file lacks array " + item.key());
    if (a->shape != item.value().sizes().vec())
      throw std::invalid_argument("model file array " + item.key() + " has the wrong shape");
    item.value().copy_(torch::tensor(a->values, torch::kFloat64).view(a->shape));
    ++used;
  }
  if (file.Find(kRollGainArray) != nullptr) {
    model->set_roll_gain(RollGain(file));
    ++used;
  }
  if (used != file.arrays.size()) throw std::invalid_argument("model file has arrays this config does not use");
  return model;
}

RolloutEnvironment RolloutEnvironment::On(const TerrainCells& terrain, torch::Dtype dtype,
                                          std::optional<vehicle::FeedbackGains> gains) {
  if (terrain.size_x < 1 || terrain.size_y < 1 ||
      terrain.cells.size() != static_cast<std::size_t>(terrain.size_x * terrain.size_y) * 4)
    throw std::invalid_argument(fmt::format("RolloutEnvironment: {} cell values for a {} x {} map (4 per cell)",
                                            terrain.cells.size(), terrain.size_x, terrain.size_y));
  RolloutEnvironment env;
  env.cells = torch::from_blob(const_cast<float*>(terrain.cells.data()), {terrain.size_x * terrain.size_y, 4},
                               torch::TensorOptions().dtype(torch::kFloat32))
                  .to(dtype, /*non_blocking=*/false, /*copy=*/true);
  env.size_x = terrain.size_x;
  env.size_y = terrain.size_y;
  env.top_x = terrain.top_x;
  env.top_y = terrain.top_y;
  env.resolution = terrain.resolution;
  env.gains = gains;
  return env;
}

ForwardResult HybridBeliefModelImpl::forward(const TrajectoryBatch& batch) { return forward(batch, nullptr); }

ForwardResult HybridBeliefModelImpl::forward(const TrajectoryBatch& batch, const RolloutEnvironment* environment) {
  const torch_math::UnstackMemo::Scope memo_scope;  // the re-stack memo lives for one pass
  std::string error;
  if (!batch.IsValid(&error)) throw std::invalid_argument("HybridBeliefModel::forward: " + error);
  if (batch.x0.scalar_type() != params_.mass.scalar_type() || batch.x0.device() != params_.mass.device())
    throw std::invalid_argument("HybridBeliefModel::forward: the batch's dtype/device differ from the model's (use To / Module::to)");
  const auto& s = config_.structure;
  Nets& n = *nets_;
  const int64_t B = batch.batch();
  const int64_t T = batch.horizon();
  const int64_t M = static_cast<int64_t>(pi_.size());
  const double dt = config_.dt;
  const bool vehicle_dyn = s.dynamics == Dynamics::kVehicle;
  // delay.engine none: the log has no RPM; the rpm state is frozen at rpm_reference everywhere
  // (x0, history frames and targets, so the "Full" regularisation sees zero rpm error).
  const bool frozen_rpm = vehicle_dyn && config_.delay.engine == EngineDelay::kNone;
  TrajectoryBatch frozen;
  if (frozen_rpm) {
    auto set_rpm = [&](const Tensor& t) {
      Tensor c = t.clone();
      if (c.size(-1) > kRpm) c.select(-1, kRpm).fill_(config_.delay.rpm_reference);
      return c;
    };
    frozen = {set_rpm(batch.history), set_rpm(batch.x0), batch.controls, batch.normal, set_rpm(batch.targets),
              batch.rpm_measured};
  }
  const TrajectoryBatch& bt = frozen_rpm ? frozen : batch;
  // Grouped evaluation (BeginGroups): each trainable parameter as its group's value per row.
  const ParameterGroups* groups = groups_.get();
  if (groups != nullptr && B % groups->groups != 0)
    throw std::invalid_argument(fmt::format("HybridBeliefModel::forward: a batch of {} rows is not {} equal groups", B,
                                            groups->groups));
  auto per_row = [&](const Tensor& t) { return groups != nullptr ? groups->PerRow(t, B) : t; };
  Params<Tensor> grouped_params;
  if (groups != nullptr) {
    grouped_params = params_;
    ForEachParam(grouped_params, [&](std::string_view, Tensor& t) { t = per_row(t); });
  }
  const Params<Tensor>& params = groups != nullptr ? grouped_params : params_;
  const bool on_map = environment != nullptr && environment->cells.defined();
  if (on_map && (environment->cells.dim() != 2 || environment->cells.size(1) != 4 ||
                 environment->cells.size(0) != environment->size_x * environment->size_y || environment->size_x < 1 ||
                 environment->size_y < 1 || !(environment->resolution > 0.0) ||
                 environment->cells.scalar_type() != bt.x0.scalar_type()))
    throw std::invalid_argument("HybridBeliefModel::forward: RolloutEnvironment cells must be [size_x * size_y, 4] in the "
                                "model's dtype, with sizes >= 1 and a resolution > 0");

  // ---- initial state
  State<Tensor> x;
  for (int k = 0; k < kStateSize; ++k) x[k] = bt.x0.select(1, k);
  const Tensor like = x[0];

  // ---- init network over history + frame at t0
  Tensor init_out;
  if (n.init) {
    const int64_t expected_h = std::llround(config_.init.tau / dt);
    if (bt.history.size(1) != expected_h)
      throw std::invalid_argument(fmt::format("HybridBeliefModel::forward: history has {} frames, the config's tau = {} s "
                                              "at dt = {} s needs {}", bt.history.size(1), config_.init.tau, dt, expected_h));
    // The shared feature definition (belief_step.h) on [B, H] columns of the history and on the
    // frame at t0 (x0, the first control, the first normal).
    const Tensor& h = bt.history;
    State<Tensor> xh;
    Controls<Tensor> uh, u0;
    Vec3<Tensor> eh, e0;
    for (int k = 0; k < kStateSize; ++k) xh[k] = h.select(-1, k);
    for (int k = 0; k < kControlSize; ++k) {
      uh[k] = h.select(-1, kHistControl + k);
      u0[k] = batch.controls.select(1, 0).select(1, k);
    }
    for (int k = 0; k < 3; ++k) eh[k] = h.select(-1, kHistNormal + k);
    if (on_map) {
      e0 = MapTerrain(*environment, params, x, vehicle::StateTrigOf(params, x)).normal;  // the runtime's t0 frame: the map at x0
    } else {
      for (int k = 0; k < 3; ++k) e0[k] = batch.normal.select(1, 0).select(1, k);
    }
    const StepFeatures<Tensor> fh = learn::BaseFeatures(xh, uh, eh), f0 = learn::BaseFeatures(x, u0, e0);
    const Tensor hist_feat = torch::stack(std::vector<Tensor>(fh.begin(), fh.begin() + kBaseFeatures), 2);
    const Tensor now = torch::stack(std::vector<Tensor>(f0.begin(), f0.begin() + kBaseFeatures), 1);
    init_out = n.init->forward(torch::cat({hist_feat, now.unsqueeze(1)}, 1), groups);
  }
  const int64_t H = config_.sizes.predictor_hidden;
  int64_t off = 0;
  auto zeros_state = [&]() { return torch::zeros({B, H}, bt.x0.options()); };
  Tensor hm = zeros_state(), cm = zeros_state(), hu = zeros_state(), cu = zeros_state();
  if (n.init_mean) {
    hm = init_out.slice(1, off, off + H);
    cm = init_out.slice(1, off + H, off + 2 * H);
    off += 2 * H;
  }
  if (n.init_unc) {
    hu = init_out.slice(1, off, off + H);
    cu = init_out.slice(1, off + H, off + 2 * H);
    off += 2 * H;
  }

  // ---- P0 (belief_step.h)
  auto packed_values = [&](const Tensor& v) {
    std::array<Tensor, kPacked4> a;
    for (int64_t i = 0; i < v.size(-1); ++i) a[static_cast<std::size_t>(i)] = v.select(-1, i);
    return a;
  };
  belief::SquareMat<Tensor, 4> P;
  switch (config_.init.p0) {
    case P0Mode::kFixed: P = FixedP0(like, config_.init.p0_fixed); break;
    case P0Mode::kMeta:
      P = LearnedP0(packed_values(per_row(meta_p0_)), config_.init.p0_diagonal, config_.init.p0_fixed, config_.init.p0_scale, like);
      break;
    case P0Mode::kPredicted:
      P = LearnedP0(packed_values(init_out.slice(1, off, off + n.p0_size)), config_.init.p0_diagonal,
                    config_.init.p0_fixed, config_.init.p0_scale, like);
      break;
  }

  // ---- constants of Q
  const Tensor zero = math::constant(like, 0.0);
  NoiseConstants<Tensor> noise;
  noise.c_sigma.fill(zero);
  noise.const_q.fill(zero);
  noise.const_qprime.fill(zero);
  noise.c_kappa = belief::FilledMat<4, 4>(like, 0.0);
  if (s.use_G) {
    const Tensor cs = torch::exp(per_row(log_noise_scale_));  // [M], or [B, M] grouped
    for (int64_t m = 0; m < M; ++m) noise.c_sigma[m] = cs.select(-1, m);
  }
  if (s.use_Qprime) {
    const Tensor ck = torch::exp(per_row(log_kappa_scale_));
    for (std::size_t r = 0; r < 4; ++r)
      for (std::size_t c = r; c < 4; ++c)
        noise.c_kappa[r][c] = noise.c_kappa[c][r] = ck.select(-1, static_cast<int64_t>(belief::PackedIndex<4>(r, c)));
  }
  if (const_q_.defined()) {
    const Tensor q = per_row(const_q_);
    for (int64_t m = 0; m < M; ++m) noise.const_q[m] = q.select(-1, m);
  }
  if (const_qprime_.defined()) {
    const Tensor qp = per_row(const_qprime_);
    for (int i = 0; i < kPacked4; ++i) noise.const_qprime[i] = qp.select(-1, i);
  }
  noise.roll_gain = roll_gain_;
  std::vector<Tensor> means{bt.x0};
  std::vector<Tensor> covs;
  // [B, 4, 4]; after the first step P is the views of Propagate's product, which Stack returns as is.
  auto stack_p = [&](const belief::SquareMat<Tensor, 4>& p) {
    return torch_math::Stack(p).movedim({0, 1}, {-2, -1}).expand({B, 4, 4});  // [4, 4, B] -> [B, 4, 4]
  };
  covs.push_back(stack_p(P));

  // ---- the shared belief step (belief_step.h); the networks run as batched tensor ops.
  TorchStepNets nets{n.mean, n.unc, n.delay, &spec_, &pi_, &hm, &cm, &hu, &cu, groups};
  nets.fused = fused_physics_ && bt.x0.device().is_cpu();
  if (nets.fused) {
    nets.spec_holder = c10::make_intrusive<SpecHolder>(spec_);
    nets.param_matrix = ParamMatrix(params);
    nets.trig_from_state = environment == nullptr && spec_.vehicle();
  }
  if (environment != nullptr && environment->gains) {
    nets.gains = &*environment->gains;
    nets.params = &params;
  }
  for (int64_t t = 0; t < T; ++t) {
    Controls<Tensor> u;
    for (int k = 0; k < kControlSize; ++k) u[k] = batch.controls.select(1, t).select(1, k);
    // The state's sin/cos once per step, for the terrain and the whole belief step.
    const vehicle::StateTrig<Tensor> trig = nets.trig_from_state ? vehicle::StateTrig<Tensor>{} : vehicle::StateTrigOf(params, x);
    TerrainInputs<Tensor> terrain;
    if (on_map) {
      terrain = MapTerrain(*environment, params, x, trig);
    } else {
      // Training-time terrain: the logged normal at the true state, ground flat at p_z (the
      // suspension states are not in the loss).
      const Tensor eta = batch.normal.select(1, t);
      terrain.normal = {eta.select(1, 0), eta.select(1, 1), eta.select(1, 2)};
      for (int w = 0; w < kWheelCount; ++w) {
        terrain.ground_z[w] = x[kPz].detach();
        terrain.wheel_normal[w] = terrain.normal;
      }
    }
    BeliefStep(spec_, params, noise, nets, u, terrain, trig, &x, &P);
    // [B, 16]: the fused step's state rows as they are (x holds their views), or the entries stacked.
    means.push_back(nets.state_rows.defined() ? nets.state_rows.t() : torch::stack(std::vector<Tensor>(x.begin(), x.end()), 1));
    nets.state_rows = Tensor();
    covs.push_back(stack_p(P));
  }

  ForwardResult r;
  r.means = torch::stack(means, 1);       // [B, T+1, 16]
  r.covariances = torch::stack(covs, 1);  // [B, T+1, 4, 4]
  const Tensor bidx = torch::tensor(std::vector<int64_t>(kBeliefStateIndex.begin(), kBeliefStateIndex.end()),
                                    torch::TensorOptions().dtype(torch::kLong).device(bt.x0.device()));
  const Tensor e = bt.targets.index_select(2, bidx) - r.means.index_select(2, bidx);
  r.nll_steps = GaussianNll(r.covariances, e, config_.loss.jitter, &r.jittered, &r.max_jitter);
  r.nll = r.nll_steps.sum(1);
  // Regularisation on states outside x~.
  std::vector<std::pair<int, double>> reg_states;  // (state, unit scale)
  if (config_.loss.mode != LossMode::kLess) {
    if (config_.FullRegularisation()) {
      // Every state outside x~ except the six suspension states: training propagates those on
      // flat ground at p_z (terrain above), so their errors say nothing about the model, and
      // their gradients would reach v_x and delta through the load transfer.
      for (int k = 0; k < kPz; ++k) {
        if (k == kPx || k == kPy || k == kYaw || k == kVx) continue;
        const double unit = k == kRpm ? kRpmScale : (k == kSteer || k == kSteerRate) ? kSteerScale : 1.0;
        reg_states.emplace_back(k, unit);
      }
    } else {
      reg_states = {{kVy, 1.0}, {kYawRate, 1.0}};
    }
  }
  if (reg_states.empty() || config_.loss.c_pi == 0.0) {
    r.reg = torch::zeros({B}, bt.x0.options());
  } else {
    std::vector<int64_t> idx;
    std::vector<double> w;
    for (const auto& [k, unit] : reg_states) {
      idx.push_back(k);
      w.push_back(unit * config_.loss.c_pi);
    }
    const Tensor it = torch::tensor(idx, torch::TensorOptions().dtype(torch::kLong).device(bt.x0.device()));
    const Tensor wt = torch::tensor(w, bt.x0.options());
    const Tensor d = (bt.targets.index_select(2, it) - r.means.index_select(2, it)) * wt;
    r.reg = torch::sqrt(d.square().sum(2) + 1e-12).sum(1);
  }
  r.loss = r.nll + r.reg;
  return r;
}

double TimeTorchRollout(const ModelFile& file, const TorchRolloutWork& work, int threads, int repeats) {
  const int samples = work.samples, horizon = work.horizon;
  if (samples < 1 || horizon < 1 || work.controls.size() != static_cast<std::size_t>(samples) * horizon * kControlSize)
    throw std::invalid_argument("TimeTorchRollout: controls must be [samples][horizon][3] with samples, horizon >= 1");
  HybridBeliefModel model = ImportModel(file);
  model->to(torch::kFloat32);
  model->eval();
  model->set_fused_physics(false);  // the baseline is the rollout as LibTorch tensor operations
  const int64_t H = file.config.HasInitNetwork() ? std::llround(file.config.init.tau / file.config.dt) : 0;
  if (work.history.size() != static_cast<std::size_t>(H) * kHistoryChannels)
    throw std::invalid_argument(fmt::format("TimeTorchRollout: history must be [{}][{}]", H, kHistoryChannels));
  RolloutEnvironment env;
  if (work.terrain) env = RolloutEnvironment::On(*work.terrain, torch::kFloat32);
  env.gains = work.gains;
  const int previous_threads = torch::get_num_threads();
  torch::set_num_threads(threads);
  const auto f32 = torch::TensorOptions().dtype(torch::kFloat32);
  const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  TrajectoryBatch b;
  b.x0 = torch::tensor(std::vector<double>(work.x0.begin(), work.x0.end()), f64).to(torch::kFloat32).unsqueeze(0).repeat({samples, 1});
  b.history = H == 0 ? torch::zeros({samples, 0, kHistoryChannels}, f32)
                     : torch::from_blob(const_cast<double*>(work.history.data()), {1, H, kHistoryChannels}, f64)
                           .to(torch::kFloat32)
                           .repeat({samples, 1, 1});
  b.controls = torch::from_blob(const_cast<float*>(work.controls.data()), {samples, horizon, kControlSize}, f32).clone();
  b.normal = torch::zeros({samples, horizon, 3}, f32);  // flat ground, normal up (read only without a map)
  b.normal.select(2, 2).fill_(1.0);
  b.targets = b.x0.unsqueeze(1).repeat({1, horizon + 1, 1});
  std::vector<double> seconds;
  {
    // Inference mode, LibTorch's fastest way to run a model without autograd: no version counters
    // or view tracking; 6-9 % faster than a NoGradGuard here (docs/performance.md, "2026-12-24 (3)").
    c10::InferenceMode inference;
    model->forward(b, &env);  // warm-up
    for (int r = 0; r < std::max(repeats, 1); ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      model->forward(b, &env);
      seconds.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
  }
  torch::set_num_threads(previous_threads);
  std::sort(seconds.begin(), seconds.end());
  return seconds[seconds.size() / 2];
}

}  // namespace beliefdrive::learn
