// A scratch directory that is unique to its creator and removed with it: tests and tools that
// need files use one, so that concurrent runs (two builds testing at once, ctest -j) never share
// a path.
#pragma once

#include <filesystem>
#include <string>
#include <string_view>

namespace beliefdrive::io {

class TempDir {
 public:
  /// Creates <temp_directory_path()>/beliefdrive_<prefix>_XXXXXX with mkdtemp (mode 0700).
  /// @throws std::runtime_error naming the path when it cannot be created.
  explicit TempDir(std::string_view prefix);
  /// Removes the directory and everything in it (errors ignored).
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;

  const std::filesystem::path& path() const { return path_; }
  std::string str() const { return path_.string(); }
  /// path() / name, as a string (nothing is created).
  std::string File(std::string_view name) const { return (path_ / name).string(); }

 private:
  std::filesystem::path path_;
};

}  // namespace beliefdrive::io
