"""Sweeps: many lockstep experiments from one TOML spec, on dask.distributed.

A spec (``teleop-net sweep SPEC.toml``) is a grid or a random sample over the axes of an
experiment: controller specs and their parameters, delay profiles (shipped names, CSV
paths, generator specs), scenarios, seeds, durations and netem specs. It is read once into
frozen dataclasses (:func:`load_spec`) and expanded into :class:`Point` s, one per
experiment, each with a stable ``exp_id`` (a hash of what the run depends on: the parsed
controller, the profile's samples, the scenario, duration, seed and the canonical netem
spec). Everything a worker will parse is parsed here first, so bad input fails before a
cluster starts, in one line (:class:`~teleop_net.errors.InputError`).

Spec format::

    name = "H-vs-delay"         # optional
    sample = "grid"             # grid (default) | random
    samples = 200               # random: experiments drawn per grid
    sample_seed = 0             # random: the sampler's seed
    # axes here are the defaults of every [[grid]]; without [[grid]] they are the grid
    duration = 20
    seed = {start = 0, stop = 3}

    [[grid]]
    label = "slow"              # optional, a column of its rows
    controller = ["proposed", "proposed,observer=paper", "wave-tdpa"]
    profile = ["slow_varying", "sine,mean=0.3,amp=0.1"]
    scenario = ["free", "contact"]
    netem = ["none", "delay 5ms 1ms loss 1%"]
    operator = ["sine", "moves,amp=0.1"]
    [grid.params]               # controller parameters; each applies to the controllers
    H = [0.3, 0.5, 0.7]         # of the grid that have it
    beta = {start = 1, stop = 5, num = 5}

An axis is a value, a list of values, ``{start, stop, step}`` (stop included; step 1 by
default) or ``{start, stop, num}``; in a random sample also ``{min, max}`` (uniform) or
``{min, max, log = true}`` (log-uniform). The grid is the product of its axes; a sample
draws each axis independently. Experiments that come out equal (the same ``exp_id``) run
once.

An ``operator`` axis holds operator-model specs (:mod:`teleop_net.model.operators`:
``sine,amp=..,freq=..``, ``push,...``, ``moves,amp=..,move=..,hold=..``, ``file:PATH``);
absent, each scenario's default (sine for free, push for contact). The scenario's default,
given or not, leaves the experiment's hash as it was before the axis existed; a file's
hash is that of its samples.

``describe = true`` adds input descriptors to every row (``in.rtt_s``, ``in.delay_rate``,
``in.op_speed_rad_s``, ``in.op_freq_hz``, ``in.env_load``: :mod:`teleop_net.model.bound`,
docs/metrics.md), computed here from the profile and the operator's q_ref, once per
distinct input, so that a report can draw maps over operator speed and round trip whatever
strings the axes were written in. ``[[report]]`` tables say what ``teleop-net sweep report``
draws by default (:mod:`teleop_net.sweep_report`); they are checked against the results when
the report runs. ``teleop_net/data/claims_sweep.toml`` uses both.

Running (:func:`run_sweep`): experiments go to dask.distributed in batches, to a
``LocalCluster`` of worker processes (one thread each) or to an existing scheduler. Each
finished batch is written at once as a part file under ``OUT/parts/`` (Parquet, or CSV
where pyarrow is absent), so a stopped sweep restarted on the same ``OUT`` runs only the
experiments it has no row for. An experiment that raises gets its one-line reason in the
``error`` column; a batch whose workers died :data:`ALLOWED_FAILURES` times gets that
reason in its rows; neither stops the sweep. At the end the parts are merged into
``OUT/results.parquet`` (or ``.csv``), one row per experiment in spec order.

Workers keep their compiled kernels: a worker process runs many batches, and a worker
plugin loads (or, on a cold cache, compiles, one worker per machine at a time under a file
lock) the simulator's kernels when the worker starts, from the numba cache on disk.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, one_line

MAX_WITHOUT_YES = 10_000  # experiments; a larger sweep needs --yes
ALLOWED_FAILURES = 3      # a batch is given up after this many of its workers died
CONNECT_TIMEOUT_S = 5.0   # an unreachable scheduler is reported after this long

AXES = ("profile", "scenario", "netem", "duration", "seed", "operator", "controller")
TOP_KEYS = {"name", "sample", "samples", "sample_seed", "grid", "params", "describe", "report",
            *AXES}
GRID_KEYS = {"label", "params", "samples", *AXES}
DEFAULTS = {"profile": "slow_varying", "scenario": "free", "netem": None, "duration": 20.0,
            "seed": 0, "operator": None, "controller": "proposed"}
SPEC_COLUMNS = ("exp_id", "index", "label", "controller", "controller_name", "profile",
                "scenario", "duration_s", "seed", "netem", "operator")
META_COLUMNS = ("error", "elapsed_s", "worker")


# --------------------------------------------------------------------------- the spec

@dataclass(frozen=True)
class Axis:
    """One axis: explicit values, or a continuous range (random samples only)."""

    name: str
    values: tuple = ()
    lo: float | None = None   # continuous: uniform in [lo, hi] (log-uniform if log)
    hi: float | None = None
    log: bool = False

    @property
    def continuous(self) -> bool:
        return self.lo is not None


@dataclass(frozen=True)
class Grid:
    label: str | None
    axes: tuple          # Axis per name of AXES, in that order
    params: tuple        # Axis per controller parameter
    samples: int | None  # random mode


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep spec (validated: every value a worker will parse was parsed)."""

    name: str
    source: str
    mode: str            # grid | random
    sample_seed: int
    grids: tuple
    describe: bool = False   # add the in.* columns (teleop_net.model.bound) to every row
    report: tuple = ()       # [[report]] tables: what `sweep report` draws by default


@dataclass(frozen=True)
class Point:
    """One experiment of a sweep: the spec's values and the stable hash of the run."""

    index: int
    exp_id: str
    label: str | None
    controller: str      # as written, with the swept parameters appended
    controller_name: str
    params: tuple        # ((key, value), ...) swept controller parameters
    profile: str
    scenario: str
    duration: float
    seed: int
    netem: str | None
    operator: str | None = None  # operator model spec; None: the scenario's default
    inputs: tuple = ()           # ((name, value), ...): the in.* columns (describe = true)

    def columns(self) -> dict:
        d = {"exp_id": self.exp_id, "index": self.index, "label": self.label,
             "controller": self.controller, "controller_name": self.controller_name,
             "profile": self.profile, "scenario": self.scenario, "duration_s": self.duration,
             "seed": self.seed, "netem": self.netem, "operator": self.operator}
        for k, v in self.params:
            d[f"ctrl.{k}"] = v
        for k, v in self.inputs:
            d[f"in.{k}"] = v
        return d


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _range_values(where: str, name: str, t: dict, mode: str) -> Axis:
    keys = set(t)
    if keys <= {"min", "max", "log"} and {"min", "max"} <= keys:
        if mode != "random":
            raise InputError(where, name, "{min, max} is a continuous range: only for "
                             "sample = \"random\" (a grid needs {start, stop, num} or step)")
        lo, hi, log = t["min"], t["max"], t.get("log", False)
        if not (_is_num(lo) and _is_num(hi) and math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise InputError(where, name, "min and max must be finite numbers, min <= max")
        if not isinstance(log, bool) or (log and lo <= 0):
            raise InputError(where, name, "log must be true or false; log needs min > 0")
        ints = isinstance(lo, int) and isinstance(hi, int) and not log
        return Axis(name, ("int",) if ints else (), float(lo), float(hi), log)
    unknown = keys - {"start", "stop", "step", "num"}
    if unknown or not {"start", "stop"} <= keys or ("step" in keys and "num" in keys):
        raise InputError(where, name, "a range is {start, stop, step} or {start, stop, num}"
                         + (" or {min, max[, log]}" if mode == "random" else "")
                         + (f"; unknown key {sorted(unknown)[0]!r}" if unknown else ""))
    a, b = t["start"], t["stop"]
    if not (_is_num(a) and _is_num(b) and math.isfinite(a) and math.isfinite(b)):
        raise InputError(where, name, "start and stop must be finite numbers")
    if "num" in t:
        n = t["num"]
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise InputError(where, name, "num must be an integer >= 1")
        vals = [float(x) for x in np.linspace(a, b, n)] if n > 1 else [float(a)]
    else:
        step = t.get("step", 1)
        if not _is_num(step) or not step > 0 or not math.isfinite(step):
            raise InputError(where, name, "step must be a number > 0")
        n = int(math.floor((b - a) / step + 1e-9)) + 1
        if n < 1:
            raise InputError(where, name, "empty range (stop < start)")
        if n > 10 * MAX_WITHOUT_YES:
            raise InputError(where, name, f"{n} values: too many")
        ints = all(isinstance(x, int) and not isinstance(x, bool) for x in (a, b, step))
        vals = [a + i * step for i in range(n)] if ints else [float(a + i * step) for i in range(n)]
    return Axis(name, tuple(vals))


def _axis(where: str, name: str, raw, mode: str) -> Axis:
    if isinstance(raw, dict):
        return _range_values(where, name, raw, mode)
    vals = raw if isinstance(raw, list) else [raw]
    if not vals:
        raise InputError(where, name, "empty axis (give at least one value)")
    for v in vals:
        if isinstance(v, (list, dict)):
            raise InputError(where, name, f"{v!r}: an axis holds values, not lists or tables")
    return Axis(name, tuple(vals))


def _check_axis_values(where: str, ax: Axis) -> None:
    """Types of the fixed axes (the parsers check the rest)."""
    if ax.continuous:
        if ax.name in ("profile", "scenario", "netem", "controller", "operator"):
            raise InputError(where, ax.name, "a range needs a numeric axis")
        return
    for v in ax.values:
        if ax.name in ("profile", "scenario", "controller", "operator") and not isinstance(v, str):
            raise InputError(where, ax.name, f"{v!r} is not a string")
        if ax.name == "netem" and not (isinstance(v, str) or v is False):
            raise InputError(where, ax.name, f"{v!r} is not a netem spec string (\"none\": none)")
        if ax.name == "seed" and not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
            raise InputError(where, ax.name, f"{v!r} is not an integer >= 0")
        if ax.name == "duration" and not (_is_num(v) and math.isfinite(v) and v > 0):
            raise InputError(where, ax.name, f"{v!r} is not a positive number of seconds")
        if ax.name == "scenario" and v not in ("free", "contact"):
            raise InputError(where, ax.name, f"{v!r} must be free or contact")


def load_spec(path, overrides: dict | None = None) -> SweepSpec:
    """Read and validate a sweep spec (TOML). ``overrides``: axis name -> value(s) that
    replace the spec's in every grid (``teleop-net paper --duration/--seed``)."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(str(p), "sweep spec", "no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(str(p), "sweep spec", f"cannot read: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(str(p), "TOML", str(e)) from None
    return parse_spec(raw, str(p), overrides)


def parse_spec(raw: dict, source: str = "sweep spec", overrides: dict | None = None) -> SweepSpec:
    """:func:`load_spec` from an already parsed TOML mapping."""
    for k in raw:
        if k not in TOP_KEYS:
            raise InputError(source, k, f"unknown key (known: {', '.join(sorted(TOP_KEYS))})")
    mode = raw.get("sample", "grid")
    if mode not in ("grid", "random"):
        raise InputError(source, "sample", f"{mode!r} must be \"grid\" or \"random\"")
    sample_seed = raw.get("sample_seed", 0)
    if not isinstance(sample_seed, int) or isinstance(sample_seed, bool):
        raise InputError(source, "sample_seed", "must be an integer")
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise InputError(source, "name", "must be a string")
    grids_raw = raw.get("grid", [{}])
    if isinstance(grids_raw, dict):
        grids_raw = [grids_raw]
    if not isinstance(grids_raw, list) or not grids_raw:
        raise InputError(source, "grid", "must be a table or an array of tables ([[grid]])")
    base = {k: raw[k] for k in (*AXES, "params", "samples") if k in raw}
    grids = []
    for gi, g in enumerate(grids_raw):
        where = f"{source}: [[grid]] {gi + 1}" if len(grids_raw) > 1 else source
        if not isinstance(g, dict):
            raise InputError(where, "grid", "must be a table")
        for k in g:
            if k not in GRID_KEYS:
                raise InputError(where, k, f"unknown key (known: {', '.join(sorted(GRID_KEYS))})")
        merged = {**base, **g}
        if "params" in base and "params" in g:
            merged["params"] = {**base["params"], **g["params"]}
        for k, v in (overrides or {}).items():
            merged[k] = v
        grids.append(_parse_grid(where, merged, mode))
    describe = raw.get("describe", False)
    if not isinstance(describe, bool):
        raise InputError(source, "describe", "must be true or false")
    return SweepSpec(name, source, mode, sample_seed, tuple(grids), describe,
                     _parse_report(source, raw.get("report", [])))


REPORT_KEYS = {"name", "where", "x", "y", "by", "metrics", "bound", "agg"}


def _parse_report(source: str, raw) -> tuple:
    """``[[report]]`` tables: each a figure set of ``sweep report`` (its flags by name:
    ``where`` {column = value or [values]}, ``x``, ``y``, ``by`` [columns], ``metrics``
    [names], ``bound`` true/false, ``agg``); columns and metrics are checked against the
    results when the report runs."""
    if isinstance(raw, dict):
        raw = [raw]
    if not isinstance(raw, list):
        raise InputError(source, "report", "must be a table or an array of tables ([[report]])")
    out = []
    for i, r in enumerate(raw):
        where = f"{source}: [[report]] {i + 1}"
        if not isinstance(r, dict):
            raise InputError(where, "report", "must be a table")
        for k in r:
            if k not in REPORT_KEYS:
                raise InputError(where, k, f"unknown key (known: {', '.join(sorted(REPORT_KEYS))})")
        if not isinstance(r.get("name", f"report{i + 1}"), str):
            raise InputError(where, "name", "must be a string")
        for k in ("x", "y", "agg"):
            if k in r and not isinstance(r[k], str):
                raise InputError(where, k, "must be a string")
        for k in ("by", "metrics"):
            if k in r and not (isinstance(r[k], list) and all(isinstance(v, str) for v in r[k])):
                raise InputError(where, k, "must be a list of strings")
        if "bound" in r and not isinstance(r["bound"], bool):
            raise InputError(where, "bound", "must be true or false")
        if "where" in r and not isinstance(r["where"], dict):
            raise InputError(where, "where", "must be a table {column = value or [values]}")
        out.append({"name": f"report{i + 1}", **r})
    names = [r["name"] for r in out]
    if len(set(names)) != len(names):
        raise InputError(source, "report", "two [[report]] tables have the same name")
    return tuple(out)


def _parse_grid(where: str, g: dict, mode: str) -> Grid:
    from .model.controllers import REGISTRY, parse_controller
    label = g.get("label")
    if label is not None and not isinstance(label, str):
        raise InputError(where, "label", "must be a string")
    samples = g.get("samples")
    if mode == "random":
        if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
            raise InputError(where, "samples", "sample = \"random\" needs samples = N (N >= 1)")
    elif samples is not None:
        raise InputError(where, "samples", "only for sample = \"random\"")
    axes = []
    for name in AXES:
        ax = _axis(where, name, g[name], mode) if name in g else Axis(name, (DEFAULTS[name],))
        if name in g:
            _check_axis_values(where, ax)
        axes.append(ax)
    params = g.get("params", {})
    if not isinstance(params, dict):
        raise InputError(where, "params", "must be a table of controller parameters")
    ctrl_ax = axes[AXES.index("controller")]
    known = set()
    for c in ctrl_ax.values:
        known |= set(REGISTRY[parse_controller(c, where=f"{where}: controller").name][1])
    pax = []
    for k, v in params.items():
        if k not in known:
            raise InputError(where, f"params.{k}", "unknown key: not a parameter of "
                             f"{', '.join(dict.fromkeys(str(c).split(',')[0] for c in ctrl_ax.values))}")
        a = _axis(where, f"params.{k}", v, mode)
        for x in a.values:
            if not (_is_num(x) or isinstance(x, str)):
                raise InputError(where, f"params.{k}", f"{x!r} is not a number or a name")
        pax.append(a)
    return Grid(label, tuple(axes), tuple(pax), samples)


# --------------------------------------------------------------------------- expansion

def _fmt_value(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _controller_with(base: str, params: list, where: str):
    """The spec string ``base,k=v...`` with the applicable swept params, and the parsed
    spec (axis values override the base's)."""
    from .model.controllers import REGISTRY, parse_controller
    spec = parse_controller(base, where=where)
    table = REGISTRY[spec.name][1]
    applied = [(k, float(v) if _is_num(v) else v) for k, v in params if k in table]
    if not applied:
        return base, spec, ()
    kept = [p for p in base.split(",")[1:] if p.split("=", 1)[0].strip() not in dict(applied)]
    s = ",".join([spec.name, *kept, *(f"{k}={_fmt_value(v)}" for k, v in applied)])
    return s, parse_controller(s, where=where), tuple(applied)


class _Validator:
    """Parses each distinct value once; gives the canonical parts of an experiment hash."""

    def __init__(self, where: str):
        self.where = where
        self.cache: dict = {}

    def profile(self, s: str) -> str:
        key = ("profile", s)
        if key not in self.cache:
            from .model.profiles import profile_from_spec
            try:
                p = profile_from_spec(s)
            except InputError as e:
                where = e.where if e.where != s else ""
                raise InputError(f"{self.where}: profile {s!r}", e.what,
                                 f"{where + ': ' if where else ''}{e.why}") from None
            h = hashlib.sha256()
            for a in (p.t, p.T1, p.T2):
                h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
            self.cache[key] = h.hexdigest()[:24]
        return self.cache[key]

    def netem(self, s):
        key = ("netem", s)
        if key not in self.cache:
            if s is None:
                self.cache[key] = None
            else:
                from .model.netem import parse_netem
                self.cache[key] = parse_netem(s, where=f"{self.where}: netem").describe()
        return self.cache[key]

    def default_operator(self, scenario: str):
        from .model.operators import default_operator
        return default_operator(scenario).canonical()

    def operator(self, s):
        key = ("operator", s)
        if key not in self.cache:
            if s is None:
                self.cache[key] = None
            else:
                from .model.operators import parse_operator
                self.cache[key] = parse_operator(s, where=f"{self.where}: operator").canonical()
        return self.cache[key]

    def controller(self, s: str, spec) -> list:
        key = ("controller", s)
        if key not in self.cache:
            from .model.controllers import make_controller_params
            from .kernels.layout import ROLE_MASTER, ROLE_SLAVE
            from .limits import DT
            for role in (ROLE_MASTER, ROLE_SLAVE):
                make_controller_params(spec, role, DT, 0, where=f"{self.where}: controller {s}")
            self.cache[key] = [spec.name, sorted((k, float(v)) for k, v in spec.overrides)]
        return self.cache[key]


def _netem_value(v):
    if v is None or v is False:
        return None
    s = " ".join(str(v).split())
    return None if s.lower() in ("", "none") else s


class _Describer:
    """The in.* columns of an experiment (``describe = true``), each distinct input once:
    ``rtt_s`` and ``delay_rate`` of the profile, ``op_speed_rad_s`` and ``op_freq_hz`` of
    the operator over the second half, and ``env_load`` (r_ref's change per round trip over
    (1 + H) A_inf, the second half; > 1: no controller keeps both envelopes);
    :mod:`teleop_net.model.bound`."""

    def __init__(self):
        self.cache: dict = {}

    def __call__(self, parsed, profile: str, scenario: str, duration: float, operator) -> tuple:
        from .model import bound
        from .model.profiles import profile_from_spec
        from .sim import make_experiment, operator_reference_for
        key = (profile, scenario, duration, operator)
        if key not in self.cache:
            prof = profile_from_spec(profile)
            exp = make_experiment("proposed", prof, scenario, duration, 0, None, operator=operator)
            n = int(round(duration / exp.dt))
            q = np.array(operator_reference_for(exp, n))
            t = np.arange(n) * exp.dt
            rtt = prof.T1_at(t) + prof.T2_at(t)
            d = {**bound.profile_descriptors(prof),
                 **bound.operator_descriptors(exp.operator_spec, q, exp.dt, duration / 2)}
            self.cache[key] = (d, q, rtt, exp.dt, {})
        d, q, rtt, dt, loads = self.cache[key]
        H, Ainf, delta = bound.envelope_params(parsed)
        if (H, Ainf, delta) not in loads:
            loads[(H, Ainf, delta)] = bound._round(bound.envelope_load(
                q, dt, rtt, H, Ainf, delta, start=duration / 2))
        return tuple({**d, "env_load": loads[(H, Ainf, delta)]}.items())


def experiment_id(canonical: dict) -> str:
    """The stable hash of an experiment (16 hex digits) from its canonical parts."""
    return hashlib.sha256(json.dumps(canonical, sort_keys=True).encode()).hexdigest()[:16]


def _draw(ax: Axis, rng: np.random.Generator):
    if ax.continuous:
        if ax.log:
            return float(math.exp(rng.uniform(math.log(ax.lo), math.log(ax.hi))))
        if ax.values == ("int",):
            return int(rng.integers(int(ax.lo), int(ax.hi) + 1))
        return float(rng.uniform(ax.lo, ax.hi))
    return ax.values[int(rng.integers(len(ax.values)))]


def _combos(spec: SweepSpec, grid: Grid, rng):
    """(axis values dict, params list) per experiment of a grid, in order."""
    names = [a.name for a in grid.axes]
    if spec.mode == "grid":
        for vals in itertools.product(*(a.values for a in grid.axes)):
            base = dict(zip(names, vals))
            for pvals in itertools.product(*(a.values for a in grid.params)):
                yield base, [(a.name.removeprefix("params."), v) for a, v in zip(grid.params, pvals)]
    else:
        for _ in range(grid.samples):
            base = {a.name: _draw(a, rng) for a in grid.axes}
            yield base, [(a.name.removeprefix("params."), _draw(a, rng)) for a in grid.params]


def expand(spec: SweepSpec) -> list[Point]:
    """Every experiment of the spec, in spec order, without duplicates (by ``exp_id``)."""
    val = _Validator(spec.source)
    desc = _Describer() if spec.describe else None
    rng = np.random.default_rng(spec.sample_seed)
    points, seen = [], set()
    for grid in spec.grids:
        where = spec.source
        for base, params in _combos(spec, grid, rng):
            ctrl, parsed, applied = _controller_with(base["controller"], params,
                                                     f"{where}: controller")
            netem = _netem_value(base["netem"])
            dur = float(base["duration"])
            if not (math.isfinite(dur) and dur > 0):
                raise InputError(where, "duration", f"{dur!r} is not a positive number of seconds")
            seed = int(base["seed"])
            canonical = {"controller": val.controller(ctrl, parsed),
                         "profile": val.profile(base["profile"]), "scenario": base["scenario"],
                         "duration": repr(dur), "seed": seed, "netem": val.netem(netem)}
            operator = base.get("operator")
            if operator is not None and val.operator(operator) != val.default_operator(base["scenario"]):
                canonical["operator"] = val.operator(operator)
            eid = experiment_id(canonical)
            if eid in seen:
                continue
            seen.add(eid)
            inputs = () if desc is None else desc(parsed, str(base["profile"]),
                                                      base["scenario"], dur, operator)
            points.append(Point(len(points), eid, grid.label, ctrl, parsed.name, applied,
                                str(base["profile"]), base["scenario"], dur, seed, netem,
                                operator, inputs))
            if len(points) > 100 * MAX_WITHOUT_YES:
                raise InputError(where, "sweep", f"more than {100 * MAX_WITHOUT_YES} experiments")
    return points


def check_size(n: int, yes: bool, where: str) -> None:
    """More than :data:`MAX_WITHOUT_YES` experiments need ``--yes``."""
    if n > MAX_WITHOUT_YES and not yes:
        raise InputError(where, f"{n} experiments",
                         f"more than {MAX_WITHOUT_YES}: give --yes to run them")


# --------------------------------------------------------------------------- one experiment

_PROFILES: dict = {}


def _profile(s: str):
    """Profiles by spec string, loaded once per worker process."""
    if s not in _PROFILES:
        from .model.profiles import profile_from_spec
        _PROFILES[s] = profile_from_spec(s)
    return _PROFILES[s]


def run_point(point: Point, run_dir: str | None = None):
    """Run one experiment (on a worker): (metrics or None, error line or None, seconds)."""
    from .model.experiment import make_experiment
    from .sim import run_experiment
    t0 = time.perf_counter()
    try:
        netem = None
        if point.netem is not None:
            from .model.netem import parse_netem
            netem = parse_netem(point.netem)
        exp = make_experiment(point.controller, _profile(point.profile), point.scenario,
                              point.duration, point.seed, netem, operator=point.operator)
        res = run_experiment(exp)
        if run_dir:
            from .observe.recording import write_run
            config = {"controller": point.controller, "profile": point.profile,
                      "profile_source": exp.profile.source, "scenario": point.scenario,
                      "duration_s": exp.duration, "seed": point.seed, "dt_s": exp.dt,
                      "netem": point.netem, "operator": exp.operator_spec.describe()}
            write_run(run_dir, "sim", config, res.metrics,
                      {"master": res.rec_m, "slave": res.rec_s}, res.delays, exp.dt)
        return res.metrics, None, time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 -- a failed experiment is a row, not a stop
        return None, one_line(f"{type(e).__name__}: {e}"), time.perf_counter() - t0


def run_batch(points: list, run_dirs: list | None = None) -> list:
    """Run a batch of experiments (a dask task): one (exp_id, metrics, error, seconds,
    worker) per point."""
    try:
        from distributed import get_worker
        worker = get_worker().address
    except (ImportError, ValueError):
        worker = "local"
    out = []
    for i, p in enumerate(points):
        m, err, s = run_point(p, run_dirs[i] if run_dirs else None)
        out.append((p.exp_id, m, err, s, worker))
    return out


def _py(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


def flatten_metrics(metrics: dict, prefix: str = "") -> dict:
    """``--json`` metrics as flat columns: lists by joint ``key.1 .. key.3``, dicts
    ``key.sub``; numpy scalars as Python values."""
    out = {}
    for k, v in metrics.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten_metrics(v, name + "."))
        elif isinstance(v, (list, tuple, np.ndarray)):
            for i, x in enumerate(v):
                out[f"{name}.{i + 1}"] = _py(x)
        else:
            out[name] = _py(v)
    return out


def make_row(point: Point, metrics, error, seconds, worker) -> dict:
    row = point.columns()
    if metrics is not None:
        row.update(flatten_metrics(metrics))
    row["error"] = error
    row["elapsed_s"] = float(seconds)
    row["worker"] = worker
    return row


# --------------------------------------------------------------------------- storage

def has_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def _csv_cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _csv_value(s: str):
    if s == "":
        return None
    if s in ("True", "False"):
        return s == "True"
    for f in (int, float):
        try:
            return f(s)
        except ValueError:
            pass
    return s


def _columns(rows: list) -> list:
    cols = dict.fromkeys(SPEC_COLUMNS)
    for r in rows:
        cols.update(dict.fromkeys(r))
    for c in META_COLUMNS:  # last
        cols.pop(c, None)
    return list(cols) + list(META_COLUMNS)


def write_table(rows: list, path: Path, fmt: str) -> Path:
    """Write rows (dicts; missing keys are null) as Parquet or CSV, atomically."""
    cols = _columns(rows)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq
        table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows])
        pq.write_table(table, tmp)
    else:
        import csv
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for r in rows:
                w.writerow([_csv_cell(r.get(c)) for c in cols])
    os.replace(tmp, path)
    return path


def read_table(path) -> list[dict]:
    """Rows of a results or part file (Parquet or CSV), as dicts."""
    path = Path(path)
    if path.suffix == ".parquet":
        if not has_pyarrow():
            raise InputError(str(path), "results", "Parquet needs pyarrow (pip install pyarrow)")
        import pyarrow.parquet as pq
        try:
            return pq.read_table(path).to_pylist()
        except Exception as e:  # noqa: BLE001 -- a damaged file: one line
            raise InputError(str(path), "results", f"not a readable Parquet file: {e}") from None
    import csv
    with open(path, newline="") as f:
        rd = csv.reader(f)
        try:
            head = next(rd)
        except StopIteration:
            return []
        return [dict(zip(head, (_csv_value(c) for c in line))) for line in rd]


class ResultStore:
    """A sweep's output folder: ``parts/`` written as batches finish, ``results.*`` merged."""

    def __init__(self, out_dir, fmt: str | None = None):
        self.dir = Path(out_dir)
        self.parts = self.dir / "parts"
        if fmt is None:
            fmt = "parquet" if has_pyarrow() else "csv"
        if fmt == "parquet" and not has_pyarrow():
            raise InputError("--format", "parquet", "needs pyarrow (pip install pyarrow)")
        self.fmt = fmt
        self.ext = ".parquet" if fmt == "parquet" else ".csv"
        self._n = 0

    @property
    def results_path(self) -> Path:
        return self.dir / f"results{self.ext}"

    def part_files(self) -> list[Path]:
        if not self.parts.is_dir():
            return []
        return sorted(p for p in self.parts.iterdir()
                      if p.suffix in (".parquet", ".csv") and not p.name.startswith("."))

    def _read_parts(self, columns=None) -> list[dict]:
        """Every row of every part file (``columns``: only those)."""
        files = self.part_files()
        if not files:
            return []
        pq_files = [p for p in files if p.suffix == ".parquet"]
        rows = []
        if pq_files:
            import pyarrow as pa
            import pyarrow.parquet as pq
            tables = []
            for p in pq_files:
                try:
                    tables.append(pq.read_table(p, columns=columns))
                except Exception:  # noqa: BLE001 -- damaged (not with atomic writes): rerun
                    continue
            if tables:
                t = pa.concat_tables(tables, promote_options="default").combine_chunks()
                d = t.to_pydict()   # one conversion, not one per part (50x faster)
                rows = [dict(zip(d, v)) for v in zip(*d.values())]
        for p in files:
            if p.suffix == ".csv":
                rows += [r if columns is None else {c: r.get(c) for c in columns}
                         for r in read_table(p)]
        return rows

    def rows(self, columns=None) -> dict:
        """exp_id -> the row kept for it (a row without error wins; else the newest)."""
        kept = {}
        for r in self._read_parts(columns):
            old = kept.get(r["exp_id"])
            if old is None or old.get("error") is not None or r.get("error") is None:
                kept[r["exp_id"]] = r
        return kept

    def done(self) -> dict:
        """exp_id -> its error (None: ran) for the experiments that have a row."""
        return {k: r.get("error") for k, r in self.rows(["exp_id", "error"]).items()}

    def write_part(self, rows: list) -> Path:
        self.parts.mkdir(parents=True, exist_ok=True)
        self._n += 1
        name = f"part-{time.time_ns()}-{os.getpid()}-{self._n}-{rows[0]['exp_id']}{self.ext}"
        return write_table(rows, self.parts / name, self.fmt)

    def merge(self, points: list[Point]) -> tuple[Path, list[dict]]:
        """Write ``results.*``: the rows of ``points`` in spec order (index renumbered to
        this spec's)."""
        kept = self.rows()
        rows = []
        for p in points:
            r = kept.get(p.exp_id)
            if r is not None:
                r = {**r, **p.columns()}
                rows.append(r)
        self.dir.mkdir(parents=True, exist_ok=True)
        write_table(rows, self.results_path, self.fmt)
        return self.results_path, rows


# --------------------------------------------------------------------------- the cluster

class _WarmPlugin:
    """A dask worker plugin: load the simulator's kernels when the worker starts (from the
    numba cache on disk; on a cold cache one worker per machine compiles, under a file
    lock, while the others wait and then load what it wrote)."""

    name = "teleop-net-warm"
    idempotent = True

    def setup(self, worker=None):
        tune_malloc()
        warm_worker()

    def teardown(self, worker=None):
        pass


# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 2**20    # glibc's largest: an experiment's arrays up to 32 MiB reuse the heap
TRIM_THRESHOLD = 1 << 30       # keep freed heap memory (the next experiment needs it again)


def tune_malloc() -> bool:
    """Let a worker reuse its freed memory for the next experiment (glibc only; True if set).

    dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536`` (its
    ``distributed.nanny.pre-spawn-environ``, against fragmentation in long-lived workers).
    Setting it also turns off glibc's dynamic mmap threshold, so every array above 128 kB
    (an experiment's recordings: ~10 MB per side for 20 s) is a fresh ``mmap``, page-
    faulted in as the simulation writes it and unmapped when freed: a worker spent more
    CPU per experiment than the same call in a plain process (BENCHMARKS.md, "Sweeps").
    This sets the mmap threshold to glibc's largest and the trim threshold to 1 GiB, in
    this process, also on a cluster the user started (the worker plugin calls it)."""
    import ctypes
    import ctypes.util
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return (mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
            and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1)


def warm_worker() -> float:
    """Load or compile the lockstep simulator's kernels in this process; seconds."""
    import fcntl
    from . import jit
    from .runtime.warm import STEPS
    t0 = time.perf_counter()
    step = dict(STEPS)["lockstep simulator"]
    lock = Path(jit.cache_dir()) / ".sweep-warm.lock"
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            step()
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
    return time.perf_counter() - t0


def _plugin():
    from distributed.diagnostics.plugin import WorkerPlugin

    class WarmPlugin(_WarmPlugin, WorkerPlugin):
        pass
    return WarmPlugin()


@dataclass
class Cluster:
    """A dask client and, for a local cluster, the cluster it owns."""

    client: object
    local: object = None
    address: str = ""

    def nthreads(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def close(self):
        try:
            self.client.close()
        finally:
            if self.local is not None:
                self.local.close()


def _remote_client(scheduler: str, timeout_s: float):
    """A client of the scheduler at ``scheduler``; one line naming it if unreachable."""
    from distributed import Client
    addr = scheduler if "://" in scheduler else f"tcp://{scheduler}"
    try:
        return Client(addr, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise InputError("--scheduler", scheduler, f"no scheduler reachable there within "
                         f"{timeout_s:g} s ({type(e).__name__})") from None


def connect(workers: int | None = None, scheduler: str | None = None,
            timeout_s: float = CONNECT_TIMEOUT_S) -> Cluster:
    """A dask client: to ``scheduler`` (an address), else to a new LocalCluster of
    ``workers`` processes (default: all cores), one thread each."""
    import logging
    import dask
    from distributed import Client, LocalCluster
    dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES - 1})
    if scheduler:
        client = _remote_client(scheduler, timeout_s)
        c = Cluster(client, None, client.scheduler.address)
    else:
        n = workers or os.cpu_count() or 1
        local = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                             dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(local, set_as_default=False)
        c = Cluster(client, local, local.scheduler_address)
    c.client.register_plugin(_plugin(), name=_WarmPlugin.name)
    return c


# --------------------------------------------------------------------------- the sweep

@dataclass
class SweepSummary:
    spec: str
    n: int
    skipped: int
    ran: int
    failed: int
    seconds: float
    results: str
    format: str
    workers: int
    scheduler: str | None
    rows: list = field(default_factory=list, repr=False)

    def as_dict(self) -> dict:
        return {"spec": self.spec, "experiments": self.n, "skipped": self.skipped,
                "ran": self.ran, "failed": self.failed, "seconds": round(self.seconds, 3),
                "results": self.results, "format": self.format, "workers": self.workers,
                "scheduler": self.scheduler}


def auto_batch(n_todo: int, slots: int) -> int:
    """Experiments per task: about 4 tasks per worker thread, at most 32 experiments. The
    client's ~4 ms per task (dask's round trip and a Parquet part file, BENCHMARKS.md)
    then stays near 1 % of a batch of 20 s experiments (~60 ms each), the last tasks
    still balance over the workers, and a restart loses at most one batch per worker."""
    return max(1, min(32, n_todo // max(1, 4 * slots)))


def todo_points(points: list[Point], store: ResultStore, retry_failed: bool) -> list[Point]:
    done = store.done()
    return [p for p in points
            if p.exp_id not in done or (retry_failed and done[p.exp_id] is not None)]


def run_sweep(points: list[Point], out_dir, *, workers: int | None = None,
              scheduler: str | None = None, batch: int | None = None, fmt: str | None = None,
              retry_failed: bool = False, run_dir_for=None, progress: bool = True,
              spec_name: str = "", on_done=None) -> SweepSummary:
    """Run the experiments that ``out_dir`` has no row for and merge the results.

    ``workers`` = 0 runs them in this process, one after the other, without dask.
    ``run_dir_for(point)``: a folder to write that experiment's run folder (recordings) in,
    or None. ``on_done(point, row, metrics)`` is called as rows come in (``metrics``: the
    experiment's ``--json`` metrics as computed, not flattened; None for a failed one)."""
    t0 = time.perf_counter()
    store = ResultStore(out_dir, fmt)
    todo = todo_points(points, store, retry_failed)
    by_id = {p.exp_id: p for p in points}
    failed = 0
    slots = 1
    bar = _Bar(len(todo), len(points) - len(todo), progress)

    def finished(results):
        nonlocal failed
        rows = []
        for eid, m, err, s, w in results:
            row = make_row(by_id[eid], m, err, s, w)
            failed += err is not None
            rows.append(row)
        store.write_part(rows)
        if on_done:
            for row, res in zip(rows, results):
                on_done(by_id[row["exp_id"]], row, res[1])
        bar.advance(len(rows), failed)

    cluster = connect(workers, scheduler) if todo and workers != 0 else None
    try:
        with bar:
            if cluster is None:
                for p in todo:
                    finished(run_batch([p], [run_dir_for(p)] if run_dir_for else None))
            else:
                slots = cluster.nthreads()
                b = batch or auto_batch(len(todo), slots)
                _run_on(cluster, todo, b, run_dir_for, finished, bar)
    finally:
        if cluster is not None:
            cluster.close()
    path, rows = store.merge(points)
    return SweepSummary(spec_name, len(points), len(points) - len(todo), len(todo), failed,
                        time.perf_counter() - t0, str(path), store.fmt,
                        0 if workers == 0 else slots, scheduler, rows)


def interleaved_batches(todo: list, b: int) -> list[list]:
    """``todo`` in batches of at most ``b``, dealt out like cards (batch j holds
    experiments j, j + n, j + 2n, ... of n batches), not cut in runs: a grid's neighbours
    differ in one axis, often the costly one (contact or free, the controller), so runs
    made some batches much longer than others and the last ones kept one worker busy while
    the other had none left (2 workers / 1 was 1.63-1.65x with runs)."""
    n = max(1, -(-len(todo) // max(1, b)))
    return [todo[j::n] for j in range(n) if todo[j::n]]


def _run_on(cluster: Cluster, todo, b, run_dir_for, finished, bar) -> None:
    from distributed import as_completed
    client = cluster.client
    batches = interleaved_batches(todo, b)
    futures = {}
    for bt in batches:
        key = "teleop-sweep-" + experiment_id([p.exp_id for p in bt])
        dirs = [run_dir_for(p) for p in bt] if run_dir_for else None
        f = client.submit(run_batch, bt, dirs, key=key, pure=False, retries=0)
        futures[f.key] = (f, bt)
    bar.workers(cluster.nthreads())
    for fut, res in as_completed([f for f, _ in futures.values()], loop=client.loop, with_results=True,
                                 raise_errors=False):
        bt = futures[fut.key][1]
        if fut.status == "error" or isinstance(res, BaseException):
            why = one_line(f"{type(res).__name__}: {res}")
            finished([(p.exp_id, None, why, 0.0, "") for p in bt])
        else:
            finished(res)
        fut.release()


class _Bar:
    """The rich progress bar on stderr: done / failed / ETA."""

    def __init__(self, total: int, skipped: int, enabled: bool):
        self.total, self.skipped, self.enabled = total, skipped, enabled
        self.pb = None

    def __enter__(self):
        if self.enabled and self.total:
            from rich.console import Console
            from rich.progress import (
                BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                TimeRemainingColumn,
            )
            self.pb = Progress(TextColumn("[bold]sweep[/]"), BarColumn(), MofNCompleteColumn(),
                               TextColumn("done, [red]{task.fields[failed]} failed[/]"),
                               TextColumn("{task.fields[note]}"), TimeElapsedColumn(),
                               TextColumn("ETA"), TimeRemainingColumn(),
                               console=Console(stderr=True), transient=False)
            self.pb.__enter__()
            note = f"({self.skipped} already done)" if self.skipped else ""
            self.task = self.pb.add_task("sweep", total=self.total, failed=0, note=note)
        return self

    def workers(self, n: int):
        if self.pb:
            note = f"{n} workers" + (f", {self.skipped} already done" if self.skipped else "")
            self.pb.update(self.task, note=note)

    def advance(self, n: int, failed: int):
        if self.pb:
            self.pb.update(self.task, advance=n, failed=failed)

    def __exit__(self, *exc):
        if self.pb:
            self.pb.__exit__(*exc)
        return False


# --------------------------------------------------------------------------- dry run

def dry_run(points: list[Point], out_dir, *, workers: int | None = None,
            scheduler: str | None = None, fmt: str | None = None,
            retry_failed: bool = False) -> dict:
    """The count and a time estimate from one timed run (in this process, after loading
    the kernels): seconds per simulated second times the todo's simulated seconds, over
    the worker threads."""
    store = ResultStore(out_dir, fmt)
    todo = todo_points(points, store, retry_failed)
    if scheduler:
        client = _remote_client(scheduler, CONNECT_TIMEOUT_S)
        try:
            slots = max(1, sum(client.nthreads().values()))
        finally:
            client.close()
    else:
        slots = workers if workers else (1 if workers == 0 else (os.cpu_count() or 1))
    timed = None
    per_sim_s = None
    if todo:
        warm_worker()
        p = todo[0]
        m, err, s = run_point(p)
        timed = {"exp_id": p.exp_id, "controller": p.controller, "duration_s": p.duration,
                 "seconds": round(s, 6), "error": err}
        per_sim_s = s / p.duration
    sim_s = sum(p.duration for p in todo)
    est = per_sim_s * sim_s / slots if per_sim_s is not None else 0.0
    return {"experiments": len(points), "todo": len(todo), "skipped": len(points) - len(todo),
            "simulated_s": sim_s, "workers": slots, "timed_run": timed,
            "estimate_s": round(est, 2), "results": str(store.results_path)}
