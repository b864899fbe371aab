#!/usr/bin/python3
"""Instructions per rollout step of the runtime kernel, by function, class and source line.

Runs `beliefdrive bench model` twice under bench/icount (exact counts by single-stepping) with
two horizons on one block of samples, one thread, and divides the difference by the difference
of the horizons: what one block-step (one register of samples through one step) executes, without
the per-call setup. Then groups the executed instructions with nm, objdump and (for a binary built
with -g) addr2line. docs/performance.md, "2026-12-24 (5): instruction counts".

  /usr/bin/python3 tools/profiling/icount_report.py --binary build/release/apps/beliefdrive/beliefdrive \
      [--model models/bline.bdm] [--isa avx512] [--lines 2]
"""
import argparse
import bisect
import collections
import os
import re
import subprocess
import sys
import tempfile

KERNEL = {"avx512": "ArchKernel<xsimd::avx512f>::Run<float>", "avx2": "ArchKernel<xsimd::fma3<xsimd::avx2> >::Run<float>",
          "sse2": "ArchKernel<xsimd::sse2>::Run<float>"}


def run(cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def symbols(binary):
    """(start, size, demangled name) of the text symbols, sorted."""
    out = []
    for line in run(["nm", "-C", "--defined-only", "-S", binary]).splitlines():
        parts = line.split(" ", 3)
        if len(parts) == 4 and parts[2] in "tTwW":
            out.append((int(parts[0], 16), int(parts[1], 16), parts[3]))
    return sorted(out)


def count(icount, binary, offset, args, path):
    subprocess.run([icount, "%x" % offset, path, binary] + args, check=True, stdout=subprocess.DEVNULL)
    counts = {}
    with open(path) as f:
        for line in f:
            if not line.startswith("#"):
                address, n = line.split()
                counts[int(address, 16)] = int(n)
    return counts


def classify(op, operands):
    if re.match(r"vfn?m(add|sub)|vmul", op):
        return "vector multiply / FMA"
    if re.match(r"v(div|sqrt)", op):
        return "vector divide / sqrt"
    if op.startswith("vmov") and "(" in operands:
        return "vector load / store"
    if op.startswith("v"):
        return "vector other (add, min/max, compare, blend, shuffle, move)"
    return "scalar (integer, branches, addresses)"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--binary", required=True, help="the beliefdrive CLI (with -g for --lines)")
    ap.add_argument("--icount", default=None, help="bench/icount (default: next to the binary's build tree)")
    ap.add_argument("--model", default="models/bline.bdm")
    ap.add_argument("--isa", default="avx512", choices=sorted(KERNEL))
    ap.add_argument("--horizons", type=int, nargs=2, default=[20, 40])
    ap.add_argument("--lines", type=int, default=0, help="also group by source line, this many inline frames deep")
    o = ap.parse_args()
    binary = os.path.abspath(o.binary)
    icount = o.icount or os.path.join(os.path.dirname(binary), "..", "..", "bench", "icount")
    syms = symbols(binary)
    kernel = [s for s in syms if KERNEL[o.isa] in s[2] and "cold" not in s[2]]
    if len(kernel) != 1:
        sys.exit("icount_report: expected one symbol matching %s, found %d" % (KERNEL[o.isa], len(kernel)))
    h0, h1 = o.horizons
    steps = h1 - h0
    with tempfile.TemporaryDirectory() as tmp:
        runs = [count(icount, binary, kernel[0][0],
                      ["bench", "model", "--model", o.model, "--samples", "16", "--horizon", str(h), "--json",
                       "--no-libtorch", "--threads", "1", "--repeats", "1", "--isa", o.isa],
                      os.path.join(tmp, "h%d.txt" % h)) for h in (h0, h1)]
    per_step = {a: (runs[1].get(a, 0) - runs[0].get(a, 0)) / steps for a in set(runs[0]) | set(runs[1])}
    per_step = {a: c for a, c in per_step.items() if c > 0}

    disasm = {}
    for line in run(["objdump", "-d", "--no-show-raw-insn", binary]).splitlines():
        m = re.match(r"\s*([0-9a-f]+):\s+(\S+)\s*(.*)", line)
        if m:
            disasm[int(m.group(1), 16)] = (m.group(2), m.group(3))
    starts = [s[0] for s in syms]

    def function(address):
        i = bisect.bisect_right(starts, address) - 1
        name = syms[i][2] if i >= 0 else "?"
        name = name.replace("xsimd::batch<float, xsimd::avx512f>", "T").replace("beliefdrive::runtime::", "")
        name = name.replace("(anonymous namespace)::", "")
        return re.sub(r"\(.*", "", name)[:70]

    total = sum(per_step.values())
    print("instructions per block-step (16 samples on AVX-512, %d-step difference): %.0f" % (steps, total))
    by_class = collections.Counter()
    by_function = collections.defaultdict(collections.Counter)
    for a, c in per_step.items():
        op, operands = disasm.get(a, ("?", ""))
        k = classify(op, operands)
        by_class[k] += c
        by_function[function(a)][k] += c
    print("\nby class:")
    for k, v in by_class.most_common():
        print("  %7.0f  %5.1f %%  %s" % (v, 100 * v / total, k))
    print("\nby function (multiply/FMA, divide, other vector, loads/stores, scalar):")
    for f, c in sorted(by_function.items(), key=lambda kv: -sum(kv[1].values())):
        print("  %7.0f  %5.0f %4.0f %5.0f %5.0f %5.0f  %s" % (
            sum(c.values()), c["vector multiply / FMA"], c["vector divide / sqrt"],
            c["vector other (add, min/max, compare, blend, shuffle, move)"], c["vector load / store"],
            c["scalar (integer, branches, addresses)"], f))
    if o.lines > 0:
        addresses = sorted(per_step)
        out = run(["addr2line", "-e", binary, "-i", "-a"] + ["%x" % a for a in addresses]).splitlines()
        frames, current = collections.defaultdict(list), None
        for line in out:
            if line.startswith("0x"):
                current = int(line, 16)
            else:
                frames[current].append(re.sub(r" \(discriminator.*", "", line).split("/include/beliefdrive/")[-1])
        by_line = collections.Counter()
        for a in addresses:
            by_line[" > ".join(list(reversed(frames[a]))[:o.lines])] += per_step[a]
        print("\nby source line (outermost %d inline frames):" % o.lines)
        for k, v in by_line.most_common(40):
            print("  %7.0f  %s" % (v, k))


if __name__ == "__main__":
    main()
