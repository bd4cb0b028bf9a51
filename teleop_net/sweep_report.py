"""``teleop-net sweep report RESULTS``: heatmaps and line plots of a sweep's metrics over two
of its swept axes, and a markdown summary.

The table is the one :mod:`teleop_net.sweep` writes (one row per experiment). A *swept
axis* is a spec column with more than one value among the rows: ``label``, ``controller``
(the spec without its swept parameters), ``profile``, ``scenario``, ``netem``,
``operator``, ``duration_s``, ``seed`` and each ``ctrl.<param>``. A metric is any column, or the name of
a per-joint metric (``e_ps_rms_rad_2nd_half``) for its worst joint (the largest of its
``.1``-``.3`` columns). Each cell aggregates (``--agg``, default the mean; NaN ignored) the
rows with that (x, y) over the axes not plotted; the figure's title names them. Rows with
an error are counted and listed in the summary, not plotted.

``--where COLUMN=VALUE`` keeps only some rows (a spec of several ``[[grid]]`` s with different
axes: ``--where label=...``); ``--by COLUMN`` (at most two) draws one panel per value, rows
and columns of panels on one colour scale, and one table per value in the summary. The
``in.*`` columns of a spec with ``describe = true`` (:mod:`teleop_net.model.bound`: operator
speed, round trip, delay rate, envelope load) are axes too, chosen by name; an axis that
takes one value per plotted cell (``operator`` on a map over ``in.op_speed_rad_s``) is not
called averaged over. ``--bound`` draws the envelope's (1 + H) A_inf per round trip bound,
v*(RTT) of :func:`teleop_net.model.bound.speed_bound` with each panel's H, A_inf, delta and
operator sine frequency, on maps over ``in.op_speed_rad_s`` x ``in.rtt_s`` (on the heatmaps'
tick positions: log-linear between ticks), and marks the summary's cells beyond it with a
dagger. A spec's ``[[report]]`` tables (``name``, ``where``, ``x``, ``y``, ``by``,
``metrics``, ``bound``, ``agg``) are what ``sweep report FOLDER`` draws when given none of
those flags: each table's figures are named after it, its sections follow in one summary.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from .errors import InputError

AXIS_COLUMNS = ("label", "controller", "profile", "scenario", "netem", "operator", "duration_s",
                "seed")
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
    if v is None and axis == "operator":
        return "default"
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


def _match(v, want) -> bool:
    """A row's axis value against a ``where`` value (numbers compared as numbers)."""
    if _num(v) and not isinstance(want, str):
        return float(v) == float(want)
    if _num(v) and isinstance(want, str):
        try:
            return float(v) == float(want)
        except ValueError:
            return False
    return str(v) == str(want)


def parse_where(items) -> dict:
    """``--where COLUMN=VALUE`` flags (repeatable; repeated columns: any of the values)."""
    out: dict = {}
    for it in items or ():
        col, eq, val = str(it).partition("=")
        if not eq or not col.strip():
            raise InputError("--where", str(it), "expected COLUMN=VALUE")
        out.setdefault(col.strip(), []).append(val.strip())
    return out


def filter_rows(rows: list[dict], where: dict | None, known_axes) -> list[dict]:
    """The rows whose axis values match ``where`` ({column: value or [values]})."""
    if not where:
        return rows
    for col in where:
        if col not in known_axes:
            raise InputError("--where", col, f"not a column of this sweep (columns: {', '.join(known_axes)})")
    out = []
    for r in rows:
        if all(any(_match(_axis_value(r, c), w) for w in (ws if isinstance(ws, list) else [ws]))
               for c, ws in where.items()):
            out.append(r)
    return out


def _determined(rows, axis, keys) -> bool:
    """Whether ``axis`` takes one value in each cell of ``keys`` (not averaged over)."""
    seen: dict = {}
    for r in rows:
        k = tuple(_axis_value(r, a) for a in keys)
        v = _axis_value(r, axis)
        if seen.setdefault(k, v) != v:
            return False
    return True


def _spec_reports(path: Path):
    """The ``[[report]]`` tables of the sweep's spec (``spec.toml`` beside the results)."""
    spec = path.parent / "spec.toml"
    if not spec.is_file():
        return ()
    import tomllib
    from .sweep import _parse_report
    try:
        raw = tomllib.loads(spec.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise InputError(str(spec), "spec", f"cannot read: {e}") from None
    return _parse_report(str(spec), raw.get("report", []))


def make_sweep_report(results, out_dir=None, metrics=None, x=None, y=None,
                      agg: str = "mean", where=None, by=None, bound: bool = False) -> dict:
    """Write the figures and ``summary.md``; a dict of what was written.

    ``where``: {column: value or [values]}: only those rows. ``by``: up to two columns:
    one panel per value (rows and columns of panels), one colour scale per figure.
    ``bound``: draw the envelope's (1 + H) A_inf per round trip bound
    (:func:`teleop_net.model.bound.speed_bound`) on maps over ``in.op_speed_rad_s`` and
    ``in.rtt_s``, and mark the cells beyond it in the tables. With no ``x``, ``y``,
    ``metrics``, ``where``, ``by`` and ``bound``, a sweep whose spec has ``[[report]]``
    tables gets those (figures named after each table)."""
    from .sweep import read_table
    path = resolve_results(results)
    rows = read_table(path)
    if not rows:
        raise InputError(str(path), "results", "no rows")
    if agg not in AGGS:
        raise InputError("--agg", agg, f"must be one of {', '.join(AGGS)}")
    out = Path(out_dir) if out_dir else path.parent / "report"
    plain = not (metrics or x or y or where or by or bound)
    entries = _spec_reports(path) if plain else ()
    if not entries:
        entries = ({"name": None, "metrics": metrics, "x": x, "y": y, "where": where,
                    "by": by, "bound": bound, "agg": agg},)
    failed = [r for r in rows if r.get("error") is not None]
    out.mkdir(parents=True, exist_ok=True)
    parts, figures, done = [], [], []
    for e in entries:
        d = _one_report(path, rows, out, e.get("name"), e.get("metrics"), e.get("x"), e.get("y"),
                        e.get("agg", agg), e.get("where"), e.get("by"), bool(e.get("bound")))
        parts.append(d.pop("md"))
        figures += d["figures"]
        done.append(d)
    head = [f"# Sweep report: {path}", "",
            f"{len(rows)} experiments, {len(rows) - len(failed)} ran, {len(failed)} failed.", ""]
    if failed:
        reasons: dict = {}
        for r in failed:
            reasons.setdefault(r["error"], []).append(r["exp_id"])
        head += ["## Failed experiments", "", "| reason | count | exp_id (first 5) |", "|---|---|---|"]
        for why, ids in sorted(reasons.items(), key=lambda kv: -len(kv[1])):
            head.append(f"| {why.replace('|', '/')} | {len(ids)} | {', '.join(ids[:5])} |")
        head.append("")
    (out / "summary.md").write_text("\n".join(head + parts))
    first = done[0]
    return {"results": str(path), "out_dir": str(out), "rows": len(rows), "failed": len(failed),
            "axes": first["axes"], "x": first["x"], "y": first["y"], "metrics": first["metrics"],
            "agg": first["agg"], "figures": [str(f) for f in figures],
            "reports": [{k: v for k, v in d.items() if k != "axes"} for d in done] if len(done) > 1
            or done[0]["name"] else [], "summary": str(out / "summary.md")}


def _one_report(path, all_rows, out, name, metrics, x, y, agg, where, by, bound) -> dict:
    known_axes = (list(AXIS_COLUMNS) + sorted({k for r in all_rows for k in r if k.startswith("ctrl.")})
                  + sorted({k for r in all_rows for k in r if k.startswith("in.")}))
    if agg not in AGGS:
        raise InputError("agg", agg, f"must be one of {', '.join(AGGS)}")
    rows = filter_rows(all_rows, where, known_axes)
    if not rows:
        raise InputError("--where" if name is None else f"[[report]] {name}", "where",
                         "no row matches")
    ok = [r for r in rows if r.get("error") is None]
    axes = swept_axes(rows)
    by = list(by or [])
    if len(by) > 2:
        raise InputError("--by", ",".join(by), "at most two (panel rows, panel columns)")
    for flag, a in (("--x", x), ("--y", y), *(("--by", b) for b in by)):
        if a is not None and a not in known_axes:
            raise InputError(flag, a, f"not an axis of this sweep (swept: {', '.join(axes) or 'none'}; "
                             f"columns: {', '.join(known_axes)})")
    free = [a for a in axes if a not in (x, y, *by)]
    if x is None and free:
        x = free.pop(0)
    if y is None and free:
        y = free.pop(0)
    if y == x:
        y = None
    if bound:
        if {x, y} != {BOUND_SPEED, BOUND_RTT}:
            raise InputError("--bound", f"x={x}, y={y}",
                             f"draws on maps over {BOUND_SPEED} and {BOUND_RTT} (spec: describe = true)")
    known = _known_metrics(ok)
    if metrics:
        for m in metrics:
            if m not in known:
                raise InputError("--metric", m, "not a metric of this table (e.g. "
                                 f"{', '.join(k for k in DEFAULT_METRICS if k in known) or ', '.join(known[:5])})")
    else:
        metrics = [m for m in DEFAULT_METRICS if m in known]
    keys = [a for a in (x, y, *by) if a]
    rest = [a for a in axes if a not in keys and not (ok and _determined(ok, a, keys))]
    facets = _facets(ok, by)
    figures = []
    curves = _bound_curves(ok, by) if bound else {}
    prefix = f"{_safe(name)}_" if name else ""
    if x is not None and ok:
        import matplotlib
        matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt
        xs = sorted({_axis_value(r, x) for r in ok}, key=_sort_key)
        ys = sorted({_axis_value(r, y) for r in ok}, key=_sort_key) if y else [None]
        over = f"{agg} over {', '.join(rest)}" if rest else "one run per cell"
        for m in metrics:
            cells = {f: pivot(fr, m, x, y, agg) for f, fr in facets.items()}
            if y and not by:
                figures.append(_heatmap(plt, cells[()], xs, ys, m, x, y, over,
                                        out / f"{prefix}heatmap_{_safe(m)}__{_safe(x)}__{_safe(y)}.png",
                                        curves.get(())))
            elif y:
                figures.append(_facet_heatmaps(plt, cells, xs, ys, m, x, y, by, over, curves,
                                               out / f"{prefix}{_safe(m)}__{_safe(x)}__{_safe(y)}"
                                               f"__by_{'_'.join(_safe(b) for b in by)}.png"))
            if not y or not name:
                for f, c in cells.items():
                    tag = "".join(f"__{_safe(b)}-{_safe(_label(v))}" for b, v in zip(by, f))
                    figures.append(_lines(plt, c, xs, ys, m, x, y, over,
                                          out / (f"{prefix}line_{_safe(m)}__{_safe(x)}"
                                                 + (f"__by_{_safe(y)}" if y else "") + tag + ".png")))
    md = _summary(name, where, ok, axes, metrics, x, y, by, rest, agg, facets, curves, figures, out)
    return {"name": name, "axes": {k: list(vs) for k, vs in axes.items()}, "x": x, "y": y,
            "by": by, "where": where, "bound": bound, "metrics": list(metrics), "agg": agg,
            "rows": len(rows), "figures": figures, "md": md}


def _facets(rows, by) -> dict:
    """(by values) -> rows, in sorted order; {(): rows} without ``by``."""
    if not by:
        return {(): rows}
    vals = [sorted({_axis_value(r, b) for r in rows}, key=_sort_key) for b in by]
    import itertools
    out = {}
    for combo in itertools.product(*vals):
        fr = [r for r in rows if tuple(_axis_value(r, b) for b in by) == combo]
        if fr:
            out[combo] = fr
    return out


BOUND_SPEED = "in.op_speed_rad_s"
BOUND_RTT = "in.rtt_s"


def _bound_curves(rows, by) -> dict:
    """(by values) -> [(H, A_inf, delta, freq), ...]: the distinct envelope parameters and
    operator frequencies of a facet's rows (one curve each)."""
    from .model.bound import envelope_params
    from .model.controllers import parse_controller
    out: dict = {}
    cache: dict = {}
    for f, fr in _facets(rows, by).items():
        ps = []
        for r in fr:
            c = str(r.get("controller"))
            if c not in cache:
                cache[c] = envelope_params(parse_controller(c))
            fq = r.get("in.op_freq_hz")
            p = (*cache[c], float(fq) if _num(fq) and not math.isnan(fq) else None)
            if p not in ps:
                ps.append(p)
        out[f] = ps
    return out


def beyond_bound(speed: float, rtt: float, curves) -> bool:
    """Whether a (speed, round trip) cell lies beyond every curve's bound."""
    from .model.bound import speed_bound
    return bool(curves) and all(speed > float(speed_bound(rtt, H, A, d, fq)) for H, A, d, fq in curves)


def _index_coord(v, vals):
    """Position of value(s) ``v`` on an axis whose ticks are the sorted numbers ``vals``:
    piecewise linear between ticks (in log scale when every tick is > 0), extended half a
    cell beyond the end ticks along the end segments; NaN beyond that."""
    import numpy as np
    vals = np.asarray(vals, dtype=float)
    v = np.asarray(v, dtype=float)
    logs = bool(np.all(vals > 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        fv = np.log(v) if logs else v
    fx = np.log(vals) if logs else vals
    idx = np.arange(len(vals), dtype=float)
    pos = np.interp(fv, fx, idx)
    lo_slope = 1.0 / (fx[1] - fx[0])
    hi_slope = 1.0 / (fx[-1] - fx[-2])
    pos = np.where(fv < fx[0], (fv - fx[0]) * lo_slope, pos)
    pos = np.where(fv > fx[-1], idx[-1] + (fv - fx[-1]) * hi_slope, pos)
    return np.where((pos < -0.5) | (pos > idx[-1] + 0.5) | ~np.isfinite(pos), np.nan, pos)


def _draw_bound(ax, curves, xs, ys, x, y):
    """The (1 + H) A_inf per round trip curve(s) on a heatmap with index-position ticks."""
    import numpy as np
    from .model.bound import speed_bound
    rtts, speeds = (ys, xs) if x == BOUND_SPEED else (xs, ys)
    if not all(_num(v) for v in (*rtts, *speeds)) or len(rtts) < 2 or len(speeds) < 2:
        return
    lo, hi = min(rtts), max(rtts)
    rt = np.geomspace(lo / 3, hi * 3, 800) if lo > 0 else np.linspace(lo, hi, 800)
    for i, (H, A, d, fq) in enumerate(curves):
        v = speed_bound(np.maximum(rt, 1e-12), H, A, d, fq)
        pr, ps = _index_coord(rt, rtts), _index_coord(v, speeds)
        px, py = (ps, pr) if x == BOUND_SPEED else (pr, ps)
        lab = f"(1+H)A\u221e per round trip (H={H:g}, A\u221e={A:g}" + (f", sine {fq:g} Hz)" if fq else ")")
        ax.plot(px, py, color="red", lw=1.8, ls="--" if i else "-", label=lab)
    ax.legend(fontsize=6, loc="upper right", framealpha=0.7)


def _label(v) -> str:
    return _fmt(v) if not isinstance(v, str) else (v if len(v) <= 28 else v[:25] + "...")


def _grid(cells, xs, ys):
    import numpy as np
    a = np.full((len(ys), len(xs)), np.nan)
    for (xv, yv), v in cells.items():
        a[ys.index(yv), xs.index(xv)] = v
    return a


def _heatmap(plt, cells, xs, ys, m, x, y, over, path, curves=None):
    a = _grid(cells, xs, ys)
    fig, ax = plt.subplots(figsize=(max(4.5, 0.9 * len(xs) + 2.5), max(3.2, 0.5 * len(ys) + 2)))
    _heat_panel(ax, a, xs, ys, x, y, curves)
    ax.set_title(f"{m}\n({over})", fontsize=9)
    fig.colorbar(ax.images[0], ax=ax, label=m)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _facet_heatmaps(plt, cells, xs, ys, m, x, y, by, over, curves, path):
    """One heatmap panel per ``by`` value (combination), one colour scale."""
    import numpy as np
    r_vals = list(dict.fromkeys(f[0] for f in cells))
    c_vals = list(dict.fromkeys(f[1] for f in cells)) if len(by) > 1 else [None]
    grids = {f: _grid(c, xs, ys) for f, c in cells.items()}
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()]) if grids else np.array([])
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    w = max(4.0, 0.75 * len(xs) + 1.8)
    h = max(2.8, 0.42 * len(ys) + 1.7)
    fig, axs = plt.subplots(len(r_vals), len(c_vals), figsize=(w * len(c_vals) + 1.2, h * len(r_vals)),
                            squeeze=False, layout="constrained")
    for i, rv in enumerate(r_vals):
        for j, cv in enumerate(c_vals):
            ax = axs[i][j]
            f = (rv,) if len(by) == 1 else (rv, cv)
            if f not in grids:
                ax.set_visible(False)
                continue
            _heat_panel(ax, grids[f], xs, ys, x, y, curves.get(f), vmin, vmax)
            ax.set_title(", ".join(f"{b}={_label(v)}" for b, v in zip(by, f)), fontsize=8)
    im = next(ax.images[0] for row in axs for ax in row if ax.get_visible() and ax.images)
    fig.colorbar(im, ax=axs, label=m, shrink=0.9)
    fig.suptitle(f"{m} ({over})", fontsize=9)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _heat_panel(ax, a, xs, ys, x, y, curves=None, vmin=None, vmax=None):
    import numpy as np
    im = ax.imshow(np.ma.masked_invalid(a), aspect="auto", origin="lower", cmap="viridis",
                   vmin=vmin, vmax=vmax)
    tilt = len(xs) > 4 or sum(len(_label(v)) for v in xs) > 6 * len(xs) + 4
    ax.set_xticks(range(len(xs)), [_label(v) for v in xs], rotation=30 if tilt else 0,
                  ha="right" if tilt else "center")
    ax.set_yticks(range(len(ys)), [_label(v) for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    if len(xs) * len(ys) <= 144:
        finite = a[np.isfinite(a)]
        lo = vmin if vmin is not None else (finite.min() if finite.size else 0.0)
        hi = vmax if vmax is not None else (finite.max() if finite.size else 0.0)
        mid = (lo + hi) / 2
        for i in range(len(ys)):
            for j in range(len(xs)):
                if np.isfinite(a[i, j]):
                    ax.text(j, i, f"{a[i, j]:.3g}", ha="center", va="center", fontsize=7,
                            color="black" if a[i, j] > mid else "white")
    if curves:
        _draw_bound(ax, curves, xs, ys, x, y)
        ax.set_xlim(-0.5, len(xs) - 0.5)
        ax.set_ylim(-0.5, len(ys) - 0.5)
    return im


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


def _summary(name, where, ok, axes, metrics, x, y, by, rest, agg, facets, curves, figures, out) -> str:
    lines = []
    if name:
        lines += [f"## {name}", ""]
    if where:
        lines += ["rows with " + ", ".join(f"{c} = {' or '.join(map(str, w if isinstance(w, list) else [w]))}"
                                           for c, w in where.items()), ""]
    h = "###" if name else "##"
    if axes:
        lines += [f"{h} Swept axes", "", "| axis | values |", "|---|---|"]
        for a, vs in axes.items():
            lines.append(f"| {a} | {', '.join(_fmt(v) for v in vs)} |")
        lines.append("")
    if curves:
        lines += [f"{h} The envelope's bound", "",
                  "Cells marked \u2020 lie beyond (1 + H) A\u221e per round trip: an operator peak speed "
                  f"{BOUND_SPEED} above v*(RTT) (teleop_net/model/bound.py, speed_bound); the curve "
                  "drawn on the maps. v* at this sweep's round trips:", ""]
        rtts = sorted({_axis_value(r, BOUND_RTT) for r in ok if _num(_axis_value(r, BOUND_RTT))})
        cs = sorted({c for cc in curves.values() for c in cc}, key=str)
        lines += ["| H, A\u221e, delta, sine Hz | " + " | ".join(f"RTT {_fmt(v)} s" for v in rtts) + " |",
                  "|" + "---|" * (len(rtts) + 1)]
        from .model.bound import speed_bound
        for H, A, d, fq in cs:
            lines.append(f"| {H:g}, {A:g}, {d:g}, {fq if fq else '-'} | "
                         + " | ".join(f"{float(speed_bound(v, H, A, d, fq)):.4g}" for v in rtts) + " |")
        lines.append("")
    if x is not None and ok:
        xs = sorted({_axis_value(r, x) for r in ok}, key=_sort_key)
        ys = sorted({_axis_value(r, y) for r in ok}, key=_sort_key) if y else [None]
        for m in metrics:
            lines += [f"{h} {m}", "",
                      f"{agg} over {', '.join(rest)}" if rest else "one experiment per cell", ""]
            for f, fr in facets.items():
                cells = pivot(fr, m, x, y, agg)
                if f:
                    lines += ["**" + ", ".join(f"{b} = {_fmt(v)}" for b, v in zip(by, f)) + "**", ""]
                lines += [f"| {y or ''} \\ {x} | " + " | ".join(_fmt(v) for v in xs) + " |",
                          "|" + "---|" * (len(xs) + 1)]
                fc = curves.get(f)
                for yv in ys:
                    def cell(xv):
                        v = _fmt(cells.get((xv, yv)))
                        if fc and v != "-":
                            sp, rt = (xv, yv) if x == BOUND_SPEED else (yv, xv)
                            if beyond_bound(sp, rt, fc):
                                v += " \u2020"
                        return v
                    lines.append(f"| {_fmt(yv) if y else m} | " + " | ".join(cell(xv) for xv in xs) + " |")
                lines.append("")
            vals = [(metric_value(r, m), r) for r in ok]
            vals = [(v, r) for v, r in vals if v is not None and not math.isnan(v)]
            if vals:
                lo, hi = min(vals, key=lambda t: t[0]), max(vals, key=lambda t: t[0])
                for word, (v, r) in (("lowest", lo), ("highest", hi)):
                    desc = ", ".join(f"{a}={_fmt(_axis_value(r, a))}" for a in axes) or r["exp_id"]
                    lines.append(f"{word}: {_fmt(v)} ({desc})\n")
            lines.append("")
    if figures:
        lines += [f"{h} Figures", ""] + [f"![{Path(f).stem}]({Path(f).relative_to(out)})" for f in figures] + [""]
    return "\n".join(lines)
