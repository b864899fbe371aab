#include "beliefdrive/control/rzr.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>

#include <tbb/blocked_range.h>
#include <tbb/info.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/vehicle/model.h"
#include "kernel_choice.h"
#include "rzr_kernel.h"

namespace beliefdrive::control {
namespace {

using detail::kSigma;
constexpr int kChunk = detail::kMaxBlockSamples;  ///< samples per parallel task (whole registers of every ISA)
constexpr float kInf = std::numeric_limits<float>::infinity();

bool Fail(std::string* error, const std::string& m) {
  if (error != nullptr) *error = m;
  return false;
}

}  // namespace

double SafetySpeedLimit(const RzrCostOptions& o, double roll, double pitch) {
  return std::min({o.roll_limit.LimitAt(std::abs(roll)), o.pitch_uphill_limit.LimitAt(-pitch),
                   o.pitch_downhill_limit.LimitAt(pitch)});
}

bool CostTerm::IsValid(const std::string& name, std::string* error) const {
  if (!std::isfinite(weight) || weight < 0.0) return Fail(error, name + ".weight: must be finite and >= 0");
  if (!std::isfinite(above_max) || above_max < 0.0) return Fail(error, name + ".above_max: must be finite and >= 0");
  if (!std::isfinite(min) || !std::isfinite(max)) return Fail(error, name + ".min/max: must be finite");
  if (!(min < max)) return Fail(error, name + ".max: must be > min");
  return true;
}

bool HazardSpeedRules::IsValid(std::string* error) const {
  const std::pair<const char*, double> finite[] = {
      {"risk_threshold", risk_threshold}, {"near_m", near_m}, {"far_m", far_m}, {"near_speed", near_speed},
      {"far_speed", far_speed}, {"density_radius_m", density_radius_m}, {"density_low", density_low},
      {"density_high", density_high}, {"dense_speed", dense_speed}};
  for (const auto& [name, v] : finite)
    if (!std::isfinite(v) || v < 0.0) return Fail(error, std::string("cost.hazard_speed_rules.") + name + ": must be finite and >= 0");
  if (!(near_m < far_m)) return Fail(error, "cost.hazard_speed_rules.far_m: must be > near_m");
  if (!(density_low < density_high) || density_high > 1.0)
    return Fail(error, "cost.hazard_speed_rules.density_high: must be > density_low and <= 1");
  if (risk_threshold > 1.0 || risk_threshold <= 0.0) return Fail(error, "cost.hazard_speed_rules.risk_threshold: must be in (0, 1]");
  return true;
}

namespace {

// Exact squared Euclidean distance transform along one line (Felzenszwalb and Huttenlocher 2012):
// d[q] = min_p (q - p)^2 + f[p], f = 0 at hazards and +inf elsewhere (then the column pass).
void DistanceTransform1d(const std::vector<double>& f, std::vector<double>& d, std::vector<int>& v, std::vector<double>& z) {
  const int n = static_cast<int>(f.size());
  constexpr double kInfD = std::numeric_limits<double>::infinity();
  int k = -1;
  for (int q = 0; q < n; ++q) {
    if (f[q] == kInfD) continue;
    while (k >= 0) {
      const int p = v[k];
      const double s = ((f[q] + q * static_cast<double>(q)) - (f[p] + p * static_cast<double>(p))) / (2.0 * (q - p));
      if (s <= z[k]) {
        --k;
        continue;
      }
      break;
    }
    ++k;
    v[k] = q;
    if (k == 0) {
      z[0] = -kInfD;
    } else {
      const int p = v[k - 1];
      z[k] = ((f[q] + q * static_cast<double>(q)) - (f[p] + p * static_cast<double>(p))) / (2.0 * (q - p));
    }
    z[k + 1] = kInfD;
  }
  if (k < 0) {
    std::fill(d.begin(), d.end(), kInfD);
    return;
  }
  int j = 0;
  for (int q = 0; q < n; ++q) {
    while (z[j + 1] < q) ++j;
    const double dq = q - v[j];
    d[q] = dq * dq + f[v[j]];
  }
}

double Ramp(double x, double x0, double x1, double y0, double y1) {
  const double u = std::clamp((x - x0) / (x1 - x0), 0.0, 1.0);
  return y0 + u * (y1 - y0);
}

}  // namespace

Eigen::MatrixXd SquaredCellDistance(const Eigen::Matrix<bool, Eigen::Dynamic, Eigen::Dynamic>& source) {
  const int sx = static_cast<int>(source.rows()), sy = static_cast<int>(source.cols());
  constexpr double kInfD = std::numeric_limits<double>::infinity();
  Eigen::MatrixXd f(sx, sy);
  for (int j = 0; j < sy; ++j)
    for (int i = 0; i < sx; ++i) f(i, j) = source(i, j) ? 0.0 : kInfD;
  // Rows then columns.
  const int n = std::max(sx, sy);
  std::vector<double> line, out;
  std::vector<int> v(static_cast<std::size_t>(n));
  std::vector<double> z(static_cast<std::size_t>(n) + 1);
  for (int j = 0; j < sy; ++j) {
    line.assign(f.col(j).data(), f.col(j).data() + sx);
    out.resize(static_cast<std::size_t>(sx));
    DistanceTransform1d(line, out, v, z);
    for (int i = 0; i < sx; ++i) f(i, j) = out[static_cast<std::size_t>(i)];
  }
  for (int i = 0; i < sx; ++i) {
    line.resize(static_cast<std::size_t>(sy));
    for (int j = 0; j < sy; ++j) line[static_cast<std::size_t>(j)] = f(i, j);
    out.resize(static_cast<std::size_t>(sy));
    DistanceTransform1d(line, out, v, z);
    for (int j = 0; j < sy; ++j) f(i, j) = out[static_cast<std::size_t>(j)];
  }
  return f;
}

void ApplyHazardSpeedRules(const HazardSpeedRules& rules, const Eigen::MatrixXf& lethal, const Eigen::MatrixXf* risk,
                           double resolution, Eigen::MatrixXf* max_speed) {
  const int sx = static_cast<int>(lethal.rows()), sy = static_cast<int>(lethal.cols());
  if (max_speed->rows() != sx || max_speed->cols() != sy ||
      (risk != nullptr && (risk->rows() != sx || risk->cols() != sy)))
    throw std::invalid_argument("ApplyHazardSpeedRules: layer sizes disagree");
  constexpr double kInfD = std::numeric_limits<double>::infinity();
  Eigen::Matrix<bool, Eigen::Dynamic, Eigen::Dynamic> hazard(sx, sy);
  for (int j = 0; j < sy; ++j)
    for (int i = 0; i < sx; ++i) {
      const float l = lethal(i, j);
      const float r = risk != nullptr ? (*risk)(i, j) : 0.0f;
      hazard(i, j) = (!std::isnan(l) && l > 0.0f) || (!std::isnan(r) && r >= rules.risk_threshold);
    }
  const Eigen::MatrixXd f = SquaredCellDistance(hazard);
  // Hazard counts in the square by a summed-area table (sx+1 x sy+1).
  const int R = std::max(0, static_cast<int>(std::lround(rules.density_radius_m / resolution)));
  Eigen::MatrixXi sat = Eigen::MatrixXi::Zero(sx + 1, sy + 1);
  for (int j = 0; j < sy; ++j)
    for (int i = 0; i < sx; ++i) sat(i + 1, j + 1) = (hazard(i, j) ? 1 : 0) + sat(i, j + 1) + sat(i + 1, j) - sat(i, j);
  for (int j = 0; j < sy; ++j)
    for (int i = 0; i < sx; ++i) {
      const int i0 = std::max(0, i - R), i1 = std::min(sx, i + R + 1), j0 = std::max(0, j - R), j1 = std::min(sy, j + R + 1);
      const int count = sat(i1, j1) - sat(i0, j1) - sat(i1, j0) + sat(i0, j0);
      const double fraction = static_cast<double>(count) / static_cast<double>((i1 - i0) * (j1 - j0));
      const double d = std::sqrt(f(i, j)) * resolution;
      double limit = kInfD;
      if (d < rules.far_m) limit = Ramp(d, rules.near_m, rules.far_m, rules.near_speed, rules.far_speed);
      if (fraction > rules.density_low)
        limit = std::min(limit, Ramp(fraction, rules.density_low, rules.density_high, rules.far_speed, rules.dense_speed));
      float& m = (*max_speed)(i, j);
      if (limit < kInfD && !(m <= limit)) m = static_cast<float>(limit);  // NaN (no max_speed) takes the limit
    }
}

bool RzrCostOptions::IsValid(std::string* error) const {
  const std::pair<const char*, const CostTerm*> terms[] = {
      {"cost.force_up", &force_up},     {"cost.force_front", &force_front},     {"cost.force_side", &force_side},
      {"cost.accelerate", &accelerate}, {"cost.decelerate", &decelerate},       {"cost.body_risk", &body_risk},
      {"cost.wheel_risk", &wheel_risk}, {"cost.speed", &speed},                 {"cost.rollover", &rollover},
      {"cost.slip", &slip},             {"cost.road_centering", &road_centering}, {"cost.trail_heading", &trail_heading}};
  for (const auto& [name, term] : terms)
    if (!term->IsValid(name, error)) return false;
  const std::pair<const char*, double> nonneg[] = {{"cost.lethal_cost", lethal_cost},
                                                   {"cost.lethal_margin_m", lethal_margin_m},
                                                   {"cost.lethal_halo_m", lethal_halo_m},
                                                   {"cost.lethal_halo_speed_near", lethal_halo_speed_near},
                                                   {"cost.lethal_halo_speed_far", lethal_halo_speed_far},
                                                   {"cost.speed_scale_floor", speed_scale_floor},
                                                   {"cost.negative_speed_factor", negative_speed_factor},
                                                   {"cost.reverse_allowance_mps", reverse_allowance_mps},
                                                   {"cost.cost_to_go_weight", cost_to_go_weight},
                                                   {"cost.goal_time_weight", goal_time_weight},
                                                   {"cost.wheel_query_ahead", wheel_query_ahead}};
  for (const auto& [name, v] : nonneg)
    if (!std::isfinite(v) || v < 0.0) return Fail(error, std::string(name) + ": must be finite and >= 0");
  if (!std::isfinite(max_speed) || max_speed <= 0.0) return Fail(error, "cost.max_speed: must be finite and > 0");
  if (!(lethal_halo_risk >= 0.0 && lethal_halo_risk <= 1.0))
    return Fail(error, "cost.lethal_halo_risk: must be in [0, 1]");
  if (lethal_halo_speed_far > 0.0 && !(lethal_halo_speed_near <= lethal_halo_speed_far))
    return Fail(error, "cost.lethal_halo_speed_near: must be <= cost.lethal_halo_speed_far");
  if (terminal_stride < 1) return Fail(error, "cost.terminal_stride: must be >= 1, got " + std::to_string(terminal_stride));
  if (!std::isfinite(slip_epsilon) || slip_epsilon <= 0.0) return Fail(error, "cost.slip_epsilon: must be finite and > 0");
  const std::pair<const char*, const SpeedRamp*> ramps[] = {{"cost.roll_limit", &roll_limit},
                                                            {"cost.pitch_uphill_limit", &pitch_uphill_limit},
                                                            {"cost.pitch_downhill_limit", &pitch_downhill_limit}};
  for (const auto& [name, r] : ramps) {
    if (!std::isfinite(r->angle_start) || !std::isfinite(r->angle_end) || !(r->angle_start < r->angle_end))
      return Fail(error, std::string(name) + ": angle_end must be > angle_start (finite)");
    if (!std::isfinite(r->speed_start) || !std::isfinite(r->speed_end) || r->speed_start < 0.0 || r->speed_end < 0.0)
      return Fail(error, std::string(name) + ": speeds must be finite and >= 0");
  }
  std::string sub;
  if (!hazard_speed_rules.IsValid(error)) return false;
  if (!sigma_points.IsValid(&sub)) return Fail(error, "cost.sigma_points." + sub);
  if (!risk.IsValid(&sub)) return Fail(error, "cost.risk." + sub);
  if (!cost_to_go.IsValid(&sub)) return Fail(error, "cost." + sub);
  const std::pair<const char*, const std::string*> layers[] = {
      {"cost.layers.body_lethal", &body_lethal_layer}, {"cost.layers.body_risk", &body_risk_layer},
      {"cost.layers.wheel_lethal", &wheel_lethal_layer}, {"cost.layers.wheel_risk", &wheel_risk_layer},
      {"cost.layers.max_speed", &max_speed_layer},   {"cost.layers.trail", &trail_layer},
      {"cost.layers.trail_heading", &trail_heading_layer}};
  for (const auto& [name, l] : layers)
    if (!terrain::layers::IsValidLayerName(*l)) return Fail(error, std::string(name) + ": not a valid layer name '" + *l + "'");
  return true;
}

// ------------------------------------------------------------------------------------------------
// Dynamics

BeliefRzrDynamics::BeliefRzrDynamics(const runtime::BeliefModel& model, runtime::RolloutOptions options,
                                     const vehicle::FeedbackGains* gains)
    : model_(model), engine_(model, options), gains_(gains) {}

bool BeliefRzrDynamics::Valid(const State& s) const {
  if (s.history.size() != static_cast<std::size_t>(model_.history_frames()) * 22) return false;
  auto finite = [](double v) { return std::isfinite(v); };
  return std::all_of(s.x.begin(), s.x.end(), finite) && std::all_of(s.history.begin(), s.history.end(), finite) &&
         std::all_of(s.init_control.begin(), s.init_control.end(), finite);
}

void BeliefRzrDynamics::RolloutAndCost(const State& x0, std::span<const float> controls, int N, int T, RzrCost& cost,
                                       std::span<float> costs, Trajectory* out) {
  if (costs.size() != static_cast<std::size_t>(N)) throw std::invalid_argument("RolloutAndCost: costs must hold N values");
  const runtime::RolloutSink& sink = cost.BeginFused(N, T);
  Rollout(x0, controls, N, T, out, &sink);
  cost.FinishFused(costs);
}

void BeliefRzrDynamics::Rollout(const State& x0, std::span<const float> controls, int N, int T, Trajectory* out,
                                const runtime::RolloutSink* sink) {
  runtime::RolloutRequest<float> req;
  req.sink = sink;
  req.x0 = x0.x;
  req.history = x0.history;
  req.init_control = x0.init_control;
  req.samples = N;
  req.horizon = T;
  req.controls = controls;
  req.terrain = terrain_;
  req.gains = gains_;
  req.wheel_forces = true;
  engine_.Rollout(req, out);
}

// ------------------------------------------------------------------------------------------------
// Cost

struct RzrCost::Impl {
  tbb::task_arena arena;
  detail::CostMapData data;
  detail::BlockCostFn block_costs = nullptr;
  const CostToGo* cost_to_go = nullptr;
  const CostToGo* cost_to_go_next = nullptr;  ///< to the waypoint after the goal (SetNextGoal)
  bool use_next = false;
  float next_offset = 0.0f;                   ///< C_next(goal)
  /// [m] the goal's acceptance radius (SetGoal, SetNextGoal): the visit that switches to the next
  /// lattice, and the arrival that ends goal_time_weight's clock; 0: none given.
  double acceptance = 0.0;

  explicit Impl(int threads) : arena(std::min(threads, tbb::info::default_concurrency())) {}

  /// The lattice cost at a mean pose: V(x, y) plus the heading term (CostToGo::HeadingCost).
  static float PoseCost(const CostToGo& lattice, float x, float y, float yaw) {
    return lattice.At(x, y) + lattice.HeadingCost(x, y, yaw);  // 0 with heading_weight 0
  }

  bool TerminalOn() const {
    return data.has_goal && cost_to_go != nullptr && cost_to_go->built() && data.options.cost_to_go_weight != 0.0;
  }
  /// Phi's running minimum of one sample over the steps seen so far.
  struct TerminalState {
    float best = kInf;
    int arrival = -1;  ///< first step checked within the goal's acceptance, -1: none yet
  };
  /// Whether the terminal charges the time before arriving (the final goal: no next waypoint).
  bool GoalTimeOn() const { return !use_next && acceptance > 0.0 && data.options.goal_time_weight > 0.0; }
  /// Step t (0..horizon) of one sample's mean pose into its minimum: the lattice at every
  /// terminal_stride-th step and the last. The arrival is checked at every step through the goal
  /// (SetNextGoal: it switches the lattice), at those steps for goal_time_weight, else never.
  /// Callers that skip the steps between strides (without the next goal) get the same.
  void TerminalStep(TerminalState* s, int t, int horizon, float x, float y, float yaw) const {
    const bool candidate = t % data.options.terminal_stride == 0 || t == horizon;
    if (s->arrival < 0 && (use_next || (candidate && GoalTimeOn()))) {
      const float r2 = static_cast<float>(acceptance * acceptance);
      const float dx = x - static_cast<float>(data.goal.x()), dy = y - static_cast<float>(data.goal.y());
      if (dx * dx + dy * dy < r2) s->arrival = t;
    }
    if (!candidate) return;
    if (!use_next)
      s->best = std::min(s->best, PoseCost(*cost_to_go, x, y, yaw));
    else
      s->best = std::min(s->best, s->arrival >= 0 ? PoseCost(*cost_to_go_next, x, y, yaw)
                                                  : PoseCost(*cost_to_go, x, y, yaw) + next_offset);
  }
  /// w * (best + goal_time_weight * the time before arriving) over a horizon of `horizon` steps.
  double TerminalValue(const TerminalState& s, int horizon) const {
    double value = static_cast<double>(s.best);
    if (GoalTimeOn())
      value += data.options.goal_time_weight * static_cast<double>(data.dt) * (s.arrival >= 0 ? s.arrival : horizon);
    return data.options.cost_to_go_weight * value;
  }

  /// Phi of one sample: min over t of the lattice cost at the mean pose.
  double Terminal(const runtime::RolloutResult<float>& r, int n) const {
    if (!TerminalOn()) return 0.0;
    TerminalState s;
    const int stride = use_next ? 1 : data.options.terminal_stride;
    for (int t = 0; t <= r.horizon; t = t < r.horizon && t + stride > r.horizon ? r.horizon : t + stride)
      TerminalStep(&s, t, r.horizon, r.Mean(t, vehicle::kPx, n), r.Mean(t, vehicle::kPy, n), r.Mean(t, vehicle::kYaw, n));
    return TerminalValue(s, r.horizon);
  }

  // ---- fused evaluation (RzrCost::BeginFused): per-sample accumulators, filled by the sink
  detail::ChunkCostFn chunk_costs[3] = {nullptr, nullptr, nullptr};  ///< for 4, 8 and 16 lanes
  std::vector<float> fused_sums;
  std::vector<uint8_t> fused_crashed;
  std::vector<TerminalState> fused_terminal;
  int fused_horizon = 0;
  static constexpr uint8_t kNotCosted = 2;  ///< fused_crashed of a block no kernel could cost: +inf
  runtime::RolloutSink sink;

  /// The sink's consume(): the running terms of the block's steps, then its terminal minimum.
  static void Consume(void* context, const runtime::BlockSteps& b) {
    Impl& im = *static_cast<Impl*>(context);
    const int which = b.lanes == 4 ? 0 : b.lanes == 8 ? 1 : b.lanes == 16 ? 2 : -1;
    const std::size_t n0 = static_cast<std::size_t>(b.n0);
    if (which < 0 || b.wheel_forces == nullptr || im.chunk_costs[which] == nullptr || b.valid < 1 || b.valid > b.lanes) {
      for (int l = 0; l < b.valid; ++l) im.fused_crashed[n0 + l] = kNotCosted;
      return;
    }
    im.chunk_costs[which](im.data, b, im.fused_sums.data() + n0, im.fused_crashed.data() + n0);
    if (!im.TerminalOn()) return;
    const int H = im.fused_horizon, W = b.lanes;
    for (int l = 0; l < b.valid; ++l) {
      TerminalState& s = im.fused_terminal[n0 + l];
      auto step = [&](int t) {
        const std::size_t slot = static_cast<std::size_t>(t - (b.t_begin - 1));
        const float* m = b.mean + slot * 16 * W + l;
        im.TerminalStep(&s, t, H, m[vehicle::kPx * W], m[vehicle::kPy * W], m[vehicle::kYaw * W]);
      };
      if (b.t_begin == 1) step(0);
      if (im.use_next) {
        for (int t = b.t_begin; t <= b.t_end; ++t) step(t);
      } else {
        // Only the strided steps and the last (TerminalStep ignores the others).
        const int stride = im.data.options.terminal_stride;
        for (int t = (b.t_begin + stride - 1) / stride * stride; t <= b.t_end; t += stride) step(t);
        if (b.t_end == H && H % stride != 0) step(H);
      }
    }
  }
};

void RzrCost::set_reverse_allowance(double mps) {
  if (!std::isfinite(mps) || mps < 0.0) throw std::invalid_argument("reverse allowance: must be finite and >= 0 m/s");
  options_.reverse_allowance_mps = mps;
  impl_->data.options.reverse_allowance_mps = mps;  // what the kernels read at each evaluation
}

void RzrCost::set_unscented(bool unscented) {
  options_.unscented = unscented;
  impl_->data.options.unscented = unscented;
}

RzrCost::RzrCost(const vehicle::Params<double>& geometry, double dt, RzrCostOptions options, int threads,
                 runtime::Isa isa)
    : geometry_(geometry), options_(std::move(options)) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
  if (!std::isfinite(dt) || dt <= 0.0) throw std::invalid_argument("dt: must be finite and > 0");
  if (threads < 1) throw std::invalid_argument("threads: must be >= 1");
  impl_ = std::make_unique<Impl>(threads);
  detail::CostMapData& d = impl_->data;
  d.options = options_;
  d.terms = detail::FloatTerms(options_);
  d.geometry = geometry_;
  d.default_max_speed = static_cast<float>(options_.max_speed);
  d.dt = static_cast<float>(dt);
  d.Assign(1, detail::UnknownCell(d));  // an empty map until SetMap: all unknown
  impl_->cost_to_go = &cost_to_go_;
  impl_->cost_to_go_next = &cost_to_go_next_;
  const runtime::Isa chosen = isa == runtime::Isa::kAuto ? runtime::BestIsa() : isa;
  if (!runtime::IsaSupported(chosen)) throw std::invalid_argument("isa: this CPU cannot run " + std::string(runtime::IsaName(chosen)));
  impl_->block_costs =
      detail::ChooseKernel(chosen, detail::BlockCostsSse2, detail::BlockCostsAvx2, detail::BlockCostsAvx512);
  // The fused path costs the rollout kernel's blocks with the kernel of the same register width
  // (the rollout only runs a width this CPU has).
  impl_->chunk_costs[0] = detail::ChunkCostsSse2();
  if (runtime::IsaSupported(runtime::Isa::kAvx2)) impl_->chunk_costs[1] = detail::ChunkCostsAvx2();
  if (runtime::IsaSupported(runtime::Isa::kAvx512)) impl_->chunk_costs[2] = detail::ChunkCostsAvx512();
  impl_->sink.consume = &Impl::Consume;
  impl_->sink.context = impl_.get();
  isa_ = chosen;
}

RzrCost::~RzrCost() = default;

void RzrCost::SetMap(const terrain::GridMap& map) {
  detail::CostMapData& im = impl_->data;
  const int sx = map.size()(0), sy = map.size()(1);
  im.size_x = sx;
  im.size_y = sy;
  im.top_x = map.position().x() + 0.5 * map.length().x();
  im.top_y = map.position().y() + 0.5 * map.length().y();
  im.inv_res = 1.0 / map.resolution();
  im.Assign(static_cast<std::size_t>(sx) * sy, detail::UnknownCell(im));
  auto layer = [&](const std::string& name) -> const Eigen::MatrixXf* { return map.Has(name) ? &map.Get(name) : nullptr; };
  const Eigen::MatrixXf* body_lethal = layer(options_.body_lethal_layer);
  const Eigen::MatrixXf* wheel_lethal = layer(options_.wheel_lethal_layer);
  const Eigen::MatrixXf* body_risk = layer(options_.body_risk_layer);
  const Eigen::MatrixXf* wheel_risk = layer(options_.wheel_risk_layer);
  const Eigen::MatrixXf* max_speed = layer(options_.max_speed_layer);
  Eigen::MatrixXf limited_speed;  // max_speed after the hazard speed rules (baseline (a))
  if (options_.hazard_speed_rules.enabled && map.Has(options_.body_lethal_layer)) {
    limited_speed = max_speed != nullptr ? *max_speed
                                         : Eigen::MatrixXf::Constant(sx, sy, std::numeric_limits<float>::quiet_NaN());
    ApplyHazardSpeedRules(options_.hazard_speed_rules, map.Get(options_.body_lethal_layer), layer(options_.body_risk_layer),
                          map.resolution(), &limited_speed);
    max_speed = &limited_speed;
  }
  const Eigen::MatrixXf* trail = layer(options_.trail_layer);
  const Eigen::MatrixXf* heading = layer(options_.trail_heading_layer);
  const Eigen::MatrixXf* elevation = layer(std::string(terrain::layers::kElevation));
  // Known space: the lethal layer is known (not NaN), or without one the elevation is.
  const Eigen::MatrixXf* known_from = body_lethal != nullptr ? body_lethal : elevation;
  auto value = [](const Eigen::MatrixXf* l, int i, int j, float fallback) {
    if (l == nullptr) return fallback;
    const float v = (*l)(i, j);
    return std::isnan(v) ? fallback : v;
  };
  // The lethal margin: the squared cell distance to the nearest known lethal cell of each layer.
  const double margin_cells2 = std::pow(options_.lethal_margin_m / map.resolution(), 2);
  Eigen::MatrixXd body_distance2, wheel_distance2;
  auto distance2 = [&](const Eigen::MatrixXf* l) {
    Eigen::Matrix<bool, Eigen::Dynamic, Eigen::Dynamic> hit(sx, sy);
    for (int j = 0; j < sy; ++j)
      for (int i = 0; i < sx; ++i) hit(i, j) = l != nullptr && !std::isnan((*l)(i, j)) && (*l)(i, j) > 0.0f;
    return SquaredCellDistance(hit);
  };
  const bool halo_on = options_.lethal_halo_m > 0.0 && options_.lethal_halo_risk > 0.0;
  const bool halo_speed_on = options_.lethal_halo_m > 0.0 && options_.lethal_halo_speed_far > 0.0;
  if (options_.lethal_margin_m > 0.0 || halo_on || halo_speed_on) {
    body_distance2 = distance2(body_lethal);
    wheel_distance2 = wheel_lethal == body_lethal ? body_distance2 : distance2(wheel_lethal);
  }
  auto near_lethal = [&](const Eigen::MatrixXd& d2, int i, int j) {
    return options_.lethal_margin_m > 0.0 && d2.size() > 0 && d2(i, j) <= margin_cells2;
  };
  // Where cell (i, j) lies across the halo: 0 at the margin's edge (or inside it), 1 and more at
  // and beyond the halo's outer edge (+inf without a lethal cell or a halo).
  auto across_halo = [&](const Eigen::MatrixXd& d2, int i, int j) {
    if (d2.size() == 0 || !(options_.lethal_halo_m > 0.0)) return std::numeric_limits<double>::infinity();
    const double beyond = std::sqrt(d2(i, j)) * map.resolution() - options_.lethal_margin_m;
    return std::max(beyond, 0.0) / options_.lethal_halo_m;
  };
  // The halo's risk: linear from lethal_halo_risk at the margin to 0 a halo beyond.
  auto halo = [&](const Eigen::MatrixXd& d2, int i, int j) {
    const double w = halo_on ? across_halo(d2, i, j) : 1.0;
    return w < 1.0 ? static_cast<float>(options_.lethal_halo_risk * (1.0 - w)) : 0.0f;
  };
  // The halo's speed limit for the wheels: +inf beyond the halo.
  auto halo_speed = [&](int i, int j) {
    const double w = halo_speed_on ? across_halo(wheel_distance2, i, j) : 1.0;
    return w < 1.0 ? static_cast<float>(options_.lethal_halo_speed_near +
                                        w * (options_.lethal_halo_speed_far - options_.lethal_halo_speed_near))
                   : std::numeric_limits<float>::infinity();
  };
  im.heading.clear();
  if (heading != nullptr) im.heading.assign(static_cast<std::size_t>(sx) * sy, NAN);
  for (int j = 0; j < sy; ++j)
    for (int i = 0; i < sx; ++i) {
      const std::size_t k = static_cast<std::size_t>(i) + static_cast<std::size_t>(j) * sx;
      detail::CostCell c = detail::UnknownCell(im);
      const bool known = known_from != nullptr && !std::isnan((*known_from)(i, j));
      if (!known) continue;  // stays Unknown(): lethal for body and wheels
      const bool body_hit = value(body_lethal, i, j, 0.0f) > 0.0f || near_lethal(body_distance2, i, j);
      // A NaN in a separate wheel-lethal layer is unknown, hence lethal for the wheels.
      const bool wheel_hit =
          (wheel_lethal != nullptr && (std::isnan((*wheel_lethal)(i, j)) || (*wheel_lethal)(i, j) > 0.0f)) ||
          near_lethal(wheel_distance2, i, j);
      c.body_code = body_hit ? -1.0f : std::max({value(body_risk, i, j, 0.0f), 0.0f, halo(body_distance2, i, j)});
      c.wheel_code = wheel_hit ? -1.0f : std::max({value(wheel_risk, i, j, 0.0f), 0.0f, halo(wheel_distance2, i, j)});
      c.max_speed = std::min(value(max_speed, i, j, im.default_max_speed), halo_speed(i, j));
      c.trail = value(trail, i, j, 0.0f);
      im.Fill(k, c);
      if (heading != nullptr) im.heading[k] = (*heading)(i, j);
    }
  // The lattice needs only the lethal/risk/elevation layers; keep a copy for SetGoal.
  lattice_map_ = std::make_unique<terrain::GridMap>(map.frame_id(), map.position(), map.length(), map.resolution());
  if (body_lethal != nullptr) lattice_map_->Add(terrain::layers::kLethal, *body_lethal);
  if (body_risk != nullptr) lattice_map_->Add(terrain::layers::kRisk, *body_risk);
  if (elevation != nullptr) lattice_map_->Add(terrain::layers::kElevation, *elevation);
  // Normals for the lattice's slope terms (cost_to_go.slope_weight, max_slope).
  if (map.Has(terrain::layers::kNormalZ)) lattice_map_->Add(terrain::layers::kNormalZ, map.Get(terrain::layers::kNormalZ));
  BuildLattices(true, true);
}

void RzrCost::BuildLattices(bool goal, bool next) {
  impl_->use_next = false;
  if (lattice_map_ == nullptr || !(lattice_map_->Has(terrain::layers::kLethal) || lattice_map_->Has(terrain::layers::kElevation)))
    return;
  if (has_goal_ && goal) cost_to_go_.Build(*lattice_map_, goal_, options_.cost_to_go);
  if (has_goal_ && has_next_) {
    if (next) cost_to_go_next_.Build(*lattice_map_, next_, options_.cost_to_go);
    // The route through the goal only where the goal can reach the next waypoint.
    const float offset = cost_to_go_next_.At(goal_.x(), goal_.y());
    if (std::isfinite(offset)) {
      impl_->use_next = true;
      impl_->next_offset = offset;
    }
  }
}

void RzrCost::SetGoal(const Eigen::Vector2d& goal, double acceptance_m) {
  if (!goal.allFinite()) throw std::invalid_argument("goal: must be finite");
  if (!std::isfinite(acceptance_m) || acceptance_m < 0.0)
    throw std::invalid_argument("acceptance_m: must be finite and >= 0");
  impl_->acceptance = acceptance_m;
  goal_ = goal;
  has_goal_ = true;
  has_next_ = false;
  impl_->data.has_goal = true;
  impl_->data.goal = goal;
  BuildLattices(true, false);
}

void RzrCost::SetNextGoal(const Eigen::Vector2d& next, double acceptance_m) {
  if (!next.allFinite()) throw std::invalid_argument("next goal: must be finite");
  if (!std::isfinite(acceptance_m) || acceptance_m <= 0.0) throw std::invalid_argument("acceptance_m: must be finite and > 0");
  if (!has_goal_) throw std::logic_error("SetNextGoal: set the goal first");
  next_ = next;
  has_next_ = true;
  impl_->acceptance = acceptance_m;
  BuildLattices(false, true);
}

void RzrCost::Evaluate(const BeliefRzrState&, const runtime::RolloutResult<float>& traj, std::span<const float> controls,
                       std::span<float> costs) {
  const int N = traj.samples, T = traj.horizon;
  if (costs.size() != static_cast<std::size_t>(N) || controls.size() != static_cast<std::size_t>(N) * T * 3 ||
      !traj.HasWheelForces())
    throw std::invalid_argument("RzrCost::Evaluate: sizes disagree with the trajectory (a rollout with wheel forces)");
  impl_->arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, (N + kChunk - 1) / kChunk), [&](const tbb::blocked_range<int>& range) {
      for (int c = range.begin(); c != range.end(); ++c) {
        const int c0 = c * kChunk, c1 = std::min(N, c0 + kChunk);
        impl_->block_costs(impl_->data, traj, c0, c1, costs.data());
        for (int n = c0; n < c1; ++n) {
          float& cost = costs[static_cast<std::size_t>(n)];
          cost += static_cast<float>(impl_->Terminal(traj, n));
          if (!std::isfinite(cost)) cost = kInf;
        }
      }
    });
  });
}

const runtime::RolloutSink& RzrCost::BeginFused(int N, int T) {
  if (N < 1 || T < 1) throw std::invalid_argument("RzrCost::BeginFused: samples and horizon must be >= 1");
  Impl& im = *impl_;
  im.fused_sums.assign(static_cast<std::size_t>(N), 0.0f);
  im.fused_crashed.assign(static_cast<std::size_t>(N), 0);
  im.fused_terminal.assign(static_cast<std::size_t>(N), Impl::TerminalState{});
  im.fused_horizon = T;
  return im.sink;
}

void RzrCost::FinishFused(std::span<float> costs) {
  const Impl& im = *impl_;
  if (costs.size() != im.fused_sums.size()) throw std::invalid_argument("RzrCost::FinishFused: costs must hold one per sample");
  const bool on = im.TerminalOn();
  for (std::size_t n = 0; n < costs.size(); ++n) {
    // As Evaluate: the running sum in float (+inf for a lethal mean when configured), plus Phi.
    float cost = im.fused_crashed[n] == Impl::kNotCosted || (im.fused_crashed[n] != 0 && options_.mean_lethal_is_infinite)
                     ? kInf
                     : im.fused_sums[n];
    cost += static_cast<float>(on ? im.TerminalValue(im.fused_terminal[n], im.fused_horizon) : 0.0);
    costs[n] = std::isfinite(cost) ? cost : kInf;
  }
}

RzrStepTerms RzrCost::ExplainStep(const runtime::RolloutResult<float>& traj, int n, int t) const {
  if (n < 0 || n >= traj.samples || t < 1 || t > traj.horizon || !traj.HasWheelForces())
    throw std::invalid_argument("RzrCost::ExplainStep: sample or step out of range, or no wheel forces");
  const detail::Kernel kernel{impl_->data};
  const detail::Kernel::StepResult<float> s = kernel.Step<float, true>(traj, n, 1, t);
  RzrStepTerms out;
  out.force = s.force;
  out.accel = s.accel;
  std::array<float, kSigma> scratch;
  auto risk_of = [&](auto member) {
    std::array<float, kSigma> v;
    for (int i = 0; i < kSigma; ++i) v[i] = s.points[i].*member;
    return static_cast<double>(belief::EvaluateRisk<float>(std::span<const float>(v), options_.risk, std::span<float>(scratch)));
  };
  using P = detail::Kernel::PointTerms<float>;
  out.body = risk_of(&P::body);
  out.wheel = risk_of(&P::wheel);
  out.speed = risk_of(&P::speed);
  out.rollover = risk_of(&P::rollover);
  out.slip = risk_of(&P::slip);
  out.centering = risk_of(&P::centering);
  out.heading = risk_of(&P::heading);
  out.risk = s.risk;
  out.distance = s.distance;
  out.total = s.total;
  out.mean_lethal = s.mean_lethal;
  for (int i = 0; i < kSigma; ++i) out.sigma_costs[i] = s.sigma[i];
  return out;
}

double RzrCost::TerminalCost(const runtime::RolloutResult<float>& traj, int n) const { return impl_->Terminal(traj, n); }

RzrPlanTerms RzrCost::ExplainPlan(const runtime::RolloutResult<float>& traj, int n) const {
  RzrPlanTerms plan;
  for (int t = 1; t <= traj.horizon; ++t) {
    const RzrStepTerms s = ExplainStep(traj, n, t);
    plan.running += s.total;
    plan.force += s.force;
    plan.accel += s.accel;
    plan.body += s.distance * s.body;
    plan.wheel += s.distance * s.wheel;
    plan.speed += s.distance * s.speed;
    plan.rollover += s.distance * s.rollover;
    plan.slip += s.distance * s.slip;
    plan.centering += s.distance * s.centering;
    plan.heading += s.distance * s.heading;
    plan.distance += s.distance;
    plan.mean_lethal_steps += s.mean_lethal ? 1 : 0;
  }
  plan.terminal = TerminalCost(traj, n);
  return plan;
}

}  // namespace beliefdrive::control
