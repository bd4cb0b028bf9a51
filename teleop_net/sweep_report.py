"""``teleop-net sweep report RESULTS``: heatmaps and line plots of a sweep's metrics over two
of its swept axes, and a markdown summary.

The table is the one :mod:`teleop_net.sweep` writes (one row per experiment). A *swept
axis* is a spec column with more than one value among the rows: ``label``, ``controller``
(the spec without its swept parameters), ``profile``, ``scenario``, ``netem``,
``duration_s``, ``seed`` and each ``ctrl.<param>``. A metric is any column, or the name of
a per-joint metric (``e_ps_rms_rad_2nd_half``) for its worst joint (the largest of its
``.1``-``.3`` columns). Each cell aggregates (``--agg``, default the mean; NaN ignored) the
rows with that (x, y) over the axes not plotted; the figure's title names them. Rows with
an error are counted and listed in the summary, not plotted.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from .errors import InputError

AXIS_COLUMNS = ("label", "controller", "profile", "scenario", "netem", "duration_s", "seed")
DEFAULT_METRICS = ("e_ps_rms_rad_2nd_half", "e_pm_rms_rad_2nd_half", "e_ts_rms_Nm_2nd_half",
                   "active_frac_s", "ppc_violations_slave")
DPI = 110
AGGS = {
    "mean": lambda v: sum(v) / len(v),
    "median": lambda v: sorted(v)[len(v) // 2] if len(v) % 2 else
    0.5 * (sorted(v)[len(v) // 2 - 1] + sorted(v)[len(v) // 2]),
    "min": min,
    "max": max,
}


def resolve_results(results) -> Path:
    """A results file, or the ``results.*`` of a sweep folder."""
    p = Path(results)
    if p.is_dir():
        for name in ("results.parquet", "results.csv"):
            if (p / name).is_file():
                return p / name
        raise InputError(str(p), "results", "no results.parquet or results.csv in this folder "
                         "(not a sweep folder, or the sweep has not finished)")
    if not p.is_file():
        raise InputError(str(p), "results", "no such file or folder")
    if p.suffix not in (".parquet", ".csv"):
        raise InputError(str(p), "results", "expected a .parquet or .csv results table")
    return p


def _base_controller(row: dict) -> str:
    """The controller spec without the parameters the sweep appended (``ctrl.*``)."""
    swept = {k[5:] for k, v in row.items() if k.startswith("ctrl.") and v is not None}
    parts = str(row.get("controller", "")).split(",")
    return ",".join([parts[0]] + [p for p in parts[1:] if p.split("=", 1)[0] not in swept])


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _sort_key(v):
    return (0, v, "") if _num(v) else (1, 0, str(v))


def swept_axes(rows: list[dict]) -> dict:
    """Axis name -> its sorted distinct values, for the axes with more than one value."""
    cols = list(AXIS_COLUMNS) + sorted({k for r in rows for k in r if k.startswith("ctrl.")})
    out = {}
    for c in cols:
        vals = {_axis_value(r, c) for r in rows}
        if len(vals) > 1:
            out[c] = sorted(vals, key=_sort_key)
    return out


def _axis_value(row: dict, axis: str):
    if axis == "controller":
        return _base_controller(row)
    v = row.get(axis)
    return "none" if v is None and axis in ("netem", "label") else v


def metric_value(row: dict, metric: str):
    """A metric's value in a row: the column, or a per-joint metric's worst joint."""
    if metric in row:
        v = row[metric]
        return float(v) if _num(v) or isinstance(v, bool) else None
    joints = [row.get(f"{metric}.{j}") for j in (1, 2, 3)]
    vals = [float(v) for v in joints if _num(v) and not math.isnan(v)]
    return max(vals) if vals else (math.nan if any(v is not None for v in joints) else None)


def _known_metrics(rows: list[dict]) -> list[str]:
    names = {}
    for r in rows:
        for k, v in r.items():
            if k in ("index", "seed", "duration_s", "elapsed_s") or k.startswith("ctrl."):
                continue
            if _num(v) or isinstance(v, bool):
                names[k] = None
                m = re.fullmatch(r"(.+)\.[123]", k)
                if m:
                    names[m.group(1)] = None
    return list(names)


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _safe(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", s).strip("-")


def pivot(rows: list[dict], metric: str, x: str, y: str | None, agg: str):
    """{(x value, y value): aggregate} over the rows (NaN ignored; all NaN: NaN)."""
    cells: dict = {}
    for r in rows:
        v = metric_value(r, metric)
        if v is None:
            continue
        key = (_axis_value(r, x), _axis_value(r, y) if y else None)
        cells.setdefault(key, []).append(v)
    f = AGGS[agg]
    out = {}
    for k, vs in cells.items():
        good = [v for v in vs if not math.isnan(v)]
        out[k] = f(good) if good else math.nan
    return out


def make_sweep_report(results, out_dir=None, metrics=None, x=None, y=None,
                      agg: str = "mean") -> dict:
    """Write the figures and ``summary.md``; a dict of what was written."""
    from .sweep import read_table
    path = resolve_results(results)
    rows = read_table(path)
    if not rows:
        raise InputError(str(path), "results", "no rows")
    if agg not in AGGS:
        raise InputError("--agg", agg, f"must be one of {', '.join(AGGS)}")
    ok = [r for r in rows if r.get("error") is None]
    failed = [r for r in rows if r.get("error") is not None]
    axes = swept_axes(rows)
    known_axes = list(AXIS_COLUMNS) + sorted({k for r in rows for k in r if k.startswith("ctrl.")})
    for flag, a in (("--x", x), ("--y", y)):
        if a is not None and a not in known_axes:
            raise InputError(flag, a, f"not an axis of this sweep (swept: {', '.join(axes) or 'none'}; "
                             f"columns: {', '.join(known_axes)})")
    free = [a for a in axes if a not in (x, y)]
    if x is None and free:
        x = free.pop(0)
    if y is None and free:
        y = free.pop(0)
    if y == x:
        y = None
    known = _known_metrics(ok)
    if metrics:
        for m in metrics:
            if m not in known:
                raise InputError("--metric", m, "not a metric of this table (e.g. "
                                 f"{', '.join(k for k in DEFAULT_METRICS if k in known) or ', '.join(known[:5])})")
    else:
        metrics = [m for m in DEFAULT_METRICS if m in known]
    out = Path(out_dir) if out_dir else path.parent / "report"
    out.mkdir(parents=True, exist_ok=True)
    rest = [a for a in axes if a not in (x, y)]
    figures = []
    if x is not None and ok:
        import matplotlib
        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt
        xs = sorted({_axis_value(r, x) for r in ok}, key=_sort_key)
        ys = sorted({_axis_value(r, y) for r in ok}, key=_sort_key) if y else [None]
        over = f"{agg} over {', '.join(rest)}" if rest else "one run per cell"
        for m in metrics:
            cells = pivot(ok, m, x, y, agg)
            if y:
                figures.append(_heatmap(plt, cells, xs, ys, m, x, y, over,
                                        out / f"heatmap_{_safe(m)}__{_safe(x)}__{_safe(y)}.png"))
            figures.append(_lines(plt, cells, xs, ys, m, x, y, over,
                                  out / (f"line_{_safe(m)}__{_safe(x)}"
                                         + (f"__by_{_safe(y)}" if y else "") + ".png")))
    md = _summary(path, rows, ok, failed, axes, metrics, x, y, rest, agg, figures, out)
    (out / "summary.md").write_text(md)
    return {"results": str(path), "out_dir": str(out), "rows": len(rows), "failed": len(failed),
            "axes": {k: [v for v in vs] for k, vs in axes.items()}, "x": x, "y": y,
            "metrics": list(metrics), "agg": agg, "figures": [str(f) for f in figures],
            "summary": str(out / "summary.md")}


def _label(v) -> str:
    return _fmt(v) if not isinstance(v, str) else (v if len(v) <= 28 else v[:25] + "...")


def _heatmap(plt, cells, xs, ys, m, x, y, over, path):
    import numpy as np
    a = np.full((len(ys), len(xs)), np.nan)
    for (xv, yv), v in cells.items():
        a[ys.index(yv), xs.index(xv)] = v
    fig, ax = plt.subplots(figsize=(max(4.5, 0.9 * len(xs) + 2.5), max(3.2, 0.5 * len(ys) + 2)))
    im = ax.imshow(np.ma.masked_invalid(a), aspect="auto", origin="lower", cmap="viridis")
    ax.set_xticks(range(len(xs)), [_label(v) for v in xs], rotation=30 if len(xs) > 4 else 0,
                  ha="right" if len(xs) > 4 else "center")
    ax.set_yticks(range(len(ys)), [_label(v) for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    if len(xs) * len(ys) <= 144:
        finite = a[np.isfinite(a)]
        mid = (finite.min() + finite.max()) / 2 if finite.size else 0.0
        for i in range(len(ys)):
            for j in range(len(xs)):
                if np.isfinite(a[i, j]):
                    ax.text(j, i, f"{a[i, j]:.3g}", ha="center", va="center", fontsize=8,
                            color="black" if a[i, j] > mid else "white")
    fig.colorbar(im, ax=ax, label=m)
    ax.set_title(f"{m}\n({over})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _lines(plt, cells, xs, ys, m, x, y, over, path):
    numeric = all(_num(v) for v in xs)
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    pos = xs if numeric else list(range(len(xs)))
    for yv in ys:
        pts = [(p, cells.get((xv, yv))) for p, xv in zip(pos, xs)]
        pts = [(p, v) for p, v in pts if v is not None]
        if pts:
            ax.plot([p for p, _ in pts], [v for _, v in pts], marker="o",
                    label=f"{y}={_label(yv)}" if y else None)
    if not numeric:
        ax.set_xticks(pos, [_label(v) for v in xs], rotation=30 if len(xs) > 4 else 0,
                      ha="right" if len(xs) > 4 else "center")
    ax.set_xlabel(x)
    ax.set_ylabel(m)
    ax.grid(alpha=0.3)
    if y:
        ax.legend(fontsize=7)
    ax.set_title(f"{m} ({over})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _summary(path, rows, ok, failed, axes, metrics, x, y, rest, agg, figures, out) -> str:
    lines = [f"# Sweep report: {path}", "",
             f"{len(rows)} experiments, {len(ok)} ran, {len(failed)} failed.", ""]
    if axes:
        lines += ["## Swept axes", "", "| axis | values |", "|---|---|"]
        for a, vs in axes.items():
            lines.append(f"| {a} | {', '.join(_fmt(v) for v in vs)} |")
        lines.append("")
    if failed:
        reasons: dict = {}
        for r in failed:
            reasons.setdefault(r["error"], []).append(r["exp_id"])
        lines += ["## Failed experiments", "", "| reason | count | exp_id (first 5) |", "|---|---|---|"]
        for why, ids in sorted(reasons.items(), key=lambda kv: -len(kv[1])):
            lines.append(f"| {why.replace('|', '/')} | {len(ids)} | {', '.join(ids[:5])} |")
        lines.append("")
    if x is not None and ok:
        xs = sorted({_axis_value(r, x) for r in ok}, key=_sort_key)
        ys = sorted({_axis_value(r, y) for r in ok}, key=_sort_key) if y else [None]
        for m in metrics:
            cells = pivot(ok, m, x, y, agg)
            lines += [f"## {m}", "",
                      f"{agg} over {', '.join(rest)}" if rest else "one experiment per cell",
                      "", f"| {y or ''} \\ {x} | " + " | ".join(_fmt(v) for v in xs) + " |",
                      "|" + "---|" * (len(xs) + 1)]
            for yv in ys:
                lines.append(f"| {_fmt(yv) if y else m} | "
                             + " | ".join(_fmt(cells.get((xv, yv))) for xv in xs) + " |")
            vals = [(metric_value(r, m), r) for r in ok]
            vals = [(v, r) for v, r in vals if v is not None and not math.isnan(v)]
            if vals:
                lo, hi = min(vals, key=lambda t: t[0]), max(vals, key=lambda t: t[0])
                for word, (v, r) in (("lowest", lo), ("highest", hi)):
                    desc = ", ".join(f"{a}={_fmt(_axis_value(r, a))}" for a in axes) or r["exp_id"]
                    lines.append(f"\n{word}: {_fmt(v)} ({desc})")
            lines.append("")
    if figures:
        lines += ["## Figures", ""] + [f"![{f.stem}]({f.relative_to(out)})" for f in figures] + [""]
    return "\n".join(lines)
