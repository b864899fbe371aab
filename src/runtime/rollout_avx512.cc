// The rollout kernel for xsimd::avx512f (compile flags in src/runtime/CMakeLists.txt).
#include "rollout_kernel.h"

namespace beliefdrive::runtime::detail {

KernelTable Avx512Kernels() { return ArchKernel<xsimd::avx512f>::Table(); }

}  // namespace beliefdrive::runtime::detail
