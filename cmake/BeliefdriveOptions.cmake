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

# beliefdrive_add_test(NAME SOURCES ... DEPS ... [LABELS ...]): a GoogleTest binary whose tests ctest discovers.
function(beliefdrive_add_test name)
  if(NOT BELIEFDRIVE_BUILD_TESTS)
    return()
  endif()
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main)
  if(ARG_LABELS)
    gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST PROPERTIES LABELS "${ARG_LABELS}")
  else()
    gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST)
  endif()
endfunction()
