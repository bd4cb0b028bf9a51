"""The seed's four experiments (section 5): slow/sharp delays x free/contact, each with
the proposed scheme against the paper's baseline for it, plus classic wave variables.

The experiments are a sweep spec that ships with the package (``data/paper_sweep.toml``),
run by the sweep machinery (:mod:`teleop_net.sweep`: dask workers, or this process with
``workers=0``)."""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path

from .model.metrics import headline

DURATION_S = 20.0
SPEC = Path(__file__).resolve().parent / "data" / "paper_sweep.toml"
COLUMNS = (
    ("e_ps_rms", "e_ps rms", "{:.3f}"), ("e_ps_max", "e_ps max", "{:.3f}"),
    ("e_pm_rms", "e_pm rms", "{:.3f}"), ("e_ts_rms", "e_ts rms", "{:.3f}"),
    ("act_cs", "PC_cs act", "{:.2f}"), ("act_s", "PC_s act", "{:.2f}"),
    ("viol", "env viol", "{:d}"), ("sat", "sat", "{:.2f}"),
    ("chatter", "dtau p99", "{:.4f}"), ("ratio", "tau_e/tau_h", "{:.2f}"),
    ("min_power", "min P*", "{:.1e}"), ("op_err", "op err", "{:.3f}"),
    ("motion", "slave motion", "{:.2f}"),
)


def paper_points(duration: float = DURATION_S, seed: int = 0):
    """The experiments of the shipped spec, with ``duration`` and ``seed``."""
    from .sweep import expand, load_spec
    return expand(load_spec(SPEC, overrides={"duration": duration, "seed": seed}))


def experiment_name(point) -> str:
    """``slow-free``, ``sharp-contact``, ...: the spec's label and the scenario."""
    return f"{point.label}-{point.scenario}"


def run_dir_name(point) -> str:
    return f"{experiment_name(point)}__{point.controller.replace(',', '_').replace('=', '-')}"


def paper_headline(metrics: dict, controller_name: str) -> dict:
    """The table's values of one row (:func:`teleop_net.model.metrics.headline` and more)."""
    m = metrics
    h = headline(m)
    h["chatter"] = max(m["chatter_p99_Nm_master"], m["chatter_p99_Nm_slave"])
    h["ratio"] = m["contact_force_ratio"]
    # ports under passivity control (wave-tdpa has no master/slave controllers;
    # pd-d and wave have no observers at all)
    ports = ["min_P_cm_star", "min_P_cs_star"]
    if controller_name == "proposed":
        ports += ["min_P_m_star", "min_P_s_star"]
    h["min_power"] = (min(m[k] for k in ports)
                      if controller_name in ("proposed", "wave-tdpa") else math.nan)
    return h


def run_paper(duration: float = DURATION_S, seed: int = 0, progress=None, *,
              workers: int | None = None, scheduler: str | None = None, out=None,
              show_progress: bool = False) -> list[dict]:
    """Run every experiment; one row (dict) per (experiment, controller), in the spec's
    order. ``progress(experiment, controller)`` is called as each one finishes. ``out``:
    write each experiment's run folder there (and the sweep table, ``results.parquet``)."""
    from .sweep import run_sweep
    points = paper_points(duration, seed)
    metrics = {}

    def done(point, row, m):
        if m is None:
            raise RuntimeError(f"paper: {experiment_name(point)} {point.controller}: {row['error']}")
        metrics[point.exp_id] = m
        if progress:
            progress(experiment_name(point), point.controller)

    run_for = (lambda p: str(Path(out) / run_dir_name(p))) if out else None
    with tempfile.TemporaryDirectory(prefix="teleop-paper-") as tmp:
        summary = run_sweep(points, tmp, workers=workers, scheduler=scheduler,
                            run_dir_for=run_for, progress=show_progress, spec_name="paper",
                            on_done=done)
        if out:
            Path(out).mkdir(parents=True, exist_ok=True)
            shutil.copy(summary.results, Path(out) / Path(summary.results).name)
    rows = []
    for p in points:
        m = metrics[p.exp_id]
        rows.append({"experiment": experiment_name(p), "profile": p.profile,
                     "scenario": p.scenario, "controller": p.controller,
                     "headline": paper_headline(m, p.controller_name), "metrics": m,
                     "run_dir": run_for(p) if run_for else None})
    return rows


def _cell(fmt, v):
    if isinstance(v, float) and math.isnan(v):
        return "-"
    return fmt.format(v)


def markdown_table(rows: list[dict]) -> str:
    head = "| experiment | controller | " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "|" + "---|" * (len(COLUMNS) + 2)
    lines = [head, sep]
    for r in rows:
        h = r["headline"]
        lines.append(f"| {r['experiment']} | {r['controller']} | "
                     + " | ".join(_cell(fmt, h[k]) for k, _, fmt in COLUMNS) + " |")
    return "\n".join(lines)


def rich_table(rows: list[dict]):
    from rich.table import Table
    t = Table(title="teleop-net paper: the seed's section 5 (second-half errors, worst joint)")
    t.add_column("experiment")
    t.add_column("controller")
    for _, label, _ in COLUMNS:
        t.add_column(label, justify="right")
    for r in rows:
        h = r["headline"]
        t.add_row(r["experiment"], r["controller"], *(_cell(fmt, h[k]) for k, _, fmt in COLUMNS))
    return t
