// Model Predictive Path Integral control (paper section "Control Architecture"; Williams et al.
// 2017, Colored MPPI of Vlahov et al. 2023) over a dynamics concept and a cost concept, with the
// small planner interface of mujoco_mpc: SetState, Optimize, Action, Nominal.
//
// One iteration:
//   1. sampling:  N control sequences V_n [T][U] around the nominal (sampling.h; sample 0 is the
//                 nominal itself, a fraction are zero-mean);
//   2. rollout:   the dynamics propagate every sample from the current state;
//   3. costing:   the cost gives S_n per sample (non-finite: the sample is invalid);
//   4. update:    w_n = exp(-(S_n - min S) / lambda) / eta (DESIGN.md 4: the paper's sign is a typo;
//                 subtracting the minimum is the baseline that keeps exp() in range), invalid
//                 samples weigh 0, u*_t = sum_n w_n v~_{n,t}, optionally Savitzky-Golay smoothed
//                 along t (smoothing.h), then clamped to the control limits. v~ is the sample
//                 before the limits (the rollout sees the clamped one): averaging clamped samples
//                 is biased at a limit (a nominal brake of 0 with noise clamped to [0, 1] averages
//                 to a positive brake however the weights fall), averaging the unclamped ones is not.
// Status: free energy F = min S - lambda log(mean_n exp(-(S_n - min S) / lambda)), effective sample
// size 1 / sum w_n^2, the min and mean of the valid costs, and the time of each phase.
//
// Warm start: SetState(x, t) shifts the nominal by round((t - t_prev) / dt) steps (the tail
// repeats the last control), so the plan made at t_prev continues where the vehicle now is.
//
// Safety (DESIGN.md 2.5): a non-finite state, no valid sample in the last iteration, or a
// non-finite action makes Optimize() return a safe stop: the action is options.safe_stop_action,
// whose NaN entries hold the previously commanded value (default: no throttle, full brake,
// steering held); the nominal is reset so the next call starts clean. The action is never NaN.
//
// The concepts (both are satisfied by BicycleDynamics/MapGoalCost, bicycle.h, and by
// BeliefRzrDynamics/RzrCost, rzr.h):
//
//   Dynamics D:
//     typename D::State, typename D::Trajectory;
//     static constexpr int kControls;                       // U
//     double dt() const;                                    // [s] control step
//     bool Valid(const State&) const;                       // finite, usable
//     void Rollout(const State&, std::span<const float> controls /* [N][T][U] */, int N, int T,
//                  Trajectory*);
//   CostFunction C for D:
//     void Evaluate(const D::State&, const D::Trajectory&, std::span<const float> controls,
//                   std::span<float> costs /* [N] */);
// Each may run its own parallel loops (TBB); the controller itself only calls them.
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <concepts>
#include <cstdint>
#include <limits>
#include <memory>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include <tbb/blocked_range.h>
#include <tbb/info.h>
#include <tbb/parallel_for.h>
#include <tbb/partitioner.h>
#include <tbb/task_arena.h>

#include "beliefdrive/control/sampling.h"
#include "beliefdrive/control/smoothing.h"

namespace beliefdrive::control {

template <class D>
concept Dynamics = requires(D& d, const D& cd, const typename D::State& x, std::span<const float> controls, int n,
                            typename D::Trajectory* traj) {
  { D::kControls } -> std::convertible_to<int>;
  { cd.dt() } -> std::convertible_to<double>;
  { cd.Valid(x) } -> std::convertible_to<bool>;
  d.Rollout(x, controls, n, n, traj);
};

template <class C, class D>
concept CostFunction = requires(C& c, const typename D::State& x, const typename D::Trajectory& traj,
                                std::span<const float> controls, std::span<float> costs) {
  c.Evaluate(x, traj, controls, costs);
};

/// Dynamics that can evaluate cost C while they roll out: costs equal to C::Evaluate's on the
/// written trajectory, without writing it (BeliefRzrDynamics with RzrCost, BicycleDynamics with
/// MapGoalCost).
template <class D, class C>
concept FusedDynamicsCost = requires(D& d, C& c, const typename D::State& x, std::span<const float> controls, int n,
                                     std::span<float> costs, typename D::Trajectory* traj) {
  d.RolloutAndCost(x, controls, n, n, c, costs, traj);
};

struct MppiOptions {
  int samples = 2048;
  int horizon = 250;       ///< steps of dt (the dynamics' dt)
  int iterations = 1;      ///< per Optimize() call
  double lambda = 1.0;     ///< temperature (> 0)
  uint64_t seed = 1;       ///< sampling stream (recorded in outputs)
  int threads = 1;         ///< for sampling and the update (dynamics and cost have their own)
  /// Where the dynamics and the cost can run fused (FusedDynamicsCost: both shipped pairs), cost
  /// each step while the rollout produces it instead of writing every step and reading it back;
  /// the costs are the same bit for bit, but SampleTrajectories() then holds no steps.
  bool fused = true;
  SamplingOptions sampling;
  SmoothingOptions smoothing;
  std::vector<double> initial_control = {0.0, 0.0, 0.0};  ///< the nominal before any plan [U]
  /// The safe-stop command [U]; NaN entries hold the last commanded value.
  std::vector<double> safe_stop_action = {0.0, 1.0, std::numeric_limits<double>::quiet_NaN()};

  /// False with a reason naming the field unless samples >= 1, horizon >= 2, iterations >= 1,
  /// lambda finite and > 0, threads >= 1, the sampling and smoothing options are valid, and
  /// initial_control / safe_stop_action have one entry per control (initial finite).
  bool IsValid(std::string* error) const;
};

struct MppiStatus {
  bool safe_stop = false;
  std::string_view reason;        ///< why a safe stop ("" when none)
  double free_energy = 0.0;
  double effective_sample_size = 0.0;
  double min_cost = 0.0, mean_cost = 0.0;  ///< over the valid samples of the last iteration
  int valid_samples = 0;
  int iterations = 0;
  // Time of each phase over the call's iterations [ms]. Fused (MppiOptions::fused), rollout_ms
  // holds the rollout and the whole cost together, and cost_ms is 0.
  double sampling_ms = 0.0, rollout_ms = 0.0, cost_ms = 0.0, update_ms = 0.0, total_ms = 0.0;
  bool fused = false;  ///< the last iteration ran fused
};

namespace mppi_detail {
/// Weights from costs (file comment), in place into `weights`; returns {min, mean, free energy,
/// ESS, valid}. Shared by every instance (mppi.cc).
struct WeightSummary {
  double min_cost, mean_cost, free_energy, effective_sample_size;
  int valid;
};
WeightSummary ComputeWeights(std::span<const float> costs, double lambda, std::span<double> weights);
}  // namespace mppi_detail

template <Dynamics D, CostFunction<D> C>
class Mppi {
 public:
  using State = typename D::State;
  using Trajectory = typename D::Trajectory;
  static constexpr int kU = D::kControls;

  /// @throws std::invalid_argument with IsValid's message, or if the sampling options' control
  ///         count is not D::kControls.
  Mppi(D* dynamics, C* cost, MppiOptions options)
      : dynamics_(dynamics), cost_(cost), options_(std::move(options)), sampler_(CheckOptions(options_).sampling),
        smoother_(options_.smoothing) {
    Reset();
    last_action_.assign(options_.initial_control.begin(), options_.initial_control.end());
    const std::size_t N = static_cast<std::size_t>(options_.samples), T = static_cast<std::size_t>(options_.horizon);
    controls_.resize(N * T * kU);
    unclamped_.resize(N * T * kU);
    costs_.resize(N);
    weights_.resize(N);
    update_.resize(T * kU);
    partials_.resize((N + kUpdateBlock - 1) / kUpdateBlock * T * kU);
    action_ = last_action_;
  }

  const MppiOptions& options() const { return options_; }
  D& dynamics() { return *dynamics_; }
  C& cost() { return *cost_; }

  /// Forgets the plan: the nominal becomes initial_control at every step.
  void Reset() {
    nominal_.resize(static_cast<std::size_t>(options_.horizon) * kU);
    for (int t = 0; t < options_.horizon; ++t)
      for (int k = 0; k < kU; ++k) nominal_[static_cast<std::size_t>(t) * kU + k] = static_cast<float>(options_.initial_control[k]);
    has_time_ = false;
  }

  /// The current state at time `time_s` [s]; shifts the warm start by the elapsed steps.
  void SetState(const State& x, double time_s) {
    state_ = x;
    if (has_time_ && std::isfinite(time_s)) {
      const long steps = std::lround((time_s - time_s_) / dynamics_->dt());
      if (steps > 0) Shift(static_cast<int>(std::min<long>(steps, options_.horizon)));
    }
    if (std::isfinite(time_s)) {
      time_s_ = time_s;
      has_time_ = true;
    }
  }

  /// options.iterations MPPI iterations from the state of SetState. Never throws for bad data (a
  /// NaN state, map or model output gives a safe stop); sizes are fixed at construction.
  const MppiStatus& Optimize() {
    using Clock = std::chrono::steady_clock;
    auto ms = [](Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); };
    status_ = {};
    const auto start = Clock::now();
    if (!dynamics_->Valid(state_)) return SafeStop("non-finite or invalid state", start);
    const int N = options_.samples, T = options_.horizon;
    for (int it = 0; it < options_.iterations; ++it) {
      const auto t0 = Clock::now();
      sampler_.Sample(nominal_, N, T, options_.seed, iteration_++, controls_, options_.threads, unclamped_, primitives_active_);
      const auto t1 = Clock::now();
      bool fused = false;
      if constexpr (FusedDynamicsCost<D, C>) {
        fused = options_.fused;
        if (fused) dynamics_->RolloutAndCost(state_, controls_, N, T, *cost_, costs_, &trajectory_);
      }
      if (!fused) dynamics_->Rollout(state_, controls_, N, T, &trajectory_);
      const auto t2 = Clock::now();
      if (!fused) cost_->Evaluate(state_, trajectory_, controls_, costs_);
      const auto t3 = Clock::now();
      status_.fused = fused;
      const mppi_detail::WeightSummary w = mppi_detail::ComputeWeights(costs_, options_.lambda, weights_);
      status_.min_cost = w.min_cost;
      status_.mean_cost = w.mean_cost;
      status_.free_energy = w.free_energy;
      status_.effective_sample_size = w.effective_sample_size;
      status_.valid_samples = w.valid;
      status_.iterations = it + 1;
      if (w.valid == 0) {
        status_.sampling_ms += ms(t0, t1);
        status_.rollout_ms += ms(t1, t2);
        status_.cost_ms += ms(t2, t3);
        return SafeStop("every sample is lethal or invalid", start);
      }
      UpdateNominal();
      const auto t4 = Clock::now();
      status_.sampling_ms += ms(t0, t1);
      status_.rollout_ms += ms(t1, t2);
      status_.cost_ms += ms(t2, t3);
      status_.update_ms += ms(t3, t4);
    }
    for (int k = 0; k < kU; ++k)
      if (!std::isfinite(nominal_[k])) return SafeStop("non-finite action", start);
    action_.assign(nominal_.begin(), nominal_.begin() + kU);
    last_action_ = action_;
    status_.total_ms = ms(start, Clock::now());
    return status_;
  }

  /// The command to apply now [U] (the first step of the nominal, or the safe stop).
  std::span<const float> Action() const { return action_; }
  /// The plan [T][U].
  std::span<const float> Nominal() const { return nominal_; }
  const MppiStatus& status() const { return status_; }
  /// The last iteration's samples [N][T][U], their rollouts, costs and weights.
  std::span<const float> SampleControls() const { return controls_; }
  /// (Fused iterations keep no steps: then only the trajectory's sizes are set.)
  const Trajectory& SampleTrajectories() const { return trajectory_; }
  std::span<const float> SampleCosts() const { return costs_; }
  std::span<const double> Weights() const { return weights_; }
  /// Rolls the nominal out alone (one sample) and returns its trajectory.
  const Trajectory& NominalTrajectory() {
    dynamics_->Rollout(state_, nominal_, 1, options_.horizon, &nominal_trajectory_);
    return nominal_trajectory_;
  }
  /// Whether the sampling primitives are drawn (SamplingOptions::primitives; on by default): a
  /// caller that knows the speed turns them off while moving (primitive_below_speed).
  void set_primitives_active(bool on) { primitives_active_ = on; }
  bool primitives_active() const { return primitives_active_; }
  /// Iterations run so far (the sampling stream's iteration counter).
  uint64_t iteration_count() const { return iteration_; }

 private:
  static const MppiOptions& CheckOptions(const MppiOptions& o) {
    std::string error;
    if (!o.IsValid(&error)) throw std::invalid_argument(error);
    if (o.sampling.controls() != kU || static_cast<int>(o.initial_control.size()) != kU)
      throw std::invalid_argument("sampling: the dynamics have " + std::to_string(kU) + " controls");
    return o;
  }

  void Shift(int steps) {
    const int T = options_.horizon;
    for (int t = 0; t < T; ++t) {
      const int src = std::min(t + steps, T - 1);
      for (int k = 0; k < kU; ++k) nominal_[static_cast<std::size_t>(t) * kU + k] = nominal_[static_cast<std::size_t>(src) * kU + k];
    }
  }

  void UpdateNominal() {
    const int N = options_.samples, T = options_.horizon;
    const std::size_t stride = static_cast<std::size_t>(T) * kU;
    // u*_i = sum_n w_n v~_{n,i}. Blocks of kUpdateBlock samples (fixed, whatever the thread count)
    // each sum their samples in order n into their own partial [T][U], reading whole sample rows
    // front to back; the partials are then added in block order. So the threads change no bit.
    const int blocks = (N + kUpdateBlock - 1) / kUpdateBlock;  // partials_ holds them (constructor)
    auto block_sum = [&](int b) {
      double* u = partials_.data() + static_cast<std::size_t>(b) * stride;
      std::fill(u, u + stride, 0.0);
      for (int n = b * kUpdateBlock; n < std::min(N, (b + 1) * kUpdateBlock); ++n) {
        const double w = weights_[static_cast<std::size_t>(n)];
        if (w == 0.0) continue;
        const float* v = unclamped_.data() + static_cast<std::size_t>(n) * stride;
        for (std::size_t i = 0; i < stride; ++i) u[i] += w * static_cast<double>(v[i]);
      }
    };
    const int threads = std::min(options_.threads, tbb::info::default_concurrency());
    if (threads <= 1 || blocks == 1) {
      for (int b = 0; b < blocks; ++b) block_sum(b);
    } else {
      if (!update_arena_) update_arena_ = std::make_unique<tbb::task_arena>(threads);
      update_arena_->execute([&] {
        tbb::parallel_for(tbb::blocked_range<int>(0, blocks), [&](const tbb::blocked_range<int>& r) {
          for (int b = r.begin(); b != r.end(); ++b) block_sum(b);
        });
      });
    }
    std::copy(partials_.begin(), partials_.begin() + static_cast<std::ptrdiff_t>(stride), update_.begin());
    for (int b = 1; b < blocks; ++b) {
      const double* u = partials_.data() + static_cast<std::size_t>(b) * stride;
      for (std::size_t i = 0; i < stride; ++i) update_[i] += u[i];
    }
    smoother_.Apply(update_, T, kU);
    const SamplingOptions& s = options_.sampling;
    for (int t = 0; t < T; ++t)
      for (int k = 0; k < kU; ++k) {
        const std::size_t i = static_cast<std::size_t>(t) * kU + k;
        nominal_[i] = static_cast<float>(std::clamp(update_[i], s.u_min[k], s.u_max[k]));
      }
  }

  const MppiStatus& SafeStop(std::string_view reason, std::chrono::steady_clock::time_point start) {
    action_.resize(kU);
    for (int k = 0; k < kU; ++k) {
      const double v = options_.safe_stop_action[k];
      const float held = std::isfinite(last_action_[k]) ? last_action_[k] : static_cast<float>(options_.initial_control[k]);
      action_[k] = std::isnan(v) ? held : static_cast<float>(v);
    }
    last_action_ = action_;
    Reset();
    status_.safe_stop = true;
    status_.reason = reason;
    status_.total_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    return status_;
  }

  D* dynamics_;
  C* cost_;
  MppiOptions options_;
  ControlSampler sampler_;
  SavitzkyGolay smoother_;
  std::unique_ptr<tbb::task_arena> update_arena_;  ///< the update's threads (made on first use)
  State state_{};
  double time_s_ = 0.0;
  bool has_time_ = false;
  uint64_t iteration_ = 0;
  bool primitives_active_ = true;
  std::vector<float> nominal_, controls_, unclamped_, costs_, action_, last_action_;
  std::vector<double> weights_, update_;
  std::vector<double> partials_;  ///< the update's per-block sums [blocks][T][U]
  /// Samples per block of the update's sum (UpdateNominal).
  static constexpr int kUpdateBlock = 256;
  Trajectory trajectory_{}, nominal_trajectory_{};
  MppiStatus status_;
};

}  // namespace beliefdrive::control
