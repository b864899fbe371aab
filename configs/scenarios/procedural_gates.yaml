# A gated procedural course set: procedural.yaml's courses (the same world and route for a seed)
# with the paper's narrow gap drawn anew on about 60 % of the legs (docs/closed-loop.md, "Gated
# courses"): across the leg, a line of trunks on one side and a 3 m wide, 1.5 m deep ditch on the
# other, 20 m each, leave a gap of 3.4-4.6 m between the trunks' edge and the ditch's bank
# (the 1.6 m vehicle has 0.9-1.5 m to spare on either side), on the flank of a hill on the trunks'
# side that puts the gap on a side slope of up to 0.31 rad with the ditch downhill. Each gate is a
# zone `gateK` of summary.json. `beliefdrive drive --scenario procedural_gates.yaml --seed N`.
name: procedural_gates
seed: 1
world:
  size_m: 320
procedural:
  types: [desert, ranch, sage]
  waypoints: 5
  leg_m: [40.0, 80.0]
  max_turn_rad: 0.9
  max_slope_rad: 0.45   # no leg across base terrain steeper than the lattice's impassable slope (seed 3333, docs/closed-loop.md)
  gates:
    leg_fraction: 0.6   # chance that a leg gets a gate (one that would come within 6 m of another leg is not placed)
    gap_m: [3.4, 4.6]   # trunk edge to ditch bank
    barrier_m: 20.0     # how far the trunks and the ditch run to each side
    hill_m: [0.0, 2.5]  # the side slope's hill height: up to 0.31 rad at the gap
start: {x: 0.0, y: 0.0, yaw: 0.0}
acceptance_m: 3.0
# An intermediate waypoint missed by 3..10 m counts as passed once the vehicle moves away from it,
# as a GPS follower does (docs/drive.md); the last must be reached. Without it, a miss by 2 cm
# (seed 505: closest approach 3.02 m at 6 m/s) turned the route into a U-turn back to a waypoint
# 20 m behind the vehicle, which the controller did not find from standstill (docs/closed-loop.md).
pass_radius_m: 10.0
time_limit_s: 150.0   # procedural.yaml's 120 s and 30 s for the gates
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
