#include "beliefdrive/io/process.h"

#include <gtest/gtest.h>

namespace beliefdrive::io {
namespace {

// The unit tests never link tcmalloc (only the executables that run LibTorch do), so the detection
// must not report it here; runtime_cli_test checks the CLI, which does link it where it was found.
TEST(Process, MallocNameIsTheDefaultWhereTcmallocIsNotLinked) { EXPECT_STREQ(MallocName(), "default"); }

}  // namespace
}  // namespace beliefdrive::io
