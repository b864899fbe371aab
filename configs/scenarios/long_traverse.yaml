# The paper's long traverse: 3.06 km of ranch terrain in six 440 m rows: open field, oak groves,
# ditches across and beside the route, a trail, and dense vegetation (thickets). Waypoints every
# 55 m, as a GPS route would give them. Long (about 10 minutes per run on 2 cores): outside the
# default tests; `make closed-loop` drives it with every controller (docs/closed-loop.md).
name: long_traverse
seed: 1
world:
  type: ranch
  seed: 41
  size_m: 500
  object_density: 0.6
  keep_route_clear_m: 2.0    # random objects keep 2 m from the route line; the designed ones do not
  groves:                    # beside the rows
    - {x: -120.0, y: -200.0, radius: 10.0, count: 14}
    - {x: 60.0, y: -135.0, radius: 12.0, count: 16}
    - {x: 150.0, y: -30.0, radius: 10.0, count: 14}
    - {x: -60.0, y: 52.0, radius: 9.0, count: 12}
    - {x: 100.0, y: 200.0, radius: 12.0, count: 16}
  thickets:                  # dense vegetation over the route
    - {x: 0.0, y: -126.0, radius: 15.0, count: 60}
    - {x: -150.0, y: 42.0, radius: 15.0, count: 60}
    - {x: 60.0, y: 126.0, radius: 12.0, count: 45}
  ditches:                   # across the route (ends open to drive round) and beside it
    - {start: [-40.0, -222.0], end: [-40.0, -199.0], width: 3.0, depth: 1.2}
    - {start: [120.0, -36.0], end: [120.0, -55.0], width: 2.5, depth: 1.0}
    - {start: [-100.0, 120.0], end: [-40.0, 122.0], width: 3.0, depth: 1.5}
    - {start: [150.0, 205.0], end: [150.0, 230.0], width: 2.5, depth: 1.2}
  mud:
    - {x: -180.0, y: -126.0, radius: 10.0}
    - {x: 190.0, y: 126.0, radius: 12.0}
start: {x: -220.0, y: -210.0, yaw: 0.0}
waypoints:
  - [-165.0, -210.0]
  - [-110.0, -210.0]
  - [-55.0, -210.0]
  - [0.0, -210.0]
  - [55.0, -210.0]
  - [110.0, -210.0]
  - [165.0, -210.0]
  - [220.0, -210.0]
  - [220.0, -126.0]
  - [165.0, -126.0]
  - [110.0, -126.0]
  - [55.0, -126.0]
  - [0.0, -126.0]
  - [-55.0, -126.0]
  - [-110.0, -126.0]
  - [-165.0, -126.0]
  - [-220.0, -126.0]
  - [-220.0, -42.0]
  - [-165.0, -42.0]
  - [-110.0, -42.0]
  - [-55.0, -42.0]
  - [0.0, -42.0]
  - [55.0, -42.0]
  - [110.0, -42.0]
  - [165.0, -42.0]
  - [220.0, -42.0]
  - [220.0, 42.0]
  - [165.0, 42.0]
  - [110.0, 42.0]
  - [55.0, 42.0]
  - [0.0, 42.0]
  - [-55.0, 42.0]
  - [-110.0, 42.0]
  - [-165.0, 42.0]
  - [-220.0, 42.0]
  - [-220.0, 126.0]
  - [-165.0, 126.0]
  - [-110.0, 126.0]
  - [-55.0, 126.0]
  - [0.0, 126.0]
  - [55.0, 126.0]
  - [110.0, 126.0]
  - [165.0, 126.0]
  - [220.0, 126.0]
  - [220.0, 210.0]
  - [165.0, 210.0]
  - [110.0, 210.0]
  - [55.0, 210.0]
  - [0.0, 210.0]
  - [-55.0, 210.0]
  - [-110.0, 210.0]
  - [-165.0, 210.0]
  - [-220.0, 210.0]
acceptance_m: 3.0
pass_radius_m: 10.0          # a waypoint missed by 3..10 m counts as passed (docs/drive.md); the last must be reached
stall_skip_s: 20.0           # ... and one the vehicle stands near (within 10 m) for 20 s without getting closer is skipped
time_limit_s: 1200.0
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
  prediction_times_s: [10.0, 60.0, 200.0]
