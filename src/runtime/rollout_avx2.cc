// The rollout kernel for xsimd::fma3<xsimd::avx2> (compile flags in src/runtime/CMakeLists.txt).
#include "rollout_kernel.h"

namespace beliefdrive::runtime::detail {

KernelTable Avx2Kernels() { return ArchKernel<xsimd::fma3<xsimd::avx2>>::Table(); }

}  // namespace beliefdrive::runtime::detail
