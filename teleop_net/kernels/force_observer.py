"""Momentum-based force observer: tau_h*, tau_e* as the controllers measure them
(model section 2, guided by (14)-(15)).

De Luca, Albu-Schaeffer, Haddadin, Hirzinger, "Collision detection and safe reaction with
the DLR-III lightweight manipulator arm", IROS 2006: with p = M(q) q',

    r = K_O (p - p(0) - int_0^t (tau_m + C^T q' - g - F q' - f_c + r) ds),

which gives r' = K_O (tau_ext - r): a first-order low pass of the generalized external
torque with cutoff K_O (rad/s). The nominal model is the plant's own parameters (ideal
conditions) unless the caller passes a perturbed set. [choice] The hard-stop torque is not
part of the motor command, so the observer sees it as external (as a real observer would);
this only matters while a joint is in its stop.

All kernels are ``@njit``, allocation-free, clock-free; ``make_*`` helpers (Python) build
the state and work arrays.
"""

from __future__ import annotations

import math

import numpy as np

from teleop_net.jit import model_helper, njit
from teleop_net.kernels.plant import _model_terms_sc, friction3, plant_coeffs

# Force-observer state layout (fo_state).
FO_I = 0  # 3: p(0) + int (tau_m + beta + r) dt, N m s
FO_R = 3  # 3: residual r = estimated external torque, N m
FO_BETA = 6  # 3: beta = C^T q' - g - f at the last sample, N m
FO_STATE_SIZE = 9
FO_WORK_SIZE = 27  # M, C, g, f (24) and beta at the new sample (3)

# Default observer gain (cutoff), rad/s: 100 rad/s = 16 Hz; a constant torque is within
# 5 % after ln(20)/K_O = 30 ms. Tustin discretization: stable for any K_O dt.
K_O_DEFAULT = 100.0


@model_helper
def _momentum_beta_sc(x, s2, c2, s3, c3, pp):
    """p = M(q) q' and beta = C(q, q')^T q' - g(q) - f(q'), and the friction f(q'), as three
    3-tuples, from the sines and cosines of q2, q3 (s2 = sin q[1], ..., as the plant step
    leaves them).

    The terms of :func:`~teleop_net.kernels.plant.mass_matrix`, ``coriolis_matrix``,
    ``gravity`` and ``friction`` from one evaluation of the shared model terms (the same
    products, without the intermediate arrays).
    """
    co = plant_coeffs(pp)
    v0 = x[3]
    v1 = x[4]
    v2 = x[5]
    m11, m23, m2, m3, n, g1, g2 = _model_terms_sc(s2, c2, s3, c3, co)
    f0, f1, f2 = friction3(v0, v1, v2, pp)
    # C of coriolis_matrix, row-major c00 .. c22
    c00 = 0.5 * (m2 * v1 + m3 * v2)
    c01 = 0.5 * m2 * v0
    c02 = 0.5 * m3 * v0
    c10 = -0.5 * m2 * v0
    c12 = -n * v2
    c20 = -0.5 * m3 * v0
    c21 = n * v1
    p = (m11 * v0 + 0.0 * v1 + 0.0 * v2,
         0.0 * v0 + co[4] * v1 + m23 * v2,
         0.0 * v0 + m23 * v1 + co[5] * v2)
    beta = ((c00 * v0 + c10 * v1 + c20 * v2) - 0.0 - f0,
            (c01 * v0 + 0.0 * v1 + c21 * v2) - g1 - f1,
            (c02 * v0 + c12 * v1 + 0.0 * v2) - g2 - f2)
    return p, beta, (f0, f1, f2)


@njit(_nrt=False)
def _momentum_beta(x, pp, p_out, beta_out, work):
    """p = M(q) q' and beta = C(q, q')^T q' - g(q) - f(q') into p_out, beta_out (``work``
    is not used)."""
    p, beta, _ = _momentum_beta_sc(x, math.sin(x[1]), math.cos(x[1]), math.sin(x[2]),
                                math.cos(x[2]), pp)
    for i in range(3):
        p_out[i] = p[i]
        beta_out[i] = beta[i]


@njit(_nrt=False)
def force_observer_init(fo_state, x, pp, work):
    """Reset the observer at state x = [q, q'] (r = 0, integral starts at p(0))."""
    _momentum_beta(x, pp, fo_state[FO_I:FO_I + 3], fo_state[FO_BETA:FO_BETA + 3], work)
    for i in range(3):
        fo_state[FO_R + i] = 0.0


def make_force_observer_state(x0, pp) -> np.ndarray:
    """Allocate and initialise a force-observer state at x0 = [q (rad), q' (rad/s)].

    Returns
    -------
    numpy.ndarray
        float64 array of length :data:`FO_STATE_SIZE`.
    """
    fo = np.zeros(FO_STATE_SIZE)
    force_observer_init(fo, np.ascontiguousarray(x0, dtype=np.float64), pp, np.zeros(FO_WORK_SIZE))
    return fo


def make_force_observer_work() -> np.ndarray:
    """Allocate the observer scratch array (length :data:`FO_WORK_SIZE`)."""
    return np.zeros(FO_WORK_SIZE)


@njit(_nrt=False)
def force_observer_step(fo_state, x, tau_motor, pp, dt, K_O, est_out, work):
    """One tick of the momentum observer; call after the plant tick, with the new state.

    Discretizes r' = K_O (p' - tau_m - beta - r) with the trapezoidal (Tustin) rule:
    tau_m is exact under the zero-order hold, beta = C^T q' - g - f is averaged over the
    tick's two end samples, and r is solved implicitly, so the update is stable for any
    K_O dt > 0.

    Parameters
    ----------
    fo_state : ndarray, shape (FO_STATE_SIZE,)
        Observer state (updated in place).
    x : ndarray, shape (6,)
        Plant state at the end of the tick [q (rad), q' (rad/s)].
    tau_motor : ndarray, shape (3,)
        Motor torque applied over the tick (after saturation), N m.
    pp : ndarray, shape (N_PLANT_PARAMS,)
        Nominal plant parameters.
    dt : float
        Tick length, s.
    K_O : float
        Observer gain (cutoff), rad/s.
    est_out : ndarray, shape (3,)
        Receives the estimated external torque as it enters the right side of (1)-(2)
        (tau_h* on the master; -tau_e* on the slave: the caller flips the sign), N m.
    work : ndarray, shape (>= FO_WORK_SIZE,)
        Scratch (not used since the fused evaluation; kept for the signature).
    """
    force_observer_step_sc(fo_state, x, math.sin(x[1]), math.cos(x[1]), math.sin(x[2]),
                           math.cos(x[2]), tau_motor, pp, dt, K_O, est_out)


@model_helper
def force_observer_step_sc(fo_state, x, s2, c2, s3, c3, tau_motor, pp, dt, K_O, est_out):
    """:func:`force_observer_step` with the sines and cosines of x[1], x[2] given: the plant
    step has them at its end state (``plant.PS_END_TRIG`` of its scratch), which is the
    state the observer samples, so the observer makes no libm sin/cos call of its own.
    Returns the friction f(q') of ``pp`` at x, which it evaluated (a 3-tuple, N m).
    """
    p, beta_new, fric = _momentum_beta_sc(x, s2, c2, s3, c3, pp)
    half = 0.5 * dt
    den = 1.0 + K_O * half
    for i in range(3):
        base = (
            fo_state[FO_I + i]
            + dt * (tau_motor[i] + 0.5 * (fo_state[FO_BETA + i] + beta_new[i]))
            + half * fo_state[FO_R + i]
        )
        r = K_O * (p[i] - base) / den
        fo_state[FO_I + i] = base + half * r
        fo_state[FO_R + i] = r
        fo_state[FO_BETA + i] = beta_new[i]
        est_out[i] = r
    return fric
