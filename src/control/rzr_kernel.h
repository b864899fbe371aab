// The per-sample-block cost kernel of RzrCost (rzr.h), compiled once per instruction set
// (kernels_sse2.cc, kernels_avx2.cc, kernels_avx512.cc) and chosen at run time like the rollout kernels, and
// once for float (rzr.cc: ExplainStep). Everything templated lives in an anonymous namespace, so
// each translation unit keeps its own copy compiled with its own flags (no ODR mixing of ISAs).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <tuple>
#include <type_traits>
#include <vector>

#include <xsimd/xsimd.hpp>

#include "beliefdrive/belief/risk.h"
#include "beliefdrive/belief/sigma_points.h"
#include "beliefdrive/control/rzr.h"
#include "beliefdrive/vehicle/model.h"
#include "simd_gather.h"

namespace beliefdrive::control::detail {

inline constexpr int kSigma = static_cast<int>(belief::kNumSigmaPoints<4>);

/// What the cost reads at a query point. The lethal flags and the risk share one code, -1 for
/// lethal or unknown, else the risk (>= 0), so a query is one gather. CostMapData stores the
/// fields as separate arrays by who reads them: the body's code (4 bytes a cell), the wheel's
/// code and max speed side by side (8 bytes: one 64-bit gather), the trail value (only read
/// when its terms are on). The hot arrays take 12 of the 16 bytes a packed cell took, and a
/// cache line holds 16 body or 8 wheel cells instead of 4 packed ones.
struct CostCell {
  float body_code, wheel_code, max_speed, trail;
};
struct WheelCell {
  float code, max_speed;
};

/// A CostTerm with its constants in float, precomputed (the kernel evaluates ~100 terms per
/// sample-step; converting the double options on every call was a tenth of its time).
struct FloatTerm {
  float lo = 0.0f, inv_span = 1.0f, weight = 0.0f, saturated = 0.0f, hi = 1.0f;
  bool quadratic = false;
  FloatTerm() = default;
  explicit FloatTerm(const CostTerm& t)
      : lo(static_cast<float>(t.min)), inv_span(static_cast<float>(1.0 / (t.max - t.min))),
        weight(static_cast<float>(t.weight)), saturated(static_cast<float>(t.weight + t.above_max)),
        hi(static_cast<float>(t.max)), quadratic(t.quadratic) {}
  template <class T>
  T operator()(const T& v) const {
    T s = math::max(v - math::constant(v, lo), math::constant(v, 0.0)) * math::constant(v, inv_span);
    if (quadratic) s = s * s;
    const T penalty = math::select(math::less(v, math::constant(v, hi)), math::constant(v, weight) * s,
                                   math::constant(v, saturated));
    return penalty + (v - v);  // NaN (and inf) values stay NaN, as CostTerm
  }
};

struct FloatTerms {
  FloatTerm force_up, force_front, force_side, accelerate, decelerate, body_risk, wheel_risk, speed, rollover, slip,
      road_centering, trail_heading;
  FloatTerms() = default;
  explicit FloatTerms(const RzrCostOptions& o)
      : force_up(o.force_up), force_front(o.force_front), force_side(o.force_side), accelerate(o.accelerate),
        decelerate(o.decelerate), body_risk(o.body_risk), wheel_risk(o.wheel_risk), speed(o.speed),
        rollover(o.rollover), slip(o.slip), road_centering(o.road_centering), trail_heading(o.trail_heading) {}
};

/// The packed perceived map and the cost's constants, shared read-only by the kernels.
struct CostMapData {
  // Per cell, column-major (i + j * size_x), as the grid map (CostCell's fields, split).
  std::vector<float> body;        ///< body code
  std::vector<WheelCell> wheel;   ///< wheel code and max speed
  std::vector<float> trail;       ///< trail value
  /// Assign: `cells` cells, each `c`. Fill: cell k (of the assigned ones) to `c`.
  void Assign(std::size_t cells, const CostCell& c) {
    body.assign(cells, c.body_code);
    wheel.assign(cells, WheelCell{c.wheel_code, c.max_speed});
    trail.assign(cells, c.trail);
  }
  void Fill(std::size_t k, const CostCell& c) {
    body[k] = c.body_code;
    wheel[k] = {c.wheel_code, c.max_speed};
    trail[k] = c.trail;
  }
  std::vector<float> heading;   ///< trail heading per cell [rad] (NaN: none); empty without the layer
  int size_x = 0, size_y = 0;
  double top_x = 0.0, top_y = 0.0, inv_res = 1.0;  ///< +x,+y corner [m], 1 / resolution [1/m]
  float default_max_speed = 13.4f;  ///< [m/s] where the map has no limit
  float dt = 0.02f;                 ///< [s]
  RzrCostOptions options;
  FloatTerms terms;  ///< options' terms in float
  vehicle::Params<double> geometry;
  bool has_goal = false;
  Eigen::Vector2d goal{0.0, 0.0};
};

/// Cost of the running terms (sum over t, +inf for a lethal mean when configured) of samples
/// [n_begin, n_end) into costs[n]; the terminal cost is added by the caller.
using BlockCostFn = void (*)(const CostMapData&, const runtime::RolloutResult<float>&, int n_begin, int n_end,
                             float* costs);
BlockCostFn BlockCostsSse2();
BlockCostFn BlockCostsAvx2();
BlockCostFn BlockCostsAvx512();
/// The running terms of the steps a rollout sink receives (runtime::BlockSteps, lanes = the ISA's
/// float register) added to the block's sums (per sample, `steps.valid` of them, from sample n0)
/// and the mean-lethal flags or-ed into `crashed`: the same sums BlockCosts makes, step by step.
using ChunkCostFn = void (*)(const CostMapData&, const runtime::BlockSteps&, float* sums, uint8_t* crashed);
ChunkCostFn ChunkCostsSse2();
ChunkCostFn ChunkCostsAvx2();
ChunkCostFn ChunkCostsAvx512();

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();

inline CostCell UnknownCell(const CostMapData& d) { return CostCell{-1.0f, -1.0f, d.default_max_speed, 0.0f}; }

/// The speed limit of a ramp at `angle`: none below angle_start (+inf), then linear from
/// speed_start to speed_end, speed_end beyond angle_end.
inline float RampLimit(const SpeedRamp& r, float angle) { return r.LimitAt(angle); }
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

/// The cost of one sample block; T = float (one lane) or an xsimd batch.
struct Kernel {
  const CostMapData& d;

  /// The cells at (x, y) per lane: their index (0 where outside) and whether they are on the map.
  /// Float arithmetic relative to the +x,+y corner (the map is at most 2^20 cells, so the cell
  /// coordinate is exact to ~1e-7 of a cell within a few hundred metres of the map).
  template <class T>
  struct Query {
    xsimd::as_integer_t<T> index;
    math::MaskOf<T> inside;
  };
  template <class T>
  Query<T> Locate(const T& x, const T& y) const {
    if constexpr (std::is_floating_point_v<T>) {
      const float u = (static_cast<float>(d.top_x) - x) * static_cast<float>(d.inv_res);
      const float v = (static_cast<float>(d.top_y) - y) * static_cast<float>(d.inv_res);
      const bool inside = u >= 0.0f && v >= 0.0f && u < static_cast<float>(d.size_x) && v < static_cast<float>(d.size_y);
      return {inside ? static_cast<int32_t>(u) + static_cast<int32_t>(v) * d.size_x : 0, inside};
    } else {
    const T u = (T(static_cast<float>(d.top_x)) - x) * T(static_cast<float>(d.inv_res));
    const T v = (T(static_cast<float>(d.top_y)) - y) * T(static_cast<float>(d.inv_res));
    const T zero(0.0f);
    const auto inside = (u >= zero) && (v >= zero) && (u < T(static_cast<float>(d.size_x))) && (v < T(static_cast<float>(d.size_y)));
    using I = xsimd::as_integer_t<T>;
    const I ui = xsimd::batch_cast<int32_t>(xsimd::select(inside, u, zero));
    const I vi = xsimd::batch_cast<int32_t>(xsimd::select(inside, v, zero));
    return {ui + vi * I(d.size_x), inside};
    }
  }
  /// One float per cell of `layer` at the located cells; `outside` where off the map.
  template <class T>
  T Field(const Query<T>& q, const std::vector<float>& layer, float outside) const {
    if constexpr (std::is_floating_point_v<T>) {
      return q.inside ? layer[static_cast<std::size_t>(q.index)] : outside;
    } else {
      return xsimd::select(q.inside, Gather<T>(layer.data(), q.index), T(outside));
    }
  }
  /// {wheel code, max speed} of the located cells (one paired gather); {-1, default_max_speed}
  /// where off the map.
  template <class T>
  std::pair<T, T> WheelFields(const Query<T>& q) const {
    if constexpr (std::is_floating_point_v<T>) {
      if (!q.inside) return {-1.0f, d.default_max_speed};
      const WheelCell& c = d.wheel[static_cast<std::size_t>(q.index)];
      return {c.code, c.max_speed};
    } else {
      using I = xsimd::as_integer_t<T>;
      const auto [code, limit] = GatherPair<T>(&d.wheel.data()->code, q.index * I(2));
      return {xsimd::select(q.inside, code, T(-1.0f)), xsimd::select(q.inside, limit, T(d.default_max_speed))};
    }
  }
  template <class T>
  T Heading(const Query<T>& q) const {
    return d.heading.empty() ? T(NAN) : Field(q, d.heading, NAN);
  }
  /// Whether the optional road-centering and trail-heading terms are on (what Fetch reads).
  bool CenteringOn() const { return d.options.road_centering.weight > 0.0; }
  bool HeadingOn() const { return d.options.trail_heading.weight > 0.0 && d.has_goal; }

  /// Quantities of the mean at one step that every sigma point shares (roll, pitch and steering
  /// come from the mean; only p_x, p_y, yaw and v_x vary across the points).
  template <class T>
  struct Shared {
    T vy, rp_limit, tan_wheel, roll_level, roll_offset;
    std::array<T, vehicle::kWheelCount> rx, ry;  ///< wheel query points in the yaw frame [m]
  };
  template <class T>
  Shared<T> Share(const vehicle::State<T>& x) const {
    using namespace vehicle;
    const RzrCostOptions& o = d.options;
    const vehicle::Params<double>& g = d.geometry;
    Shared<T> s;
    s.vy = x[kVy];
    const auto [sr, cr] = math::sincos(x[kRoll]);
    const auto [sp, cp] = math::sincos(x[kPitch]);
    const T wheel = x[kSteer] * math::constant(x[0], 1.0 / g.steer_can_per_rad);
    const auto [sw, cw] = math::sincos(wheel);
    s.tan_wheel = sw / cw;
    // The roll and pitch speed limits (uphill is pitch < 0).
    const T zero = math::constant(x[0], 0.0);
    T limit = RampLimit(o.roll_limit, math::abs(x[kRoll]));
    limit = math::min(limit, RampLimit(o.pitch_uphill_limit, math::max(-x[kPitch], zero)));
    s.rp_limit = math::min(limit, RampLimit(o.pitch_downhill_limit, math::max(x[kPitch], zero)));
    // vehicle::Rollover = level - |shift|, shift = (v_x^2 tan(delta) / (L g) + cos(theta) sin(phi)) h / w.
    s.roll_level = cp * cr;
    s.roll_offset = cp * sr;
    // vehicle::WheelQueryPoints before the yaw rotation: R_y(pitch) R_x(roll) (b_x, b_y, 0).
    const auto offsets = WheelOffsets(g);
    const T ahead = math::constant(x[0], o.wheel_query_ahead);
    for (int w = 0; w < kWheelCount; ++w) {
      const bool front = w == kFrontLeft || w == kFrontRight;
      const T bx = math::constant(x[0], offsets[w][0]) + (front ? cw * ahead : ahead);
      const T by = math::constant(x[0], offsets[w][1]) + (front ? sw * ahead : zero);
      s.rx[w] = cp * bx + (sp * sr) * by;
      s.ry[w] = cr * by;
    }
    return s;
  }

  /// The distributional terms of one sigma point (its p_x, p_y, yaw, v_x; the rest the mean's).
  template <class T>
  struct PointTerms {
    T body, wheel, speed, rollover, slip, centering, heading;
    math::MaskOf<T> lethal;  ///< body or a wheel in a lethal or unknown cell
    T Sum() const { return body + wheel + speed + rollover + slip + centering + heading; }
  };

  /// What one sigma point reads from the map: the body cell's code (and trail value and heading
  /// when their terms are on), each wheel cell's code and max speed. Fetched for all the points of
  /// a step before any of their terms (Step), so the gathers of different points overlap instead
  /// of each point waiting on its own.
  template <class T>
  struct PointFields {
    T body_code, trail, heading;
    std::array<T, vehicle::kWheelCount> code, limit;
  };
  template <class T>
  PointFields<T> Fetch(const Shared<T>& sh, const T& px, const T& py, const T& cy, const T& sy) const {
    PointFields<T> f;
    const Query<T> body = Locate(px, py);
    f.body_code = Field(body, d.body, -1.0f);
    f.trail = CenteringOn() || HeadingOn() ? Field(body, d.trail, 0.0f) : math::constant(px, 0.0);
    f.heading = HeadingOn() ? Heading(body) : math::constant(px, 0.0);
    for (int w = 0; w < vehicle::kWheelCount; ++w) {
      const Query<T> c = Locate(px + cy * sh.rx[w] - sy * sh.ry[w], py + sy * sh.rx[w] + cy * sh.ry[w]);
      std::tie(f.code[w], f.limit[w]) = WheelFields(c);
    }
    return f;
  }

  /// The terms of one sigma point from its map fields (Fetch); cy, sy: cos and sin of its yaw.
  template <class T>
  [[gnu::always_inline]] PointTerms<T> Point(const Shared<T>& sh, const PointFields<T>& f, const T& px, const T& py, const T& cy, const T& sy,
                      const T& vx) const {
    using namespace vehicle;
    const RzrCostOptions& o = d.options;
    const vehicle::Params<double>& g = d.geometry;
    const T zero = math::constant(px, 0.0), one = math::constant(px, 1.0);
    const T speed = math::sqrt(vx * vx + sh.vy * sh.vy);
    const T scale = math::max(speed, math::constant(px, o.speed_scale_floor));
    const T lethal_cost = math::constant(px, o.lethal_cost);
    PointTerms<T> out;

    math::MaskOf<T> lethal = math::less(f.body_code, zero);
    out.body = math::select(lethal, lethal_cost, d.terms.body_risk(math::max(f.body_code, zero))) * scale;

    T wheel_sum = zero;
    T limit = sh.rp_limit;
    for (int w = 0; w < kWheelCount; ++w) {
      const auto hit = math::less(f.code[w], zero);
      lethal = math::ScalarOps<T>::logical_or(lethal, hit);
      wheel_sum = wheel_sum + math::select(hit, lethal_cost, d.terms.wheel_risk(math::max(f.code[w], zero)));
      limit = math::min(limit, f.limit[w]);
    }
    out.wheel = wheel_sum * scale;
    out.lethal = lethal;

    const T excess =
        math::max(vx - limit, zero) + math::constant(px, o.negative_speed_factor) *
                                          math::max(-vx - math::constant(px, o.reverse_allowance_mps), zero);
    out.speed = d.terms.speed(excess);

    const T shift = (vx * vx * sh.tan_wheel * math::constant(px, 1.0 / (g.wheel_base * g.gravity)) + sh.roll_offset) *
                    math::constant(px, g.cg_height / g.half_track);
    out.rollover = d.terms.rollover(one - (sh.roll_level - math::abs(shift)));
    const T slip_angle = math::abs(math::atan(sh.vy / (math::abs(vx) + math::constant(px, o.slip_epsilon))));
    out.slip = d.terms.slip(math::min(slip_angle, math::abs(sh.vy)));

    out.centering = CenteringOn() ? d.terms.road_centering(f.trail) : zero;
    out.heading = zero;
    if (HeadingOn()) {
      const T gx = math::constant(px, d.goal.x()) - px, gy = math::constant(px, d.goal.y()) - py;
      const T h = f.heading;
      const T ch = math::cos(h), sh_ = math::sin(h);
      // The direction of the undirected trail heading that lies within 90 degrees of the d.goal.
      const auto flip = math::less(ch * gx + sh_ * gy, zero);
      const T hx = math::select(flip, -ch, ch), hy = math::select(flip, -sh_, sh_);
      const T err = one - (cy * hx + sy * hy);
      const auto on_trail = math::logical_and<T>(math::less(zero, f.trail),
                                                 math::less(math::abs(h), math::constant(px, 1e3)));  // NaN: none
      out.heading = math::select(on_trail, d.terms.trail_heading(err), zero);
    }
    return out;
  }

  /// Step t (1..T) of the lanes starting at n0 (`valid` of them; the rest repeat the last).
  template <class T>
  struct StepResult {
    T force, accel, risk, distance, total;
    math::MaskOf<T> mean_lethal;
    std::array<T, kSigma> sigma;
    std::array<PointTerms<T>, kSigma> points;
  };

  template <class T>
  static T Load(const float* p, int valid) {
    if constexpr (std::is_floating_point_v<T>) {
      (void)valid;
      return *p;
    } else {
      if (valid == static_cast<int>(T::size)) return T::load_unaligned(p);
      alignas(64) float lane[T::size];
      for (int l = 0; l < static_cast<int>(T::size); ++l) lane[l] = p[std::min(l, valid - 1)];
      return T::load_aligned(lane);
    }
  }

  /// Where step t's inputs are: rows of `stride` floats, the lanes' first at the pointer.
  struct StepRows {
    const float* mean;       ///< the 16 states at t
    const float* mean_prev;  ///< the 16 states at t - 1 (v_x is read)
    const float* cov;        ///< the 10 packed entries of P at t
    const float* wheel;      ///< the 12 wheel forces of the step t - 1 -> t
    std::size_t stride;
  };
  static StepRows RowsOf(const runtime::RolloutResult<float>& r, int n0, int t) {
    return {r.MeanAt(t, n0), r.MeanAt(t - 1, n0), r.CovAt(t, n0), r.WheelForceAt(t - 1, n0), r.kRow};
  }

  /// kKeepPoints: also keep every point's terms (ExplainStep); the kernel needs only their sums.
  template <class T, bool kKeepPoints>
  StepResult<T> Step(const runtime::RolloutResult<float>& r, int n0, int valid, int t) const {
    return Step<T, kKeepPoints>(RowsOf(r, n0, t), valid);
  }
  template <class T, bool kKeepPoints>
  StepResult<T> Step(const StepRows& rows, int valid) const {
    using namespace vehicle;
    const std::size_t row = rows.stride;  // floats between component rows
    const float* m = rows.mean;
    const float* cv = rows.cov;
    const float* wf = rows.wheel;
    State<T> x;
    for (int k = 0; k < kStateSize; ++k) x[k] = Load<T>(m + k * row, valid);
    const T zero = math::constant(x[0], 0.0);
    const RzrCostOptions& o = d.options;
    StepResult<T> s;
    // Force (mean): the largest magnitude over the wheels of each kind; NaN carried explicitly
    // (max() may drop it).
    std::array<T, 3> largest = {zero, zero, zero};
    T nan_guard = zero;
    for (int kind = 0; kind < 3; ++kind)
      for (int w = 0; w < kWheelCount; ++w) {
        const T v = Load<T>(wf + (kind * 4 + w) * row, valid);
        largest[kind] = math::max(largest[kind], math::abs(v));
        nan_guard = nan_guard + (v - v);
      }
    s.force = d.terms.force_up(largest[0]) + d.terms.force_front(largest[1]) + d.terms.force_side(largest[2]) + nan_guard;
    // Accel (mean) over the step that led to t.
    const T vx_prev = Load<T>(rows.mean_prev + kVx * row, valid);
    const T a = (x[kVx] - vx_prev) * math::constant(x[0], 1.0 / d.dt);
    s.accel = d.terms.accelerate(math::max(a, zero)) + d.terms.decelerate(math::max(-a, zero)) + (a - a);
    // Sigma points over x~ in the paper's order (p_x, p_y, yaw, v_x: the identity order here).
    const belief::Vec<T, 4> mean4 = {x[kPx], x[kPy], x[kYaw], x[kVx]};
    belief::SquareMat<T, 4> P;
    for (int i = 0; i < 4; ++i)
      for (int j = i; j < 4; ++j) P[i][j] = P[j][i] = Load<T>(cv + belief::PackedIndex<4>(i, j) * row, valid);
    const belief::SigmaPointResult<T, 4> pts = belief::ComputeSigmaPoints<T, 4>(mean4, P, o.sigma_points);
    const Shared<T> shared = Share(x);
    // Mean-only costing (unscented: false) evaluates point 0 and gives it to every point.
    const int points = o.unscented ? kSigma : 1;
    // cos and sin of every point's yaw by angle addition: the points are psi +- d_j (j = 0..3), so
    // one sincos of psi and one of each d_j (5 instead of 9 of each; d_3 is 0 for the
    // lower-triangular factor, but it is computed as the others).
    std::array<T, kSigma> cyaw, syaw;
    const auto [s0, c0] = math::sincos(mean4[2]);
    cyaw[belief::kSigmaMeanIndex] = c0;
    syaw[belief::kSigmaMeanIndex] = s0;
    if (o.unscented) {
      for (std::size_t j = 0; j < 4; ++j) {
        const std::size_t plus = belief::SigmaPlusIndex<4>(j), minus = belief::SigmaMinusIndex<4>(j);
        const auto [sd, cd] = math::sincos(pts.points[plus][2] - mean4[2]);
        cyaw[plus] = c0 * cd - s0 * sd;
        syaw[plus] = s0 * cd + c0 * sd;
        cyaw[minus] = c0 * cd + s0 * sd;
        syaw[minus] = s0 * cd - c0 * sd;
      }
    }
    std::array<PointFields<T>, kSigma> fields;
    for (int i = 0; i < points; ++i) fields[i] = Fetch(shared, pts.points[i][0], pts.points[i][1], cyaw[i], syaw[i]);
    for (int i = 0; i < points; ++i) {
      const auto& q = pts.points[i];
      const PointTerms<T> terms = Point(shared, fields[i], q[0], q[1], cyaw[i], syaw[i], q[3]);
      s.sigma[i] = terms.Sum();
      if (i == 0) s.mean_lethal = terms.lethal;
      if constexpr (kKeepPoints) s.points[i] = terms;
    }
    if (!o.unscented) {
      for (int i = 1; i < kSigma; ++i) s.sigma[i] = s.sigma[0];
      if constexpr (kKeepPoints)
        for (int i = 1; i < kSigma; ++i) s.points[i] = s.points[0];
    }
    // NaN in a state the points do not carry (v_y, roll, ...) reaches every point through the
    // shared terms; NaN in the mean or P reaches them through the points. P's NaN reaches the
    // mean-only cost through the guard below.
    std::array<T, kSigma> scratch;
    s.risk = o.unscented ? belief::EvaluateRisk<T>(std::span<const T>(s.sigma), o.risk, std::span<T>(scratch))
                         : s.sigma[0] + (P[0][0] + P[1][1] + P[2][2] + P[3][3]) * zero;
    s.distance = math::sqrt(x[kVx] * x[kVx] + x[kVy] * x[kVy]) * math::constant(x[0], d.dt);
    s.total = s.force + s.accel + s.distance * s.risk;
    s.mean_lethal = math::logical_and<T>(s.mean_lethal, math::less(math::constant(x[0], 0.1), math::abs(x[kVx])));
    return s;
  }

};

/// Consecutive steps of one block in a layout with constant strides: the state t_begin - 1 (and
/// its P) at `mean` (`cov`), the wheel forces of the step t_begin - 1 -> t_begin at `wheel`, each
/// next step `*_step` floats on, rows `row` floats apart. The written rollout (a tile of
/// runtime::RolloutResult) and the sink's staging ([slot][component][W]) both are.
struct StepSpan {
  const float *mean, *cov, *wheel;
  std::size_t mean_step, cov_step, wheel_step, row;
};

/// l_t of steps t_begin..t_end added to `sum` and the lethal-mean flags or-ed into `hit`. The one
/// body through which both the written path (BlockCosts, a step a call) and the fused one
/// (ChunkCosts, a chunk a call) cost a step, never inlined into either: their costs then agree bit
/// for bit whatever inlining and FMA contraction would have made of the step in each caller.
template <class Arch>
[[gnu::noinline]] void SumSteps(const Kernel& k, const StepSpan& v, int t_begin, int t_end, int valid,
                                xsimd::batch<float, Arch>* sum, xsimd::batch_bool<float, Arch>* hit) {
  using B = xsimd::batch<float, Arch>;
  B acc = *sum;
  auto flags = *hit;
  for (int t = t_begin; t <= t_end; ++t) {
    const std::size_t slot = static_cast<std::size_t>(t - t_begin + 1);  // the state t; slot - 1 is t - 1
    const Kernel::StepRows rows{v.mean + slot * v.mean_step, v.mean + (slot - 1) * v.mean_step, v.cov + slot * v.cov_step,
                                v.wheel + (slot - 1) * v.wheel_step, v.row};
    const Kernel::StepResult<B> s = k.Step<B, false>(rows, valid);
    acc += s.total;
    flags = flags || s.mean_lethal;
  }
  *sum = acc;
  *hit = flags;
}

/// Most samples one BlockCosts call takes (its per-block accumulators live on the stack).
inline constexpr int kMaxBlockSamples = 256;

/// Kernel over blocks of one register of samples (a partial block repeats its last sample), at
/// most kMaxBlockSamples samples, each block over the whole horizon in one sequential pass over
/// its tile of the result.
template <class Arch>
void BlockCosts(const CostMapData& d, const runtime::RolloutResult<float>& traj, int n_begin, int n_end, float* costs) {
  using B = xsimd::batch<float, Arch>;
  using M = xsimd::batch_bool<float, Arch>;
  constexpr int W = static_cast<int>(B::size);
  constexpr int kMaxBlocks = kMaxBlockSamples / W;
  const Kernel k{d};
  const int blocks = (n_end - n_begin + W - 1) / W;
  std::array<B, kMaxBlocks> sum;
  std::array<M, kMaxBlocks> crashed;
  for (int b = 0; b < blocks; ++b) {
    sum[b] = B(0.0f);
    crashed[b] = M(false);
  }
  // A tile of the result holds every step of its samples at constant strides: one span per block
  // covers the whole horizon, read front to back.
  using R = runtime::RolloutResult<float>;
  static_assert(R::kTile % W == 0, "a block must lie in one tile of the result");
  for (int b = 0; b < blocks; ++b) {
    const int n0 = n_begin + b * W;
    const StepSpan span{traj.MeanAt(0, n0), traj.CovAt(0, n0), traj.WheelForceAt(0, n0),
                        R::kMeanStep, R::kCovStep, R::kWheelStep, R::kRow};
    SumSteps<Arch>(k, span, 1, traj.horizon, std::min(W, n_end - n0), &sum[b], &crashed[b]);
  }
  alignas(64) float lane[W];
  for (int b = 0; b < blocks; ++b) {
    const int n0 = n_begin + b * W;
    B total = sum[b];
    if (d.options.mean_lethal_is_infinite) total = xsimd::select(crashed[b], B(kInf), total);
    total.store_aligned(lane);
    for (int l = 0; l < std::min(W, n_end - n0); ++l) costs[n0 + l] = lane[l];
  }
}

/// ChunkCostFn: the steps of one rollout block, straight from the sink's staging. The caller
/// (RzrCost's sink) passes only blocks of this width with wheel forces and 1..W valid lanes.
template <class Arch>
void ChunkCosts(const CostMapData& d, const runtime::BlockSteps& b, float* sums, uint8_t* crashed) {
  using B = xsimd::batch<float, Arch>;
  using M = xsimd::batch_bool<float, Arch>;
  constexpr int W = static_cast<int>(B::size);
  const Kernel k{d};
  alignas(64) float lane[W];
  alignas(64) float flag[W];
  for (int l = 0; l < W; ++l) {
    lane[l] = l < b.valid ? sums[l] : 0.0f;
    flag[l] = l < b.valid && crashed[l] != 0 ? 1.0f : 0.0f;
  }
  B sum = B::load_aligned(lane);
  M hit = B::load_aligned(flag) != B(0.0f);
  const std::size_t w = static_cast<std::size_t>(W);
  const StepSpan span{b.mean, b.cov, b.wheel_forces, 16 * w, 10 * w, 12 * w, w};
  SumSteps<Arch>(k, span, b.t_begin, b.t_end, W, &sum, &hit);
  sum.store_aligned(lane);
  xsimd::select(hit, B(1.0f), B(0.0f)).store_aligned(flag);
  for (int l = 0; l < b.valid; ++l) {
    sums[l] = lane[l];
    crashed[l] = flag[l] != 0.0f ? 1 : 0;
  }
}

}  // namespace
}  // namespace beliefdrive::control::detail
