# bline- (paper, "Recommendations"): bline+ simplified by
#  1. removing G: only Q' is predicted ("No G")   -> use_G false, use_Qprime true
#  2. removing the forces as network inputs        -> prior_inputs false ("No Prior")
name: bline_minus
structure:
  use_G: false
  use_Qprime: true
  prior_inputs: false
init:
  p0: predicted
  p0_form: diagonal
  tau: 0.2
loss:
  mode: ta
sizes:
  init_hidden: 8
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
