#include "beliefdrive/io/process.h"

#include <dlfcn.h>

namespace beliefdrive::io {

const char* MallocName() {
  // tcmalloc exports its entry points under tc_* besides the malloc it replaces.
  return dlsym(RTLD_DEFAULT, "tc_malloc") != nullptr ? "tcmalloc" : "default";
}

}  // namespace beliefdrive::io
