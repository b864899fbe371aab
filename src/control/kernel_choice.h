// The one rule by which the control module picks a per-ISA kernel (kernels_*.cc): the given ISA,
// or for kAuto the widest this CPU runs, as runtime::RolloutEngine does.
#pragma once

#include "beliefdrive/runtime/belief_model.h"

namespace beliefdrive::control::detail {

/// The entry point for `isa` among one kernel's three; each argument returns a function pointer.
template <class Sse2, class Avx2, class Avx512>
auto ChooseKernel(runtime::Isa isa, Sse2 sse2, Avx2 avx2, Avx512 avx512) {
  if (isa == runtime::Isa::kAuto) isa = runtime::BestIsa();
  return isa == runtime::Isa::kAvx512 ? avx512() : isa == runtime::Isa::kAvx2 ? avx2() : sse2();
}

}  // namespace beliefdrive::control::detail
