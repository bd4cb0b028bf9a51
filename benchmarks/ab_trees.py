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
median, 10th percentile and min us per tick, the ratios to the first (the 10th percentile
is the steadier one when the machine is noisy: contention only adds time), and the first
joint's rms position error (to see that a change kept the trajectory; it moves in the 4th
digit with round-off-level changes, BENCHMARKS.md).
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
    """Copy ``tree/teleop_net`` to ``root/tn_<name>`` with its imports renamed. A file whose
    renamed text is already there is left untouched (same path and mtime, so numba's cache
    of an unchanged tree is reused with ``--root``)."""
    name = "tn_" + re.sub(r"\W", "_", os.path.basename(os.path.abspath(tree)))
    src_root = os.path.join(tree, "teleop_net")
    dst = os.path.join(root, name)
    for dp, dirs, files in os.walk(src_root):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        out_dir = os.path.join(dst, os.path.relpath(dp, src_root))
        os.makedirs(out_dir, exist_ok=True)
        for f in files:
            out = os.path.join(out_dir, f)
            if not f.endswith(".py"):       # data files (shipped profiles, configs)
                shutil.copy2(os.path.join(dp, f), out)
                continue
            with open(os.path.join(dp, f)) as fh:
                text = fh.read().replace("teleop_net", name)
            if os.path.exists(out):
                with open(out) as fh:
                    if fh.read() == text:
                        continue
            with open(out, "w") as fh:
                fh.write(text)
    return name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="+", help="DIR[:controller spec]")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s per run")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--root", help="keep the renamed copies (and their numba caches) here "
                    "across runs; default: a fresh temporary folder (cold compiles)")
    args = ap.parse_args(argv)
    root = args.root or tempfile.mkdtemp(prefix="tn-ab-")
    os.makedirs(root, exist_ok=True)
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
    base = base10 = None
    for run in runs:
        us = [c / n * 1e6 for c in run["cpu"]]
        med = statistics.median(us)
        base = base or med
        p10 = statistics.quantiles(us, n=10)[0] if len(us) > 1 else us[0]
        base10 = base10 or p10
        print(f"{run['label']:40s} median {med:.3f} us/tick  p10 {p10:.3f}  min {min(us):.3f}  "
              f"ratio {med / base:.3f} (p10 {p10 / base10:.3f})  e_ps_rms[0] {run['err'][0]:.6g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
