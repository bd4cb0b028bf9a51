"""Where the lockstep tick spends its time, by jitted function (perf samples + numba symbols).

Run from the repo root, as root, with ``perf`` installed::

    .venv/bin/python -m benchmarks.jit_profile [--duration 400] [--controller proposed]

``perf`` cannot name numba's JIT code (it shows ``[unknown]`` addresses in an anonymous
map). This script compiles the kernels into an empty numba cache (a compiled library keeps
its LLVM module, a cache-loaded one does not: expect the cold compile, ~1.5 min), asks
llvmlite for the address of every function in the ``_lockstep`` library, samples the
process with ``perf record -e cpu-clock`` during one long run, and attributes each sample
to the function whose code starts just below it. Functions numba inlined (``inline=
"always"``) count in their caller. Samples outside the JIT code (libm, numpy metrics, page
clearing of the recording buffers) are listed by DSO. Percentages are of the JIT samples.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import os
import signal
import subprocess
import sys
import tempfile
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=400.0, help="simulated s of the profiled run")
    ap.add_argument("--controller", default="proposed")
    ap.add_argument("--freq", type=int, default=20000, help="perf sampling frequency [Hz]")
    ap.add_argument("--annotate", metavar="NAME", help="also list the hottest instructions of "
                    "the JIT function whose short name ends with NAME (e.g. plant_step)")
    ap.add_argument("--top", type=int, default=60, help="instructions listed by --annotate")
    args = ap.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix="tn-prof-")
    os.environ["TELEOP_NET_CACHE"] = os.path.join(tmp, "cache")   # cold: keep the modules
    from teleop_net import sim

    exp = sim.make_experiment(args.controller, "slow_varying", "free", args.duration, 0)
    sim.run_experiment(sim.make_experiment(args.controller, "slow_varying", "free", 0.01, 0))
    data = os.path.join(tmp, "perf.data")
    rec = subprocess.Popen(["perf", "record", "-e", "cpu-clock", "-F", str(args.freq), "-p",
                            str(os.getpid()), "-o", data],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    t0 = time.perf_counter()
    sim.run_experiment(exp)
    wall = time.perf_counter() - t0
    rec.send_signal(signal.SIGINT)
    rec.wait()
    out = subprocess.run(["perf", "script", "-i", data, "-F", "ip,sym,dso"],
                         capture_output=True, text=True).stdout
    jit = collections.Counter()
    other = collections.Counter()
    for line in out.splitlines():
        parts = line.split(None, 1)
        if len(parts) < 2:
            continue
        if "perf-" in parts[1] or "[unknown]" in parts[1]:
            jit[int(parts[0], 16)] += 1
        else:
            other[parts[1].strip()] += 1
    syms = []
    for cres in sim._lockstep.overloads.values():
        mod = getattr(cres.library, "_final_module", None)
        for f in (mod.functions if mod is not None else ()):
            if f.is_declaration:
                continue
            try:
                addr = cres.library.get_pointer_to_function(f.name)
            except Exception:  # noqa: BLE001 - some helpers have no address
                addr = 0
            if addr:
                syms.append((addr, f.name))
    syms.sort()
    addrs = [a for a, _ in syms]
    by_fn = collections.Counter()
    for ip, c in jit.items():
        i = bisect.bisect_right(addrs, ip) - 1
        by_fn[_short(syms[i][1]) if i >= 0 else "?"] += c
    n_jit = sum(jit.values())
    print(f"run of {args.duration:g} simulated s took {wall:.2f} s; {n_jit} JIT samples")
    for name, c in by_fn.most_common(12):
        print(f"  {100.0 * c / max(n_jit, 1):5.1f} %  {name}")
    print("outside the JIT code (samples, % of the JIT samples):")
    for name, c in other.most_common(20):
        print(f"  {c:7d} {100.0 * c / max(n_jit, 1):6.1f} %  {name[:100]}")
    if args.annotate:
        _annotate(args.annotate, syms, jit, args.top, tmp)
    return 0


def _annotate(name, syms, jit, top, tmp):
    """Per-instruction samples of one JIT function: its code bytes are read from this
    process's memory (up to the next symbol) and disassembled with objdump. With
    cpu-clock sampling an instruction's count includes skid: samples pile up just after a
    long-latency instruction (a division, a dependent load), which is what to look for."""
    import ctypes

    pick = [i for i, (_, n) in enumerate(syms) if _short(n).endswith(name)]
    if not pick:
        print(f"--annotate: no JIT function ending with {name}")
        return
    i = pick[0]
    start = syms[i][0]
    end = syms[i + 1][0] if i + 1 < len(syms) else start + 65536
    code = ctypes.string_at(start, end - start)
    path = os.path.join(tmp, "code.bin")
    with open(path, "wb") as fh:
        fh.write(code)
    dis = subprocess.run(["objdump", "-D", "-b", "binary", "-m", "i386:x86-64",
                          f"--adjust-vma={start:#x}", path], capture_output=True, text=True).stdout
    text = {}
    for line in dis.splitlines():
        head, _, rest = line.partition(":")
        try:
            a = int(head.strip(), 16)
        except ValueError:
            continue
        text[a] = rest.split("\t")[-1].strip()
    counts = {a: c for a, c in jit.items() if start <= a < end}
    total = sum(counts.values())
    print(f"{_short(syms[i][1])}: {end - start} bytes, {total} samples; hottest instructions:")
    hot = sorted(counts.items(), key=lambda kv: -kv[1])
    for a, c in hot[:top]:
        print(f"  {100.0 * c / max(total, 1):5.1f} %  {a - start:#7x}  {text.get(a, '?')}")
    order = sorted(text)
    print("the five hottest in context (samples per instruction):")
    for a, _ in hot[:5]:
        k = bisect.bisect_left(order, a)
        for b in order[max(0, k - 12):k + 4]:
            mark = ">" if b == a else " "
            print(f"  {mark} {counts.get(b, 0):5d}  {b - start:#7x}  {text[b]}")
        print()


def _short(mangled: str) -> str:
    """``_ZN10teleop_net7kernels5plant10plant_stepB...`` -> ``kernels.plant.plant_step``."""
    s = mangled.split("_ZN", 1)[-1]
    parts = []
    i = 0
    while i < len(s) and s[i].isdigit():
        j = i
        while j < len(s) and s[j].isdigit():
            j += 1
        n = int(s[i:j])
        parts.append(s[j:j + n])
        i = j + n
    return ".".join(parts[1:]) if parts else mangled


if __name__ == "__main__":
    sys.exit(main())
