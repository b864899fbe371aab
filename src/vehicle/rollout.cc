#include "beliefdrive/vehicle/rollout.h"

#include <cmath>

#include <Eigen/Eigenvalues>
#include <fmt/format.h>

#include "beliefdrive/belief/propagate.h"
#include "beliefdrive/io/csv.h"
#include "beliefdrive/io/error.h"

namespace beliefdrive::vehicle {

ControlSequence ControlsFromTable(const io::CsvTable& table) {
  const std::string& source = table.source;
  ControlSequence c;
  c.source = source;
  c.t = table.Column("t");
  c.throttle = table.Column("throttle");
  c.brake = table.Column("brake");
  c.steering = table.Column("steering");
  if (c.t.size() < 2) throw io::InputError(source, "", fmt::format("need at least 2 control rows, found {}", c.t.size()));
  auto check_range = [&](const std::vector<double>& v, const char* name, double lo, double hi) {
    for (size_t r = 0; r < v.size(); ++r)
      if (v[r] < lo || v[r] > hi)
        throw io::InputError(source, fmt::format("row {}, column {}", table.line[r], name),
                             fmt::format("{} outside [{}, {}] (wrong units?)", v[r], lo, hi));
  };
  check_range(c.throttle, "throttle", 0.0, 1.0);
  check_range(c.brake, "brake", 0.0, 1.0);
  check_range(c.steering, "steering", -1.0, 1.0);
  for (size_t r = 1; r < c.t.size(); ++r)
    if (!(c.t[r] > c.t[r - 1]))
      throw io::InputError(source, fmt::format("row {}, column t", table.line[r]),
                           fmt::format("time {} does not increase (previous {})", c.t[r], c.t[r - 1]));
  return c;
}

ControlSequence LoadControlsCsv(const std::string& path) { return ControlsFromTable(io::ReadCsv(path)); }

bool RolloutOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (!(model.dt > 0.0) || !std::isfinite(model.dt)) return fail(fmt::format("dt must be > 0 (got {})", model.dt));
  for (int i = 0; i < kBeliefSize; ++i) {
    if (!(initial_variance[i] >= 0.0) || !std::isfinite(initial_variance[i]))
      return fail(fmt::format("initial_variance[{}] must be finite and >= 0", i));
    if (!(process_noise[i] >= 0.0) || !std::isfinite(process_noise[i]))
      return fail(fmt::format("process_noise[{}] must be finite and >= 0", i));
  }
  for (double v : initial_state)
    if (!std::isfinite(v)) return fail("initial_state must be finite");
  return true;
}

Rollout RolloutParametric(const Params<double>& params, const ControlSequence& controls, const RolloutOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("rollout options: " + error);
  const double dt = options.model.dt;
  const auto terrain = TerrainInputs<double>::Flat(0.0);
  const auto learned = LearnedTerms<double>::Zero(0.0);
  Mat<double, kBeliefSize> Q{}, P{};
  for (int i = 0; i < kBeliefSize; ++i) {
    Q[i][i] = options.process_noise[i];
    P[i][i] = options.initial_variance[i];
  }
  State<double> x = options.initial_state;
  if (x[kRpm] == 0.0) x[kRpm] = params.rpm_idle;

  Rollout out;
  const double t0 = controls.t.front();
  const auto steps = static_cast<size_t>(std::floor((controls.t.back() - t0) / dt + 1e-9)) + 1;
  size_t row = 0;
  double min_eig = std::numeric_limits<double>::infinity();
  for (size_t k = 0; k < steps; ++k) {
    const double t = t0 + static_cast<double>(k) * dt;
    while (row + 1 < controls.t.size() && controls.t[row + 1] <= t + 1e-12) ++row;
    const Controls<double> u{controls.throttle[row], controls.brake[row], controls.steering[row]};
    const auto d = StateDerivative(params, options.model, x, u, terrain, learned);
    out.t.push_back(t);
    out.state.push_back(x);
    out.forces.push_back(d.total);
    out.covariance.push_back(P);
    out.rollover.push_back(Rollover(params, x));
    Eigen::Matrix4d Pe;
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) Pe(r, c) = P[r][c];
    min_eig = std::min(min_eig, Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d>(Pe, Eigen::EigenvaluesOnly).eigenvalues()(0));
    // Advance: covariance with A (open or closed loop) at the current mean, then the mean.
    const auto J = ComputeBeliefJacobians<4>(params, options.model, x, u, terrain, learned, kBaselinePi);
    const auto A = ClosedLoopA(params, options.model, x, J.A, options.gains);
    P = belief::Propagate(P, A, Q, dt);
    for (int i = 0; i < kStateSize; ++i) x[i] += dt * d.xdot[i];
  }
  out.min_covariance_eigenvalue = min_eig;
  return out;
}

std::vector<std::string> RolloutColumns() {
  std::vector<std::string> cols = {"t"};
  for (const char* s : kStateNames) cols.emplace_back(s);
  for (const char* f : kForceNames) cols.emplace_back(f);
  cols.emplace_back("rollover");
  static constexpr std::array<const char*, kBeliefSize> kBel = {"p_x", "p_y", "yaw", "v_x"};
  for (int r = 0; r < kBeliefSize; ++r)
    for (int c = r; c < kBeliefSize; ++c) cols.push_back(fmt::format("cov_{}_{}", kBel[r], kBel[c]));
  return cols;
}

void WriteRolloutCsv(const std::string& path, const Rollout& rollout) {
  const auto names = RolloutColumns();
  std::vector<std::vector<double>> cols(names.size());
  for (size_t k = 0; k < rollout.t.size(); ++k) {
    size_t c = 0;
    cols[c++].push_back(rollout.t[k]);
    for (int i = 0; i < kStateSize; ++i) cols[c++].push_back(rollout.state[k][i]);
    for (int i = 0; i < kForceSize; ++i) cols[c++].push_back(rollout.forces[k][i]);
    cols[c++].push_back(rollout.rollover[k]);
    for (int r = 0; r < kBeliefSize; ++r)
      for (int cc = r; cc < kBeliefSize; ++cc) cols[c++].push_back(rollout.covariance[k][r][cc]);
  }
  io::WriteCsv(path, names, cols);
}

}  // namespace beliefdrive::vehicle

namespace beliefdrive::vehicle {

ControlSequence DemoManeuver(double seconds) {
  io::CsvTable table;
  table.source = "<demo manoeuvre>";
  table.header = {"t", "throttle", "brake", "steering"};
  table.columns.assign(4, {});
  const double dt = 0.02;
  const auto n = static_cast<size_t>(std::round(seconds / dt)) + 1;
  for (size_t k = 0; k < n; ++k) {
    const double t = static_cast<double>(k) * dt;
    const double f = t / seconds;  // phase of the manoeuvre in [0, 1]
    double throttle = 0.0, brake = 0.0, steering = 0.0;
    if (f < 0.25) {
      throttle = 1.0;
    } else if (f < 0.5) {
      throttle = 0.35;
      steering = 0.4;
    } else if (f < 0.75) {
      throttle = 0.35;
      steering = -0.4;
    } else {
      brake = 1.0;
    }
    table.columns[0].push_back(t);
    table.columns[1].push_back(throttle);
    table.columns[2].push_back(brake);
    table.columns[3].push_back(steering);
    table.line.push_back(k + 2);
  }
  return ControlsFromTable(table);
}

std::string SummarizeRollout(const Rollout& r) {
  if (r.t.empty()) return "empty rollout";
  const auto& last = r.state.back();
  double vmax = 0.0, yaw_rate_max = 0.0, rollover_min = 1e9;
  for (size_t k = 0; k < r.t.size(); ++k) {
    vmax = std::max(vmax, r.state[k][kVx]);
    yaw_rate_max = std::max(yaw_rate_max, std::abs(r.state[k][kYawRate]));
    rollover_min = std::min(rollover_min, r.rollover[k]);
  }
  const auto& P = r.covariance.back();
  return fmt::format(
      "{} steps over {:.2f} s: final position ({:.2f}, {:.2f}) m, yaw {:.3f} rad, v_x {:.3f} m/s; "
      "peak v_x {:.2f} m/s, peak |yaw rate| {:.3f} rad/s, min rollover metric {:.3f}; "
      "final sigma_x {:.3f} m, sigma_y {:.3f} m, sigma_v {:.3f} m/s; min covariance eigenvalue {:.3g}",
      r.t.size(), r.t.back() - r.t.front(), last[kPx], last[kPy], last[kYaw], last[kVx], vmax, yaw_rate_max,
      rollover_min, std::sqrt(P[0][0]), std::sqrt(P[1][1]), std::sqrt(P[3][3]), r.min_covariance_eigenvalue);
}

}  // namespace beliefdrive::vehicle
