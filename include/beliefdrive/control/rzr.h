// The belief RZR instance of the controller (mppi.h): the learned belief model through the
// batched runtime as the dynamics, and the paper's cost function (section "Cost Function Design")
// evaluated on unscented-transform sigma points with a per-step risk measure.
//
// Running cost of step t (states t = 1..T of the rollout; F and the acceleration of the step that
// led there):
//     l_t = Force(mean) + Accel(mean) + d_t * Risk_i[ Body_i + Wheel_i + Speed_i + Rollover_i + Slip_i
//                                                  + Centering_i + Heading_i ]
//     d_t = sqrt(v_x^2 + v_y^2) dt        (mean body velocities; eq. distance_scaling)
// with i over the 2N + 1 = 9 sigma points of x~ = (p_x, p_y, yaw, v_x) (belief/sigma_points.h, the
// Cholesky in the paper's order p_x, p_y, yaw, v_x, scaled by sigma_point_scale; a non-PD P gives
// zero spread), the other 12 states from the mean, and Risk one of belief::RiskMeasure (CVaR by
// default). The terminal cost is Phi = cost_to_go_weight * min_t CostToGo(mean p_t), the best time
// point at which the trajectory joins the lattice (cost_to_go.h), over t = 0, k, 2k, ... and T
// (k = terminal_stride; 0.1 s by default, about the lattice spacing at speed), plus
// cost_to_go_weight * goal_time_weight * the time before the mean reaches the final goal.
//
// Terms, each a CostTerm (value v -> 0 below min, weight * ((v - min) / (max - min))^k between,
// k = 2 for quadratic terms (slip, roll/pitch speed limits, forces, speed) and 1 otherwise, and
// weight + above_max at or above max):
//   Force      max over the wheels of |F_w,u|, |F_w,f|, |F_w,s| (runtime wheel_forces; mean only)
//   Accel      dv_x/dt of the mean: `accelerate` on its positive part, `decelerate` on its negative
//   Body       `lethal_cost` in a lethal (> 0) or unknown cell at the body centre, else `body_risk`
//              on the risk layer; times the speed scale max(|v|, speed_scale_floor) (|v| of the point)
//   Wheel      the same at each wheel's query point (front of the wheel, full 6-DOF pose), summed
//   Speed      `speed` on the excess v_x - v_lim (> 0), with negative v_x counted
//              negative_speed_factor times beyond the reverse allowance a (0 unless a stall
//              recovery is on, recovery.h): excess = max(v_x - v_lim, 0) + f max(-v_x - a, 0); v_lim is
//              the minimum of the map's max_speed over the wheels and the roll and pitch limits
//              (linear in |roll| from 0.15 to 0.3 rad: 6 -> 2 m/s; uphill pitch 0.3 -> 0.8 rad:
//              8 -> 4 m/s; downhill 0.2 -> 0.4 rad: 4 -> 2 m/s; no limit below a ramp's start,
//              its end speed beyond its end)
//   Rollover   `rollover` on 1 - vehicle::Rollover (0 level at rest, 1 at the tip-over point)
//   Slip       `slip` on min(|atan(v_y / (|v_x| + eps))|, |v_y|)
//   Centering  `road_centering` on the trail layer at the body (0 at the centre line; optional)
//   Heading    `trail_heading` on 1 - cos(yaw - h), h the trail heading (layer user.trail_heading,
//              undirected) or h + pi, whichever lies within 90 degrees of the direction to the
//              goal; only where the trail layer is > 0 (optional)
// Pitch sign: positive pitch lowers the front (vehicle/model.h), so uphill is pitch < 0.
//
// Lethal: unknown space is lethal (the paper). A trajectory whose mean (sigma point 0) has its
// body or a wheel in a lethal or unknown cell while moving (|v_x| > 0.1 m/s) costs +infinity when
// mean_lethal_is_infinite (the default): it crashes for certain, and when every sample does, the
// controller stops safely. Any NaN state, covariance or force of a sample makes its cost +infinity.
#pragma once

#include <algorithm>
#include <limits>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "beliefdrive/belief/risk.h"
#include "beliefdrive/belief/sigma_points.h"
#include "beliefdrive/control/cost_to_go.h"
#include "beliefdrive/math/scalar.h"
#include "beliefdrive/runtime/belief_model.h"
#include "beliefdrive/terrain/grid_map.h"
#include "beliefdrive/vehicle/jacobians.h"

namespace beliefdrive::control {

/// A thresholded penalty (file comment).
struct CostTerm {
  double weight = 0.0;
  double min = 0.0;
  double max = 1.0;
  bool quadratic = false;
  double above_max = 0.0;  ///< added to weight at or above max

  /// The penalty of value v (templated for the SIMD cost kernel; NaN gives NaN).
  template <class T>
  T operator()(const T& v) const;
  /// False with a reason naming `name` unless weight, above_max >= 0, min < max, all finite.
  bool IsValid(const std::string& name, std::string* error) const;
};

template <class T>
T CostTerm::operator()(const T& v) const {
  const T zero = math::constant(v, 0.0);
  T s = math::max(v - math::constant(v, min), zero) / math::constant(v, max - min);
  if (quadratic) s = s * s;
  const T penalty = math::select(math::less(v, math::constant(v, max)), math::constant(v, weight) * s,
                                 math::constant(v, weight + above_max));
  return penalty + (v - v);  // NaN (and inf) values stay NaN: the sample becomes invalid
}

/// Linear speed limit between two points: speed_start at angle_start, speed_end at angle_end [rad,
/// m/s]; no limit below angle_start, speed_end beyond angle_end.
struct SpeedRamp {
  double angle_start, angle_end, speed_start, speed_end;
  /// The limit at `angle` [rad] in F's precision: +inf below angle_start. The one formula of the
  /// cost kernel (float) and of the closed loop's safety accounting (double, SafetySpeedLimit).
  template <class F>
  F LimitAt(F angle) const {
    const F a0 = static_cast<F>(angle_start), a1 = static_cast<F>(angle_end);
    if (angle < a0) return std::numeric_limits<F>::infinity();
    const F f = std::min((angle - a0) / (a1 - a0), F(1));
    return static_cast<F>(speed_start) + f * static_cast<F>(speed_end - speed_start);
  }
};

/// The older stack's speed heuristics (the closed-loop baseline (a), docs/closed-loop.md): a speed
/// limit from the distance to the nearest hazard and from the density of hazards nearby, applied to
/// the perceived map's max_speed when the map is set. A hazard is a known lethal cell or one with
/// risk >= risk_threshold; unknown space is not (the cost treats it as lethal already).
///   v_dist(d)    = near_speed at d <= near_m, rising linearly to far_speed at far_m, no limit beyond
///   v_density(f) = no limit at f <= density_low, falling linearly to dense_speed at density_high
/// with d the exact Euclidean distance to the nearest hazard cell centre [m] and f the fraction
/// of hazard cells in the (2 R + 1)-cell square around the cell, R = density_radius_m / resolution.
struct HazardSpeedRules {
  bool enabled = false;
  double risk_threshold = 0.5;
  double near_m = 2.0, far_m = 10.0;           ///< [m]
  double near_speed = 2.5, far_speed = 10.0;   ///< [m/s]
  double density_radius_m = 8.0;               ///< [m]
  double density_low = 0.02, density_high = 0.15;
  double dense_speed = 4.0;                    ///< [m/s]
  bool IsValid(std::string* error) const;      ///< names the field (cost.hazard_speed_rules.near_m, ...)
};

/// min(max_speed, v_dist, v_density) in place (HazardSpeedRules). `lethal` and `risk` (may be
/// null) are the map's layers (NaN: unknown), `max_speed` the same size; resolution [m].
void ApplyHazardSpeedRules(const HazardSpeedRules& rules, const Eigen::MatrixXf& lethal, const Eigen::MatrixXf* risk,
                           double resolution, Eigen::MatrixXf* max_speed);

/// The exact squared Euclidean distance [cells^2] from each cell's centre to the nearest cell with
/// `source` true (+inf where there is none), by Felzenszwalb and Huttenlocher's transform.
Eigen::MatrixXd SquaredCellDistance(const Eigen::Matrix<bool, Eigen::Dynamic, Eigen::Dynamic>& source);

struct RzrCostOptions {
  CostTerm force_up{1.0, 6000.0, 14000.0, true, 100.0};      ///< [N]
  CostTerm force_front{1.0, 3000.0, 8000.0, true, 100.0};    ///< [N]
  CostTerm force_side{1.0, 3000.0, 8000.0, true, 100.0};     ///< [N]
  CostTerm accelerate{0.5, 2.0, 5.0, true, 10.0};            ///< [m/s^2]
  CostTerm decelerate{0.2, 4.0, 8.0, true, 10.0};            ///< [m/s^2]
  CostTerm body_risk{20.0, 0.0, 1.0, false, 0.0};            ///< risk layer [-]
  CostTerm wheel_risk{10.0, 0.0, 1.0, false, 0.0};           ///< risk layer [-]
  double lethal_cost = 1000.0;        ///< per lethal or unknown query (body or wheel), per m/s of speed scale
  /// [m] a known cell whose centre lies within this distance of a lethal cell's centre is lethal
  /// too, for the body and wheel queries (an inflated costmap; the lattice keeps the map's own
  /// lethal cells). The body and wheel points do not span the vehicle's outline: the tyres' outer
  /// edges are wheel_width / 2 beyond the wheel points. 0: the map's lethal cells only.
  double lethal_margin_m = 0.0;
  /// [m] a risk halo beyond the margin: a known cell whose centre lies d beyond the margin of a
  /// lethal cell's centre, 0 <= d < lethal_halo_m, has risk at least lethal_halo_risk * (1 - d /
  /// lethal_halo_m) for the body and wheel queries (the body_risk and wheel_risk terms, scaled by
  /// |v| and distance like all map costs: a slower close pass costs less). 0: none.
  double lethal_halo_m = 0.0;
  double lethal_halo_risk = 0.0;  ///< [-] the halo's risk at the margin's edge, in [0, 1]
  /// [m/s] a speed limit in the halo for the wheels (the map's max_speed where lower): rising
  /// linearly from lethal_halo_speed_near at the margin's edge to lethal_halo_speed_far at the
  /// halo's outer edge; none beyond. lethal_halo_speed_far 0: no limit.
  double lethal_halo_speed_near = 0.0;
  double lethal_halo_speed_far = 0.0;
  double speed_scale_floor = 1.0;     ///< [m/s] the map costs' |v| factor is at least this
  bool mean_lethal_is_infinite = true;
  CostTerm speed{5.0, 0.0, 3.0, true, 50.0};                 ///< excess speed [m/s]
  double negative_speed_factor = 5.0;
  /// [m/s] backward speed free of the speed term (a in the file comment); the loop raises it
  /// during a stall recovery (control/recovery.h).
  double reverse_allowance_mps = 0.0;
  SpeedRamp roll_limit{0.15, 0.3, 6.0, 2.0};
  SpeedRamp pitch_uphill_limit{0.3, 0.8, 8.0, 4.0};
  SpeedRamp pitch_downhill_limit{0.2, 0.4, 4.0, 2.0};
  double max_speed = 13.4;            ///< [m/s] limit where the map has no max_speed (the limiter)
  CostTerm rollover{20.0, 0.3, 0.8, false, 500.0};           ///< 1 - rollover metric [-]
  CostTerm slip{10.0, 0.05, 0.5, true, 50.0};                ///< [rad or m/s]
  double slip_epsilon = 1e-3;         ///< [m/s]
  CostTerm road_centering{0.0, 0.0, 1.0, false, 0.0};        ///< trail layer [-]
  CostTerm trail_heading{0.0, 0.0, 2.0, false, 0.0};         ///< 1 - cos(heading error) [-]
  double cost_to_go_weight = 5.0;     ///< per metre-equivalent of the lattice cost (closed-loop runs: 1 passed the goal by 3 m)
  int terminal_stride = 5;            ///< the terminal's candidate time points: every k-th step and the last
  /// [metre-equivalents of the lattice per s] charged to the terminal for the time a plan's mean
  /// spends outside the final goal's acceptance disc (SetGoal's acceptance_m; no next waypoint):
  /// Phi += w * goal_time_weight * t_arrival (the horizon if it never arrives). Without it the
  /// best time point makes arriving at 1 s as good as at 5 s, and near the final goal the plan put
  /// off arriving at every call: a sage course (seed 8404) stood 3.7 m short of its goal for 70 s
  /// (docs/control.md, "Decisions"). A plan that does not arrive pays the same as every other, so
  /// it changes nothing away from the goal. 0: off.
  double goal_time_weight = 0.0;
  CostToGoOptions cost_to_go;
  belief::SigmaPointOptions sigma_points;
  bool unscented = true;              ///< false: the distributional terms on the mean only (baseline (a))
  HazardSpeedRules hazard_speed_rules;
  belief::RiskOptions risk;           ///< CVaR at alpha = 1 (the maximum) as in the paper
  double wheel_query_ahead = 0.32;    ///< [m] along the wheel heading (the wheel radius)
  // Layers of the perceived map.
  std::string body_lethal_layer = "lethal", body_risk_layer = "risk";
  std::string wheel_lethal_layer = "lethal", wheel_risk_layer = "risk";
  std::string max_speed_layer = "max_speed", trail_layer = "trail", trail_heading_layer = "user.trail_heading";

  /// False with a reason naming the field (e.g. "cost.slip.max: must be > min") otherwise.
  bool IsValid(std::string* error) const;
};

/// The cost's safety speed limit at a roll and pitch [rad] (pitch > 0: nose down, downhill): the
/// least of the roll ramp at |roll|, the uphill ramp at -pitch and the downhill ramp at pitch [m/s];
/// +inf where no ramp applies. What the closed loop holds the true speed against.
double SafetySpeedLimit(const RzrCostOptions& options, double roll, double pitch);

/// The belief state the controller starts from: x0 and the history the init network reads.
struct BeliefRzrState {
  vehicle::State<double> x{};
  std::vector<double> history;               ///< runtime::BeliefModel::history_frames() x 22
  vehicle::Controls<double> init_control{};  ///< the control of the t0 frame
};

/// Dynamics: the learned belief model, batched (runtime::RolloutEngine), float.
class RzrCost;

class BeliefRzrDynamics {
 public:
  using State = BeliefRzrState;
  using Trajectory = runtime::RolloutResult<float>;
  static constexpr int kControls = 3;

  /// @param gains closed-loop covariance gains (A - B K E), or null for open loop. The model and
  ///        gains must outlive the dynamics.
  BeliefRzrDynamics(const runtime::BeliefModel& model, runtime::RolloutOptions options,
                    const vehicle::FeedbackGains* gains = nullptr);
  double dt() const { return model_.config().dt; }
  const runtime::BeliefModel& model() const { return model_; }
  /// The perceived terrain (elevation and normals); null: flat ground. Must outlive its use.
  void set_terrain(const runtime::TerrainView* terrain) { terrain_ = terrain; }
  void set_gains(const vehicle::FeedbackGains* gains) { gains_ = gains; }
  /// Finite x and history of the right size.
  bool Valid(const State& x) const;
  void Rollout(const State& x0, std::span<const float> controls, int N, int T, Trajectory* out) {
    Rollout(x0, controls, N, T, out, nullptr);
  }
  /// The rollout with the cost evaluated as it runs (runtime::RolloutSink; Mppi's fused path):
  /// costs[n] equal cost.Evaluate's on the written rollout, bit for bit, but no step is written to
  /// memory and read back; `out` keeps only samples, horizon and the unknown-terrain count.
  void RolloutAndCost(const State& x0, std::span<const float> controls, int N, int T, RzrCost& cost,
                      std::span<float> costs, Trajectory* out);

 private:
  void Rollout(const State& x0, std::span<const float> controls, int N, int T, Trajectory* out,
               const runtime::RolloutSink* sink);
  const runtime::BeliefModel& model_;
  runtime::RolloutEngine engine_;
  const runtime::TerrainView* terrain_ = nullptr;
  const vehicle::FeedbackGains* gains_ = nullptr;
};

/// Every term of one step of one sample, after the risk measure where the term is distributional
/// (the per-term risk is reported for inspection; the cost uses the risk of the sum).
struct RzrStepTerms {
  double force = 0.0, accel = 0.0;
  double body = 0.0, wheel = 0.0, speed = 0.0, rollover = 0.0, slip = 0.0, centering = 0.0, heading = 0.0;
  double risk = 0.0;      ///< Risk_i of the sum over the distributional terms
  double distance = 0.0;  ///< d_t [m]
  double total = 0.0;     ///< l_t
  bool mean_lethal = false;
  std::array<double, 9> sigma_costs{};  ///< the per-point sums the risk is taken over
};

/// A whole plan's cost, term by term (RzrCost::ExplainPlan): what a plan pays for, e.g. to see why
/// the controller prefers stopping (docs/closed-loop.md, plan_costs.csv).
struct RzrPlanTerms {
  double running = 0.0;   ///< sum_t l_t (exactly the running part of the cost)
  double terminal = 0.0;  ///< Phi
  double force = 0.0, accel = 0.0;  ///< sum_t of the mean terms
  /// sum_t d_t * (the term's own risk across the sigma points): shares of the distributional part;
  /// they add up to it only where one term dominates each step (the risk of a sum is not the sum
  /// of the risks).
  double body = 0.0, wheel = 0.0, speed = 0.0, rollover = 0.0, slip = 0.0, centering = 0.0, heading = 0.0;
  double distance = 0.0;      ///< sum_t d_t [m]
  int mean_lethal_steps = 0;  ///< steps whose mean is lethal while moving (the sample costs +inf)
  double total() const { return running + terminal; }
};

class RzrCost {
 public:
  /// @param geometry vehicle geometry (wheel positions, CG height, track) for the query points and
  ///        the rollover metric; usually the model's params().
  /// @param dt the model's step [s] (d_t and the acceleration).
  /// @param isa the cost kernel's instruction set (kAuto: the widest the CPU has); the same ISA
  ///        choice as the rollout's, compiled per ISA and chosen at run time.
  /// @throws std::invalid_argument (IsValid's message) for invalid options, dt <= 0, threads < 1,
  ///         or an ISA the CPU lacks.
  RzrCost(const vehicle::Params<double>& geometry, double dt, RzrCostOptions options, int threads = 1,
          runtime::Isa isa = runtime::Isa::kAuto);
  runtime::Isa isa() const { return isa_; }
  ~RzrCost();

  const RzrCostOptions& options() const { return options_; }
  /// Sets options().reverse_allowance_mps for the following evaluations (a stall recovery).
  /// @throws std::invalid_argument unless finite and >= 0.
  void set_reverse_allowance(double mps);
  /// Sets options().unscented for the following evaluations (a stall recovery costs the mean).
  void set_unscented(bool unscented);
  /// Packs the perceived map's cost layers (copied; the map need not outlive the call) and
  /// rebuilds the cost-to-go lattice when a goal is set. Missing layers: no lethal/risk/max-speed
  /// from them; a map without `lethal` and `elevation` is all unknown.
  void SetMap(const terrain::GridMap& map);
  /// The goal waypoint [m, map frame]; rebuilds the lattice (Dijkstra) on the current map. Clears
  /// the next waypoint. `acceptance_m` (> 0) is the radius within which the goal counts as reached,
  /// for goal_time_weight; 0: none (the time term off). SetNextGoal's radius replaces it.
  void SetGoal(const Eigen::Vector2d& goal, double acceptance_m = 0.0);
  /// The waypoint after the goal, so that a plan drives through the goal instead of stopping on
  /// it: a second lattice to `next`, and the terminal cost of a trajectory becomes
  ///   Phi = w * min_t ( visited_t ? C_next(p_t, psi_t) : C_goal(p_t, psi_t) + C_next(goal) ),
  /// C(p, psi) = V(p) + the lattice's heading term (CostToGo::HeadingCost; 0 unless
  /// cost_to_go.heading_weight > 0),
  /// visited_t = the mean has come within acceptance_m of the goal at some step <= t. Without it,
  /// stopping at an intermediate waypoint is the cheapest plan and the vehicle stalls there
  /// (docs/control.md, "Decisions"). Call after SetGoal.
  void SetNextGoal(const Eigen::Vector2d& next, double acceptance_m);
  const CostToGo& cost_to_go() const { return cost_to_go_; }

  /// costs[n] = sum_t l_t + Phi for every sample (+inf where invalid or lethal). Parallel over
  /// samples; results independent of the thread count. Needs a rollout with wheel forces.
  void Evaluate(const BeliefRzrState& x0, const runtime::RolloutResult<float>& traj, std::span<const float> controls,
                std::span<float> costs);
  /// The terms of step t (1..T) of sample n, computed by the same code as Evaluate (scalar lane).
  RzrStepTerms ExplainStep(const runtime::RolloutResult<float>& traj, int n, int t) const;
  /// Phi of sample n.
  double TerminalCost(const runtime::RolloutResult<float>& traj, int n) const;
  /// The fused evaluation (BeliefRzrDynamics::RolloutAndCost): BeginFused resets the per-sample
  /// accumulators of N samples over T steps and returns the sink that costs each step the rollout
  /// produces; FinishFused then writes costs[n] exactly as Evaluate would. One fused evaluation at
  /// a time per RzrCost.
  const runtime::RolloutSink& BeginFused(int N, int T);
  void FinishFused(std::span<float> costs);
  /// Every step of sample n summed (RzrPlanTerms); total() is Evaluate's cost where finite.
  RzrPlanTerms ExplainPlan(const runtime::RolloutResult<float>& traj, int n) const;

  struct Impl;

 private:
  vehicle::Params<double> geometry_;
  RzrCostOptions options_;
  CostToGo cost_to_go_;
  std::unique_ptr<terrain::GridMap> lattice_map_;  ///< the layers the lattice needs, kept for SetGoal
  std::unique_ptr<Impl> impl_;
  bool has_goal_ = false;
  Eigen::Vector2d goal_{0.0, 0.0};
  CostToGo cost_to_go_next_;
  bool has_next_ = false;
  Eigen::Vector2d next_{0.0, 0.0};
  void BuildLattices(bool goal, bool next);  ///< rebuilds the named lattices on the current map
  runtime::Isa isa_ = runtime::Isa::kSse2;
};

}  // namespace beliefdrive::control
