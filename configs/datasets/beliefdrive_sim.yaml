# Column mapping of beliefdrive's own simulator logs (`beliefdrive generate`, docs/dataset-format.md)
# onto the canonical channels of the learning pipeline (docs/datasets.md). The same mapping is built
# into the library (learn::SimulatorColumnMapping); a test holds the two equal. The brake full
# scale (8000 kPa) is vehicle::geometry::kBrakeFullScaleKpa, the plant's and the sensors' default.
format: beliefdrive_column_mapping
version: 1
name: beliefdrive_sim
description: MuJoCo RZR plant logged at 50 Hz as the vehicle computer sees it
time: {column: t, unit: s}
channels:
  # State estimate (the learned model's state).
  p_x: {column: p_x, unit: m}
  p_y: {column: p_y, unit: m}
  yaw: {column: yaw, unit: rad}
  v_x: {column: v_x, unit: m/s}
  v_y: {column: v_y, unit: m/s}
  yaw_rate: {column: yaw_rate, unit: rad/s}
  brake: {column: brake_pressure, unit: kPa, full_scale: 8000, note: "CAN line pressure, 8000 kPa = full brake"}
  rpm: {column: rpm, unit: RPM}
  steer: {column: steer_can, unit: deg}
  steer_rate: {derive: derivative, of: steer, note: "not logged: central differences of steer_can"}
  p_z: {column: p_z, unit: m}
  roll: {column: roll, unit: rad}
  pitch: {column: pitch, unit: rad}
  v_z: {column: v_z, unit: m/s}
  roll_rate: {column: roll_rate, unit: rad/s}
  pitch_rate: {column: pitch_rate, unit: rad/s}
  # Commands (the CSV's `brake` column is the command; the state `brake` is the pressure above).
  throttle: {column: throttle, unit: "1"}
  brake_cmd: {column: brake, unit: "1"}
  steer_cmd: {column: steering, unit: "1"}
  # Perceived ground normal, averaged over the wheels, yaw frame.
  eta_x: {column: eta_x, unit: "1"}
  eta_y: {column: eta_y, unit: "1"}
  eta_z: {column: eta_z, unit: "1"}
  # Per-wheel map queries and wheel speeds.
  ground_z_fl: {column: ground_z_fl, unit: m}
  ground_z_fr: {column: ground_z_fr, unit: m}
  ground_z_rl: {column: ground_z_rl, unit: m}
  ground_z_rr: {column: ground_z_rr, unit: m}
  normal_fl_x: {column: normal_fl_x, unit: "1"}
  normal_fl_y: {column: normal_fl_y, unit: "1"}
  normal_fl_z: {column: normal_fl_z, unit: "1"}
  normal_fr_x: {column: normal_fr_x, unit: "1"}
  normal_fr_y: {column: normal_fr_y, unit: "1"}
  normal_fr_z: {column: normal_fr_z, unit: "1"}
  normal_rl_x: {column: normal_rl_x, unit: "1"}
  normal_rl_y: {column: normal_rl_y, unit: "1"}
  normal_rl_z: {column: normal_rl_z, unit: "1"}
  normal_rr_x: {column: normal_rr_x, unit: "1"}
  normal_rr_y: {column: normal_rr_y, unit: "1"}
  normal_rr_z: {column: normal_rr_z, unit: "1"}
  wheel_speed_fl: {column: wheel_speed_fl, unit: rad/s}
  wheel_speed_fr: {column: wheel_speed_fr, unit: rad/s}
  wheel_speed_rl: {column: wheel_speed_rl, unit: rad/s}
  wheel_speed_rr: {column: wheel_speed_rr, unit: rad/s}
  # Simulator ground truth.
  true_p_x: {column: true_p_x, unit: m}
  true_p_y: {column: true_p_y, unit: m}
  true_p_z: {column: true_p_z, unit: m}
  true_yaw: {column: true_yaw, unit: rad}
  true_roll: {column: true_roll, unit: rad}
  true_pitch: {column: true_pitch, unit: rad}
  true_v_x: {column: true_v_x, unit: m/s}
  true_v_y: {column: true_v_y, unit: m/s}
  true_yaw_rate: {column: true_yaw_rate, unit: rad/s}
  true_brake: {column: true_brake, unit: "1"}
  true_steer: {column: true_steer_can, unit: deg}
  true_rpm: {column: true_rpm, unit: RPM}
  terrain_class: {column: terrain_class, unit: id, interpolation: previous}
