# Example column mapping for a user's own logs (docs/datasets.md): a full-size passenger car logged
# at 25 Hz by a CAN + GNSS/INS logger, with its own column names and units. Copy and edit it for
# your logs: column names, units, scales and which channels exist are all here.
#
# What this car does not give, and what the pipeline then does:
#   - no engine RPM (rpm: absent): the engine delay model is disabled and the force model uses the
#     throttle command directly (the model consumer checks Dataset::Has(rpm));
#   - brake as a pedal command (0-100 %) instead of a line pressure: the normalised pedal is both
#     the brake command and a proxy for the normalised pressure state b;
#   - no terrain normals (flat ground: eta = (0, 0, 1)), no suspension states (zero).
format: beliefdrive_column_mapping
version: 1
name: example_car_25hz
description: full-size car, 25 Hz CAN + GNSS/INS, no RPM, brake pedal percent
csv: {delimiter: ","}
time: {column: timestamp_us, unit: us}             # microseconds since the epoch
frames:
  position: geodetic    # p_x = longitude, p_y = latitude [deg] -> local ENU metres about each log's first fix
  velocity: body
channels:
  p_x: {column: longitude_deg, unit: deg}
  p_y: {column: latitude_deg, unit: deg}
  # Compass heading (clockwise from north) -> yaw (counter-clockwise from east): yaw = 90 deg - heading.
  yaw: {column: heading_deg, unit: deg, scale: -1, offset: 90, unwrap: true}
  v_x: {column: speed_kmh, unit: km/h}
  # No lateral velocity on the bus: body velocity from the GNSS track and the heading.
  v_y: {derive: body_velocity_from_position}
  # The IMU reports yaw rate clockwise-positive; ours is counter-clockwise.
  yaw_rate: {column: yaw_rate_dps, unit: deg/s, scale: -1}
  brake: {column: brake_pedal_pct, unit: percent, note: "pedal position as a proxy for normalised line pressure"}
  rpm: {absent: true}
  # Steering: the car logs the steering-wheel angle in degrees, steering ratio 15.5 (wheel deg per
  # road-wheel deg). Canonical steer is in the CAN units of the vehicle configuration the model
  # uses (road-wheel angle = steer / steer_can_per_rad); with the default 654.545 per rad:
  # scale = 654.545 * (pi / 180) / 15.5 = 0.737031. Alternatively keep scale 1 and set
  # steer_can_per_rad = 15.5 * 180 / pi = 888.1 in this car's vehicle configuration.
  steer: {column: steering_wheel_angle_deg, unit: deg, scale: 0.7370305345665203}
  steer_rate: {derive: derivative, of: steer}
  p_z: {absent: true, default: 0}
  roll: {column: roll_deg, unit: deg, optional: true, default: 0}
  pitch: {column: pitch_deg, unit: deg, optional: true, default: 0, note: "the INS reports nose-down positive, as ours"}
  v_z: {absent: true, default: 0}
  roll_rate: {absent: true, default: 0}
  pitch_rate: {absent: true, default: 0}
  # Commands: a human driver, so the pedals and the wheel are the commands. Steering command =
  # steering-wheel angle over its lock angle (540 deg), positive left.
  throttle: {column: accel_pedal_pct, unit: percent}
  brake_cmd: {column: brake_pedal_pct, unit: percent}
  steer_cmd: {column: steering_wheel_angle_deg, unit: deg, full_scale: 540}
  eta_x: {absent: true, default: 0}
  eta_y: {absent: true, default: 0}
  eta_z: {absent: true, default: 1}
