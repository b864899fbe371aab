// icount: exact dynamic instruction counts of one function call, for machines without hardware
// performance counters (this project's VMs expose none to perf). It starts a program under
// ptrace, stops it at the first call of a function (given as its offset in the program's file,
// `nm` of a position-independent executable), single-steps the call until it returns, and writes
// how often each instruction address of the program executed. tools/profiling/icount_report.py
// turns two such counts into instructions per step by function, class and source line
// (docs/performance.md, "2026-12-24 (5): instruction counts"). Linux x86-64 only.
//
// Usage: icount HEX_OFFSET OUT.txt PROGRAM [ARGS...]
//   OUT.txt: "# base <load address> total <instructions> outside <count>" and then one line
//   "<offset in hex> <count>" per executed address of PROGRAM's mapping (outside counts
//   instructions in shared libraries and the kernel's vDSO).
// The function must run on the calling thread (threads it starts are not traced: run the program
// single-threaded). Single-stepping runs at ~1 M instructions per second.
#include <sys/ptrace.h>
#include <sys/user.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <climits>
#include <csignal>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <string>
#include <utility>

namespace {

[[noreturn]] void Fail(const std::string& what) {
  std::fprintf(stderr, "icount: %s\n", what.c_str());
  std::exit(1);
}

/// The address range of `program`'s mappings in process `pid`: [the start of its first, the end
/// of its last).
std::pair<uint64_t, uint64_t> ProgramRange(pid_t pid, const std::string& program) {
  char resolved[PATH_MAX];
  if (realpath(program.c_str(), resolved) == nullptr) Fail("cannot resolve " + program);
  std::ifstream maps("/proc/" + std::to_string(pid) + "/maps");
  std::string line;
  uint64_t begin = UINT64_MAX, finish = 0;
  while (std::getline(maps, line)) {
    const auto slash = line.find('/');
    if (slash == std::string::npos || line.substr(slash) != resolved) continue;
    std::size_t dash = 0;
    const uint64_t from = std::stoull(line, &dash, 16);
    begin = std::min(begin, from);
    finish = std::max(finish, static_cast<uint64_t>(std::stoull(line.substr(dash + 1), nullptr, 16)));
  }
  if (finish == 0) Fail(std::string("no mapping of ") + resolved + " in the traced process");
  return {begin, finish};
}

/// Waits for the traced child; exits when it ended before the count was complete.
int WaitStop(pid_t pid) {
  int status = 0;
  if (waitpid(pid, &status, 0) < 0) Fail(std::string("waitpid: ") + std::strerror(errno));
  if (WIFEXITED(status) || WIFSIGNALED(status)) Fail("the program ended before the function returned");
  return WSTOPSIG(status);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 4) {
    std::fprintf(stderr, "usage: icount HEX_OFFSET OUT.txt PROGRAM [ARGS...]\n");
    return 2;
  }
  char* end = nullptr;
  const uint64_t offset = std::strtoull(argv[1], &end, 16);
  if (end == argv[1] || *end != '\0') Fail(std::string("not a hexadecimal offset: ") + argv[1]);
  const std::string out_path = argv[2], program = argv[3];

  const pid_t pid = fork();
  if (pid < 0) Fail(std::string("fork: ") + std::strerror(errno));
  if (pid == 0) {
    ptrace(PTRACE_TRACEME, 0, nullptr, nullptr);
    execv(program.c_str(), argv + 3);
    std::perror("icount: exec");
    _exit(127);
  }
  if (WaitStop(pid) != SIGTRAP) Fail("the program did not stop at exec");
  const auto [base, limit] = ProgramRange(pid, program);
  const uint64_t entry = base + offset;

  // A breakpoint (int3) at the function's first instruction.
  errno = 0;
  const long original = ptrace(PTRACE_PEEKTEXT, pid, reinterpret_cast<void*>(entry), nullptr);
  if (errno != 0) Fail("cannot read the program's text at the offset");
  const long trapped = static_cast<long>((static_cast<unsigned long>(original) & ~0xFFUL) | 0xCCUL);
  ptrace(PTRACE_POKETEXT, pid, reinterpret_cast<void*>(entry), reinterpret_cast<void*>(trapped));
  user_regs_struct regs{};
  for (int signal = 0;;) {
    ptrace(PTRACE_CONT, pid, nullptr, reinterpret_cast<void*>(static_cast<intptr_t>(signal)));
    const int stop = WaitStop(pid);
    ptrace(PTRACE_GETREGS, pid, nullptr, &regs);
    if (stop == SIGTRAP && regs.rip == entry + 1) break;
    signal = stop == SIGTRAP ? 0 : stop;  // pass the program's own signals on
  }
  ptrace(PTRACE_POKETEXT, pid, reinterpret_cast<void*>(entry), reinterpret_cast<void*>(original));
  regs.rip = entry;
  ptrace(PTRACE_SETREGS, pid, nullptr, &regs);
  const uint64_t entry_sp = regs.rsp;
  errno = 0;
  const auto return_address =
      static_cast<uint64_t>(ptrace(PTRACE_PEEKDATA, pid, reinterpret_cast<void*>(entry_sp), nullptr));
  if (errno != 0) Fail("cannot read the return address");

  // Single-step until the call returns (the return address reached with the frame popped).
  std::map<uint64_t, uint64_t> counts;
  uint64_t total = 0, outside = 0;
  for (;;) {
    ptrace(PTRACE_SINGLESTEP, pid, nullptr, nullptr);
    WaitStop(pid);
    ptrace(PTRACE_GETREGS, pid, nullptr, &regs);
    if (regs.rip == return_address && regs.rsp > entry_sp) break;
    ++total;
    if (regs.rip >= base && regs.rip < limit) ++counts[regs.rip - base];
    else ++outside;
  }
  kill(pid, SIGKILL);
  waitpid(pid, nullptr, 0);

  FILE* out = std::fopen(out_path.c_str(), "w");
  if (out == nullptr) Fail("cannot write " + out_path);
  std::fprintf(out, "# base %llx total %llu outside %llu\n", static_cast<unsigned long long>(base),
               static_cast<unsigned long long>(total), static_cast<unsigned long long>(outside));
  for (const auto& [address, count] : counts)
    std::fprintf(out, "%llx %llu\n", static_cast<unsigned long long>(address), static_cast<unsigned long long>(count));
  if (std::fclose(out) != 0) Fail("cannot write " + out_path);
  return 0;
}
