// The control kernels for avx2: the RzrCost block costs (rzr_kernel.h) and the sampler's normals
// (normal_kernel.h). The compile flags are set in CMakeLists.txt.
#include "normal_kernel.h"
#include "rzr_kernel.h"

namespace beliefdrive::control::detail {
BlockCostFn BlockCostsAvx2() { return &BlockCosts<xsimd::fma3<xsimd::avx2>>; }
NormalFillFn NormalsAvx2() { return &FillNormals<xsimd::fma3<xsimd::avx2>>; }
}  // namespace beliefdrive::control::detail
