# The paper's narrow gap: between a tree line and a vehicle-sized ditch (3 m wide, 1.5 m deep) on
# a side slope, 60 m into an open field. The gap is 3.6 m between the trunk's edge and the ditch's
# bank (~1 m to spare on either side of the 1.6 m vehicle); the tree line and the ditch each run
# 40 m to the side, so the way through is the gap. The gap lies on the flank of a hill north of it
# (the paper: "at the narrowest part of the gap ... a roll angle of 0.35 rad"; here 0.35-0.40),
# with the ditch on the downhill side. Risk-aware driving: fast in the open, slow and precise in
# the gap (zone `gap` in summary.json).
name: narrow_gap
seed: 1
world:
  type: desert
  seed: 11
  size_m: 260
  object_density: 0.0        # a designed course: no random trees, bushes, ditches, ponds or mud
  side_slope: [0.0, 0.1]     # cancels the world's own tilt (~0.1 to the south): the open field is level
  hills:                     # the gap's side slope: steepest (0.36 rad) 6.9 m from the centre, at y ~ 0
    - {x: 60.0, y: 7.0, radius: 12.0, height: 2.85}
  trees:                     # the tree line north of the gap, trunks 2.5 m apart
    - {x: 60.0, y: 2.5, radius: 0.4, height: 9.0}
    - {x: 60.0, y: 5.0, radius: 0.4, height: 8.0}
    - {x: 60.0, y: 7.5, radius: 0.4, height: 9.0}
    - {x: 60.0, y: 10.0, radius: 0.4, height: 8.0}
    - {x: 60.0, y: 12.5, radius: 0.4, height: 9.0}
    - {x: 60.0, y: 15.0, radius: 0.4, height: 8.0}
    - {x: 60.0, y: 17.5, radius: 0.4, height: 9.0}
    - {x: 60.0, y: 20.0, radius: 0.4, height: 8.0}
    - {x: 60.0, y: 22.5, radius: 0.4, height: 9.0}
    - {x: 60.0, y: 25.0, radius: 0.4, height: 8.0}
    - {x: 60.0, y: 27.5, radius: 0.4, height: 9.0}
    - {x: 60.0, y: 30.0, radius: 0.4, height: 8.0}
    - {x: 60.0, y: 32.5, radius: 0.4, height: 9.0}
    - {x: 60.0, y: 35.0, radius: 0.4, height: 8.0}
    - {x: 60.0, y: 37.5, radius: 0.4, height: 9.0}
    - {x: 60.0, y: 40.0, radius: 0.4, height: 8.0}
  ditches:                   # bank edge at y = -1.5 (the centre line ends 1.5 m further south)
    - {start: [60.0, -3.0], end: [60.0, -40.0], width: 3.0, depth: 1.5}
start: {x: 0.0, y: 0.0, yaw: 0.0}
waypoints:
  - [60.0, 0.3]
  - [110.0, 0.0]
zones:                       # summary.json reports the mean speed in each
  - {name: open, center: [25.0, 0.0], radius_m: 8.0}
  - {name: gap, center: [60.0, 0.3], radius_m: 8.0}
acceptance_m: 2.0
time_limit_s: 60.0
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
  prediction_times_s: [6.0, 10.0, 11.5]   # before the hill, on its flank, in the gap
