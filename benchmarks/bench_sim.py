"""Lockstep simulator benchmark (issue 2): jitted loop vs its plain-Python reference.

Run from the repo root::

    .venv/bin/python -m benchmarks.bench_sim [--duration 60] [--repeats 5] [--ref-duration 2]
        [--baseline DIR]

(a) the jitted lockstep simulator of the proposed scheme (slow_varying profile, free
    scenario; both sides at 1 kHz, fuzzy, PPC, observers, two delay lines), ``--duration``
    simulated seconds, ``--repeats`` runs, median; only :func:`teleop_net.sim._lockstep` is
    timed (set-up and metrics are not);
(b) the same loop with ``NUMBA_DISABLE_JIT=1`` (:mod:`benchmarks.naive_sim`), in a child
    process of the same run, ``--ref-duration`` simulated seconds, scaled per tick;
(c) JIT warm-up: a fresh process with an empty ``NUMBA_CACHE_DIR`` (cold: compile) and
    again with that cache populated (warm: load), time of the first ``run_experiment``;
(d) the per-kernel breakdown (:mod:`benchmarks.bench_kernels`);
(e) with ``--baseline DIR`` (a copy of an earlier tree holding ``teleop_net/``): (a) and (d)
    of that tree too, in child processes of the same run (``PYTHONPATH=DIR``), interleaved
    with the current tree's repeats, for a side-by-side before/after on the same machine state;
(f) end to end (issue 12), ``--e2e-duration`` simulated s (default 300) of the CLI's default
    experiment: in one process, each run's kernel (``_lockstep``), the recordings' page
    mapping (``_touched``), the rest of the set-up, the post-processing on the critical
    path (from the kernel's end: ``compute_metrics``, counters, and the JSON text as
    ``cli.print_json`` builds it; ``operator_reference``, which may run in a thread beside
    the kernel, is reported on its own) and its fraction of the kernel; then
    ``teleop-net sim --duration D --json`` as a subprocess (warm JIT cache), wall time, and
    ``--duration 0.001`` (start-up: imports, cache load, profile, exit) beside it, each with
    the environment as it is and with Python's bytecode cached (``PYTHONPYCACHEPREFIX``:
    matters where ``PYTHONDONTWRITEBYTECODE`` is set), plus the start-up's floor
    (``python -c`` of nothing, ``import numpy``, ``import numba``, ``import
    teleop_net.sim``); with ``--e2e-out``, ``--out DIR`` runs too (their write time reported
    separately). ``--e2e-only`` runs just (f); with ``--baseline``, (f) of that tree too
    (in-process part and CLI, interleaved).

Times are wall clock (``perf_counter``); the thread's CPU time (``thread_time``, which
excludes time the scheduler gave the core to another process) is reported alongside.

Prints a markdown table and one JSON line (``BENCH_JSON {...}``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_WARM_SNIPPET = r"""
import time, json
t0 = time.perf_counter()
from teleop_net import sim
t1 = time.perf_counter()
sim.run_experiment(sim.make_experiment({ctrl!r}, 'slow_varying', 'free', 0.01, 0))
t2 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "first_run_s": t2 - t1}}))
"""


def machine() -> dict:
    model = cores = "?"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            k, _, v = line.partition(":")
            if k.strip() == "Model name":
                model = v.strip()
            elif k.strip() == "CPU(s)":
                cores = v.strip()
    except OSError:
        pass
    import numba
    import numpy

    return {"cpu": model, "cpus": cores, "python": platform.python_version(),
            "numba": numba.__version__, "numpy": numpy.__version__}


def time_jitted(ctrl: str, duration: float, repeats: int) -> dict:
    from teleop_net import sim

    inner = sim._lockstep
    timed = []
    cpu = []

    def lockstep(*a):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        inner(*a)
        timed.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)

    sim._lockstep = lockstep
    try:
        sim.run_experiment(sim.make_experiment(ctrl, "slow_varying", "free", 0.01, 0))  # warm
        timed.clear()
        cpu.clear()
        for _ in range(repeats):
            sim.run_experiment(sim.make_experiment(ctrl, "slow_varying", "free", duration, 0))
    finally:
        sim._lockstep = inner
    n = int(round(duration / sim.DT))
    med = statistics.median(timed)
    return {"controller": ctrl, "sim_s": duration, "repeats": repeats, "ticks": n,
            "median_s": med, "min_s": min(timed), "max_s": max(timed),
            "us_per_tick": med / n * 1e6, "ticks_per_s": n / med, "x_real_time": duration / med,
            "cpu_us_per_tick": statistics.median(cpu) / n * 1e6, "sim": sim.__file__}


def _child_json(args: list, pythonpath: str | None, script: str) -> dict:
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    cwd = HERE
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
        cwd = pythonpath
    out = subprocess.run([sys.executable, os.path.join(HERE, "benchmarks", script)] + args,
                         cwd=cwd, env=env, check=True, capture_output=True, text=True).stdout
    line = [x for x in out.splitlines() if x.startswith("CHILD_JSON ") or x.startswith("KERNELS_JSON ")][-1]
    return json.loads(line.split(" ", 1)[1])


def time_jitted_child(ctrl: str, duration: float, repeats: int, tree: str | None) -> dict:
    """(a) in a child process, of ``tree`` (a directory holding teleop_net/) or this one."""
    return _child_json(["--_child", ctrl, str(duration), str(repeats)], tree, "bench_sim.py")


def kernels_child(tree: str | None, repeats: int) -> dict:
    return _child_json(["--repeats", str(repeats)], tree, "bench_kernels.py")


def time_reference(ctrl: str, duration: float) -> dict:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-m", "benchmarks.naive_sim", "--controller", ctrl,
                          "--duration", str(duration)], cwd=HERE, env=env, check=True,
                         capture_output=True, text=True).stdout
    r = json.loads(out.strip().splitlines()[-1])
    r["ticks_per_s"] = 1e6 / r["us_per_tick"]
    r["x_real_time"] = r["ticks_per_s"] * 1e-3
    return r


def time_warmup(ctrl: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="tn-numba-cache-") as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        env.pop("NUMBA_DISABLE_JIT", None)
        res = {}
        for label in ("cold", "warm"):
            out = subprocess.run([sys.executable, "-c", _WARM_SNIPPET.format(ctrl=ctrl)], cwd=HERE,
                                 env=env, check=True, capture_output=True, text=True).stdout
            res[label] = json.loads(out.strip().splitlines()[-1])
    return res


_E2E_SNIPPET = r"""
import contextlib, io, json, sys, time
from teleop_net.cli import output as cli
from teleop_net.model import metrics
from teleop_net import sim
T = {{}}
def timed(key, f):
    def g(*a):
        t = time.perf_counter()
        r = f(*a)
        T[key] = T.get(key, 0.0) + time.perf_counter() - t
        T[key + "_end"] = time.perf_counter()
        return r
    return g
sim._lockstep = timed("kernel", sim._lockstep)
sim._touched = timed("map", sim._touched)
sim.operator_reference = timed("ref", sim.operator_reference)
sim.compute_metrics = timed("metrics", sim.compute_metrics)
sim.run_experiment(sim.make_experiment("proposed", "slow_varying", "free", 0.01, 0))  # warm
out = []
for _ in range({repeats}):
    T.clear()
    exp = sim.make_experiment("proposed", "slow_varying", "free", {duration}, 0)
    t0 = time.perf_counter()
    res = sim.run_experiment(exp)
    t1 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        cli.print_json({{"config": {{}}, "metrics": res.metrics}})
    t2 = time.perf_counter()
    # post-processing on the critical path: from the kernel's end to the JSON text (the
    # operator reference may have run beside the kernel, in a thread)
    post = (t1 - T["kernel_end"]) + (t2 - t1)
    out.append({{"kernel_s": T["kernel"], "post_s": post, "json_s": t2 - t1, "map_s": T["map"],
                "metrics_s": T["metrics"], "ref_s": T["ref"],
                "ref_overlapped": T["ref_end"] < T["kernel_end"],
                "setup_s": (T["kernel_end"] - t0) - T["kernel"] - T["map"],
                "total_s": t2 - t0}})
    del res
print("CHILD_JSON " + json.dumps(out))
"""


def time_post_child(duration: float, repeats: int, tree: str | None) -> list:
    """(f), in-process part: per run kernel / set-up / post-processing, in a child process
    of ``tree`` (a directory holding teleop_net/) or of this one."""
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    cwd = HERE
    if tree:
        env["PYTHONPATH"] = tree
        cwd = tree
    out = subprocess.run([sys.executable, "-c", _E2E_SNIPPET.format(duration=duration, repeats=repeats)],
                         cwd=cwd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads([x for x in out.splitlines() if x.startswith("CHILD_JSON ")][-1].split(" ", 1)[1])


def _env(tree: str | None = None, pyc: str | None = None) -> dict:
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    if tree:
        env["PYTHONPATH"] = tree
    if pyc:  # bytecode cached (a normal install): written once under this prefix, then read
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = pyc
    return env


def time_cli(duration: float, out_dir: str | None = None, tree: str | None = None,
             pyc: str | None = None) -> float:
    """(f): wall time of ``teleop-net sim --duration D --json`` [--out DIR] as a subprocess
    (``python -m teleop_net.cli``, what the console script runs), of ``tree`` or this one;
    ``pyc``: with Python's bytecode cached under that prefix (else the environment as it
    is: with PYTHONDONTWRITEBYTECODE=1 and no __pycache__, every start compiles the
    package's sources)."""
    cmd = [sys.executable, "-m", "teleop_net.cli", "sim", "--duration", f"{duration:g}", "--json"]
    if out_dir:
        cmd += ["--out", out_dir]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=tree or HERE, env=_env(tree, pyc), check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


# the start-up's floor: a bare interpreter, numpy, numba, the simulator's modules
_FLOOR = (("python", "pass"), ("import numpy", "import numpy"),
          ("import numba", "import numba"), ("import teleop_net.sim", "import teleop_net.sim"))


def time_floor(code: str, pyc: str | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], cwd=HERE, env=_env(None, pyc), check=True)
    return time.perf_counter() - t0


def end_to_end(duration: float, repeats: int, with_out: bool, baseline: str | None) -> dict:
    """(f): the in-process breakdown and the CLI wall times, interleaved, medians."""
    trees = [("after", None)] + ([("before", baseline)] if baseline else [])
    pyc = tempfile.mkdtemp(prefix="tn-bench-pyc-")
    for _, tree in trees:
        time_cli(0.001, tree=tree)  # the caches warm (a compile, if cold, is not timed)
        time_cli(0.001, tree=tree, pyc=pyc)  # bytecode written
    post = {k: [] for k, _ in trees}
    cli_runs = {"sim": [], "start": [], "out": [], "sim_before": [], "sim_pyc": [],
                "start_pyc": [], "sim_before_pyc": []}
    floor = {label: [] for label, _ in _FLOOR}
    floor_pyc = {label: [] for label, _ in _FLOOR}
    for _ in range(repeats):
        for k, tree in trees:
            post[k] += time_post_child(duration, 1, tree)
        cli_runs["sim"].append(time_cli(duration))
        cli_runs["sim_pyc"].append(time_cli(duration, pyc=pyc))
        if baseline:
            cli_runs["sim_before"].append(time_cli(duration, tree=baseline))
            cli_runs["sim_before_pyc"].append(time_cli(duration, tree=baseline, pyc=pyc))
        cli_runs["start"].append(time_cli(0.001))
        cli_runs["start_pyc"].append(time_cli(0.001, pyc=pyc))
        for label, code in _FLOOR:
            floor[label].append(time_floor(code))
            floor_pyc[label].append(time_floor(code, pyc))
        if with_out:
            with tempfile.TemporaryDirectory(prefix="tn-bench-out-") as d:
                cli_runs["out"].append(time_cli(duration, os.path.join(d, "run")))
    med = statistics.median
    res = {"duration_s": duration, "repeats": repeats, "in_process": {},
           "pythondontwritebytecode": os.environ.get("PYTHONDONTWRITEBYTECODE")}
    for k, runs in post.items():
        r = {f: med([x[f] for x in runs]) for f in runs[0]}
        r["post_over_kernel"] = med([x["post_s"] / x["kernel_s"] for x in runs])
        r["kernel_x_real_time"] = duration / r["kernel_s"]
        res["in_process"][k] = r
    for key, runs in cli_runs.items():
        if runs:
            res[f"cli_{key}_s"] = med(runs)
            res[f"cli_{key}_min_s"] = min(runs)
            res[f"cli_{key}_all_s"] = runs
    res["floor_s"] = {k: med(v) for k, v in floor.items()}
    res["floor_pyc_s"] = {k: med(v) for k, v in floor_pyc.items()}
    # compatibility with the earlier keys
    res["cli_s"] = res["cli_sim_s"]
    res["cli_min_s"] = res["cli_sim_min_s"]
    res["cli_x_real_time"] = duration / res["cli_s"]
    res["startup_s"] = res["cli_start_s"]
    if cli_runs["sim_before"]:
        res["cli_before_s"] = res["cli_sim_before_s"]
        res["cli_before_x_real_time"] = duration / res["cli_before_s"]
    if cli_runs["out"]:
        res["cli_out_s"] = med(cli_runs["out"])
        res["out_write_s"] = res["cli_out_s"] - res["cli_s"]
    return res


def print_end_to_end(e: dict) -> None:
    d = e["duration_s"]
    print(f"\nEnd to end, `teleop-net sim --duration {d:g} --json` (proposed, slow_varying, free), "
          f"medians of {e['repeats']}, interleaved:\n")
    print("| in one process | " + " | ".join(e["in_process"]) + " |")
    print("|---|" + "---|" * len(e["in_process"]))
    for key, label in (("kernel_s", "kernel (`_lockstep`) [s]"),
                       ("map_s", "recordings' pages mapped (`_touched`) [s]"),
                       ("setup_s", "rest of the set-up (before the kernel ends) [s]"),
                       ("post_s", "post-processing after the kernel (metrics, JSON) [s]"),
                       ("metrics_s", "of which `compute_metrics` [s]"),
                       ("json_s", "of which JSON [s]"),
                       ("ref_s", "`operator_reference` (in a thread beside the kernel: after) [s]"),
                       ("total_s", "total [s]"),
                       ("post_over_kernel", "post-processing / kernel"),
                       ("kernel_x_real_time", "kernel x real time")):
        print(f"| {label} | " + " | ".join(f"{r[key]:.3f}" if key != "kernel_x_real_time"
                                          else f"{r[key]:.0f}x" for r in e["in_process"].values()) + " |")
    cols = [("this tree", "", "_pyc")] + ([("--baseline", "_before", "_before_pyc")]
                                          if "cli_sim_before_s" in e else [])
    print(f"\n| CLI subprocess, warm JIT cache, wall [s] | "
          + " | ".join(f"{c} (env as is) | {c} (bytecode cached)" for c, _, _ in cols) + " |")
    print("|---|" + "---|---|" * len(cols))
    for label, key in (("`sim --duration %g --json`" % d, "sim"),):
        cells = []
        for _, a, b in cols:
            for suf in (a, b):
                v = e[f"cli_{key}{suf}_s"]
                cells.append(f"{v:.3f} ({d / v:.0f}x; min {e[f'cli_{key}{suf}_min_s']:.3f})")
        print(f"| {label} | " + " | ".join(cells) + " |")
    print("| `sim --duration 0.001 --json` (start-up) | "
          f"{e['cli_start_s']:.3f} | {e['cli_start_pyc_s']:.3f} |" + (" | |" if len(cols) > 1 else ""))
    for label in e["floor_s"]:
        print(f"| `python -c \"{label}\"` | {e['floor_s'][label]:.3f} | "
              f"{e['floor_pyc_s'][label]:.3f} |" + (" | |" if len(cols) > 1 else ""))
    if "cli_out_s" in e:
        print(f"| with `--out DIR` (write time) | {e['cli_out_s']:.3f} ({e['out_write_s']:.3f}) | |"
              + (" | |" if len(cols) > 1 else ""))
    print(f"\n(PYTHONDONTWRITEBYTECODE={e['pythondontwritebytecode']!r} in the environment.)")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated s per jitted run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ref-duration", type=float, default=2.0, help="simulated s of the reference")
    ap.add_argument("--controller", action="append",
                    help="controller spec(s) to time (default: proposed and proposed,n_sub=1)")
    ap.add_argument("--baseline", help="directory holding an earlier teleop_net/ (before/after)")
    ap.add_argument("--rounds", type=int, default=3,
                    help="with --baseline: interleaved rounds of --repeats runs per tree")
    ap.add_argument("--e2e-duration", type=float, default=300.0,
                    help="simulated s of the end-to-end runs (f)")
    ap.add_argument("--e2e-repeats", type=int, default=5)
    ap.add_argument("--e2e-out", action="store_true", help="(f) also with --out DIR")
    ap.add_argument("--e2e-only", action="store_true", help="run only (f)")
    ap.add_argument("--_child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._child:
        c, d, r = args._child
        print("CHILD_JSON " + json.dumps(time_jitted(c, float(d), int(r))))
        return {}
    ctrls = args.controller or ["proposed"]
    cmd = " ".join([os.path.relpath(sys.executable, HERE), "-m", "benchmarks.bench_sim"] + sys.argv[1:])
    info = machine()
    if args.e2e_only:
        e2e = end_to_end(args.e2e_duration, args.e2e_repeats, args.e2e_out, args.baseline)
        print(f"Machine: {info['cpu']}, {info['cpus']} CPUs; Python {info['python']}, numba "
              f"{info['numba']}, numpy {info['numpy']}.")
        print(f"Command: `{cmd}`")
        print_end_to_end(e2e)
        result = {"machine": info, "command": cmd, "end_to_end": e2e}
        print("BENCH_JSON " + json.dumps(result))
        return result
    rows = []
    for c in ctrls:
        jit = time_jitted(c, args.duration, args.repeats)
        ref = time_reference(c, args.ref_duration)
        rows.append({"jit": jit, "ref": ref, "speedup": ref["us_per_tick"] / jit["us_per_tick"]})
    warm = time_warmup(ctrls[0])
    kern = {"after": kernels_child(None, 7)}
    before_after = []
    if args.baseline:
        kern["before"] = kernels_child(args.baseline, 7)
        for c in ctrls:
            runs = {"before": [], "after": []}
            for _ in range(args.rounds):
                for label, tree in (("before", args.baseline), ("after", None)):
                    runs[label].append(time_jitted_child(c, args.duration, args.repeats, tree))
            before_after.append({"controller": c, **{
                k: {"us_per_tick": statistics.median([r["us_per_tick"] for r in v]),
                    "cpu_us_per_tick": statistics.median([r["cpu_us_per_tick"] for r in v]),
                    "min_us_per_tick": min(r["min_s"] / r["ticks"] * 1e6 for r in v)}
                for k, v in runs.items()}})
    print(f"Machine: {info['cpu']}, {info['cpus']} CPUs; Python {info['python']}, numba "
          f"{info['numba']}, numpy {info['numpy']}. One core (the loop is single-threaded).")
    print(f"Command: `{cmd}`\n")
    print("| controller | jitted us/tick (median of %d x %g s) | jitted ticks/s | x real time | "
          "reference us/tick (%g s, JIT off) | reference x real time | jitted/reference |"
          % (args.repeats, args.duration, args.ref_duration))
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        j, f = r["jit"], r["ref"]
        print(f"| `{j['controller']}` | {j['us_per_tick']:.2f} (min {j['min_s'] / j['ticks'] * 1e6:.2f}) "
              f"| {j['ticks_per_s']:,.0f} | {j['x_real_time']:.0f}x | {f['us_per_tick']:,.0f} | "
              f"{f['x_real_time']:.2f}x | {r['speedup']:,.0f} |")
    print(f"\nJIT warm-up (first `run_experiment` in a fresh process, `{ctrls[0]}`): cold cache "
          f"{warm['cold']['first_run_s']:.1f} s (+ import {warm['cold']['import_s']:.1f} s), "
          f"populated cache {warm['warm']['first_run_s']:.2f} s (+ import {warm['warm']['import_s']:.1f} s).")
    for r in rows:
        print(f"`{r['jit']['controller']}` CPU time (thread_time) median: "
              f"{r['jit']['cpu_us_per_tick']:.2f} us/tick")
    if before_after:
        print("\n| controller | before us/tick wall (CPU) | after us/tick wall (CPU) | before x rt | "
              "after x rt | min before / after |")
        print("|---|---|---|---|---|---|")
        for b in before_after:
            p, q = b["before"], b["after"]
            print(f"| `{b['controller']}` | {p['us_per_tick']:.2f} ({p['cpu_us_per_tick']:.2f}) | "
                  f"{q['us_per_tick']:.2f} ({q['cpu_us_per_tick']:.2f}) | {1e3 / p['us_per_tick']:.0f}x | "
                  f"{1e3 / q['us_per_tick']:.0f}x | {p['min_us_per_tick']:.2f} / {q['min_us_per_tick']:.2f} |")
    print("\n| kernel (ns per call, median) | " + " | ".join(kern) + " |")
    print("|---|" + "---|" * len(kern))
    for k in kern["after"]:
        print(f"| {k} | " + " | ".join(f"{kern[x].get(k, float('nan')):.0f}" for x in kern) + " |")
    e2e = end_to_end(args.e2e_duration, args.e2e_repeats, args.e2e_out, args.baseline)
    print_end_to_end(e2e)
    result = {"machine": info, "command": cmd, "rows": rows, "warmup": warm, "kernels": kern,
              "before_after": before_after, "end_to_end": e2e}
    print("BENCH_JSON " + json.dumps(result))
    return result


if __name__ == "__main__":
    main()
