// A and G from dual numbers against central finite differences of the same model in double.
#include "beliefdrive/vehicle/jacobians.h"

#include <cmath>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"

namespace beliefdrive::vehicle {
namespace {

struct Sample {
  State<double> x;
  Controls<double> u;
  TerrainInputs<double> terrain;
  LearnedTerms<double> learned;
};

Sample RandomSample(math::Rng& rng) {
  math::UniformDistribution<double> unit(0.0, 1.0), sym(-1.0, 1.0);
  Sample s;
  s.x[kPx] = 100.0 * sym(rng);
  s.x[kPy] = 100.0 * sym(rng);
  s.x[kYaw] = 3.5 * sym(rng);
  s.x[kVx] = -3.0 + 18.0 * unit(rng);
  s.x[kVy] = 2.0 * sym(rng);
  s.x[kYawRate] = 1.0 * sym(rng);
  s.x[kBrake] = unit(rng);
  s.x[kRpm] = 1200.0 + 5800.0 * unit(rng);
  s.x[kSteer] = 360.0 * sym(rng);
  s.x[kSteerRate] = 300.0 * sym(rng);
  s.x[kPz] = sym(rng);
  s.x[kRoll] = 0.3 * sym(rng);
  s.x[kPitch] = 0.3 * sym(rng);
  s.x[kVz] = sym(rng);
  s.x[kRollRate] = sym(rng);
  s.x[kPitchRate] = sym(rng);
  s.u = {unit(rng), unit(rng), sym(rng)};
  // A random tilted normal (within 30 degrees of vertical), unit length.
  const double nx = 0.4 * sym(rng), ny = 0.4 * sym(rng);
  const double norm = std::sqrt(nx * nx + ny * ny + 1.0);
  s.terrain = TerrainInputs<double>::Flat(0.0);
  s.terrain.normal = {nx / norm, ny / norm, 1.0 / norm};
  for (int w = 0; w < kWheelCount; ++w) s.terrain.wheel_normal[w] = s.terrain.normal;
  s.learned = LearnedTerms<double>::Zero(0.0);
  for (auto& f : s.learned.force) f = 500.0 * sym(rng);
  s.learned.force[kFr] = sym(rng);
  return s;
}

// d x~ / dt as a function of the full state and an additive force perturbation.
std::array<double, kBeliefSize> BeliefRate(const Params<double>& p, const ModelOptions& opt, const Sample& s,
                                           const State<double>& x, const Forces<double>& extra_force) {
  Forces<double> f = ParametricForces(p, opt, x, s.u, s.terrain);
  for (int k = 0; k < kForceSize; ++k) f[k] += s.learned.force[k] + extra_force[k];
  const auto body = BodyTransform(p, x, f, s.terrain, opt.dt);
  return {body[kPx], body[kPy], body[kYaw], body[kVx]};
}

// Entry (r, c) passes when |J - J_fd| <= tol * max(|J_fd|, 1e-3 * max_c |J_fd(r, :)|): relative to
// the entry, with entries a thousand times smaller than their row's largest checked against that.
template <int M>
void ExpectMatchesFiniteDifferences(const Params<double>& p, const ModelOptions& opt, const Sample& s,
                                    const std::array<PiVariable, M>& pi, double tol, int* checked) {
  const auto J = ComputeBeliefJacobians<M>(p, opt, s.x, s.u, s.terrain, s.learned, pi);
  constexpr int kCols = kBeliefSize + M;
  std::array<std::array<double, kCols>, kBeliefSize> fd{}, ad{};
  for (int c = 0; c < kCols; ++c) {
    State<double> xp = s.x, xm = s.x;
    Forces<double> fp{}, fm{};
    double h;
    if (c < kBeliefSize) {
      const int idx = kBeliefStateIndex[c];
      h = 1e-6 * std::max(1.0, std::abs(s.x[idx]));
      xp[idx] += h;
      xm[idx] -= h;
    } else if (pi[c - kBeliefSize].kind == PiVariable::Kind::kState) {
      const int idx = pi[c - kBeliefSize].index;
      h = 1e-6 * std::max(1.0, std::abs(s.x[idx]));
      xp[idx] += h;
      xm[idx] -= h;
    } else {
      h = 1e-3;
      fp[pi[c - kBeliefSize].index] = h;
      fm[pi[c - kBeliefSize].index] = -h;
    }
    const auto rp = BeliefRate(p, opt, s, xp, fp);
    const auto rm = BeliefRate(p, opt, s, xm, fm);
    for (int r = 0; r < kBeliefSize; ++r) {
      // Discrete time: A = I + dt d(rate)/dx~, G = dt d(rate)/dpi.
      fd[r][c] = opt.dt * (rp[r] - rm[r]) / (2.0 * h) + (c == r ? 1.0 : 0.0);
      ad[r][c] = c < kBeliefSize ? J.A[r][c] : J.G[r][c - kBeliefSize];
    }
  }
  for (int r = 0; r < kBeliefSize; ++r) {
    double row_scale = 0.0;
    for (int c = 0; c < kCols; ++c) row_scale = std::max(row_scale, std::abs(fd[r][c]));
    for (int c = 0; c < kCols; ++c) {
      const double denom = std::max(std::abs(fd[r][c]), 1e-3 * row_scale);
      ASSERT_LE(std::abs(ad[r][c] - fd[r][c]), tol * denom)
          << "row " << r << " col " << c << " dual " << ad[r][c] << " fd " << fd[r][c];
      ++*checked;
    }
  }
}

TEST(BeliefJacobians, BaselinePiMatchesCentralDifferencesOn10000Samples) {
  const Params<double> p = DefaultParams();
  const ModelOptions opt;
  math::Rng rng(20261213);
  int checked = 0;
  for (int i = 0; i < 10000; ++i) {
    const Sample s = RandomSample(rng);
    ExpectMatchesFiniteDifferences<4>(p, opt, s, kBaselinePi, 1e-6, &checked);
    if (HasFatalFailure()) {
      ADD_FAILURE() << "sample " << i;
      return;
    }
  }
  EXPECT_EQ(checked, 10000 * 4 * 8);
}

TEST(BeliefJacobians, AllPiVariablesMatchCentralDifferences) {
  const Params<double> p = DefaultParams();
  const ModelOptions opt;
  math::Rng rng(7);
  int checked = 0;
  for (int i = 0; i < 1000; ++i) {
    ExpectMatchesFiniteDifferences<16>(p, opt, RandomSample(rng), kAllPi, 1e-6, &checked);
    if (HasFatalFailure()) return;
  }
  EXPECT_EQ(checked, 1000 * 4 * 20);
}

TEST(BeliefJacobians, KnownEntriesHaveClosedForm) {
  // At yaw = 0 and v_y = 0: d p_x+/d v_x = dt, d p_y+/d yaw = dt v_x, d v_x+/d F_x = dt (1 + cos delta~)/m.
  const Params<double> p = DefaultParams();
  const ModelOptions opt;
  State<double> x{};
  x[kVx] = 7.0;
  x[kRpm] = 3000.0;
  x[kSteer] = 100.0;
  const auto J = ComputeBeliefJacobians<4>(p, opt, x, Controls<double>{0.3, 0.0, 0.0}, TerrainInputs<double>::Flat(0.0),
                                           LearnedTerms<double>::Zero(0.0), kBaselinePi);
  EXPECT_NEAR(J.A[kBelPx][kBelVx], opt.dt, 1e-15);
  EXPECT_NEAR(J.A[kBelPy][kBelYaw], opt.dt * 7.0, 1e-14);
  EXPECT_DOUBLE_EQ(J.A[kBelYaw][kBelYaw], 1.0);
  const double wheel = 100.0 / p.steer_can_per_rad;
  EXPECT_NEAR(J.G[kBelVx][3], opt.dt * (1.0 + std::cos(wheel)) / p.mass, 1e-15);
  // d p_y+/d v_y = dt cos(yaw) = dt.
  EXPECT_NEAR(J.G[kBelPy][2], opt.dt, 1e-15);
}

TEST(BeliefJacobians, SimdBatchMatchesScalarLaneByLane) {
  using B = xsimd::batch<float>;
  constexpr size_t kLanes = B::size;
  const Params<double> pd = DefaultParams();
  const ModelOptions opt;
  math::Rng rng(11);
  std::array<Sample, kLanes> samples;
  for (auto& s : samples) s = RandomSample(rng);
  auto gather = [&](auto get) {
    alignas(64) std::array<float, kLanes> v;
    for (size_t l = 0; l < kLanes; ++l) v[l] = static_cast<float>(get(samples[l]));
    return B::load_aligned(v.data());
  };
  const Params<B> pb = ParamsAs(pd, B(0.0f));
  State<B> xb;
  for (int k = 0; k < kStateSize; ++k) xb[k] = gather([k](const Sample& s) { return s.x[k]; });
  Controls<B> ub;
  for (int k = 0; k < kControlSize; ++k) ub[k] = gather([k](const Sample& s) { return s.u[k]; });
  TerrainInputs<B> tb = TerrainInputs<B>::Flat(B(0.0f));
  for (int a = 0; a < 3; ++a) tb.normal[a] = gather([a](const Sample& s) { return s.terrain.normal[a]; });
  for (int w = 0; w < kWheelCount; ++w) tb.wheel_normal[w] = tb.normal;
  LearnedTerms<B> lb = LearnedTerms<B>::Zero(B(0.0f));
  for (int k = 0; k < kForceSize; ++k) lb.force[k] = gather([k](const Sample& s) { return s.learned.force[k]; });
  const auto Jb = ComputeBeliefJacobians<4>(pb, opt, xb, ub, tb, lb, kBaselinePi);

  const Params<float> pf = ParamsAs(pd, 0.0f);
  for (size_t l = 0; l < kLanes; ++l) {
    const Sample& s = samples[l];
    State<float> xf;
    for (int k = 0; k < kStateSize; ++k) xf[k] = static_cast<float>(s.x[k]);
    Controls<float> uf;
    for (int k = 0; k < kControlSize; ++k) uf[k] = static_cast<float>(s.u[k]);
    TerrainInputs<float> tf = TerrainInputs<float>::Flat(0.0f);
    for (int a = 0; a < 3; ++a) tf.normal[a] = static_cast<float>(s.terrain.normal[a]);
    for (int w = 0; w < kWheelCount; ++w) tf.wheel_normal[w] = tf.normal;
    LearnedTerms<float> lf = LearnedTerms<float>::Zero(0.0f);
    for (int k = 0; k < kForceSize; ++k) lf.force[k] = static_cast<float>(s.learned.force[k]);
    const auto Jf = ComputeBeliefJacobians<4>(pf, opt, xf, uf, tf, lf, kBaselinePi);
    const auto Jd = ComputeBeliefJacobians<4>(pd, opt, s.x, s.u, s.terrain, s.learned, kBaselinePi);
    for (int r = 0; r < kBeliefSize; ++r)
      for (int c = 0; c < kBeliefSize; ++c) {
        const float lane = Jb.A[r][c].get(l);
        // xsimd's vector math and libm agree to a few ulp; float vs double to float precision.
        EXPECT_NEAR(lane, Jf.A[r][c], 1e-5f * (1.0f + std::abs(Jf.A[r][c]))) << r << "," << c;
        EXPECT_NEAR(lane, Jd.A[r][c], 1e-4 * (1.0 + std::abs(Jd.A[r][c]))) << r << "," << c;
      }
  }
}

// The written-out chain rule (ComputeBeliefRatePartials) against the dual-number evaluation of the
// same functions, over every pi variable, on samples that take each branch of the model: the brake's
// full force and its damper, the damper's clamped threshold, the slip speed floor.
TEST(BeliefRatePartials, MatchDualNumbersOnEveryBranch) {
  const Params<double> p = DefaultParams();
  const ModelOptions opt;
  math::Rng rng(20261224);
  math::UniformDistribution<double> sym(-1.0, 1.0);
  int full_brake = 0, damper = 0, clamped = 0, slow = 0;
  for (int i = 0; i < 20000; ++i) {
    Sample s = RandomSample(rng);
    if (i % 4 == 1) s.x[kVx] = 0.05 * sym(rng);  // below the slip floor, and the damper
    if (i % 4 == 2) {                            // no brake pressure: the clamped threshold
      s.x[kVx] = 1e-7 * sym(rng);
      s.x[kBrake] = 0.0;
    }
    const auto J = ComputeBeliefJacobians<16>(p, opt, s.x, s.u, s.terrain, s.learned, kAllPi);
    const auto d = ComputeBeliefRatePartials(p, opt, s.x, s.u, s.terrain, s.learned.force);
    // Branch coverage, from the model's own definitions.
    const double wheel = WheelAngle(p, s.x[kSteer]);
    const double magnitude = p.brake_poly_c0 + s.x[kBrake] * p.brake_poly_c1 + s.x[kBrake] * s.x[kBrake] * p.brake_poly_c2;
    const double raw = (1.0 + std::cos(wheel)) * magnitude * (opt.dt / p.mass) * p.brake_stiffness;
    clamped += raw < 1e-6;
    (std::max(raw, 1e-6) < std::abs(s.x[kVx]) ? full_brake : damper) += 1;
    slow += s.x[kVx] < p.slip_min_speed;
    for (int r = 0; r < kBeliefSize; ++r) {
      std::array<double, 2 + 16> dual{}, analytic{};
      dual[0] = (J.A[r][kBelYaw] - (r == kBelYaw ? 1.0 : 0.0)) / opt.dt;
      dual[1] = (J.A[r][kBelVx] - (r == kBelVx ? 1.0 : 0.0)) / opt.dt;
      analytic[0] = d.state[r][RatePartialColumn(kYaw)];
      analytic[1] = d.state[r][RatePartialColumn(kVx)];
      for (int m = 0; m < 16; ++m) {
        dual[2 + m] = J.G[r][m] / opt.dt;
        analytic[2 + m] = d.Wrt(r, kAllPi[m], 0.0);
      }
      double row_scale = 0.0;
      for (double v : dual) row_scale = std::max(row_scale, std::abs(v));
      for (std::size_t c = 0; c < dual.size(); ++c)
        ASSERT_LE(std::abs(analytic[c] - dual[c]), 1e-12 * std::max(std::abs(dual[c]), 1e-3 * row_scale) + 1e-300)
            << "sample " << i << " row " << r << " column " << c << ": analytic " << analytic[c] << " dual " << dual[c];
    }
  }
  EXPECT_GT(full_brake, 1000);
  EXPECT_GT(damper, 1000);
  EXPECT_GT(clamped, 100);
  EXPECT_GT(slow, 1000);
}

TEST(ClosedLoopA, ZeroGainsGiveOpenLoopAndSpeedGainDampsVelocity) {
  const Params<double> p = DefaultParams();
  const ModelOptions opt;
  State<double> x{};
  x[kVx] = 5.0;
  x[kYaw] = 0.7;
  x[kRpm] = 2500.0;
  const auto J = ComputeBeliefJacobians<4>(p, opt, x, Controls<double>{0.4, 0.0, 0.0}, TerrainInputs<double>::Flat(0.0),
                                           LearnedTerms<double>::Zero(0.0), kBaselinePi);
  const auto open = ClosedLoopA(p, opt, x, J.A, FeedbackGains{});
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) EXPECT_DOUBLE_EQ(open[r][c], J.A[r][c]);
  const double k_speed = 2.0, k_lat = 0.3, k_yaw = 1.5;
  const auto closed = ClosedLoopA(p, opt, x, J.A, FeedbackGains::SpeedAndSteer(k_speed, k_lat, k_yaw));
  EXPECT_NEAR(closed[kBelVx][kBelVx], J.A[kBelVx][kBelVx] - opt.dt * k_speed, 1e-14);
  // Yaw row: -B_yaw (k_lat e_lat + k_yaw e_yaw), e_lat = -sin(yaw) e_x + cos(yaw) e_y.
  const double b_yaw = opt.dt * 5.0 / p.wheel_base;
  EXPECT_NEAR(closed[kBelYaw][kBelYaw], J.A[kBelYaw][kBelYaw] - b_yaw * k_yaw, 1e-14);
  EXPECT_NEAR(closed[kBelYaw][kBelPx], J.A[kBelYaw][kBelPx] + b_yaw * k_lat * std::sin(0.7), 1e-14);
  EXPECT_NEAR(closed[kBelYaw][kBelPy], J.A[kBelYaw][kBelPy] - b_yaw * k_lat * std::cos(0.7), 1e-14);
}

// Every gain nonzero, against A - B K E formed as dense matrices (Eigen): the written-out sparse
// products must give the same entries, including the rows B leaves unchanged.
TEST(ClosedLoopA, EqualsTheDenseProductForAFullGainMatrix) {
  const Params<double> p = DefaultParams();
  const ModelOptions opt;
  State<double> x{};
  x[kVx] = 6.5;
  x[kYaw] = -2.3;
  x[kSteer] = 150.0;  // CAN units: a wheel angle well off zero
  x[kRpm] = 2500.0;
  const auto J = ComputeBeliefJacobians<4>(p, opt, x, Controls<double>{0.4, 0.1, 0.2}, TerrainInputs<double>::Flat(0.0),
                                           LearnedTerms<double>::Zero(0.0), kBaselinePi);
  FeedbackGains gains;
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 4; ++c) gains.K[r][c] = 0.3 + 0.7 * r - 0.45 * c + 0.1 * r * c;
  const auto closed = ClosedLoopA(p, opt, x, J.A, gains);
  Eigen::Matrix4d A, E = Eigen::Matrix4d::Zero();
  Eigen::Matrix<double, 4, 2> B = Eigen::Matrix<double, 4, 2>::Zero();
  Eigen::Matrix<double, 2, 4> K;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) A(r, c) = J.A[r][c];
  for (int r = 0; r < 2; ++r)
    for (int c = 0; c < 4; ++c) K(r, c) = gains.K[r][c];
  const double wheel_angle = WheelAngle(p, x[kSteer]);
  B(kBelVx, 0) = opt.dt;
  B(kBelYaw, 1) = opt.dt * x[kVx] / (p.wheel_base * std::cos(wheel_angle) * std::cos(wheel_angle));
  E(0, 0) = std::cos(x[kYaw]);
  E(0, 1) = std::sin(x[kYaw]);
  E(1, 0) = -std::sin(x[kYaw]);
  E(1, 1) = std::cos(x[kYaw]);
  E(2, 2) = E(3, 3) = 1.0;
  const Eigen::Matrix4d expected = A - B * K * E;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) EXPECT_NEAR(closed[r][c], expected(r, c), 1e-13 * (1.0 + std::abs(expected(r, c)))) << r << c;
  EXPECT_GT(std::abs(closed[kBelYaw][kBelPx] - J.A[kBelYaw][kBelPx]), 1e-3);  // the yaw row did change
}

}  // namespace
}  // namespace beliefdrive::vehicle
