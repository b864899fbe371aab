# A Gaussian constant-velocity model: v_x, v_y and yaw_rate are held at their t0 values, position
# and yaw integrated; P propagated with the constant-velocity A and a constant, learned, PSD
# process noise Q' fitted to the data (the only trainable values, with the meta P0).
name: constant_velocity
structure:
  dynamics: constant_velocity
  use_A: true
  use_G: false
  use_Qprime: true
  noise_form: psd
architecture:
  mean: none
  uncertainty: none
init:
  p0: meta
  p0_form: diagonal
  tau: none
# Listed for completeness: constant-velocity dynamics has no delay models (the block is ignored).
delay:
  engine: learned
  steer: learned
  rpm_reference: 3000.0
  widths: [16]
# Training as configs/models/bline.yaml: minibatches of 32, eight per batched pass with the
# lookahead, float32 (docs/learning.md, "Grouped minibatches"); the other keys at their defaults.
training:
  batch: 32
  groups: 8
  group_lookahead: true
  float32: true
