"""The lockstep tick under each PPC law, side by side (issue 15 item 1).

Run from the repo root::

    .venv/bin/python -m benchmarks.bench_ppc [--duration 20] [--repeats 5] [--rounds 3]
        [--profile slow_varying] [--scenario free]

Times :func:`teleop_net.sim._lockstep` (both sides, both delay lines; set-up and metrics
not timed) for ``proposed,ppc=LAW`` with LAW in sampled, slope_limited, printed, off, in
one process, the laws interleaved round by round so that they share the machine's state;
reports the median us per tick of every law over all its runs, the fastest run, and the
ratio of the medians to ``slope_limited`` (the law before issue 15). Prints a markdown
table and one JSON line (``BENCH_JSON {...}``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

from benchmarks.bench_sim import HERE, machine

LAWS = ("sampled", "slope_limited", "printed", "off")


def time_law(ctrl: str, duration: float, repeats: int, profile: str, scenario: str) -> list:
    """us per tick of ``repeats`` runs of ``_lockstep`` (after one warm run)."""
    from teleop_net import sim

    inner = sim._lockstep
    timed = []

    def lockstep(*a):
        t0 = time.perf_counter()
        inner(*a)
        timed.append(time.perf_counter() - t0)

    sim._lockstep = lockstep
    try:
        sim.run_experiment(sim.make_experiment(ctrl, profile, scenario, 0.01, 0))  # warm
        timed.clear()
        for _ in range(repeats):
            sim.run_experiment(sim.make_experiment(ctrl, profile, scenario, duration, 0))
    finally:
        sim._lockstep = inner
    n = int(round(duration / sim.DT))
    return [t / n * 1e6 for t in timed]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated s per run")
    ap.add_argument("--repeats", type=int, default=5, help="runs per law and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--profile", default="slow_varying")
    ap.add_argument("--scenario", default="free")
    args = ap.parse_args(argv)
    runs = {law: [] for law in LAWS}
    for k in range(args.rounds):
        order = LAWS if k % 2 == 0 else LAWS[::-1]
        for law in order:
            runs[law].extend(time_law(f"proposed,ppc={law}", args.duration, args.repeats,
                                      args.profile, args.scenario))
    med = {law: statistics.median(v) for law, v in runs.items()}
    cmd = " ".join([os.path.relpath(sys.executable, HERE), "-m", "benchmarks.bench_ppc"]
                   + sys.argv[1:] if argv is None else list(argv))
    info = machine()
    print(f"Machine: {info['cpu']}, {info['cpus']} CPUs; Python {info['python']}, numba "
          f"{info['numba']}, numpy {info['numpy']}.")
    print(f"Command: `{cmd}`\n")
    print(f"| `proposed,ppc=...` ({args.profile}, {args.scenario}) | us/tick, median of "
          f"{args.rounds} x {args.repeats} x {args.duration:g} s | fastest | / slope_limited |")
    print("|---|---|---|---|")
    for law in LAWS:
        print(f"| {law} | {med[law]:.3f} | {min(runs[law]):.3f} | "
              f"{med[law] / med['slope_limited']:.3f} |")
    result = {"machine": info, "command": cmd, "us_per_tick": med,
              "min_us_per_tick": {law: min(v) for law, v in runs.items()},
              "ratio_to_slope_limited": {law: med[law] / med["slope_limited"] for law in LAWS}}
    print("BENCH_JSON " + json.dumps(result))
    return result


if __name__ == "__main__":
    main()
