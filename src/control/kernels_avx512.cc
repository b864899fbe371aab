// The control kernels for avx512: the RzrCost block costs (rzr_kernel.h), the sampler's noise
// (colored_kernel.h, normal_kernel.h), the bicycle's rollout and cost, apart and fused (bicycle_kernel.h). The compile flags are set in CMakeLists.txt.
#include "bicycle_kernel.h"
#include "colored_kernel.h"
#include "rzr_kernel.h"

namespace beliefdrive::control::detail {
BlockCostFn BlockCostsAvx512() { return &BlockCosts<xsimd::avx512f>; }
ChunkCostFn ChunkCostsAvx512() { return &ChunkCosts<xsimd::avx512f>; }
LaneNoiseFactory LaneNoiseAvx512() { return &MakeLaneNoise<xsimd::avx512f>; }
BicycleRolloutFn BicycleRolloutAvx512() { return &BicycleRolloutBlocks<xsimd::avx512f>; }
BicycleCostFn BicycleCostAvx512() { return &BicycleCostBlocks<xsimd::avx512f>; }
BicycleFusedFn BicycleFusedAvx512() { return &BicycleFusedBlocks<xsimd::avx512f>; }
}  // namespace beliefdrive::control::detail
