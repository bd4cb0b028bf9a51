"""The seed's four experiments (section 5): slow/sharp delays x free/contact, each with
the proposed scheme against the paper's baseline for it, plus classic wave variables.

The experiments are a sweep spec that ships with the package (``data/paper_sweep.toml``),
run by the sweep machinery (:mod:`teleop_net.sweep`: dask workers, or this process with
``workers=0``)."""

from __future__ import annotations

import math
import re
import shutil
import tempfile
from pathlib import Path

from .errors import InputError
from .model.controllers import GRAVITY, GRAVITY_POLICY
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


GRAVITY_CHOICES = ("on", "off", "both")
GRAVITY_TEXT = {
    "on": "gravity: model-based compensation g(q) on every controller (grav_comp=1, the default)",
    "off": "gravity: no compensation on any controller (grav_comp=0)",
}


def gravity_policies(gravity: str) -> tuple:
    """The policies a ``--gravity`` value stands for: ("on",), ("off",) or ("on", "off")."""
    if gravity not in GRAVITY_CHOICES:
        raise InputError("--gravity", str(gravity), f"must be one of {', '.join(GRAVITY_CHOICES)}")
    return ("on", "off") if gravity == "both" else (gravity,)


def paper_points(duration: float = DURATION_S, seed: int = 0, gravity: str = GRAVITY_POLICY):
    """The experiments of the shipped spec, with ``duration`` and ``seed``, under one gravity
    policy for every controller (``on``, ``off``) or both, side by side (``both``: each
    experiment and controller under ``on``, then under ``off``). The default policy adds
    nothing to the controller specs (it is every controller's default)."""
    from .sweep import expand, load_spec
    overrides = {"duration": duration, "seed": seed}
    pols = gravity_policies(gravity)
    if pols != (GRAVITY_POLICY,):
        overrides["params"] = {"grav_comp": [GRAVITY[g] for g in pols]}
    return expand(load_spec(SPEC, overrides=overrides))


def point_gravity(point) -> str:
    """The gravity policy an experiment of :func:`paper_points` runs under."""
    v = dict(point.params).get("grav_comp")
    if v is None:
        return GRAVITY_POLICY
    return next(k for k, x in GRAVITY.items() if x == float(v))


def base_controller(point) -> str:
    """The controller as the spec writes it (without the gravity policy's ``grav_comp``)."""
    return ",".join(p for p in point.controller.split(",") if not p.startswith("grav_comp="))


def experiment_name(point) -> str:
    """``slow-free``, ``sharp-contact``, ...: the spec's label and the scenario."""
    return f"{point.label}-{point.scenario}"


def run_dir_name(point) -> str:
    return (f"{experiment_name(point)}__{base_controller(point).replace(',', '_').replace('=', '-')}"
            f"__gravity-{point_gravity(point)}")


def paper_headline(metrics: dict, controller_name: str, controller: str | None = None) -> dict:
    """The table's values of one row (:func:`teleop_net.model.metrics.headline` and more)."""
    m = metrics
    h = headline(m)
    h["chatter"] = max(m["chatter_p99_Nm_master"], m["chatter_p99_Nm_slave"])
    h["ratio"] = m["contact_force_ratio"]
    # ports under passivity control: the channel ports of the wave-TDPA family, and the
    # master/slave ports where a side passivity controller acts (min_P_m_star/min_P_s_star
    # are null where none does: wave-tdpa, side_pc=0); pd-d and wave have no observers
    h["min_power"] = math.nan
    if controller_name in ("proposed", "wave-tdpa"):
        vals = [m[k] for k in ("min_P_cm_star", "min_P_cs_star", "min_P_m_star", "min_P_s_star")]
        vals = [v for v in vals if v is not None and not math.isnan(v)]
        h["min_power"] = min(vals) if vals else math.nan
    return h


def run_paper(duration: float = DURATION_S, seed: int = 0, progress=None, *,
              workers: int | None = None, scheduler: str | None = None, out=None,
              show_progress: bool = False, gravity: str = GRAVITY_POLICY,
              select=None) -> list[dict]:
    """Run every experiment; one row (dict) per (experiment, controller, gravity policy), in
    the spec's order. ``progress(experiment, controller)`` is called as each one finishes.
    ``out``: write each experiment's run folder there (and the sweep table,
    ``results.parquet``). ``select(point)``: run only the points it accepts (a test's subset)."""
    from .sweep import run_sweep
    points = paper_points(duration, seed, gravity)
    if select is not None:
        points = [p for p in points if select(p)]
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
                     "scenario": p.scenario, "controller": base_controller(p),
                     "gravity": point_gravity(p),
                     "headline": paper_headline(m, p.controller_name, p.controller), "metrics": m,
                     "run_dir": run_for(p) if run_for else None})
    return rows


def _cell(fmt, v):
    if isinstance(v, float) and math.isnan(v):
        return "-"
    return fmt.format(v)


def _policies_of(rows) -> list:
    return list(dict.fromkeys(r.get("gravity", GRAVITY_POLICY) for r in rows))


def table_title(rows: list[dict]) -> str:
    """The table's header line: what it shows and under which gravity policy."""
    pols = _policies_of(rows)
    what = "teleop-net paper: the seed's section 5 (second-half errors, worst joint)"
    if len(pols) == 1:
        return f"{what}; {GRAVITY_TEXT[pols[0]]}"
    return (f"{what}; both gravity policies side by side: on = model-based compensation g(q) "
            f"on every controller (grav_comp=1, the default), off = none (grav_comp=0)")


def markdown_rows(rows: list[dict]) -> list[str]:
    """The table's header, separator and one line per row (a ``gravity`` column when the
    rows have more than one policy)."""
    both = len(_policies_of(rows)) > 1
    keys = ["experiment", "controller"] + (["gravity"] if both else [])
    head = "| " + " | ".join(keys) + " | " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "|" + "---|" * (len(COLUMNS) + len(keys))
    lines = [head, sep]
    for r in rows:
        h = r["headline"]
        lead = [r["experiment"], r["controller"]] + ([r.get("gravity", GRAVITY_POLICY)] if both else [])
        lines.append("| " + " | ".join(lead) + " | "
                     + " | ".join(_cell(fmt, h[k]) for k, _, fmt in COLUMNS) + " |")
    return lines


def markdown_table(rows: list[dict]) -> str:
    """The title line (its gravity policy), a blank line, the table."""
    return "\n".join([f"**{table_title(rows)}**", ""] + markdown_rows(rows))


def rich_table(rows: list[dict]):
    from rich.table import Table
    both = len(_policies_of(rows)) > 1
    t = Table(title=table_title(rows))
    t.add_column("experiment")
    t.add_column("controller")
    if both:
        t.add_column("gravity")
    for _, label, _ in COLUMNS:
        t.add_column(label, justify="right")
    for r in rows:
        h = r["headline"]
        lead = [r["experiment"], r["controller"]] + ([r.get("gravity", GRAVITY_POLICY)] if both else [])
        t.add_row(*lead, *(_cell(fmt, h[k]) for k, _, fmt in COLUMNS))
    return t


# --------------------------------------------------------------------------- findings.md

# A generated region of a markdown file: the table of one gravity policy, rewritten in
# place by ``teleop-net paper --markdown --update FILE`` (tests/test_findings.py checks the
# committed one against the code, to the digits shown).
BEGIN = "<!-- begin generated: teleop-net paper --markdown --gravity {policy} --update {file} -->"
END = "<!-- end generated -->"
_BEGIN_RE = re.compile(r"<!-- begin generated: teleop-net paper --markdown --gravity (on|off) "
                       r"--update (\S+) -->")


def generated_regions(text: str) -> list:
    """The generated regions of a file's text: (policy, start, end) with text[start:end] the
    region's body (between the begin line and the end marker)."""
    out = []
    for m in _BEGIN_RE.finditer(text):
        start = m.end() + 1
        end = text.find(END, start)
        if end < 0:
            raise InputError(m.group(0), "end", f"no {END!r} after this begin marker")
        out.append((m.group(1), start, end))
    return out


def check_update_target(path, gravity: str) -> None:
    """Bad input before anything runs: ``path`` must be a readable file with a generated
    region for each policy ``gravity`` stands for."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(str(p), "--update", "no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(str(p), "--update", getattr(e, "strerror", None) or str(e)) from None
    have = {pol for pol, _, _ in generated_regions(text)}
    for g in gravity_policies(gravity):
        if g not in have:
            raise InputError(str(p), "--update", f"no generated region for gravity {g} "
                             f"(a line {BEGIN.format(policy=g, file=p)!r} ... {END!r})")


def update_file(path, rows: list[dict]) -> list:
    """Rewrite the generated regions of ``path`` whose policy ``rows`` has (each region gets
    the table of its policy's rows); the policies rewritten. A file without a region for a
    policy the rows have is bad input (one line)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise InputError(str(p), "--update", e.strerror or str(e)) from None
    regions = generated_regions(text)
    done = []
    for policy, start, end in sorted(regions, key=lambda x: -x[1]):
        sel = [r for r in rows if r.get("gravity", GRAVITY_POLICY) == policy]
        if not sel:
            continue
        text = text[:start] + markdown_table(sel) + "\n" + text[end:]
        done.append(policy)
    missing = [g for g in _policies_of(rows) if g not in done]
    if missing:
        raise InputError(str(p), "--update", f"no generated region for gravity {missing[0]} "
                         f"(a line {BEGIN.format(policy=missing[0], file=p)!r} ... {END!r})")
    p.write_text(text)
    return sorted(done)
