"""Sweep benchmark (issue 14): experiments per second on 1 and 2 dask workers, the sweep's
overhead per experiment over direct ``run_experiment`` calls, memory per worker, and the
figures that say how it scales past one machine.

Run from the repo root::

    .venv/bin/python -m benchmarks.bench_sweep [--duration 20] [--n 64] [--rounds 3]

Each round runs the same ``--n`` experiments (``--duration`` s each: proposed and wave-tdpa,
slow and sharp profiles, free and contact, seeds) three ways, interleaved so the machine's
state is shared: (a) directly, ``make_experiment`` + ``run_experiment`` in a loop in this
process; (b) through the sweep's own dispatch and storage (:func:`teleop_net.sweep._run_on`:
batches of :func:`~teleop_net.sweep.auto_batch`, a Parquet part file per batch) on a
LocalCluster of 1 worker process; (c) the same on 2 workers. Each round starts its own
clusters, one at a time (their start-up is reported apart, not timed in), whose workers have
loaded the kernels (the worker plugin) and run a first small batch. Medians over rounds.
CPU seconds too (this process's for (a); the workers' and this process's, which holds the
client and the scheduler, for (b) and (c)), which the other load of a shared machine moves
less than wall time.

Also: dask's cost per task (no-op tasks on the 2-worker cluster), the pickled result bytes
of one experiment (what a worker sends the client), the Parquet bytes per row, the
resident memory of each worker after the rounds, and the worker plugin's kernel load.

Prints a markdown table and one JSON line (``BENCH_JSON {...}``).
"""

from __future__ import annotations

import argparse
import json
import pickle
import statistics
import tempfile
import time


def _points(n: int, duration: float):
    from teleop_net import sweep as sw
    raw = {"duration": duration, "controller": ["proposed", "wave-tdpa"],
           "profile": ["slow_varying", "sharp_varying"], "scenario": ["free", "contact"],
           "seed": {"start": 0, "stop": max(0, (n + 7) // 8 - 1)}}
    return sw.expand(sw.parse_spec(raw, "bench"))[:n]


def _direct(points) -> tuple[float, float]:
    """Wall and CPU seconds of the experiments run here, one after the other."""
    from teleop_net.sweep import _profile
    from teleop_net.sim import make_experiment, run_experiment
    t0, c0 = time.perf_counter(), time.process_time()
    for p in points:
        run_experiment(make_experiment(p.controller, _profile(p.profile), p.scenario,
                                       p.duration, p.seed))
    return time.perf_counter() - t0, time.process_time() - c0


def _worker_cpu(client) -> float:
    import psutil
    return sum(client.run(lambda: sum(psutil.Process().cpu_times()[:2])).values())


def _swept(cluster, points) -> tuple[float, int, float, float]:
    """Wall s, batch, and the CPU s of the workers and of this process (client and
    scheduler) over the sweep of ``points``."""
    from teleop_net import sweep as sw
    with tempfile.TemporaryDirectory() as tmp:
        store = sw.ResultStore(tmp)
        by_id = {p.exp_id: p for p in points}

        def finished(results):
            store.write_part([sw.make_row(by_id[e], m, err, s, w) for e, m, err, s, w in results])

        b = sw.auto_batch(len(points), cluster.nthreads())
        w0 = _worker_cpu(cluster.client)
        t0, c0 = time.perf_counter(), time.process_time()
        sw._run_on(cluster, points, b, None, finished, sw._Bar(0, 0, False))
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        wc = _worker_cpu(cluster.client) - w0
        n = len(store.rows())
    assert n == len(points), (n, len(points))
    return dt, b, wc, dc


def _noop(x):
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--noop-tasks", type=int, default=500)
    args = ap.parse_args(argv)

    import psutil
    from distributed import as_completed
    from teleop_net import sweep as sw

    points = _points(args.n, args.duration)
    sw.warm_worker()
    _direct(points[:4])  # this process's kernels loaded, profiles cached

    res = {"direct": [], "w1": [], "w2": []}
    cpu = {"direct": [], "w1": [], "w2": [], "w1_client": [], "w2_client": []}
    batches, start_s, plugin_s, rss = {}, {1: [], 2: []}, {}, {}
    for _ in range(args.rounds):
        wall, c = _direct(points)
        res["direct"].append(wall)
        cpu["direct"].append(c)
        for n in (1, 2):
            # a cluster of its own per round: no idle cluster's background work beside it
            t0 = time.perf_counter()
            cluster = sw.connect(workers=n)
            start_s[n].append(time.perf_counter() - t0)
            try:
                plugin_s[n] = list(cluster.client.run(sw.warm_worker).values())
                _swept(cluster, points[:2 * n])   # each worker's first call: imports, caches
                dt, batches[n], wc, cc = _swept(cluster, points)
                rss[n] = sorted(v / 2**20 for v in cluster.client.run(
                    lambda: psutil.Process().memory_info().rss).values())
            finally:
                cluster.close()
            res[f"w{n}"].append(dt)
            cpu[f"w{n}"].append(wc)
            cpu[f"w{n}_client"].append(cc)
    start_s = {n: statistics.median(v) for n, v in start_s.items()}

    # dask's cost per task: no-op tasks on a 2-worker cluster, results gathered as they come
    cluster = sw.connect(workers=2)
    client = cluster.client
    t0 = time.perf_counter()
    futs = [client.submit(_noop, i, pure=False) for i in range(args.noop_tasks)]
    for _f, _r in as_completed(futs, loop=client.loop, with_results=True):
        pass
    noop_ms = (time.perf_counter() - t0) / args.noop_tasks * 1e3
    cluster.close()

    one = sw.run_batch([points[0]])
    result_bytes = len(pickle.dumps(one))
    with tempfile.TemporaryDirectory() as tmp:
        store = sw.ResultStore(tmp)
        rows = [sw.make_row(points[0], one[0][1], None, one[0][3], "w")] * 100
        part = store.write_part(rows)
        parquet_per_row = part.stat().st_size / len(rows)
        part1 = store.write_part(rows[:1]).stat().st_size

    med = {k: statistics.median(v) for k, v in res.items()}
    cmed = {k: statistics.median(v) for k, v in cpu.items()}
    cpu_overhead = {n: (cmed[f"w{n}"] + cmed[f"w{n}_client"]) / cmed["direct"] - 1.0 for n in (1, 2)}
    worker_cpu_overhead = {n: cmed[f"w{n}"] / cmed["direct"] - 1.0 for n in (1, 2)}
    n = len(points)
    eps = {k: n / v for k, v in med.items()}
    overhead = med["w1"] / med["direct"] - 1.0
    per_exp_ms = med["direct"] / n * 1e3
    out = {
        "n": n, "duration_s": args.duration, "rounds": args.rounds,
        "batch": batches, "median_s": med, "all_s": res,
        "experiments_per_s": eps, "speedup_2w_over_1w": eps["w2"] / eps["w1"],
        "overhead_1w_vs_direct": overhead, "direct_ms_per_experiment": per_exp_ms,
        "cpu_median_s": cmed, "cpu_all_s": cpu, "cpu_overhead_vs_direct": cpu_overhead,
        "worker_cpu_overhead_vs_direct": worker_cpu_overhead,
        "cluster_start_s": start_s, "plugin_warm_s": plugin_s, "noop_task_ms": noop_ms,
        "result_pickle_bytes": result_bytes, "parquet_bytes_per_row_100": parquet_per_row,
        "parquet_bytes_1_row_part": part1, "worker_rss_MiB": rss,
    }
    print(f"| {n} experiments x {args.duration:g} s, median of {args.rounds} rounds | wall s | experiments/s |")
    print("|---|---|---|")
    print(f"| direct run_experiment loop (this process) | {med['direct']:.2f} | {eps['direct']:.1f} |")
    for k in (1, 2):
        print(f"| sweep, {k} worker{'s' if k > 1 else ''} (batch {batches[k]}) | "
              f"{med[f'w{k}']:.2f} | {eps[f'w{k}']:.1f} |")
    print(f"\n2 workers / 1 worker: {eps['w2'] / eps['w1']:.2f}x; sweep on 1 worker vs direct: "
          f"{overhead * 100:+.1f} % ({per_exp_ms:.1f} ms per experiment direct)")
    print(f"CPU s (median): direct {cmed['direct']:.2f}; 1 worker {cmed['w1']:.2f} + client "
          f"{cmed['w1_client']:.2f} ({cpu_overhead[1] * 100:+.1f} %); 2 workers {cmed['w2']:.2f} + "
          f"client {cmed['w2_client']:.2f} ({cpu_overhead[2] * 100:+.1f} %)")
    print(f"cluster start {start_s[1]:.1f} s / {start_s[2]:.1f} s; no-op task {noop_ms:.2f} ms; "
          f"result {result_bytes} B pickled; Parquet {parquet_per_row:.0f} B/row in a 100-row "
          f"part, {part1} B for a 1-row part; worker RSS MiB {rss}")
    print("BENCH_JSON " + json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
