// Synthetic trajectories for the learn tests (test-only header): the parametric vehicle model
// rolled out on flat ground, with noise on v_x, v_y and yaw_rate.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include <torch/torch.h>

#include "beliefdrive/learn/hybrid_model.h"
#include "beliefdrive/learn/torch_scalar.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::learn {

// ------------------------------------------------------------------------------------------------
// Synthetic data: the parametric model (with constants `truth`) rolled out from varied states with slowly varying controls;
// noise enters v_x, v_y and yaw_rate at every step, so the trajectories are a real random process.
inline TrajectoryBatch SyntheticBatch(int64_t B, int64_t H, int64_t T, uint64_t seed, double noise = 0.05,
                                      const vehicle::Params<double>& truth = vehicle::DefaultParams()) {
  torch::manual_seed(seed);
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  using torch::Tensor;
  using namespace vehicle;
  const Params<Tensor> p = TensorParams(truth, torch::kFloat64, false);
  ModelOptions opt;
  State<Tensor> x;
  for (auto& v : x) v = torch::zeros({B}, o);
  x[kYaw] = torch::rand({B}, o) * 2.0 - 1.0;
  x[kVx] = 2.0 + 6.0 * torch::rand({B}, o);
  x[kRpm] = torch::full({B}, 2500.0, o);
  const Tensor throttle = 0.2 + 0.3 * torch::rand({B}, o);
  const Tensor steer = 0.3 * (torch::rand({B}, o) * 2.0 - 1.0);
  std::vector<Tensor> states, controls;
  torch::NoGradGuard guard;
  for (int64_t t = 0; t < H + T + 1; ++t) {
    const double phase = 0.05 * static_cast<double>(t);
    Controls<Tensor> u = {throttle + 0.1 * std::sin(phase), torch::zeros({B}, o), steer * std::cos(phase)};
    states.push_back(torch::stack(std::vector<Tensor>(x.begin(), x.end()), 1));
    controls.push_back(torch::stack(std::vector<Tensor>(u.begin(), u.end()), 1));
    x = Step(p, opt, x, u, TerrainInputs<Tensor>::Flat(x[0]), LearnedTerms<Tensor>::Zero(x[0]));
    x[kVx] = x[kVx] + noise * torch::randn({B}, o);
    x[kVy] = x[kVy] + 0.2 * noise * torch::randn({B}, o);
    x[kYawRate] = x[kYawRate] + 0.2 * noise * torch::randn({B}, o);
  }
  const Tensor S = torch::stack(states, 1);    // [B, H+T+1, 16]
  const Tensor U = torch::stack(controls, 1);  // [B, H+T+1, 3]
  const Tensor N = torch::zeros({B, H + T + 1, 3}, o).index_fill(2, torch::tensor({2}), 1.0);
  TrajectoryBatch b;
  b.history = torch::cat({S, U, N}, 2).slice(1, 0, H);
  b.x0 = S.select(1, H).clone();
  b.controls = U.slice(1, H, H + T).clone();
  b.normal = N.slice(1, H, H + T).clone();
  b.targets = S.slice(1, H, H + T + 1).clone();
  return b;
}

}  // namespace beliefdrive::learn
