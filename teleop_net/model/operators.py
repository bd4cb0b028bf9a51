"""Operator models: ``--operator`` specs into the human parameters of the master's plant.

The operator is an active intention q_ref(t) plus a passive arm impedance (K_h, B_h):
tau_h = K_h (q_ref(t) - q) - B_h q' (:mod:`teleop_net.kernels.operator`). These specs
choose q_ref(t); the one array they make (:func:`human_params`) is what both runtimes hand
the master's kernel (:func:`teleop_net.model.experiment.make_sides`: the lockstep simulator and each
real-time node), and what the metrics' q_ref is computed from, so the reference is the same
everywhere.

Specs (``name,k=v,...``; a per-joint value is ``a:b:c`` or one number for all joints):

* ``sine,amp=..,freq=..,phase=..,ramp=..``: q_ref,i = q_home,i + w(t) amp_i
  sin(2 pi freq_i t + phase_i), w a quintic ramp-in over ``ramp`` s. Defaults
  amp 0.4:0.3:0.3 rad, freq 0.3:0.4:0.25 Hz, phase 0:pi/2:pi/3, ramp 2 s: the default of
  the free scenario, bit for bit.
* ``push,q_push=..,t_on=..,t_off=..,t_move=..``: joint 1 moves to ``q_push`` (0.5 rad, past
  the wall at 0.3) by ``t_on`` (3 s) over ``t_move`` (1 s), holds until ``t_off`` (11 s),
  withdraws; joints 2-3 hold home. The default of the contact scenario, bit for bit.
* ``moves,amp=..,move=..,hold=..,start=..``: point-to-point moves with holds. Every joint
  goes home -> +amp -> home -> -amp -> home ... (one move of amp_i rad per joint at a time,
  a quintic blend over ``move`` s, zero speed at both ends), each followed by a hold of
  ``hold`` s; the first move starts at ``start`` s. Defaults amp 0.2 rad, move 2 s, hold
  4 s, start 1 s: peak speed 1.875 amp/move = 0.19 rad/s (mean 0.1 rad/s over a move).
  The envelope's feasibility bound (docs/findings.md): by (18)-(19) e_m(t) + e_s(t - T2) =
  r_m(t - T1 - T2) - r_m(t), so the operator may move r_m by at most (1 + H) A_inf =
  0.3 rad (H 0.5, A_inf 0.2) per round trip. Here q_ref changes by at most amp = 0.2 rad
  within any window up to ``hold + move`` = 6 s long (such a window holds one whole move,
  or the end of one and the start of the next, whose parts add to at most one move: the
  blend s has s(u) + s(1 - u) = 1), and by at most 0.19 rad/s x RTT within a short one:
  below the bound for every round trip up to 6 s (the shipped profiles' round trips:
  slow_varying 1.05-1.37 s, sharp_varying 2.26-5.47 s).
* ``file:PATH``: a recorded q_ref(t), CSV with the header ``t_s,q1_rad,q2_rad,q3_rad``,
  strictly increasing t_s >= 0, finite angles within +-pi, at least two rows; linear
  interpolation between rows, the first row's angles before it and the last row's after
  it. The plants start at the first row's angles. Bad files: one line naming file, line
  and field (:class:`~teleop_net.errors.InputError`, exit status 2), as the profile loader.

With no ``--operator`` the scenario chooses: ``sine`` for free motion, ``push`` for contact.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, read_text_file
from .specs import split_spec

FILE_HEADER = ("t_s", "q1_rad", "q2_rad", "q3_rad")
FILE_HEADER_LINE = ",".join(FILE_HEADER)
MAX_FILE_ROWS = 10_000_000
Q_LIMIT_RAD = math.pi

# name -> {param: (default, per_joint, description)}; defaults as make_human_params has them
_SINE = {
    "amp": ((0.4, 0.3, 0.3), True, "amplitude per joint [rad]"),
    "freq": ((0.3, 0.4, 0.25), True, "frequency per joint [Hz]"),
    "phase": ((0.0, np.pi / 2.0, np.pi / 3.0), True, "phase per joint [rad]"),
    "ramp": (2.0, False, "quintic ramp-in of the amplitude [s]"),
}
_PUSH = {
    "q_push": (0.5, False, "joint-1 reference while pushing [rad] (wall at 0.3)"),
    "t_on": (3.0, False, "the push reaches q_push [s]"),
    "t_off": (11.0, False, "the withdrawal starts [s]"),
    "t_move": (1.0, False, "approach and withdrawal duration [s]"),
}
_MOVES = {
    "amp": ((0.2, 0.2, 0.2), True, "size of each move per joint [rad]"),
    "move": (2.0, False, "duration of a move [s]"),
    "hold": (4.0, False, "hold after each move [s]"),
    "start": (1.0, False, "the first move starts [s]"),
}
REGISTRY = {"sine": _SINE, "push": _PUSH, "moves": _MOVES}
SCENARIO_DEFAULT = {"free": "sine", "contact": "push"}
MOVES_PATTERN = (1.0, 0.0, -1.0, 0.0)  # levels (x amp) the moves go to, in turn
MOVES_PEAK_SPEED_FACTOR = 1.875        # peak of the quintic blend's slope: 15/8


@dataclass(frozen=True)
class OperatorSpec:
    """A parsed operator spec: a registry name with overrides, or a recorded file."""

    name: str                     # sine | push | moves | file
    overrides: tuple = field(default_factory=tuple)
    path: str | None = None       # file: the CSV path as given
    digest: str | None = None     # file: sha256 of the parsed samples (sweep hashes)

    def describe(self) -> str:
        if self.name == "file":
            return f"file:{self.path}"
        return ",".join([self.name] + [f"{k}={_fmt(v)}" for k, v in self.overrides])

    def canonical(self):
        """What a run depends on (for experiment hashes)."""
        if self.name == "file":
            return ["file", self.digest]
        return [self.name, sorted((k, list(v) if isinstance(v, tuple) else v)
                                  for k, v in self.overrides)]


def _fmt(v) -> str:
    if isinstance(v, tuple):
        if len(set(v)) == 1:
            return f"{v[0]:g}"
        return ":".join(f"{x:g}" for x in v)
    return f"{v:g}"


def _number(where, k, s) -> float:
    try:
        x = float(s)
    except ValueError:
        raise InputError(where, k, f"{s!r} is not a number") from None
    if not math.isfinite(x):
        raise InputError(where, k, f"must be finite (got {s})")
    return x


def parse_operator(spec: str, where: str = "--operator") -> OperatorSpec:
    """Parse an operator spec (module docstring); bad input raises :class:`InputError`."""
    s = str(spec).strip()
    if s.startswith("file:"):
        path = s[len("file:"):]
        if not path:
            raise InputError(where, "file", "empty path (file:PATH)")
        t, q = read_operator_csv(path)
        h = hashlib.sha256(t.tobytes())
        h.update(q.tobytes())
        return OperatorSpec("file", (), path, h.hexdigest()[:24])
    name, pairs = split_spec(s, where, "operator", REGISTRY, known_extra=", file:PATH")
    table = REGISTRY[name]
    overrides = {}
    for k, v in pairs:
        per_joint = table[k][1]
        if ":" in v:
            if not per_joint:
                raise InputError(where, k, "one number, not per joint")
            vals = v.split(":")
            if len(vals) != 3:
                raise InputError(where, k, f"{v!r}: per joint is a:b:c (3 values)")
            overrides[k] = tuple(_number(where, k, x) for x in vals)
        else:
            x = _number(where, k, v)
            overrides[k] = (x, x, x) if per_joint else x
    out = OperatorSpec(name, tuple(overrides.items()))
    _check(out, operator_values(out), where)
    return out


def operator_values(op: OperatorSpec) -> dict:
    """Every parameter of a registry operator with its value (defaults, then overrides)."""
    vals = {k: d for k, (d, _, _) in REGISTRY[op.name].items()}
    vals.update(dict(op.overrides))
    return vals


def _check(op: OperatorSpec, v: dict, where: str) -> None:
    def pos(k):
        x = v[k]
        if not (min(x) if isinstance(x, tuple) else x) > 0:
            raise InputError(where, k, f"must be > 0 (got {_fmt(x)})")
    if op.name == "sine":
        pos("ramp")
        if min(v["freq"]) < 0:
            raise InputError(where, "freq", "must be >= 0 Hz")
        if max(abs(a) for a in v["amp"]) > Q_LIMIT_RAD:
            raise InputError(where, "amp", f"must be within +-{Q_LIMIT_RAD:.4g} rad")
    elif op.name == "push":
        pos("t_move")
        if not v["t_off"] >= v["t_on"]:
            raise InputError(where, "t_off", "must not precede t_on")
        if abs(v["q_push"]) > Q_LIMIT_RAD:
            raise InputError(where, "q_push", f"must be within +-{Q_LIMIT_RAD:.4g} rad")
    elif op.name == "moves":
        pos("move")
        if not v["hold"] >= 0:
            raise InputError(where, "hold", "must be >= 0 s")
        if not v["start"] >= 0:
            raise InputError(where, "start", "must be >= 0 s")
        if max(abs(a) for a in v["amp"]) > Q_LIMIT_RAD:
            raise InputError(where, "amp", f"must be within +-{Q_LIMIT_RAD:.4g} rad")


def default_operator(scenario: str) -> OperatorSpec:
    """The scenario's operator when none is given: ``sine`` (free) or ``push`` (contact)."""
    return OperatorSpec(SCENARIO_DEFAULT[scenario])


def read_operator_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Read and validate a recorded q_ref(t) CSV: (t (N,), q (N, 3)); bad input raises
    :class:`InputError` naming the file, the line and the field."""
    p = Path(path)
    where = str(p)
    text = read_text_file(p)
    rows = []
    for no, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if s and not s.startswith("#"):
            rows.append((no, [f.strip() for f in s.split(",")]))
    if not rows:
        raise InputError(where, "header", f"empty file; expected the header '{FILE_HEADER_LINE}'")
    hno, header = rows[0]
    if tuple(header) != FILE_HEADER:
        bad = next((c for c in header if c not in FILE_HEADER), None)
        missing = next((c for c in FILE_HEADER if c not in header), None)
        what = missing or bad or "header"
        raise InputError(f"{where}:{hno}", what or "(empty)",
                         f"the header must be exactly '{FILE_HEADER_LINE}'")
    data = rows[1:]
    if len(data) < 2:
        raise InputError(where, "rows", f"{len(data)} data row(s); at least 2 (t_s and the "
                         "three angles at two instants)")
    if len(data) > MAX_FILE_ROWS:
        raise InputError(where, "rows", f"{len(data)} rows; at most {MAX_FILE_ROWS}")
    arr = np.empty((len(data), 4))
    prev = None
    for i, (no, fields) in enumerate(data):
        lw = f"{where}:{no}"
        if len(fields) != 4:
            raise InputError(lw, "row", f"expected 4 comma-separated fields ({FILE_HEADER_LINE}), got {len(fields)}")
        for j, (col, f) in enumerate(zip(FILE_HEADER, fields)):
            try:
                x = float(f)
            except ValueError:
                raise InputError(lw, col, f"not a number: {f!r}") from None
            if not math.isfinite(x):
                raise InputError(lw, col, f"must be finite (got {f})")
            if j == 0 and x < 0:
                raise InputError(lw, col, f"must be >= 0 s (got {f})")
            if j > 0 and abs(x) > Q_LIMIT_RAD:
                raise InputError(lw, col, f"{f} rad is beyond +-{Q_LIMIT_RAD:.4g} rad")
            arr[i, j] = x
        if prev is not None and not arr[i, 0] > prev:
            raise InputError(lw, "t_s", f"{fields[0]} does not increase (previous row {prev!r}); "
                             "times must be strictly increasing")
        prev = arr[i, 0]
    t = np.ascontiguousarray(arr[:, 0])
    q = np.ascontiguousarray(arr[:, 1:])
    return t, q


def moves_knots(v: dict, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Knots (t (N,), q (N, 3)) of the ``moves`` reference until past ``duration``."""
    amp = np.asarray(v["amp"], dtype=np.float64)
    t = [0.0]
    q = [np.zeros(3)]
    if v["start"] > 0:
        t.append(float(v["start"]))
        q.append(np.zeros(3))
    t_now = float(v["start"])
    k = 0
    while t_now <= duration:
        level = MOVES_PATTERN[k % len(MOVES_PATTERN)] * amp
        t_now += float(v["move"])
        t.append(t_now)
        q.append(level.copy())
        if v["hold"] > 0:
            t_now += float(v["hold"])
            t.append(t_now)
            q.append(level.copy())
        k += 1
    return np.asarray(t), np.asarray(q)


def human_params(op: OperatorSpec, duration: float) -> np.ndarray:
    """The master's human parameters (``HP_*``, :mod:`teleop_net.kernels.operator`) for an
    operator spec and a run of ``duration`` s (``moves`` tabulates that far)."""
    from ..kernels import operator as O
    if op.name == "sine":
        v = operator_values(op)
        return O.make_human_params(O.SCENARIO_FREE, amp=v["amp"], freq=v["freq"],
                                   phase=v["phase"], t_ramp=v["ramp"])
    if op.name == "push":
        v = operator_values(op)
        return O.make_human_params(O.SCENARIO_CONTACT, q_push=v["q_push"], t_on=v["t_on"],
                                   t_off=v["t_off"], t_move=v["t_move"])
    if op.name == "moves":
        t, q = moves_knots(operator_values(op), duration)
        return O.make_table_human_params(t, q, smooth=True)
    t, q = read_operator_csv(op.path)
    return O.make_table_human_params(t, q, smooth=False)


def moves_peak_speed(op: OperatorSpec) -> float:
    """The ``moves`` reference's peak joint speed [rad/s]: 15/8 amp / move."""
    v = operator_values(op)
    return MOVES_PEAK_SPEED_FACTOR * max(abs(a) for a in v["amp"]) / v["move"]
