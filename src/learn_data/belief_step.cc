#include "beliefdrive/learn_data/belief_step.h"

#include <stdexcept>

namespace beliefdrive::learn {

StepSpec MakeStepSpec(const ModelConfig& config) {
  const auto& s = config.structure;
  const auto& a = config.architecture;
  StepSpec spec;
  spec.dynamics = s.dynamics;
  spec.force_space = s.force_space;
  spec.parametric = s.parametric;
  spec.use_A = s.use_A;
  spec.use_G = s.use_G;
  spec.use_Qprime = s.use_Qprime;
  spec.prior_inputs = s.prior_inputs;
  spec.combined = s.combined;
  spec.noise_form = s.noise_form;
  spec.engine = config.delay.engine;
  spec.steer = config.delay.steer;
  const std::vector<vehicle::PiVariable> pi = config.EffectivePi();
  if (pi.size() > static_cast<std::size_t>(kMaxPi)) throw std::invalid_argument("structure.pi has more than 16 entries");
  spec.pi_count = static_cast<int>(pi.size());
  for (std::size_t m = 0; m < pi.size(); ++m) spec.pi[m] = pi[m];
  const bool vehicle_dyn = s.dynamics == Dynamics::kVehicle;
  // Mirrors the networks HybridBeliefModel creates: the mean net exists on the vehicle model only
  // (constant velocity takes none); with "C" it also produces the uncertainty outputs.
  spec.mean_out = a.mean == NetKind::kNone ? 0 : (s.force_space ? vehicle::kForceSize : 6);
  const int q_out = s.use_G ? spec.pi_count : 0;
  const int qp_out = s.use_Qprime ? kPacked4 : 0;
  spec.unc_out = a.uncertainty == NetKind::kNone ? 0 : q_out + qp_out;
  spec.has_mean_net = vehicle_dyn && a.mean != NetKind::kNone;
  spec.has_unc_net = !s.combined && a.uncertainty != NetKind::kNone;
  spec.dt = config.dt;
  spec.options.dt = config.dt;
  spec.options.learned_engine = config.delay.engine != EngineDelay::kParametric;
  spec.options.learned_steer = config.delay.steer == SteerDelay::kLearned;
  return spec;
}

}  // namespace beliefdrive::learn
