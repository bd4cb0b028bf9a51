"""Delay profiles: piecewise-linear forward/backward delays T1(t), T2(t) [s].

A profile is sampled at the *send* instant (docs/model.md section 12): a packet sent at ``s``
over the forward channel is due at ``s + T1(s)``. Between samples the delay is linear in
time; before the first and after the last sample it is held constant.

File format (``delay_profiles/*.csv``)::

    t_s,T1_s,T2_s
    0.00,0.600,0.650
    0.01,0.601,0.649
    ...

The header is exactly ``t_s,T1_s,T2_s``; ``t_s`` strictly increasing; delays finite and
``>= 0``. A single row is a constant profile. Blank lines and lines starting with ``#`` are
ignored. Any violation raises :class:`teleop_net.errors.InputError` naming the file, the
line and the field.

This module is the Python edge (loading, validation, generators, the ``name,k=v`` registry).
The loops look a delay up with the delay line's kernel,
:func:`teleop_net.kernels.delayline.base_delay_at` (and its cursor form in the lockstep loop).

``python -m teleop_net.model.profiles regenerate`` rewrites the shipped files
``delay_profiles/*.csv`` (repository) and ``teleop_net/data/*.csv`` (package data) from the
generator code below, and the ``delay_profiles/README.md`` statistics table.
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop_net.errors import InputError, read_text_file

HEADER = ("t_s", "T1_s", "T2_s")
HEADER_LINE = ",".join(HEADER)

REPO_PROFILES_DIR = Path(__file__).resolve().parents[2] / "delay_profiles"
PACKAGE_PROFILES_DIR = Path(__file__).resolve().parents[1] / "data"

DEFAULT_DT = 0.01  # [s] sampling period of the shipped/generated profiles
DEFAULT_DURATION = 60.0  # [s]
MAX_SAMPLES = 1_000_000  # generated samples (2.7 h at 10 ms): a larger spec is an error, not a hang


@dataclass(frozen=True, eq=False)
class Profile:
    """A validated delay profile.

    Attributes
    ----------
    t : ndarray of float64
        Sample times [s], strictly increasing.
    T1 : ndarray of float64
        Forward delay (master -> slave) at ``t`` [s], >= 0.
    T2 : ndarray of float64
        Backward delay (slave -> master) at ``t`` [s], >= 0.
    name : str
        Short name (file stem or generator spec).
    source : str
        Where it came from (file path, or ``generator:<spec>``).
    """

    t: np.ndarray
    T1: np.ndarray
    T2: np.ndarray
    name: str
    source: str

    @property
    def duration(self) -> float:
        """Time of the last sample [s]."""
        return float(self.t[-1])

    def T1_at(self, t):
        """Forward delay at time(s) ``t`` [s] (numpy, for Python-side use)."""
        return np.interp(t, self.t, self.T1)

    def T2_at(self, t):
        """Backward delay at time(s) ``t`` [s] (numpy, for Python-side use)."""
        return np.interp(t, self.t, self.T2)


def profile_arrays(profile: Profile):
    """``(t, T1, T2)`` as contiguous float64 arrays, ready for the kernels."""
    return (
        np.ascontiguousarray(profile.t, dtype=np.float64),
        np.ascontiguousarray(profile.T1, dtype=np.float64),
        np.ascontiguousarray(profile.T2, dtype=np.float64),
    )


# --------------------------------------------------------------------------- validation


def _check_arrays(t, T1, T2, where: str, lines=None) -> None:
    """Validate sample arrays; ``lines[i]`` is the file line of sample ``i`` if known."""

    def at(i):
        return f"{where}:{lines[i]}" if lines is not None else f"{where} (sample {i})"

    n = len(t)
    if n == 0:
        raise InputError(where, "rows", "no data rows after the header")
    for name, arr in (("t_s", t), ("T1_s", T1), ("T2_s", T2)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            i = int(bad[0])
            raise InputError(at(i), name, f"not a finite number ({float(arr[i])})")
    for name, arr in (("T1_s", T1), ("T2_s", T2)):
        bad = np.flatnonzero(arr < 0)
        if bad.size:
            i = int(bad[0])
            raise InputError(at(i), name, f"negative delay {float(arr[i]):g} s (delays must be >= 0)")
    if n > 1:
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            prev = at(i - 1).rsplit(":", 1)[-1] if lines is not None else f"sample {i - 1}"
            raise InputError(
                at(i), "t_s",
                f"time {float(t[i]):g} s is not after the previous time {float(t[i - 1]):g} s "
                f"(line {prev}); t_s must be strictly increasing",
            )


def make_profile(t, T1, T2, name: str, source: str) -> Profile:
    """Build a validated :class:`Profile` from arrays (raises InputError)."""
    t = np.array(t, dtype=np.float64).ravel()
    T1 = np.array(T1, dtype=np.float64).ravel()
    T2 = np.array(T2, dtype=np.float64).ravel()
    T1 = np.broadcast_to(T1, t.shape).copy() if T1.size == 1 else T1
    T2 = np.broadcast_to(T2, t.shape).copy() if T2.size == 1 else T2
    if not (t.shape == T1.shape == T2.shape):
        raise InputError(source, "arrays", f"t, T1, T2 lengths differ ({t.size}, {T1.size}, {T2.size})")
    _check_arrays(t, T1, T2, source)
    for a in (t, T1, T2):
        a.setflags(write=False)
    return Profile(t=t, T1=T1, T2=T2, name=name, source=source)


# --------------------------------------------------------------------------- file I/O


_PLAIN_ROWS = re.compile(r"(?:[^,\n]*,[^,\n]*,[^,\n]*\n)*[^,\n]*,[^,\n]*,[^,\n]*")


def _read_plain_csv(text: str):
    """The common case, without a Python loop over the rows: the exact header on line 1,
    then only rows of three fields, no blank or comment line. ``(arr (3, n), line of the
    first data row)``, or None for anything else (the line-by-line reader then parses it
    and names what is wrong). Fields are parsed by ``float``, as that reader does."""
    lines = text.splitlines()
    if len(lines) < 2 or [f.strip() for f in lines[0].split(",")] != list(HEADER):
        return None
    body = "\n".join(lines[1:])
    n = len(lines) - 1
    if _PLAIN_ROWS.fullmatch(body) is None:  # a line without exactly two commas
        return None
    fields = body.replace("\n", ",").split(",")
    try:
        vals = list(map(float, fields))
    except ValueError:  # (a comment or blank line fails here too)
        return None
    return np.array(vals, dtype=np.float64).reshape(n, 3).T, 2


def read_profile_csv(path) -> Profile:
    """Read and validate a profile CSV file (see the module docstring for the format)."""
    path = Path(path)
    where = str(path)
    text = read_text_file(path)

    fast = _read_plain_csv(text)
    if fast is not None:
        arr, first_line = fast
        lines = range(first_line, first_line + arr.shape[1])
        _check_arrays(arr[0], arr[1], arr[2], where, lines)
        t, T1, T2 = (np.ascontiguousarray(arr[k]) for k in range(3))
        for a in (t, T1, T2):
            a.setflags(write=False)
        return Profile(t=t, T1=T1, T2=T2, name=path.stem, source=where)

    rows = []  # (line_no, fields)
    for no, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        rows.append((no, [f.strip() for f in s.split(",")]))
    if not rows:
        raise InputError(where, "header", f"empty file; expected the header '{HEADER_LINE}'")

    hno, header = rows[0]
    hwhere = f"{where}:{hno}"
    for col in HEADER:
        if col not in header:
            raise InputError(hwhere, col, f"missing column; the header must be exactly '{HEADER_LINE}'")
    for col in header:
        if col not in HEADER:
            raise InputError(hwhere, col or "(empty)", f"unexpected column; the header must be exactly '{HEADER_LINE}'")
    if tuple(header) != HEADER:
        raise InputError(hwhere, "header", f"columns {','.join(header)!r} must be exactly '{HEADER_LINE}' in this order")

    data = rows[1:]
    if not data:
        raise InputError(where, "rows", "no data rows after the header (one row makes a constant profile)")
    n = len(data)
    arr = np.empty((3, n))
    lines = []
    for i, (no, fields) in enumerate(data):
        lines.append(no)
        if len(fields) != 3:
            raise InputError(f"{where}:{no}", "row", f"expected 3 comma-separated fields ({HEADER_LINE}), got {len(fields)}")
        for j, (col, f) in enumerate(zip(HEADER, fields)):
            try:
                arr[j, i] = float(f)
            except ValueError:
                raise InputError(f"{where}:{no}", col, f"not a number: {f!r}") from None
    _check_arrays(arr[0], arr[1], arr[2], where, lines)
    t, T1, T2 = (np.ascontiguousarray(arr[k]) for k in range(3))
    for a in (t, T1, T2):
        a.setflags(write=False)
    return Profile(t=t, T1=T1, T2=T2, name=path.stem, source=where)


def _fmt(x: float) -> str:
    s = f"{x:.9f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def profile_csv_text(profile: Profile) -> str:
    """The CSV text :func:`write_profile` writes (deterministic, '\\n' line ends)."""
    out = [HEADER_LINE]
    for a, b, c in zip(profile.t, profile.T1, profile.T2):
        out.append(f"{_fmt(a)},{_fmt(b)},{_fmt(c)}")
    return "\n".join(out) + "\n"


def write_profile(profile: Profile, path) -> Path:
    """Write ``profile`` as a CSV file (values to 1e-9 s); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(profile_csv_text(profile), encoding="utf-8")
    return path


def shipped_names() -> list[str]:
    """Names of the shipped profiles (repository copy if present, else package data)."""
    d = REPO_PROFILES_DIR if REPO_PROFILES_DIR.is_dir() else PACKAGE_PROFILES_DIR
    names = {p.stem for p in d.glob("*.csv")} | {p.stem for p in PACKAGE_PROFILES_DIR.glob("*.csv")}
    return sorted(names)


def load_profile(path_or_name) -> Profile:
    """Load a profile from a CSV path or a shipped name (``"slow_varying"``).

    A shipped name resolves to ``delay_profiles/<name>.csv`` in the repository, else to the
    package data copy ``teleop_net/data/<name>.csv`` (an installed package).
    """
    if isinstance(path_or_name, Profile):
        return path_or_name
    s = str(path_or_name)
    p = Path(s)
    looks_like_path = p.suffix.lower() == ".csv" or "/" in s or "\\" in s or p.exists()
    if looks_like_path:
        return read_profile_csv(p)
    for d in (REPO_PROFILES_DIR, PACKAGE_PROFILES_DIR):
        f = d / f"{s}.csv"
        if f.is_file():
            prof = read_profile_csv(f)
            return Profile(prof.t, prof.T1, prof.T2, name=s, source=str(f))
    raise InputError(
        s, "profile",
        f"no such file and not a shipped profile; shipped: {', '.join(shipped_names()) or '(none)'}",
    )


# --------------------------------------------------------------------------- generators


def _grid(duration: float, dt: float) -> np.ndarray:
    if not (duration > 0 and math.isfinite(duration)):
        raise InputError("generator", "duration", f"must be a positive number of seconds, got {duration!r}")
    if not (dt > 0 and math.isfinite(dt)):
        raise InputError("generator", "dt", f"must be a positive number of seconds, got {dt!r}")
    if not duration / dt <= MAX_SAMPLES:
        raise InputError("generator", "dt", f"duration / dt = {duration / dt:.3g} samples; at most {MAX_SAMPLES}")
    n = int(round(duration / dt))
    return np.round(np.arange(n + 1) * dt, 9)


def constant(T1: float = 0.2, T2: float | None = None, duration: float = DEFAULT_DURATION) -> Profile:
    """Constant delays ``T1``, ``T2`` [s] (``T2`` defaults to ``T1``) over ``duration`` [s]."""
    T2 = T1 if T2 is None else T2
    spec = f"constant,T1={T1:g},T2={T2:g},duration={duration:g}"
    return make_profile([0.0, float(duration)], [T1, T1], [T2, T2], name=spec, source=f"generator:{spec}")


def sine(mean1: float = 0.6, amp1: float = 0.1, mean2: float | None = None, amp2: float | None = None,
         freq: float = 0.1, duration: float = DEFAULT_DURATION, dt: float = DEFAULT_DT,
         phase2: float = math.pi / 2) -> Profile:
    """``T1 = mean1 + amp1 sin(2 pi freq t)``, ``T2 = mean2 + amp2 sin(2 pi freq t + phase2)``.

    Peak rate ``|dT/dt| = 2 pi freq amp``. ``mean2``/``amp2`` default to ``mean1``/``amp1``.
    """
    mean2 = mean1 if mean2 is None else mean2
    amp2 = amp1 if amp2 is None else amp2
    spec = f"sine,mean1={mean1:g},amp1={amp1:g},mean2={mean2:g},amp2={amp2:g},freq={freq:g},duration={duration:g}"
    for k, m, a in (("amp1", mean1, amp1), ("amp2", mean2, amp2)):
        if abs(a) > m:
            raise InputError(spec, k, f"|amplitude| {a:g} exceeds the mean {m:g}: the delay would go negative")
    t = _grid(duration, dt)
    w = 2 * math.pi * freq
    T1 = np.round(mean1 + amp1 * np.sin(w * t), 9)
    T2 = np.round(mean2 + amp2 * np.sin(w * t + phase2), 9)
    return make_profile(t, T1, T2, name=spec, source=f"generator:{spec}")


def _bounded_walk(rng: np.random.Generator, n: int, dt: float, lo: float, hi: float,
                  max_rate: float, corr_time: float) -> np.ndarray:
    """A bounded-rate walk: the rate is a clipped Ornstein-Uhlenbeck process.

    ``|x[k+1] - x[k]| <= max_rate * dt`` and ``lo <= x <= hi`` hold by construction (the
    position is clamped at the bounds, which only shortens a step, and the rate reflects).
    """
    x = np.empty(n)
    x[0] = 0.5 * (lo + hi)
    if hi <= lo:
        x[:] = x[0]
        return x
    v = 0.0
    phi = math.exp(-dt / corr_time)
    sd = max_rate * math.sqrt(1.0 - phi * phi)  # stationary std of the rate ~= max_rate
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    for k in range(1, n):
        pull = -0.5 * max_rate * (x[k - 1] - centre) / half  # weak pull to the centre
        v = phi * v + (1 - phi) * pull + sd * rng.standard_normal()
        v = min(max(v, -max_rate), max_rate)
        xn = x[k - 1] + v * dt
        if xn > hi:
            xn, v = hi, -abs(v)
        elif xn < lo:
            xn, v = lo, abs(v)
        x[k] = xn
    return x


def random_walk(mean: float = 0.6, spread: float = 0.1, max_rate: float = 0.1,
                duration: float = DEFAULT_DURATION, seed: int = 0, dt: float = DEFAULT_DT,
                mean2: float | None = None, spread2: float | None = None,
                corr_time: float = 1.0) -> Profile:
    """Bounded-rate random walks for T1 and T2 (independent streams of one seed).

    ``mean - spread <= T <= mean + spread`` and ``|dT/dt| <= max_rate`` between samples.
    ``corr_time`` [s] is the correlation time of the rate (larger: smoother).
    """
    mean2 = mean if mean2 is None else mean2
    spread2 = spread if spread2 is None else spread2
    spec = (f"random_walk,mean={mean:g},spread={spread:g},max_rate={max_rate:g},"
            f"duration={duration:g},seed={int(seed)},dt={dt:g}")
    if mean2 != mean or spread2 != spread:
        spec += f",mean2={mean2:g},spread2={spread2:g}"
    for k, m, s in (("spread", mean, spread), ("spread2", mean2, spread2)):
        if s < 0 or s > m:
            raise InputError(spec, k, f"must be in [0, mean] so the delay stays >= 0, got {s:g} (mean {m:g})")
    if int(seed) < 0:
        raise InputError(spec, "seed", f"must be >= 0, got {int(seed)}")
    if not max_rate > 0:
        raise InputError(spec, "max_rate", f"must be > 0, got {max_rate:g}")
    if not corr_time > 0:
        raise InputError(spec, "corr_time", f"must be > 0, got {corr_time:g}")
    t = _grid(duration, dt)
    r1, r2 = (np.random.default_rng([int(seed), k]) for k in (1, 2))
    # rounding to 1e-9 s may move a sample by 5e-10: keep the rate bound with a tiny margin
    mr = max_rate * (1 - 1e-6) - 2e-9 / dt
    T1 = np.round(_bounded_walk(r1, t.size, dt, mean - spread, mean + spread, mr, corr_time), 9)
    T2 = np.round(_bounded_walk(r2, t.size, dt, mean2 - spread2, mean2 + spread2, mr, corr_time), 9)
    return make_profile(t, T1, T2, name=spec, source=f"generator:{spec}")


def steps(T1=(0.2, 0.6), T2=None, hold: float = 10.0, ramp: float = 0.001,
          duration: float = DEFAULT_DURATION) -> Profile:
    """Piecewise-constant levels cycled every ``hold`` [s], joined by linear ramps of ``ramp`` [s].

    ``T1``/``T2`` are sequences of levels [s] (``T2`` defaults to ``T1``); a ramp of 1 ms
    from 0.6 s to 0.2 s is a fall at rate -400, i.e. a strong T' < -1 event.
    """
    T1 = [float(x) for x in np.atleast_1d(T1)]
    T2 = list(T1) if T2 is None else [float(x) for x in np.atleast_1d(T2)]
    lv = lambda xs: ":".join(f"{x:g}" for x in xs)  # noqa: E731
    spec = f"steps,T1={lv(T1)},T2={lv(T2)},hold={hold:g},ramp={ramp:g},duration={duration:g}"
    if not (hold > 0 and ramp > 0 and ramp < hold):
        raise InputError(spec, "ramp", f"need 0 < ramp < hold, got ramp={ramp:g}, hold={hold:g}")
    if not duration / hold <= MAX_SAMPLES // 2:  # also catches a nan/inf duration
        raise InputError(spec, "hold", f"duration / hold = {duration / hold:.3g} steps; at most {MAX_SAMPLES // 2}")
    t, a, b = [0.0], [T1[0]], [T2[0]]
    k = 0
    while True:
        end = (k + 1) * hold
        if end >= duration:
            break
        k += 1
        t += [end, end + ramp]
        a += [T1[(k - 1) % len(T1)], T1[k % len(T1)]]
        b += [T2[(k - 1) % len(T2)], T2[k % len(T2)]]
    if t[-1] < duration:
        t.append(float(duration))
        a.append(a[-1])
        b.append(b[-1])
    return make_profile(np.round(t, 9), a, b, name=spec, source=f"generator:{spec}")


# --------------------------------------------------------------------------- registry

def _levels(s: str):
    return tuple(float(x) for x in s.split(":"))


#: generator name -> (function, {parameter: converter})
GENERATORS = {
    "constant": (constant, {"T1": float, "T2": float, "duration": float}),
    "sine": (sine, {"mean1": float, "amp1": float, "mean2": float, "amp2": float, "freq": float,
                    "duration": float, "dt": float, "phase2": float,
                    "mean": float, "amp": float}),
    "random_walk": (random_walk, {"mean": float, "spread": float, "max_rate": float, "duration": float,
                                  "seed": int, "dt": float, "mean2": float, "spread2": float,
                                  "corr_time": float}),
    "steps": (steps, {"T1": _levels, "T2": _levels, "hold": float, "ramp": float, "duration": float}),
}


def profile_from_spec(spec) -> Profile:
    """A profile from a ``name,k=v`` generator spec, a shipped name or a CSV path.

    Examples: ``"sine,mean=0.6,amp=0.1,freq=0.2"``, ``"random_walk,mean=2,spread=1,max_rate=1.5,seed=3"``,
    ``"steps,T1=0.2:0.8,hold=5"``, ``"constant,T1=0.5,T2=0.7"``, ``"slow_varying"``,
    ``"path/to/file.csv"``. For ``sine``, ``mean``/``amp`` set both directions.
    """
    if isinstance(spec, Profile):
        return spec
    spec = str(spec).strip()
    head, _, rest = spec.partition(",")
    head = head.strip()
    if head not in GENERATORS:
        if rest and not Path(spec).exists() and "=" in rest:
            raise InputError(spec, head or "(empty)",
                             f"unknown profile generator; known: {', '.join(GENERATORS)}")
        return load_profile(spec)
    fn, params = GENERATORS[head]
    kw = {}
    for item in (x.strip() for x in rest.split(",")) if rest else ():
        if not item:
            continue
        k, eq, v = item.partition("=")
        k, v = k.strip(), v.strip()
        if not eq:
            raise InputError(spec, item, "expected key=value")
        if k not in params:
            raise InputError(spec, k, f"unknown parameter of generator '{head}'; known: {', '.join(params)}")
        if k in kw:
            raise InputError(spec, k, "given twice")
        try:
            kw[k] = params[k](v)
        except ValueError:
            raise InputError(spec, k, f"not a valid {params[k].__name__.lstrip('_')} value: {v!r}") from None
        if isinstance(kw[k], float) and not math.isfinite(kw[k]):
            raise InputError(spec, k, f"not a finite number: {v!r}")
    if head == "sine":
        if "mean" in kw:
            m = kw.pop("mean")
            kw.setdefault("mean1", m)
            kw.setdefault("mean2", m)
        if "amp" in kw:
            a = kw.pop("amp")
            kw.setdefault("amp1", a)
            kw.setdefault("amp2", a)
    prof = fn(**kw)
    return Profile(prof.t, prof.T1, prof.T2, name=spec, source=f"generator:{spec}")


# --------------------------------------------------------------------------- shipped files


def _slow_varying() -> Profile:
    p = random_walk(mean=0.6, spread=0.1, max_rate=0.1, duration=60.0, seed=20170301, dt=0.01,
                    mean2=0.62, spread2=0.08, corr_time=2.0)
    return Profile(p.t, p.T1, p.T2, "slow_varying", p.source)


def _sharp_varying() -> Profile:
    # rate saturates at +-1.5 often: stretches with dT/dt < -1 (the delay falls faster than
    # real time, so later packets are due before earlier ones).
    p = random_walk(mean=2.0, spread=1.0, max_rate=1.5, duration=60.0, seed=20170302, dt=0.01,
                    mean2=2.1, spread2=0.9, corr_time=0.5)
    return Profile(p.t, p.T1, p.T2, "sharp_varying", p.source)


def _named(p: Profile, name: str) -> Profile:
    return Profile(p.t, p.T1, p.T2, name, p.source)


#: shipped name -> (builder, one-line description for the README)
SHIPPED = {
    "slow_varying": (_slow_varying,
                     "bounded-rate random walk, T1 0.6 s +- 0.1 s, T2 0.62 s +- 0.08 s, |dT/dt| <= 0.1, 60 s"),
    "sharp_varying": (_sharp_varying,
                      "bounded-rate random walk, T1 2.0 s +- 1.0 s, T2 2.1 s +- 0.9 s, |dT/dt| <= 1.5 "
                      "(stretches with dT/dt < -1: later packets due first), 60 s"),
    "constant_200ms": (lambda: _named(constant(0.2, 0.2, 60.0), "constant_200ms"), "T1 = T2 = 0.2 s, 60 s"),
    "constant_600ms": (lambda: _named(constant(0.6, 0.6, 60.0), "constant_600ms"), "T1 = T2 = 0.6 s, 60 s"),
    "constant_asym": (lambda: _named(constant(0.5, 0.7, 60.0), "constant_asym"), "T1 = 0.5 s, T2 = 0.7 s, 60 s"),
}


def profile_stats(p: Profile) -> dict:
    """Summary numbers: mean/min/max [s] and max |dT/dt| and min dT/dt [-] per direction."""
    out = {"duration_s": float(p.t[-1] - p.t[0]), "n": int(p.t.size)}
    for k, d in (("T1", p.T1), ("T2", p.T2)):
        if p.t.size > 1:
            rate = np.diff(d) / np.diff(p.t)
            # time-weighted mean of the piecewise-linear curve
            mean = float(np.sum(0.5 * (d[1:] + d[:-1]) * np.diff(p.t)) / (p.t[-1] - p.t[0]))
        else:
            rate = np.zeros(1)
            mean = float(d[0])
        out[f"{k}_mean_s"] = mean
        out[f"{k}_min_s"] = float(d.min())
        out[f"{k}_max_s"] = float(d.max())
        out[f"{k}_max_abs_rate"] = float(np.abs(rate).max())
        out[f"{k}_min_rate"] = float(rate.min())
        out[f"{k}_time_rate_below_-1_s"] = float(np.sum(np.diff(p.t)[rate < -1])) if p.t.size > 1 else 0.0
    return out


README_HEAD = """# Delay profiles

Piecewise-linear forward (master -> slave) delay `T1(t)` and backward (slave -> master) delay
`T2(t)`, in seconds, sampled at the send instant (docs/model.md section 12). Format: header
exactly `t_s,T1_s,T2_s`, strictly increasing `t_s`, finite delays `>= 0`, held constant
beyond the ends; one row is a constant profile. Use them by name (`--profile slow_varying`)
or by path; a generator spec works too (`--profile "sine,mean=0.6,amp=0.1,freq=0.2"`,
`random_walk,...`, `steps,T1=0.2:0.8,hold=5`, `constant,T1=0.5,T2=0.7`).

These files are generated, deterministically, by `teleop_net/model/profiles.py`
(`python -m teleop_net.model.profiles regenerate`), which writes both this folder and the package
data copy `teleop_net/data/` (a test checks the two are identical). The varying ones are
bounded-rate random walks sampled every 10 ms: the rate is a clipped Ornstein-Uhlenbeck
process (|dT/dt| <= max_rate by construction), the position is clamped to mean +- spread.

| name | description |
|---|---|
"""


def readme_text() -> str:
    lines = [README_HEAD]
    for name, (_, desc) in SHIPPED.items():
        lines.append(f"| `{name}` | {desc} |\n")
    lines.append("\n## Statistics (of the generated samples)\n\n")
    lines.append("| name | T1 mean / min / max [s] | T1 max abs rate, min rate | "
                 "T2 mean / min / max [s] | T2 max abs rate, min rate | time with dT/dt < -1 (T1, T2) [s] |\n")
    lines.append("|---|---|---|---|---|---|\n")
    for name, (build, _) in SHIPPED.items():
        s = profile_stats(build())
        lines.append(
            f"| `{name}` | {s['T1_mean_s']:.3f} / {s['T1_min_s']:.3f} / {s['T1_max_s']:.3f} | "
            f"{s['T1_max_abs_rate']:.3f}, {s['T1_min_rate']:.3f} | "
            f"{s['T2_mean_s']:.3f} / {s['T2_min_s']:.3f} / {s['T2_max_s']:.3f} | "
            f"{s['T2_max_abs_rate']:.3f}, {s['T2_min_rate']:.3f} | "
            f"{s['T1_time_rate_below_-1_s']:.2f}, {s['T2_time_rate_below_-1_s']:.2f} |\n"
        )
    return "".join(lines)


def regenerate(repo_dir: Path = REPO_PROFILES_DIR, package_dir: Path = PACKAGE_PROFILES_DIR,
               check: bool = False) -> list[str]:
    """Write (or with ``check``, compare) every shipped profile in both places.

    Returns the list of files that were (or, with ``check``, would be) changed.
    """
    changed = []
    targets = []
    for name, (build, _) in SHIPPED.items():
        text = profile_csv_text(build())
        targets += [(repo_dir / f"{name}.csv", text), (package_dir / f"{name}.csv", text)]
    targets.append((repo_dir / "README.md", readme_text()))
    for path, text in targets:
        old = path.read_text(encoding="utf-8") if path.is_file() else None
        if old != text:
            changed.append(str(path))
            if not check:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text, encoding="utf-8")
    return changed


def main(argv=None) -> int:
    """``python -m teleop_net.model.profiles regenerate [--check] | list | show NAME_OR_SPEC``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    cmd = argv[0] if argv else "list"
    try:
        if cmd == "regenerate":
            check = "--check" in argv[1:]
            changed = regenerate(check=check)
            for c in changed:
                print(("would change " if check else "wrote ") + c)
            return 1 if (check and changed) else 0
        if cmd == "list":
            for n in shipped_names():
                print(n)
            return 0
        if cmd == "show" and len(argv) > 1:
            p = profile_from_spec(argv[1])
            for k, v in profile_stats(p).items():
                print(f"{k}: {v:.6g}")
            return 0
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(main.__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
