"""Human operator and environment (model section 2, guided by (14)-(15)).

External models enter the plant's right-hand side (1)-(2):

    M q'' + C q' + g + F q' + f_c = tau_m + tau_h     (1, master: out = +tau_h)
    M q'' + C q' + g + F q' + f_c = tau_s - tau_e     (2, slave:  out = -tau_e)

* ``EXT_HUMAN``: an active intention plus a passive arm impedance,
  tau_h = K_h (q_ref(t) - q) - B_h q' (per joint), q_ref from :func:`human_reference`.
* ``EXT_WALL``: a unilateral joint-space spring-damper on joint 1 (base yaw) at
  q1 = q_wall (positive side); tau_e1 = max(0, K (q1 - q_wall) + D q1') if q1 > q_wall,
  else 0. The wall only pushes: tau_e >= 0.
* ``EXT_NONE``: free space.

tau_h*, tau_e* as the controllers *measure* them come from the momentum-based force
observer in :mod:`teleop_net.kernels.force_observer`.

All kernels are ``@njit``, allocation-free, clock-free; ``make_*`` helpers (Python) build
the parameter and state arrays.
"""

from __future__ import annotations

import math

import numpy as np

from teleop_net.jit import model_helper, model_kernel, njit
from teleop_net.kernels.fastmath import sincos_shift

# External model kinds.
EXT_NONE = 0
EXT_HUMAN = 1
EXT_WALL = 2

# Human scenarios (HP_SCENARIO): the kind of the operator's reference q_ref(t).
SCENARIO_FREE = 0     # operator "sine": smooth multi-joint sinusoids
SCENARIO_CONTACT = 1  # operator "push": joint 1 pushed past the wall and withdrawn
OP_TABLE = 2          # operators "moves" and "file:PATH": a knot table (HP_TAB_*)

# Human parameter layout (hp).
HP_SCENARIO = 0  # SCENARIO_FREE, SCENARIO_CONTACT or OP_TABLE (stored as float)
HP_KH = 1  # 3: arm stiffness K_h, N m/rad
HP_BH = 4  # 3: arm damping B_h, N m s/rad
HP_Q_HOME = 7  # 3: home posture, rad
HP_AMP = 10  # 3: free-motion amplitude per joint, rad
HP_FREQ = 13  # 3: free-motion frequency per joint, Hz
HP_PHASE = 16  # 3: free-motion phase per joint, rad
HP_T_RAMP = 19  # free motion: duration of the smooth ramp-in of the amplitude, s
HP_T_ON = 20  # contact: time the joint-1 reference reaches q_push, s
HP_T_OFF = 21  # contact: time the operator starts to withdraw, s
HP_T_MOVE = 22  # contact: duration of the approach and of the withdrawal, s
HP_Q_PUSH = 23  # contact: joint-1 reference while pushing (beyond the wall), rad
N_HUMAN_PARAMS = 24
# A knot table (kind OP_TABLE) follows the fixed part: N knots t_0 < ... < t_{N-1} (s),
# then q_1, q_2, q_3 at the knots (N each, rad). q_ref holds q(t_0) before t_0 and
# q(t_{N-1}) after t_{N-1}; between knots it is linear (HP_TAB_SMOOTH = 0, a recorded
# reference) or a quintic blend with zero velocity and acceleration at the knots (1:
# point-to-point moves). Built by :func:`make_table_human_params`.
HP_TAB_N = 24       # number of knots N >= 2
HP_TAB_SMOOTH = 25  # 1: quintic blend between knots, 0: linear
HP_TAB = 26         # N knot times, then 3 N knot positions

# Wall (environment) parameter layout (ep).
EP_Q_WALL = 0  # wall position on joint 1 of the slave, rad
EP_K_WALL = 1  # wall stiffness, N m/rad
EP_D_WALL = 2  # wall damping, N m s/rad
N_WALL_PARAMS = 3


def make_human_params(
    scenario: int = SCENARIO_FREE,
    *,
    k_h=(0.5, 0.5, 0.5),
    b_h=(0.02, 0.02, 0.02),
    q_home=(0.0, 0.0, 0.0),
    amp=(0.4, 0.3, 0.3),
    freq=(0.3, 0.4, 0.25),
    phase=(0.0, np.pi / 2.0, np.pi / 3.0),
    t_ramp: float = 2.0,
    t_on: float = 3.0,
    t_off: float = 11.0,
    t_move: float = 1.0,
    q_push: float = 0.5,
) -> np.ndarray:
    """Human-operator parameters (``HP_*`` layout).

    Parameters
    ----------
    scenario : int
        ``SCENARIO_FREE`` (smooth multi-joint sinusoids) or ``SCENARIO_CONTACT`` (joint 1
        pushed past a wall from about ``t_on`` to ``t_off``; other joints hold ``q_home``).
    k_h : 3 floats
        Arm stiffness K_h, N m/rad. Default 0.5: a human arm on a haptic device is of order
        0.1-1 N m/rad; with the Phantom inertias (2e-4..2e-3 kg m^2) the arm alone would
        oscillate at 2.5-8 Hz, far below the 1 kHz rate.
    b_h : 3 floats
        Arm damping B_h, N m s/rad. Default 0.02 (damping ratio 0.3-0.9 on those inertias;
        B_h/J <= 100 1/s, so B_h h << 2 J for any RK4 substep).
    q_home : 3 floats
        Home posture, rad (q = 0: upper arm horizontal, lower arm vertical).
    amp, freq, phase : 3 floats each
        Free motion q_ref,i = q_home,i + w(t) amp_i sin(2 pi freq_i t + phase_i); rad, Hz,
        rad. Defaults 0.4/0.3/0.3 rad at 0.3/0.4/0.25 Hz.
    t_ramp : float
        Duration of the quintic ramp-in w(t) (w = w' = w'' = 0 at t = 0), s.
    t_on, t_off, t_move : float
        Contact: the joint-1 reference moves smoothly from q_home,1 to ``q_push`` over
        [t_on - t_move, t_on], holds until t_off, and returns over [t_off, t_off + t_move];
        s. Defaults 3, 11, 1 (the paper's hard-contact interval is about 3-11 s).
    q_push : float
        Joint-1 reference while pushing, rad. Default 0.5 rad, 0.2 rad past the default wall
        (0.3 rad): the operator presses with about K_h,1 * 0.2 = 0.1 N m.

    Returns
    -------
    numpy.ndarray
        float64 array of length :data:`N_HUMAN_PARAMS`.
    """
    hp = np.zeros(N_HUMAN_PARAMS)
    hp[HP_SCENARIO] = float(scenario)
    hp[HP_KH:HP_KH + 3] = k_h
    hp[HP_BH:HP_BH + 3] = b_h
    hp[HP_Q_HOME:HP_Q_HOME + 3] = q_home
    hp[HP_AMP:HP_AMP + 3] = amp
    hp[HP_FREQ:HP_FREQ + 3] = freq
    hp[HP_PHASE:HP_PHASE + 3] = phase
    hp[HP_T_RAMP] = t_ramp
    hp[HP_T_ON] = t_on
    hp[HP_T_OFF] = t_off
    hp[HP_T_MOVE] = t_move
    hp[HP_Q_PUSH] = q_push
    if int(scenario) not in (SCENARIO_FREE, SCENARIO_CONTACT):
        raise ValueError(f"unknown human scenario {scenario!r}")
    if t_ramp <= 0.0 or t_move <= 0.0:
        raise ValueError("t_ramp and t_move must be > 0 s")
    return hp


def make_table_human_params(t, q, smooth: bool, **kw) -> np.ndarray:
    """Human parameters whose reference is a knot table (kind :data:`OP_TABLE`).

    Parameters
    ----------
    t : array, shape (N,)
        Knot times, s, strictly increasing, N >= 2.
    q : array, shape (N, 3)
        Joint angles at the knots, rad.
    smooth : bool
        Quintic blend between knots (True) or linear interpolation (False).
    **kw
        ``k_h``, ``b_h`` of :func:`make_human_params` (``q_home`` is set to q[0]: the
        plants start where the reference starts).

    Returns
    -------
    numpy.ndarray
        float64 array of length ``N_HUMAN_PARAMS + 2 + 4 N``.
    """
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
    n = len(t)
    if n < 2 or q.shape[0] != n or not np.all(np.diff(t) > 0.0):
        raise ValueError("a knot table needs N >= 2 strictly increasing times and N x 3 angles")
    base = make_human_params(SCENARIO_FREE, q_home=tuple(q[0]), **kw)
    hp = np.zeros(HP_TAB + 4 * n)
    hp[:N_HUMAN_PARAMS] = base
    hp[HP_SCENARIO] = float(OP_TABLE)
    hp[HP_TAB_N] = float(n)
    hp[HP_TAB_SMOOTH] = 1.0 if smooth else 0.0
    hp[HP_TAB:HP_TAB + n] = t
    for j in range(3):
        hp[HP_TAB + n * (1 + j):HP_TAB + n * (2 + j)] = q[:, j]
    return hp


def make_wall_params(q_wall: float = 0.3, k_wall: float = 200.0, d_wall: float = 0.05) -> np.ndarray:
    """Wall parameters (``EP_*`` layout) for the slave's joint 1.

    Parameters
    ----------
    q_wall : float
        Wall position on joint 1 (base yaw), rad, on the positive side. Default 0.3 rad:
        inside the joint range (|q1| <= 1 rad) and below the contact scenario's push
        reference (0.5 rad), so the slave, following the master, reaches it.
    k_wall : float
        Stiffness, N m/rad. Default 200 (haptic practice: tens to a few hundred). On the
        Desktop's yaw inertia at home (1.83e-3 kg m^2) this is 53 Hz; omega h = 0.08 at the
        0.25 ms RK4 substep (RK4 is stable to 2.8), and a 0.4 N m push penetrates 2 mrad.
    d_wall : float
        Damping, N m s/rad. Default 0.05 (damping ratio 0.04: a stiff, lightly damped
        surface).

    Returns
    -------
    numpy.ndarray
        float64 array of length :data:`N_WALL_PARAMS`.
    """
    if k_wall < 0.0 or d_wall < 0.0:
        raise ValueError("wall stiffness and damping must be >= 0")
    ep = np.zeros(N_WALL_PARAMS)
    ep[EP_Q_WALL] = q_wall
    ep[EP_K_WALL] = k_wall
    ep[EP_D_WALL] = d_wall
    return ep


@model_helper
def _smoothstep5(u):
    """Quintic 0->1 blend s(u) = 10u^3 - 15u^4 + 6u^5 and ds/du, clamped outside [0, 1]."""
    if u <= 0.0:
        return 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u2 * (1.0 - u) * (1.0 - u)
    return s, ds


@model_helper
def _table_interval(t, hp):
    """The knot interval of the table holding t: (i, u) with t in [t_i, t_{i+1}) and u the
    fraction of it; i = -1 before the first knot, N - 1 from the last on (u = 0)."""
    n = int(hp[HP_TAB_N])
    if t < hp[HP_TAB]:
        return -1, 0.0
    if t >= hp[HP_TAB + n - 1]:
        return n - 1, 0.0
    lo = 0
    hi = n - 1
    while hi - lo > 1:  # bisection: t_lo <= t < t_hi
        mid = (lo + hi) // 2
        if hp[HP_TAB + mid] <= t:
            lo = mid
        else:
            hi = mid
    t0 = hp[HP_TAB + lo]
    return lo, (t - t0) / (hp[HP_TAB + lo + 1] - t0)


@model_helper
def _table_joint(hp, j, i, u):
    """Angle (rad) and velocity (rad/s) of joint j in knot interval i at fraction u."""
    n = int(hp[HP_TAB_N])
    qb = HP_TAB + n * (1 + j)
    if i < 0:
        return hp[qb], 0.0
    if i >= n - 1:
        return hp[qb + n - 1], 0.0
    dq = hp[qb + i + 1] - hp[qb + i]
    span = hp[HP_TAB + i + 1] - hp[HP_TAB + i]
    if hp[HP_TAB_SMOOTH] > 0.0:
        s, ds = _smoothstep5(u)
    else:
        s, ds = u, 1.0
    return hp[qb + i] + dq * s, dq * ds / span


@njit(_nrt=False)
def _human_ref_joint(t, hp, j):
    """Reference angle (rad) and velocity (rad/s) of joint j at time t (s)."""
    home = hp[HP_Q_HOME + j]
    if int(hp[HP_SCENARIO]) == OP_TABLE:
        i, u = _table_interval(t, hp)
        return _table_joint(hp, j, i, u)
    if int(hp[HP_SCENARIO]) == SCENARIO_CONTACT:
        if j != 0:
            return home, 0.0
        tm = hp[HP_T_MOVE]
        dq = hp[HP_Q_PUSH] - home
        s_in, ds_in = _smoothstep5((t - (hp[HP_T_ON] - tm)) / tm)
        s_out, ds_out = _smoothstep5((t - hp[HP_T_OFF]) / tm)
        return home + dq * (s_in - s_out), dq * (ds_in - ds_out) / tm
    # SCENARIO_FREE
    tr = hp[HP_T_RAMP]
    w, dw = _smoothstep5(t / tr)
    dw = dw / tr
    om = 2.0 * np.pi * hp[HP_FREQ + j]
    a = hp[HP_AMP + j]
    ph = om * t + hp[HP_PHASE + j]
    sn = np.sin(ph)
    return home + w * a * sn, dw * a * sn + w * a * om * np.cos(ph)


@njit(_nrt=False)
def human_reference(t, hp, q_ref_out, qd_ref_out):
    """The operator's intended motion q_ref(t), q_ref'(t).

    ``SCENARIO_FREE``: q_ref = q_home + w(t) amp sin(2 pi f t + phase), w a quintic
    ramp-in over ``t_ramp`` (so q_ref = q_home and q_ref' = 0 at t = 0).
    ``SCENARIO_CONTACT``: joint 1 moves smoothly from home to q_push (past the wall),
    holds, then withdraws; joints 2-3 hold home.

    Parameters
    ----------
    t : float
        Time, s.
    hp : ndarray, shape (N_HUMAN_PARAMS,)
        Human parameters.
    q_ref_out, qd_ref_out : ndarray, shape (3,)
        Receive the reference angles (rad) and velocities (rad/s).
    """
    for j in range(3):
        qr, qdr = _human_ref_joint(t, hp, j)
        q_ref_out[j] = qr
        qd_ref_out[j] = qdr


@model_helper
def human_reference_q(t, hp):
    """The reference angles q_ref(t) only (rad), as a tuple: what the plant's RK4 stages
    need (:func:`human_reference` also gives q_ref'); same expressions, no cosines."""
    if int(hp[HP_SCENARIO]) == OP_TABLE:
        i, u = _table_interval(t, hp)
        return _table_joint(hp, 0, i, u)[0], _table_joint(hp, 1, i, u)[0], _table_joint(hp, 2, i, u)[0]
    home0 = hp[HP_Q_HOME]
    home1 = hp[HP_Q_HOME + 1]
    home2 = hp[HP_Q_HOME + 2]
    if int(hp[HP_SCENARIO]) == SCENARIO_CONTACT:
        tm = hp[HP_T_MOVE]
        dq = hp[HP_Q_PUSH] - home0
        s_in, _ = _smoothstep5((t - (hp[HP_T_ON] - tm)) / tm)
        s_out, _ = _smoothstep5((t - hp[HP_T_OFF]) / tm)
        return home0 + dq * (s_in - s_out), home1, home2
    w, _ = _smoothstep5(t / hp[HP_T_RAMP])
    two_pi = 2.0 * np.pi
    r0 = home0 + w * hp[HP_AMP] * np.sin(two_pi * hp[HP_FREQ] * t + hp[HP_PHASE])
    r1 = home1 + w * hp[HP_AMP + 1] * np.sin(two_pi * hp[HP_FREQ + 1] * t + hp[HP_PHASE + 1])
    r2 = home2 + w * hp[HP_AMP + 2] * np.sin(two_pi * hp[HP_FREQ + 2] * t + hp[HP_PHASE + 2])
    return r0, r1, r2


@model_helper
def _ref_joint_3sc(home, a, om, ph0, sn, cs, w_a, w_m, w_b, hh, h):
    """home + w amp sin(ph) at ph0, ph0 + om hh, ph0 + om h from sn, cs = sin, cos ph0, the
    two shifted phases by angle addition (:func:`~teleop_net.kernels.fastmath.sincos_shift`).
    Returns the three angles and sin, cos of ph0 + om h."""
    sm, _ = sincos_shift(sn, cs, ph0, om * hh)
    sb, cb = sincos_shift(sn, cs, ph0, om * h)
    return home + w_a * a * sn, home + w_m * a * sm, home + w_b * a * sb, sb, cb


@model_helper
def _ref_weights3(t, hh, h, hp):
    tr = hp[HP_T_RAMP]
    w_a, _ = _smoothstep5(t / tr)
    w_m, _ = _smoothstep5((t + hh) / tr)
    w_b, _ = _smoothstep5((t + h) / tr)
    return w_a, w_m, w_b


@model_helper
def _ref_phases(t, hp):
    """The free-motion reference's angular frequencies 2 pi f_j and phases 2 pi f_j t +
    phase_j of the three joints (om0, om1, om2, ph0, ph1, ph2)."""
    two_pi = 2.0 * np.pi
    om0 = two_pi * hp[HP_FREQ]
    om1 = two_pi * hp[HP_FREQ + 1]
    om2 = two_pi * hp[HP_FREQ + 2]
    return (om0, om1, om2, om0 * t + hp[HP_PHASE], om1 * t + hp[HP_PHASE + 1],
            om2 * t + hp[HP_PHASE + 2])


@model_helper
def human_reference_q3(t, hh, h, hp):
    """:func:`human_reference_q` at t, t + hh and t + h (the times of one RK4 step with
    h = 2 hh), as three 3-tuples. Free motion: the sine of each joint's phase once at t
    and at the two later times by angle addition of the exact phase advance om hh, om h
    (a short series, exact to round-off: 3 libm sincos instead of 9 sin). The phase of the
    printed form is itself rounded (|2 pi f t + phase| ulp, 1.4e-14 rad at t = 60 s), so the
    two forms agree to that round-off (tests/test_operator.py)."""
    if int(hp[HP_SCENARIO]) != SCENARIO_FREE:
        return human_reference_q(t, hp), human_reference_q(t + hh, hp), human_reference_q(t + h, hp)
    w_a, w_m, w_b = _ref_weights3(t, hh, h, hp)
    om0, om1, om2, ph0, ph1, ph2 = _ref_phases(t, hp)
    a0, m0, b0, _, _ = _ref_joint_3sc(hp[HP_Q_HOME], hp[HP_AMP], om0, ph0, math.sin(ph0),
                                      math.cos(ph0), w_a, w_m, w_b, hh, h)
    a1, m1, b1, _, _ = _ref_joint_3sc(hp[HP_Q_HOME + 1], hp[HP_AMP + 1], om1, ph1, math.sin(ph1),
                                      math.cos(ph1), w_a, w_m, w_b, hh, h)
    a2, m2, b2, _, _ = _ref_joint_3sc(hp[HP_Q_HOME + 2], hp[HP_AMP + 2], om2, ph2, math.sin(ph2),
                                      math.cos(ph2), w_a, w_m, w_b, hh, h)
    return (a0, a1, a2), (m0, m1, m2), (b0, b1, b2)


# The free-motion reference's phases carried from one RK4 step to the next
# (:func:`human_reference_q3_carry`), at ``base`` in the caller's scratch array:
HREF_PH = 0       # 3: the phases the carried sines are of (the next step's start)
HREF_SC = 3       # 6: sin, cos of those phases, per joint
HREF_N = 9        # steps since the last libm evaluation; 0: nothing carried
HREF_SIZE = 10
# Carried at most this many steps, then libm again: each angle addition is exact to about
# an ulp, so the carried sines stay within ~HREF_RESYNC ulp of libm's (tests/test_operator.py).
HREF_RESYNC = 64
# A carried phase is used when it is within this relative distance of the step's own
# phase om t + phase (the two differ by the rounding of that product and sum, a few ulp).
HREF_PHASE_RTOL = 1e-14


@model_helper
def _carried_sincos(c, k, ph, ok):
    """(sin ph, cos ph): the carried pair of joint k if ``ok``, else libm."""
    if ok:
        return c[k + HREF_SC + 0], c[k + HREF_SC + 1]
    return math.sin(ph), math.cos(ph)


@model_helper
def human_reference_q3_carry(t, hh, h, hp, c, base):
    """:func:`human_reference_q3` for a caller that steps on in time: the sines and cosines
    of the phases at t + h (which the angle addition gives anyway) are kept in
    ``c[base:base + HREF_SIZE]`` and used as the next step's start values when that step's
    phases are the carried ones (to ~1e-14 relative), instead of three libm sincos; every
    :data:`HREF_RESYNC` steps, on any jump in time or change of parameters, and with a
    zeroed ``c``, libm again. Same values as :func:`human_reference_q3` to a few ulp."""
    if int(hp[HP_SCENARIO]) != SCENARIO_FREE:
        return human_reference_q3(t, hh, h, hp)
    w_a, w_m, w_b = _ref_weights3(t, hh, h, hp)
    om0, om1, om2, ph0, ph1, ph2 = _ref_phases(t, hp)
    n = c[base + HREF_N]
    ok = (n > 0.0 and n < HREF_RESYNC
          and abs(ph0 - c[base + HREF_PH]) <= HREF_PHASE_RTOL * (1.0 + abs(ph0))
          and abs(ph1 - c[base + HREF_PH + 1]) <= HREF_PHASE_RTOL * (1.0 + abs(ph1))
          and abs(ph2 - c[base + HREF_PH + 2]) <= HREF_PHASE_RTOL * (1.0 + abs(ph2)))
    s0, k0 = _carried_sincos(c, base, ph0, ok)
    s1, k1 = _carried_sincos(c, base + 2, ph1, ok)
    s2, k2 = _carried_sincos(c, base + 4, ph2, ok)
    a0, m0, b0, sb0, cb0 = _ref_joint_3sc(hp[HP_Q_HOME], hp[HP_AMP], om0, ph0, s0, k0,
                                          w_a, w_m, w_b, hh, h)
    a1, m1, b1, sb1, cb1 = _ref_joint_3sc(hp[HP_Q_HOME + 1], hp[HP_AMP + 1], om1, ph1, s1, k1,
                                          w_a, w_m, w_b, hh, h)
    a2, m2, b2, sb2, cb2 = _ref_joint_3sc(hp[HP_Q_HOME + 2], hp[HP_AMP + 2], om2, ph2, s2, k2,
                                          w_a, w_m, w_b, hh, h)
    c[base + HREF_PH] = ph0 + om0 * h
    c[base + HREF_PH + 1] = ph1 + om1 * h
    c[base + HREF_PH + 2] = ph2 + om2 * h
    c[base + HREF_SC] = sb0
    c[base + HREF_SC + 1] = cb0
    c[base + HREF_SC + 2] = sb1
    c[base + HREF_SC + 3] = cb1
    c[base + HREF_SC + 4] = sb2
    c[base + HREF_SC + 5] = cb2
    c[base + HREF_N] = n + 1.0 if ok else 1.0
    return (a0, a1, a2), (m0, m1, m2), (b0, b1, b2)


@model_kernel
def table_reference(n, dt, hp, out):
    """q_ref at the n ticks t = k dt of a knot-table reference (kind :data:`OP_TABLE`) into
    ``out`` (3, n) [rad]: :func:`human_reference_q`, tick by tick (the metrics' q_ref)."""
    for k in range(n):
        q0, q1, q2 = human_reference_q(k * dt, hp)
        out[0, k] = q0
        out[1, k] = q1
        out[2, k] = q2


@model_helper
def wall_torque(q1, qd1, ep):
    """Wall reaction tau_e1 >= 0 on joint 1, N m (zero off contact; the wall only pushes)."""
    pen = q1 - ep[EP_Q_WALL]
    if pen <= 0.0:
        return 0.0
    f = ep[EP_K_WALL] * pen + ep[EP_D_WALL] * qd1
    return f if f > 0.0 else 0.0


@njit(_nrt=False)
def external_torque(kind, t, q, qd, ext_p, out):
    """External torque as it enters the plant's right-hand side of (1)-(2).

    Parameters
    ----------
    kind : int
        ``EXT_NONE`` (out = 0), ``EXT_HUMAN`` (out = tau_h = K_h (q_ref(t) - q) - B_h q'),
        ``EXT_WALL`` (out = -tau_e, tau_e = [tau_e1, 0, 0] >= 0).
    t : float
        Time, s.
    q, qd : ndarray, shape (>=3,)
        Joint angles (rad) and velocities (rad/s).
    ext_p : ndarray
        Human (``HP_*``) or wall (``EP_*``) parameters, as ``kind`` requires.
    out : ndarray, shape (3,)
        Receives the torque, N m.
    """
    if kind == EXT_HUMAN:
        for j in range(3):
            qr, qdr = _human_ref_joint(t, ext_p, j)
            out[j] = ext_p[HP_KH + j] * (qr - q[j]) - ext_p[HP_BH + j] * qd[j]
    elif kind == EXT_WALL:
        out[0] = -wall_torque(q[0], qd[0], ext_p)
        out[1] = 0.0
        out[2] = 0.0
    else:
        out[0] = 0.0
        out[1] = 0.0
        out[2] = 0.0
