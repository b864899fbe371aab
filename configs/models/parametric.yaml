# bline with its networks removed: the parametric model alone. The fit constants of the force model
# are trained and the process noise is a learned constant q through the parametric G (pi as the
# baseline); P0 = 1e-3 I as bline; no init network (tau: none). The delay models are the same
# learned ones as bline's (paper: "the same delay models for all comparisons").
name: parametric
structure:
  use_G: true
  use_Qprime: false
architecture:
  mean: none
  uncertainty: none
init:
  p0: fixed
  tau: none
# The same learned delay models as every other variant (paper: "the same delay models for all
# comparisons"); fixed during training (not TA).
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
