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

bool CostTerm::IsValid(const std::string& name, std::string* error) const {
  if (!std::isfinite(weight) || weight < 0.0) return Fail(error, name + ".weight: must be finite and >= 0");
  if (!std::isfinite(above_max) || above_max < 0.0) return Fail(error, name + ".above_max: must be finite and >= 0");
  if (!std::isfinite(min) || !std::isfinite(max)) return Fail(error, name + ".min/max: must be finite");
  if (!(min < max)) return Fail(error, name + ".max: must be > min");
  return true;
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
                                                   {"cost.speed_scale_floor", speed_scale_floor},
                                                   {"cost.negative_speed_factor", negative_speed_factor},
                                                   {"cost.cost_to_go_weight", cost_to_go_weight},
                                                   {"cost.wheel_query_ahead", wheel_query_ahead}};
  for (const auto& [name, v] : nonneg)
    if (!std::isfinite(v) || v < 0.0) return Fail(error, std::string(name) + ": must be finite and >= 0");
  if (!std::isfinite(max_speed) || max_speed <= 0.0) return Fail(error, "cost.max_speed: must be finite and > 0");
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

void BeliefRzrDynamics::Rollout(const State& x0, std::span<const float> controls, int N, int T, Trajectory* out) {
  runtime::RolloutRequest<float> req;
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

  explicit Impl(int threads) : arena(std::min(threads, tbb::info::default_concurrency())) {}

  /// Phi of one sample: min over t of the lattice cost at the mean position.
  double Terminal(const runtime::RolloutResult<float>& r, int n) const {
    if (!data.has_goal || cost_to_go == nullptr || !cost_to_go->built() || data.options.cost_to_go_weight == 0.0) return 0.0;
    float best = kInf;
    const int stride = data.options.terminal_stride;
    for (int t = 0; t <= r.horizon; t = t < r.horizon && t + stride > r.horizon ? r.horizon : t + stride)
      best = std::min(best, cost_to_go->At(r.Mean(t, vehicle::kPx, n), r.Mean(t, vehicle::kPy, n)));
    return data.options.cost_to_go_weight * static_cast<double>(best);
  }
};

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
  d.cells.assign(1, detail::UnknownCell(d));  // an empty map until SetMap: all unknown
  impl_->cost_to_go = &cost_to_go_;
  const runtime::Isa chosen = isa == runtime::Isa::kAuto ? runtime::BestIsa() : isa;
  if (!runtime::IsaSupported(chosen)) throw std::invalid_argument("isa: this CPU cannot run " + std::string(runtime::IsaName(chosen)));
  impl_->block_costs =
      detail::ChooseKernel(chosen, detail::BlockCostsSse2, detail::BlockCostsAvx2, detail::BlockCostsAvx512);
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
  im.cells.assign(static_cast<std::size_t>(sx) * sy, detail::UnknownCell(im));
  auto layer = [&](const std::string& name) -> const Eigen::MatrixXf* { return map.Has(name) ? &map.Get(name) : nullptr; };
  const Eigen::MatrixXf* body_lethal = layer(options_.body_lethal_layer);
  const Eigen::MatrixXf* wheel_lethal = layer(options_.wheel_lethal_layer);
  const Eigen::MatrixXf* body_risk = layer(options_.body_risk_layer);
  const Eigen::MatrixXf* wheel_risk = layer(options_.wheel_risk_layer);
  const Eigen::MatrixXf* max_speed = layer(options_.max_speed_layer);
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
  im.heading.clear();
  if (heading != nullptr) im.heading.assign(static_cast<std::size_t>(sx) * sy, NAN);
  for (int j = 0; j < sy; ++j)
    for (int i = 0; i < sx; ++i) {
      const std::size_t k = static_cast<std::size_t>(i) + static_cast<std::size_t>(j) * sx;
      detail::CostCell& c = im.cells[k];
      const bool known = known_from != nullptr && !std::isnan((*known_from)(i, j));
      if (!known) continue;  // stays Unknown(): lethal for body and wheels
      const bool body_hit = value(body_lethal, i, j, 0.0f) > 0.0f;
      // A NaN in a separate wheel-lethal layer is unknown, hence lethal for the wheels.
      const bool wheel_hit = wheel_lethal != nullptr && (std::isnan((*wheel_lethal)(i, j)) || (*wheel_lethal)(i, j) > 0.0f);
      c.body_code = body_hit ? -1.0f : std::max(value(body_risk, i, j, 0.0f), 0.0f);
      c.wheel_code = wheel_hit ? -1.0f : std::max(value(wheel_risk, i, j, 0.0f), 0.0f);
      c.max_speed = value(max_speed, i, j, im.default_max_speed);
      c.trail = value(trail, i, j, 0.0f);
      if (heading != nullptr) im.heading[k] = (*heading)(i, j);
    }
  // The lattice needs only the lethal/risk/elevation layers; keep a copy for SetGoal.
  lattice_map_ = std::make_unique<terrain::GridMap>(map.frame_id(), map.position(), map.length(), map.resolution());
  if (body_lethal != nullptr) lattice_map_->Add(terrain::layers::kLethal, *body_lethal);
  if (body_risk != nullptr) lattice_map_->Add(terrain::layers::kRisk, *body_risk);
  if (elevation != nullptr) lattice_map_->Add(terrain::layers::kElevation, *elevation);
  if (has_goal_ && (body_lethal != nullptr || elevation != nullptr)) cost_to_go_.Build(*lattice_map_, goal_, options_.cost_to_go);
}

void RzrCost::SetGoal(const Eigen::Vector2d& goal) {
  if (!goal.allFinite()) throw std::invalid_argument("goal: must be finite");
  goal_ = goal;
  has_goal_ = true;
  impl_->data.has_goal = true;
  impl_->data.goal = goal;
  if (lattice_map_ != nullptr && (lattice_map_->Has(terrain::layers::kLethal) || lattice_map_->Has(terrain::layers::kElevation)))
    cost_to_go_.Build(*lattice_map_, goal_, options_.cost_to_go);
}

void RzrCost::Evaluate(const BeliefRzrState&, const runtime::RolloutResult<float>& traj, std::span<const float> controls,
                       std::span<float> costs) {
  const int N = traj.samples, T = traj.horizon;
  if (costs.size() != static_cast<std::size_t>(N) || controls.size() != static_cast<std::size_t>(N) * T * 3 ||
      traj.wheel_forces.size() != static_cast<std::size_t>(T) * 12 * N)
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

RzrStepTerms RzrCost::ExplainStep(const runtime::RolloutResult<float>& traj, int n, int t) const {
  if (n < 0 || n >= traj.samples || t < 1 || t > traj.horizon ||
      traj.wheel_forces.size() != static_cast<std::size_t>(traj.horizon) * 12 * traj.samples)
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

}  // namespace beliefdrive::control
