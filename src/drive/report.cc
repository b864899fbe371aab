// Run figures and the comparison of runs (docs/drive.md, "Run report" and "Comparing runs"): the
// figures are drawn by the matplotlib scripts of tools/plots/, run with Debian's python3.
#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "beliefdrive/drive/closed_loop.h"
#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/io/yaml.h"

extern char** environ;

namespace beliefdrive::drive {
namespace {

namespace fs = std::filesystem;
constexpr const char* kPython = "/usr/bin/python3";  // Debian's interpreter, which has python3-matplotlib

// One run's headline numbers, read back from RUN/summary.json (JSON is YAML 1.2 flow syntax).
struct RunRow {
  std::string label, scenario, controller, termination;
  bool goal_reached = false;
  int collisions = 0, rollovers = 0;
  std::string safe_stops = "-", stalls = "-", close_calls = "-", min_clearance = "-",
              limit_violations = "-";  ///< "-": absent (an older run) or null
  double distance_m = 0, duration_s = 0, mean_speed = 0, median_speed = 0, open_speed = 0, max_vy = 0, max_roll = 0,
         max_pitch = 0, limiter = 0, iteration_ms = 0;
  std::vector<std::pair<std::string, double>> zones;  ///< zone name, mean speed
};

RunRow ReadRun(const std::string& run, const std::string& label) {
  const std::string path = (fs::path(run) / "summary.json").string();
  if (!fs::exists(path)) throw io::InputError(path, "", "no summary.json: not a run directory of `beliefdrive drive`");
  io::YamlMap m = io::LoadYamlFile(path).Map();
  RunRow r;
  r.label = label;
  r.scenario = m.Require<std::string>("scenario");
  m.Get("controller", r.controller);
  m.Get("termination", r.termination);
  r.goal_reached = m.Require<bool>("goal_reached");
  r.collisions = m.Require<int>("collisions");
  r.rollovers = m.Require<int>("rollovers");
  if (auto v = m.Find("safe_stops")) r.safe_stops = std::to_string(v->As<int>());
  if (auto v = m.Find("stalls")) r.stalls = std::to_string(v->As<int>());
  if (auto v = m.Find("close_calls")) r.close_calls = std::to_string(v->As<int>());
  if (auto v = m.Find("min_tree_clearance_m")) r.min_clearance = fmt::format("{:.2f}", v->As<double>());
  if (auto v = m.Find("limit_violations")) r.limit_violations = std::to_string(v->As<int>());
  r.distance_m = m.Require<double>("distance_m");
  r.duration_s = m.Require<double>("duration_s");
  r.mean_speed = m.Require<double>("mean_speed_mps");
  r.median_speed = m.Require<double>("median_speed_mps");
  m.Get("open_mean_speed_mps", r.open_speed);
  r.max_vy = m.Require<double>("max_abs_vy_mps");
  r.max_roll = m.Require<double>("max_roll_rad");
  r.max_pitch = m.Require<double>("max_pitch_rad");
  r.limiter = m.Require<double>("limiter_fraction");
  r.iteration_ms = m.Require<double>("mean_iteration_ms");
  if (auto zones = m.Find("zones"))
    for (const io::YamlNode& z : zones->Sequence()) {
      io::YamlMap zm = z.Map();
      r.zones.emplace_back(zm.Require<std::string>("name"), zm.Require<double>("mean_speed_mps"));
    }
  return r;
}

std::string CsvField(const std::string& s) {
  if (s.find_first_of(",\"\n") == std::string::npos) return s;
  std::string out = "\"";
  for (const char c : s) out += c == '"' ? std::string("\"\"") : std::string(1, c);
  return out + "\"";
}

}  // namespace

std::string PlotsDirectory() {
  std::vector<std::string> candidates;
  if (const char* env = std::getenv("BELIEFDRIVE_PLOTS_DIR"); env != nullptr && *env != '\0') candidates.emplace_back(env);
#ifdef BELIEFDRIVE_SOURCE_DIR
  candidates.emplace_back(std::string(BELIEFDRIVE_SOURCE_DIR) + "/tools/plots");
#endif
  for (const std::string& c : candidates)
    if (fs::exists(fs::path(c) / "drive_report.py")) return c;
  return {};
}

bool RunPlotScript(const std::string& script, const std::vector<std::string>& args, std::string* error) {
  auto fail = [&](const std::string& why) {
    if (error != nullptr) *error = why;
    return false;
  };
  if (access(kPython, X_OK) != 0) return fail(std::string(kPython) + " not found (install python3-matplotlib: scripts/install-deps)");
  if (!fs::exists(script)) return fail("plot script " + script + " not found");
  // stderr goes to a pipe whose last line becomes the error; stdout is discarded.
  int pipe_fds[2];
  if (pipe(pipe_fds) != 0) return fail(std::string("pipe: ") + std::strerror(errno));
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_adddup2(&actions, pipe_fds[1], STDERR_FILENO);
  posix_spawn_file_actions_addclose(&actions, pipe_fds[0]);
  std::vector<std::string> argv_storage = {kPython, script};
  argv_storage.insert(argv_storage.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (std::string& a : argv_storage) argv.push_back(a.data());
  argv.push_back(nullptr);
  pid_t pid = 0;
  const int spawned = posix_spawn(&pid, kPython, &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  close(pipe_fds[1]);
  std::string err;
  char buffer[4096];
  for (ssize_t n; (n = read(pipe_fds[0], buffer, sizeof buffer)) > 0;) err.append(buffer, static_cast<std::size_t>(n));
  close(pipe_fds[0]);
  if (spawned != 0) return fail(std::string("cannot run ") + kPython + ": " + std::strerror(spawned));
  int status = 0;
  if (waitpid(pid, &status, 0) < 0) return fail(std::string("waitpid: ") + std::strerror(errno));
  if (WIFEXITED(status) && WEXITSTATUS(status) == 0) return true;
  while (!err.empty() && (err.back() == '\n' || err.back() == '\r')) err.pop_back();
  const std::size_t nl = err.rfind('\n');
  const std::string last = nl == std::string::npos ? err : err.substr(nl + 1);
  return fail(fmt::format("{} exited with status {}{}{}", fs::path(script).filename().string(),
                          WIFEXITED(status) ? WEXITSTATUS(status) : -1, last.empty() ? "" : ": ", last));
}

bool DrawRunFigures(const std::string& dir, std::string* error) {
  const std::string plots = PlotsDirectory();
  if (plots.empty()) {
    if (error != nullptr) *error = "tools/plots not found (set BELIEFDRIVE_PLOTS_DIR to the project's tools/plots)";
    return false;
  }
  return RunPlotScript((fs::path(plots) / "drive_report.py").string(), {dir}, error);
}

CompareResult CompareRuns(const std::vector<std::string>& runs, const std::vector<std::string>& labels, const std::string& dir) {
  if (runs.empty()) throw std::invalid_argument("compare: at least one run directory");
  if (!labels.empty() && labels.size() != runs.size())
    throw std::invalid_argument(fmt::format("compare: {} labels for {} runs", labels.size(), runs.size()));
  std::vector<RunRow> rows;
  std::vector<std::string> zone_names;  // every zone of any run, in first-seen order
  for (std::size_t k = 0; k < runs.size(); ++k) {
    std::string label = labels.empty() ? fs::path(runs[k]).lexically_normal().filename().string() : labels[k];
    if (label.empty()) label = runs[k];
    rows.push_back(ReadRun(runs[k], label));
    for (const auto& z : rows.back().zones)
      if (std::find(zone_names.begin(), zone_names.end(), z.first) == zone_names.end()) zone_names.push_back(z.first);
  }
  // One entry per fixed column: its name and how a run fills it (zone columns follow).
  struct Column {
    const char* name;
    std::string (*cell)(const RunRow&);
  };
  static constexpr Column kColumns[] = {
      {"run", [](const RunRow& r) { return r.label; }},
      {"scenario", [](const RunRow& r) { return r.scenario; }},
      {"controller", [](const RunRow& r) { return r.controller; }},
      {"goal", [](const RunRow& r) { return r.goal_reached ? std::string("yes") : "no (" + r.termination + ")"; }},
      {"collisions", [](const RunRow& r) { return std::to_string(r.collisions); }},
      {"rollovers", [](const RunRow& r) { return std::to_string(r.rollovers); }},
      {"safe_stops", [](const RunRow& r) { return r.safe_stops; }},
      {"stalls", [](const RunRow& r) { return r.stalls; }},
      {"close_calls", [](const RunRow& r) { return r.close_calls; }},
      {"min_tree_clearance_m", [](const RunRow& r) { return r.min_clearance; }},
      {"limit_violations", [](const RunRow& r) { return r.limit_violations; }},
      {"distance_m", [](const RunRow& r) { return fmt::format("{:.1f}", r.distance_m); }},
      {"duration_s", [](const RunRow& r) { return fmt::format("{:.1f}", r.duration_s); }},
      {"mean_speed_mps", [](const RunRow& r) { return fmt::format("{:.2f}", r.mean_speed); }},
      {"median_speed_mps", [](const RunRow& r) { return fmt::format("{:.2f}", r.median_speed); }},
      {"open_mean_speed_mps", [](const RunRow& r) { return fmt::format("{:.2f}", r.open_speed); }},
      {"max_abs_vy_mps", [](const RunRow& r) { return fmt::format("{:.2f}", r.max_vy); }},
      {"max_roll_rad", [](const RunRow& r) { return fmt::format("{:.3f}", r.max_roll); }},
      {"max_pitch_rad", [](const RunRow& r) { return fmt::format("{:.3f}", r.max_pitch); }},
      {"limiter_fraction", [](const RunRow& r) { return fmt::format("{:.3f}", r.limiter); }},
      {"iteration_ms", [](const RunRow& r) { return fmt::format("{:.1f}", r.iteration_ms); }},
  };
  std::vector<std::string> columns;
  for (const Column& c : kColumns) columns.emplace_back(c.name);
  for (const std::string& z : zone_names) columns.push_back("zone_" + z + "_mean_speed_mps");
  auto cells = [&](const RunRow& r) {
    std::vector<std::string> c;
    for (const Column& column : kColumns) c.push_back(column.cell(r));
    for (const std::string& z : zone_names) {
      std::string v = "-";
      for (const auto& [name, speed] : r.zones)
        if (name == z) v = fmt::format("{:.2f}", speed);
      c.push_back(v);
    }
    return c;
  };
  CompareResult result;
  std::string md = "|", csv;
  for (const std::string& c : columns) md += " " + c + " |";
  md += "\n|";
  for (std::size_t k = 0; k < columns.size(); ++k) md += k < 4 ? " --- |" : " ---: |";
  md += "\n";
  for (std::size_t k = 0; k < columns.size(); ++k) csv += (k ? "," : "") + CsvField(columns[k]);
  csv += "\n";
  for (const RunRow& r : rows) {
    const std::vector<std::string> c = cells(r);
    md += "|";
    for (const std::string& v : c) md += " " + v + " |";
    md += "\n";
    for (std::size_t k = 0; k < c.size(); ++k) csv += (k ? "," : "") + CsvField(c[k]);
    csv += "\n";
  }
  fs::create_directories(dir);
  io::WriteFileAtomically((fs::path(dir) / "compare.md").string(), md);
  io::WriteFileAtomically((fs::path(dir) / "compare.csv").string(), csv);
  result.markdown = md;
  const std::string plots = PlotsDirectory();
  if (plots.empty()) {
    result.figure_error = "tools/plots not found (set BELIEFDRIVE_PLOTS_DIR)";
    return result;
  }
  std::vector<std::string> args = {"--out", dir};
  std::string joined;
  for (const RunRow& r : rows) joined += (joined.empty() ? "" : ",") + r.label;
  args.push_back("--labels");
  args.push_back(joined);
  args.insert(args.end(), runs.begin(), runs.end());
  result.figure = RunPlotScript((fs::path(plots) / "compare_runs.py").string(), args, &result.figure_error);
  return result;
}

}  // namespace beliefdrive::drive
