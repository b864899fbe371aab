# The risk-aware belief RZR controller (docs/control.md lists every field and its meaning).
# Paper: Colored MPPI, cost on unscented-transform sigma points (c = 2.0), CVaR at alpha = 1
# (the maximum sigma point) per step, closed-loop covariance gains, a slope-aware cost-to-go lattice.
dynamics: belief
mppi:
  samples: 2048
  horizon: 250          # steps of the model's dt (0.02 s): 5 s
  iterations: 1
  lambda: 1.0
  seed: 1
  threads: 2
  initial_control: [0.0, 0.0, 0.0]
  safe_stop_action: [0.0, 1.0, hold]   # throttle, brake, steering held
sampling:
  kind: colored
  std_dev: [0.3, 0.3, 0.35]            # throttle, brake, steering command
  exponent: [1.0, 1.0, 1.5]
  u_min: [0.0, 0.0, -1.0]
  u_max: [1.0, 1.0, 1.0]
  f_min: 0.0                            # 0: the lowest frequency of the horizon, 1 / (T dt)
  remove_initial_offset: false
  offset_decay: 0.9
  zero_mean_fraction: 0.1
  primitives: [[0.3, 0.0, -1.0], [0.3, 0.0, 1.0], [0.4, 0.0, -0.6], [0.4, 0.0, 0.6]]   # turns at the lock and half lock
  primitive_fraction: 0.05             # of the samples: what a U-turn from standstill needs (docs/control.md)
  primitive_below_speed: 1.0           # [m/s] only then: near the nominal is where a moving plan improves
smoothing:
  enabled: true
  window: 9
  order: 2
closed_loop:
  enabled: true
  k_speed: 2.0
  k_lateral: 0.3
  k_yaw: 1.0
recovery:                               # after a stall (control/recovery.h, docs/control.md)
  enabled: true
  window_s: 8.0                         # [s] with under min_progress_m of displacement: a stall
  min_progress_m: 1.0
  duration_s: 10.0                      # [s] of recovery per stall
  reverse_allowance_mps: 2.5            # [m/s] rolling back this fast costs no speed penalty meanwhile
  mean_only: true                       # the distributional terms on the mean meanwhile
cost:
  risk: {measure: cvar, alpha: 1.0}
  sigma_point_scale: 2.0
  lethal_cost: 1000.0
  lethal_margin_m: 0.3                  # [m] inflated lethal cells: the tyre's outer edge (0.125 m beyond the wheel point) and half a 0.25 m cell's diagonal (docs/control.md)
  lethal_halo_m: 0.6                    # [m] beyond the margin, a risk falling from lethal_halo_risk to 0:
  lethal_halo_risk: 0.2                 # passing a trunk closely costs, in proportion to the speed (docs/control.md)
  speed_scale_floor: 1.0
  mean_lethal_is_infinite: true
  negative_speed_factor: 5.0
  max_speed: 13.4
  slip_epsilon: 0.001
  cost_to_go_weight: 5.0
  goal_time_weight: 1.0                 # per second before the mean reaches the final goal (docs/control.md)
  terminal_stride: 5                    # the terminal's candidate time points: every 5th step and the last
  wheel_query_ahead: 0.32
  terms:                                # weight, thresholds [min, max), quadratic, penalty above max
    force_up:       {weight: 1.0,  min: 6000.0, max: 14000.0, quadratic: true,  above_max: 100.0}
    force_front:    {weight: 1.0,  min: 3000.0, max: 8000.0,  quadratic: true,  above_max: 100.0}
    force_side:     {weight: 1.0,  min: 3000.0, max: 8000.0,  quadratic: true,  above_max: 100.0}
    accelerate:     {weight: 0.5,  min: 2.0,    max: 5.0,     quadratic: true,  above_max: 10.0}
    decelerate:     {weight: 0.2,  min: 4.0,    max: 8.0,     quadratic: true,  above_max: 10.0}
    body_risk:      {weight: 20.0, min: 0.0,    max: 1.0,     quadratic: false, above_max: 0.0}
    wheel_risk:     {weight: 10.0, min: 0.0,    max: 1.0,     quadratic: false, above_max: 0.0}
    speed:          {weight: 5.0,  min: 0.0,    max: 3.0,     quadratic: true,  above_max: 50.0}
    rollover:       {weight: 20.0, min: 0.3,    max: 0.8,     quadratic: false, above_max: 500.0}
    slip:           {weight: 10.0, min: 0.05,   max: 0.5,     quadratic: true,  above_max: 50.0}
    road_centering: {weight: 0.0,  min: 0.0,    max: 1.0,     quadratic: false, above_max: 0.0}
    trail_heading:  {weight: 0.0,  min: 0.0,    max: 2.0,     quadratic: false, above_max: 0.0}
  speed_limits:
    roll:           {angle_start: 0.15, angle_end: 0.3, speed_start: 6.0, speed_end: 2.0}
    pitch_uphill:   {angle_start: 0.3,  angle_end: 0.8, speed_start: 8.0, speed_end: 4.0}
    pitch_downhill: {angle_start: 0.2,  angle_end: 0.4, speed_start: 4.0, speed_end: 2.0}
  cost_to_go:
    lattice_resolution: 1.0
    risk_weight: 4.0
    unknown_cost: 2.0
    slope_weight: 2.0     # per metre per radian of slope; steeper than max_slope [rad] is impassable:
    max_slope: 0.45       # the lattice leads round a ditch, not into it (docs/closed-loop.md)
    heading_weight: 20.0  # [m] the cost of facing away from the lattice descent, docs/control.md
    heading_tolerance: 0.785   # [rad] headings within 45 degrees of the descent cost nothing
    eight_connected: true
  layers:
    body_lethal: lethal
    body_risk: risk
    wheel_lethal: lethal
    wheel_risk: risk
    max_speed: max_speed
    trail: trail
    trail_heading: user.trail_heading
