"""netem-style link specs: the words users type, parsed into :class:`NetemSpec`.

Grammar (``tc qdisc ... netem`` words, see ``man tc-netem``; keywords in any order, each once)::

    delay TIME [JITTER [CORR%]]      base delay, jitter, jitter correlation
    jitter JITTER [CORR%]            (extension) jitter without a fixed delay, e.g. with a profile
    distribution uniform|normal|pareto|paretonormal      (needs jitter)
    loss [random] P% [CORR%]         random loss ('drop' is a synonym of 'loss')
    loss gemodel P% [R% [1-H% [1-K%]]]   Gilbert-Elliott (defaults R=100%, 1-H=100%, 1-K=0%)
    duplicate P% [CORR%]
    reorder P% [CORR%] [gap N]       send P% of packets at once (needs a delay or a profile)
    gap N
    corrupt P% [CORR%]
    rate RATE                        bit kbit mbit gbit tbit (x1000), kibit mibit gibit (x1024),
                                     bps kbps mbps gbps (bytes/s); a bare number is bit/s
    limit N                          packets; 0 (default) = the delay line's capacity
    profile NAME_OR_PATH             (extension) delay replay: T(t) from a delay profile
    order fifo|reorder               (extension) the order policy (default fifo)
    seed N                           (extension) the RNG seed

TIME takes a unit: ``ns us ms s`` (also ``usec msec sec``/``secs``...); a bare number is an
error (tc reads it as microseconds, a classic surprise). A percentage is ``N%`` or a bare
number (percent, as tc). With a profile, the base delay is ``delay + T(t)``.

Differences from netem: ``limit`` defaults to 0 = capacity (netem: 1000 packets); ``loss
state`` (4-state Markov), ``ecn``, ``slot`` and rate's packet-overhead arguments are not
supported (a clear error, not silence).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from teleop_net.errors import InputError
from teleop_net.kernels import delayline as _dl
from teleop_net.limits import MAX_NETEM_TIME_S as MAX_TIME_S

DISTRIBUTIONS = _dl.DIST_NAMES
ORDERS = _dl.ORDER_NAMES
LOSS_MODELS = ("none", "random", "gemodel")

_TIME_UNITS = {
    "ns": 1e9, "nsec": 1e9, "nsecs": 1e9,
    "us": 1e6, "usec": 1e6, "usecs": 1e6,
    "ms": 1e3, "msec": 1e3, "msecs": 1e3,
    "s": 1.0, "sec": 1.0, "secs": 1.0,
}
# divisor to get bytes/s from the number
_RATE_UNITS = {
    "bit": 8.0, "kbit": 8.0 / 1e3, "mbit": 8.0 / 1e6, "gbit": 8.0 / 1e9, "tbit": 8.0 / 1e12,
    "kibit": 8.0 / 1024, "mibit": 8.0 / 1024**2, "gibit": 8.0 / 1024**3, "tibit": 8.0 / 1024**4,
    "bps": 1.0, "kbps": 1e-3, "mbps": 1e-6, "gbps": 1e-9, "tbps": 1e-12,
    "kibps": 1.0 / 1024, "mibps": 1.0 / 1024**2, "gibps": 1.0 / 1024**3,
    "": 8.0,
}
_NUM = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)([A-Za-z%]*)$")

KEYWORDS = ("delay", "jitter", "distribution", "loss", "drop", "duplicate", "reorder", "gap", "corrupt",
            "rate", "limit", "profile", "order", "seed")


@dataclass(frozen=True)
class NetemSpec:
    """A parsed link spec (SI units: seconds, probabilities in [0, 1], bytes/s).

    Build with :func:`parse_netem`; ``describe()`` gives the
    canonical string, ``to_params()`` the kernel's ``NM_*`` array.
    """

    delay_s: float = 0.0
    jitter_s: float = 0.0
    jitter_corr: float = 0.0
    distribution: str = "uniform"
    loss_model: str = "none"
    loss_p: float = 0.0
    loss_corr: float = 0.0
    ge_p: float = 0.0
    ge_r: float = 1.0
    ge_1h: float = 1.0
    ge_1k: float = 0.0
    duplicate_p: float = 0.0
    duplicate_corr: float = 0.0
    reorder_p: float = 0.0
    reorder_corr: float = 0.0
    reorder_gap: int = 0
    corrupt_p: float = 0.0
    corrupt_corr: float = 0.0
    rate_Bps: float = 0.0
    limit: int = 0
    profile: str | None = None
    order: str = "fifo"
    seed: int | None = None

    def __post_init__(self):
        # Snap every number to what its canonical word parses back to (<= 1-2 ulp), so that
        # parse_netem(x.describe()) == x holds for any spec, not only parsed ones.
        for name, fmt, parse in _CANON:
            v = float(getattr(self, name))
            for _ in range(4):
                if v == 0.0:
                    break
                w = parse(fmt(v))
                if w == v:
                    break
                v = w
            object.__setattr__(self, name, v)
        for name, allowed in (("distribution", DISTRIBUTIONS), ("order", ORDERS), ("loss_model", LOSS_MODELS)):
            if getattr(self, name) not in allowed:
                raise InputError("NetemSpec", name, f"must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        # fields without effect given the others take their defaults (one spec, one canonical form)
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        if self.loss_model != "gemodel":
            for k, v in (("ge_p", 0.0), ("ge_r", 1.0), ("ge_1h", 1.0), ("ge_1k", 0.0)):
                put(k, v)
        if self.loss_model != "random":
            put("loss_p", 0.0)
            put("loss_corr", 0.0)
        if self.jitter_s == 0.0:
            put("jitter_corr", 0.0)
            put("distribution", "uniform")
        put("reorder_gap", int(self.reorder_gap) if self.reorder_p > 0 and self.reorder_gap > 0
            else (1 if self.reorder_p > 0 else 0))
        put("limit", int(self.limit))
        if self.seed is not None:
            put("seed", int(self.seed))

    def to_params(self) -> np.ndarray:
        """The ``float64[NM_SIZE]`` array for :mod:`teleop_net.kernels.delayline`."""
        ge = self.loss_model == "gemodel"
        return _dl.make_netem_params(
            delay=self.delay_s, jitter=self.jitter_s, jitter_corr=self.jitter_corr, dist=self.distribution,
            loss=self.loss_p if self.loss_model == "random" else 0.0, loss_corr=self.loss_corr,
            gemodel=ge, ge_p=self.ge_p if ge else 0.0, ge_r=self.ge_r, ge_1h=self.ge_1h, ge_1k=self.ge_1k,
            dup=self.duplicate_p, dup_corr=self.duplicate_corr, reorder=self.reorder_p,
            reorder_corr=self.reorder_corr, reorder_gap=self.reorder_gap, corrupt=self.corrupt_p,
            corrupt_corr=self.corrupt_corr, rate_Bps=self.rate_Bps, limit=self.limit, order=self.order,
        )

    def load_profile(self):
        """The delay profile (:class:`teleop_net.model.profiles.Profile`) or None."""
        if self.profile is None:
            return None
        from teleop_net.model.profiles import profile_from_spec
        return profile_from_spec(self.profile)

    def describe(self) -> str:
        """Canonical spec string; ``parse_netem(s.describe()) == s``."""
        w = []
        if self.delay_s or self.jitter_s:
            if self.delay_s or self.profile is None:
                w += ["delay", fmt_time(self.delay_s)]
                if self.jitter_s:
                    w.append(fmt_time(self.jitter_s))
                    if self.jitter_corr:
                        w.append(fmt_percent(self.jitter_corr))
            else:
                w += ["jitter", fmt_time(self.jitter_s)]
                if self.jitter_corr:
                    w.append(fmt_percent(self.jitter_corr))
        if self.distribution != "uniform":
            w += ["distribution", self.distribution]
        if self.loss_model == "random":
            w += ["loss", "random", fmt_percent(self.loss_p)]
            if self.loss_corr:
                w.append(fmt_percent(self.loss_corr))
        elif self.loss_model == "gemodel":
            w += ["loss", "gemodel", fmt_percent(self.ge_p), fmt_percent(self.ge_r),
                  fmt_percent(self.ge_1h), fmt_percent(self.ge_1k)]
        if self.duplicate_p or self.duplicate_corr:
            w += ["duplicate", fmt_percent(self.duplicate_p)]
            if self.duplicate_corr:
                w.append(fmt_percent(self.duplicate_corr))
        if self.reorder_p or self.reorder_corr:
            w += ["reorder", fmt_percent(self.reorder_p)]
            if self.reorder_corr:
                w.append(fmt_percent(self.reorder_corr))
        if self.reorder_gap != (1 if self.reorder_p > 0 else 0):
            w += ["gap", str(self.reorder_gap)]
        if self.corrupt_p or self.corrupt_corr:
            w += ["corrupt", fmt_percent(self.corrupt_p)]
            if self.corrupt_corr:
                w.append(fmt_percent(self.corrupt_corr))
        if self.rate_Bps:
            w += ["rate", fmt_rate(self.rate_Bps)]
        if self.limit:
            w += ["limit", str(self.limit)]
        if self.profile is not None:
            w += ["profile", self.profile]
        if self.order != "fifo":
            w += ["order", self.order]
        if self.seed is not None:
            w += ["seed", str(self.seed)]
        return " ".join(w)

    def __str__(self) -> str:
        return self.describe()


# --------------------------------------------------------------------------- formatting
def _shortest(value: float, scale: float, parse) -> str | None:
    """Shortest decimal ``s`` with ``parse(s) == value`` for the number ``value * scale``."""
    x = value * scale
    cands = [repr(x)] + [f"{x:.{k}g}" for k in range(1, 18)]
    y = x
    for _ in range(3):
        y = math.nextafter(y, math.inf)
        cands.append(repr(y))
    y = x
    for _ in range(3):
        y = math.nextafter(y, -math.inf)
        cands.append(repr(y))
    ok = []
    for c in cands:
        if c.endswith(".0"):
            c = c[:-2]
        if parse(c) == value:
            ok.append(c)
    if not ok:
        return None
    return min(ok, key=lambda c: ("e" in c.lower(), len(c)))


def fmt_time(t: float) -> str:
    """Seconds -> the shortest exact netem time word (``600ms``, ``1.5s``, ``250us``)."""
    if t == 0:
        return "0ms"
    best, score = None, None
    for unit in ("ms", "s", "us", "ns"):
        k = _TIME_UNITS[unit]
        s = _shortest(t, k, lambda c, k=k: float(c) / k)
        if s is None:
            continue
        sc = ("e" in s.lower(), len(s) + len(unit) - (1 if unit == "ms" else 0))
        if score is None or sc < score:
            best, score = s + unit, sc
    return best if best is not None else repr(float(t)) + "s"


def fmt_percent(p: float) -> str:
    """Probability -> ``N%`` (exact: ``parse_percent(fmt_percent(p)) == p`` when representable)."""
    if p == 0:
        return "0%"
    s = _shortest(p, 100.0, lambda c: float(c) / 100.0)
    return (s if s is not None else repr(p * 100.0)) + "%"


def fmt_rate(bps: float) -> str:
    """Bytes/s -> the shortest exact tc rate word (``1mbit``, ``125kbps``)."""
    best, score = None, None
    for unit in ("gbit", "mbit", "kbit", "bit", "gbps", "mbps", "kbps", "bps"):
        k = _RATE_UNITS[unit]
        s = _shortest(bps, k, lambda c, k=k: float(c) / k)
        if s is None:
            continue
        sc = ("e" in s.lower(), len(s) + len(unit))
        if score is None or sc < score:
            best, score = s + unit, sc
    return best if best is not None else repr(float(bps)) + "bps"


_TIME_FIELDS = ("delay_s", "jitter_s")
_PCT_FIELDS = ("jitter_corr", "loss_p", "loss_corr", "ge_p", "ge_r", "ge_1h", "ge_1k", "duplicate_p",
               "duplicate_corr", "reorder_p", "reorder_corr", "corrupt_p", "corrupt_corr")


def _canon():
    return ([(f, fmt_time, parse_time) for f in _TIME_FIELDS] + [(f, fmt_percent, parse_percent) for f in _PCT_FIELDS]
            + [("rate_Bps", fmt_rate, parse_rate)])


# --------------------------------------------------------------------------- token parsing
def _split_num(tok: str):
    m = _NUM.match(tok)
    if not m:
        return None, None
    return float(m.group(1)), m.group(2).lower()


def parse_time(tok: str, where: str = "netem spec", what: str | None = None) -> float:
    """``"600ms"`` -> 0.6 [s]. Units: ns, us, ms, s (and usec, msec, sec, secs)."""
    what = what or f"'{tok}'"
    x, unit = _split_num(tok)
    if x is None:
        raise InputError(where, what, "not a time (expected a number with a unit: us, ms, s)")
    if unit == "":
        raise InputError(where, what, "a time needs a unit (us, ms, s); tc would read a bare number as microseconds")
    if unit not in _TIME_UNITS:
        raise InputError(where, what, f"unknown time unit {unit!r} (expected ns, us, ms, s)")
    if x < 0 or not math.isfinite(x):
        raise InputError(where, what, "a time must be finite and >= 0")
    t = x / _TIME_UNITS[unit]
    if t > MAX_TIME_S:
        raise InputError(where, what, f"a time must be at most {MAX_TIME_S:g} s (1 h: a delay line "
                                      "holds every packet sent during its delay; limits.MAX_NETEM_TIME_S)")
    return t


def parse_percent(tok: str, where: str = "netem spec", what: str | None = None) -> float:
    """``"1%"`` or ``"1"`` -> 0.01 (tc reads a bare number as percent)."""
    what = what or f"'{tok}'"
    x, unit = _split_num(tok)
    if x is None or unit not in ("%", ""):
        raise InputError(where, what, "not a percentage (expected e.g. 1% or 0.1%)")
    if not (0.0 <= x <= 100.0):
        raise InputError(where, what, "a percentage must be within 0%..100%")
    return x / 100.0


def parse_rate(tok: str, where: str = "netem spec", what: str | None = None) -> float:
    """``"1mbit"`` -> 125000.0 [bytes/s]; ``bit`` units are bits/s (x1000 SI), ``bps`` bytes/s."""
    what = what or f"'{tok}'"
    x, unit = _split_num(tok)
    if x is None:
        raise InputError(where, what, "not a rate (expected e.g. 1mbit, 100kbit, 10mbps)")
    if unit not in _RATE_UNITS:
        raise InputError(where, what, f"unknown rate unit {unit!r} (bit, kbit, mbit, gbit, bps, kbps, mbps, ...)")
    if not (x > 0 and 0 < x / _RATE_UNITS[unit] < math.inf):  # no overflow, no underflow to 0
        raise InputError(where, what, "a rate must be finite and > 0")
    return x / _RATE_UNITS[unit]


def _parse_int(tok: str, where: str, what: str, lo: int = 0) -> int:
    try:
        v = int(tok)
    except ValueError:
        raise InputError(where, what, "not an integer") from None
    if v < lo:
        raise InputError(where, what, f"must be >= {lo}")
    return v


def _is_number(tok: str) -> bool:
    return bool(tok) and (tok[0].isdigit() or tok[0] in ".+-")


def parse_netem(spec: str, where: str = "netem spec") -> NetemSpec:
    """Parse a netem-style spec string (see the module docstring) into a :class:`NetemSpec`.

    Raises :class:`~teleop_net.errors.InputError` naming the spec, the offending token and why.
    """
    toks = str(spec).split()
    return _parse_tokens(toks, f"{where} {str(spec)!r}")


def _parse_tokens(toks: list[str], where: str) -> NetemSpec:
    kw: dict = {}
    seen: set[str] = set()
    i = 0
    n = len(toks)

    def tokname(j):
        return f"token {j + 1} '{toks[j]}'"

    def take_opt(kind):
        """Consume the next token if it is a number; return the parsed value or None."""
        nonlocal i
        if i < n and _is_number(toks[i]):
            tok, what = toks[i], tokname(i)
            i += 1
            return kind(tok, where, what)
        return None

    def need(kind, what_for):
        nonlocal i
        if i >= n:
            raise InputError(where, toks[i - 1], f"expects {what_for} after it")
        tok, what = toks[i], tokname(i)
        i += 1
        return kind(tok, where, what)

    while i < n:
        word = toks[i].lower()
        wi = i
        i += 1
        key = "loss" if word == "drop" else word
        if key not in KEYWORDS:
            raise InputError(where, tokname(wi), f"unknown keyword; expected one of: {', '.join(KEYWORDS)}")
        if key in seen and key != "gap":
            raise InputError(where, tokname(wi), f"'{key}' given twice")
        seen.add(key)
        if key == "delay":
            kw["delay_s"] = need(parse_time, "a time (e.g. 100ms)")
            j = take_opt(parse_time)
            if j is not None:
                if "jitter" in seen:
                    raise InputError(where, tokname(i - 1), "jitter given twice (in 'delay' and 'jitter')")
                seen.add("jitter")
                kw["jitter_s"] = j
                c = take_opt(parse_percent)
                if c is not None:
                    kw["jitter_corr"] = c
        elif key == "jitter":
            if "jitter_s" in kw:
                raise InputError(where, tokname(wi), "jitter given twice (in 'delay' and 'jitter')")
            kw["jitter_s"] = need(parse_time, "a time (e.g. 10ms)")
            c = take_opt(parse_percent)
            if c is not None:
                kw["jitter_corr"] = c
        elif key == "distribution":
            if i >= n:
                raise InputError(where, tokname(wi), f"expects one of {', '.join(DISTRIBUTIONS)}")
            d = toks[i].lower()
            if d not in DISTRIBUTIONS:
                raise InputError(where, tokname(i), f"unknown distribution; expected one of {', '.join(DISTRIBUTIONS)}")
            i += 1
            kw["distribution"] = d
        elif key == "loss":
            sub = toks[i].lower() if i < n else ""
            if sub == "gemodel":
                i += 1
                kw["loss_model"] = "gemodel"
                kw["ge_p"] = need(parse_percent, "p% (good -> bad)")
                for name in ("ge_r", "ge_1h", "ge_1k"):
                    v = take_opt(parse_percent)
                    if v is None:
                        break
                    kw[name] = v
            elif sub in ("state", "ecn"):
                raise InputError(where, tokname(i), "not supported by this emulator (use 'loss random' or 'loss gemodel')")
            else:
                if sub == "random":
                    i += 1
                kw["loss_model"] = "random"
                kw["loss_p"] = need(parse_percent, "a percentage (e.g. 1%)")
                c = take_opt(parse_percent)
                if c is not None:
                    kw["loss_corr"] = c
        elif key in ("duplicate", "corrupt"):
            kw[f"{key}_p"] = need(parse_percent, "a percentage (e.g. 0.1%)")
            c = take_opt(parse_percent)
            if c is not None:
                kw[f"{key}_corr"] = c
        elif key == "reorder":
            kw["reorder_p"] = need(parse_percent, "a percentage (e.g. 25%)")
            c = take_opt(parse_percent)
            if c is not None:
                kw["reorder_corr"] = c
        elif key == "gap":
            if "reorder_gap" in kw:
                raise InputError(where, tokname(wi), "'gap' given twice")
            kw["reorder_gap"] = _parse_int(need(lambda t, w, q: t, "a packet count"), where, tokname(i - 1), lo=1)
        elif key == "rate":
            kw["rate_Bps"] = need(parse_rate, "a rate (e.g. 1mbit)")
            if i < n and _is_number(toks[i]):
                raise InputError(where, tokname(i), "rate's packet-overhead/cell arguments are not supported")
        elif key == "limit":
            kw["limit"] = _parse_int(need(lambda t, w, q: t, "a packet count"), where, tokname(i - 1), lo=1)
        elif key == "profile":
            if i >= n:
                raise InputError(where, tokname(wi), "expects a profile name or path")
            kw["profile"] = toks[i]
            i += 1
        elif key == "order":
            if i >= n or toks[i].lower() not in ORDERS:
                what = tokname(i) if i < n else tokname(wi)
                raise InputError(where, what, f"order must be one of {', '.join(ORDERS)}")
            kw["order"] = toks[i].lower()
            i += 1
        elif key == "seed":
            kw["seed"] = _parse_int(need(lambda t, w, q: t, "an integer"), where, tokname(i - 1), lo=0)
    return _finish(kw, where)


def _finish(kw: dict, where: str) -> NetemSpec:
    if kw.get("reorder_p", 0.0) > 0 and "reorder_gap" not in kw:
        kw["reorder_gap"] = 1  # tc: reorder without gap means gap 1
    if kw.get("reorder_gap", 0) and not kw.get("reorder_p", 0.0):
        raise InputError(where, "gap", "gap given without a reorder probability")
    if kw.get("reorder_p", 0.0) > 0 and not kw.get("delay_s", 0.0) and kw.get("profile") is None:
        raise InputError(where, "reorder", "reordering needs a delay (netem) or a profile")
    if kw.get("distribution", "uniform") != "uniform" and not kw.get("jitter_s", 0.0):
        raise InputError(where, "distribution", "a distribution needs a jitter (e.g. delay 100ms 10ms)")
    if kw.get("jitter_corr", 0.0) and not kw.get("jitter_s", 0.0):
        raise InputError(where, "jitter", "a jitter correlation needs a jitter")
    return NetemSpec(**kw)


_CANON = _canon()
