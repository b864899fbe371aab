// Writing files so that readers never see a partial one.
#pragma once

#include <string>
#include <string_view>

namespace beliefdrive::io {

/// Writes `bytes` to `path`.tmp, then renames it onto `path`; on any failure the temp file is
/// removed and std::runtime_error names the path and the problem.
void WriteFileAtomically(const std::string& path, std::string_view bytes);

}  // namespace beliefdrive::io
