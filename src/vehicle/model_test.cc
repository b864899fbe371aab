// Behaviour of the parametric model against closed-form expectations.
#include "beliefdrive/vehicle/model.h"

#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "beliefdrive/math/rng.h"

namespace beliefdrive::vehicle {
namespace {

class ModelTest : public ::testing::Test {
 protected:
  Params<double> p = DefaultParams();
  ModelOptions opt;
  TerrainInputs<double> flat = TerrainInputs<double>::Flat(0.0);
  LearnedTerms<double> none = LearnedTerms<double>::Zero(0.0);

  State<double> Rest() const {
    State<double> x{};
    x[kRpm] = p.rpm_idle;
    return x;
  }
  State<double> Run(State<double> x, const Controls<double>& u, int steps) const {
    for (int i = 0; i < steps; ++i) x = Step(p, opt, x, u, flat, none);
    return x;
  }
};

TEST_F(ModelTest, GammaIsTanhOfQuadraticTimesScale) {
  EXPECT_DOUBLE_EQ(Gamma(0.5, 2.0, 0.3, -4.0), std::tanh(2.0 * 0.5 + 0.3 * 0.25) * -4.0);
  EXPECT_DOUBLE_EQ(Gamma(0.0, 2.0, 0.3, -4.0), 0.0);
}

TEST_F(ModelTest, ForcesMatchPaperFormulasAtAHandPickedState) {
  State<double> x = Rest();
  x[kVx] = 6.0;
  x[kVy] = 0.4;
  x[kYawRate] = 0.2;
  x[kRpm] = 4000.0;
  x[kBrake] = 0.1;
  x[kSteer] = 120.0;
  TerrainInputs<double> t = flat;
  t.normal = {0.1, -0.05, std::sqrt(1.0 - 0.01 - 0.0025)};
  const Controls<double> u{0.6, 0.0, 0.2};
  const auto f = ParametricForces(p, opt, x, u, t);
  const double e = 4.0;
  const double pe = p.engine_poly_c0 + p.engine_poly_c1 * e + p.engine_poly_c2 * e * e;
  const double pu = p.throttle_poly_c1 * 0.6 + p.throttle_poly_c2 * 0.36;
  const double brake = p.brake_poly_c1 * 0.1 + p.brake_poly_c2 * 0.01;  // |v_x| far above the damper threshold
  const double beta = p.rolling_coulomb * std::tanh(6.0 / p.rolling_speed_scale) + p.rolling_viscous * 6.0;
  EXPECT_NEAR(f[kFx], (pe * pu - brake - beta) * t.normal[2], 1e-9);
  const double wheel = 120.0 / p.steer_can_per_rad;
  const double alpha_f = std::atan((0.4 + p.cg_to_front * 0.2) / 6.0) - wheel;
  const double alpha_r = std::atan((0.4 - p.cg_to_rear * 0.2) / 6.0);
  EXPECT_NEAR(f[kFyFront], p.tire_d * std::sin(p.tire_c * std::tanh(p.tire_b * alpha_f)) * t.normal[2], 1e-9);
  EXPECT_NEAR(f[kFyRear], p.tire_d * std::sin(p.tire_c * std::tanh(p.tire_b * alpha_r)) * t.normal[2], 1e-9);
  EXPECT_NEAR(f[kFr], 6.0 / p.wheel_base * wheel * p.yaw_gain - p.yaw_damping * 0.2, 1e-12);
  // Left turn: front slip angle negative, lateral force positive (to the left).
  EXPECT_LT(alpha_f, 0.0);
  EXPECT_GT(f[kFyFront], 0.0);
}

TEST_F(ModelTest, FullThrottleFromRestAcceleratesMonotonicallyForThreeSeconds) {
  State<double> x = Rest();
  double previous = x[kVx];
  for (int i = 0; i < 150; ++i) {
    x = Step(p, opt, x, Controls<double>{1.0, 0.0, 0.0}, flat, none);
    ASSERT_GT(x[kVx], previous) << "step " << i;
    previous = x[kVx];
  }
  EXPECT_GT(x[kVx], 5.0);
  EXPECT_NEAR(x[kPy], 0.0, 1e-12);
}

TEST_F(ModelTest, FullBrakeFromFiveMetresPerSecondStopsWithoutReversing) {
  State<double> x = Rest();
  x[kVx] = 5.0;
  double min_vx = x[kVx];
  for (int i = 0; i < 250; ++i) {
    x = Step(p, opt, x, Controls<double>{0.0, 1.0, 0.0}, flat, none);
    min_vx = std::min(min_vx, x[kVx]);
  }
  EXPECT_GE(min_vx, -0.05);
  EXPECT_NEAR(x[kVx], 0.0, 0.01);
}

TEST_F(ModelTest, BrakeDamperNeverFlipsSpeedInOneStep) {
  for (double v : {1e-4, 0.01, 0.05, 0.2, -0.05}) {
    State<double> x = Rest();
    x[kVx] = v;
    x[kBrake] = 1.0;
    const auto next = Step(p, opt, x, Controls<double>{0.0, 1.0, 0.0}, flat, none);
    EXPECT_GE(next[kVx] * v, -1e-12) << "v = " << v;
    EXPECT_LT(std::abs(next[kVx]), std::abs(v)) << "v = " << v;
  }
}

TEST_F(ModelTest, BrakeRisesSlowerThanItFalls) {
  State<double> x = Rest();
  const auto rise = DelayDerivatives(p, opt, x, Controls<double>{0.0, 1.0, 0.0}, none);
  x[kBrake] = 1.0;
  const auto fall = DelayDerivatives(p, opt, x, Controls<double>{0.0, 0.0, 0.0}, none);
  EXPECT_GT(rise.brake_rate, 0.0);
  EXPECT_LT(fall.brake_rate, 0.0);
  EXPECT_LT(rise.brake_rate, -fall.brake_rate);
}

TEST_F(ModelTest, ConstantSteeringGivesSteadyKinematicYawRate) {
  for (double command : {0.3, -0.3}) {
    // Cruise at ~6 m/s with the throttle that holds it, then steer.
    State<double> x = Rest();
    x[kVx] = 6.0;
    x[kRpm] = 2100.0;
    const Controls<double> u{0.3, 0.0, command};
    x = Run(x, u, 1500);  // 30 s: speed settles where throttle balances drag and cornering losses
    const double r1 = x[kYawRate];
    x = Run(x, u, 50);
    const double r2 = x[kYawRate];
    EXPECT_NEAR(r1, r2, 0.01 * std::abs(r2)) << "yaw rate not steady";
    EXPECT_GT(x[kVx], 2.0);
    EXPECT_EQ(std::signbit(r2), std::signbit(command));
    const double kinematic = x[kVx] * WheelAngle(p, x[kSteer]) / p.wheel_base;
    EXPECT_NEAR(r2, kinematic, 0.25 * std::abs(kinematic));
    std::printf("steer %.2f: v_x %.2f m/s, yaw rate %.4f rad/s, kinematic %.4f\n", command, x[kVx], r2, kinematic);
  }
}

TEST_F(ModelTest, UphillNormalDeceleratesAndSideSlopePushesDownhill) {
  State<double> x = Rest();
  x[kVx] = 5.0;
  x[kRpm] = 2000.0;
  const Controls<double> u{0.0, 0.0, 0.0};
  const double slope = 0.2;
  TerrainInputs<double> up = flat;  // ground rising ahead: normal tilts backwards
  up.normal = {-std::sin(slope), 0.0, std::cos(slope)};
  const auto d_flat = StateDerivative(p, opt, x, u, flat, none);
  const auto d_up = StateDerivative(p, opt, x, u, up, none);
  EXPECT_LT(d_up.xdot[kVx], d_flat.xdot[kVx] - 0.9 * 9.81 * std::sin(slope));
  TerrainInputs<double> side = flat;  // ground rising to the left
  side.normal = {0.0, -std::sin(slope), std::cos(slope)};
  EXPECT_LT(StateDerivative(p, opt, x, u, side, none).xdot[kVy], -1.0);
}

TEST_F(ModelTest, SuspensionSettlesOnGroundAndTiltsWithIt) {
  State<double> x = Rest();
  x[kPz] = 0.3;
  TerrainInputs<double> t = TerrainInputs<double>::Flat(0.0, 0.1);
  for (int i = 0; i < 500; ++i) x = Step(p, opt, x, Controls<double>{0.0, 0.0, 0.0}, t, none);
  EXPECT_NEAR(x[kPz], 0.1, 1e-6);
  EXPECT_NEAR(x[kRoll], 0.0, 1e-9);
  // Left wheels 0.1 m higher than right: roll -> atan2(0.1, track) in the small-angle model.
  t.ground_z = {0.1, 0.0, 0.1, 0.0};
  x = Rest();
  for (int i = 0; i < 1000; ++i) x = Step(p, opt, x, Controls<double>{0.0, 0.0, 0.0}, t, none);
  EXPECT_NEAR(std::sin(x[kRoll]), 0.1 / (2.0 * p.half_track), 1e-4);
  EXPECT_NEAR(x[kPz], 0.05, 1e-3);
  const auto susp = Suspension(p, x, t);
  for (int w = 0; w < kWheelCount; ++w) EXPECT_NEAR(susp.force_up[w], 0.0, 5.0);
}

TEST_F(ModelTest, WheelForcesFollowPaperFormula) {
  State<double> x = Rest();
  x[kPz] = -0.02;  // compressed by 2 cm
  x[kPitch] = 0.05;
  x[kRoll] = -0.03;
  x[kSteer] = 200.0;
  TerrainInputs<double> t = flat;
  for (auto& n : t.wheel_normal) n = {0.1, 0.2, std::sqrt(0.95)};
  const auto susp = Suspension(p, x, t);
  const auto wf = ComputeWheelForces(p, x, t, susp);
  const double d = 200.0 / p.steer_can_per_rad;
  const auto& n = t.wheel_normal[kFrontLeft];
  const double fu = susp.force_up[kFrontLeft];
  EXPECT_NEAR(wf.front[kFrontLeft], fu / n[2] * (n[0] * std::cos(d) + n[1] * std::sin(d) - n[2] * 0.05), 1e-9);
  EXPECT_NEAR(wf.side[kFrontLeft], fu / n[2] * (-n[0] * std::sin(d) + n[1] * std::cos(d) + n[2] * -0.03), 1e-9);
  // Rear wheels are not steered.
  const double fr = susp.force_up[kRearRight];
  EXPECT_NEAR(wf.front[kRearRight], fr / n[2] * (n[0] - n[2] * 0.05), 1e-9);
}

TEST_F(ModelTest, RolloverMetricClosedForm) {
  State<double> x = Rest();
  EXPECT_DOUBLE_EQ(Rollover(p, x), 1.0);
  x[kRoll] = 0.2;
  const double s = p.cg_height / p.half_track * std::sin(0.2);
  EXPECT_NEAR(Rollover(p, x), std::cos(0.2) - s, 1e-12);
  // Tip-over on a side slope at rest when tan(roll) = half_track / cg_height.
  x[kRoll] = std::atan(p.half_track / p.cg_height);
  EXPECT_NEAR(Rollover(p, x), 0.0, 1e-12);
  // Fast cornering lowers the metric.
  x[kRoll] = 0.0;
  x[kVx] = 12.0;
  x[kSteer] = 300.0;
  EXPECT_LT(Rollover(p, x), 0.5);
}

TEST_F(ModelTest, WheelQueryPointsAtIdentityPose) {
  State<double> x = Rest();
  x[kPx] = 10.0;
  x[kPy] = -2.0;
  const auto q = WheelQueryPoints(p, x, 0.32);
  EXPECT_NEAR(q[kFrontLeft][0], 10.0 + p.cg_to_front + 0.32, 1e-12);
  EXPECT_NEAR(q[kFrontLeft][1], -2.0 + p.half_track, 1e-12);
  EXPECT_NEAR(q[kRearRight][0], 10.0 - p.cg_to_rear + 0.32, 1e-12);
  EXPECT_NEAR(q[kRearRight][1], -2.0 - p.half_track, 1e-12);
  x[kYaw] = M_PI / 2;  // facing north: forward offsets move along +y
  const auto r = WheelQueryPoints(p, x, 0.0);
  EXPECT_NEAR(r[kFrontLeft][0], 10.0 - p.half_track, 1e-12);
  EXPECT_NEAR(r[kFrontLeft][1], -2.0 + p.cg_to_front, 1e-12);
}

TEST_F(ModelTest, SteeringTracksCommandWithDelay) {
  State<double> x = Rest();
  const Controls<double> u{0.0, 0.0, 0.5};
  x = Run(x, u, 5);
  EXPECT_GT(x[kSteer], 0.0);
  EXPECT_LT(x[kSteer], 0.5 * p.steer_command_can * 0.8);  // still lagging after 0.1 s
  x = Run(x, u, 100);
  EXPECT_NEAR(x[kSteer], 0.5 * p.steer_command_can, 1.0);
}

TEST_F(ModelTest, LearnedTermsEnterWhereConfigured) {
  State<double> x = Rest();
  x[kVx] = 3.0;
  LearnedTerms<double> l = none;
  l.force[kFx] = 1450.0;
  l.derivative[kVy] = 0.5;
  l.rpm_rate = 123.0;
  l.steer_accel = 7.0;
  ModelOptions learned_opt = opt;
  learned_opt.learned_engine = true;
  learned_opt.learned_steer = true;
  const Controls<double> u{0.0, 0.0, 0.0};
  const auto base = StateDerivative(p, opt, x, u, flat, none);
  const auto with = StateDerivative(p, learned_opt, x, u, flat, l);
  EXPECT_NEAR(with.xdot[kVx] - base.xdot[kVx], 2.0 * 1450.0 / p.mass, 1e-9);  // (1 + cos 0) F_x / m
  EXPECT_NEAR(with.xdot[kVy] - base.xdot[kVy], 0.5, 1e-12);
  EXPECT_DOUBLE_EQ(with.xdot[kRpm], 123.0);
  EXPECT_DOUBLE_EQ(with.xdot[kSteerRate], 7.0);  // restoring term is zero at delta = u = 0
}

TEST_F(ModelTest, SimdBatchStepMatchesScalar) {
  using B = xsimd::batch<float>;
  const Params<B> pb = ParamsAs(p, B(0.0f));
  const Params<float> pf = ParamsAs(p, 0.0f);
  math::Rng rng(3);
  math::UniformDistribution<float> sym(-1.0f, 1.0f);
  alignas(64) float lanes[kStateSize][B::size];
  for (int k = 0; k < kStateSize; ++k)
    for (size_t l = 0; l < B::size; ++l) lanes[k][l] = sym(rng);
  for (size_t l = 0; l < B::size; ++l) {
    lanes[kVx][l] = 8.0f * lanes[kVx][l] + 4.0f;
    lanes[kRpm][l] = 3000.0f + 1000.0f * lanes[kRpm][l];
    lanes[kBrake][l] = 0.5f + 0.5f * lanes[kBrake][l];
    lanes[kSteer][l] *= 300.0f;
  }
  State<B> xb;
  for (int k = 0; k < kStateSize; ++k) xb[k] = B::load_aligned(lanes[k]);
  const Controls<B> ub{B(0.5f), B(0.1f), B(-0.3f)};
  const auto nb = Step(pb, opt, xb, ub, TerrainInputs<B>::Flat(B(0.0f)), LearnedTerms<B>::Zero(B(0.0f)));
  for (size_t l = 0; l < B::size; ++l) {
    State<float> xf;
    for (int k = 0; k < kStateSize; ++k) xf[k] = lanes[k][l];
    const auto nf = Step(pf, opt, xf, Controls<float>{0.5f, 0.1f, -0.3f}, TerrainInputs<float>::Flat(0.0f),
                         LearnedTerms<float>::Zero(0.0f));
    for (int k = 0; k < kStateSize; ++k)
      EXPECT_NEAR(nb[k].get(l), nf[k], 2e-6f * (1.0f + std::abs(nf[k]))) << kStateNames[k] << " lane " << l;
  }
}

}  // namespace
}  // namespace beliefdrive::vehicle
