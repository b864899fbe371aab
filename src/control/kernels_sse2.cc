// The control kernels for sse2: the RzrCost block costs (rzr_kernel.h), the sampler's noise
// (colored_kernel.h, normal_kernel.h), the bicycle's rollout and cost, apart and fused (bicycle_kernel.h). The compile flags are set in CMakeLists.txt.
#include "bicycle_kernel.h"
#include "colored_kernel.h"
#include "rzr_kernel.h"

namespace beliefdrive::control::detail {
BlockCostFn BlockCostsSse2() { return &BlockCosts<xsimd::sse2>; }
ChunkCostFn ChunkCostsSse2() { return &ChunkCosts<xsimd::sse2>; }
LaneNoiseFactory LaneNoiseSse2() { return &MakeLaneNoise<xsimd::sse2>; }
BicycleRolloutFn BicycleRolloutSse2() { return &BicycleRolloutBlocks<xsimd::sse2>; }
BicycleCostFn BicycleCostSse2() { return &BicycleCostBlocks<xsimd::sse2>; }
BicycleFusedFn BicycleFusedSse2() { return &BicycleFusedBlocks<xsimd::sse2>; }
}  // namespace beliefdrive::control::detail
