# Shared compile settings: warnings are errors, optional sanitizers, optional native ISA.
add_library(beliefdrive_options INTERFACE)
target_compile_options(beliefdrive_options INTERFACE
  -Wall -Wextra -Wpedantic -Werror -Wshadow -Wnon-virtual-dtor -Woverloaded-virtual
  -Wcast-align -Wimplicit-fallthrough -Wmissing-declarations)
target_compile_definitions(beliefdrive_options INTERFACE
  BELIEFDRIVE_VERSION="${PROJECT_VERSION}")
if(BELIEFDRIVE_SANITIZE)
  target_compile_options(beliefdrive_options INTERFACE
    -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  target_link_options(beliefdrive_options INTERFACE -fsanitize=address,undefined)
endif()
if(BELIEFDRIVE_NATIVE)
  # Opt-in: the default build targets baseline x86-64 so binaries run on any CPU (DESIGN.md 2.6).
  # GCC 12 reports a false maybe-uninitialized inside avx512fintrin.h when Eigen's AVX-512
  # packets are inlined; it is not in our code, so it is not an error in this opt-in preset.
  target_compile_options(beliefdrive_options INTERFACE -march=native -Wno-maybe-uninitialized)
  target_compile_definitions(beliefdrive_options INTERFACE BELIEFDRIVE_NATIVE=1)
endif()

# beliefdrive_add_module(NAME SOURCES ... DEPS ...): a static library beliefdrive_NAME.
function(beliefdrive_add_module name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_library(beliefdrive_${name} STATIC ${ARG_SOURCES})
  target_include_directories(beliefdrive_${name} PUBLIC ${PROJECT_SOURCE_DIR}/include)
  target_link_libraries(beliefdrive_${name} PUBLIC beliefdrive_options ${ARG_DEPS})
endfunction()

# beliefdrive_add_test(NAME SOURCES ... DEPS ... [LABELS ...] [ONE_PROCESS COST c]): a GoogleTest binary
# whose tests ctest discovers, one process per test. ONE_PROCESS registers the binary as one ctest
# test instead (every GoogleTest case still runs and is reported by gtest): for the LibTorch binaries,
# whose process start (loading and registering LibTorch: ~1 s in release, more under ASan) costs more
# than most of their tests; COST orders it among the others (ctest starts higher costs first).
function(beliefdrive_add_test name)
  if(NOT BELIEFDRIVE_BUILD_TESTS)
    return()
  endif()
  cmake_parse_arguments(ARG "ONE_PROCESS" "COST" "SOURCES;DEPS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main)
  if(ARG_ONE_PROCESS)
    add_test(NAME ${name} COMMAND ${name} --gtest_brief=1)
    if(ARG_COST)
      set_tests_properties(${name} PROPERTIES COST ${ARG_COST})
    endif()
    if(ARG_LABELS)
      set_tests_properties(${name} PROPERTIES LABELS "${ARG_LABELS}")
    endif()
  elseif(ARG_LABELS)
    gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST PROPERTIES LABELS "${ARG_LABELS}")
  else()
    gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST)
  endif()
endfunction()
