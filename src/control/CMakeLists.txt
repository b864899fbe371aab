# The risk-aware controller (include/beliefdrive/control/, docs/control.md): sampling, MPPI over a
# dynamics concept and a cost concept, the paper's cost function on unscented-transform sigma
# points, the cost-to-go lattice. Uses runtime, belief, vehicle and terrain; never sim or learn.
beliefdrive_add_module(control
  SOURCES sampling.cc cost_to_go.cc smoothing.cc mppi.cc bicycle.cc rzr.cc recovery.cc kernels_sse2.cc kernels_avx2.cc kernels_avx512.cc config.cc benchmark.cc
  DEPS beliefdrive_runtime beliefdrive_belief beliefdrive_vehicle beliefdrive_terrain beliefdrive_io Eigen3::Eigen TBB::tbb fmt::fmt)
# kissfft's float real inverse FFT for the colored noise (sampling.cc); private, its
# kiss_fft_scalar=float definition stays inside the module.
target_link_libraries(beliefdrive_control PRIVATE kissfft::kissfft-float)

if(NOT BELIEFDRIVE_NATIVE)
  # The cost and normal-sampling kernels per ISA, chosen at run time (as the runtime's rollout kernels).
  set_source_files_properties(kernels_avx2.cc PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma;-ffp-contract=fast")
  set_source_files_properties(kernels_avx512.cc PROPERTIES COMPILE_OPTIONS
    "-mavx512f;-mavx512cd;-mavx512dq;-mavx512bw;-mavx512vl;-mavx2;-mfma;-ffp-contract=fast;-Wno-maybe-uninitialized;-Wno-uninitialized")
endif()

beliefdrive_add_test(control_sampling_test SOURCES sampling_test.cc DEPS beliefdrive_control)
beliefdrive_add_test(control_cost_to_go_test SOURCES cost_to_go_test.cc DEPS beliefdrive_control)
beliefdrive_add_test(control_test SOURCES control_test.cc DEPS beliefdrive_control)
if(TARGET control_test)
  target_compile_definitions(control_test PRIVATE BELIEFDRIVE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endif()
