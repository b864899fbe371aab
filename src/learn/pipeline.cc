#include "beliefdrive/learn/pipeline.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string_view>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <numeric>
#include <set>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/json.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/math/rng.h"

namespace beliefdrive::learn {

namespace fs = std::filesystem;
using torch::Tensor;

namespace {

/// Model channels without rpm (for logs without an engine speed).
std::vector<ChannelId> ChannelsWithout(ChannelId drop) {
  std::vector<ChannelId> out;
  for (ChannelId c : ModelChannels())
    if (c != drop) out.push_back(c);
  return out;
}

/// Linear-interpolated quantile (numpy's default) of unsorted values; 0 for none.
double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double pos = q * static_cast<double>(v.size() - 1);
  const size_t lo = static_cast<size_t>(std::floor(pos));
  const size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (pos - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

double Mean(const std::vector<double>& v) {
  return v.empty() ? 0.0 : std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
}

// "distance" + infix + "_m", "rpm" + infix: the summary key (infix "_error") and the CSV column (infix "").
std::string FinalErrorLabel(size_t k, std::string_view infix) {
  const auto& n = kFinalErrorNames[k];
  return fmt::format("{}{}{}{}", n.variable, infix, *n.unit ? "_" : "", n.unit);
}

using io::JsonNumber;
using io::JsonString;

std::string SummaryObject(const EvalSummary& s, const std::string& indent) {
  std::string o = "{\n";
  auto field = [&](const std::string& key, const std::string& value, bool last = false) {
    o += fmt::format("{}  \"{}\": {}{}\n", indent, key, value, last ? "" : ",");
  };
  auto array = [&](const auto& values) {
    std::string a = "[";
    for (size_t i = 0; i < values.size(); ++i) a += (i ? ", " : "") + JsonNumber(values[i]);
    return a + "]";
  };
  field("model", JsonString(s.model));
  field("trajectories", fmt::format("{}", s.trajectories));
  field("horizon_steps", fmt::format("{}", s.horizon_steps));
  field("median_nll", JsonNumber(s.median_nll));
  field("mean_nll", JsonNumber(s.mean_nll));
  field("p25_nll", JsonNumber(s.p25_nll));
  field("p75_nll", JsonNumber(s.p75_nll));
  field("median_loss", JsonNumber(s.median_loss));
  field("mean_loss", JsonNumber(s.mean_loss));
  field("coverage_68", JsonNumber(s.coverage_68));
  field("coverage_95", JsonNumber(s.coverage_95));
  field("coverage_68_by_step", array(s.coverage_68_by_step));
  field("coverage_95_by_step", array(s.coverage_95_by_step));
  field("marginal_variables", "[\"p_x\", \"p_y\", \"yaw\", \"v_x\"]");
  field("marginal_coverage_1sigma", array(s.marginal_1sigma));
  field("marginal_coverage_2sigma", array(s.marginal_2sigma));
  // median_final_distance_error_m, ...; null for a channel the logs do not have (rpm).
  for (size_t k = 0; k < kFinalErrorNames.size(); ++k) {
    field(fmt::format("median_final_{}", FinalErrorLabel(k, "_error")), JsonNumber(s.median_final_error[k]));
    field(fmt::format("mean_final_{}", FinalErrorLabel(k, "_error")), JsonNumber(s.mean_final_error[k]));
  }
  field("jittered_covariances", fmt::format("{}", s.jittered), true);
  return o + indent + "}";
}

/// Wraps an angle difference to (-pi, pi].
Tensor WrapAngle(const Tensor& a) { return torch::atan2(torch::sin(a), torch::cos(a)); }

}  // namespace

bool ModelReadsRpm(const ModelConfig& config) {
  return config.structure.dynamics == Dynamics::kVehicle && config.delay.engine != EngineDelay::kNone;
}

ModelConfig SharedLoaderConfig(const std::vector<ModelConfig>& configs, double* history_s) {
  if (configs.empty()) throw std::invalid_argument("SharedLoaderConfig: no models");
  ModelConfig loader = configs.front();
  double history = 0.0;
  for (const ModelConfig& c : configs) {
    if (std::abs(c.dt - loader.dt) > 1e-12)
      throw std::invalid_argument("the models have different dt; evaluate them separately");
    if (c.HasInitNetwork()) history = std::max(history, c.init.tau);
    if (ModelReadsRpm(c)) loader = c;
  }
  if (history_s != nullptr) *history_s = history;
  return loader;
}

double ChiSquare4Quantile(double p) {
  if (!(p > 0.0 && p < 1.0)) throw std::invalid_argument("ChiSquare4Quantile: p must be in (0, 1)");
  // CDF of chi^2 with 4 dof: 1 - exp(-x/2) (1 + x/2); monotone, so bisection on [0, 200].
  double lo = 0.0, hi = 200.0;
  for (int i = 0; i < 200; ++i) {
    const double mid = 0.5 * (lo + hi);
    const double cdf = 1.0 - std::exp(-0.5 * mid) * (1.0 + 0.5 * mid);
    (cdf < p ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

DatasetOptions DatasetOptionsFor(const ModelConfig& config, double horizon_s, double history_s) {
  DatasetOptions o;
  o.dt = config.dt;
  o.horizon_s = horizon_s;
  o.history_s = std::max(0.0, history_s);
  o.load.required = ChannelsWithout(kChRpm);  // rpm: checked against the config after loading
  o.load.load_all_mapped = false;
  return o;
}

Dataset LoadModelDataset(const std::vector<std::string>& paths, const std::string& mapping_path,
                         const ModelConfig& config, const DatasetOptions& dataset_options) {
  const ColumnMapping mapping = mapping_path.empty() ? SimulatorColumnMapping() : LoadColumnMapping(mapping_path);
  DatasetOptions options = dataset_options;
  options.load.required = ChannelsWithout(kChRpm);
  // A mapping that declares rpm absent passes the loader; MakeBatch then rejects a model that needs it.
  if (ModelReadsRpm(config)) options.load.required.push_back(kChRpm);
  return LoadDataset(paths, mapping, options);
}

TrajectoryBatch MakeBatch(const Dataset& dataset, const ModelConfig& config, int horizon_steps,
                          std::vector<TrajectoryOrigin>* origins) {
  const TrajectoryOptions topt = dataset.options.Trajectory();
  const int Hd = topt.history_steps, Td = topt.horizon_steps, L = topt.length();
  const int T = horizon_steps <= 0 ? Td : horizon_steps;
  if (T > Td)
    throw std::invalid_argument(fmt::format("MakeBatch: horizon {} steps exceeds the dataset's {}", T, Td));
  if (dataset.logs.empty()) throw std::invalid_argument("MakeBatch: the dataset has no logs");
  // Every model channel must be in every log; rpm may be absent when the model does not read it.
  const bool has_rpm = dataset.Has(kChRpm);
  for (ChannelId c : ModelChannels()) {
    if (dataset.Has(c) || (c == kChRpm && !ModelReadsRpm(config))) continue;
    std::string log = "the dataset";
    for (const auto& info : dataset.logs)
      if (!info.Has(c)) {
        log = info.source;
        break;
      }
    throw io::InputError(log, fmt::format("channel '{}'", ChannelName(c)),
                         c == kChRpm ? "the model needs engine RPM ('rpm') and the log has none; use a model "
                                       "config with delay.engine: none, or map the column"
                                     : "the model needs this channel and the log does not provide it");
  }
  const int H = config.HasInitNetwork() ? static_cast<int>(std::llround(config.init.tau / config.dt)) : 0;
  if (H > Hd)
    throw std::invalid_argument(fmt::format("MakeBatch: the model's tau = {} s needs {} history steps, the dataset "
                                            "has {} (load it with a longer history)", config.init.tau, H, Hd));
  if (std::abs(dataset.options.dt - config.dt) > 1e-12)
    throw std::invalid_argument(fmt::format("MakeBatch: dataset dt {} s differs from the model's {} s",
                                            dataset.options.dt, config.dt));

  const std::vector<ChannelId> channels = has_rpm ? ModelChannels() : ChannelsWithout(kChRpm);
  const std::vector<Window> windows = TrajectoryWindows(dataset.segments, topt);
  if (windows.empty())
    throw io::InputError("the dataset", "trajectories",
                         fmt::format("no segment holds a whole trajectory of {} rows ({} s history + {} s horizon)", L,
                                     dataset.options.history_s, dataset.options.horizon_s));
  const auto N = static_cast<int64_t>(windows.size());
  Tensor raw = torch::empty({N, L, static_cast<int64_t>(channels.size())}, torch::kFloat64);
  GatherWindows(dataset.segments, windows, 0, windows.size(), L, channels, raw.data_ptr<double>());
  if (!has_rpm) {  // a zero rpm column; the model replaces it (engine absent)
    const int64_t at = kChRpm;
    raw = torch::cat({raw.slice(2, 0, at), torch::zeros({N, L, 1}, torch::kFloat64), raw.slice(2, at)}, 2);
  }
  TrajectoryBatch b;
  b.rpm_measured = has_rpm;
  b.history = raw.slice(1, Hd - H, Hd).contiguous();
  b.x0 = raw.select(1, Hd).slice(1, 0, vehicle::kStateSize).contiguous();
  b.controls = raw.slice(1, Hd, Hd + T).slice(2, kHistControl, kHistControl + vehicle::kControlSize).contiguous();
  b.normal = raw.slice(1, Hd, Hd + T).slice(2, kHistNormal, kHistNormal + 3).contiguous();
  b.targets = raw.slice(1, Hd, Hd + T + 1).slice(2, 0, vehicle::kStateSize).contiguous();
  if (origins != nullptr) {
    origins->clear();
    for (const Window& w : windows) {
      const Segment& s = dataset.segments[w.segment];
      origins->push_back({s.source, s.t0 + static_cast<double>(w.start + static_cast<size_t>(Hd)) * s.dt});
    }
  }
  return b;
}

namespace {
/// The log process-noise scales that one offset shifts (CalibrateNoiseScale, CalibrateCoverage).
std::vector<Tensor> NoiseScaleParameters(HybridBeliefModel& model) {
  std::vector<Tensor> scales;
  for (const auto& item : model->named_parameters(true))
    if (item.key() == "noise_log_c_sigma" || item.key() == "noise_log_c_kappa") scales.push_back(item.value());
  return scales;
}
}  // namespace

double CalibrateNoiseScale(HybridBeliefModel& model, const TrajectoryBatch& batch) {
  std::vector<Tensor> scales = NoiseScaleParameters(model);
  if (scales.empty()) return 0.0;
  torch::NoGradGuard no_grad;
  std::vector<Tensor> base;
  for (const Tensor& t : scales) base.push_back(t.detach().clone());
  auto nll_at = [&](double offset) {
    for (size_t i = 0; i < scales.size(); ++i) scales[i].copy_(base[i] + offset);
    const double v = model->forward(batch).nll.mean().item<double>();
    return std::isfinite(v) ? v : INFINITY;
  };
  double best = 0.0, best_nll = nll_at(0.0);
  for (double o = -8.0; o <= 20.0; o += 2.0) {
    const double v = nll_at(o);
    if (v < best_nll) best = o, best_nll = v;
  }
  // Golden-section search on [best - 2, best + 2].
  const double g = 0.5 * (std::sqrt(5.0) - 1.0);
  double a = best - 2.0, b = best + 2.0;
  double c = b - g * (b - a), d = a + g * (b - a), fc = nll_at(c), fd = nll_at(d);
  while (b - a > 0.05) {
    if (fc < fd) {
      b = d, d = c, fd = fc, c = b - g * (b - a), fc = nll_at(c);
    } else {
      a = c, c = d, fc = fd, d = a + g * (b - a), fd = nll_at(d);
    }
  }
  const double refined = 0.5 * (a + b);
  if (nll_at(refined) < best_nll) best = refined;
  for (size_t i = 0; i < scales.size(); ++i) scales[i].copy_(base[i] + best);
  return best;
}

CoverageCalibration CalibrateCoverage(HybridBeliefModel& model, const TrajectoryBatch& batch, double target,
                                      double tolerance) {
  if (!(target > 0.0 && target < 1.0)) throw std::invalid_argument("CalibrateCoverage: target must be in (0, 1)");
  if (!(tolerance > 0.0)) throw std::invalid_argument("CalibrateCoverage: tolerance must be > 0");
  CoverageCalibration out;
  std::vector<Tensor> scales = NoiseScaleParameters(model);
  torch::NoGradGuard no_grad;
  std::vector<Tensor> base;
  for (const Tensor& t : scales) base.push_back(t.detach().clone());
  auto coverage_at = [&](double offset) {
    for (size_t i = 0; i < scales.size(); ++i) scales[i].copy_(base[i] + offset);
    ++out.evaluations;
    return Evaluate(model, batch, {}).summary.coverage_95;
  };
  out.coverage_before = out.coverage_after = coverage_at(0.0);
  if (scales.empty() || std::abs(out.coverage_before - target) < tolerance) return out;
  // Bracket: coverage rises with the offset; widen by doubling steps from 0.
  const bool up = out.coverage_before < target;
  double inside = 0.0, outside = 0.0, c_out = out.coverage_before;  // c(inside) on the start's side
  for (double step = 0.5;; step *= 2.0) {
    outside = up ? step : -step;
    c_out = coverage_at(outside);
    if (up ? c_out >= target : c_out <= target) break;
    inside = outside;
    if (step >= 12.0) {  // not reachable: keep the original scales
      for (size_t i = 0; i < scales.size(); ++i) scales[i].copy_(base[i]);
      return out;
    }
  }
  double best = outside, best_gap = std::abs(c_out - target);
  while (best_gap >= tolerance && std::abs(outside - inside) > 1e-3) {
    const double mid = 0.5 * (inside + outside);
    const double c = coverage_at(mid);
    if (std::abs(c - target) < best_gap) best = mid, best_gap = std::abs(c - target);
    ((up ? c < target : c > target) ? inside : outside) = mid;
  }
  out.coverage_after = coverage_at(best);
  out.offset = best;
  out.applied = true;
  return out;
}

RollNoiseCalibration CalibrateRollNoise(HybridBeliefModel& model, const TrajectoryBatch& batch, double sloped_eta_y,
                                        double tolerance, int64_t min_sloped) {
  if (!(sloped_eta_y > 0.0 && sloped_eta_y < 1.0)) throw std::invalid_argument("CalibrateRollNoise: sloped_eta_y must be in (0, 1)");
  if (!(tolerance > 0.0)) throw std::invalid_argument("CalibrateRollNoise: tolerance must be > 0");
  RollNoiseCalibration out;
  const double start = model->roll_gain();
  out.gain = start;
  // Group by the largest |eta_y| a trajectory's steps see.
  const Tensor peak = std::get<0>(batch.normal.select(2, 1).abs().max(1)).to(torch::kCPU, torch::kFloat64).contiguous();
  std::vector<bool> sloped(static_cast<std::size_t>(batch.batch()));
  for (int64_t b = 0; b < batch.batch(); ++b) {
    sloped[static_cast<std::size_t>(b)] = peak[b].item<double>() > sloped_eta_y;
    ++(sloped[static_cast<std::size_t>(b)] ? out.sloped : out.level);
  }
  // Every trajectory has the same steps, so a group's coverage is the mean of its trajectories'.
  auto coverage_at = [&](double gain) {
    model->set_roll_gain(gain);
    ++out.evaluations;
    const EvalResult r = Evaluate(model, batch, {});
    double sum[2] = {0.0, 0.0};
    for (std::size_t i = 0; i < r.trajectories.size(); ++i) sum[sloped[i] ? 1 : 0] += r.trajectories[i].inside_95;
    return std::pair<double, double>{out.sloped > 0 ? sum[1] / static_cast<double>(out.sloped) : 0.0,
                                     out.level > 0 ? sum[0] / static_cast<double>(out.level) : 0.0};
  };
  if (out.sloped < min_sloped || out.level == 0) return out;
  std::tie(out.sloped_before, out.level_before) = coverage_at(start);
  out.sloped_after = out.sloped_before;
  out.level_after = out.level_before;
  const auto gap = [](const std::pair<double, double>& c) { return c.first - c.second; };  // sloped - level
  if (out.sloped_before >= out.level_before - tolerance) {
    model->set_roll_gain(start);
    return out;
  }
  // Bracket: the gap rises with the gain (P grows where eta_y is large).
  double low = start, high = std::max(1.0, 2.0 * start);
  std::pair<double, double> at_high = coverage_at(high);
  while (gap(at_high) < 0.0) {
    low = high;
    high *= 2.0;
    if (high > 1e7) {
      model->set_roll_gain(start);
      return out;
    }
    at_high = coverage_at(high);
  }
  double best = high;
  std::pair<double, double> best_cov = at_high;
  while (std::abs(gap(best_cov)) >= tolerance && high / std::max(low, 1e-3) > 1.02) {
    const double mid = low > 0.0 ? std::sqrt(low * high) : 0.5 * high;
    const std::pair<double, double> c = coverage_at(mid);
    if (std::abs(gap(c)) < std::abs(gap(best_cov))) best = mid, best_cov = c;
    (gap(c) < 0.0 ? low : high) = mid;
  }
  model->set_roll_gain(best);
  out.gain = best;
  std::tie(out.sloped_after, out.level_after) = best_cov;
  out.applied = true;
  return out;
}

TrajectoryBatch SubsetBatch(const TrajectoryBatch& batch, std::vector<TrajectoryOrigin>* origins, int64_t max_count,
                            uint64_t seed, bool evenly_spaced) {
  const int64_t n = batch.batch();
  if (max_count <= 0 || max_count >= n) return batch;
  std::vector<int64_t> rows;
  if (evenly_spaced) {
    for (int64_t k = 0; k < max_count; ++k) rows.push_back(k * n / max_count);
  } else {
    std::vector<int64_t> all(static_cast<size_t>(n));
    std::iota(all.begin(), all.end(), int64_t{0});
    math::Rng rng(seed);  // Fisher-Yates on the project's stream (math/rng.h)
    for (size_t i = all.size() - 1; i > 0; --i) std::swap(all[i], all[rng() % (i + 1)]);
    rows.assign(all.begin(), all.begin() + max_count);
    std::sort(rows.begin(), rows.end());
  }
  if (origins != nullptr && !origins->empty()) {
    std::vector<TrajectoryOrigin> kept;
    for (int64_t r : rows) kept.push_back((*origins)[static_cast<size_t>(r)]);
    *origins = std::move(kept);
  }
  return batch.Index(torch::tensor(rows, torch::kInt64));
}

EvalResult Evaluate(HybridBeliefModel& model, const TrajectoryBatch& batch, const std::vector<TrajectoryOrigin>& origins,
                    int64_t chunk) {
  if (!origins.empty() && static_cast<int64_t>(origins.size()) != batch.batch())
    throw std::invalid_argument("Evaluate: origins must be empty or one per trajectory");
  torch::NoGradGuard no_grad;
  model->eval();
  const auto dtype = model->parameters().empty() ? torch::kFloat64 : model->parameters().front().scalar_type();
  const int64_t N = batch.batch(), T = batch.horizon();
  const double chi68 = ChiSquare4Quantile(0.68), chi95 = ChiSquare4Quantile(0.95);
  EvalResult result;
  result.summary.model = model->config().name;
  result.summary.horizon_steps = static_cast<int>(T);
  double inside68 = 0, inside95 = 0;
  Tensor by_step68 = torch::zeros({T}, torch::kFloat64), by_step95 = torch::zeros({T}, torch::kFloat64);
  std::array<double, 4> m1{}, m2{};
  for (int64_t begin = 0; begin < N; begin += std::max<int64_t>(1, chunk)) {
    const int64_t end = std::min(N, begin + std::max<int64_t>(1, chunk));
    const TrajectoryBatch part = batch.Slice(begin, end).To(torch::kCPU, dtype);
    const ForwardResult out = model->forward(part);
    result.summary.jittered += out.jittered;
    const Tensor means = out.means.to(torch::kFloat64), P = out.covariances.to(torch::kFloat64);
    const Tensor targets = part.targets.to(torch::kFloat64);
    // x~ = (p_x, p_y, yaw, v_x) errors over t = 1..T, yaw wrapped.
    Tensor e = torch::stack({targets.select(2, vehicle::kPx) - means.select(2, vehicle::kPx),
                             targets.select(2, vehicle::kPy) - means.select(2, vehicle::kPy),
                             WrapAngle(targets.select(2, vehicle::kYaw) - means.select(2, vehicle::kYaw)),
                             targets.select(2, vehicle::kVx) - means.select(2, vehicle::kVx)},
                            2)
                   .slice(1, 1);
    const Tensor Ps = P.slice(1, 1);
    // Mahalanobis^2 through a Cholesky solve; a P that does not factor counts as outside.
    auto [Lc, info] = torch::linalg_cholesky_ex(Ps);
    const Tensor ok = info == 0;
    const Tensor Lsafe = torch::where(ok.unsqueeze(-1).unsqueeze(-1), Lc, torch::eye(4, torch::kFloat64));
    const Tensor z = torch::linalg_solve_triangular(Lsafe, e.unsqueeze(-1), /*upper=*/false).squeeze(-1);
    const Tensor d2 = torch::where(ok, (z * z).sum(-1), torch::full_like(ok, INFINITY, torch::kFloat64));
    const Tensor in68 = (d2 <= chi68).to(torch::kFloat64), in95 = (d2 <= chi95).to(torch::kFloat64);
    const Tensor sigma = torch::sqrt(torch::clamp_min(torch::diagonal(Ps, 0, -2, -1), 0.0));
    const Tensor ae = e.abs();
    inside68 += in68.sum().item<double>();
    inside95 += in95.sum().item<double>();
    by_step68 += in68.sum(0);
    by_step95 += in95.sum(0);
    for (int k = 0; k < 4; ++k) {
      m1[static_cast<size_t>(k)] += (ae.select(2, k) <= sigma.select(2, k)).sum().item<double>();
      m2[static_cast<size_t>(k)] += (ae.select(2, k) <= 2.0 * sigma.select(2, k)).sum().item<double>();
    }
    const Tensor fin = targets.select(1, T), mfin = means.select(1, T);
    auto d = [&](int k) { return (fin.select(1, k) - mfin.select(1, k)).abs(); };
    const Tensor dist = torch::hypot(fin.select(1, vehicle::kPx) - mfin.select(1, vehicle::kPx),
                                     fin.select(1, vehicle::kPy) - mfin.select(1, vehicle::kPy));
    const Tensor yaw = WrapAngle(fin.select(1, vehicle::kYaw) - mfin.select(1, vehicle::kYaw)).abs();
    const std::array<Tensor, 7> finals = {dist, yaw, d(vehicle::kVx), d(vehicle::kVy), d(vehicle::kYawRate),
                                          d(vehicle::kSteer), d(vehicle::kRpm)};
    const Tensor nll = out.nll.to(torch::kFloat64), loss = out.loss.to(torch::kFloat64);
    const Tensor f68 = in68.mean(1), f95 = in95.mean(1);
    for (int64_t i = 0; i < end - begin; ++i) {
      TrajectoryMetrics m;
      if (!origins.empty()) m.origin = origins[static_cast<size_t>(begin + i)];
      m.nll = nll[i].item<double>();
      m.loss = loss[i].item<double>();
      for (size_t k = 0; k < finals.size(); ++k) m.final_error[k] = finals[k][i].item<double>();
      if (!batch.rpm_measured) m.final_error[kFinalRpm] = std::numeric_limits<double>::quiet_NaN();  // no channel, no error
      m.inside_68 = f68[i].item<double>();
      m.inside_95 = f95[i].item<double>();
      result.trajectories.push_back(std::move(m));
    }
  }
  EvalSummary& s = result.summary;
  s.trajectories = result.trajectories.size();
  std::vector<double> nlls;
  for (const auto& m : result.trajectories) nlls.push_back(m.nll);
  s.median_nll = Quantile(nlls, 0.5);
  s.p25_nll = Quantile(nlls, 0.25);
  s.p75_nll = Quantile(nlls, 0.75);
  s.mean_nll = Mean(nlls);
  std::vector<double> losses;
  for (const auto& m : result.trajectories) losses.push_back(m.loss);
  s.median_loss = Quantile(losses, 0.5);
  s.mean_loss = Mean(losses);
  const double steps = static_cast<double>(N) * static_cast<double>(T);
  s.coverage_68 = inside68 / steps;
  s.coverage_95 = inside95 / steps;
  by_step68 /= static_cast<double>(std::max<int64_t>(N, 1));
  by_step95 /= static_cast<double>(std::max<int64_t>(N, 1));
  s.coverage_68_by_step.assign(by_step68.data_ptr<double>(), by_step68.data_ptr<double>() + T);
  s.coverage_95_by_step.assign(by_step95.data_ptr<double>(), by_step95.data_ptr<double>() + T);
  for (size_t k = 0; k < 4; ++k) {
    s.marginal_1sigma[k] = m1[k] / steps;
    s.marginal_2sigma[k] = m2[k] / steps;
  }
  for (size_t k = 0; k < kFinalErrorNames.size(); ++k) {
    std::vector<double> v;
    for (const auto& m : result.trajectories) v.push_back(m.final_error[k]);
    const bool absent = k == kFinalRpm && !batch.rpm_measured;
    s.median_final_error[k] = absent ? std::numeric_limits<double>::quiet_NaN() : Quantile(v, 0.5);
    s.mean_final_error[k] = absent ? std::numeric_limits<double>::quiet_NaN() : Mean(v);
  }
  return result;
}

std::string SummaryJson(const std::vector<EvalResult>& results) {
  if (results.empty()) throw std::invalid_argument("SummaryJson: no results");
  if (results.size() == 1) return SummaryObject(results.front().summary, "") + "\n";
  std::string o = "{\n  \"models\": [";
  for (size_t i = 0; i < results.size(); ++i) o += (i ? ", " : "") + JsonString(results[i].summary.model);
  o += "],\n";
  for (size_t i = 0; i < results.size(); ++i)
    o += fmt::format("  {}: {}{}\n", JsonString(results[i].summary.model), SummaryObject(results[i].summary, "  "),
                     i + 1 < results.size() ? "," : "");
  return o + "}\n";
}

std::string TrajectoryCsv(const EvalResult& r) {
  std::string o = "trajectory,source,t0_s,nll,loss";
  for (size_t k = 0; k < kFinalErrorNames.size(); ++k) o += ",final_" + FinalErrorLabel(k, "");
  o += ",inside_68,inside_95\n";
  for (size_t i = 0; i < r.trajectories.size(); ++i) {
    const TrajectoryMetrics& m = r.trajectories[i];
    std::string source = m.origin.source;
    std::replace(source.begin(), source.end(), ',', ';');
    o += fmt::format("{},{},{},{},{}", i, source, m.origin.t0, m.nll, m.loss);
    for (double v : m.final_error) o += fmt::format(",{}", v);
    o += fmt::format(",{},{}\n", m.inside_68, m.inside_95);
  }
  return o;
}

namespace {

std::string PlotScriptPath() {
  if (const char* env = std::getenv("BELIEFDRIVE_PLOT_SCRIPT"); env != nullptr && *env != '\0') return env;
#ifdef BELIEFDRIVE_SOURCE_DIR
  return std::string(BELIEFDRIVE_SOURCE_DIR) + "/tools/plots/eval_boxplots.py";
#else
  return "tools/plots/eval_boxplots.py";
#endif
}

}  // namespace

std::vector<std::string> WriteEvalReport(const std::string& dir, const std::vector<EvalResult>& results, bool plot) {
  if (results.empty()) throw std::invalid_argument("WriteEvalReport: no results");
  std::set<std::string> names;
  for (const auto& r : results) {
    const std::string& n = r.summary.model;
    if (n.empty() || n.find_first_of("/\\") != std::string::npos || n == "." || n == "..")
      throw std::invalid_argument(fmt::format("WriteEvalReport: model name '{}' is not a usable directory name", n));
    if (!names.insert(n).second)
      throw std::invalid_argument(fmt::format("WriteEvalReport: two models are named '{}'", n));
  }
  std::vector<std::string> written;
  fs::create_directories(dir);
  for (const auto& r : results) {
    const fs::path sub = fs::path(dir) / r.summary.model;
    fs::create_directories(sub);
    const std::string csv = (sub / "trajectories.csv").string();
    io::WriteFileAtomically(csv, TrajectoryCsv(r));
    written.push_back(csv);
  }
  const std::string summary = (fs::path(dir) / "summary.json").string();
  io::WriteFileAtomically(summary, SummaryJson(results));
  written.push_back(summary);
  if (plot) {
    const std::string script = PlotScriptPath();
    const std::string cmd = fmt::format("/usr/bin/python3 '{}' '{}'", script, dir);
    if (!fs::exists(script) || std::system(cmd.c_str()) != 0) {
      std::fprintf(stderr, "beliefdrive: warning: box plots not drawn (%s failed; needs python3-matplotlib)\n",
                   cmd.c_str());
    } else {
      for (const char* png : {"nll_boxplot.png", "final_errors_boxplot.png"}) {
        const fs::path p = fs::path(dir) / png;
        if (fs::exists(p)) written.push_back(p.string());
      }
    }
  }
  return written;
}

}  // namespace beliefdrive::learn
