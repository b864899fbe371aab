# bline fast (paper, "Recommendations", speed): bline+ with
#  1. a shorter history, tau = 0.1 s
#  2. every output network reduced to a linear layer  -> output_depth 0 (init_output 0 as in bline+)
#  3. smaller networks, the paper's sizes             -> init_hidden 4, predictor_hidden 2
name: bline_fast
structure:
  use_G: true
  use_Qprime: true
init:
  p0: predicted
  p0_form: diagonal
  tau: 0.1
loss:
  mode: ta
sizes:
  predictor_hidden: 2
  output_depth: 0
  init_hidden: 4
  init_output: 0
# Delay models as bline; trained through the loss here (loss.mode: ta).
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
