# A U-turn from standstill: the short course's desert world, the goal 25 m behind the start
# (docs/closed-loop.md, known failure 4; Drive.AUTurnFromStandstillReachesTheGoalBehind).
name: u_turn
seed: 1
world: {type: desert, seed: 3, size_m: 160}
start: {x: 0.0, y: 0.0, yaw: 3.14159}
waypoints:
  - [25.0, 0.0]
acceptance_m: 2.0
waypoint_noise_m: 0.0
time_limit_s: 30.0
loop:
  control_hz: 10.0
  compute_time: fixed      # fixed: deterministic; measured: the controller's real wall time
  fixed_compute_s: 0.05
perception:
  range_m: 45.0
  local_size_m: 100.0
  update_hz: 10.0
  latency_s: 0.1
  occlusion: true
  rays_per_turn: 2048
