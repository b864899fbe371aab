// A kinematic bicycle and a simple map cost: the second instance of the generic controller
// (mppi.h), for users who want MPPI on their own robot without a learned model, and the fast
// reference for the controller's overhead.
//
// Dynamics (the RZR's controls, so both instances share the sampling setup): controls
// (throttle [0,1], brake [0,1], steering command [-1,1]), explicit Euler with dt:
//     a     = max_accel throttle - drag v                       [m/s^2]
//     v+    = v + a dt, then braking moves v towards 0 by max_decel brake dt (never past it),
//             clamped to [-max_speed, max_speed]
//     yaw+  = yaw + v tan(max_steer steer) / wheel_base dt
//     x+    = x + v cos(yaw) dt,  y+ = y + v sin(yaw) dt
// Trajectory layout: states [T+1][4][N] (BicycleState order x, y, yaw, v; sample minor).
#pragma once

#include <array>
#include <cmath>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "beliefdrive/runtime/belief_model.h"
#include "beliefdrive/terrain/grid_map.h"

namespace beliefdrive::control {

struct BicycleParams {
  double wheel_base = 2.981;  ///< [m]
  double max_accel = 3.0;     ///< at throttle 1 [m/s^2]
  double max_decel = 8.0;     ///< at brake 1 [m/s^2]
  double drag = 0.05;         ///< [1/s]
  double max_steer = 0.55;    ///< wheel angle at |steer| = 1 [rad]
  double max_speed = 13.4;    ///< [m/s]
  double dt = 0.02;           ///< [s]
  bool IsValid(std::string* error) const;
};

enum BicycleIndex : int { kBx = 0, kBy, kByaw, kBv, kBicycleStateSize };

struct BicycleState {
  std::array<double, kBicycleStateSize> x{};  ///< x [m], y [m], yaw [rad], v [m/s]
};

struct BicycleTrajectory {
  int samples = 0, horizon = 0;
  std::vector<float> states;  ///< [T+1][4][N]
  float At(int t, int k, int n) const {
    return states[(static_cast<std::size_t>(t) * kBicycleStateSize + k) * static_cast<std::size_t>(samples) + n];
  }
};

class MapGoalCost;

class BicycleDynamics {
 public:
  using State = BicycleState;
  using Trajectory = BicycleTrajectory;
  static constexpr int kControls = 3;

  /// @throws std::invalid_argument for invalid params or threads < 1.
  /// `isa` picks the per-ISA rollout kernels (kAuto: the widest this CPU runs).
  /// @throws std::invalid_argument for invalid params, threads < 1 or an ISA this CPU cannot run.
  explicit BicycleDynamics(BicycleParams params = {}, int threads = 1, runtime::Isa isa = runtime::Isa::kAuto);
  ~BicycleDynamics();

  double dt() const { return params_.dt; }
  const BicycleParams& params() const { return params_; }
  bool Valid(const State& x) const;
  /// controls [N][T][3]; non-finite controls propagate as NaN into that sample.
  void Rollout(const State& x0, std::span<const float> controls, int N, int T, Trajectory* out);
  /// The costs cost.Evaluate gives on Rollout's trajectory, to the bit, from the rollout's
  /// registers (MppiOptions::fused): no state is written; `out` only gets N and T.
  void RolloutAndCost(const State& x0, std::span<const float> controls, int N, int T, MapGoalCost& cost,
                      std::span<float> costs, Trajectory* out);

 private:
  struct Impl;
  BicycleParams params_;
  std::unique_ptr<Impl> impl_;
};

/// The simple cost: per step  w_speed (v - v_target)^2 + w_steer steer^2 + lethal_cost where the
/// `lethal` layer is > 0 or unknown (NaN, or outside the map), and at the end w_goal times the
/// distance from the final position to the goal. A sample whose position is non-finite costs +inf.
struct MapGoalCostOptions {
  Eigen::Vector2d goal{0.0, 0.0};  ///< [m] map frame
  double target_speed = 5.0;       ///< [m/s]
  double speed_weight = 1.0;
  double steer_weight = 0.1;
  double lethal_cost = 1000.0;     ///< per step in a lethal or unknown cell
  double goal_weight = 10.0;       ///< per metre of final distance
  bool IsValid(std::string* error) const;
};

class MapGoalCost {
 public:
  /// @param map must outlive the cost; needs a `lethal` layer.
  /// @throws std::invalid_argument for invalid options or a missing layer.
  MapGoalCost(const terrain::GridMap& map, MapGoalCostOptions options, int threads = 1,
              runtime::Isa isa = runtime::Isa::kAuto);
  ~MapGoalCost();
  void set_goal(const Eigen::Vector2d& goal) { options_.goal = goal; }
  void Evaluate(const BicycleState& x0, const BicycleTrajectory& traj, std::span<const float> controls,
                std::span<float> costs);

 private:
  friend class BicycleDynamics;  // RolloutAndCost reads the options and the map view
  struct Impl;
  MapGoalCostOptions options_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace beliefdrive::control
