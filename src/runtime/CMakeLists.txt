# The batched belief-model runtime (include/beliefdrive/runtime/, docs/runtime.md): no LibTorch, no
# MuJoCo. The rollout kernel is compiled once per instruction set; belief_model.cc (baseline
# x86-64) picks one at run time, so the portable binary runs AVX-512 where the CPU has it and SSE2
# on any x86-64.
beliefdrive_add_module(runtime
  SOURCES belief_model.cc benchmark.cc rollout_sse2.cc rollout_avx2.cc rollout_avx512.cc
  DEPS beliefdrive_learn_data beliefdrive_vehicle beliefdrive_belief beliefdrive_terrain TBB::tbb fmt::fmt)
if(NOT BELIEFDRIVE_NATIVE)
  set_source_files_properties(rollout_avx2.cc PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma;-ffp-contract=fast")
  # GCC 12 reports a false maybe-uninitialized inside its AVX-512 intrinsics headers (see
  # cmake/BeliefdriveOptions.cmake); it is not in our code. The inlining limits let GCC inline the
  # belief step into the block loop (+2 %: docs/performance.md, "2026-12-23"); the growth limits let
  # it inline more of the physics there, so that repeated sin/cos of one angle merge (+1 %, "2026-12-24 (2)").
  set_source_files_properties(rollout_avx512.cc PROPERTIES COMPILE_OPTIONS
    "-mavx512f;-mavx512cd;-mavx512dq;-mavx512bw;-mavx512vl;-mavx2;-mfma;-ffp-contract=fast;--param=max-inline-insns-auto=200;--param=max-inline-insns-single=1000;--param=large-function-growth=1000;--param=large-stack-frame-growth=2000;--param=inline-unit-growth=1000;-Wno-maybe-uninitialized;-Wno-uninitialized")
endif()

beliefdrive_add_test(runtime_test SOURCES runtime_test.cc DEPS beliefdrive_runtime)
if(TARGET runtime_test)
  target_compile_definitions(runtime_test PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
