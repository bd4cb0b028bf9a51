"""Control kernels against plain-numpy references, and their invariants."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from teleop_net.kernels import fuzzy, observers, ppc, wave
from teleop_net.kernels.layout import N_MF, N_RULES

import naive_control as nv

B_, b_, M_ = 2.0, 2.5, 1.0


@settings(max_examples=200, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.1, 10), st.floats(0.1, 10))
def test_wave_decode_equals_reference_and_delays_exactly(r_m_past, r_s, b, B):
    u_m_past = wave.wave_forward(r_m_past, b)
    v_s = wave.wave_backward(-r_s, b, B)
    u_s, V_s = wave.decode_slave(u_m_past, v_s, b, B)
    ru_s, rV_s = nv.decode_slave(u_m_past, v_s, b, B)
    assert u_s == pytest.approx(ru_s, rel=1e-12, abs=1e-12)
    assert V_s == pytest.approx(r_m_past, rel=1e-12, abs=1e-12)     # V_s(t) = V_m(t - T1)
    v_m, I_m = wave.decode_master(wave.wave_forward(r_s, b), v_s, b, B)
    rv_m, rI_m = nv.decode_master(wave.wave_forward(r_s, b), v_s, b, B)
    assert (v_m, I_m) == pytest.approx((rv_m, rI_m), rel=1e-12, abs=1e-12)
    assert I_m == pytest.approx(-r_s, rel=1e-12, abs=1e-12)          # I_m(t) = I_s(t - T2)


@settings(max_examples=200, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5))
def test_channel_observer_parts_equal_reference(u, v):
    assert observers.power_observer_channel_master0(u, v, B_, M_) == pytest.approx(
        nv.P_cm0(u, v, B_, M_), rel=1e-12, abs=1e-12)
    assert observers.power_observer_channel_slave0(u, v, B_, M_) == pytest.approx(
        nv.P_cs0(u, v, B_, M_), rel=1e-12, abs=1e-12)


def test_channel_observer_sign_conditions_of_43():
    """P_cm0 >= 0 for all inputs iff M <= 1; P_cs0 >= 0 iff M >= B (model.md section 5):
    with the seed's B = 2, M = 1 the slave-side form is indefinite."""
    rng = np.random.default_rng(0)
    uv = rng.normal(size=(20000, 2))
    assert min(observers.power_observer_channel_master0(u, v, 2.0, 1.0) for u, v in uv) >= -1e-12
    assert min(observers.power_observer_channel_slave0(u, v, 2.0, 1.0) for u, v in uv) < -0.05
    assert min(observers.power_observer_channel_slave0(u, v, 2.0, 2.5) for u, v in uv) >= -1e-12
    # eigenvalues of the quadratic form of P_cs0 with b=2.5, B=2, M=1: 0.539, -0.206
    k = 1 + 2.0
    Q = np.array([[2 * 1.0 / k - 1.0 / k, -1.0 / k], [-1.0 / k, 2 / (2.0 * k) - 1 / k]])
    ev = np.sort(np.linalg.eigvalsh(Q))
    assert ev == pytest.approx([-0.206, 0.539], abs=2e-3)


@settings(max_examples=300, deadline=None)
@given(st.floats(-50, 50), st.floats(1e-3, 1e3))
def test_passivity_gains_make_power_nonnegative(P, norm2):
    G, _ = observers.passivity_gain_channel_master(P, norm2, 1e-9, math.inf)
    assert G >= 0 and P + G * norm2 >= -1e-9 * max(1, abs(P))
    G, _ = observers.passivity_gain_channel_slave(P, norm2, 1e-9, math.inf)
    assert G <= 0 and P - G * norm2 >= -1e-9 * max(1, abs(P))
    G, _ = observers.passivity_gain_master(P, norm2, 1e-9, math.inf)
    assert G >= 0 and P + G * norm2 >= -1e-9 * max(1, abs(P))
    G, _ = observers.passivity_gain_slave(P, norm2, 1e-9, math.inf)
    assert G <= 0 and P - G * norm2 >= -1e-9 * max(1, abs(P))
    if P >= 0:
        assert observers.passivity_gain_master(P, norm2, 1e-9, math.inf)[0] == 0.0


def test_gain_cap_is_reported():
    G, capped = observers.passivity_gain_master(-100.0, 1e-6, 1e-9, 10.0)
    assert G == 10.0 and capped


def test_performance_bound_reference():
    t = np.linspace(0, 30, 50)
    got = np.array([ppc.performance_bound(x, 2.0, 0.2, 0.2) for x in t])
    assert np.allclose(got, nv.performance_bound(t, 2.0, 0.2, 0.2), rtol=1e-14)
    assert got[0] == pytest.approx(2.0) and got[-1] > 0.2


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_ppc_unlimited_equals_printed_branches(sign):
    H, A, d = 0.5, 0.7, 4.0
    lo, hi = (-H, 1.0) if sign > 0 else (-1.0, H)
    for x in np.linspace(lo + 0.01, hi - 0.01, 41):
        out, viol = ppc.ppc_output(x * A, A, H, sign, d, 1e-3, math.inf, 0.0, 0.0)
        assert not viol
        assert out == pytest.approx(nv.ppc_unlimited(x * A, A, H, sign > 0, d), rel=1e-10, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e6, 1e6), st.floats(0.01, 3.0), st.sampled_from([1.0, -1.0]),
       st.sampled_from([math.inf, 50.0, 400.0]))
def test_ppc_never_nan_counts_violations_and_is_monotone(e, A, sign, g_max):
    H, d = 0.5, 4.0
    c = g_max * A * A / d
    ylo = yhi = 0.0
    if not math.isinf(g_max) and c > (1 / H + 1) ** 2:
        yhi = ppc.ppc_slope_limit(c, H, 0.5, -H + 1e-3, 1 - 1e-3)
        ylo = ppc.ppc_slope_limit(c, H, -0.25, -H + 1e-3, 1 - 1e-3)
    out, viol = ppc.ppc_output(e, A, H, sign, d, 1e-3, g_max, ylo, yhi)
    assert math.isfinite(out)
    y = sign * e / A
    assert viol == (not (-H < y < 1.0))
    # monotone in e and of the sign of e
    out2, _ = ppc.ppc_output(e + 1e-3 * max(1.0, abs(e)), A, H, sign, d, 1e-3, g_max, ylo, yhi)
    assert out2 >= out - 1e-9 * max(1.0, abs(out))
    assert out * e >= 0 or abs(out) < 1e-12
    if not math.isinf(g_max):  # the slope never exceeds the limit (finite differences)
        h = 1e-6 * max(A, abs(e))
        o1, _ = ppc.ppc_output(e - h, A, H, sign, d, 1e-3, g_max, ylo, yhi)
        o2, _ = ppc.ppc_output(e + h, A, H, sign, d, 1e-3, g_max, ylo, yhi)
        assert (o2 - o1) / (2 * h) <= g_max * (1 + 1e-3) + 1e-6


def test_fuzzy_basis_equals_full_reference_and_update_follows_61():
    rng = np.random.default_rng(1)
    for _ in range(200):
        qd, q = rng.uniform(-4, 4), rng.uniform(-2, 2)
        idx, w = fuzzy.fuzzy_rules(qd, q, 3.0, 1.5)
        s = np.zeros(N_RULES)
        np.add.at(s, np.array(idx), np.array(w))
        assert np.allclose(s, nv.fuzzy_basis(qd, q, 3.0, 1.5, N_MF), atol=1e-12)
        theta = rng.normal(size=N_RULES)
        before = theta.copy()
        err, lam, dt = rng.normal(), 0.2, 1e-3
        f = fuzzy.fuzzy_output_and_update(theta, qd, q, 3.0, 1.5, err, lam, 0.0, 1e9, dt)
        assert f == pytest.approx(before @ s, rel=1e-12, abs=1e-12)                # (57)
        assert np.allclose(theta, before + dt * lam * s * err, atol=1e-14)          # (61)


def test_fuzzy_projection_bounds_weights():
    theta = np.zeros(N_RULES)
    for _ in range(10000):
        fuzzy.fuzzy_output_and_update(theta, 0.1, 0.2, 3.0, 1.5, 1e3, 1.0, 0.0, 5.0, 1e-3)
    assert np.max(np.abs(theta)) <= 5.0 and np.max(theta) == 5.0


def _slope_limit_confirmed(c, H, y0, lo, hi):
    """The previous solver: every Newton iterate is confirmed by one more evaluation."""
    pos = y0 >= 0.0
    a, b = (0.0, hi) if pos else (lo, 0.0)
    y = min(max(y0, a), b)
    for _ in range(60):
        f, df = ppc._slope(y, H)
        f -= c
        if abs(f) <= 1e-9 * c:
            break
        if (f < 0.0) == pos:
            a = y
        else:
            b = y
        yn = y - f / df if df != 0.0 else 0.5 * (a + b)
        if not (a < yn < b):
            yn = 0.5 * (a + b)
        y = yn
    return y


@pytest.mark.parametrize("g_max", [198.98, 411.53, 50.0])
def test_ppc_slope_limit_short_step_exit_keeps_the_root(g_max):
    """Along A(t) with the tick-to-tick warm start of side_tick (and from cold starts): the
    solver that ends after a Newton step < PPC_NEWTON_STEP_TOL returns a point with
    |f - c| <= 1e-9 c (the solver's tolerance) and the same root as the confirming solver
    to 1e-13."""
    H, d, xc = 0.5, 4.0, 1e-3
    yhi = ylo = 0.0
    rhi = rlo = 0.0
    for k in range(0, 60000, 3):
        A = ppc.performance_bound(k * 1e-3, 2.0, 0.2, 0.2)
        c = g_max * A * A / d
        if c <= (1.0 / H + 1.0) ** 2:
            break
        for side in (1, -1):
            y0 = (yhi if yhi > 0.0 else 0.5) if side > 0 else (ylo if ylo < 0.0 else -0.5 * H)
            r0 = (rhi if rhi > 0.0 else 0.5) if side > 0 else (rlo if rlo < 0.0 else -0.5 * H)
            y = ppc.ppc_slope_limit(c, H, y0, -H + xc, 1.0 - xc)
            r = _slope_limit_confirmed(c, H, r0, -H + xc, 1.0 - xc)
            assert abs(ppc._slope(y, H)[0] - c) <= 1e-9 * c
            assert abs(y - r) <= 1e-13
            if side > 0:
                yhi, rhi = y, r
            else:
                ylo, rlo = y, r
