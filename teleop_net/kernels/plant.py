"""3-DOF PHANToM-type plant, equations (1)-(2) of the seed paper.

    M(q) q'' + C(q, q') q' + g(q) + F q' + f_c(q') = tau_m + tau_h      (1, master)
    M(q) q'' + C(q, q') q' + g(q) + F q' + f_c(q') = tau_s - tau_e      (2, slave)

with q = [q1 base yaw, q2 upper arm, q3 lower arm (absolute angle through the
parallelogram)], in rad. M(q) and g(q) are the closed form of Cavusoglu, Feygin, Tendick,
"A critical study of the mechanical and electrical properties of the PHANToM haptic
interface and improvements for high performance control", Presence 11(6), 2002, for the
PHANToM 1.5 (see ``docs/model.md`` section 1).
C(q, q') is derived from M by Christoffel symbols of the first kind, so that
M' - 2C is skew-symmetric (property P2) and M' = C + C^T.

Besides (1)-(2), the plant has mechanical hard stops (a one-sided spring-damper beyond
each joint limit) and actuator torque saturation; both are physics, not control.

All functions here are ``@njit`` kernels over float64 arrays; none allocates, validates,
or does I/O. Parameter layout: a flat float64 vector indexed by the ``PP_*`` constants
below; :func:`teleop_net.model.robots.make_plant_params` fills it.
"""

from __future__ import annotations

import math

import numpy as np

from teleop_net.jit import model_helper, model_kernel, njit
from teleop_net.kernels.fastmath import sincos_shift, smooth_sign_scaled
from teleop_net.kernels.operator import (
    EXT_HUMAN, EXT_WALL, HP_BH, HP_KH, HREF_SIZE, human_reference_q, human_reference_q3_carry,
    wall_torque,
)

# ---------------------------------------------------------------------------------------
# Plant parameter layout (pp). Masses in kg, inertias in kg m^2, lengths in m (names as in
# Cavusoglu et al. 2002: link a = lower arm, c = upper-arm drive link, be = upper arm with
# motor-side parts, df = lower-arm parallelogram part with counterweight).
# ---------------------------------------------------------------------------------------
PP_MA = 0
PP_MC = 1
PP_MBE = 2
PP_MDF = 3
PP_IAXX = 4
PP_IAYY = 5
PP_IAZZ = 6
PP_ICXX = 7
PP_ICYY = 8
PP_ICZZ = 9
PP_IBEXX = 10
PP_IBEYY = 11
PP_IBEZZ = 12
PP_IDFXX = 13
PP_IDFYY = 14
PP_IDFZZ = 15
PP_IBASEYY = 16
PP_L1 = 17
PP_L2 = 18
PP_L3 = 19
PP_L5 = 20
PP_L6 = 21
PP_G0 = 22  # gravitational acceleration, m/s^2
PP_FV = 23  # viscous friction F (diagonal), 3 entries, N m s/rad
PP_FC = 26  # Coulomb friction level, 3 entries, N m
PP_V0 = 29  # Coulomb smoothing velocity v0 in tanh(q'/v0), rad/s
PP_TAU_MAX = 30  # actuator torque limit per joint, 3 entries, N m
PP_Q_MIN = 33  # lower joint limit, 3 entries, rad
PP_Q_MAX = 36  # upper joint limit, 3 entries, rad
PP_K_STOP = 39  # hard-stop stiffness, N m/rad
PP_D_STOP = 40  # hard-stop damping, N m s/rad
N_PLANT_PARAMS = 41

N_DOF = 3

# Forward-dynamics scratch layout (inside `work`).
_FD_M = 0  # 9: mass matrix, row-major
_FD_C = 9  # 9: Coriolis matrix, row-major
_FD_G = 18  # 3: gravity
_FD_F = 21  # 3: friction
_FD_LIM = 24  # 3: hard-stop torque
_FD_RHS = 27  # 3: right-hand side
FD_WORK_SIZE = 30

# plant_step scratch layout: forward-dynamics scratch, then RK4 stages.
_PS_K = FD_WORK_SIZE  # 4 x 6: RK4 stage derivatives
_PS_X0 = _PS_K + 24  # 6: state at substep start
_PS_XS = _PS_X0 + 6  # 6: stage state
_PS_QDD = _PS_XS + 6  # 3: stage acceleration
_PS_EXT = _PS_QDD + 3  # 3: stage external torque
# The human reference's phases, carried from one RK4 step to the next
# (operator.human_reference_q3_carry: HREF_SIZE = 10 entries; zero: nothing carried).
PS_HREF = _PS_EXT + 3
# The friction torques at the start state, if the caller has them (plant_step's RK4 stage 1
# takes them instead of evaluating three tanh): 3 torques, then the flag that they are given
# (non-zero; plant_step clears it), then the velocities they are of (3, for the caller).
PS_FRIC = PS_HREF + 10
PS_FRIC_GIVEN = PS_FRIC + 3
PS_FRIC_V = PS_FRIC_GIVEN + 1
PLANT_WORK_SIZE = PS_FRIC_V + 3
# What plant_step leaves in its scratch (an output, like ext_out): sin q1, cos q1, sin q2,
# cos q2 of the end state (0-based joints), for the force observer that samples that state.
PS_END_TRIG = 0


def make_plant_work() -> np.ndarray:
    """Allocate the scratch array `plant_step` / `forward_dynamics` need.

    Returns
    -------
    numpy.ndarray
        Zeroed float64 array of length :data:`PLANT_WORK_SIZE`.
    """
    return np.zeros(PLANT_WORK_SIZE)


# ---------------------------------------------------------------------------------------
# Closed-form coefficients of M(q) and g(q) (Cavusoglu et al. 2002)
#   M11 = a0 + a1 cos 2q2 + a2 cos 2q3 + a3 cos q2 sin q3
#   M22 = b22, M33 = b33, M23 = M32 = -a3/2 sin(q2 - q3), M12 = M13 = 0
#   g2 = G2 cos q2, g3 = G3 sin q3, g1 = 0
# ---------------------------------------------------------------------------------------
@model_helper
def _m_coeffs(pp):
    ma = pp[PP_MA]
    mc = pp[PP_MC]
    l1 = pp[PP_L1]
    l2 = pp[PP_L2]
    l3 = pp[PP_L3]
    a0 = 0.125 * (
        4.0 * pp[PP_IAYY]
        + 4.0 * pp[PP_IAZZ]
        + 8.0 * pp[PP_IBASEYY]
        + 4.0 * pp[PP_IBEYY]
        + 4.0 * pp[PP_IBEZZ]
        + 4.0 * pp[PP_ICYY]
        + 4.0 * pp[PP_ICZZ]
        + 4.0 * pp[PP_IDFYY]
        + 4.0 * pp[PP_IDFZZ]
        + 4.0 * l1 * l1 * ma
        + l2 * l2 * ma
        + l1 * l1 * mc
        + 4.0 * l3 * l3 * mc
    )
    a1 = 0.125 * (
        4.0 * pp[PP_IBEYY]
        - 4.0 * pp[PP_IBEZZ]
        + 4.0 * pp[PP_ICYY]
        - 4.0 * pp[PP_ICZZ]
        + l1 * l1 * (4.0 * ma + mc)
    )
    a2 = 0.125 * (
        4.0 * pp[PP_IAYY]
        - 4.0 * pp[PP_IAZZ]
        + 4.0 * pp[PP_IDFYY]
        - 4.0 * pp[PP_IDFZZ]
        - l2 * l2 * ma
        - 4.0 * l3 * l3 * mc
    )
    a3 = l1 * (l2 * ma + l3 * mc)
    b22 = pp[PP_IBEXX] + pp[PP_ICXX] + l1 * l1 * ma + 0.25 * l1 * l1 * mc
    b33 = pp[PP_IAXX] + pp[PP_IDFXX] + 0.25 * l2 * l2 * ma + l3 * l3 * mc
    return a0, a1, a2, a3, b22, b33


@model_helper
def _g_coeffs(pp):
    g0 = pp[PP_G0]
    G2 = 0.5 * g0 * (2.0 * pp[PP_L1] * pp[PP_MA] + 2.0 * pp[PP_L5] * pp[PP_MBE] + pp[PP_L1] * pp[PP_MC])
    G3 = 0.5 * g0 * (pp[PP_L2] * pp[PP_MA] + 2.0 * pp[PP_L3] * pp[PP_MC] - 2.0 * pp[PP_L6] * pp[PP_MDF])
    return G2, G3


@model_helper
def plant_coeffs(pp):
    """The eight model coefficients (a0, a1, a2, a3, b22, b33, G2, G3) of M(q) and g(q).

    Computed once per :func:`plant_step` call (not once per RK4 stage); ``pp`` may be
    edited between calls (tests zero gravity or friction), so nothing is cached in it.
    """
    a0, a1, a2, a3, b22, b33 = _m_coeffs(pp)
    G2, G3 = _g_coeffs(pp)
    return a0, a1, a2, a3, b22, b33, G2, G3


@model_helper
def _model_terms_sc(s2, c2, s3, c3, co):
    """M11, M23, dM11/dq2, dM11/dq3, dM23/dq2, g2, g3 from s_i = sin q_i, c_i = cos q_i.

    Exact trigonometric identities replace the separate libm calls of the printed form:
    cos 2q = c^2 - s^2, sin 2q = 2 s c, sin(q2 - q3) = s2 c3 - c2 s3,
    cos(q2 - q3) = c2 c3 + s2 s3 (the results agree with the printed form to a few ulp,
    see tests/test_plant.py).
    """
    a0, a1, a2, a3, b22, b33, G2, G3 = co
    m11 = a0 + a1 * (c2 * c2 - s2 * s2) + a2 * (c3 * c3 - s3 * s3) + a3 * c2 * s3
    m23 = -0.5 * a3 * (s2 * c3 - c2 * s3)
    dm2 = -2.0 * a1 * (2.0 * s2 * c2) - a3 * s2 * s3  # dM11/dq2
    dm3 = -2.0 * a2 * (2.0 * s3 * c3) + a3 * c2 * c3  # dM11/dq3
    dn = -0.5 * a3 * (c2 * c3 + s2 * s3)  # dM23/dq2 (= -dM23/dq3)
    return m11, m23, dm2, dm3, dn, G2 * c2, G3 * s3


@model_helper
def _model_terms(q2, q3, co):
    """:func:`_model_terms_sc` at (q2, q3): one sin/cos per angle (LLVM pairs them into a
    ``sincos``), four libm calls instead of the printed form's fourteen."""
    return _model_terms_sc(math.sin(q2), math.cos(q2), math.sin(q3), math.cos(q3), co)




@model_helper
def _stop_torque(q, qd, qmin, qmax, k, d):
    """Hard-stop torque of one joint (see :func:`joint_limit_torque`)."""
    tau = 0.0
    if q > qmax:
        tau = -k * (q - qmax) - d * qd
        if tau > 0.0:
            tau = 0.0
    elif q < qmin:
        tau = k * (qmin - q) - d * qd
        if tau < 0.0:
            tau = 0.0
    return tau


@njit(_nrt=False)
def mass_matrix(q, pp, M_out):
    """Inertia matrix M(q) of (1)-(2), closed form of Cavusoglu et al. (2002).

    Parameters
    ----------
    q : ndarray, shape (>=3,)
        Joint angles [q1, q2, q3], rad (only the first three entries are read).
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Plant parameters (``PP_*``).
    M_out : ndarray, shape (9,)
        Receives M(q), kg m^2, row-major (view a (3, 3) array with ``.reshape(9)``).
    """
    co = plant_coeffs(pp)
    m11, m23, _, _, _, _, _ = _model_terms(q[1], q[2], co)
    M = M_out
    M[0] = m11
    M[1] = 0.0
    M[2] = 0.0
    M[3] = 0.0
    M[4] = co[4]
    M[5] = m23
    M[6] = 0.0
    M[7] = m23
    M[8] = co[5]


@njit(_nrt=False)
def coriolis_matrix(q, qd, pp, C_out):
    """Coriolis/centrifugal matrix C(q, q') by Christoffel symbols of the first kind.

    C_kj = sum_i c_ijk q'_i,  c_ijk = (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) / 2,
    so that M' = C + C^T and M' - 2C is skew-symmetric (property P2).
    With M11' terms m2 = dM11/dq2, m3 = dM11/dq3 and n = dM23/dq2 = -dM23/dq3:
    C = [[(m2 q2' + m3 q3')/2, m2 q1'/2, m3 q1'/2],
         [-m2 q1'/2, 0, -n q3'],
         [-m3 q1'/2, n q2', 0]].

    Parameters
    ----------
    q, qd : ndarray, shape (>=3,)
        Joint angles (rad) and velocities (rad/s).
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Plant parameters.
    C_out : ndarray, shape (9,)
        Receives C(q, q'), kg m^2/s, row-major.
    """
    _, _, m2, m3, n, _, _ = _model_terms(q[1], q[2], plant_coeffs(pp))
    C = C_out
    C[0] = 0.5 * (m2 * qd[1] + m3 * qd[2])
    C[1] = 0.5 * m2 * qd[0]
    C[2] = 0.5 * m3 * qd[0]
    C[3] = -0.5 * m2 * qd[0]
    C[4] = 0.0
    C[5] = -n * qd[2]
    C[6] = -0.5 * m3 * qd[0]
    C[7] = n * qd[1]
    C[8] = 0.0


@njit(_nrt=False)
def gravity(q, pp, g_out):
    """Gravity torque g(q) of (1)-(2): g1 = 0, g2 = G2 cos q2, g3 = G3 sin q3.

    G2 = g0 (2 l1 ma + 2 l5 mbe + l1 mc)/2, G3 = g0 (l2 ma + 2 l3 mc - 2 l6 mdf)/2.
    The potential is V(q) = G2 sin q2 - G3 cos q3 (J), see :func:`potential_energy`.

    Parameters
    ----------
    q : ndarray, shape (>=3,)
        Joint angles, rad.
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Plant parameters.
    g_out : ndarray, shape (3,)
        Receives g(q), N m.
    """
    G2, G3 = _g_coeffs(pp)
    g_out[0] = 0.0
    g_out[1] = G2 * math.cos(q[1])
    g_out[2] = G3 * math.sin(q[2])


@njit(_nrt=False)
def potential_energy(q, pp):
    """Gravitational potential V(q) with dV/dq = g(q), J (zero at q2 = 0, q3 = pi/2)."""
    G2, G3 = _g_coeffs(pp)
    return G2 * np.sin(q[1]) - G3 * np.cos(q[2])


@njit(_nrt=False)
def kinetic_energy(x, pp, work):
    """Kinetic energy q'^T M(q) q' / 2 of state x = [q, q'], J.

    ``work`` needs at least 9 entries (receives M, row-major).
    """
    mass_matrix(x, pp, work[:9])
    e = 0.0
    for i in range(3):
        for j in range(3):
            e += x[3 + i] * work[3 * i + j] * x[3 + j]
    return 0.5 * e


@njit(_nrt=False)
def friction(qd, pp, f_out):
    """Friction F q' + f_c(q') of (1)-(2): viscous plus tanh-smoothed Coulomb.

    f_i = F_i q'_i + f_c,i tanh(q'_i / v0).

    Parameters
    ----------
    qd : ndarray, shape (>=3,)
        Joint velocities, rad/s.
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Plant parameters (``PP_FV``, ``PP_FC``, ``PP_V0``).
    f_out : ndarray, shape (3,)
        Receives the friction torque, N m (it enters the left side of (1)-(2)).
    """
    f_out[0], f_out[1], f_out[2] = friction3(qd[0], qd[1], qd[2], pp)


@model_helper
def friction3(v0, v1, v2, pp):
    """The friction torques of :func:`friction` at q' = (v0, v1, v2), as a tuple."""
    (a0, a1, a2), (b0, b1, b2) = friction_parts(v0, v1, v2, pp)
    return a0 + b0, a1 + b1, a2 + b2


@model_helper
def friction_parts(v0, v1, v2, pp):
    """The viscous (F q') and Coulomb (f_c tanh(q'/v0)) parts of :func:`friction3`, as two
    3-tuples."""
    k = 2.0 / pp[PP_V0]
    return ((pp[PP_FV] * v0, pp[PP_FV + 1] * v1, pp[PP_FV + 2] * v2),
            (pp[PP_FC] * smooth_sign_scaled(v0, k), pp[PP_FC + 1] * smooth_sign_scaled(v1, k),
             pp[PP_FC + 2] * smooth_sign_scaled(v2, k)))


@model_helper
def same_friction(pp_a, pp_b):
    """True when two plant parameter sets have the same friction parameters (F, f_c, v0)."""
    for i in range(3):
        if pp_a[PP_FV + i] != pp_b[PP_FV + i] or pp_a[PP_FC + i] != pp_b[PP_FC + i]:
            return False
    return pp_a[PP_V0] == pp_b[PP_V0]


@njit(_nrt=False)
def joint_limit_torque(q, qd, pp, out):
    """Hard-stop torque: a one-sided spring-damper beyond each joint limit.

    Beyond q_max: tau = min(0, -K (q - q_max) - D q'); below q_min:
    tau = max(0, K (q_min - q) - D q'); zero inside the limits. It only pushes the joint
    back (never pulls it into the stop). It enters the right side of (1)-(2).

    Parameters
    ----------
    q, qd : ndarray, shape (>=3,)
        Joint angles (rad) and velocities (rad/s).
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Plant parameters (``PP_Q_MIN``, ``PP_Q_MAX``, ``PP_K_STOP``, ``PP_D_STOP``).
    out : ndarray, shape (3,)
        Receives the hard-stop torque, N m.
    """
    k = pp[PP_K_STOP]
    d = pp[PP_D_STOP]
    for i in range(3):
        out[i] = _stop_torque(q[i], qd[i], pp[PP_Q_MIN + i], pp[PP_Q_MAX + i], k, d)


@njit(_nrt=False)
def saturate_torque(tau, pp, out):
    """Clip a motor torque command to the actuator limits |tau_i| <= tau_max,i.

    Parameters
    ----------
    tau : ndarray, shape (3,)
        Commanded joint torque, N m. NaN entries are replaced by 0 and counted as clipped.
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Plant parameters (``PP_TAU_MAX``).
    out : ndarray, shape (3,)
        Receives the applied torque, N m (may alias ``tau``).

    Returns
    -------
    int
        Number of joints whose command was clipped.
    """
    n = 0
    for i in range(3):
        lim = pp[PP_TAU_MAX + i]
        v = tau[i]
        if v != v:
            out[i] = 0.0
            n += 1
        elif v > lim:
            out[i] = lim
            n += 1
        elif v < -lim:
            out[i] = -lim
            n += 1
        else:
            out[i] = v
    return n



assert PS_FRIC - PS_HREF == HREF_SIZE


@model_helper
def _accel(q0, q1, q2, v0, v1, v2, tau_motor, e0, e1, e2, pp, co):
    """q'' of (1)-(2) at one state, with the external torque (e0, e1, e2) given.

    M q'' = tau_motor + tau_ext + tau_lim - C q' - g - f, M = [[M11, 0, 0], [0, b22, M23],
    [0, M23, b33]] solved by its block structure (1x1 and 2x2; exact, M is SPD).
    """
    return _accel_sc(q0, q1, q2, v0, v1, v2, math.sin(q1), math.cos(q1), math.sin(q2),
                     math.cos(q2), tau_motor, e0, e1, e2, pp, co)


@model_helper
def _accel_sc(q0, q1, q2, v0, v1, v2, s1, c1, s2, c2, tau_motor, e0, e1, e2, pp, co):
    """:func:`_accel` with s1, c1, s2, c2 = sin/cos of q1, q2 given (q1, q2 are still used
    by the hard stops)."""
    # the Coulomb part subtracted last (it ends the chain through tanh)
    (f0, f1, f2), (fb0, fb1, fb2) = friction_parts(v0, v1, v2, pp)
    return _accel_scf(q0, q1, q2, v0, v1, v2, s1, c1, s2, c2, tau_motor, e0, e1, e2,
                      f0, f1, f2, fb0, fb1, fb2, pp, co)


@model_helper
def _accel_scf(q0, q1, q2, v0, v1, v2, s1, c1, s2, c2, tau_motor, e0, e1, e2, f0, f1, f2,
               fb0, fb1, fb2, pp, co):
    """:func:`_accel_sc` with the friction torques at (v0, v1, v2) given as two parts,
    f + fb (fb is subtracted last: the Coulomb term, whose tanh ends the longest chain;
    0.0 when f is the whole friction)."""
    m11, m23, m2, m3, n, g1, g2 = _model_terms_sc(s1, c1, s2, c2, co)
    b22 = co[4]
    b33 = co[5]
    k = pp[PP_K_STOP]
    d = pp[PP_D_STOP]
    l0 = _stop_torque(q0, v0, pp[PP_Q_MIN], pp[PP_Q_MAX], k, d)
    l1 = _stop_torque(q1, v1, pp[PP_Q_MIN + 1], pp[PP_Q_MAX + 1], k, d)
    l2 = _stop_torque(q2, v2, pp[PP_Q_MIN + 2], pp[PP_Q_MAX + 2], k, d)
    # C q' with C of coriolis_matrix (rows written out, same products)
    cqd0 = 0.5 * (m2 * v1 + m3 * v2) * v0 + 0.5 * m2 * v0 * v1 + 0.5 * m3 * v0 * v2
    cqd1 = -0.5 * m2 * v0 * v0 + 0.0 * v1 + (-n * v2) * v2
    cqd2 = -0.5 * m3 * v0 * v0 + (n * v1) * v1 + 0.0 * v2
    r0 = (tau_motor[0] + e0 + l0 - cqd0 - 0.0 - f0) - fb0
    r1 = (tau_motor[1] + e1 + l1 - cqd1 - g1 - f1) - fb1
    r2 = (tau_motor[2] + e2 + l2 - cqd2 - g2 - f2) - fb2
    # the reciprocals depend on the angles only, which each RK4 stage knows before its
    # velocities (whose friction tanh are the long chain): multiplying by them keeps the
    # two divisions off that chain (x * (1/y) is within an ulp of x / y)
    inv_m11 = 1.0 / m11
    inv_det = 1.0 / (b22 * b33 - m23 * m23)
    return r0 * inv_m11, (b33 * r1 - m23 * r2) * inv_det, (b22 * r2 - m23 * r1) * inv_det


@model_helper
def _ext(kind, q0, q1, q2, v0, v1, v2, ext_p, qr):
    """External torque as it enters the right side; ``qr`` the human reference at t."""
    if kind == EXT_HUMAN:
        return (ext_p[HP_KH] * (qr[0] - q0) - ext_p[HP_BH] * v0,
                ext_p[HP_KH + 1] * (qr[1] - q1) - ext_p[HP_BH + 1] * v1,
                ext_p[HP_KH + 2] * (qr[2] - q2) - ext_p[HP_BH + 2] * v2)
    if kind == EXT_WALL:
        return -wall_torque(q0, v0, ext_p), 0.0, 0.0
    return 0.0, 0.0, 0.0


@model_helper
def _qref(kind, t, ext_p):
    if kind == EXT_HUMAN:
        return human_reference_q(t, ext_p)
    return 0.0, 0.0, 0.0


@model_helper
def _qref3(kind, t, hh, h, ext_p, work):
    """The human reference at t, t + hh, t + h (zeros for the other kinds); its phases
    carried in ``work[PS_HREF:]`` from step to step."""
    if kind == EXT_HUMAN:
        return human_reference_q3_carry(t, hh, h, ext_p, work, PS_HREF)
    z = (0.0, 0.0, 0.0)
    return z, z, z


@njit(_nrt=False)
def forward_dynamics(t, x, tau_motor, pp, ext_kind, ext_p, qdd_out, work, ext_out):
    """Joint acceleration of (1)-(2): M q'' = tau_motor + tau_ext + tau_lim - C q' - g - f.

    Parameters
    ----------
    t : float
        Time, s (the human reference is a function of time).
    x : ndarray, shape (6,)
        State [q (rad), q' (rad/s)].
    tau_motor : ndarray, shape (3,)
        Applied (already saturated) motor torque, N m.
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Plant parameters.
    ext_kind : int
        External model (``EXT_NONE``, ``EXT_HUMAN``, ``EXT_WALL`` of
        :mod:`teleop_net.kernels.operator`).
    ext_p : ndarray
        Parameters of the external model (human ``HP_*`` or wall ``EP_*``).
    qdd_out : ndarray, shape (3,)
        Receives q'', rad/s^2.
    work : ndarray, shape (>= FD_WORK_SIZE,)
        Scratch (unused since the fused evaluation; kept for the signature).
    ext_out : ndarray, shape (3,)
        Receives the external torque as it enters the right side: +tau_h (master) or
        -tau_e (slave), N m.
    """
    co = plant_coeffs(pp)
    qr = _qref(ext_kind, t, ext_p)
    e0, e1, e2 = _ext(ext_kind, x[0], x[1], x[2], x[3], x[4], x[5], ext_p, qr)
    a0, a1, a2 = _accel(x[0], x[1], x[2], x[3], x[4], x[5], tau_motor, e0, e1, e2, pp, co)
    ext_out[0] = e0
    ext_out[1] = e1
    ext_out[2] = e2
    qdd_out[0] = a0
    qdd_out[1] = a1
    qdd_out[2] = a2


@model_kernel
def plant_step(t, x, tau_motor, pp, ext_kind, ext_p, dt, n_sub, work, ext_out):
    """Advance the plant state in place by one controller tick with RK4 substeps.

    The motor torque is held constant over the tick (zero-order hold, as a 1 kHz controller
    does); the external (human or wall) and hard-stop torques are physics and are
    re-evaluated at every RK4 stage. The model coefficients are computed once per call;
    the human reference and the sines/cosines of the stage angles once per substep, at its
    start, and at the later stage times/angles by angle addition (:func:`sincos_shift`,
    exact to round-off): the same RK4, 2 instead of 8 libm sincos per substep. The human
    reference's phase sines are carried from each substep to the next in ``work``
    (:func:`~teleop_net.kernels.operator.human_reference_q3_carry`), libm every 64.

    Parameters
    ----------
    t : float
        Time at the start of the tick, s.
    x : ndarray, shape (6,)
        State [q (rad), q' (rad/s)], updated in place to time t + dt.
    tau_motor : ndarray, shape (3,)
        Applied (already saturated) motor torque, N m.
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Plant parameters.
    ext_kind : int
        External model kind (``EXT_*``).
    ext_p : ndarray
        External model parameters.
    dt : float
        Tick length, s.
    n_sub : int
        Number of RK4 substeps (>= 1).
    work : ndarray, shape (>= PLANT_WORK_SIZE,)
        Scratch; receives sin x[1], cos x[1], sin x[2], cos x[2] of the end state in
        ``work[PS_END_TRIG:PS_END_TRIG + 4]`` (for :func:`force_observer_step_sc`), and
        carries the human reference's phases in ``work[PS_HREF:]`` (keep one array per
        plant across calls; a zeroed one is always valid). If ``work[PS_FRIC_GIVEN]`` is
        non-zero, ``work[PS_FRIC:PS_FRIC + 3]`` is taken as the friction torque at ``x``
        (:func:`friction3` of ``pp``, e.g. from the force observer, which evaluates it
        there); the flag is cleared on return.
    ext_out : ndarray, shape (3,)
        Receives the tick average of the external torque as it enters the right side
        (+tau_h for the master, -tau_e for the slave), N m, averaged with the RK4 weights,
        i.e. the torque whose impulse the integrator actually applied.
    """
    co = plant_coeffs(pp)
    h = dt / n_sub
    hh = 0.5 * h
    h6 = h / 6.0
    w1 = 1.0 / (6.0 * n_sub)
    w2 = 2.0 * w1
    q0, q1, q2, v0, v1, v2 = x[0], x[1], x[2], x[3], x[4], x[5]
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    sn1 = 0.0
    cs1 = 1.0
    sn2 = 0.0
    cs2 = 1.0
    for s in range(n_sub):
        ts = t + s * h
        qr_a, qr_m, qr_b = _qref3(ext_kind, ts, hh, h, ext_p, work)
        sa1 = math.sin(q1)
        ca1 = math.cos(q1)
        sa2 = math.sin(q2)
        ca2 = math.cos(q2)
        # stage 1 at (ts, x0); the caller may give the friction at the start state
        e0, e1, e2 = _ext(ext_kind, q0, q1, q2, v0, v1, v2, ext_p, qr_a)
        if s == 0 and work[PS_FRIC_GIVEN] != 0.0:
            f0, f1, f2 = work[PS_FRIC], work[PS_FRIC + 1], work[PS_FRIC + 2]
        else:
            f0, f1, f2 = friction3(v0, v1, v2, pp)
        a10, a11, a12 = _accel_scf(q0, q1, q2, v0, v1, v2, sa1, ca1, sa2, ca2, tau_motor,
                                   e0, e1, e2, f0, f1, f2, 0.0, 0.0, 0.0, pp, co)
        s0 += w1 * e0
        s1 += w1 * e1
        s2 += w1 * e2
        # stage 2 at ts + h/2, x0 + h/2 k1
        d1, d2 = hh * v1, hh * v2
        y0, y1, y2 = q0 + hh * v0, q1 + d1, q2 + d2
        u0, u1, u2 = v0 + hh * a10, v1 + hh * a11, v2 + hh * a12
        sb1, cb1 = sincos_shift(sa1, ca1, q1, d1)
        sb2, cb2 = sincos_shift(sa2, ca2, q2, d2)
        e0, e1, e2 = _ext(ext_kind, y0, y1, y2, u0, u1, u2, ext_p, qr_m)
        a20, a21, a22 = _accel_sc(y0, y1, y2, u0, u1, u2, sb1, cb1, sb2, cb2, tau_motor,
                                  e0, e1, e2, pp, co)
        s0 += w2 * e0
        s1 += w2 * e1
        s2 += w2 * e2
        k20, k21, k22 = u0, u1, u2
        # stage 3 at ts + h/2, x0 + h/2 k2
        d1, d2 = hh * k21, hh * k22
        y0, y1, y2 = q0 + hh * k20, q1 + d1, q2 + d2
        u0, u1, u2 = v0 + hh * a20, v1 + hh * a21, v2 + hh * a22
        sb1, cb1 = sincos_shift(sa1, ca1, q1, d1)
        sb2, cb2 = sincos_shift(sa2, ca2, q2, d2)
        e0, e1, e2 = _ext(ext_kind, y0, y1, y2, u0, u1, u2, ext_p, qr_m)
        a30, a31, a32 = _accel_sc(y0, y1, y2, u0, u1, u2, sb1, cb1, sb2, cb2, tau_motor,
                                  e0, e1, e2, pp, co)
        s0 += w2 * e0
        s1 += w2 * e1
        s2 += w2 * e2
        k30, k31, k32 = u0, u1, u2
        # stage 4 at ts + h, x0 + h k3
        d1, d2 = h * k31, h * k32
        y0, y1, y2 = q0 + h * k30, q1 + d1, q2 + d2
        u0, u1, u2 = v0 + h * a30, v1 + h * a31, v2 + h * a32
        sb1, cb1 = sincos_shift(sa1, ca1, q1, d1)
        sb2, cb2 = sincos_shift(sa2, ca2, q2, d2)
        e0, e1, e2 = _ext(ext_kind, y0, y1, y2, u0, u1, u2, ext_p, qr_b)
        a40, a41, a42 = _accel_sc(y0, y1, y2, u0, u1, u2, sb1, cb1, sb2, cb2, tau_motor,
                                  e0, e1, e2, pp, co)
        s0 += w1 * e0
        s1 += w1 * e1
        s2 += w1 * e2
        # combine: K1 = (v, a1), K2 = (k2, a2), K3 = (k3, a3), K4 = (u, a4)
        d1 = h6 * (v1 + 2.0 * k21 + 2.0 * k31 + u1)
        d2 = h6 * (v2 + 2.0 * k22 + 2.0 * k32 + u2)
        sn1, cs1 = sincos_shift(sa1, ca1, q1, d1)     # end state, for the observer
        sn2, cs2 = sincos_shift(sa2, ca2, q2, d2)
        q0 = q0 + h6 * (v0 + 2.0 * k20 + 2.0 * k30 + u0)
        q1 = q1 + d1
        q2 = q2 + d2
        v0 = v0 + h6 * (a10 + 2.0 * a20 + 2.0 * a30 + a40)
        v1 = v1 + h6 * (a11 + 2.0 * a21 + 2.0 * a31 + a41)
        v2 = v2 + h6 * (a12 + 2.0 * a22 + 2.0 * a32 + a42)
    x[0] = q0
    x[1] = q1
    x[2] = q2
    x[3] = v0
    x[4] = v1
    x[5] = v2
    ext_out[0] = s0
    ext_out[1] = s1
    ext_out[2] = s2
    work[PS_END_TRIG] = sn1
    work[PS_END_TRIG + 1] = cs1
    work[PS_END_TRIG + 2] = sn2
    work[PS_END_TRIG + 3] = cs2
    work[PS_FRIC_GIVEN] = 0.0
