# The parametric model alone: no networks. The fit constants of the force model are trained and the
# process noise is a learned constant: constant q through the parametric G (pi as the baseline)
# plus a constant PSD Q'; P0 a meta-learned diagonal. No init network (tau: none).
name: parametric
structure:
  use_G: true
  use_Qprime: true
  noise_form: psd
architecture:
  mean: none
  uncertainty: none
init:
  p0: meta
  p0_form: diagonal
  tau: none
# The same learned delay models as every other variant (paper: "the same delay models for all
# comparisons"); fixed during training (not TA).
delay:
  engine: learned
  steer: learned
  rpm_reference: 3000.0
  widths: [16]
