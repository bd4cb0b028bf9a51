"""The lockstep tick under each PPC law, side by side (issue 15 item 1).

Run from the repo root::

    .venv/bin/python -m benchmarks.bench_ppc [--duration 20] [--repeats 5] [--rounds 3]
        [--profile slow_varying] [--scenario free]

Times :func:`teleop_net.sim._lockstep` (both sides, both delay lines; set-up and metrics
not timed) for ``proposed,ppc=LAW`` with LAW in sampled, slope_limited, printed, off, in
one process, the laws interleaved round by round so that they share the machine's state;
reports the median us per tick of every law over all its runs, the fastest run, and the
ratio of the medians to ``slope_limited`` (the law before issue 15). Then the PPC alone:
the three joints' outputs of one side per tick along the slave's recorded errors of one run
(sampled: :func:`ppc_output_sampled` on the extrapolated error, with its warm start;
slope_limited: the two slope-limit roots and :func:`ppc_output`), ns per side-tick, the
same loops interleaved. Prints markdown tables and one JSON line (``BENCH_JSON {...}``).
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


def _kernel_loops():
    import numpy as np
    from teleop_net.jit import njit
    from teleop_net.kernels import ppc

    @njit
    def sampled(E, A, kappa):
        s = 0.0
        y, z, dz = np.zeros(3), np.zeros(3), np.zeros(3)
        for k in range(1, E.shape[0]):
            for j in range(3):
                e0 = 2.0 * E[k, j] - E[k - 1, j]
                u, y[j], z[j], dz[j] = ppc.ppc_output_sampled(
                    e0, A[k], 0.5, 1.0, 4.0, 1e-3, kappa, y[j], z[j], dz[j])
                s += u
        return s

    @njit
    def slope_limited(E, A, g):
        s = 0.0
        yhi = 0.0
        ylo = 0.0
        for k in range(1, E.shape[0]):
            c = g * A[k] * A[k] / 4.0
            if c <= 9.0:
                yhi = 0.0
                ylo = 0.0
            else:
                yhi = ppc.ppc_slope_limit(c, 0.5, yhi if yhi > 0 else 0.5, -0.499, 0.999)
                ylo = ppc.ppc_slope_limit(c, 0.5, ylo if ylo < 0 else -0.25, -0.499, 0.999)
            for j in range(3):
                u, _ = ppc.ppc_output(E[k, j], A[k], 0.5, 1.0, 4.0, 1e-3, g, ylo, yhi)
                s += u
        return s

    return sampled, slope_limited


def time_kernels(duration: float, rounds: int, profile: str, scenario: str) -> dict:
    """ns per side-tick of the PPC alone along a recorded run's slave errors."""
    from teleop_net import sim
    from teleop_net.kernels.layout import CP_PPC_GMAX, R_A, R_E

    res = sim.run_experiment(sim.make_experiment("proposed", profile, scenario, duration, 0))
    g = float(sim.make_sides(res.experiment)[1].params.cp[CP_PPC_GMAX])
    E, A = res.rec_s[:, R_E:R_E + 3].copy(), res.rec_s[:, R_A].copy()
    sampled, slope = _kernel_loops()
    sampled(E, A, 1.0 / g)
    slope(E, A, g)
    out = {"sampled": [], "slope_limited": []}
    for _ in range(rounds):
        for name, f, arg in (("sampled", sampled, 1.0 / g), ("slope_limited", slope, g)):
            t0 = time.perf_counter()
            f(E, A, arg)
            out[name].append((time.perf_counter() - t0) / E.shape[0] * 1e9)
    return {k: statistics.median(v) for k, v in out.items()}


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
    kern = time_kernels(args.duration, 7 * args.rounds, args.profile, args.scenario)
    print(f"\nThe PPC alone (3 joints of the slave per tick, median of {7 * args.rounds} loops "
          f"over {args.duration:g} s): sampled {kern['sampled']:.0f} ns, slope_limited "
          f"{kern['slope_limited']:.0f} ns per side-tick.")
    result = {"machine": info, "command": cmd, "us_per_tick": med, "ppc_ns_per_side_tick": kern,
              "min_us_per_tick": {law: min(v) for law, v in runs.items()},
              "ratio_to_slope_limited": {law: med[law] / med["slope_limited"] for law in LAWS}}
    print("BENCH_JSON " + json.dumps(result))
    return result


if __name__ == "__main__":
    main()
