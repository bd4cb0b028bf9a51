"""Plant kernels (1)-(2): naive references, property P2, energy, integrator accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

import naive_plant as N
from teleop_net.kernels import fastmath as FM
from teleop_net.kernels import operator as O
from teleop_net.kernels import plant as P
from teleop_net.model.robots import make_plant_params, plant_names

NAMES = ["phantom_omni", "phantom_desktop", "phantom_1_5"]
DT = 1e-3  # controller tick, s
N_SUB = 4  # RK4 substeps per tick in these unit tests (controllers.py default n_sub: 2)


def _random_q(pp, rng):
    return rng.uniform(pp[P.PP_Q_MIN:P.PP_Q_MIN + 3], pp[P.PP_Q_MAX:P.PP_Q_MAX + 3])


def _conservative(pp, g0=0.0):
    """Copy of pp without friction and hard stops (limits far away), gravity g0."""
    p = pp.copy()
    p[P.PP_G0] = g0
    p[P.PP_FV:P.PP_FV + 3] = 0.0
    p[P.PP_FC:P.PP_FC + 3] = 0.0
    p[P.PP_Q_MIN:P.PP_Q_MIN + 3] = -1e3
    p[P.PP_Q_MAX:P.PP_Q_MAX + 3] = 1e3
    return p


def test_plant_names_and_unknown():
    assert set(NAMES) == set(plant_names())
    with pytest.raises(ValueError):
        make_plant_params("phantom_premium_3")
    for n in NAMES:
        pp = make_plant_params(n)
        assert pp.shape == (P.N_PLANT_PARAMS,) and np.all(np.isfinite(pp))


def test_scaling_is_consistent():
    """Omni/Desktop M(q) are the 1.5's times s^3 and g(q) times s^2 (robots.py)."""
    ref = make_plant_params("phantom_1_5")
    rng = np.random.default_rng(0)
    for name, s in [("phantom_omni", 0.135 / 0.215), ("phantom_desktop", 0.8)]:
        pp = make_plant_params(name)
        assert pp[P.PP_L1] == pytest.approx(s * 0.215)
        for _ in range(20):
            q = _random_q(pp, rng)
            np.testing.assert_allclose(N.mass_matrix(q, pp), s**3 * N.mass_matrix(q, ref), rtol=1e-12, atol=1e-18)
            np.testing.assert_allclose(N.gravity(q, pp), s**2 * N.gravity(q, ref), rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("name", NAMES)
def test_mass_matrix_matches_naive_and_is_spd(name):
    pp = make_plant_params(name)
    rng = np.random.default_rng(1)
    M = np.empty(9)
    for _ in range(500):
        q = _random_q(pp, rng)
        P.mass_matrix(q, pp, M)
        Mr = N.mass_matrix(q, pp)
        np.testing.assert_allclose(M.reshape(3, 3), Mr, rtol=1e-13, atol=1e-18)
        assert np.array_equal(M.reshape(3, 3), M.reshape(3, 3).T)
        assert np.linalg.eigvalsh(Mr)[0] > 0.0


@pytest.mark.parametrize("name", NAMES)
def test_coriolis_matches_christoffel_and_is_skew(name):
    """C equals the Christoffel form of the printed M; M' = C + C^T; x^T (M' - 2C) x = 0."""
    pp = make_plant_params(name)
    rng = np.random.default_rng(2)
    C = np.empty(9)
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, 3)  # P2 holds for any q, not only inside the limits
        qd = rng.normal(0.0, 2.0, 3)
        P.coriolis_matrix(q, qd, pp, C)
        C3 = C.reshape(3, 3)
        scale = np.abs(N.mdot(q, qd, pp)).max() + 1e-300
        np.testing.assert_allclose(C3, N.coriolis_matrix(q, qd, pp), rtol=0, atol=1e-12 * scale)
        Md = N.mdot(q, qd, pp)  # complex-step derivative along q', exact to round-off
        np.testing.assert_allclose(Md, C3 + C3.T, rtol=0, atol=1e-12 * scale)
        S = Md - 2.0 * C3
        np.testing.assert_allclose(S, -S.T, rtol=0, atol=1e-12 * scale)
        for _ in range(3):
            x = rng.normal(size=3)
            assert abs(x @ S @ x) <= 1e-9 * scale * (x @ x)


@pytest.mark.parametrize("name", NAMES)
def test_gravity_friction_match_naive(name):
    pp = make_plant_params(name)
    rng = np.random.default_rng(3)
    g = np.empty(3)
    f = np.empty(3)
    for _ in range(200):
        q = _random_q(pp, rng)
        qd = rng.normal(0.0, 0.2, 3)
        P.gravity(q, pp, g)
        np.testing.assert_allclose(g, N.gravity(q, pp), rtol=1e-13, atol=1e-18)
        # g = dV/dq (central differences of the potential)
        h = 1e-6
        dV = [(P.potential_energy(q + h * e, pp) - P.potential_energy(q - h * e, pp)) / (2 * h) for e in np.eye(3)]
        np.testing.assert_allclose(dV, g, rtol=0, atol=1e-9)
        P.friction(qd, pp, f)
        np.testing.assert_allclose(f, N.friction(qd, pp), rtol=1e-13, atol=1e-18)
        assert np.all(f * qd >= 0.0)  # friction dissipates


def test_joint_limit_torque_pushes_back_only():
    pp = make_plant_params("phantom_omni")
    lo, hi = pp[P.PP_Q_MIN:P.PP_Q_MIN + 3], pp[P.PP_Q_MAX:P.PP_Q_MAX + 3]
    out = np.empty(3)
    rng = np.random.default_rng(4)
    for _ in range(500):
        q = rng.uniform(lo - 0.2, hi + 0.2)
        qd = rng.normal(0.0, 5.0, 3)
        P.joint_limit_torque(q, qd, pp, out)
        np.testing.assert_allclose(out, N.joint_limit_torque(q, qd, pp), rtol=1e-13, atol=0)
        inside = (q >= lo) & (q <= hi)
        assert np.all(out[inside] == 0.0)
        assert np.all(out[q > hi] <= 0.0)
        assert np.all(out[q < lo] >= 0.0)
    # at rest 0.01 rad past the upper limit: spring pushes back with K * 0.01
    q = hi + 0.01
    P.joint_limit_torque(q, np.zeros(3), pp, out)
    np.testing.assert_allclose(out, -pp[P.PP_K_STOP] * 0.01)


def test_saturate_torque_clips_and_counts():
    pp = make_plant_params("phantom_omni")
    lim = pp[P.PP_TAU_MAX:P.PP_TAU_MAX + 3]
    out = np.empty(3)
    assert P.saturate_torque(0.5 * lim, pp, out) == 0
    np.testing.assert_array_equal(out, 0.5 * lim)
    assert P.saturate_torque(np.array([10.0, -10.0, 0.0]), pp, out) == 2
    np.testing.assert_array_equal(out, [lim[0], -lim[1], 0.0])
    assert P.saturate_torque(np.array([np.nan, 0.1, -1e9]), pp, out) == 2
    np.testing.assert_array_equal(out, [0.0, 0.1, -lim[2]])
    tau = np.array([1.0, 1.0, 1.0])
    assert P.saturate_torque(tau, pp, tau) == 3  # in place
    np.testing.assert_array_equal(tau, lim)
    # Omni 3.3 N at the tip x lever arm (l1, l1, l2)
    np.testing.assert_allclose(lim, 3.3 * pp[[P.PP_L1, P.PP_L1, P.PP_L2]])


@pytest.mark.parametrize("kind", [O.EXT_NONE, O.EXT_HUMAN, O.EXT_WALL])
def test_forward_dynamics_matches_naive(kind):
    pp = make_plant_params("phantom_desktop")
    ext_p = {O.EXT_NONE: np.zeros(1), O.EXT_HUMAN: O.make_human_params(O.SCENARIO_FREE),
             O.EXT_WALL: O.make_wall_params(q_wall=0.0)}[kind]
    rng = np.random.default_rng(5)
    work = P.make_plant_work()
    qdd = np.empty(3)
    ext = np.empty(3)
    for _ in range(100):
        x = np.concatenate([rng.uniform(-1.2, 1.3, 3), rng.normal(0.0, 1.0, 3)])  # some beyond limits
        tau = rng.normal(0.0, 0.1, 3)
        t = rng.uniform(0.0, 10.0)
        P.forward_dynamics(t, x, tau, pp, kind, ext_p, qdd, work, ext)
        qdd_r, ext_r = N.forward_dynamics(t, x, tau, pp, kind, ext_p)
        np.testing.assert_allclose(ext, ext_r, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(qdd, qdd_r, rtol=1e-9, atol=1e-9 * np.abs(qdd_r).max())


def test_plant_step_matches_naive_rk4():
    pp = make_plant_params("phantom_omni")
    hp = O.make_human_params(O.SCENARIO_FREE)
    x = np.array([0.1, 0.2, -0.1, 0.3, -0.2, 0.5])
    xr = x.copy()
    work = P.make_plant_work()
    ext = np.empty(3)
    tau = np.array([0.05, -0.02, 0.01])
    for k in range(50):
        P.plant_step(1.0 + k * DT, x, tau, pp, O.EXT_HUMAN, hp, DT, N_SUB, work, ext)
        xr = N.rk4_step(1.0 + k * DT, xr, tau, pp, O.EXT_HUMAN, hp, DT, N_SUB)
    np.testing.assert_allclose(x, xr, rtol=0, atol=1e-12)


def test_plant_step_takes_the_given_start_friction_once():
    """With ``work[PS_FRIC_GIVEN]`` set, RK4 stage 1 takes ``work[PS_FRIC:]`` as the friction
    at the start state: the true value gives the same step (to an ulp), a wrong one a
    different step (so it is used), and the flag is cleared (so it is used once)."""
    pp = make_plant_params("phantom_omni")
    hp = O.make_human_params(O.SCENARIO_FREE)
    x0 = np.array([0.1, 0.2, -0.1, 0.03, -0.02, 0.05])   # within a few v0: tanh not saturated
    tau = np.array([0.05, -0.02, 0.01])
    ext = np.empty(3)
    plain = x0.copy()
    P.plant_step(1.0, plain, tau, pp, O.EXT_HUMAN, hp, DT, 1, P.make_plant_work(), ext)
    for bias, same in ((0.0, True), (1e-3, False)):
        work = P.make_plant_work()
        f = np.array(P.friction3(x0[3], x0[4], x0[5], pp)) + bias
        work[P.PS_FRIC:P.PS_FRIC + 3] = f
        work[P.PS_FRIC_GIVEN] = 1.0
        x = x0.copy()
        P.plant_step(1.0, x, tau, pp, O.EXT_HUMAN, hp, DT, 1, work, ext)
        assert work[P.PS_FRIC_GIVEN] == 0.0
        if same:
            np.testing.assert_allclose(x, plain, rtol=1e-15, atol=1e-17)
        else:
            assert np.abs(x[3:] - plain[3:]).max() > 1e-9
    f_arr = np.empty(3)
    P.friction(x0[3:], pp, f_arr)
    assert f_arr.tolist() == list(P.friction3(x0[3], x0[4], x0[5], pp))


@pytest.mark.parametrize("name", ["phantom_omni", "phantom_desktop"])
@pytest.mark.parametrize("g0", [0.0, 9.80665])
def test_energy_conserved_without_dissipation(name, g0):
    """No friction, no motor torque, no stop hit: T (+ V with gravity) is conserved.

    Measured drift at dt = 1 ms, 4 substeps over 2 s: ~1e-14 (g0 = 0) and ~1e-11 (g0 > 0)
    of the initial energy; bound 1e-9.
    """
    pp = _conservative(make_plant_params(name), g0)
    x = np.array([0.1, 0.2, -0.1, 1.5, -1.0, 2.0])  # fast: joints sweep several rad
    x_init = x.copy()
    work = P.make_plant_work()
    ext = np.empty(3)
    tau = np.zeros(3)

    def energy():
        return P.kinetic_energy(x, pp, work) + P.potential_energy(x, pp)

    e0 = energy()
    t_ke0 = P.kinetic_energy(x, pp, work)
    drift = 0.0
    for k in range(2000):
        P.plant_step(k * DT, x, tau, pp, O.EXT_NONE, ext, DT, N_SUB, work, ext)
        drift = max(drift, abs(energy() - e0))
    assert drift <= 1e-9 * t_ke0
    assert np.abs(x[:3] - x_init[:3]).max() > 0.5  # it really moved


def test_friction_dissipates_energy():
    pp = make_plant_params("phantom_omni")
    pp[P.PP_G0] = 0.0
    x = np.array([0.0, 0.1, 0.1, 1.0, -0.5, 0.5])
    work = P.make_plant_work()
    ext = np.empty(3)
    e_prev = P.kinetic_energy(x, pp, work)
    for k in range(500):
        P.plant_step(k * DT, x, np.zeros(3), pp, O.EXT_NONE, ext, DT, N_SUB, work, ext)
        e = P.kinetic_energy(x, pp, work)
        assert e <= e_prev + 1e-15
        e_prev = e


def test_integrator_accuracy_vs_fine_reference():
    """RK4 at 1 ms with 4 substeps vs 100 substeps over 1 s of human-driven free motion.

    Measured max errors: 4.8e-10 rad and 2.4e-7 rad/s (2 substeps: 1.0e-8 rad, 3.8e-6 rad/s;
    8 substeps: 2.7e-11 rad, 1.5e-8 rad/s: fourth order). Bound: 2e-9 rad, 1e-6 rad/s.
    """
    pp = make_plant_params("phantom_omni")
    hp = O.make_human_params(O.SCENARIO_FREE, t_ramp=0.2)
    work = P.make_plant_work()
    ext = np.empty(3)
    xa = np.zeros(6)
    xb = np.zeros(6)
    tau = np.array([0.02, -0.01, 0.01])
    err_q = err_qd = 0.0
    for k in range(1000):
        P.plant_step(k * DT, xa, tau, pp, O.EXT_HUMAN, hp, DT, N_SUB, work, ext)
        P.plant_step(k * DT, xb, tau, pp, O.EXT_HUMAN, hp, DT, 100, work, ext)
        err_q = max(err_q, np.abs(xa[:3] - xb[:3]).max())
        err_qd = max(err_qd, np.abs(xa[3:] - xb[3:]).max())
    assert np.abs(xb[3:]).max() > 0.2  # the motion is not trivial
    assert err_q < 2e-9
    assert err_qd < 1e-6


def test_plant_step_ext_out_is_tick_average():
    """ext_out is the RK4-weighted average of the external torque over the tick's stages."""
    pp = make_plant_params("phantom_omni")
    hp = O.make_human_params(O.SCENARIO_FREE)
    work = P.make_plant_work()
    ext = np.full(3, np.nan)
    x = np.zeros(6)
    P.plant_step(0.0, x, np.zeros(3), pp, O.EXT_NONE, hp, DT, N_SUB, work, ext)
    np.testing.assert_array_equal(ext, 0.0)
    x = np.array([0.05, -0.05, 0.02, 0.3, 0.1, -0.2])
    xr = x.copy()
    P.plant_step(3.0, x, np.zeros(3), pp, O.EXT_HUMAN, hp, DT, N_SUB, work, ext)
    xr, avg = N.rk4_step(3.0, xr, np.zeros(3), pp, O.EXT_HUMAN, hp, DT, N_SUB, return_ext=True)
    np.testing.assert_allclose(x, xr, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ext, avg, rtol=1e-12, atol=1e-16)
    # and it is the tick average of tau_h to O(dt^2) relative
    tau_end = N.external_torque(O.EXT_HUMAN, 3.0 + DT, x[:3], x[3:], hp)
    tau_start = N.external_torque(O.EXT_HUMAN, 3.0, np.array([0.05, -0.05, 0.02]), np.array([0.3, 0.1, -0.2]), hp)
    assert np.all(np.minimum(tau_start, tau_end) - 1e-9 <= ext)
    assert np.all(ext <= np.maximum(tau_start, tau_end) + 1e-9)


def test_hard_stop_holds_a_pushed_joint():
    """A constant torque into the upper stop settles at q_max + tau/K (spring-damper stop)."""
    pp = make_plant_params("phantom_omni")
    pp[P.PP_G0] = 0.0
    work = P.make_plant_work()
    ext = np.empty(3)
    x = np.array([0.9, 0.0, 0.0, 0.0, 0.0, 0.0])
    tau = np.array([0.2, 0.0, 0.0])
    for k in range(3000):
        P.plant_step(k * DT, x, tau, pp, O.EXT_NONE, ext, DT, N_SUB, work, ext)
        assert x[0] < pp[P.PP_Q_MAX] + 0.05
    assert x[0] == pytest.approx(pp[P.PP_Q_MAX] + 0.2 / pp[P.PP_K_STOP], abs=1e-4)
    assert abs(x[3]) < 1e-4


def test_smooth_sign_is_tanh():
    """The friction's tanh (fastmath.smooth_sign: -e/(e + 2) with the inline expm1) is
    numpy.tanh to 3 ulp everywhere (1 ulp for most arguments), odd, and saturates to
    exactly +-1 (no overflow at +-inf); NaN stays NaN."""
    x = np.concatenate([np.linspace(-40.0, 40.0, 40001), np.geomspace(1e-300, 1.0, 500),
                        -np.geomspace(1e-300, 1.0, 500), [0.0, -0.0, 19.9, 20.0, 20.1, 1e3,
                                                          -1e3, np.inf, -np.inf]])
    got = np.array([FM.smooth_sign(v) for v in x])
    ref = np.tanh(x)
    ulps = np.abs(got - ref) / np.spacing(np.abs(ref))
    assert ulps.max() <= 3.0
    assert np.mean(ulps <= 1.0) > 0.9
    np.testing.assert_array_equal(got[x > 20.0], 1.0)
    np.testing.assert_array_equal(got[x < -20.0], -1.0)
    np.testing.assert_array_equal(np.array([FM.smooth_sign(-v) for v in x]), -got)
    assert math.isnan(FM.smooth_sign(math.nan))
    # the friction's form tanh(k v / 2), k = 2 / v0: the same function of the product k v
    k = 2.0 / 0.05
    v = x[np.isfinite(x)] / k
    got = np.array([FM.smooth_sign_scaled(a, k) for a in v])
    ref = np.tanh((k * v) / 2.0)
    assert (np.abs(got - ref) / np.spacing(np.abs(ref))).max() <= 3.0


def test_inline_expm1_matches_libm():
    """fastmath.expm1_neg(y) = expm1(-y) to 1 ulp on its whole range [0, 40], including each
    Cody-Waite interval's ends (n ln2 +- ln2/2) and tiny y (relative accuracy kept)."""
    ln2 = math.log(2.0)
    y = np.concatenate([np.linspace(0.0, 40.0, 40001), np.geomspace(1e-300, 0.4, 2000),
                        (np.arange(1, 58) + 0.5) * ln2, (np.arange(1, 58) - 0.5) * ln2])
    y = y[y <= FM.TANH_ONE_BEYOND]
    got = np.array([FM.expm1_neg(v) for v in y])
    ref = np.expm1(-y)
    ulps = np.abs(got - ref) / np.maximum(np.spacing(np.abs(ref)), 5e-324)
    assert ulps.max() <= 1.0


def test_trig_identity_terms_match_printed_form():
    """_model_terms (one sin/cos per angle + identities) vs the printed cos 2q, sin(q2 - q3)."""
    pp = make_plant_params("phantom_desktop")
    co = P.plant_coeffs(pp)
    a0, a1, a2, a3, b22, b33, G2, G3 = co
    rng = np.random.default_rng(11)
    for q2, q3 in rng.uniform(-np.pi, np.pi, (500, 2)):
        m11, m23, dm2, dm3, dn, g2, g3 = P._model_terms(q2, q3, co)
        scale = abs(a0) + abs(a1) + abs(a2) + abs(a3)
        assert abs(m11 - (a0 + a1 * np.cos(2 * q2) + a2 * np.cos(2 * q3) + a3 * np.cos(q2) * np.sin(q3))) < 1e-15 * scale
        assert abs(m23 + 0.5 * a3 * np.sin(q2 - q3)) < 1e-15 * a3
        assert abs(dm2 - (-2 * a1 * np.sin(2 * q2) - a3 * np.sin(q2) * np.sin(q3))) < 1e-15 * scale
        assert abs(dm3 - (-2 * a2 * np.sin(2 * q3) + a3 * np.cos(q2) * np.cos(q3))) < 1e-15 * scale
        assert abs(dn + 0.5 * a3 * np.cos(q2 - q3)) < 1e-15 * a3
        assert g2 == pytest.approx(G2 * np.cos(q2), abs=1e-15 * abs(G2))
        assert g3 == pytest.approx(G3 * np.sin(q3), abs=1e-15 * abs(G3))


@pytest.mark.parametrize("scenario", ["free", "contact"])
def test_one_substep_local_error_along_closed_loop(scenario):
    """RK4 with ONE substep per 1 ms tick (the setting proposed for the lockstep benchmark)
    vs 64 substeps, tick by tick along a recorded closed-loop run (proposed scheme, slow
    profile): each tick is re-integrated from the recorded state with the recorded applied
    torque. The contact run holds the slave against the 200 N m/rad wall on the Desktop's
    base joint. This isolates the integrator from the closed loop's own sensitivity (runs
    with 2 and 16 substeps already differ by ~1e-3 rad after seconds of saturating,
    chattering control, so end-to-end trajectory differences do not measure the integrator).

    Measured max one-tick errors, 1 substep (2 substeps, the current default, in brackets):
    free master 3.9e-7 rad, 3.8e-4 rad/s (1.5e-8, 2.0e-5); free slave 1.2e-7, 1.9e-4
    (1.2e-8, 7.3e-6); contact master 3.9e-9, 1.2e-6 (2e-10, 7e-8); contact slave 2.0e-8,
    6.2e-5 (2.0e-8, 9.8e-5): the tick where it enters the wall (a kink in the force, no
    order helps; elsewhere 3e-9 rad/s at the 99th percentile). Fourth order in free motion
    (ratio ~16-19); the largest free-motion errors sit where a joint velocity crosses the
    Coulomb smoothing band (slope f_c/v0 on ~2e-4 kg m^2: |lambda h| = 1 at h = 1 ms,
    stable, robots.py), 1e-3 of the velocity there. Bounds 2e-6 rad and 2e-3 rad/s.
    """
    from teleop_net import sim
    from teleop_net.kernels.layout import CP_EXT_KIND, R_Q, R_QD, R_T, R_TAU

    # the run the measurements below were made on: no gravity compensation (the default
    # before the one gravity policy of issue 15)
    exp = sim.make_experiment("proposed,n_sub=1,grav_comp=0", "slow_varying", scenario,
                              6.0 if scenario == "free" else 11.0, 0)
    res = sim.run_experiment(exp)
    sides = sim.make_sides(exp)
    work = P.make_plant_work()
    ext = np.empty(3)
    for rec, sd in ((res.rec_m, sides[0]), (res.rec_s, sides[1])):
        pp, ep = sd.params.pp, sd.params.ext_p
        kind = int(sd.params.cp[CP_EXT_KIND])
        err_q = err_qd = 0.0
        for k in range(0, rec.shape[0] - 1, 2):
            x1 = np.concatenate([rec[k, R_Q:R_Q + 3], rec[k, R_QD:R_QD + 3]])
            x64 = x1.copy()
            tau = rec[k, R_TAU:R_TAU + 3].copy()
            P.plant_step(rec[k, R_T], x1, tau, pp, kind, ep, DT, 1, work, ext)
            P.plant_step(rec[k, R_T], x64, tau, pp, kind, ep, DT, 64, work, ext)
            err_q = max(err_q, np.abs(x1[:3] - x64[:3]).max())
            err_qd = max(err_qd, np.abs(x1[3:] - x64[3:]).max())
        assert err_q < 2e-6, err_q
        assert err_qd < 2e-3, err_qd
    if scenario == "contact":  # the slave really pressed into the wall (q_wall = 0.3 rad)
        assert res.rec_s[:, R_Q].max() > 0.3


def test_sincos_shift_matches_libm():
    """Angle addition with the short series (stage angles of the RK4 step) vs libm's sin/cos
    of q0 + d: to ~1 ulp absolute, for the series range and the libm fallback beyond."""
    rng = np.random.default_rng(7)
    q0 = rng.uniform(-3.2, 3.2, 4000)
    d = np.concatenate([rng.uniform(-1e-3, 1e-3, 1000), rng.uniform(-0.1, 0.1, 2000),
                        rng.uniform(-1.0, 1.0, 1000)])
    d[:40] = FM.SHIFT_SHORT_MAX * np.array([1.0, -1.0, 1.0 + 1e-15, -1.0 - 1e-15] * 10)
    d[40:80] = FM.SHIFT_SERIES_MAX * np.array([1.0, -1.0, 1.0 + 1e-15, -1.0 - 1e-15] * 10)
    worst = 0.0
    for a, b in zip(q0, d):
        s, c = FM.sincos_shift(np.sin(a), np.cos(a), a, b)
        # the argument a + b of the direct form is itself rounded (half an ulp of |a + b|)
        tol = 2.3e-16 + 0.5 * np.spacing(abs(a + b))
        worst = max(worst, abs(s - np.sin(a + b)) / tol, abs(c - np.cos(a + b)) / tol)
    assert worst <= 2.0, worst


def _rk4_direct(t, x, tau, pp, kind, ep, dt):
    """The previous plant_step (one substep): libm sin/cos at every stage (inside _accel)
    and the human reference at each stage time by its printed form."""
    co = P.plant_coeffs(pp)
    hh, h = 0.5 * dt, dt

    def f(ts, y, v):
        qr = O.human_reference_q(ts, ep) if kind == O.EXT_HUMAN else (0.0, 0.0, 0.0)
        e = P._ext(kind, *y, *v, ep, qr)
        return np.array(P._accel(*y, *v, tau, *e, pp, co))

    q, v = x[:3].copy(), x[3:].copy()
    a1 = f(t, q, v)
    k2, a2 = v + hh * a1, f(t + hh, q + hh * v, v + hh * a1)
    k3, a3 = v + hh * a2, f(t + hh, q + hh * k2, v + hh * a2)
    k4, a4 = v + h * a3, f(t + h, q + h * k3, v + h * a3)
    return np.concatenate([q + h / 6 * (v + 2 * k2 + 2 * k3 + k4),
                           v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)])


@pytest.mark.parametrize("scenario", ["free", "contact"])
def test_plant_step_equals_direct_trig_form_along_closed_loop(scenario):
    """plant_step (sin/cos at the stage angles by angle addition from the step's start,
    human reference by phase addition) vs the previous implementation (libm at every stage,
    _rk4_direct), re-integrating every 7th tick of a recorded closed-loop run from the
    recorded state and torque: equal to round-off (measured: <= 1e-17 rad, 3e-15 rad/s);
    and the end-state sin/cos it leaves for the force observer are libm's to ~1 ulp."""
    from teleop_net import sim
    from teleop_net.kernels.layout import CP_EXT_KIND, R_Q, R_QD, R_T, R_TAU

    exp = sim.make_experiment("proposed", "slow_varying", scenario, 4.0, 0)
    res = sim.run_experiment(exp)
    work = P.make_plant_work()
    ext = np.empty(3)
    for rec, sd in zip((res.rec_m, res.rec_s), sim.make_sides(exp)):
        pp, ep = sd.params.pp, sd.params.ext_p
        kind = int(sd.params.cp[CP_EXT_KIND])
        for k in range(0, rec.shape[0], 7):
            x = np.concatenate([rec[k, R_Q:R_Q + 3], rec[k, R_QD:R_QD + 3]])
            tau = rec[k, R_TAU:R_TAU + 3].copy()
            ref = _rk4_direct(rec[k, R_T], x, tau, pp, kind, ep, DT)
            P.plant_step(rec[k, R_T], x, tau, pp, kind, ep, DT, 1, work, ext)
            assert np.abs(x[:3] - ref[:3]).max() <= 1e-15
            assert np.abs(x[3:] - ref[3:]).max() <= 1e-12 * (1.0 + np.abs(ref[3:]).max())
            trig = work[P.PS_END_TRIG:P.PS_END_TRIG + 4]
            assert np.abs(trig - [np.sin(x[1]), np.cos(x[1]), np.sin(x[2]), np.cos(x[2])]).max() <= 5e-16


def test_lockstep_matches_previous_implementation_over_a_short_horizon():
    """The lockstep state after 1 s equals the previous implementation's (commit b78d68b:
    libm sin/cos at every RK4 stage and in the observer, 9 sin for the human reference,
    confirming PPC solver; values pinned below) to round-off. Measured: <= 1.4e-17 rad and
    2e-16 rad/s over the first 1 s (free) and 5 s (contact); later, in free motion, a
    discrete event of the controller (fuzzy cell / gain switching) amplifies the round-off
    to ~1e-4 rad, as any change of the last bit does. The PPC law of that implementation is
    ``ppc=slope_limited`` (the default became ``sampled`` with issue 15)."""
    from teleop_net import sim
    from teleop_net.kernels.layout import R_Q, R_QD

    pinned = {
        "free": ([0.13718868501856799, -0.05544153863946074, 0.059740679538854057,
                  0.28221856805167833, -0.40798496468092327, 0.04256138430878017],
                 [0.00018164940944705255, 0.0706882500343412, 0.00026744465913286963,
                  0.0023150479697579386, 0.066356862229128, 0.0026934299676952497]),
        "contact": ([0.0, 0.01165088539548271, 1.019469055550703e-07, 0.0, 0.004016155987916965,
                     3.486115083336132e-07],
                    [0.0, 0.07002463305229399, 5.123727708493339e-06, 0.0, 0.061845591897666044,
                     2.754521170853207e-06]),
    }
    for scen, (xm, xs) in pinned.items():
        # pinned without gravity compensation (the default of commit b78d68b) and with the
        # slope-limited PPC law (the default before the sampled-data law)
        res = sim.run_experiment(sim.make_experiment("proposed,grav_comp=0,ppc=slope_limited",
                                                     "slow_varying", scen, 1.0, 0))
        np.testing.assert_allclose(res.rec_m[999, R_Q:R_QD + 3], xm, rtol=0, atol=1e-14)
        np.testing.assert_allclose(res.rec_s[999, R_Q:R_QD + 3], xs, rtol=0, atol=1e-14)


def test_float_bit_casts_equal_numpy_views():
    """fastmath.f64_bits / f64_from_bits (the LLVM bitcasts behind expm1_neg's 2^-n) are
    numpy's int64/float64 views of the same 8 bytes, both ways, for ordinary, subnormal,
    signed-zero and infinite values."""
    from numba import njit as _njit

    @_njit
    def to_bits(a, out):
        for i in range(a.shape[0]):
            out[i] = FM.f64_bits(a[i])

    @_njit
    def from_bits(b, out):
        for i in range(b.shape[0]):
            out[i] = FM.f64_from_bits(b[i])

    rng = np.random.default_rng(7)
    a = np.concatenate([rng.normal(0.0, 1e3, 1000), [0.0, -0.0, 5e-324, -2.5e-310, np.inf,
                                                     -np.inf, 1.0, 2.0 ** -58]])
    bits = np.empty(a.shape, np.int64)
    to_bits(a, bits)
    np.testing.assert_array_equal(bits, a.view(np.int64))
    back = np.empty_like(a)
    from_bits(bits, back)
    np.testing.assert_array_equal(back.view(np.int64), a.view(np.int64))
    # the exponent construction expm1_neg uses: 2^-n for every n it can meet
    n = np.arange(0, 60, dtype=np.int64)
    out = np.empty(n.shape)
    from_bits((1023 - n) << 52, out)
    np.testing.assert_array_equal(out, 2.0 ** -n.astype(float))
