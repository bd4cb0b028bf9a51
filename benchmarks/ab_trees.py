"""A/B of source trees in one process: the lockstep tick of each, runs interleaved.

Run from the repo root::

    .venv/bin/python -m benchmarks.ab_trees DIR[:SPEC] DIR[:SPEC] ... [--duration 30] [--rounds 10]

Each DIR holds a ``teleop_net/`` (e.g. ``git archive <rev> teleop_net | tar -x -C DIR``);
SPEC is a controller spec (default ``proposed``; the same DIR may appear with several
specs, e.g. ``.:proposed`` and ``.:proposed,fuzzy=0`` to price a block). Every tree is
copied under its own package name (``tn_<dir>``, its own numba cache) and imported into
this process, then the runs alternate (order reversed every round), so all trees see the
same machine state: on this shared VM single runs move by 10-40 %, interleaved medians do
not. Only :func:`sim._lockstep` is timed, with the thread's CPU clock. Prints per tree the
median and min us per tick, the ratio to the first, and the first joint's rms position
error (to see that a change kept the trajectory).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import shutil
import statistics
import sys
import tempfile
import time


def _alias(tree: str, root: str) -> str:
    """Copy ``tree/teleop_net`` to ``root/tn_<name>`` with its imports renamed."""
    name = "tn_" + re.sub(r"\W", "_", os.path.basename(os.path.abspath(tree)))
    dst = os.path.join(root, name)
    if not os.path.isdir(dst):
        shutil.copytree(os.path.join(tree, "teleop_net"), dst,
                        ignore=shutil.ignore_patterns("__pycache__"))
        for dp, _, files in os.walk(dst):
            for f in files:
                if f.endswith(".py"):
                    p = os.path.join(dp, f)
                    with open(p) as fh:
                        text = fh.read()
                    with open(p, "w") as fh:
                        fh.write(text.replace("teleop_net", name))
    return name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="+", help="DIR[:controller spec]")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s per run")
    ap.add_argument("--rounds", type=int, default=10)
    args = ap.parse_args(argv)
    root = tempfile.mkdtemp(prefix="tn-ab-")
    sys.path.insert(0, root)
    runs = []
    for arg in args.trees:
        tree, _, spec = arg.partition(":")
        sim = importlib.import_module(_alias(tree, root) + ".sim")
        sim.run_experiment(sim.make_experiment(spec or "proposed", "slow_varying", "free", 0.01, 0))
        exp = sim.make_experiment(spec or "proposed", "slow_varying", "free", args.duration, 0)
        runs.append({"label": f"{tree}:{spec or 'proposed'}", "sim": sim, "exp": exp,
                     "inner": sim._lockstep, "cpu": [], "err": None})
    for r in range(args.rounds):
        for run in (runs if r % 2 == 0 else runs[::-1]):
            def timed(*a, run=run):
                c0 = time.thread_time()
                run["inner"](*a)
                run["cpu"].append(time.thread_time() - c0)
            run["sim"]._lockstep = timed
            run["err"] = run["sim"].run_experiment(run["exp"]).metrics["e_ps_rms_rad"]
            run["sim"]._lockstep = run["inner"]
    n = args.duration / runs[0]["exp"].dt
    base = None
    for run in runs:
        us = [c / n * 1e6 for c in run["cpu"]]
        med = statistics.median(us)
        base = base or med
        print(f"{run['label']:40s} median {med:.3f} us/tick  min {min(us):.3f}  "
              f"ratio {med / base:.3f}  e_ps_rms[0] {run['err'][0]:.6g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
