// Dataset loader of the learning pipeline (docs/datasets.md): driving logs -> canonical channels ->
// uniform-rate segments -> trajectories of horizon T with a tau history, split by episode, with a
// report of everything dropped and why. Plain C++: no LibTorch (the model part wraps the arrays).
//
//   LoadLog      CSV (simulator format or any CSV through a ColumnMapping) -> Log (native rate)
//   Resample     Log -> Segments on the grid t0 + k dt, split at gaps / NaN rows / time resets
//   CutTrajectories  Segments -> [trajectory][time][channel] windows
//   SplitByEpisode   whole logs to train or validation, deterministic in (names, seed)
//   LoadDataset  all of the above over a dataset directory or a list of files
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "beliefdrive/learn_data/channels.h"
#include "beliefdrive/learn_data/column_mapping.h"

namespace beliefdrive::learn {

// ---------------------------------------------------------------------------------------------
// Drop report

/// Why samples were dropped. Names (DropReasonName): gap, nan, non_monotonic_time, too_short.
enum class DropReason : int { kGap = 0, kNan, kNonMonotonicTime, kTooShort, kCount };
inline constexpr size_t kDropReasonCount = static_cast<size_t>(DropReason::kCount);
const char* DropReasonName(DropReason r);

/// One occurrence. `line` is the 1-based file line where it starts (0 when not applicable).
struct DropEvent {
  std::string file;
  DropReason reason = DropReason::kGap;
  double t_begin = 0.0, t_end = 0.0;  ///< log time span concerned [s]
  double seconds = 0.0;               ///< time lost to training (see DropTally)
  size_t rows = 0;                    ///< native rows removed
  size_t line = 0;
  std::string detail;                 ///< human-readable, e.g. "NaN in rpm, steer"
};

/// Totals of one reason. count: occurrences (gaps; runs of NaN rows; rows whose time did not
/// increase, each dropped row or time reset; segments too short). rows: native rows removed. seconds: log time not covered by any
/// kept segment because of it: a gap's length; for a NaN run the span from the last good row
/// before it to the first good row after it; a too-short segment's span; 0 for non-monotonic time
/// (a dropped row removes no time; a time reset ends one segment and starts another).
/// For a log whose time never decreases, input_s = kept_s + the seconds of all reasons, exactly.
struct DropTally {
  size_t count = 0;
  size_t rows = 0;
  double seconds = 0.0;
};

struct FileTally {
  std::string file;
  size_t input_rows = 0;
  double input_s = 0.0;        ///< last minus first finite time stamp
  double kept_s = 0.0;         ///< sum of the kept segments' spans (last minus first native time)
  size_t segments = 0;         ///< segments kept
  double dt_native = 0.0;
  std::array<DropTally, kDropReasonCount> by_reason{};
  std::string channels_note;   ///< absent / defaulted / derived channels, e.g. "absent: rpm; default: eta_x"
};

/// What was dropped, per file and reason; Summary-style one-line and full reports.
struct DropReport {
  std::vector<FileTally> files;
  std::vector<DropEvent> events;  ///< every occurrence, in file order

  DropTally Total(DropReason r) const;
  double InputSeconds() const;
  double KeptSeconds() const;
  /// Appends another report (e.g. of the next file).
  void Append(const DropReport& other);
  /// "3 logs, 270.0 s read, 265.3 s kept in 4 segments; dropped: gap 2 (0.72 s), nan 1 (5 rows, 0.12 s), ..."
  std::string BriefReport() const;
  /// Per file: kept/input, each reason's tally, channel notes; then up to `max_events` events.
  std::string FullReport(size_t max_events = 50) const;
};

// ---------------------------------------------------------------------------------------------
// Logs at their native rate

/// Per channel of a loaded log.
enum class ChannelStatus {
  kNotLoaded,  ///< not mentioned by the mapping and not required, or not requested
  kMeasured,   ///< read from a column
  kDerived,    ///< computed on the resampled grid (derivative, body velocity from position)
  kDefault,    ///< absent from the log, filled with the mapping's default
  kAbsent      ///< absent, no default: not in the data; the consumer must cope (e.g. no rpm)
};
const char* ChannelStatusName(ChannelStatus s);

struct LoadOptions {
  /// Channels the consumer needs. Each must be mapped (column or derive) or declared absent by the
  /// mapping; otherwise LoadLog throws naming the log and the channel. A channel declared absent
  /// passes: check Log::status / Dataset::Has and adapt (e.g. disable the engine delay model).
  std::vector<ChannelId> required;
  /// Also load every other channel the mapping mentions (true), or only `required` and what their
  /// derivations need (false: fewer channels, and NaN in unused columns drops nothing).
  bool load_all_mapped = true;
};

/// A log in canonical channels at its native rate, rows in file order (not yet checked for time
/// order or NaN; Resample does that).
struct Log {
  std::string source;                  ///< file name
  ColumnMapping mapping;               ///< the mapping it was read with (derivations, interpolation)
  /// [s] since the first time stamp (t_start_s), NaN where the time field was missing. Times are
  /// made relative in the file's unit, so epoch stamps keep their resolution.
  std::vector<double> t;
  double t_start_s = 0.0;              ///< the first finite time stamp, converted to seconds
  std::vector<size_t> line;            ///< 1-based file line of each row
  /// Canonical values, indexed by ChannelId; filled for kMeasured channels only (else empty).
  std::array<std::vector<double>, kChannelCount> columns;
  std::array<ChannelStatus, kChannelCount> status{};
  double dt_native = 0.0;              ///< median positive time step [s] (0 with < 2 rows)
  std::optional<std::array<double, 2>> geodetic_origin;  ///< (lat, lon) [deg] used, geodetic logs

  size_t rows() const { return t.size(); }
  /// Data for the channel will exist after resampling (measured, derived or defaulted).
  bool Has(ChannelId c) const {
    const ChannelStatus s = status[static_cast<size_t>(c)];
    return s == ChannelStatus::kMeasured || s == ChannelStatus::kDerived || s == ChannelStatus::kDefault;
  }
};

/// Reads a CSV log through `mapping`: the simulator's format (docs/dataset-format.md; its
/// '# units:' line, when present, is checked against the mapping's units) or any CSV the mapping
/// describes. Missing values (empty, NaN, Inf fields) are kept as NaN for Resample to drop.
/// @throws io::InputError naming the file (and row/column/channel) for: an unreadable or malformed
///         file, a mapped column the log lacks (unless `optional`), a required channel the mapping
///         neither maps nor declares absent, a unit in '# units:' that disagrees with the mapping.
Log LoadLog(const std::string& path, const ColumnMapping& mapping, const LoadOptions& options = {});
/// Same, from text in memory; `source` names it.
Log ParseLog(const std::string& text, const std::string& source, const ColumnMapping& mapping,
             const LoadOptions& options = {});

// ---------------------------------------------------------------------------------------------
// Uniform-rate segments

struct ResampleOptions {
  double dt = 0.02;         ///< model time step [s]
  double max_gap_s = 0.1;   ///< a time step longer than this splits the log (and is reported as a gap)
  size_t min_rows = 2;      ///< segments with fewer resampled rows are dropped as too_short
  bool IsValid(std::string* error) const;
};

/// A contiguous, NaN-free piece of one log on the grid t0 + k dt, k = 0 .. rows()-1.
/// Layout: row-major, data[k * channels.size() + j] is channel channels[j] at time t0 + k dt.
struct Segment {
  std::string source;           ///< file
  size_t log_index = 0;         ///< index of the log in its Dataset (0 from Resample)
  size_t index_in_log = 0;      ///< 0, 1, ... in time order within the log
  double t0 = 0.0, dt = 0.0;    ///< [s], log time of row 0
  size_t line_begin = 0, line_end = 0;  ///< file lines of the first and last native row used
  std::vector<ChannelId> channels;      ///< the log's Has() channels, ascending ChannelId
  std::vector<double> data;

  size_t rows() const { return channels.empty() ? 0 : data.size() / channels.size(); }
  /// Position of `c` in `channels`, or -1.
  int ColumnOf(ChannelId c) const;
  bool Has(ChannelId c) const { return ColumnOf(c) >= 0; }
  /// Value at row k. Precondition: Has(c), k < rows().
  double at(size_t k, ChannelId c) const { return data[k * channels.size() + static_cast<size_t>(ColumnOf(c))]; }
  /// The channel as a column (copy). @throws std::out_of_range if !Has(c).
  std::vector<double> Column(ChannelId c) const;
};

struct ResampleResult {
  std::vector<Segment> segments;
  DropReport report;  ///< one FileTally for the log
};

/// Cuts the log into runs and interpolates each onto t0 + k dt (t0 = the run's first time,
/// k dt <= its span). A run ends at:
///  - a row with any non-finite loaded value or time (NaN rows are dropped: reason nan);
///  - a time step > max_gap_s (reason gap);
///  - a time reset: time goes back by more than max_gap_s and stays back (next good row too); the
///    new time base starts a new run (reason non_monotonic_time, 0 s).
/// A row whose time does not exceed the previous kept row's otherwise (duplicate stamp, jitter, a
/// single wild stamp) is dropped (non_monotonic_time). Runs shorter than min_rows resampled rows
/// are dropped (too_short). Then, per segment, the mapping's derived channels are computed and
/// defaults filled. Channels resample with their Interpolation (linear, previous, nearest).
/// @throws std::invalid_argument for invalid options; io::InputError (file) when the log's median
///         native step exceeds max_gap_s (every step would be a gap).
ResampleResult Resample(const Log& log, const ResampleOptions& options);

// ---------------------------------------------------------------------------------------------
// Trajectories

/// Trajectory windows of length L = history_steps + 1 + horizon_steps rows. Row r of a window is
/// time k = r - history_steps relative to the prediction start: rows [0, H) are the tau history
/// (k = -H .. -1), row H is the initial state x_0 (k = 0), rows H+1 .. H+T the horizon (k = 1 .. T).
/// The controls of row H+j (j = 0 .. T-1) drive the step from k = j to k = j + 1.
struct TrajectoryOptions {
  int history_steps = 10;    ///< tau / dt (paper: 0.2 s at 0.02 s)
  int horizon_steps = 250;   ///< T / dt (paper: 5 s)
  int stride_steps = 25;     ///< start-to-start distance of consecutive windows in a segment
  std::vector<ChannelId> channels;  ///< channels to copy, in this order; empty: those every segment has
  int length() const { return history_steps + 1 + horizon_steps; }
  bool IsValid(std::string* error) const;
};

/// Where a trajectory comes from: segment index and its first row (the first history row).
struct Window {
  size_t segment = 0;
  size_t start = 0;
};

/// The windows of every segment, segment by segment, starts 0, stride, 2 stride, ... while the
/// window fits: a segment of N rows gives N >= L ? (N - L) / stride + 1 : 0 windows.
/// @throws std::invalid_argument for invalid options.
std::vector<Window> TrajectoryWindows(const std::vector<Segment>& segments, const TrajectoryOptions& options);

/// Materialised trajectories, contiguous, row-major in [trajectory][time][channel]:
///   data[(i * length + r) * channels.size() + j]
/// = channel channels[j] at row r of trajectory i (see TrajectoryOptions for the meaning of r).
/// `data` can be wrapped without copying as a (size(), length, channels.size()) float64 tensor.
struct Trajectories {
  int history_steps = 0, horizon_steps = 0, length = 0;
  double dt = 0.0;
  std::vector<ChannelId> channels;
  std::vector<double> data;
  std::vector<Window> windows;        ///< origin of trajectory i (indices into the segments cut)

  size_t size() const { return windows.size(); }
  size_t channel_count() const { return channels.size(); }
  std::array<size_t, 3> shape() const { return {size(), static_cast<size_t>(length), channels.size()}; }
  /// Position of `c` in `channels`, or -1.
  int ColumnOf(ChannelId c) const;
  const double* trajectory(size_t i) const { return data.data() + i * static_cast<size_t>(length) * channels.size(); }
  /// Value of `c` at row r of trajectory i. Precondition: ColumnOf(c) >= 0.
  double at(size_t i, int r, ChannelId c) const {
    return trajectory(i)[static_cast<size_t>(r) * channels.size() + static_cast<size_t>(ColumnOf(c))];
  }
};

/// Cuts all windows of all segments into one contiguous array.
/// @throws std::invalid_argument for invalid options; io::InputError (segment's file) if a
///         requested channel is missing from a segment.
Trajectories CutTrajectories(const std::vector<Segment>& segments, const TrajectoryOptions& options);

/// Copies windows [first, first + count) into a caller buffer of count * length * channels values,
/// same layout as Trajectories::data (for batching large datasets without materialising all
/// windows; the float version is for float32 training batches).
/// @throws std::invalid_argument for out-of-range windows or missing channels.
void GatherWindows(const std::vector<Segment>& segments, const std::vector<Window>& windows, size_t first,
                   size_t count, int length, const std::vector<ChannelId>& channels, double* out);
void GatherWindows(const std::vector<Segment>& segments, const std::vector<Window>& windows, size_t first,
                   size_t count, int length, const std::vector<ChannelId>& channels, float* out);

// ---------------------------------------------------------------------------------------------
// Train / validation split

struct EpisodeSplit {
  std::vector<size_t> train;       ///< indices into the episode list, ascending
  std::vector<size_t> validation;
};

/// Splits episodes (one log = one episode) into train and validation, whole episodes only.
/// Each episode's key is splitmix64(seed ^ FNV-1a(file name without directory)); the
/// round(fraction * n) episodes with the smallest keys go to validation, clamped so that a
/// fraction in (0, 1) with n >= 2 leaves each side at least one episode. The result depends only
/// on the names and the seed (not on their order or directory).
/// @throws std::invalid_argument if the fraction is not in [0, 1].
EpisodeSplit SplitByEpisode(const std::vector<std::string>& episodes, double validation_fraction, uint64_t seed);

// ---------------------------------------------------------------------------------------------
// Datasets

struct DatasetOptions {
  double dt = 0.02;           ///< model dt [s]
  double horizon_s = 5.0;     ///< T
  double history_s = 0.2;     ///< tau
  double max_gap_s = 0.1;
  int stride_steps = 25;      ///< window stride (0.5 s at 0.02 s)
  LoadOptions load;
  bool IsValid(std::string* error) const;  ///< horizon_s and history_s must be multiples of dt
  int HorizonSteps() const;
  int HistorySteps() const;
  /// min_rows = the trajectory length, so segments that cannot hold one window are too_short.
  ResampleOptions Resampling() const;
  TrajectoryOptions Trajectory() const;
};

struct LogInfo {
  std::string source;
  size_t rows = 0;
  double dt_native = 0.0;
  std::array<ChannelStatus, kChannelCount> status{};
  /// The log has data for the channel (measured, derived or defaulted), as Log::Has.
  bool Has(ChannelId c) const {
    const ChannelStatus s = status[static_cast<size_t>(c)];
    return s == ChannelStatus::kMeasured || s == ChannelStatus::kDerived || s == ChannelStatus::kDefault;
  }
};

struct Dataset {
  ColumnMapping mapping;
  DatasetOptions options;
  std::vector<LogInfo> logs;       ///< one per file = one episode
  std::vector<Segment> segments;   ///< kept segments of all logs, log by log (Segment::log_index)
  DropReport report;

  /// Every log has data for the channel (measured, derived or defaulted).
  bool Has(ChannelId c) const;
  /// Every log measured or derived it (not a default fill).
  bool Measured(ChannelId c) const;
  double KeptSeconds() const { return report.KeptSeconds(); }
  /// The logs `log_indices` (and their segments and report entries), renumbered in that order.
  Dataset Subset(const std::vector<size_t>& log_indices) const;
  /// SplitByEpisode over the logs' file names: (train, validation).
  std::pair<Dataset, Dataset> Split(double validation_fraction, uint64_t seed) const;
  /// Trajectories of all segments with options.Trajectory() (channels as given, or common ones).
  Trajectories Cut(const std::vector<ChannelId>& channels = {}) const;
};

/// The CSV logs named by `paths`: a file is itself; a directory gives the `file` entries of its
/// dataset.yaml `episodes` list when it has one (a dataset of `beliefdrive generate`), else its
/// *.csv files, sorted by name.
/// @throws io::InputError for a missing path, a directory without logs, a listed episode file
///         that does not exist, or an invalid dataset.yaml.
std::vector<std::string> ListLogFiles(const std::vector<std::string>& paths);

/// Loads and resamples every log of ListLogFiles(paths) with `mapping`, dropping what cannot hold
/// one trajectory, and reports it. Logs are whole episodes (Split keeps them whole).
/// @throws std::invalid_argument for invalid options; io::InputError as LoadLog/Resample/ListLogFiles.
Dataset LoadDataset(const std::vector<std::string>& paths, const ColumnMapping& mapping,
                    const DatasetOptions& options = {});

}  // namespace beliefdrive::learn
