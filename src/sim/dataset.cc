#include "beliefdrive/sim/dataset.h"

#include <atomic>
#include <chrono>
#include <deque>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <stdexcept>
#include <thread>

#include <fmt/format.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/math/hash.h"

namespace beliefdrive::sim {
namespace {

using namespace vehicle;

using math::StreamSeed;
using math::UnitFromBits;
// Sub-streams of the dataset seed (math/rng.h): world w's seed StreamSeed(S, kWorldSeeds, w), its
// type from StreamSeed(S, kWorldTypes, w), episode k of stream s in world w StreamSeed(S, w, s, k)
// and, per episode, the sensors and the driver StreamSeed(episode, kSensors / kDriver).
enum : uint64_t { kWorldSeeds = 0x57, kWorldTypes = 0x776f726c64, kSensors = 1, kDriver = 2 };

const char* kWheel[4] = {"fl", "fr", "rl", "rr"};

}  // namespace

const std::vector<Channel>& DatasetChannels() {
  static const std::vector<Channel> channels = [] {
    std::vector<Channel> c = {
        {"t", "s", "time since episode start"},
        {"p_x", "m", "estimated world x (ENU east)"},
        {"p_y", "m", "estimated world y (north)"},
        {"p_z", "m", "estimated height of the body reference point at the wheels' contact plane"},
        {"yaw", "rad", "estimated yaw, counter-clockwise from world x, continuous"},
        {"roll", "rad", "estimated roll, positive left side up"},
        {"pitch", "rad", "estimated pitch, positive nose down"},
        {"v_x", "m/s", "estimated body forward velocity"},
        {"v_y", "m/s", "estimated body lateral velocity, left positive"},
        {"v_z", "m/s", "estimated world vertical velocity"},
        {"yaw_rate", "rad/s", "estimated yaw rate"},
        {"roll_rate", "rad/s", "estimated roll rate"},
        {"pitch_rate", "rad/s", "estimated pitch rate"},
        {"steer_can", "deg", "CAN steering angle (steering-wheel degrees; wheel angle = steer_can / 654.5 rad)"},
        {"brake_pressure", "kPa", "CAN brake line pressure"},
        {"rpm", "RPM", "CAN engine speed"},
        {"throttle", "1", "throttle command [0, 1]"},
        {"brake", "1", "brake command [0, 1]"},
        {"steering", "1", "steering command [-1, 1], positive left"},
        {"eta_x", "1", "perceived ground normal averaged over the wheels, yaw frame, x"},
        {"eta_y", "1", "same, y"},
        {"eta_z", "1", "same, z"},
    };
    static std::deque<std::string> names;  // storage for generated names (deque: stable addresses)
    auto add = [&](std::string name, const char* unit, const char* description) {
      names.push_back(std::move(name));
      c.push_back({names.back().c_str(), unit, description});
    };
    for (const char* w : kWheel) add(fmt::format("ground_z_{}", w), "m", "perceived elevation under the wheel");
    for (const char* w : kWheel)
      for (const char* a : {"x", "y", "z"})
        add(fmt::format("normal_{}_{}", w, a), "1", "perceived ground normal under the wheel, yaw frame");
    for (const char* w : kWheel) add(fmt::format("wheel_speed_{}", w), "rad/s", "wheel spin rate (ground truth)");
    const std::pair<const char*, const char*> truth[] = {
        {"true_p_x", "m"}, {"true_p_y", "m"}, {"true_p_z", "m"}, {"true_yaw", "rad"}, {"true_roll", "rad"},
        {"true_pitch", "rad"}, {"true_v_x", "m/s"}, {"true_v_y", "m/s"}, {"true_yaw_rate", "rad/s"},
        {"true_brake", "1"}, {"true_steer_can", "deg"}, {"true_rpm", "RPM"}};
    for (const auto& [name, unit] : truth) c.push_back({name, unit, "ground truth from the simulator"});
    c.push_back({"terrain_class", "id", "terrain class under the vehicle centre (0 dirt 1 sand 2 grass 3 mud 4 rock 5 water)"});
    return c;
  }();
  return channels;
}

bool GenerateOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = m;
    return false;
  };
  if (!world_dir && worlds < 1) return fail("worlds must be >= 1");
  if (!(minutes > 0.0) || !std::isfinite(minutes)) return fail("minutes must be > 0");
  if (out_dir.empty()) return fail("out_dir must be set");
  if (!(episode_max_s >= 1.0)) return fail("episode_max_s must be >= 1 s");
  if (!(stuck_s >= 0.0) || !std::isfinite(stuck_s)) return fail(fmt::format("stuck_s must be finite and >= 0 s (got {})", stuck_s));
  if (!(stuck_speed_mps > 0.0) || !std::isfinite(stuck_speed_mps))
    return fail(fmt::format("stuck_speed_mps must be finite and > 0 m/s (got {})", stuck_speed_mps));
  if (!(stuck_throttle >= 0.0 && stuck_throttle <= 1.0))
    return fail(fmt::format("stuck_throttle must be in [0, 1] (got {})", stuck_throttle));
  if (streams_per_world < 1) return fail("streams_per_world must be >= 1");
  if (threads < 1) return fail("threads must be >= 1");
  if (!(world_size_m >= 40.0)) return fail("world_size_m must be >= 40 m");
  std::string sub;
  if (!sensors.IsValid(&sub)) return fail("sensors: " + sub);
  return true;
}

WorldType MixtureWorldType(uint64_t seed, int index) {
  // desert 60, ranch 30, coastal sage 10, dunes 5: weights normalised by their sum (105).
  static constexpr double kWeights[4] = {60.0, 30.0, 10.0, 5.0};
  const double u = UnitFromBits(StreamSeed(seed, kWorldTypes, static_cast<uint64_t>(index))) * 105.0;
  double acc = 0.0;
  for (int k = 0; k < 4; ++k) {
    acc += kWeights[k];
    if (u < acc) return static_cast<WorldType>(k);
  }
  return WorldType::kDunes;
}

std::string DatasetSummary::Report() const {
  return fmt::format(
      "{} episodes, {:.1f} min simulated in {:.1f} s wall (real-time factor {:.1f}x); {} crashes, {} rollovers, {} stuck",
      episodes.size(), simulated_s / 60.0, wall_s, RealTimeFactor(), crashes, rollovers, stuck);
}

namespace {

struct Task {
  int world = 0, stream = 0;
  double budget_s = 0.0;
};

std::string YamlString(const std::string& s) {
  std::string out = "\"";
  for (char ch : s) {
    if (ch == '"' || ch == '\\') out += '\\';
    out += ch;
  }
  return out + "\"";
}


struct WorldInfo {
  std::string source;  // "generated" or the directory
  WorldType type;
  uint64_t seed;
  double size_m;
};

std::string WorldYaml(const WorldInfo& w, const std::string& indent) {
  return fmt::format("{0}source: {1}\n{0}type: {2}\n{0}seed: {3}\n{0}size_m: {4}\n", indent, YamlString(w.source),
                     WorldTypeName(w.type), w.seed, w.size_m);
}

}  // namespace

std::vector<double> DatasetRow(const Measurement& m, const Controls<double>& u, const PlantState& state) {
  const auto& e = m.estimate;
  std::vector<double> row = {m.t, e[kPx], e[kPy], e[kPz], e[kYaw], e[kRoll], e[kPitch], e[kVx], e[kVy],
                             e[kVz], e[kYawRate], e[kRollRate], e[kPitchRate], m.steer_can, m.brake_pressure_kpa,
                             m.rpm, u[kThrottle], u[kBrakeCommand], u[kSteerCommand], m.normal[0], m.normal[1],
                             m.normal[2]};
  for (int w = 0; w < 4; ++w) row.push_back(m.wheel_ground_z[w]);
  for (int w = 0; w < 4; ++w)
    for (int a = 0; a < 3; ++a) row.push_back(m.wheel_normal[w][a]);
  for (int w = 0; w < 4; ++w) row.push_back(state.wheel_speed[w]);
  const auto& x = state.x;
  for (double v : {x[kPx], x[kPy], x[kPz], x[kYaw], x[kRoll], x[kPitch], x[kVx], x[kVy], x[kYawRate],
                   x[kBrake], state.steer_can, state.rpm})
    row.push_back(v);
  row.push_back(static_cast<double>(state.terrain_class_under));
  return row;
}

namespace {

// Runs one stream of episodes in one world until its time budget is used; writes each episode.
std::vector<EpisodeRecord> RunStream(const GenerateOptions& opt, const World& world, const WorldInfo& info,
                                     const Task& task, const ProgressFn& progress) {
  std::vector<EpisodeRecord> records;
  Plant plant(world, opt.plant);
  double used = 0.0;
  const int steps_per_s = static_cast<int>(std::lround(1.0 / opt.plant.control_dt));
  const auto& channels = DatasetChannels();
  for (int k = 0; used < task.budget_s - 1e-9; ++k) {
    const uint64_t seed = StreamSeed(opt.seed, static_cast<uint64_t>(task.world), static_cast<uint64_t>(task.stream),
                                     static_cast<uint64_t>(k));
    math::Rng rng(seed);
    const double aggressiveness = rng.Uniform();
    const double start_x = world.map.position().x() + 6.0 * (rng.Uniform() - 0.5);
    const double start_y = world.map.position().y() + 6.0 * (rng.Uniform() - 0.5);
    const double start_yaw = 2.0 * M_PI * rng.Uniform();
    const double duration = std::min(opt.episode_max_s, task.budget_s - used);
    SensorOptions sensor_options = opt.sensors;
    sensor_options.brake_full_scale_kpa = opt.plant.max_brake_pressure_kpa;
    Sensors sensors(world, sensor_options, StreamSeed(seed, kSensors));
    DriverOptions driver_options;
    driver_options.aggressiveness = aggressiveness;
    driver_options.max_steer_rad = opt.plant.max_steer_rad;
    driver_options.wheel_base = opt.plant.wheel_base;
    driver_options.speed_limit = opt.plant.speed_limit;
    Driver driver(world, driver_options, StreamSeed(seed, kDriver));
    plant.Reset(start_x, start_y, start_yaw);

    EpisodeRecord rec;
    rec.world = task.world;
    rec.stream = task.stream;
    rec.index = k;
    rec.seed = seed;
    rec.aggressiveness = aggressiveness;
    rec.file = fmt::format("episode_{:03d}_{}_{:03d}.csv", task.world, task.stream, k);
    rec.termination = "time_limit";
    std::vector<std::vector<double>> rows;
    const int total_steps = static_cast<int>(std::lround(duration * steps_per_s));
    PlantState state = plant.state();
    double reported = 0.0;  // simulated seconds of this episode already passed to progress
    const int stuck_steps = static_cast<int>(std::lround(opt.stuck_s * steps_per_s));
    int stuck_since = -1;  // first step of the current stuck span (-1: moving)
    double stuck_end_s = 0.0;  // when a stuck episode was ended: it drove past its log's end
    for (int step = 0; step <= total_steps; ++step) {
      Measurement m = sensors.Measure(state);
      m.t = step * opt.plant.control_dt;  // exact 50 Hz stamps (no accumulated rounding)
      const Controls<double> u = driver.Act(m, opt.plant.control_dt);
      std::vector<double> row = DatasetRow(m, u, state);
      rows.push_back(std::move(row));
      if (state.event != PlantEvent::kNone) {
        rec.termination = PlantEventName(state.event);
        rec.detail = state.event_detail;
        break;
      }
      const bool stuck_now = std::hypot(state.x[kVx], state.x[kVy]) < opt.stuck_speed_mps &&
                             u[kThrottle] >= opt.stuck_throttle;
      stuck_since = !stuck_now ? -1 : (stuck_since < 0 ? step : stuck_since);
      if (stuck_steps > 0 && stuck_since >= 0 && step - stuck_since >= stuck_steps) {
        rec.termination = "stuck";
        rec.detail = fmt::format(
            "stuck: ground speed < {} m/s under throttle >= {} for {} s from t = {:.2f} s, at ({:.2f}, {:.2f}) on "
            "terrain class {}; the log ends at the onset",
            opt.stuck_speed_mps, opt.stuck_throttle, opt.stuck_s, stuck_since * opt.plant.control_dt, state.x[kPx],
            state.x[kPy], state.terrain_class_under);
        stuck_end_s = m.t;
        rows.resize(static_cast<std::size_t>(stuck_since) + 1);
        break;
      }
      if (step == total_steps) break;
      state = plant.Step(u);
      if (progress && step % 250 == 249) {  // every 5 s of driving
        progress(250 * opt.plant.control_dt, 0.0);
        reported += 250 * opt.plant.control_dt;
      }
    }
    rec.duration_s = rows.empty() ? 0.0 : rows.back()[0];
    // Budget accounting uses the planned duration for time-limited episodes so that rounding of
    // the last step cannot add an extra one-step episode.
    // A stuck episode counts the time it drove, not only its log, so that a vehicle stuck at once
    // cannot make the budget loop through thousands of one-row episodes.
    const double driven_s = rec.termination == "stuck" ? stuck_end_s : rec.duration_s;
    used += rec.termination == "time_limit" ? duration : std::max(driven_s, opt.plant.control_dt);

    // Episode CSV: a units comment line, the header, then rows (shortest round-trip numbers).
    std::string text = "# units:";
    for (size_t c = 0; c < channels.size(); ++c) text += fmt::format("{}{}", c ? "," : " ", channels[c].unit);
    text += "\n";
    for (size_t c = 0; c < channels.size(); ++c) text += fmt::format("{}{}", c ? "," : "", channels[c].name);
    text += "\n";
    for (const auto& row : rows) {
      for (size_t c = 0; c < row.size(); ++c) text += fmt::format("{}{}", c ? "," : "", row[c]);
      text += "\n";
    }
    const std::string base = (std::filesystem::path(opt.out_dir) / rec.file).string();
    io::WriteFileAtomically(base, text);
    std::string sidecar = "# beliefdrive episode sidecar (docs/simulator.md)\nformat_version: 1\n";
    sidecar += fmt::format("log: {}\ndt: {}\nseed: {}\ndataset_seed: {}\nworld_index: {}\nstream: {}\nepisode: {}\n",
                           YamlString(rec.file), opt.plant.control_dt, seed, opt.seed, task.world, task.stream, k);
    sidecar += fmt::format("duration_s: {}\nrows: {}\ntermination: {}\ntermination_detail: {}\n", rec.duration_s,
                           rows.size(), rec.termination, YamlString(rec.detail));
    sidecar += fmt::format("start: {{x: {}, y: {}, yaw: {}}}\n", start_x, start_y, start_yaw);
    sidecar += "world:\n" + WorldYaml(info, "  ");
    sidecar += fmt::format("driver:\n  aggressiveness: {}\n  maneuvers: {{", aggressiveness);
    for (int mnv = 0; mnv < 5; ++mnv)
      sidecar += fmt::format("{}{}: {}", mnv ? ", " : "", ManeuverName(static_cast<Maneuver>(mnv)),
                             driver.maneuver_counts()[mnv]);
    sidecar += "}\n";
    const PlantParams& p = opt.plant;
    sidecar += fmt::format(
        "vehicle:\n  model: mujoco_rzr\n  mass: {}\n  wheel_base: {}\n  half_track: {}\n  wheel_radius: {}\n"
        "  cg_height: {}\n  max_steer_rad: {}\n  steer_can_per_rad: {}\n  speed_limit: {}\n"
        "  max_brake_pressure_kpa: {}\n  physics_dt: {}\n",
        p.mass, p.wheel_base, p.half_track, p.wheel_radius, p.cg_height, p.max_steer_rad, p.steer_can_per_rad,
        p.speed_limit, p.max_brake_pressure_kpa, p.physics_dt);
    sidecar += "channels:\n";
    for (const auto& c : channels)
      sidecar += fmt::format("  - {{name: {}, unit: {}, description: {}}}\n", c.name, YamlString(c.unit),
                             YamlString(c.description));
    io::WriteFileAtomically(base.substr(0, base.size() - 4) + ".yaml", sidecar);
    if (progress) progress((rec.termination == "time_limit" ? duration : driven_s) - reported, 0.0);
    records.push_back(std::move(rec));
  }
  return records;
}

}  // namespace

DatasetSummary GenerateDataset(const GenerateOptions& opt, const ProgressFn& progress) {
  std::string error;
  if (!opt.IsValid(&error)) throw std::invalid_argument("generate options: " + error);
  const auto wall0 = std::chrono::steady_clock::now();
  std::filesystem::create_directories(opt.out_dir);

  // Worlds first (each deterministic for its seed), generated in parallel.
  const int world_count = opt.world_dir ? 1 : opt.worlds;
  std::vector<std::optional<World>> worlds(static_cast<size_t>(world_count));
  std::vector<WorldInfo> infos(static_cast<size_t>(world_count));
  if (opt.world_dir) {
    worlds[0] = LoadWorld(*opt.world_dir);
    infos[0] = {*opt.world_dir, worlds[0]->options.type, worlds[0]->options.seed, worlds[0]->options.size_m};
  } else {
    std::atomic<int> next{0};
    std::vector<std::thread> pool;
    for (int t = 0; t < std::min(opt.threads, world_count); ++t)
      pool.emplace_back([&] {
        for (int w; (w = next++) < world_count;) {
          WorldOptions wo;
          wo.seed = StreamSeed(opt.seed, kWorldSeeds, static_cast<uint64_t>(w));
          wo.type = MixtureWorldType(opt.seed, w);
          wo.size_m = opt.world_size_m;
          wo.resolution_m = opt.world_resolution_m;
          worlds[static_cast<size_t>(w)] = GenerateWorld(wo);
          infos[static_cast<size_t>(w)] = {"generated", wo.type, wo.seed, wo.size_m};
        }
      });
    for (auto& th : pool) th.join();
  }

  std::vector<Task> tasks;
  const double total_s = opt.minutes * 60.0;
  const double per_task = total_s / (world_count * opt.streams_per_world);
  for (int w = 0; w < world_count; ++w)
    for (int s = 0; s < opt.streams_per_world; ++s) tasks.push_back({w, s, per_task});

  std::vector<std::vector<EpisodeRecord>> results(tasks.size());
  std::mutex progress_mutex;
  double done = 0.0;
  auto report = [&](double delta, double) {
    std::lock_guard<std::mutex> lock(progress_mutex);
    done += delta;
    if (progress) progress(done, total_s);
  };
  std::atomic<size_t> next{0};
  std::vector<std::exception_ptr> errors(tasks.size());
  std::vector<std::thread> pool;
  for (int t = 0; t < std::min<int>(opt.threads, static_cast<int>(tasks.size())); ++t)
    pool.emplace_back([&] {
      for (size_t i; (i = next++) < tasks.size();) {
        try {
          results[i] = RunStream(opt, *worlds[static_cast<size_t>(tasks[i].world)],
                                 infos[static_cast<size_t>(tasks[i].world)], tasks[i], report);
        } catch (...) {
          errors[i] = std::current_exception();
        }
      }
    });
  for (auto& th : pool) th.join();
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);

  DatasetSummary summary;
  for (auto& r : results)
    for (auto& rec : r) {
      summary.simulated_s += rec.duration_s;
      summary.crashes += rec.termination == "crash";
      summary.rollovers += rec.termination == "rollover";
      summary.stuck += rec.termination == "stuck";
      summary.episodes.push_back(std::move(rec));
    }
  // Index (no wall-clock values, so identical seeds give identical files).
  std::string index = "# beliefdrive dataset index (docs/simulator.md)\nformat_version: 1\n";
  index += fmt::format("seed: {}\ndt: {}\nminutes_requested: {}\nsimulated_s: {}\nepisode_max_s: {}\n", opt.seed,
                       opt.plant.control_dt, opt.minutes, summary.simulated_s, opt.episode_max_s);
  index += fmt::format("stuck: {{seconds: {}, speed_mps: {}, throttle: {}}}\n", opt.stuck_s, opt.stuck_speed_mps,
                       opt.stuck_throttle);
  index += fmt::format("mixture: {{desert: 60, ranch: 30, sage: 10, dunes: 5}}\nworlds:\n");
  for (int w = 0; w < world_count; ++w) index += fmt::format("  - index: {}\n", w) + WorldYaml(infos[static_cast<size_t>(w)], "    ");
  index += "episodes:\n";
  for (const auto& rec : summary.episodes)
    index += fmt::format("  - {{file: {}, world: {}, stream: {}, episode: {}, seed: {}, duration_s: {}, termination: {}}}\n",
                         YamlString(rec.file), rec.world, rec.stream, rec.index, rec.seed, rec.duration_s,
                         rec.termination);
  io::WriteFileAtomically((std::filesystem::path(opt.out_dir) / "dataset.yaml").string(), index);
  summary.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count();
  return summary;
}

}  // namespace beliefdrive::sim
