"""The envelope's feasibility bound: (1 + H) A_inf per round trip, and what a sweep's
inputs are in its terms (operator speed, round trip, delay rate).

By (18)-(19) the two sides' errors add up to the change of the master's synchronisation
variable over a round trip (docs/model.md section 7, item 5 (c)):

    e_m(t) + e_s(t - T2) = r_m(t - T2 - T1) - r_m(t),   r_m = q_m' + delta q_m - k_m tau_h*.

Both errors inside the envelope (26) bound the left side by (1 + H) A(t) in magnitude
(one error may reach A, the other -H A: the envelope is (-H A, A), or (-A, H A) mirrored),
so once A(t) has converged to A_inf no controller keeps both errors inside when r_m moves
by more than (1 + H) A_inf within one round trip. The bound is on the *operator's* input
when the master follows the operator's intention (q_m ~ q_ref, tau_h* small): r_ref =
q_ref' + delta q_ref.

**In operator-speed units [derived].** For a sinusoidal intention q_ref = a sin(w t)
(peak speed v = a w), r_ref = a sqrt(delta^2 + w^2) sin(w t + phi), whose largest change
over a window tau is 2 a sqrt(delta^2 + w^2) |sin(w tau / 2)|. The envelope is infeasible
once that exceeds (1 + H) A_inf:

    v*(RTT) = (1 + H) A_inf w / (2 sqrt(delta^2 + w^2) sin(min(w RTT / 2, pi / 2))).

For a round trip beyond half the operator's period the curve keeps its half-period value
(the full swing of r_ref): it bounds the change over any window up to the round trip. With
one exact constant lag the change would fall again (to zero at one whole period), which a
varying delay does not keep; the maps' round trips stay below half their sine's period.
For w -> 0 (a ramp at speed v, or any motion slow against the round trip) this is the
plain bound v* = (1 + H) A_inf / (delta RTT): r_ref = delta v t + v changes by delta v RTT.
:func:`speed_bound` is that curve; :func:`envelope_load` measures the same ratio on an
experiment's own q_ref(t) and delay profile (any operator model, any profile), so that a
sweep can say which of its cells are infeasible whatever its axes.
"""

from __future__ import annotations

import math

import numpy as np

SIG_DIGITS = 4  # descriptors are rounded to this many significant digits (one value per cell)


def _round(x: float) -> float:
    if x is None or not math.isfinite(x) or x == 0:
        return x
    return float(f"{x:.{SIG_DIGITS}g}")


def speed_bound(rtt, H: float = 0.5, Ainf: float = 0.2, delta: float = 1.0, freq=None):
    """The largest operator peak speed [rad/s] for which (1 + H) A_inf per round trip still
    holds (module docstring), at round trip(s) ``rtt`` [s] (> 0).

    ``freq`` [Hz]: the operator's sine frequency; None or 0: the ramp limit
    (1 + H) A_inf / (delta RTT)."""
    rtt = np.asarray(rtt, dtype=np.float64)
    c = (1.0 + H) * Ainf
    if not freq:
        return c / (delta * rtt)
    w = 2.0 * math.pi * float(freq)
    s = np.sin(np.minimum(w * rtt / 2.0, math.pi / 2.0))
    return c * w / (2.0 * math.sqrt(delta * delta + w * w) * s)


def envelope_params(spec) -> tuple:
    """(H, A_inf, delta) of a parsed controller spec (its overrides, else the defaults)."""
    from .controllers import REGISTRY
    table = REGISTRY[spec.name][1]
    ov = dict(spec.overrides)
    return tuple(float(ov.get(k, table[k][1])) for k in ("H", "Ainf", "delta"))


def r_reference(q_ref: np.ndarray, dt: float, delta: float = 1.0) -> np.ndarray:
    """r_ref = q_ref' + delta q_ref per joint (q_ref (n, 3), central differences)."""
    q = np.asarray(q_ref, dtype=np.float64)
    return np.gradient(q, dt, axis=0) + delta * q


def envelope_load(q_ref: np.ndarray, dt: float, rtt: np.ndarray, H: float = 0.5,
                  Ainf: float = 0.2, delta: float = 1.0, start: float = 0.0) -> float:
    """max over ticks t >= ``start`` [s] and joints of |r_ref(t) - r_ref(t - RTT(t))| over
    (1 + H) A_inf: above 1 no controller keeps both envelopes once A = A_inf.

    ``rtt``: the round trip at every tick [s] (shape (n,), or a scalar); r_ref before the
    first tick is held at its first value."""
    r = r_reference(q_ref, dt, delta)
    n = r.shape[0]
    t = np.arange(n) * dt
    rtt = np.broadcast_to(np.asarray(rtt, dtype=np.float64), (n,))
    k = np.arange(n)
    lag = np.clip(k - np.rint(rtt / dt).astype(np.int64), 0, n - 1)
    sel = t >= start - 1e-12
    if not sel.any():
        return math.nan
    d = np.abs(r[sel] - r[lag[sel]])
    return float(d.max() / ((1.0 + H) * Ainf))


# --------------------------------------------------------------------------- descriptors

def _generator_kw(source: str):
    """(generator name, {param: value}) of a ``generator:name,k=v`` profile source, or None."""
    from .profiles import GENERATORS
    if not source.startswith("generator:"):
        return None
    head, _, rest = source[len("generator:"):].partition(",")
    if head not in GENERATORS:
        return None
    conv = GENERATORS[head][1]
    kw = {}
    for item in rest.split(","):
        k, eq, v = item.strip().partition("=")
        if eq and k in conv:
            kw[k] = conv[k](v)
    return head, kw


def profile_descriptors(profile) -> dict:
    """``rtt_s`` (round trip T1 + T2) and ``delay_rate`` (largest |dT/dt| of either
    direction) of a profile: the generator's nominal values (constant: T1 + T2, rate 0;
    sine: mean1 + mean2, 2 pi freq max(amp1, amp2); random_walk: mean + mean2, max_rate),
    else measured on the samples (mean of T1 + T2 over time, largest slope)."""
    import inspect
    g = _generator_kw(profile.source)
    if g is not None and g[0] in ("constant", "sine", "random_walk"):
        from .profiles import GENERATORS
        head, kw = g
        sig = inspect.signature(GENERATORS[head][0]).parameters
        d = {k: p.default for k, p in sig.items()}
        d.update(kw)
        if head == "sine":   # mean / amp set both directions (profiles.profile_from_spec)
            for a in ("mean", "amp"):
                if a in kw:
                    for x in (a + "1", a + "2"):
                        if x not in kw:
                            d[x] = kw[a]
        if head == "constant":
            T2 = d["T1"] if d.get("T2") is None else d["T2"]
            return {"rtt_s": _round(d["T1"] + T2), "delay_rate": 0.0}
        if head == "sine":
            m2 = d["mean1"] if d.get("mean2") is None else d["mean2"]
            a2 = d["amp1"] if d.get("amp2") is None else d["amp2"]
            return {"rtt_s": _round(d["mean1"] + m2),
                    "delay_rate": _round(2 * math.pi * d["freq"] * max(abs(d["amp1"]), abs(a2)))}
        m2 = d["mean"] if d.get("mean2") is None else d["mean2"]
        return {"rtt_s": _round(d["mean"] + m2), "delay_rate": _round(d["max_rate"])}
    t, T1, T2 = (np.asarray(a, dtype=np.float64) for a in (profile.t, profile.T1, profile.T2))
    if t.size < 2:
        return {"rtt_s": _round(float(T1[0] + T2[0])), "delay_rate": 0.0}
    s = T1 + T2
    rtt = float(np.sum(0.5 * (s[1:] + s[:-1]) * np.diff(t)) / (t[-1] - t[0]))
    rate = max(float(np.max(np.abs(np.diff(x) / np.diff(t)))) for x in (T1, T2))
    return {"rtt_s": _round(rtt), "delay_rate": _round(rate)}


def operator_descriptors(op, q_ref: np.ndarray, dt: float, start: float) -> dict:
    """``op_speed_rad_s``: the operator's peak |q_ref'| from ``start`` [s] on (the metrics'
    second half), largest joint; ``op_freq_hz``: the sine's frequency of that joint (None
    for other models)."""
    q = np.asarray(q_ref, dtype=np.float64)
    i0 = min(max(int(math.ceil(start / dt - 1e-9)), 0), q.shape[0] - 2)
    v = np.abs(np.diff(q[i0:], axis=0)) / dt
    peak = v.max(axis=0)
    j = int(np.argmax(peak))
    freq = None
    if op.name == "sine":
        from .operators import operator_values
        freq = float(operator_values(op)["freq"][j])
    return {"op_speed_rad_s": _round(float(peak[j])), "op_freq_hz": freq}
