"""Human operator, wall and force observer kernels (model section 2)."""

from __future__ import annotations

import numpy as np
import pytest

import naive_plant as N
from teleop_net.kernels import force_observer as FO
from teleop_net.kernels import operator as O
from teleop_net.kernels import plant as P
from teleop_net.model.robots import make_plant_params

DT = 1e-3  # s
N_SUB = 4


def _ref(t, hp):
    q = np.empty(3)
    qd = np.empty(3)
    O.human_reference(t, hp, q, qd)
    return q, qd


@pytest.mark.parametrize("scenario", [O.SCENARIO_FREE, O.SCENARIO_CONTACT])
def test_human_reference_starts_at_rest_and_is_smooth(scenario):
    hp = O.make_human_params(scenario, q_home=(0.05, 0.1, -0.1))
    q0, qd0 = _ref(0.0, hp)
    np.testing.assert_array_equal(q0, [0.05, 0.1, -0.1])
    np.testing.assert_array_equal(qd0, 0.0)
    h = 1e-6
    for t in np.linspace(0.0, 14.0, 281):
        q, qd = _ref(t, hp)
        qr, qdr = N.human_reference(t, hp)
        np.testing.assert_allclose(q, qr, rtol=0, atol=1e-14)
        np.testing.assert_allclose(qd, qdr, rtol=0, atol=1e-13)
        qp, _ = _ref(t + h, hp)
        qm, _ = _ref(t - h, hp)
        np.testing.assert_allclose(qd, (qp - qm) / (2 * h), rtol=0, atol=1e-7)


def test_free_reference_amplitude():
    hp = O.make_human_params(O.SCENARIO_FREE)
    qs = np.array([_ref(t, hp)[0] for t in np.arange(0.0, 20.0, 0.01)])
    amp = hp[O.HP_AMP:O.HP_AMP + 3]
    assert np.all(np.abs(qs).max(0) <= amp + 1e-12)
    assert np.all(np.abs(qs).max(0) >= 0.9 * amp)  # all three joints move
    pp = make_plant_params("phantom_omni")
    assert np.all(qs.min(0) > pp[P.PP_Q_MIN:P.PP_Q_MIN + 3])
    assert np.all(qs.max(0) < pp[P.PP_Q_MAX:P.PP_Q_MAX + 3])


def test_contact_reference_pushes_past_wall_from_3_to_11_s():
    hp = O.make_human_params(O.SCENARIO_CONTACT)
    ep = O.make_wall_params()
    for t in np.arange(3.0, 11.0, 0.1):
        q, qd = _ref(t, hp)
        assert q[0] == pytest.approx(hp[O.HP_Q_PUSH]) and q[0] > ep[O.EP_Q_WALL] + 0.1
        np.testing.assert_array_equal(q[1:], 0.0)
    for t in [0.0, 1.0, 12.0, 20.0]:
        q, qd = _ref(t, hp)
        np.testing.assert_allclose(q, 0.0, atol=1e-15)
        np.testing.assert_allclose(qd, 0.0, atol=1e-15)


def test_external_torque_kinds_match_naive():
    rng = np.random.default_rng(10)
    hp = O.make_human_params(O.SCENARIO_FREE)
    ep = O.make_wall_params()
    out = np.empty(3)
    for _ in range(300):
        q = rng.uniform(-1.0, 1.0, 3)
        qd = rng.normal(0.0, 1.0, 3)
        t = rng.uniform(0.0, 15.0)
        for kind, p in [(O.EXT_NONE, ep), (O.EXT_HUMAN, hp), (O.EXT_WALL, ep)]:
            O.external_torque(kind, t, q, qd, p, out)
            np.testing.assert_allclose(out, N.external_torque(kind, t, q, qd, p), rtol=1e-13, atol=1e-16)


def test_wall_only_pushes_and_is_zero_off_contact():
    ep = O.make_wall_params(q_wall=0.3, k_wall=200.0, d_wall=0.05)
    rng = np.random.default_rng(11)
    out = np.empty(3)
    for _ in range(2000):
        q = np.array([rng.uniform(0.0, 0.6), 0.0, 0.0])
        qd = rng.normal(0.0, 3.0, 3)  # fast withdrawal would make K pen + D qd negative
        O.external_torque(O.EXT_WALL, 0.0, q, qd, ep, out)
        tau_e = -out[0]
        assert tau_e >= 0.0
        assert out[1] == 0.0 and out[2] == 0.0
        if q[0] <= 0.3:
            assert tau_e == 0.0
        assert O.wall_torque(q[0], qd[0], ep) == tau_e
    assert O.wall_torque(0.31, 0.0, ep) == pytest.approx(200.0 * 0.01)


def test_bad_params_rejected():
    with pytest.raises(ValueError):
        O.make_human_params(7)
    with pytest.raises(ValueError):
        O.make_human_params(O.SCENARIO_FREE, t_ramp=0.0)
    with pytest.raises(ValueError):
        O.make_wall_params(k_wall=-1.0)


def test_contact_scenario_slave_reaches_and_presses_the_wall():
    """Master under the human, slave PD-tracks the master (no delay) against the wall.

    The slave is in contact (tau_e > 0) throughout 4-10 s and free before 2 s and after
    12.5 s; it stays within a few mrad of the wall while pressing (no bounce-off, stable).
    """
    pm = make_plant_params("phantom_omni")
    ps = make_plant_params("phantom_desktop")
    hp = O.make_human_params(O.SCENARIO_CONTACT)
    ep = O.make_wall_params()
    wm, ws = P.make_plant_work(), P.make_plant_work()
    em, es = np.empty(3), np.empty(3)
    xm, xs = np.zeros(6), np.zeros(6)
    tau_s = np.empty(3)
    zero = np.zeros(3)
    g = np.empty(3)
    kp, kd = 2.0, 0.02  # N m/rad, N m s/rad; kd < 2 J / h for the slave's joints
    tau_e = []
    q1 = []
    for k in range(14000):
        t = k * DT
        P.gravity(xs, ps, g)
        tau_s[:] = kp * (xm[:3] - xs[:3]) - kd * xs[3:] + g
        P.saturate_torque(tau_s, ps, tau_s)
        P.plant_step(t, xm, zero, pm, O.EXT_HUMAN, hp, DT, N_SUB, wm, em)
        P.plant_step(t, xs, tau_s, ps, O.EXT_WALL, ep, DT, N_SUB, ws, es)
        tau_e.append(-es[0])
        q1.append(xs[0])
    tau_e = np.array(tau_e)
    q1 = np.array(q1)
    t = np.arange(14000) * DT
    assert np.all(tau_e >= 0.0)
    assert np.all(tau_e[(t >= 4.0) & (t <= 10.0)] > 0.05)
    assert np.all(tau_e[t < 2.0] == 0.0) and np.all(tau_e[t > 12.5] == 0.0)
    pressing = (t >= 4.0) & (t <= 10.0)
    assert np.all(np.abs(q1[pressing] - ep[O.EP_Q_WALL]) < 5e-3)


def _observer_run(pp, hp, K_O, n_ticks):
    work = P.make_plant_work()
    fw = FO.make_force_observer_work()
    ext = np.empty(3)
    est = np.empty(3)
    x = np.zeros(6)
    fo = FO.make_force_observer_state(x, pp)
    tau = np.zeros(3)
    true, obs = [], []
    for k in range(n_ticks):
        P.plant_step(k * DT, x, tau, pp, O.EXT_HUMAN, hp, DT, N_SUB, work, ext)
        FO.force_observer_step(fo, x, tau, pp, DT, K_O, est, fw)
        true.append(ext.copy())
        obs.append(est.copy())
    return np.array(true), np.array(obs)


def test_force_observer_converges_to_constant_external_torque():
    """A constant unknown torque d (not in the observer's tau_m): within 5 % after 50 ms.

    K_O = 100 rad/s: the first-order response reaches 5 % at ln(20)/K_O = 30 ms.
    """
    pp = make_plant_params("phantom_omni")
    work = P.make_plant_work()
    fw = FO.make_force_observer_work()
    ext = np.empty(3)
    est = np.empty(3)
    x = np.array([0.1, 0.2, 0.1, 0.0, 0.0, 0.0])
    q0 = x[:3].copy()
    fo = FO.make_force_observer_state(x, pp)
    d = np.array([0.03, -0.02, 0.015])  # N m
    for k in range(200):
        tau_m = -2.0 * (x[:3] - q0) - 0.02 * x[3:]  # a PD holding the arm
        P.plant_step(k * DT, x, tau_m + d, pp, O.EXT_NONE, ext, DT, N_SUB, work, ext)
        FO.force_observer_step(fo, x, tau_m, pp, DT, FO.K_O_DEFAULT, est, fw)
        if k + 1 >= 50:
            assert np.all(np.abs(est - d) < 0.05 * np.abs(d)), (k, est)
    np.testing.assert_allclose(est, d, rtol=1e-3)


def test_force_observer_tracks_human_torque_in_free_motion():
    """Ideal model: the estimate is the first-order-filtered true tau_h, up to 1 % of peak.

    Against the unfiltered tau_h the lag of the K_O = 100 rad/s filter at 0.25-0.4 Hz
    dominates: measured 7 % of the peak; bound 10 % (1 % at K_O = 1000 rad/s).
    """
    pp = make_plant_params("phantom_omni")
    hp = O.make_human_params(O.SCENARIO_FREE)
    for K_O, bound_true in [(FO.K_O_DEFAULT, 0.10), (1000.0, 0.01)]:
        true, obs = _observer_run(pp, hp, K_O, 8000)
        peak = np.abs(true).max()
        assert peak > 0.01  # N m: the operator really pushes
        # discrete first-order filter of the true torque, same Tustin rule as the observer
        a = 0.5 * K_O * DT
        filt = np.zeros(3)
        prev = np.zeros(3)
        ferr = 0.0
        for k in range(len(true)):
            filt = ((1.0 - a) * filt + a * (true[k] + prev)) / (1.0 + a)
            prev = true[k]
            if k >= 100:
                ferr = max(ferr, np.abs(obs[k] - filt).max())
        assert ferr < 0.01 * peak
        assert np.abs(obs[100:] - true[100:]).max() < bound_true * peak


def test_force_observer_stable_for_large_gain():
    """Tustin discretization: K_O dt = 20 does not blow up and still converges."""
    pp = make_plant_params("phantom_omni")
    hp = O.make_human_params(O.SCENARIO_FREE)
    true, obs = _observer_run(pp, hp, 2e4, 3000)
    assert np.all(np.isfinite(obs))
    assert np.abs(obs[100:] - true[100:]).max() < 0.02 * np.abs(true).max()


@pytest.mark.parametrize("scenario", [O.SCENARIO_FREE, O.SCENARIO_CONTACT])
def test_human_reference_q3_equals_printed_form(scenario):
    """The reference at t, t + h/2, t + h from one sin/cos per joint (phase addition) vs the
    printed form at each time: equal to the round-off of the printed phase 2 pi f t + phase
    (which grows with t: ~1e-14 rad at 60 s)."""
    hp = O.make_human_params(scenario)
    h = 1e-3
    for t in np.concatenate([np.linspace(0.0, 3.0, 301), np.linspace(3.0, 60.0, 577)]):
        got = O.human_reference_q3(t, 0.5 * h, h, hp)
        for tt, g in zip((t, t + 0.5 * h, t + h), got):
            assert np.abs(np.array(g) - np.array(O.human_reference_q(tt, hp))).max() <= 1e-15 * (1.0 + tt)


@pytest.mark.parametrize("t0", [0.0, 3000.0])
def test_human_reference_carry_equals_uncarried(t0):
    """The reference with its phase sines carried from step to step equals the one that
    calls libm every step, to a few ulp, over many steps (with the libm resync every
    HREF_RESYNC steps), and the carried path is the one taken."""
    hp = O.make_human_params(O.SCENARIO_FREE)
    h = 1e-3
    c = np.zeros(O.HREF_SIZE + 3)
    carried = 0
    worst = 0.0
    for k in range(3000):
        t = t0 + k * h
        got = O.human_reference_q3_carry(t, 0.5 * h, h, hp, c, 3)
        want = O.human_reference_q3(t, 0.5 * h, h, hp)
        worst = max(worst, np.abs(np.array(got) - np.array(want)).max())
        carried += c[3 + O.HREF_N] > 1.0
        assert 1.0 <= c[3 + O.HREF_N] <= O.HREF_RESYNC
    assert worst <= 2e-15 * (1.0 + t0)
    assert carried >= 3000 * (1.0 - 1.5 / O.HREF_RESYNC)
    np.testing.assert_array_equal(c[:3], 0.0)          # writes only its own slice


def test_human_reference_carry_restarts_on_a_jump_or_new_parameters():
    """A step whose phases are not the carried ones (a jump in time, other frequencies)
    takes libm again, and gives the uncarried values."""
    hp = O.make_human_params(O.SCENARIO_FREE)
    h = 1e-3
    c = np.zeros(O.HREF_SIZE)
    for k in range(5):
        O.human_reference_q3_carry(k * h, 0.5 * h, h, hp, c, 0)
    assert c[O.HREF_N] == 5.0
    for t, p in ((7.0, hp), (7.0 + h, hp.copy())):
        if p is not hp:
            p[O.HP_FREQ + 1] *= 1.01
        got = O.human_reference_q3_carry(t, 0.5 * h, h, p, c, 0)
        assert c[O.HREF_N] == 1.0
        assert np.array(got).tolist() == np.array(O.human_reference_q3(t, 0.5 * h, h, p)).tolist()


def test_force_observer_step_sc_equals_force_observer_step():
    """The observer fed the plant step's end-state sin/cos equals the one computing its own."""
    pp = make_plant_params("phantom_omni")
    rng = np.random.default_rng(3)
    x = np.array([0.1, -0.2, 0.3, 0.0, 0.0, 0.0])
    fo_a = FO.make_force_observer_state(x, pp)
    fo_b = fo_a.copy()
    est_a, est_b = np.zeros(3), np.zeros(3)
    for _ in range(200):
        x = x + rng.normal(scale=[1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2])
        tau = rng.normal(scale=0.05, size=3)
        FO.force_observer_step(fo_a, x, tau, pp, DT, FO.K_O_DEFAULT, est_a, FO.make_force_observer_work())
        FO.force_observer_step_sc(fo_b, x, np.sin(x[1]), np.cos(x[1]), np.sin(x[2]), np.cos(x[2]),
                                 tau, pp, DT, FO.K_O_DEFAULT, est_b)
        np.testing.assert_allclose(est_b, est_a, rtol=1e-12, atol=1e-15)
