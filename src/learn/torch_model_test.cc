// The vehicle model, its Jacobians and the belief propagation instantiated with torch::Tensor
// against the double instantiation, and autograd through the physics against finite differences.
#include <cmath>

#include <gtest/gtest.h>

#include "beliefdrive/belief/propagate.h"
#include "beliefdrive/learn/torch_scalar.h"
#include "beliefdrive/math/dual.h"
#include "beliefdrive/math/rng.h"
#include "beliefdrive/vehicle/jacobians.h"

namespace beliefdrive::learn {
namespace {

using namespace vehicle;
using torch::Tensor;

constexpr int kBatch = 64;

struct Batch {
  std::vector<State<double>> x;
  std::vector<Controls<double>> u;
};

Batch RandomBatch(uint64_t seed) {
  math::Rng rng(seed);
  math::UniformDistribution<double> unit(0.0, 1.0), sym(-1.0, 1.0);
  Batch b;
  for (int i = 0; i < kBatch; ++i) {
    State<double> x{};
    x[kYaw] = 3.0 * sym(rng);
    x[kVx] = -2.0 + 14.0 * unit(rng);
    x[kVy] = sym(rng);
    x[kYawRate] = 0.5 * sym(rng);
    x[kBrake] = unit(rng);
    x[kRpm] = 1200.0 + 5000.0 * unit(rng);
    x[kSteer] = 300.0 * sym(rng);
    x[kSteerRate] = 100.0 * sym(rng);
    x[kRoll] = 0.1 * sym(rng);
    x[kPitch] = 0.1 * sym(rng);
    b.x.push_back(x);
    b.u.push_back({unit(rng), unit(rng), sym(rng)});
  }
  return b;
}

// Structure of arrays: entry k of every sample gathered into one 1-D float64 tensor.
template <size_t N>
std::array<Tensor, N> Columns(const std::vector<std::array<double, N>>& samples) {
  std::array<Tensor, N> out;
  for (size_t k = 0; k < N; ++k) {
    std::vector<double> col;
    for (const auto& s : samples) col.push_back(s[k]);
    out[k] = torch::tensor(col, torch::kFloat64);
  }
  return out;
}
State<Tensor> StateTensor(const Batch& b) { return Columns(b.x); }
Controls<Tensor> ControlTensor(const Batch& b) { return Columns(b.u); }

TEST(TorchModel, BatchedStepAndRolloutMatchDoublePerSample) {
  const Params<double> pd = DefaultParams();
  const Params<Tensor> pt = TensorParams(pd, torch::kFloat64, false);
  const ModelOptions opt;
  const Batch b = RandomBatch(1);
  State<Tensor> xt = StateTensor(b);
  const Controls<Tensor> ut = ControlTensor(b);
  const Tensor like = xt[0];
  const auto terrain_t = TerrainInputs<Tensor>::Flat(like);
  const auto learned_t = LearnedTerms<Tensor>::Zero(like);
  std::vector<State<double>> xd = b.x;
  const auto terrain_d = TerrainInputs<double>::Flat(0.0);
  const auto learned_d = LearnedTerms<double>::Zero(0.0);
  // 250 steps (one 5 s horizon), as DESIGN.md 2.1's parity test.
  for (int step = 0; step < 250; ++step) {
    xt = Step(pt, opt, xt, ut, terrain_t, learned_t);
    for (int i = 0; i < kBatch; ++i) xd[i] = Step(pd, opt, xd[i], b.u[i], terrain_d, learned_d);
  }
  for (int k = 0; k < kStateSize; ++k) {
    const auto col = xt[k].contiguous();
    for (int i = 0; i < kBatch; ++i)
      ASSERT_NEAR(col[i].item<double>(), xd[i][k], 1e-9 * (1.0 + std::abs(xd[i][k]))) << kStateNames[k] << " sample " << i;
  }
}

TEST(TorchModel, DualTensorJacobiansMatchDouble) {
  const Params<double> pd = DefaultParams();
  const Params<Tensor> pt = TensorParams(pd, torch::kFloat64, false);
  const ModelOptions opt;
  const Batch b = RandomBatch(2);
  const State<Tensor> xt = StateTensor(b);
  const Tensor like = xt[0];
  const auto Jt = ComputeBeliefJacobians<4>(pt, opt, xt, ControlTensor(b), TerrainInputs<Tensor>::Flat(like),
                                            LearnedTerms<Tensor>::Zero(like), kBaselinePi);
  for (int i = 0; i < kBatch; ++i) {
    const auto Jd = ComputeBeliefJacobians<4>(pd, opt, b.x[i], b.u[i], TerrainInputs<double>::Flat(0.0),
                                              LearnedTerms<double>::Zero(0.0), kBaselinePi);
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) {
        EXPECT_NEAR(Jt.A[r][c][i].item<double>(), Jd.A[r][c], 1e-12 * (1.0 + std::abs(Jd.A[r][c])));
        EXPECT_NEAR(Jt.G[r][c][i].item<double>(), Jd.G[r][c], 1e-12 * (1.0 + std::abs(Jd.G[r][c])));
      }
  }
}

TEST(TorchModel, CovariancePropagationInTorchEqualsBeliefModule) {
  math::Rng rng(3);
  math::NormalDistribution<double> n(0.0, 1.0);
  belief::SquareMat<double, 4> A, L, Q;
  for (auto& row : A)
    for (auto& v : row) v = n(rng);
  for (auto& row : L)
    for (auto& v : row) v = n(rng);
  belief::SquareMat<double, 4> P{};
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      for (int k = 0; k < 4; ++k) P[r][c] += L[r][k] * L[c][k];
      Q[r][c] = r == c ? 0.1 * (r + 1) : 0.01;
    }
  belief::SquareMat<Tensor, 4> At, Pt, Qt;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      At[r][c] = torch::tensor({A[r][c], 2.0 * A[r][c]}, torch::kFloat64);
      Pt[r][c] = torch::tensor({P[r][c], P[r][c]}, torch::kFloat64);
      Qt[r][c] = torch::tensor({Q[r][c], Q[r][c]}, torch::kFloat64);
    }
  const auto Pd = belief::Propagate(P, A, Q, 0.02);
  const auto Pt_next = belief::Propagate(Pt, At, Qt, 0.02);
  belief::SquareMat<double, 4> A2;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) A2[r][c] = 2.0 * A[r][c];
  const auto Pd2 = belief::Propagate(P, A2, Q, 0.02);
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      EXPECT_NEAR(Pt_next[r][c][0].item<double>(), Pd[r][c], 1e-12 * (1.0 + std::abs(Pd[r][c])));
      EXPECT_NEAR(Pt_next[r][c][1].item<double>(), Pd2[r][c], 1e-12 * (1.0 + std::abs(Pd2[r][c])));
    }
}

// The batched-product specialisations of Propagate and WeightedGram (torch_scalar.h): exactly
// symmetric like the generic form, and their autograd gradients equal central differences of the
// generic double computation.
TEST(TorchModel, BatchedCovarianceAlgebraIsSymmetricAndDifferentiatesLikeTheGenericForm) {
  math::Rng rng(11);
  math::NormalDistribution<double> n(0.0, 1.0);
  constexpr int kUsed = 3;
  belief::Mat<double, 4, kMaxPi> G{};
  belief::Vec<double, kMaxPi> w{};
  belief::SquareMat<double, 4> A, P, C;  // C weights the scalar loss sum C_rc Out_rc
  for (auto& row : G)
    for (int m = 0; m < kUsed; ++m) row[m] = n(rng);
  for (int m = 0; m < kUsed; ++m) w[m] = 0.5 + std::abs(n(rng));
  for (auto* M : {&A, &C})
    for (auto& row : *M)
      for (auto& v : row) v = n(rng);
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) P[r][c] = (r == c ? 1.0 : 0.2) * (1.0 + 0.1 * r * c);
  // loss(G, A) = sum C .* Propagate(P, A, WeightedGram(G, w), dt), double and generic.
  auto loss_double = [&](const belief::Mat<double, 4, kMaxPi>& g, const belief::SquareMat<double, 4>& a) {
    const auto out = belief::Propagate(P, a, belief::WeightedGram(g, w, kUsed), 0.02);
    double l = 0.0;
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) l += C[r][c] * out[r][c];
    return l;
  };
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  belief::Mat<Tensor, 4, kMaxPi> Gt;
  belief::Vec<Tensor, kMaxPi> wt;
  belief::SquareMat<Tensor, 4> At, Pt;
  for (int r = 0; r < 4; ++r) {
    for (int m = 0; m < kUsed; ++m) Gt[r][m] = torch::full({2}, G[r][m], o).requires_grad_(true);
    for (int c = 0; c < 4; ++c) {
      At[r][c] = torch::full({2}, A[r][c], o).requires_grad_(true);
      Pt[r][c] = torch::full({2}, P[r][c], o);
    }
  }
  for (int m = 0; m < kUsed; ++m) wt[m] = torch::full({2}, w[m], o);
  const auto Qt = belief::WeightedGram(Gt, wt, kUsed);
  const auto Pn = belief::Propagate(Pt, At, Qt, 0.02);
  const auto Qd = belief::WeightedGram(G, w, kUsed);
  const auto Pd = belief::Propagate(P, A, Qd, 0.02);
  Tensor loss = torch::zeros({}, o);
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) {
      EXPECT_NEAR(Qt[r][c][0].item<double>(), Qd[r][c], 1e-12 * (1.0 + std::abs(Qd[r][c])));
      EXPECT_NEAR(Pn[r][c][1].item<double>(), Pd[r][c], 1e-12 * (1.0 + std::abs(Pd[r][c])));
      EXPECT_TRUE(torch::equal(Qt[r][c], Qt[c][r]));
      EXPECT_TRUE(torch::equal(Pn[r][c], Pn[c][r]));
      loss = loss + C[r][c] * Pn[r][c][0];
    }
  loss.backward();
  const double h = 1e-6;
  for (int r = 0; r < 4; ++r) {
    for (int m = 0; m < kUsed; ++m) {
      auto up = G, down = G;
      up[r][m] += h;
      down[r][m] -= h;
      const double fd = (loss_double(up, A) - loss_double(down, A)) / (2.0 * h);
      EXPECT_NEAR(Gt[r][m].grad()[0].item<double>(), fd, 1e-6 * (1.0 + std::abs(fd))) << "G " << r << m;
      EXPECT_EQ(Gt[r][m].grad()[1].item<double>(), 0.0);  // sample 1 is not in the loss
    }
    for (int c = 0; c < 4; ++c) {
      auto up = A, down = A;
      up[r][c] += h;
      down[r][c] -= h;
      const double fd = (loss_double(G, up) - loss_double(G, down)) / (2.0 * h);
      EXPECT_NEAR(At[r][c].grad()[0].item<double>(), fd, 1e-6 * (1.0 + std::abs(fd))) << "A " << r << c;
    }
  }
}

// Stack returns the tensor an Unstack split only for exactly its entries, in their places.
TEST(TorchModel, StackReusesTheSplitTensorOnlyForItsOwnEntries) {
  const Tensor m = torch::arange(48, torch::kFloat64).view({4, 4, 3});
  const belief::SquareMat<Tensor, 4> views = torch_math::Unstack(m);
  EXPECT_TRUE(torch_math::Stack(views).is_same(m));
  belief::SquareMat<Tensor, 4> swapped = views;
  std::swap(swapped[0][1], swapped[2][3]);
  belief::SquareMat<Tensor, 4> cloned = views;
  cloned[3][3] = views[3][3].clone();
  for (const auto* M : {&swapped, &cloned}) {
    const Tensor s = torch_math::Stack(*M);
    EXPECT_FALSE(s.is_same(m));
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) EXPECT_TRUE(torch::equal(s[r][c], (*M)[r][c]));
  }
  torch_math::UnstackMemo::ThisThread().Clear();
  EXPECT_FALSE(torch_math::Stack(views).is_same(m));  // a cleared memo stacks again
  EXPECT_TRUE(torch::equal(torch_math::Stack(views), m));
}

// d/dtheta of a rollout loss through 50 Euler steps, for a few fit constants, against central
// differences of the double model.
TEST(TorchModel, AutogradThroughPhysicsMatchesFiniteDifferences) {
  const Params<double> pd = DefaultParams();
  const ModelOptions opt;
  const Batch b = RandomBatch(4);
  auto loss_double = [&](const Params<double>& p) {
    double loss = 0.0;
    for (int i = 0; i < 8; ++i) {
      State<double> x = b.x[i];
      for (int s = 0; s < 50; ++s)
        x = Step(p, opt, x, b.u[i], TerrainInputs<double>::Flat(0.0), LearnedTerms<double>::Zero(0.0));
      loss += x[kVx] * x[kVx] + x[kVy] * x[kVy] + x[kYawRate] + 1e-6 * x[kRpm];
    }
    return loss;
  };
  Params<Tensor> pt = TensorParams(pd, torch::kFloat64, true);
  Batch b8 = b;
  b8.x.resize(8);
  b8.u.resize(8);
  State<Tensor> x = StateTensor(b8);
  const Controls<Tensor> u = ControlTensor(b8);
  for (int s = 0; s < 50; ++s)
    x = Step(pt, opt, x, u, TerrainInputs<Tensor>::Flat(x[0]), LearnedTerms<Tensor>::Zero(x[0]));
  const Tensor loss = (x[kVx] * x[kVx] + x[kVy] * x[kVy] + x[kYawRate] + 1e-6 * x[kRpm]).sum();
  loss.backward();
  EXPECT_NEAR(loss.item<double>(), loss_double(pd), 1e-9 * std::abs(loss_double(pd)));
  struct Probe {
    const char* name;
    double Params<double>::*field;
    Tensor Params<Tensor>::*tensor;
  };
  const Probe probes[] = {{"tire_b", &Params<double>::tire_b, &Params<Tensor>::tire_b},
                          {"tire_d", &Params<double>::tire_d, &Params<Tensor>::tire_d},
                          {"mass", &Params<double>::mass, &Params<Tensor>::mass},
                          {"yaw_gain", &Params<double>::yaw_gain, &Params<Tensor>::yaw_gain},
                          {"throttle_poly_c1", &Params<double>::throttle_poly_c1, &Params<Tensor>::throttle_poly_c1},
                          {"drag_x", &Params<double>::drag_x, &Params<Tensor>::drag_x}};
  for (const auto& probe : probes) {
    const double base = pd.*probe.field;
    const double h = 1e-6 * std::max(1.0, std::abs(base));
    Params<double> plus = pd, minus = pd;
    plus.*probe.field = base + h;
    minus.*probe.field = base - h;
    const double fd = (loss_double(plus) - loss_double(minus)) / (2.0 * h);
    const double ad = (pt.*probe.tensor).grad().item<double>();
    EXPECT_NEAR(ad, fd, 1e-5 * std::max(1e-6, std::abs(fd))) << probe.name;
  }
}

}  // namespace
}  // namespace beliefdrive::learn
