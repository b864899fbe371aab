# A procedural course set: each seed (`beliefdrive drive --scenario procedural.yaml --seed N`)
# draws a world type, a world and a five-leg route of 40-80 m legs, so that courses never seen
# before can be driven. The route is kept 3 m clear of random objects; everything else is the
# world type's own (trees, bushes, ditches, ponds, mud, slopes).
name: procedural
seed: 1
world:
  size_m: 320
procedural:
  types: [desert, ranch, sage]
  waypoints: 5
  leg_m: [40.0, 80.0]
  max_turn_rad: 0.9
  max_slope_rad: 0.45   # no leg across base terrain steeper than the lattice's impassable slope (seed 3333, docs/closed-loop.md)
start: {x: 0.0, y: 0.0, yaw: 0.0}
acceptance_m: 3.0
# An intermediate waypoint missed by 3..10 m counts as passed once the vehicle moves away from it,
# as a GPS follower does (docs/drive.md); the last must be reached. Without it, a miss by 2 cm
# (seed 505: closest approach 3.02 m at 6 m/s) turned the route into a U-turn back to a waypoint
# 20 m behind the vehicle, which the controller did not find from standstill (docs/closed-loop.md).
pass_radius_m: 10.0
time_limit_s: 120.0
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
  prediction_times_s: [3.0, 10.0, 20.0]
