// The control kernels for avx512: the RzrCost block costs (rzr_kernel.h) and the sampler's normals
// (normal_kernel.h). The compile flags are set in CMakeLists.txt.
#include "normal_kernel.h"
#include "rzr_kernel.h"

namespace beliefdrive::control::detail {
BlockCostFn BlockCostsAvx512() { return &BlockCosts<xsimd::avx512f>; }
NormalFillFn NormalsAvx512() { return &FillNormals<xsimd::avx512f>; }
}  // namespace beliefdrive::control::detail
