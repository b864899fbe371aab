#include "beliefdrive/learn/delay_training.h"

#include <cmath>
#include <limits>
#include <set>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/learn/torch_scalar.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::learn {

using torch::Tensor;
using namespace vehicle;

std::string DelayFitSummary::Report() const {
  auto line = [](const char* what, const DelayRmse& a, const DelayRmse& b) {
    return fmt::format("{}: brake {:.4g} -> {:.4g}, rpm {:.4g} -> {:.4g} RPM, steer {:.4g} -> {:.4g} deg\n", what,
                       a.brake, b.brake, a.rpm, b.rpm, a.steer, b.steer);
  };
  return fmt::format("delay fit: {} train / {} val windows of {} steps, {} epochs, best epoch {}\n", train_windows,
                     val_windows, horizon, train_loss.size(), best_epoch) +
         line("train RMSE", train_before, train_after) + line("val RMSE", val_before, val_after);
}

namespace {

/// Channel scales of the loss: brake [1], rpm [kRPM], steering [100 deg].
constexpr std::array<double, 3> kChannelScale = {1.0, 1e-3, 1e-2};

/// Delay-state windows cut from a batch (N windows of L steps).
struct Windows {
  Tensor start;     ///< [N, 4] b, e, delta, ddelta at the window start (true values)
  Tensor controls;  ///< [N, L, 3]
  Tensor vx;        ///< [N, L] true v_x at steps 0..L-1
  Tensor target;    ///< [N, L, 3] true b, e, delta at steps 1..L
  int64_t size() const { return start.size(0); }
  Windows Index(const Tensor& rows) const {
    auto s = [&](const Tensor& t) { return t.index_select(0, rows.to(t.device())); };
    return {s(start), s(controls), s(vx), s(target)};
  }
};

int64_t WindowLength(const TrajectoryBatch& b, int horizon) {
  const int64_t T = b.horizon();
  return horizon <= 0 || horizon > T ? T : horizon;
}

Windows MakeWindows(const TrajectoryBatch& b, int64_t L) {
  const auto lopt = torch::TensorOptions().dtype(torch::kLong).device(b.x0.device());
  const Tensor start_idx = torch::tensor(std::vector<int64_t>{kBrake, kRpm, kSteer, kSteerRate}, lopt);
  const Tensor target_idx = torch::tensor(std::vector<int64_t>{kBrake, kRpm, kSteer}, lopt);
  std::vector<Tensor> start, controls, vx, target;
  for (int64_t s = 0; s + L <= b.horizon(); s += L) {
    start.push_back(b.targets.select(1, s).index_select(1, start_idx));
    controls.push_back(b.controls.slice(1, s, s + L));
    vx.push_back(b.targets.slice(1, s, s + L).select(2, kVx));
    target.push_back(b.targets.slice(1, s + 1, s + L + 1).index_select(2, target_idx));
  }
  return {torch::cat(start), torch::cat(controls), torch::cat(vx), torch::cat(target)};
}

/// Forward Euler over the delay states with constants p: [N, L, 3] predicted (b, e, delta) at steps 1..L.
Tensor Rollout(HybridBeliefModelImpl& m, const Params<Tensor>& p, const Windows& w) {
  const ModelOptions opt = m.DynamicsOptions();
  const double dt = opt.dt;
  State<Tensor> x;
  const Tensor zero = torch::zeros_like(w.start.select(1, 0));
  x.fill(zero);
  x[kBrake] = w.start.select(1, 0);
  x[kRpm] = w.start.select(1, 1);
  x[kSteer] = w.start.select(1, 2);
  x[kSteerRate] = w.start.select(1, 3);
  std::vector<Tensor> out;
  const int64_t L = w.controls.size(1);
  for (int64_t t = 0; t < L; ++t) {
    x[kVx] = w.vx.select(1, t);
    Controls<Tensor> u;
    for (int k = 0; k < kControlSize; ++k) u[k] = w.controls.select(1, t).select(1, k);
    LearnedTerms<Tensor> learned = LearnedTerms<Tensor>::Zero(zero);
    m.SetDelayTerms(p, x, u, &learned);
    const DelayRates<Tensor> r = DelayDerivatives<Tensor, Tensor>(p, opt, x, u, learned);
    x[kBrake] = x[kBrake] + r.brake_rate * dt;
    x[kRpm] = x[kRpm] + r.rpm_rate * dt;
    x[kSteer] = x[kSteer] + x[kSteerRate] * dt;
    x[kSteerRate] = x[kSteerRate] + r.steer_accel * dt;
    out.push_back(torch::stack({x[kBrake], x[kRpm], x[kSteer]}, 1));
  }
  return torch::stack(out, 1);
}

/// Mean squared error per channel [3] in scaled units.
Tensor ScaledSquaredError(const Tensor& pred, const Tensor& target) {
  const Tensor scale = torch::tensor(std::vector<double>(kChannelScale.begin(), kChannelScale.end()), pred.options());
  return ((pred - target) * scale).square().mean(std::vector<int64_t>{0, 1});
}

Tensor Loss(const Tensor& per_channel, bool rpm) {
  if (rpm) return per_channel.sum() / 3.0;
  return (per_channel[0] + per_channel[2]) / 2.0;
}

DelayRmse ToRmse(const Tensor& per_channel, bool rpm) {
  const Tensor r = per_channel.detach().to(torch::kCPU, torch::kFloat64).sqrt();
  DelayRmse out;
  out.brake = r[0].item<double>() / kChannelScale[0];
  out.rpm = rpm ? r[1].item<double>() / kChannelScale[1] : std::numeric_limits<double>::quiet_NaN();
  out.steer = r[2].item<double>() / kChannelScale[2];
  return out;
}

/// Scale floor of a delay constant (its typical magnitude when it starts at or near 0): brake
/// errors are O(1), steering errors O(100 deg), steering accelerations O(1e4 deg/s^2).
double ScaleFloor(const std::string& name) {
  if (name == "steer_gamma_c0") return 1e-3;
  if (name == "steer_gamma_c1") return 1e-5;
  if (name == "steer_gamma_c2") return 1e3;
  return 1.0;  // brake_{rise,fall}_c*, steer_damping
}

/// One fitted constant: value = start + scale * z.
struct FitConstant {
  std::string name;
  double start = 0.0, scale = 1.0;
  Tensor z;       ///< 0-d, requires grad
  Tensor target;  ///< the model's tensor (written back)
  double min_value = -std::numeric_limits<double>::infinity();
  double max_value = std::numeric_limits<double>::infinity();
};

/// Restores requires_grad of tensors on scope exit.
class RequiresGradScope {
 public:
  explicit RequiresGradScope(std::vector<Tensor> tensors) : tensors_(std::move(tensors)) {
    for (auto& t : tensors_) {
      saved_.push_back(t.requires_grad());
      t.requires_grad_(true);
    }
  }
  ~RequiresGradScope() {
    for (std::size_t i = 0; i < tensors_.size(); ++i) tensors_[i].requires_grad_(saved_[i]);
  }
  RequiresGradScope(const RequiresGradScope&) = delete;
  RequiresGradScope& operator=(const RequiresGradScope&) = delete;

 private:
  std::vector<Tensor> tensors_;
  std::vector<bool> saved_;
};

void CheckBatch(HybridBeliefModel& model, const TrajectoryBatch& b, const char* what) {
  std::string error;
  if (!b.IsValid(&error)) throw std::invalid_argument(fmt::format("FitDelayModels: {} set: {}", what, error));
  const Tensor& like = model->params().mass;
  if (b.x0.scalar_type() != like.scalar_type() || b.x0.device() != like.device())
    throw std::invalid_argument(fmt::format("FitDelayModels: the {} set's dtype/device differ from the model's", what));
}

}  // namespace

DelayRmse EvaluateDelayModels(HybridBeliefModel& model, const TrajectoryBatch& batch, int horizon) {
  CheckBatch(model, batch, "evaluation");
  torch::NoGradGuard guard;
  const Windows w = MakeWindows(batch, WindowLength(batch, horizon));
  return ToRmse(ScaledSquaredError(Rollout(*model, model->params(), w), w.target),
                model->config().delay.engine != EngineDelay::kNone);
}

DelayFitSummary FitDelayModels(HybridBeliefModel& model, const TrajectoryBatch& train, const TrajectoryBatch& val,
                               const DelayFitOptions& options) {
  if (model->config().structure.dynamics != Dynamics::kVehicle)
    throw std::invalid_argument("FitDelayModels: the model has no vehicle dynamics (constant_velocity)");
  if (options.epochs < 0 || options.batch < 1 || !(options.lr > 0.0) || !std::isfinite(options.clip))
    throw std::invalid_argument("FitDelayModels: needs epochs >= 0, batch >= 1, lr > 0 and a finite clip");
  CheckBatch(model, train, "training");
  CheckBatch(model, val, "validation");
  torch::AutoGradMode grad_mode(true);  // also when called under a NoGradGuard
  const bool rpm = model->config().delay.engine != EngineDelay::kNone;
  DelayFitSummary summary;
  const Windows wt = MakeWindows(train, WindowLength(train, options.horizon));
  const Windows wv = MakeWindows(val, WindowLength(val, options.horizon));
  summary.train_windows = wt.size();
  summary.val_windows = wv.size();
  summary.horizon = wt.controls.size(1);

  // The fitted constants, reparametrised as start + scale * z.
  const std::vector<std::string> names = DelayFitConstantNames();
  const std::set<std::string> fitted(names.begin(), names.end());
  std::vector<FitConstant> constants;
  Params<Tensor> model_params = model->params();  // handles to the model's tensors
  const auto zopt = model_params.mass.options().requires_grad(false);
  ForEachParam(model_params, [&](std::string_view name, Tensor& t) {
    if (!fitted.count(std::string(name))) return;
    FitConstant c;
    c.name = std::string(name);
    c.start = t.detach().to(torch::kCPU, torch::kFloat64).item<double>();
    c.scale = std::max(std::abs(c.start), ScaleFloor(c.name));
    c.z = torch::zeros({}, zopt).requires_grad_(true);
    c.target = t;
    if (const vehicle::ParamBound* b = vehicle::FindParamBound(c.name)) {
      c.min_value = vehicle::ProjectIntoBound(*b, -std::numeric_limits<double>::infinity());
      c.max_value = vehicle::ProjectIntoBound(*b, std::numeric_limits<double>::infinity());
    }
    constants.push_back(std::move(c));
  });
  auto current_params = [&]() {
    Params<Tensor> p = model_params;
    std::size_t k = 0;
    ForEachParam(p, [&](std::string_view name, Tensor& t) {
      if (k < constants.size() && constants[k].name == name) {
        t = constants[k].start + constants[k].scale * constants[k].z;
        ++k;
      }
    });
    return p;
  };

  std::vector<Tensor> nets = model->DelayNetworkParameters();  // zeta_e (engine learned), zeta_delta (steer learned)
  RequiresGradScope grad_scope(nets);
  std::vector<Tensor> trained = nets;
  for (const auto& c : constants) trained.push_back(c.z);
  torch::optim::Adam opt(trained, torch::optim::AdamOptions(options.lr));

  auto evaluate = [&](const Windows& w) {
    torch::NoGradGuard guard;
    return ScaledSquaredError(Rollout(*model, current_params(), w), w.target);
  };
  auto snapshot = [&]() {
    std::vector<Tensor> s;
    for (const auto& t : trained) s.push_back(t.detach().clone());
    return s;
  };
  const Tensor train_start = evaluate(wt), val_start = evaluate(wv);
  summary.train_before = ToRmse(train_start, rpm);
  summary.val_before = ToRmse(val_start, rpm);
  summary.val_loss_before = Loss(val_start, rpm).item<double>();
  double best = summary.val_loss_before;
  std::vector<Tensor> best_values = snapshot();

  const int64_t N = wt.size();
  const int64_t bs = std::min<int64_t>(options.batch, N);
  for (int epoch = 0; epoch < options.epochs; ++epoch) {
    torch::manual_seed(options.seed + static_cast<uint64_t>(epoch));
    const Tensor order = torch::randperm(N, torch::TensorOptions().dtype(torch::kLong));
    double sum = 0.0;
    for (int64_t b = 0; b < N; b += bs) {
      const Windows mb = wt.Index(order.slice(0, b, std::min(N, b + bs)));
      opt.zero_grad();
      const Tensor loss = Loss(ScaledSquaredError(Rollout(*model, current_params(), mb), mb.target), rpm);
      const double l = loss.item<double>();
      if (!std::isfinite(l)) throw std::runtime_error(fmt::format("FitDelayModels: epoch {}: non-finite loss", epoch));
      loss.backward();
      if (options.clip > 0.0) torch::nn::utils::clip_grad_norm_(trained, options.clip);
      opt.step();
      {
        torch::NoGradGuard guard;
        for (auto& c : constants)
          c.z.clamp_((c.min_value - c.start) / c.scale, (c.max_value - c.start) / c.scale);
      }
      sum += l * static_cast<double>(mb.size());
    }
    summary.train_loss.push_back(sum / static_cast<double>(N));
    const double v = Loss(evaluate(wv), rpm).item<double>();
    summary.val_loss.push_back(v);
    if (std::isfinite(v) && v < best) {
      best = v;
      summary.best_epoch = epoch;
      best_values = snapshot();
    }
  }
  {
    torch::NoGradGuard guard;
    for (std::size_t i = 0; i < trained.size(); ++i) trained[i].copy_(best_values[i]);
    // Write the fitted constants into the model (parameters in TA modes, buffers otherwise).
    for (const auto& c : constants) c.target.copy_(torch::full_like(c.target, c.start + c.scale * c.z.item<double>()));
  }
  summary.train_after = EvaluateDelayModels(model, train, options.horizon);
  summary.val_after = EvaluateDelayModels(model, val, options.horizon);
  return summary;
}

void CopyDelayModels(HybridBeliefModel& from, HybridBeliefModel& to) {
  const ModelConfig::Delay& a = from->config().delay;
  const ModelConfig::Delay& b = to->config().delay;
  if (a.engine != b.engine || a.steer != b.steer || a.widths != b.widths || a.rpm_reference != b.rpm_reference ||
      from->config().HasDelayNetworks() != to->config().HasDelayNetworks())
    throw std::invalid_argument("CopyDelayModels: the two models' delay configurations differ");
  torch::NoGradGuard guard;
  auto target = to->named_parameters(true);
  for (const auto& item : from->named_parameters(true)) {
    if (item.key().rfind("delay.", 0) != 0) continue;
    Tensor* t = target.find(item.key());
    if (t == nullptr || t->sizes() != item.value().sizes())
      throw std::invalid_argument("CopyDelayModels: " + item.key() + " missing or of another shape");
    t->copy_(item.value());
  }
  const std::vector<std::string> names = DelayFitConstantNames();
  const std::set<std::string> fitted(names.begin(), names.end());
  Params<Tensor> src = from->params(), dst = to->params();
  std::vector<Tensor> values;
  ForEachParam(src, [&](std::string_view name, Tensor& t) {
    if (fitted.count(std::string(name))) values.push_back(t.detach());
  });
  std::size_t k = 0;
  ForEachParam(dst, [&](std::string_view name, Tensor& t) {
    if (fitted.count(std::string(name))) t.copy_(values[k++]);
  });
}

}  // namespace beliefdrive::learn
