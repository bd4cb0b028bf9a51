"""Prescribed Performance Control, eqs (26)-(31) and (55)-(56).

A(t) = (A0 - Ainf) exp(-L t) + Ainf (27); x = e/A; the transformation R (29) maps the
envelope (-H, 1) (when e(0) >= 0) or (-1, H) (when e(0) < 0) onto the real line, and the
PPC output is d * dR * R with dR = (dR/dx)/A (30), (55)-(56).

Sampled-data gain limit [choice, docs/model.md section 7]: the slope of the PPC output with
respect to e grows without bound towards the envelope; under a 1 kHz zero-order hold a
slope above about 2 J/h (J the joint inertia, h the period) acting on the velocity part of
e is unstable and the loop chatters between the torque limits. The output therefore
follows d dR R only where its slope is <= ``g_max`` and continues linearly with slope
``g_max`` beyond (monotone, continuous, finite everywhere). Errors outside the envelope are
counted as violations either way.
"""

from __future__ import annotations

import math

from ..jit import model_helper, njit


@model_helper
def performance_bound(t, A0, Ainf, L):
    """The performance function A(t) of (27)."""
    return (A0 - Ainf) * math.exp(-L * t) + Ainf


@model_helper
def _rr(y, H):
    """R(y) (29, e(0) >= 0 branch) and R'(y), R''(y), R'''(y)."""
    a = 1.0 / (H + y)
    b = 1.0 / (1.0 - y)
    R = math.log((H + y) * b * (1.0 / H))   # (H + y) / (H (1 - y)), reusing b's division
    return R, a + b, -a * a + b * b, 2.0 * (a * a * a + b * b * b)


@njit
def _slope(y, H):
    """(R R')' = R'' R + R'^2 and its derivative R''' R + 3 R' R''."""
    R, R1, R2, R3 = _rr(y, H)
    return R2 * R + R1 * R1, R3 * R + 3.0 * R1 * R2


# A Newton step shorter than this ends the solve with the stepped-to point, without one
# more evaluation to confirm it: Newton's error after a step s is about |f''/(2 f')| s^2
# (< 1e-13 here; tests/test_control_kernels.py checks |f - c| <= 1e-9 c, the tolerance
# below, at every returned point). In the 1 kHz loop the warm start is one tick old: the
# first step is ~1e-5, the second ~1e-9 and final, i.e. 2 evaluations per solve instead
# of 3, and the same y as the loop that confirmed it to 1e-15.
PPC_NEWTON_STEP_TOL = 1e-7


@njit
def ppc_slope_limit(c, H, y0, lo, hi):
    """The y in [lo, hi] (on the side of 0 where y0 lies) where (R R')'(y) = c.

    Safeguarded Newton from the warm start y0; (R R')' grows monotonically away from its
    minimum near 0 on each side, so the root is bracketed by 0 and the interval's end.
    Stops when |f(y) - c| <= 1e-9 c or after a Newton step shorter than
    :data:`PPC_NEWTON_STEP_TOL`.
    """
    pos = y0 >= 0.0
    a, b = (0.0, hi) if pos else (lo, 0.0)
    y = min(max(y0, a), b)
    for _ in range(60):
        f, df = _slope(y, H)
        f -= c
        if abs(f) <= 1e-9 * c:
            break
        # positive side: the root lies right of y when f < 0; negative side: left of y
        if (f < 0.0) == pos:
            a = y
        else:
            b = y
        yn = y - f / df if df != 0.0 else 0.5 * (a + b)
        if not (a < yn < b):
            yn = 0.5 * (a + b)
        elif abs(yn - y) <= PPC_NEWTON_STEP_TOL:
            return yn
        y = yn
    return y


@model_helper
def ppc_output(e, A, H, sign, d, x_clip, g_max, y_lo, y_hi):
    """PPC term d * dR * R(e/A) for one joint, slope-limited, and whether e violated the
    envelope.

    Parameters
    ----------
    e : float
        Tracking error e_i (18)-(19).
    A : float
        Envelope A(t) > 0.
    H : float
        Asymmetry 0 < H < 1 of (26).
    sign : float
        +1 when e(0) >= 0 (envelope (-H A, A)), -1 otherwise (envelope (-A, H A)).
    d : float
        Gain d_i.
    x_clip : float
        The unlimited law keeps x at least ``x_clip`` inside the envelope (R finite).
    g_max : float
        Largest slope d(out)/de allowed [controller units per unit e]; inf: unlimited.
    y_lo, y_hi : float
        Where the slope of the law reaches g_max (from :func:`ppc_slope_limit` with
        c = g_max A^2 / d), in the mirrored coordinate y = sign e / A; ignored when
        g_max is inf. y_lo = y_hi = 0 means the law is linear with slope g_max.

    Returns
    -------
    out : float
        The PPC output [controller units].
    violated : bool
        True when e is outside the prescribed envelope (counted, never hidden).
    """
    # Mirror the e(0) < 0 case onto the e(0) >= 0 one: R_-(x) = -R_+(-x) with the same H.
    y = e / A * sign
    violated = not (-H < y < 1.0)
    if math.isinf(g_max):
        y = min(max(y, -H + x_clip), 1.0 - x_clip)
        R, R1, _, _ = _rr(y, H)
        return d * (R1 / A) * (sign * R), violated
    if y > y_hi:
        yb = y_hi
    elif y < y_lo:
        yb = y_lo
    else:
        yb = y
    if yb == 0.0:
        F = 0.0
    else:
        R, R1, _, _ = _rr(yb, H)
        F = d * R1 * R / A
    F += g_max * A * (y - yb)          # linear continuation beyond the slope limit
    return sign * F, violated
