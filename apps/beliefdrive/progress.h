// A progress bar on stderr for long CLI jobs: redrawn in place on a terminal, one line per 10 %
// otherwise (logs stay short). Thread-safe.
#pragma once

#include <chrono>
#include <mutex>
#include <string>

namespace beliefdrive::app {

class ProgressBar {
 public:
  ProgressBar();
  /// Shows done / total and `status` (free text after the bar, e.g. the running loss).
  void Update(double done, double total, const std::string& status);
  /// Ends the line on a terminal.
  void Finish();
  /// Seconds since construction.
  double Elapsed() const;

 private:
  bool tty_;
  std::chrono::steady_clock::time_point start_;
  std::mutex mutex_;
  int last_decile_ = -1;
};

}  // namespace beliefdrive::app
