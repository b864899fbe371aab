# The paper's muddy field after a grove: a lane through an oak grove, then a 40 m patch of mud
# (friction 0.3) where the vehicle slides (max_abs_vy_mps in summary.json); ranch terrain.
name: muddy_field
seed: 1
world:
  type: ranch
  seed: 21
  size_m: 300
  object_density: 0.3
  keep_route_clear_m: 2.5    # random objects keep 2.5 m from the route (the grove's trees too)
  groves:
    - {x: 45.0, y: 0.0, radius: 18.0, count: 40}
  mud:
    - {x: 95.0, y: 0.0, radius: 20.0}
start: {x: 0.0, y: 0.0, yaw: 0.0}
waypoints:
  - [45.0, 0.0]
  - [95.0, 0.0]
  - [140.0, 0.0]
zones:
  - {name: grove, center: [45.0, 0.0], radius_m: 18.0}
  - {name: mud, center: [95.0, 0.0], radius_m: 20.0}
acceptance_m: 2.0
time_limit_s: 80.0
loop:
  control_hz: 10.0
  compute_time: fixed
  fixed_compute_s: 0.05
perception:
  range_m: 45.0
  local_size_m: 100.0
  update_hz: 10.0
  latency_s: 0.1
  occlusion: true
  rays_per_turn: 2048
report:
  prediction_times_s: [3.0, 8.0, 14.0]
