// Facts about the running process that benchmarks record with their numbers.
#pragma once

namespace beliefdrive::io {

/// The allocator behind malloc in this process: "tcmalloc" where gperftools' tcmalloc is linked
/// (the executables that run LibTorch, CMake beliefdrive_link_allocator), else "default" (glibc's,
/// or a sanitizer's). LibTorch's speed depends on it (docs/performance.md, "tcmalloc").
const char* MallocName();

}  // namespace beliefdrive::io
