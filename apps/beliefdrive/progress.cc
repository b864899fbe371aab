#include "progress.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>

#include <fmt/format.h>

namespace beliefdrive::app {

ProgressBar::ProgressBar() : tty_(isatty(STDERR_FILENO) != 0), start_(std::chrono::steady_clock::now()) {}

double ProgressBar::Elapsed() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

void ProgressBar::Update(double done, double total, const std::string& status) {
  std::lock_guard<std::mutex> lock(mutex_);
  const double fraction = total > 0.0 ? std::min(1.0, done / total) : 1.0;
  constexpr int kWidth = 30;
  const int filled = static_cast<int>(fraction * kWidth);
  const std::string bar =
      std::string(static_cast<size_t>(filled), '#') + std::string(static_cast<size_t>(kWidth - filled), '.');
  const std::string line = fmt::format("[{}] {:5.1f}%  {}", bar, 100.0 * fraction, status);
  if (tty_) {
    std::fprintf(stderr, "\r%s\033[K", line.c_str());
  } else if (static_cast<int>(fraction * 10) > last_decile_) {
    last_decile_ = static_cast<int>(fraction * 10);
    std::fprintf(stderr, "%s\n", line.c_str());
  }
  std::fflush(stderr);
}

void ProgressBar::Finish() {
  if (tty_) std::fprintf(stderr, "\n");
}

}  // namespace beliefdrive::app
