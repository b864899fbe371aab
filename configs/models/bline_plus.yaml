# bline+ (paper, "Recommendations"): the baseline with
#  1. delay models trained through the loss with no loss on the delay states  -> loss.mode: ta
#  2. the hybrid process noise q + Q' ("HQ")                                  -> use_G and use_Qprime
#  3. P0 predicted by the init network (diagonal, the better of D/ND)         -> init.p0: predicted
#  4. a smaller init network: 8 hidden, linear output layer                   -> init_hidden 8, init_output 0
name: bline_plus
structure:
  use_G: true
  use_Qprime: true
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
