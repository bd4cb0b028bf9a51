"""Robot models as data: PHANToM-type 3-DOF plants in SI units.

The dynamic structure and the reference parameter set are those of the PHANToM 1.5 in
Cavusoglu, Feygin, Tendick, "A critical study of the mechanical and electrical properties
of the PHANToM haptic interface and improvements for high performance control",
Presence 11(6):555-568, 2002 (model.md section 1). The seed paper's master is a PHANToM
Omni and its slave a PHANToM Desktop; their numeric sets are not published in reach here,
so they are **[choice] geometrically scaled 1.5 sets**:

* every length (l1, l2, l3, l5, l6) times s,
* every mass times mu = s (slender links of about the same cross-section; the motors sit in
  the base and are not part of the moving links),
* every inertia times mu s^2 = s^3 (mass times length^2),

so M(q) scales exactly by s^3 and g(q) by s^2, with the same shape in q.

* Omni: s = 0.135 / 0.215 = 0.628 (its arm lengths are about 0.135 m). Its apparent tip mass
  M22 / l1^2 comes out at 33 g against the vendor's 45 g (which includes the motor rotors'
  reflected inertia, not in the link model): the right order.
* Desktop: s = 0.8 (a bit smaller than the 1.5: l1 = 0.172 m, l2 = 0.136 m).

Actuator limits: joint torque = vendor peak tip force x lever arm, with the lever l1 for
joints 1 and 2 (the tip is l1 from the yaw and shoulder axes at the home posture) and l2
for joint 3. Peak forces: Omni 3.3 N, Desktop 7.9 N, 1.5 8.5 N (SensAble data sheets).
For comparison, SensAble's OpenHaptics example ``CommandJointTorque.cpp`` clamps its joint
torques at 200/350/200 mN m.

Joint limits [choice]: about the mechanical range of these devices in the Cavusoglu angle
convention (q = 0: upper arm horizontal, lower arm vertical): |q1| <= 1.0 rad,
q2 in [-0.6, 1.2] rad, q3 in [-0.7, 1.0] rad; the parallelogram's coupling limit on q3 - q2
is not modelled. Hard stops: a one-sided spring-damper, 50 N m/rad and 0.05 N m s/rad
(stable at the 0.25 ms RK4 substep on the lightest joint, ~2e-4 kg m^2: omega h = 0.12).
"""

from __future__ import annotations

import numpy as np

from teleop_net.kernels.plant import (
    N_PLANT_PARAMS,
    PP_D_STOP,
    PP_FC,
    PP_FV,
    PP_G0,
    PP_IAXX,
    PP_IAYY,
    PP_IAZZ,
    PP_IBASEYY,
    PP_IBEXX,
    PP_IBEYY,
    PP_IBEZZ,
    PP_ICXX,
    PP_ICYY,
    PP_ICZZ,
    PP_IDFXX,
    PP_IDFYY,
    PP_IDFZZ,
    PP_K_STOP,
    PP_L1,
    PP_L2,
    PP_L3,
    PP_L5,
    PP_L6,
    PP_MA,
    PP_MBE,
    PP_MC,
    PP_MDF,
    PP_Q_MAX,
    PP_Q_MIN,
    PP_TAU_MAX,
    PP_V0,
)

G0 = 9.80665  # standard gravity, m/s^2

# PHANToM 1.5, Cavusoglu, Feygin, Tendick (2002), Table/eqs. of the dynamic model.
PHANTOM_1_5_MASSES = {  # kg
    PP_MA: 0.0202,  # link a (lower arm)
    PP_MC: 0.0249,  # link c (upper-arm drive link)
    PP_MBE: 0.2359,  # links b + e (upper arm and its motor-side parts)
    PP_MDF: 0.1906,  # links d + f (lower-arm parallelogram link and counterweight)
}
PHANTOM_1_5_INERTIAS = {  # kg m^2
    PP_IAXX: 0.4864e-4,
    PP_IAYY: 0.001843e-4,
    PP_IAZZ: 0.4864e-4,
    PP_ICXX: 0.959e-4,
    PP_ICYY: 0.959e-4,
    PP_ICZZ: 0.0051e-4,
    PP_IBEXX: 11.09e-4,
    PP_IBEYY: 10.06e-4,
    PP_IBEZZ: 0.591e-4,
    PP_IDFXX: 7.11e-4,
    PP_IDFYY: 0.629e-4,
    PP_IDFZZ: 6.246e-4,
    PP_IBASEYY: 11.87e-4,  # base (yaw) rotating part
}
PHANTOM_1_5_LENGTHS = {  # m
    PP_L1: 0.215,  # upper arm
    PP_L2: 0.170,  # lower arm
    PP_L3: 0.0325,  # drive-link offset
    PP_L5: -0.0368,  # centre of mass offset of b+e
    PP_L6: 0.0527,  # centre of mass offset of d+f
}

# Configurations: (length scale s, peak tip force N). Mass scale mu = s (see module doc).
PLANT_CONFIGS = {
    "phantom_1_5": (1.0, 8.5),  # reference set; 8.5 N peak (PHANToM Premium 1.5)
    "phantom_omni": (0.135 / 0.215, 3.3),  # master; 3.3 N peak (Omni data sheet)
    "phantom_desktop": (0.8, 7.9),  # slave; 7.9 N peak (Desktop data sheet)
}

VISCOUS_FRICTION = 5e-4  # F, N m s/rad, per joint (model.md section 1)
COULOMB_FRICTION = 0.01  # f_c level, N m, per joint (model.md section 1)
# Coulomb smoothing velocity, rad/s [choice]. The smoothed term has slope f_c/v0 at q' = 0,
# a damping acting on the lightest joint (~2e-4 kg m^2): with v0 = 0.05 the eigenvalue is
# f_c/(v0 J) ~ 1e3 1/s, |lambda h| = 1 even at one RK4 step per 1 ms tick (RK4 is stable to
# 2.8). v0 = 0.01 would give 5e3 1/s: unstable at one substep, marginal at two.
COULOMB_V0 = 0.05
Q_MIN = (-1.0, -0.6, -0.7)  # rad [choice, see module doc]
Q_MAX = (1.0, 1.2, 1.0)  # rad
K_STOP = 50.0  # hard-stop stiffness, N m/rad
D_STOP = 0.05  # hard-stop damping, N m s/rad


def plant_names() -> tuple[str, ...]:
    """Names accepted by :func:`make_plant_params`."""
    return tuple(PLANT_CONFIGS)


def make_plant_params(name: str) -> np.ndarray:
    """Plant parameter vector (``PP_*`` layout of :mod:`teleop_net.kernels.plant`).

    Parameters
    ----------
    name : str
        ``"phantom_omni"`` (master), ``"phantom_desktop"`` (slave) or ``"phantom_1_5"``
        (the published reference set).

    Returns
    -------
    numpy.ndarray
        float64 array of length ``N_PLANT_PARAMS``; SI units (kg, kg m^2, m, N m, rad).
    """
    try:
        s, f_peak = PLANT_CONFIGS[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r}; known: {', '.join(PLANT_CONFIGS)}") from None
    mu = s  # mass scale
    pp = np.zeros(N_PLANT_PARAMS)
    for k, v in PHANTOM_1_5_MASSES.items():
        pp[k] = mu * v
    for k, v in PHANTOM_1_5_INERTIAS.items():
        pp[k] = mu * s * s * v
    for k, v in PHANTOM_1_5_LENGTHS.items():
        pp[k] = s * v
    pp[PP_G0] = G0
    pp[PP_FV:PP_FV + 3] = VISCOUS_FRICTION
    pp[PP_FC:PP_FC + 3] = COULOMB_FRICTION
    pp[PP_V0] = COULOMB_V0
    l1, l2 = pp[PP_L1], pp[PP_L2]
    pp[PP_TAU_MAX:PP_TAU_MAX + 3] = (f_peak * l1, f_peak * l1, f_peak * l2)  # N m
    pp[PP_Q_MIN:PP_Q_MIN + 3] = Q_MIN
    pp[PP_Q_MAX:PP_Q_MAX + 3] = Q_MAX
    pp[PP_K_STOP] = K_STOP
    pp[PP_D_STOP] = D_STOP
    return pp


def min_joint_inertia(pp: np.ndarray, n_grid: int = 9) -> float:
    """Smallest eigenvalue of M(q) over a grid of the joint range [kg m^2].

    The sampled-data stability of a velocity feedback gain D on this plant under a
    zero-order hold of period h needs D < 2 J/h with J this value (model.md section 13).
    """
    from teleop_net.kernels.plant import PP_Q_MAX, PP_Q_MIN, mass_matrix

    lo, hi = pp[PP_Q_MIN:PP_Q_MIN + 3], pp[PP_Q_MAX:PP_Q_MAX + 3]
    M = np.zeros(9)
    best = np.inf
    for q2 in np.linspace(lo[1], hi[1], n_grid):
        for q3 in np.linspace(lo[2], hi[2], n_grid):
            mass_matrix(np.array([0.0, q2, q3]), pp, M)
            best = min(best, float(np.linalg.eigvalsh(M.reshape(3, 3)).min()))
    return best
