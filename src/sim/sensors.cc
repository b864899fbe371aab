#include "beliefdrive/sim/sensors.h"

#include <cmath>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/terrain/layers.h"
#include "beliefdrive/terrain/normals.h"
#include "beliefdrive/vehicle/model.h"

namespace beliefdrive::sim {
namespace {

// Streams of the sensors' seed (math/rng.h).
constexpr uint64_t kPerceptionStream = 1;   // the perceived map's elevation error
constexpr uint64_t kMeasurementStream = 2;  // per-sample noise and drift

}  // namespace

namespace tl = terrain::layers;
using vehicle::kWheelCount;

bool SensorOptions::IsValid(std::string* error) const {
  const std::pair<const char*, double> values[] = {
      {"position_noise_m", position_noise_m}, {"position_drift_m_per_sqrt_s", position_drift_m_per_sqrt_s},
      {"yaw_noise_rad", yaw_noise_rad}, {"attitude_noise_rad", attitude_noise_rad},
      {"velocity_noise_m_s", velocity_noise_m_s}, {"rate_noise_rad_s", rate_noise_rad_s},
      {"height_noise_m", height_noise_m}, {"steer_noise_can", steer_noise_can},
      {"brake_noise_kpa", brake_noise_kpa}, {"rpm_noise", rpm_noise}, {"elevation_noise_m", elevation_noise_m},
      {"normal_smoothing_m", normal_smoothing_m}};
  for (const auto& [name, v] : values)
    if (!(v >= 0.0) || !std::isfinite(v)) {
      if (error) *error = fmt::format("{} must be finite and >= 0 (got {})", name, v);
      return false;
    }
  if (!(elevation_noise_length_m > 0.0) || !(brake_full_scale_kpa > 0.0)) {
    if (error) *error = "elevation_noise_length_m and brake_full_scale_kpa must be > 0";
    return false;
  }
  return true;
}

terrain::GridMap Sensors::PerceiveMap(const World& world, const SensorOptions& options, uint64_t seed) {
  const terrain::GridMap& truth = world.map;
  terrain::GridMap map(truth.frame_id(), truth.position(), truth.length(), truth.resolution());
  Eigen::MatrixXf elevation = truth.Get(tl::kElevation);
  // Smooth perception error: white noise on a coarse lattice of spacing elevation_noise_length_m,
  // bilinearly interpolated to the cells (a cheap correlated field).
  math::Rng rng(seed, kPerceptionStream);
  const double spacing = options.elevation_noise_length_m;
  const int nx = static_cast<int>(std::ceil(truth.length().x() / spacing)) + 2;
  const int ny = static_cast<int>(std::ceil(truth.length().y() / spacing)) + 2;
  Eigen::MatrixXd lattice(nx, ny);
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) lattice(i, j) = rng.Normal(0.0, options.elevation_noise_m);
  const double x0 = truth.position().x() - truth.length().x() / 2, y0 = truth.position().y() - truth.length().y() / 2;
  for (int j = 0; j < elevation.cols(); ++j)
    for (int i = 0; i < elevation.rows(); ++i) {
      const Eigen::Vector2d p = truth.PositionOf(terrain::Index(i, j));
      const double u = (p.x() - x0) / spacing, v = (p.y() - y0) / spacing;
      const int iu = std::min(static_cast<int>(u), nx - 2), iv = std::min(static_cast<int>(v), ny - 2);
      const double fu = u - iu, fv = v - iv;
      const double e = (1 - fu) * (1 - fv) * lattice(iu, iv) + fu * (1 - fv) * lattice(iu + 1, iv) +
                       (1 - fu) * fv * lattice(iu, iv + 1) + fu * fv * lattice(iu + 1, iv + 1);
      elevation(i, j) += static_cast<float>(e);
    }
  map.Add(tl::kElevation, elevation);
  terrain::NormalOptions normal_options;
  normal_options.smoothing_radius_m = options.normal_smoothing_m;
  terrain::ComputeNormals(map, normal_options);
  return map;
}

Sensors::Sensors(const World& world, const SensorOptions& options, uint64_t seed)
    : options_(options), perceived_(PerceiveMap(world, options, seed)), geometry_(vehicle::DefaultParams()),
      rng_(seed, kMeasurementStream) {
  std::string error;
  if (!options.IsValid(&error)) throw std::invalid_argument("sensor options: " + error);
}

void Sensors::QueryTerrain(const terrain::GridMap& map, const vehicle::Params<double>& geometry,
                           const vehicle::State<double>& x, Measurement* m) {
  const auto wheels = vehicle::WheelQueryPoints(geometry, x, 0.0);
  const auto nx = map.Sampler(tl::kNormalX), ny = map.Sampler(tl::kNormalY), nz = map.Sampler(tl::kNormalZ);
  const auto z = map.Sampler(tl::kElevation);
  const double c = std::cos(x[vehicle::kYaw]), s = std::sin(x[vehicle::kYaw]);
  vehicle::Vec3<double> mean{0.0, 0.0, 0.0};
  m->map_known = true;
  for (int w = 0; w < kWheelCount; ++w) {
    const double qx = wheels[w][0], qy = wheels[w][1];
    double n[3] = {nx.Interpolate(qx, qy), ny.Interpolate(qx, qy), nz.Interpolate(qx, qy)};
    double ground = z.Interpolate(qx, qy);
    if (!std::isfinite(n[0]) || !std::isfinite(n[1]) || !std::isfinite(n[2]) || !std::isfinite(ground)) {
      m->map_known = false;
      n[0] = 0.0, n[1] = 0.0, n[2] = 1.0;
      ground = x[vehicle::kPz];
    }
    // World-frame normal rotated by -yaw into the yaw-aligned body frame.
    m->wheel_normal[w] = {c * n[0] + s * n[1], -s * n[0] + c * n[1], n[2]};
    m->wheel_ground_z[w] = ground;
    for (int a = 0; a < 3; ++a) mean[a] += 0.25 * m->wheel_normal[w][a];
  }
  const double norm = std::sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2]);
  for (int a = 0; a < 3; ++a) m->normal[a] = mean[a] / norm;
}

Measurement Sensors::Measure(const PlantState& truth) {
  using namespace vehicle;
  Measurement m;
  m.t = truth.t;
  const double dt = std::max(0.0, truth.t - last_t_);
  last_t_ = truth.t;
  auto noisy = [&](double v, double sigma) { return v + sigma * rng_.Normal(); };
  for (double& d : drift_) d += options_.position_drift_m_per_sqrt_s * std::sqrt(dt) * rng_.Normal();
  State<double> e = truth.x;
  e[kPx] = noisy(e[kPx] + drift_[0], options_.position_noise_m);
  e[kPy] = noisy(e[kPy] + drift_[1], options_.position_noise_m);
  e[kYaw] = noisy(e[kYaw], options_.yaw_noise_rad);
  e[kVx] = noisy(e[kVx], options_.velocity_noise_m_s);
  e[kVy] = noisy(e[kVy], options_.velocity_noise_m_s);
  e[kYawRate] = noisy(e[kYawRate], options_.rate_noise_rad_s);
  e[kPz] = noisy(e[kPz], options_.height_noise_m);
  e[kRoll] = noisy(e[kRoll], options_.attitude_noise_rad);
  e[kPitch] = noisy(e[kPitch], options_.attitude_noise_rad);
  e[kVz] = noisy(e[kVz], options_.velocity_noise_m_s);
  e[kRollRate] = noisy(e[kRollRate], options_.rate_noise_rad_s);
  e[kPitchRate] = noisy(e[kPitchRate], options_.rate_noise_rad_s);
  m.steer_can = noisy(truth.steer_can, options_.steer_noise_can);
  m.brake_pressure_kpa = std::max(0.0, noisy(truth.brake_pressure_kpa, options_.brake_noise_kpa));
  m.rpm = std::max(0.0, noisy(truth.rpm, options_.rpm_noise));
  // CAN-derived entries of the estimate come from the CAN channels.
  e[kSteer] = m.steer_can;
  e[kRpm] = m.rpm;
  e[kBrake] = m.brake_pressure_kpa / options_.brake_full_scale_kpa;
  m.estimate = e;
  QueryTerrain(perceived_, geometry_, e, &m);
  return m;
}

}  // namespace beliefdrive::sim
