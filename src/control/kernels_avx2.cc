// The control kernels for avx2: the RzrCost block costs (rzr_kernel.h), the sampler's noise
// (colored_kernel.h, normal_kernel.h), the bicycle's rollout and cost, apart and fused (bicycle_kernel.h). The compile flags are set in CMakeLists.txt.
#include "bicycle_kernel.h"
#include "colored_kernel.h"
#include "rzr_kernel.h"

namespace beliefdrive::control::detail {
BlockCostFn BlockCostsAvx2() { return &BlockCosts<xsimd::fma3<xsimd::avx2>>; }
ChunkCostFn ChunkCostsAvx2() { return &ChunkCosts<xsimd::fma3<xsimd::avx2>>; }
LaneNoiseFactory LaneNoiseAvx2() { return &MakeLaneNoise<xsimd::fma3<xsimd::avx2>>; }
BicycleRolloutFn BicycleRolloutAvx2() { return &BicycleRolloutBlocks<xsimd::fma3<xsimd::avx2>>; }
BicycleCostFn BicycleCostAvx2() { return &BicycleCostBlocks<xsimd::fma3<xsimd::avx2>>; }
BicycleFusedFn BicycleFusedAvx2() { return &BicycleFusedBlocks<xsimd::fma3<xsimd::avx2>>; }
}  // namespace beliefdrive::control::detail
