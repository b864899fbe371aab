// The rollout kernel for xsimd::sse2 (compile flags in src/runtime/CMakeLists.txt).
#include "rollout_kernel.h"

namespace beliefdrive::runtime::detail {

KernelTable Sse2Kernels() { return ArchKernel<xsimd::sse2>::Table(); }

}  // namespace beliefdrive::runtime::detail
