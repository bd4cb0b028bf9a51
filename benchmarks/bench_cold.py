"""Cold first command: wall time of a ``teleop-net`` command with an empty JIT cache.

Run from the repo root::

    .venv/bin/python -m benchmarks.bench_cold [--baseline DIR] [--repeats 3] [-- ARGS...]

ARGS default to ``sim --duration 0.1 --json`` (the lockstep simulator compiles the model
kernels and the delay line; ``warm`` compiles everything). Each repeat runs the command as
a fresh process with ``TELEOP_NET_CACHE`` pointing at an empty folder, so numba compiles
everything it calls; with ``--baseline DIR`` (a folder holding an earlier ``teleop_net/``,
e.g. ``git archive <rev> teleop_net | tar -x -C DIR``) the two trees alternate, so both see
the same machine state. Also prints when the first stderr line arrived (the progress line
of :mod:`teleop_net.runtime.warm`) and, for a second run on the now warm cache, its wall time.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time


def _run(tree: str, args: list[str], cache: str) -> tuple[float, float, int]:
    """(wall s, s to the first stderr line or nan, returncode) of one process."""
    env = dict(os.environ, TELEOP_NET_CACHE=cache, PYTHONPATH=tree)
    env.pop("NUMBA_CACHE_DIR", None)
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "teleop_net.cli", *args], cwd=tree, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = float("nan")
    line = p.stderr.readline()
    if line:
        first = time.perf_counter() - t0
    p.stderr.read()
    rc = p.wait()
    return time.perf_counter() - t0, first, rc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", help="directory holding an earlier teleop_net/")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("args", nargs="*", default=["sim", "--duration", "0.1", "--json"])
    a = ap.parse_args(argv)
    trees = [("this tree", os.getcwd())]
    if a.baseline:
        trees.insert(0, ("baseline", os.path.abspath(a.baseline)))
    res: dict = {name: {"cold": [], "first": [], "warm": []} for name, _ in trees}
    for r in range(a.repeats):
        order = trees if r % 2 == 0 else trees[::-1]
        for name, tree in order:
            cache = tempfile.mkdtemp(prefix="tn-cold.")
            try:
                wall, first, rc = _run(tree, a.args, cache)
                if rc != 0:
                    print(f"{name}: exit {rc}", file=sys.stderr)
                    return 1
                warm, _, _ = _run(tree, a.args, cache)
            finally:
                shutil.rmtree(cache, ignore_errors=True)
            res[name]["cold"].append(wall)
            res[name]["first"].append(first)
            res[name]["warm"].append(warm)
            print(f"  {name:10s} cold {wall:7.1f} s  first stderr line {first:5.2f} s  "
                  f"warm {warm:5.2f} s", flush=True)
    base = statistics.median(res[trees[0][0]]["cold"])
    print(f"command: teleop-net {' '.join(a.args)}")
    for name, _ in trees:
        c = statistics.median(res[name]["cold"])
        print(f"{name:10s} cold median {c:7.1f} s (min {min(res[name]['cold']):.1f})  "
              f"ratio {c / base:.3f}  first line median {statistics.median(res[name]['first']):.2f} s  "
              f"warm median {statistics.median(res[name]['warm']):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
