// Errors raised at the boundaries (loaders of logs, maps, configs, model files; DESIGN.md 2.5).
// Every message names the file and, where it applies, the row/field and what was expected.
#pragma once

#include <stdexcept>
#include <string>

namespace beliefdrive::io {

/// Bad input: malformed, truncated, non-finite, out of range or inconsistent data.
/// what() reads "<file>: <location>: <problem>" (location omitted when empty).
class InputError : public std::runtime_error {
 public:
  InputError(std::string file, std::string location, const std::string& problem)
      : std::runtime_error(Compose(file, location, problem)), file_(std::move(file)), location_(std::move(location)) {}

  const std::string& file() const { return file_; }
  const std::string& location() const { return location_; }

 private:
  static std::string Compose(const std::string& file, const std::string& location, const std::string& problem) {
    std::string m = file.empty() ? std::string("<input>") : file;
    if (!location.empty()) m += ": " + location;
    return m + ": " + problem;
  }
  std::string file_;
  std::string location_;
};

}  // namespace beliefdrive::io
