# The paper's baseline ("bline"): force-space I-LSTM compensation of the parametric RZR model,
# process noise from q only through G (pi = b, delta, v_y, F_x), A from the parametric model,
# P0 = 1e-3 I (the simulator's estimator noise; the paper's 1e-5 suits its odometry), tau = 0.2 s, c_pi = 0.2 on (v_y, yaw_rate), delay models fixed.
# Every key is listed with its default except the training block's speed settings (below);
# docs/learning.md describes each one.
name: bline
dt: 0.02
structure:
  dynamics: vehicle
  force_space: true
  parametric: true
  use_A: true
  use_G: true
  use_Qprime: false
  noise_form: paper
  large_q: false
  pi: [brake, steer, v_y, F_x]
  prior_inputs: true
  combined: false
architecture:
  mean: ilstm
  uncertainty: ilstm
init:
  p0: fixed
  p0_form: diagonal
  p0_fixed: 1.0e-3
  p0_scale: 1.0e-2
  tau: 0.2
loss:
  mode: baseline
  c_pi: 0.2
  jitter: 1.0e-9
sizes:
  predictor_hidden: 4
  output_width: 20
  output_depth: 1
  init_hidden: 20
  init_output: 100
  fnn_widths: [128, 64]
# Delay models (zeta_e, zeta_delta and the brake/steering gamma constants): fitted beforehand by
# FitDelayModels on the CAN labels and fixed here (not TA).
delay:
  engine: learned
  steer: learned
  rpm_reference: 3000.0
  widths: [16]
# Training: minibatches of 32 trajectories, eight of them per batched pass (groups) with the
# lookahead, in float32: ~3.5x the trajectory-steps per second of one float64 minibatch of 64 per
# pass, and a lower validation loss at equal trajectory-steps (docs/learning.md, "Grouped
# minibatches"). The paper's setting is batch 64, groups 1, float32 false.
training:
  epochs: 50
  batch: 32
  groups: 8
  group_lookahead: true
  float32: true
  lr: 1.0e-3
  schedule: constant
  step_epochs: 10
  step_gamma: 0.5
  clip: 1.0
  seed: 0
  train_fit_constants: true
