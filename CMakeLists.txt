cmake_minimum_required(VERSION 3.25)
project(beliefdrive VERSION 0.1.0 DESCRIPTION "Risk-aware off-road MPC with learned belief-space dynamics" LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(BELIEFDRIVE_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(BELIEFDRIVE_NATIVE "Compile for the build machine's CPU (-march=native); binaries are not portable" OFF)
option(BELIEFDRIVE_BUILD_TESTS "Build the unit tests" ON)
option(BELIEFDRIVE_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(BELIEFDRIVE_WITH_TORCH "Build the LibTorch part of the learn module (training)" ON)

include(cmake/BeliefdriveOptions.cmake)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(xsimd REQUIRED)
# Debian's xsimd 8.1 target names `xtl` as a link dependency although xsimd only needs it for
# xtl::xcomplex support, which beliefdrive does not use; drop it so no xtl package is required.
set_property(TARGET xsimd PROPERTY INTERFACE_LINK_LIBRARIES "")
find_package(yaml-cpp REQUIRED)
find_package(CLI11 REQUIRED)
find_package(fmt REQUIRED)
find_package(spdlog REQUIRED)
find_package(ZLIB REQUIRED)
find_package(Threads REQUIRED)
find_package(mujoco 2.2 REQUIRED)
# Debian's mujoco target lists /usr/include/libqhull_r/, which no package installs and which the
# public headers do not need; keep only the real include directory.
get_target_property(_mujoco_includes mujoco::mujoco INTERFACE_INCLUDE_DIRECTORIES)
list(FILTER _mujoco_includes EXCLUDE REGEX "libqhull_r")
set_property(TARGET mujoco::mujoco PROPERTY INTERFACE_INCLUDE_DIRECTORIES "${_mujoco_includes}")
find_package(PNG REQUIRED)
find_package(TBB REQUIRED)
# The colored-noise FFT of the control sampler (libkissfft-dev, BSD-3-Clause).
find_package(kissfft CONFIG REQUIRED COMPONENTS SHARED float)
if(BELIEFDRIVE_WITH_TORCH)
  find_package(Torch REQUIRED)
  # tcmalloc (gperftools' minimal build, BSD-3-Clause) as the allocator of the executables that run
  # LibTorch: LibTorch allocates every operator's outputs, and tcmalloc's per-thread caches serve
  # those small allocations faster than glibc's malloc (training +14-16 %, docs/performance.md,
  # "tcmalloc"). Not in the sanitizer build, whose runtime replaces malloc itself.
  if(NOT BELIEFDRIVE_SANITIZE)
    find_library(BELIEFDRIVE_TCMALLOC NAMES tcmalloc_minimal libtcmalloc_minimal.so.4)
  endif()
endif()
# Links the allocator above into an executable target (nothing where it is not found) and records
# which in the target's BELIEFDRIVE_ALLOCATOR property (what io::MallocName then reports), so that
# tests read it instead of repeating this condition.
function(beliefdrive_link_allocator target)
  if(BELIEFDRIVE_TCMALLOC)
    target_link_libraries(${target} PRIVATE ${BELIEFDRIVE_TCMALLOC})
    set_property(TARGET ${target} PROPERTY BELIEFDRIVE_ALLOCATOR tcmalloc)
  endif()
endfunction()

if(BELIEFDRIVE_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()
if(BELIEFDRIVE_BUILD_BENCH)
  find_package(benchmark REQUIRED)
endif()

add_subdirectory(src/math)
add_subdirectory(src/io)
add_subdirectory(src/vehicle)
add_subdirectory(src/belief)
add_subdirectory(src/terrain)
add_subdirectory(src/sim)
add_subdirectory(src/learn_data)
add_subdirectory(src/runtime)
add_subdirectory(src/control)
add_subdirectory(src/drive)
add_subdirectory(src/learn)
add_subdirectory(apps/beliefdrive)
if(BELIEFDRIVE_BUILD_BENCH)
  add_subdirectory(bench)
endif()

# The figure scripts (tools/plots, matplotlib): plain Python, so only in the non-sanitizer builds;
# skipped (77) where Debian's python3-matplotlib is missing.
if(BELIEFDRIVE_BUILD_TESTS AND NOT BELIEFDRIVE_SANITIZE)
  add_test(NAME plots_test COMMAND /usr/bin/python3 ${PROJECT_SOURCE_DIR}/tools/plots/plots_test.py)
  set_tests_properties(plots_test PROPERTIES SKIP_RETURN_CODE 77)
endif()
