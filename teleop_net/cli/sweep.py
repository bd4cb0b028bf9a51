"""``teleop-net sweep``: the command's side of :mod:`teleop_net.sweep` (flags checked,
dry run or run, the one-line summaries) and of :mod:`teleop_net.sweep_report`."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import InputError
from ..sweep import check_size, dry_run, expand, has_pyarrow, load_spec, run_sweep


def run(args) -> dict:
    """``teleop-net sweep SPEC.toml [flags]``: the summary (or the dry run) as a dict."""
    import sys
    if args.workers is not None and args.workers < 0:
        raise InputError("--workers", str(args.workers), "must be >= 0")
    if args.workers is not None and args.scheduler:
        raise InputError("--workers", str(args.workers), "not with --scheduler (its workers run)")
    if args.batch is not None and args.batch < 1:
        raise InputError("--batch", str(args.batch), "must be >= 1")
    spec = load_spec(args.target)
    points = expand(spec)
    check_size(len(points), args.yes, spec.source)
    out = Path(args.out) if args.out else Path("sweeps") / spec.name
    fmt = args.format
    if fmt is None and not has_pyarrow():
        print("teleop-net: pyarrow not installed: results as CSV", file=sys.stderr)
    if args.dry_run:
        d = dry_run(points, out, workers=args.workers, scheduler=args.scheduler, fmt=fmt,
                    retry_failed=args.retry_failed)
        if not args.json:
            t = d["timed_run"]
            print(f"{d['experiments']} experiments, {d['todo']} to run ({d['skipped']} already "
                  f"in {d['results']}), {d['simulated_s']:g} simulated s on {d['workers']} "
                  f"workers: about {_hms(d['estimate_s'])}"
                  + (f" (one timed run: {t['controller']} {t['duration_s']:g} s in "
                     f"{t['seconds']:.3f} s)" if t else ""))
        return d
    out.mkdir(parents=True, exist_ok=True)
    (out / "spec.toml").write_text(Path(args.target).read_text())
    runs = out / "runs"
    summary = run_sweep(points, out, workers=args.workers, scheduler=args.scheduler,
                        batch=args.batch, fmt=fmt, retry_failed=args.retry_failed,
                        run_dir_for=(lambda p: str(runs / p.exp_id)) if args.keep_runs else None,
                        progress=not args.no_progress, spec_name=spec.name)
    d = summary.as_dict()
    (out / "sweep.json").write_text(json.dumps(d, indent=2) + "\n")
    if not args.json:
        print(f"{d['experiments']} experiments ({d['skipped']} already done, {d['ran']} run, "
              f"{d['failed']} failed) in {d['seconds']:.1f} s -> {d['results']}")
    return d


def _hms(s: float) -> str:
    s = float(s)
    if s < 60:
        return f"{s:.1f} s"
    if s < 3600:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.2f} h"


def report(args) -> dict:
    """``teleop-net sweep report RESULTS``: figures and summary.md; what was written."""
    from ..sweep_report import make_sweep_report
    return make_sweep_report(args.results, out_dir=args.out, metrics=args.metric,
                             x=args.x, y=args.y, agg=args.agg)
