#include "beliefdrive/vehicle/rollout.h"

#include <Eigen/Eigenvalues>
#include <gtest/gtest.h>

#include "beliefdrive/io/error.h"

namespace beliefdrive::vehicle {
namespace {

ControlSequence Constant(double seconds, double throttle, double brake, double steering) {
  std::string text = "t,throttle,brake,steering\n";
  for (int k = 0; k * 0.02 <= seconds + 1e-9; ++k)
    text += std::to_string(k * 0.02) + "," + std::to_string(throttle) + "," + std::to_string(brake) + "," +
            std::to_string(steering) + "\n";
  return ControlsFromTable(io::ParseCsv(text, "c.csv"));
}

void ExpectRejected(const std::string& text, const std::string& needle) {
  try {
    ControlsFromTable(io::ParseCsv(text, "controls.csv"));
    FAIL() << "accepted:\n" << text;
  } catch (const io::InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("controls.csv"), std::string::npos) << m;
    EXPECT_NE(m.find(needle), std::string::npos) << m;
  }
}

TEST(Controls, BadFilesAreRejectedNamingFileAndRow) {
  ExpectRejected("t,throttle,brake\n0,1,0\n0.02,1,0\n", "missing column 'steering'");
  ExpectRejected("t,throttle,brake,steering\n0,1,0,0\n0.02,nan,0,0\n", "row 3, column throttle");
  ExpectRejected("t,throttle,brake,steering\n0,1,0,0\n0.02,1,0,0\n0.02,1,0,0\n", "row 4, column t");
  ExpectRejected("t,throttle,brake,steering\n# c\n0,1,0,0\n0.04,1,0,0\n0.03,1,0,0\n", "row 5, column t");
  ExpectRejected("t,throttle,brake,steering\n0,1,0,25\n0.02,1,0,0\n", "row 2, column steering");
  ExpectRejected("t,throttle,brake,steering\n0,1,0,0\n", "at least 2");
}

TEST(Rollout, CovarianceStaysSymmetricPsdAndGrowsFor250Steps) {
  const Params<double> p = DefaultParams();
  RolloutOptions opt;
  opt.initial_state[kVx] = 6.0;
  const Rollout r = RolloutParametric(p, Constant(5.0, 0.4, 0.0, 0.3), opt);
  ASSERT_EQ(r.t.size(), 251u);
  for (size_t k = 0; k < r.t.size(); ++k) {
    Eigen::Matrix4d P;
    for (int a = 0; a < 4; ++a)
      for (int b = 0; b < 4; ++b) P(a, b) = r.covariance[k][a][b];
    EXPECT_EQ((P - P.transpose()).cwiseAbs().maxCoeff(), 0.0) << "step " << k;
    EXPECT_GE(Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d>(P).eigenvalues()(0), -1e-12 * P.norm()) << k;
  }
  EXPECT_GT(r.covariance.back()[0][0], 100.0 * r.covariance.front()[0][0]);
  EXPECT_GE(r.min_covariance_eigenvalue, -1e-12);
}

TEST(Rollout, YawVarianceGrowsThroughSpeedNoiseWhenSteering) {
  // psi-dot = F_r depends on v_x and delta, so speed noise alone must spread the yaw while turning
  // (and not when driving straight): the coupling the baseline's A relies on.
  const Params<double> p = DefaultParams();
  RolloutOptions opt;
  opt.initial_state[kVx] = 6.0;
  opt.process_noise = {0.0, 0.0, 0.0, 0.1};
  const Rollout turning = RolloutParametric(p, Constant(5.0, 0.4, 0.0, 0.3), opt);
  const Rollout straight = RolloutParametric(p, Constant(5.0, 0.4, 0.0, 0.0), opt);
  EXPECT_GT(turning.covariance.back()[2][2], 100.0 * opt.initial_variance[2]);
  EXPECT_NEAR(straight.covariance.back()[2][2], opt.initial_variance[2], 1e-12);
  EXPECT_GT(turning.covariance.back()[2][3], 0.0);  // faster -> more yaw: positive correlation
}

TEST(Rollout, ClosedLoopGainsShrinkTheCovariance) {
  const Params<double> p = DefaultParams();
  RolloutOptions open;
  open.initial_state[kVx] = 8.0;
  RolloutOptions closed = open;
  closed.gains = FeedbackGains::SpeedAndSteer(1.0, 0.2, 1.0);
  const auto c = Constant(5.0, 0.5, 0.0, 0.0);
  const Rollout ro = RolloutParametric(p, c, open), rc = RolloutParametric(p, c, closed);
  EXPECT_LT(rc.covariance.back()[3][3], 0.5 * ro.covariance.back()[3][3]);  // speed loop
  EXPECT_LT(rc.covariance.back()[1][1], 0.5 * ro.covariance.back()[1][1]);  // lateral loop (heading north-south error)
  for (size_t k = 0; k < ro.t.size(); ++k) EXPECT_EQ(ro.state[k], rc.state[k]);  // the mean is unchanged
}

TEST(Rollout, ZeroOrderHoldOfIrregularControls) {
  const auto c = ControlsFromTable(io::ParseCsv("t,throttle,brake,steering\n0,1,0,0\n0.5,0,1,0\n1.0,0,1,0\n", "c.csv"));
  RolloutOptions opt;
  const Rollout r = RolloutParametric(DefaultParams(), c, opt);
  ASSERT_EQ(r.t.size(), 51u);
  EXPECT_GT(r.state[25][kVx], r.state[24][kVx]);   // still full throttle at t = 0.48 -> 0.5
  EXPECT_LT(r.state[50][kVx], r.state[30][kVx]);   // braking after 0.5 s
}

TEST(Rollout, RejectsInvalidOptions) {
  RolloutOptions opt;
  opt.model.dt = 0.0;
  std::string error;
  EXPECT_FALSE(opt.IsValid(&error));
  EXPECT_NE(error.find("dt"), std::string::npos);
  opt.model.dt = 0.02;
  opt.process_noise[2] = -1.0;
  EXPECT_FALSE(opt.IsValid(&error));
  EXPECT_THROW(RolloutParametric(DefaultParams(), DemoManeuver(), opt), std::invalid_argument);
}

}  // namespace
}  // namespace beliefdrive::vehicle
