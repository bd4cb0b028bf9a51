"""MCAP export benchmark (issue 16 item 3): write time per simulated second next to the
``.npy`` run folder, in one run.

Run from the repo root::

    .venv/bin/python -m benchmarks.bench_mcap [--duration 10] [--repeats 3]
        [--controller proposed] [--compression zstd lz4 none]

One lockstep sim (``--controller``, sharp_varying, contact, ``--duration`` s) is run once;
then, ``--repeats`` times, interleaved so that every variant sees the same machine state:

(a) ``npy``: :func:`teleop_net.observe.recording.write_run` (master.npy, slave.npy, delays.npy and
    the JSON files), the run folder ``teleop-net sim --out`` writes;
(b) ``mcap <compression>``: :func:`teleop_net.observe.mcap_export.write_mcap` from the
    arrays in memory (what ``sim --mcap PATH`` does), one variant per ``--compression``;
(c) ``export``: :func:`~teleop_net.observe.mcap_export.export_run` of the folder of (a)
    (what ``report --mcap`` does: reads the .npy files, then (b) with zstd);
(d) the split of (b): building the message texts alone (``_block_messages`` over every
    block: formatting the floats, joining) and the rest (the ``mcap`` writer's
    ``add_message`` per message, chunk compression, indexes);
(e) the float formatting alone, every float value of the recording (both sides, the
    delays): ``format_floats`` (orjson) against Python's ``repr`` of each value (the first
    version's way, ~1 us per value), same values.

Reported per simulated second (median over the repeats, wall clock ``perf_counter``, and
the thread's CPU time ``thread_time`` beside it: it excludes time the 2-core VM gave to
other processes), with the ratio to (a), the file size and the message rate. Prints a
markdown table and one line ``BENCH_JSON {...}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time

import numpy as np


def _timed(fn):
    w0, c0 = time.perf_counter(), time.thread_time()
    out = fn()
    return time.perf_counter() - w0, time.thread_time() - c0, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--controller", default="proposed")
    ap.add_argument("--compression", nargs="+", default=["zstd", "lz4", "none"],
                    choices=["zstd", "lz4", "none"])
    args = ap.parse_args(argv)

    from teleop_net.observe import mcap_export as mx
    from teleop_net.observe.recording import delays_structured, run_texts, write_run
    from teleop_net.sim import make_experiment, run_experiment

    exp = make_experiment(args.controller, "sharp_varying", "contact", args.duration, 0)
    res = run_experiment(exp)
    recs = {"master": res.rec_m, "slave": res.rec_s}
    config = {"controller": exp.controller.describe(), "dt_s": exp.dt}
    delays = delays_structured(res.delays, exp.dt)
    texts = run_texts("sim", config, res.metrics)
    D = args.duration
    rows: dict[str, list] = {}
    sizes: dict[str, int] = {}
    messages = 0

    def build_only():
        """(d): the message texts of every block, no writer."""
        from teleop_net.observe.recording import REC_DTYPE
        srcs = []
        for role, rec in recs.items():
            srcs += mx._side_sources(role, np.ascontiguousarray(rec).view(REC_DTYPE).reshape(-1),
                                     exp.dt)
        srcs.append(mx._delay_source(delays, exp.dt))
        for i, s in enumerate(srcs):
            s.channel_id = i
        blk_ns = mx.BLOCK_TICKS * 1_000_000
        n_blocks = int(max(s.log_ns.max() for s in srcs)) // blk_ns + 1
        n = 0
        for b in range(n_blocks):
            hi = None if b == n_blocks - 1 else (b + 1) * blk_ns
            n += len(mx._block_messages(srcs, [mx._block_ranges(s, b * blk_ns, hi) for s in srcs])[0])
        return n

    with tempfile.TemporaryDirectory(prefix="bench_mcap_") as tmp:
        for rep in range(args.repeats):
            folder = os.path.join(tmp, f"run{rep}")
            w, c, _ = _timed(lambda: write_run(folder, "sim", config, res.metrics, recs,
                                               res.delays, exp.dt))
            rows.setdefault("npy (write_run)", []).append((w, c))
            sizes["npy (write_run)"] = sum(os.path.getsize(os.path.join(folder, f))
                                           for f in os.listdir(folder))
            for comp in args.compression:
                p = os.path.join(tmp, f"{rep}-{comp}.mcap")
                w, c, s = _timed(lambda: mx.write_mcap(p, recs, delays, dt=exp.dt,
                                                       compression=comp, **texts))
                rows.setdefault(f"mcap {comp} (write_mcap)", []).append((w, c))
                sizes[f"mcap {comp} (write_mcap)"] = s["bytes"]
                messages = s["messages"]
                os.remove(p)
            w, c, s = _timed(lambda: mx.export_run(folder, os.path.join(tmp, "export.mcap")))
            rows.setdefault("export_run (reads the .npy, zstd)", []).append((w, c))
            sizes["export_run (reads the .npy, zstd)"] = s["bytes"]
            w, c, n = _timed(build_only)
            assert n == messages
            rows.setdefault("  of which: message texts (_block_messages)", []).append((w, c))
            allv = np.concatenate([np.ascontiguousarray(recs["master"]).ravel(),
                                   np.ascontiguousarray(recs["slave"]).ravel(),
                                   res.delays.ravel()])
            w, c, _ = _timed(lambda: mx.format_floats(allv))
            rows.setdefault("float formatting alone: orjson (format_floats)", []).append((w, c))
            w, c, _ = _timed(lambda: list(map(float.__repr__, allv.tolist())))
            rows.setdefault("float formatting alone: repr per value", []).append((w, c))

    base = statistics.median(w for w, _ in rows["npy (write_run)"])
    print(f"MCAP export, {args.controller} sharp_varying contact, {D:g} simulated s, "
          f"{messages} messages ({messages / D:.0f}/s), median of {args.repeats}; "
          f"{platform.python_implementation()} {platform.python_version()}, "
          f"load {os.getloadavg()[0]:.2f}\n")
    print("| variant | wall ms per simulated s | CPU ms per simulated s | x npy (wall) | MB per simulated s |")
    print("|---|---:|---:|---:|---:|")
    out = {"duration_s": D, "messages": messages, "repeats": args.repeats, "rows": {}}
    for name, vals in rows.items():
        w = statistics.median(v[0] for v in vals)
        c = statistics.median(v[1] for v in vals)
        mb = sizes.get(name)
        print(f"| {name} | {1e3 * w / D:.1f} | {1e3 * c / D:.1f} | {w / base:.0f} | "
              + (f"{mb / D / 1e6:.2f} |" if mb else "- |"))
        out["rows"][name] = {"wall_ms_per_s": 1e3 * w / D, "cpu_ms_per_s": 1e3 * c / D,
                             "x_npy": w / base, "bytes": mb}
    print("\nBENCH_JSON " + json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
