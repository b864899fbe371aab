#include "beliefdrive/io/temp_dir.h"

#include <cerrno>
#include <cstring>
#include <stdexcept>
#include <system_error>
#include <vector>

#include <stdlib.h>  // mkdtemp (POSIX)

namespace beliefdrive::io {

TempDir::TempDir(std::string_view prefix) {
  const std::string pattern =
      (std::filesystem::temp_directory_path() / ("beliefdrive_" + std::string(prefix) + "_XXXXXX")).string();
  std::vector<char> buffer(pattern.begin(), pattern.end());
  buffer.push_back('\0');
  if (::mkdtemp(buffer.data()) == nullptr)
    throw std::runtime_error(pattern + ": cannot create a temporary directory: " + std::strerror(errno));
  path_ = buffer.data();
}

TempDir::~TempDir() {
  std::error_code ec;
  std::filesystem::remove_all(path_, ec);
}

}  // namespace beliefdrive::io
