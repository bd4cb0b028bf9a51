"""Prescribed Performance Control, eqs (26)-(31) and (55)-(56).

A(t) = (A0 - Ainf) exp(-L t) + Ainf (27); x = e/A; the transformation R (29) maps the
envelope (-H, 1) (when e(0) >= 0) or (-1, H) (when e(0) < 0) onto the real line, and the
printed PPC output is F(e) = d * dR * R with dR = (dR/dx)/A (30), (55)-(56). Its slope
grows without bound towards the envelope, and under a 1 kHz zero-order hold a slope above
about 2 J/h (J the joint inertia, h the period) acting on the velocity part of e is
unstable: the loop chatters between the torque limits. Three laws (docs/model.md section 7;
the controller spec's ``ppc=``):

* ``sampled`` (:func:`ppc_sampled_tick`, the default): F evaluated at the error predicted
  one tick ahead, implicit in its own output: u = F(e0 - kappa u), kappa = h unit / J_min.
  A barrier in steady state (u = F(e)), dead-beat-bounded in transients for any slope of F.
* ``slope_limited`` (:func:`ppc_output` with a finite ``g_max``): F only where its slope is
  <= g_max, continued linearly with slope g_max beyond (monotone, continuous, finite); a
  plain P gain g_max e once g_max A^2/d <= (1/H + 1)^2.
* ``printed`` (:func:`ppc_output` with ``g_max`` = inf): F as printed.

Errors outside the envelope are counted as violations by every law.
"""

from __future__ import annotations

import math

from ..jit import model_helper, model_kernel, njit
from .layout import (
    CP_A0, CP_AINF, CP_BETA, CP_D_PPC, CP_H_PPC, CP_L_PPC, CP_PPC_GMAX, CP_X_CLIP,
    CS_PPC_CPREV, CS_PPC_DYDZ, CS_PPC_HIST, CS_PPC_RPREV, CS_PPC_SIGN, CS_PPC_Y, CS_PPC_Z,
)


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


# ---- the sampled-data law (ppc=sampled, docs/model.md section 7) ---------------------------
# A Newton step shorter than this times the distance to the nearer edge of (-H, 1) ends the
# solve of ppc_sampled_root with the stepped-to point: its error is then about
# |phi''/(2 phi')| s^2, and |phi''/phi'| grows like 1/distance, so < 1e-10 of the distance
# (tests: within 1e-9 of bisection), i.e. < 1e-7 controller units of output. With the warm
# start one Newton step along last tick's root, most ticks need one evaluation (mean 1.4,
# max 2 over a run, against 2.2 from last tick's root alone).
PPC_SAMPLED_STEP_TOL = 1e-5


@model_helper
def ppc_sampled_root(z, c, H, y0, lo, hi):
    """The y in [lo, hi] with phi(y) = y + c R(y) R'(y) = z (R of (29), e(0) >= 0 branch).

    phi is strictly increasing (phi' = 1 + c (R R')' >= 1, (R R')' > 0 for H >= 0.048) and
    runs from -inf to +inf over (-H, 1), so the root is unique; ``lo`` / ``hi`` are
    returned when it lies beyond them (the x_clip margin). Safeguarded Newton from the warm
    start ``y0``: a step that leaves the bracket is replaced by bisection, and an end of
    the bracket is evaluated only when a step would cross it.

    Returns
    -------
    y : float
    at_end : bool
        True when y is ``lo`` or ``hi`` (the equation then does not hold).
    dydz : float
        1/phi' at the last point evaluated (for the next tick's warm start).
    """
    a = lo
    b = hi
    a_known = False   # phi(a) - z < 0 verified (else a is only the domain's end)
    b_known = False
    y = min(max(y0, lo), hi)
    dydz = 1.0
    for _ in range(80):
        R, R1, R2, _ = _rr(y, H)
        f = y + c * R * R1 - z
        dydz = 1.0 / (1.0 + c * (R1 * R1 + R * R2))
        if f == 0.0:
            return y, False, dydz
        if f < 0.0:
            if y == hi:
                return hi, True, dydz
            a = y
            a_known = True
        else:
            if y == lo:
                return lo, True, dydz
            b = y
            b_known = True
        yn = y - f * dydz
        if yn >= b:
            yn = 0.5 * (y + b) if b_known else hi
        elif yn <= a:
            yn = 0.5 * (y + a) if a_known else lo
        elif abs(yn - y) <= PPC_SAMPLED_STEP_TOL * min(1.0 - y, H + y):
            return yn, False, dydz
        if abs(yn - y) <= 1e-15 * (1.0 + abs(y)):
            return yn, False, dydz
        y = yn
    return y, False, dydz


@model_helper
def ppc_output_sampled(e0, A_next, H, sign, d, x_clip, kappa, y_prev, z_prev, dydz_prev):
    """The sampled-data PPC output for one joint (docs/model.md section 7).

    Solves u = F(e0 - kappa u) with F the printed law d dR R (30), (55)-(56) at the next
    tick's envelope: e0 is the error predicted one tick ahead with everything but this
    output, kappa u what the output held over the tick adds to the change of e (kappa =
    h torque_unit / J_min, the most it can). So u is the printed barrier evaluated at the
    predicted next error, which the root keeps inside the envelope (x_clip inside it).

    Parameters
    ----------
    e0 : float
        Predicted next error without this tick's PPC output.
    A_next : float
        Envelope at the next tick, A(t + h).
    H, sign, d, x_clip : float
        As :func:`ppc_output`.
    kappa : float
        h torque_unit / J_min [unit of e per controller unit, per tick]; 0: the printed
        law on e0.
    y_prev, z_prev, dydz_prev : float
        Last tick's y, z and dy/dz (0, 0, 0 for none): the warm start is
        y_prev + (z - z_prev) dydz_prev, one Newton step along last tick's root.

    Returns
    -------
    out : float
        The PPC output [controller units].
    y : float
        The mirrored predicted error sign (e0 - kappa out) / A_next, in [-H + x_clip,
        1 - x_clip].
    z : float
        sign e0 / A_next.
    dydz : float
        dy/dz at the root (next tick's warm start).
    """
    z = sign * e0 / A_next
    c = kappa * d / (A_next * A_next)
    y0 = y_prev + (z - z_prev) * dydz_prev
    y, at_end, dydz = ppc_sampled_root(z, c, H, y0, -H + x_clip, 1.0 - x_clip)
    if at_end or kappa == 0.0:
        R, R1, _, _ = _rr(y, H)
        return sign * d * R1 * R / A_next, y, z, dydz
    return sign * (z - y) * A_next / kappa, y, z, dydz


@model_kernel
def ppc_sampled_tick(e, rr, r, fz, gcb, t_next, A, cp, cs, out):
    """The sampled-data PPC of one side for one tick: ``out[j]`` for the three joints.

    Its own compiled function (not inlined into ``side_tick``), so that the code of the other
    PPC laws compiles exactly as before it existed (``ppc=slope_limited`` bit for bit).

    Parameters
    ----------
    e, rr, r, fz : ndarray (3,)
        Tracking error, remote and own r, fuzzy output of this tick.
    gcb : float
        The channel controller's coefficient on r in the law: -beta G_cm (master, (59)),
        +beta G_cs (slave, (60)).
    t_next : float
        Time of the next tick [s] (the prediction's envelope is A(t_next)).
    A : float
        Envelope this tick (violations are counted against it).
    cp, cs : ndarray
        Controller parameters (``CP_*``) and state (``CS_*``; updated: the last e, the warm
        starts; :func:`ppc_sampled_applied` stores the applied torque after the tick).
    out : ndarray (3,)
        Receives the PPC outputs [controller units].

    Returns
    -------
    int
        Joints whose e lies outside the envelope (-H A, A) (mirrored: (-A, H A)) this tick.
    """
    H = cp[CP_H_PPC]
    beta = cp[CP_BETA]
    A_next = performance_bound(t_next, cp[CP_A0], cp[CP_AINF], cp[CP_L_PPC])
    kappa = 1.0 / cp[CP_PPC_GMAX]           # h torque_unit / J_min
    hist = cs[CS_PPC_HIST] > 0.0
    n_viol = 0
    for j in range(3):
        # this tick's controller torque without the PPC, before the side's own passivity
        # controller (which acts after it and shows up in next tick's applied torque)
        other = beta * (rr[j] - r[j]) + gcb * r[j] - fz[j]
        if hist:
            # own r one tick ahead without this tick's torque: r + v - kappa (applied last
            # tick) with v = r - r_prev its last change; the remote r held as received
            # (a burst of packets after a delay drop is not extrapolated)
            e0 = (rr[j] - 2.0 * r[j] + cs[CS_PPC_RPREV + j]
                  + kappa * (cs[CS_PPC_CPREV + j] - other))
        else:
            e0 = e[j] - kappa * other
        sgn = cs[CS_PPC_SIGN + j]
        u, y, z, dydz = ppc_output_sampled(
            e0, A_next, H, sgn, cp[CP_D_PPC], cp[CP_X_CLIP], kappa, cs[CS_PPC_Y + j],
            cs[CS_PPC_Z + j], cs[CS_PPC_DYDZ + j])
        cs[CS_PPC_Y + j] = y
        cs[CS_PPC_Z + j] = z
        cs[CS_PPC_DYDZ + j] = dydz
        cs[CS_PPC_RPREV + j] = r[j]
        out[j] = u
        ye = sgn * e[j] / A
        if not (-H < ye < 1.0):
            n_viol += 1
    cs[CS_PPC_HIST] = 1.0
    return n_viol


@model_kernel
def ppc_sampled_applied(cs, tau_nm, grav, unit):
    """Store this tick's applied controller torque (motor torque after saturation, less
    gravity compensation) [controller units] for the next tick's prediction."""
    for j in range(3):
        cs[CS_PPC_CPREV + j] = (tau_nm[j] - grav[j]) / unit
