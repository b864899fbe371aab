#include "beliefdrive/control/rzr.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <stdexcept>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <xsimd/xsimd.hpp>

#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::control {
namespace {

using Batch = xsimd::batch<float>;
constexpr int kLanes = static_cast<int>(Batch::size);
constexpr int kSigma = static_cast<int>(belief::kNumSigmaPoints<4>);
constexpr int kChunk = 64;  ///< samples per parallel task (whole registers)
constexpr float kInf = std::numeric_limits<float>::infinity();

bool Fail(std::string* error, const std::string& m) {
  if (error != nullptr) *error = m;
  return false;
}

/// One packed map cell (32 bytes): what the cost reads at a query point.
struct CostCell {
  float body_lethal, body_risk, wheel_lethal, wheel_risk, max_speed, trail, trail_heading, known;
};

/// The values at a query point, per lane.
template <class T>
struct CellValues {
  T body_lethal, body_risk, wheel_lethal, wheel_risk, max_speed, trail, trail_heading;
};

/// The speed limit of a ramp at `angle`: none below angle_start (+inf), then linear from
/// speed_start to speed_end, speed_end beyond angle_end.
float RampLimit(const SpeedRamp& r, float angle) {
  const float a0 = static_cast<float>(r.angle_start), a1 = static_cast<float>(r.angle_end);
  if (angle < a0) return kInf;
  const float f = std::min((angle - a0) / (a1 - a0), 1.0f);
  return static_cast<float>(r.speed_start) + f * static_cast<float>(r.speed_end - r.speed_start);
}
template <class T>
T RampLimit(const SpeedRamp& r, const T& angle) {
  if constexpr (std::is_floating_point_v<T>) {
    return RampLimit(r, static_cast<float>(angle));
  } else {
    const T a0(static_cast<float>(r.angle_start)), inv(static_cast<float>(1.0 / (r.angle_end - r.angle_start)));
    const T f = xsimd::min((angle - a0) * inv, T(1.0f));
    const T limit = T(static_cast<float>(r.speed_start)) + f * T(static_cast<float>(r.speed_end - r.speed_start));
    return xsimd::select(angle < a0, T(kInf), limit);
  }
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
  std::vector<CostCell> cells;  ///< column-major (i + j * size_x), as the grid map
  int size_x = 0, size_y = 0;
  double top_x = 0.0, top_y = 0.0, inv_res = 1.0;
  float default_max_speed = 13.4f;
  float dt = 0.02f;
  RzrCostOptions options;
  vehicle::Params<float> geometry_f;
  vehicle::Params<Batch> geometry_b;
  const CostToGo* cost_to_go = nullptr;
  bool has_goal = false;
  Eigen::Vector2d goal{0.0, 0.0};

  explicit Impl(int threads) : arena(threads) {}

  /// The cell at (x, y); null outside the map or for non-finite coordinates.
  const CostCell* Find(float x, float y) const {
    const double u = (top_x - static_cast<double>(x)) * inv_res, v = (top_y - static_cast<double>(y)) * inv_res;
    if (!(u >= 0.0 && v >= 0.0 && u < size_x && v < size_y)) return nullptr;
    return &cells[static_cast<std::size_t>(static_cast<int>(u)) + static_cast<std::size_t>(static_cast<int>(v)) * size_x];
  }
  CostCell Unknown() const { return CostCell{1.0f, 0.0f, 1.0f, 0.0f, default_max_speed, 0.0f, NAN, 0.0f}; }

  template <class T>
  CellValues<T> Lookup(const T& x, const T& y) const {
    if constexpr (std::is_floating_point_v<T>) {
      const CostCell* c = Find(x, y);
      const CostCell v = c != nullptr ? *c : Unknown();
      return {v.body_lethal, v.body_risk, v.wheel_lethal, v.wheel_risk, v.max_speed, v.trail, v.trail_heading};
    } else {
      alignas(64) float xs[kLanes], ys[kLanes];
      alignas(64) float f[7][kLanes];
      x.store_aligned(xs);
      y.store_aligned(ys);
      const CostCell unknown = Unknown();
      for (int l = 0; l < kLanes; ++l) {
        const CostCell* c = Find(xs[l], ys[l]);
        const CostCell& v = c != nullptr ? *c : unknown;
        f[0][l] = v.body_lethal;
        f[1][l] = v.body_risk;
        f[2][l] = v.wheel_lethal;
        f[3][l] = v.wheel_risk;
        f[4][l] = v.max_speed;
        f[5][l] = v.trail;
        f[6][l] = v.trail_heading;
      }
      return {T::load_aligned(f[0]), T::load_aligned(f[1]), T::load_aligned(f[2]), T::load_aligned(f[3]),
              T::load_aligned(f[4]), T::load_aligned(f[5]), T::load_aligned(f[6])};
    }
  }

  template <class T>
  const vehicle::Params<T>& Geometry() const {
    if constexpr (std::is_floating_point_v<T>) {
      return geometry_f;
    } else {
      return geometry_b;
    }
  }

  /// The distributional terms of one sigma point (the point's x~ in x, the rest the mean's).
  template <class T>
  struct PointTerms {
    T body, wheel, speed, rollover, slip, centering, heading;
    math::MaskOf<T> lethal;  ///< body or a wheel in a lethal or unknown cell
    T Sum() const { return body + wheel + speed + rollover + slip + centering + heading; }
  };

  template <class T>
  PointTerms<T> Point(const vehicle::State<T>& x) const {
    using namespace vehicle;
    const RzrCostOptions& o = options;
    const T zero = math::constant(x[0], 0.0), one = math::constant(x[0], 1.0);
    const T speed = math::sqrt(x[kVx] * x[kVx] + x[kVy] * x[kVy]);
    const T scale = math::max(speed, math::constant(x[0], o.speed_scale_floor));
    const T lethal_cost = math::constant(x[0], o.lethal_cost);
    PointTerms<T> out;

    const CellValues<T> body = Lookup(x[kPx], x[kPy]);
    // NaN-safe "lethal > 0": an unknown cell is stored as lethal = 1, so the comparison is exact.
    auto is_lethal = [&](const T& v) { return math::less(zero, v); };
    math::MaskOf<T> lethal = is_lethal(body.body_lethal);
    out.body = math::select(lethal, lethal_cost, o.body_risk(body.body_risk)) * scale;

    const auto wheels = WheelQueryPoints(Geometry<T>(), x, math::constant(x[0], o.wheel_query_ahead));
    T wheel_sum = zero;
    T map_limit = math::constant(x[0], o.max_speed);
    for (int w = 0; w < kWheelCount; ++w) {
      const CellValues<T> c = Lookup(wheels[w][0], wheels[w][1]);
      const auto hit = is_lethal(c.wheel_lethal);
      lethal = math::ScalarOps<T>::logical_or(lethal, hit);
      wheel_sum = wheel_sum + math::select(hit, lethal_cost, o.wheel_risk(c.wheel_risk));
      map_limit = math::min(map_limit, c.max_speed);
    }
    out.wheel = wheel_sum * scale;
    out.lethal = lethal;

    // Speed limits: the map's (minimum over the wheels), roll, pitch uphill (pitch < 0), downhill.
    T limit = math::min(map_limit, RampLimit(o.roll_limit, math::abs(x[kRoll])));
    limit = math::min(limit, RampLimit(o.pitch_uphill_limit, math::max(-x[kPitch], zero)));
    limit = math::min(limit, RampLimit(o.pitch_downhill_limit, math::max(x[kPitch], zero)));
    const T excess = math::max(x[kVx] - limit, zero) + math::constant(x[0], o.negative_speed_factor) * math::max(-x[kVx], zero);
    out.speed = o.speed(excess);

    out.rollover = o.rollover(one - Rollover(Geometry<T>(), x));
    const T slip_angle = math::abs(math::atan(x[kVy] / (math::abs(x[kVx]) + math::constant(x[0], o.slip_epsilon))));
    out.slip = o.slip(math::min(slip_angle, math::abs(x[kVy])));

    out.centering = o.road_centering.weight > 0.0 ? o.road_centering(body.trail) : zero;
    out.heading = zero;
    if (o.trail_heading.weight > 0.0 && has_goal) {
      const T gx = math::constant(x[0], goal.x()) - x[kPx], gy = math::constant(x[0], goal.y()) - x[kPy];
      const T h = body.trail_heading;
      const T ch = math::cos(h), sh = math::sin(h);
      // The direction of the undirected trail heading that lies within 90 degrees of the goal.
      const auto flip = math::less(ch * gx + sh * gy, zero);
      const T hx = math::select(flip, -ch, ch), hy = math::select(flip, -sh, sh);
      const T err = one - (math::cos(x[kYaw]) * hx + math::sin(x[kYaw]) * hy);
      const auto on_trail = math::logical_and<T>(math::less(zero, body.trail), math::less(math::abs(h), math::constant(x[0], 1e3)));
      out.heading = math::select(on_trail, o.trail_heading(err), zero);
    }
    return out;
  }

  /// Step t (1..T) of the lanes starting at n0: the mean-only terms and the sigma points' terms.
  template <class T>
  struct StepResult {
    T force, accel, risk, distance, total;
    math::MaskOf<T> mean_lethal;
    std::array<T, kSigma> sigma;
    std::array<PointTerms<T>, kSigma> points;
  };

  template <class T>
  static T Load(const float* p) {
    if constexpr (std::is_floating_point_v<T>) {
      return *p;
    } else {
      return T::load_unaligned(p);
    }
  }

  template <class T>
  StepResult<T> Step(const runtime::RolloutResult<float>& r, int n0, int t) const {
    using namespace vehicle;
    const std::size_t N = static_cast<std::size_t>(r.samples);
    const float* m = r.mean.data() + static_cast<std::size_t>(t) * 16 * N + n0;
    const float* cv = r.cov.data() + static_cast<std::size_t>(t) * 10 * N + n0;
    const float* wf = r.wheel_forces.data() + static_cast<std::size_t>(t - 1) * 12 * N + n0;
    State<T> x;
    for (int k = 0; k < kStateSize; ++k) x[k] = Load<T>(m + k * N);
    const T zero = math::constant(x[0], 0.0);
    const RzrCostOptions& o = options;
    StepResult<T> s;
    // Force (mean): the largest magnitude over the wheels of each kind.
    std::array<T, 3> largest = {zero, zero, zero};
    for (int kind = 0; kind < 3; ++kind)
      for (int w = 0; w < kWheelCount; ++w)
        largest[kind] = math::max(largest[kind], math::abs(Load<T>(wf + (kind * 4 + w) * N)));
    // max() drops NaN on some paths: carry a NaN force into the sum explicitly.
    T nan_guard = zero;
    for (int k = 0; k < 12; ++k) {
      const T v = Load<T>(wf + k * N);
      nan_guard = nan_guard + (v - v);
    }
    s.force = o.force_up(largest[0]) + o.force_front(largest[1]) + o.force_side(largest[2]) + nan_guard;
    // Accel (mean) over the step that led to t.
    const T vx_prev = Load<T>(r.mean.data() + (static_cast<std::size_t>(t - 1) * 16 + kVx) * N + n0);
    const T a = (x[kVx] - vx_prev) * math::constant(x[0], 1.0 / dt);
    s.accel = o.accelerate(math::max(a, zero)) + o.decelerate(math::max(-a, zero)) + (a - a);
    // Sigma points over x~ in the paper's order (p_x, p_y, yaw, v_x: the identity order here).
    belief::Vec<T, 4> mean4 = {x[kPx], x[kPy], x[kYaw], x[kVx]};
    belief::SquareMat<T, 4> P;
    for (int i = 0; i < 4; ++i)
      for (int j = i; j < 4; ++j) P[i][j] = P[j][i] = Load<T>(cv + belief::PackedIndex<4>(i, j) * N);
    const belief::SigmaPointResult<T, 4> pts = belief::ComputeSigmaPoints<T, 4>(mean4, P, o.sigma_points);
    for (int i = 0; i < kSigma; ++i) {
      State<T> xi = x;
      xi[kPx] = pts.points[i][0];
      xi[kPy] = pts.points[i][1];
      xi[kYaw] = pts.points[i][2];
      xi[kVx] = pts.points[i][3];
      s.points[i] = Point(xi);
      s.sigma[i] = s.points[i].Sum();
    }
    std::array<T, kSigma> scratch;
    s.risk = belief::EvaluateRisk<T>(std::span<const T>(s.sigma), o.risk, std::span<T>(scratch));
    s.distance = math::sqrt(x[kVx] * x[kVx] + x[kVy] * x[kVy]) * math::constant(x[0], dt);
    s.total = s.force + s.accel + s.distance * s.risk;
    s.mean_lethal = math::logical_and<T>(s.points[0].lethal, math::less(math::constant(x[0], 0.1), math::abs(x[kVx])));
    return s;
  }

  /// Phi of one sample: min over t of the lattice cost at the mean position.
  double Terminal(const runtime::RolloutResult<float>& r, int n) const {
    if (!has_goal || cost_to_go == nullptr || !cost_to_go->built() || options.cost_to_go_weight == 0.0) return 0.0;
    float best = kInf;
    for (int t = 0; t <= r.horizon; ++t) best = std::min(best, cost_to_go->At(r.Mean(t, vehicle::kPx, n), r.Mean(t, vehicle::kPy, n)));
    return options.cost_to_go_weight * static_cast<double>(best);
  }
};

RzrCost::RzrCost(const vehicle::Params<double>& geometry, double dt, RzrCostOptions options, int threads)
    : geometry_(geometry), options_(std::move(options)) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
  if (!std::isfinite(dt) || dt <= 0.0) throw std::invalid_argument("dt: must be finite and > 0");
  if (threads < 1) throw std::invalid_argument("threads: must be >= 1");
  impl_ = std::make_unique<Impl>(threads);
  impl_->options = options_;
  impl_->geometry_f = vehicle::ParamsAs(geometry_, 0.0f);
  impl_->geometry_b = vehicle::ParamsAs(geometry_, Batch(0.0f));
  impl_->default_max_speed = static_cast<float>(options_.max_speed);
  impl_->dt = static_cast<float>(dt);
  impl_->cost_to_go = &cost_to_go_;
}

RzrCost::~RzrCost() = default;

void RzrCost::SetMap(const terrain::GridMap& map) {
  Impl& im = *impl_;
  const int sx = map.size()(0), sy = map.size()(1);
  im.size_x = sx;
  im.size_y = sy;
  im.top_x = map.position().x() + 0.5 * map.length().x();
  im.top_y = map.position().y() + 0.5 * map.length().y();
  im.inv_res = 1.0 / map.resolution();
  im.cells.assign(static_cast<std::size_t>(sx) * sy, im.Unknown());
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
  for (int j = 0; j < sy; ++j)
    for (int i = 0; i < sx; ++i) {
      CostCell& c = im.cells[static_cast<std::size_t>(i) + static_cast<std::size_t>(j) * sx];
      const bool known = known_from != nullptr && !std::isnan((*known_from)(i, j));
      if (!known) continue;  // stays Unknown(): lethal everywhere
      c.known = 1.0f;
      c.body_lethal = value(body_lethal, i, j, 0.0f) > 0.0f ? 1.0f : 0.0f;
      // A NaN in a separate wheel-lethal layer is unknown, hence lethal for the wheels.
      c.wheel_lethal = wheel_lethal == nullptr ? 0.0f : (std::isnan((*wheel_lethal)(i, j)) || (*wheel_lethal)(i, j) > 0.0f ? 1.0f : 0.0f);
      c.body_risk = value(body_risk, i, j, 0.0f);
      c.wheel_risk = value(wheel_risk, i, j, 0.0f);
      c.max_speed = value(max_speed, i, j, im.default_max_speed);
      c.trail = value(trail, i, j, 0.0f);
      c.trail_heading = heading == nullptr ? NAN : (*heading)(i, j);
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
  impl_->has_goal = true;
  impl_->goal = goal;
  if (lattice_map_ != nullptr && (lattice_map_->Has(terrain::layers::kLethal) || lattice_map_->Has(terrain::layers::kElevation)))
    cost_to_go_.Build(*lattice_map_, goal_, options_.cost_to_go);
}

void RzrCost::Evaluate(const BeliefRzrState&, const runtime::RolloutResult<float>& traj, std::span<const float> controls,
                       std::span<float> costs) {
  const int N = traj.samples, T = traj.horizon;
  if (costs.size() != static_cast<std::size_t>(N) || controls.size() != static_cast<std::size_t>(N) * T * 3 ||
      traj.wheel_forces.size() != static_cast<std::size_t>(T) * 12 * N)
    throw std::invalid_argument("RzrCost::Evaluate: sizes disagree with the trajectory (a rollout with wheel forces)");
  Impl& im = *impl_;
  const bool infinite_mean_lethal = options_.mean_lethal_is_infinite;
  im.arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, (N + kChunk - 1) / kChunk), [&](const tbb::blocked_range<int>& range) {
      alignas(64) float lane[kLanes];
      for (int c = range.begin(); c != range.end(); ++c) {
        const int c0 = c * kChunk, c1 = std::min(N, c0 + kChunk);
        int n0 = c0;
        for (; n0 + kLanes <= c1; n0 += kLanes) {
          Batch sum(0.0f);
          xsimd::batch_bool<float> crashed(false);
          for (int t = 1; t <= T; ++t) {
            const Impl::StepResult<Batch> s = im.Step<Batch>(traj, n0, t);
            sum += s.total;
            crashed = crashed || s.mean_lethal;
          }
          if (infinite_mean_lethal) sum = xsimd::select(crashed, Batch(kInf), sum);
          sum.store_aligned(lane);
          for (int l = 0; l < kLanes; ++l) costs[static_cast<std::size_t>(n0 + l)] = lane[l];
        }
        for (; n0 < c1; ++n0) {  // the tail, one lane at a time
          float sum = 0.0f;
          bool crashed = false;
          for (int t = 1; t <= T; ++t) {
            const Impl::StepResult<float> s = im.Step<float>(traj, n0, t);
            sum += s.total;
            crashed = crashed || s.mean_lethal;
          }
          costs[static_cast<std::size_t>(n0)] = infinite_mean_lethal && crashed ? kInf : sum;
        }
        for (int n = c0; n < c1; ++n) {
          float& cost = costs[static_cast<std::size_t>(n)];
          cost += static_cast<float>(im.Terminal(traj, n));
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
  const Impl::StepResult<float> s = impl_->Step<float>(traj, n, t);
  RzrStepTerms out;
  out.force = s.force;
  out.accel = s.accel;
  std::array<float, kSigma> scratch;
  auto risk_of = [&](auto member) {
    std::array<float, kSigma> v;
    for (int i = 0; i < kSigma; ++i) v[i] = s.points[i].*member;
    return static_cast<double>(belief::EvaluateRisk<float>(std::span<const float>(v), options_.risk, std::span<float>(scratch)));
  };
  using P = Impl::PointTerms<float>;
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
