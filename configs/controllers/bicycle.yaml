# MPPI on a kinematic bicycle with the simple map cost (docs/control.md): the generic controller
# without a learned model.
dynamics: bicycle
mppi:
  samples: 4096
  horizon: 250
  iterations: 1
  lambda: 5.0
  seed: 1
  threads: 2
sampling:
  kind: colored
  std_dev: [0.3, 0.3, 0.35]
  exponent: [1.0, 1.0, 1.5]
  u_min: [0.0, 0.0, -1.0]
  u_max: [1.0, 1.0, 1.0]
smoothing:
  enabled: false
bicycle:
  wheel_base: 2.981
  max_accel: 3.0
  max_decel: 8.0
  drag: 0.05
  max_steer: 0.55
  max_speed: 13.4
  dt: 0.02
  cost:
    goal: [50.0, 0.0]
    target_speed: 5.0
    speed_weight: 1.0
    steer_weight: 0.1
    lethal_cost: 1000.0
    goal_weight: 10.0
