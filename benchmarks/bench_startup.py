"""Start-up cost of ``teleop-net run`` (the default one-host site), side by side.

For each interpreter given (``--python``, e.g. two worktrees' ``.venv/bin/python``: each
imports its own checkout), alternately, ``--reps`` times: ``python -m teleop_net.cli run
--no-dash --no-fifo --duration D --json`` into a fresh runs folder, timing

- ``to_alive_s``: from the run's registration (``launcher.json`` ``started_at``) to the
  moment every role was alive (``start.json`` ``t_start_wall`` minus the 0.3 s start lead);
  it includes the 1 s calibration loop, the roles' process start-up and their sessions;
- ``wall_s``: the whole command.

Prints medians per interpreter and their ratio (machine load changes between runs, so
only the side-by-side medians mean anything)::

    python benchmarks/bench_startup.py --python /work/main/.venv/bin/python \\
        --python .venv/bin/python --reps 5
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

START_LEAD_S = 0.3   # teleop_net.runtime.launcher.START_LEAD_S


def one(python: str, duration: float) -> dict:
    with tempfile.TemporaryDirectory() as td:
        runs = Path(td) / "runs"
        t0 = time.perf_counter()
        r = subprocess.run([python, "-m", "teleop_net.cli", "run", "--no-dash", "--no-fifo",
                            "--duration", str(duration), "--json", "--runs-dir", str(runs)],
                           capture_output=True, text=True, cwd=td, timeout=600)
        wall = time.perf_counter() - t0
        if r.returncode not in (0, 3):
            raise SystemExit(f"{python}: run failed ({r.returncode}): {r.stderr[-500:]}")
        run_dir = Path(json.loads(r.stdout)["run_dir"])
        if not run_dir.is_absolute():
            run_dir = Path(td) / run_dir
        reg = json.loads((run_dir / "launcher.json").read_text())
        start = json.loads((run_dir / "start.json").read_text())
        return {"to_alive_s": start["t_start_wall"] - START_LEAD_S - reg["started_at"],
                "wall_s": wall, "load": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--python", action="append", required=True)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1.0)
    a = ap.parse_args()
    res: dict = {p: [] for p in a.python}
    for _ in range(a.reps):
        for p in a.python:
            res[p].append(one(p, a.duration))
    base = None
    for p, rs in res.items():
        med = {k: statistics.median(r[k] for r in rs) for k in ("to_alive_s", "wall_s")}
        base = base or med
        each = ", ".join(f"{r['to_alive_s']:.2f}" for r in rs)
        print(f"{p}: to_alive median {med['to_alive_s']:.3f} s ({each}), wall median "
              f"{med['wall_s']:.2f} s, ratio to first {med['to_alive_s'] / base['to_alive_s']:.2f} "
              f"/ {med['wall_s'] / base['wall_s']:.2f}, load {min(r['load'] for r in rs):.1f}-"
              f"{max(r['load'] for r in rs):.1f}")


if __name__ == "__main__":
    main()
