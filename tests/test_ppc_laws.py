"""The PPC laws of issue 15 item 1 (docs/model.md section 7): ``ppc=sampled`` (default),
``slope_limited`` (the law before), ``printed`` and ``off``.

Kernel level: the sampled law's root against bisection, the barrier it is in steady state,
its bounds; a closed loop on the real arm inertia through the kernel itself; the frozen-slope
linearisation over the joint range (and where that guarantee ends). Lockstep runs: the
envelope kept where the operator obeys the (1 + H) A_inf per round trip bound, kept at
least as well as the slope-limited law on the shipped scenarios, a barrier rather than a P
gain, and the printed law's chatter that the sampled law does not have.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import naive_control as nv
from teleop_net import sim
from teleop_net.model.controllers import make_controller_params, parse_controller, resolve_plant_dependent
from teleop_net.errors import InputError
from teleop_net.kernels import layout as L
from teleop_net.kernels import operator as op
from teleop_net.kernels import ppc
from teleop_net.kernels.plant import PP_Q_MAX, PP_Q_MIN, PP_TAU_MAX, mass_matrix
from teleop_net.kernels.side import make_side_state
from teleop_net.model.robots import make_plant_params, min_joint_inertia

H, D, XC = 0.5, 4.0, 1e-3
DT, UNIT = 1e-3, 1e-3


# ---- the spec -------------------------------------------------------------------------------

def test_named_laws_numeric_aliases_and_round_trip():
    code = {"sampled": L.PPC_SAMPLED, "slope_limited": L.PPC_SLOPE_LIMITED,
            "printed": L.PPC_PRINTED, "off": L.PPC_OFF}
    for name, c in code.items():
        spec = parse_controller(f"proposed,ppc={name}")
        assert dict(spec.overrides)["ppc"] == c
        assert parse_controller(spec.describe()) == spec and f"ppc={name}" in spec.describe()
    assert dict(parse_controller("proposed,ppc=0").overrides)["ppc"] == L.PPC_OFF
    assert dict(parse_controller("proposed,ppc=1.0").overrides)["ppc"] == L.PPC_SAMPLED
    cp = make_controller_params(parse_controller("proposed"), L.ROLE_SLAVE, DT, 0)
    assert cp[L.CP_PPC_ON] == L.PPC_SAMPLED                           # the default
    pp = make_plant_params("phantom_desktop")
    cp = resolve_plant_dependent(make_controller_params(
        parse_controller("proposed,ppc=printed"), L.ROLE_SLAVE, DT, 0), pp)
    assert math.isinf(cp[L.CP_PPC_GMAX])                               # printed: no limit
    for bad in ("ppc=fast", "ppc=2", "ppc=0.5", "ppc_gmax=0", "ppc_gmax=-3"):
        with pytest.raises(InputError):
            parse_controller(f"proposed,{bad}")


def test_unknown_law_is_one_line_exit_2():
    r = subprocess.run([sys.executable, "-m", "teleop_net.cli", "sim", "--controller",
                        "proposed,ppc=fast", "--duration", "0.1"], capture_output=True,
                       text=True, timeout=600)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr
    assert "ppc" in lines[0] and "fast" in lines[0] and "sampled" in lines[0]


# ---- the kernel -----------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(st.floats(-50.0, 50.0), st.floats(1e-4, 50.0), st.floats(0.05, 0.95),
       st.floats(-0.9, 0.9))
def test_sampled_root_equals_bisection(z, c, h, y0):
    lo, hi = -h + XC, 1.0 - XC
    y, at_end, dydz = ppc.ppc_sampled_root(z, c, h, y0 * min(h, 1.0), lo, hi)
    ref = nv.ppc_sampled_root(z, c, h, lo, hi)
    assert lo <= y <= hi
    assert abs(y - ref) <= 1e-9 * max(1.0, abs(ref)) + 1e-12
    assert at_end == (ref in (lo, hi))
    if not at_end:               # 1/phi' a step from the root (only the warm start uses it)
        assert dydz == pytest.approx(1.0 / (1.0 + c * nv.rr_prime(y, h)), rel=1e-3)


@settings(max_examples=300, deadline=None)
@given(st.floats(-0.49, 0.99), st.floats(0.05, 2.5), st.sampled_from([1.0, -1.0]),
       st.floats(1e-3, 0.02))
def test_sampled_output_is_the_printed_barrier_in_steady_state(y, A, sign, kappa):
    """With the prediction at rest (e0 = e + kappa F(e): what last tick's output did is what
    it will do), the output is the printed law F(e): the barrier itself, unbounded towards
    the edge."""
    e = sign * y * A
    F = sign * nv.ppc_printed_plus(y, H, D, A)
    y_lo, y_hi = -H + XC, 1.0 - XC
    if not (y_lo < y < y_hi):
        return
    u, yp, _, _ = ppc.ppc_output_sampled(e + kappa * F, A, H, sign, D, XC, kappa, 0.0, 0.0, 0.0)
    assert u == pytest.approx(F, rel=1e-7, abs=1e-7)
    assert yp == pytest.approx(y, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e6, 1e6), st.floats(0.05, 2.5), st.sampled_from([1.0, -1.0]),
       st.floats(1e-3, 0.02))
def test_sampled_output_finite_monotone_and_inside(e0, A, sign, kappa):
    u, y, z, dydz = ppc.ppc_output_sampled(e0, A, H, sign, D, XC, kappa, 0.0, 0.0, 0.0)
    assert math.isfinite(u) and -H + XC <= y <= 1.0 - XC      # the prediction stays inside
    assert u * e0 >= 0 or abs(u) < 1e-9
    step = 1e-6 * max(A, abs(e0))
    u2, _, _, _ = ppc.ppc_output_sampled(e0 + step, A, H, sign, D, XC, kappa, y, z, dydz)
    # monotone, and its slope below 1/kappa (the resolvent of a monotone map) inside
    assert u2 >= u - 1e-9 * max(1.0, abs(u))
    if y < 1.0 - XC - 1e-6 and y > -H + XC + 1e-6:
        assert (u2 - u) / step <= (1.0 / kappa) * (1 + 1e-4) + 1e-6


def _arm(name):
    pp = make_plant_params(name)
    cp = resolve_plant_dependent(make_controller_params(
        parse_controller("proposed,beta=1e-12"), L.ROLE_SLAVE, DT, 0), pp)
    return pp, cp


def _toy_loop(law, name, dist, n=4000, t0=20.0):
    """The arm (its real M(q), torque limits) under the PPC alone, holding its posture
    (rr = delta q0, so e(0) = 0) against a constant disturbance torque ``dist`` [N m],
    through the kernels (semi-implicit Euler)."""
    pp, cp = _arm(name)
    cs = make_side_state(np.zeros(6), np.zeros(8)).cs
    cs[L.CS_PPC_SIGN:L.CS_PPC_SIGN + 3] = 1.0
    q, qd = np.array([0.0, 0.3, -0.2]), np.zeros(3)
    rr = q.copy()
    Mv, zero, out = np.zeros(9), np.zeros(3), np.zeros(3)
    lim = pp[PP_TAU_MAX:PP_TAU_MAX + 3]
    xs, us = np.zeros((n, 3)), np.zeros((n, 3))
    for k in range(n):
        t = t0 + k * DT
        A = ppc.performance_bound(t, 2.0, 0.2, 0.2)
        r = qd + q                                       # delta = 1, no force term
        e = rr - r
        if law == "sampled":
            ppc.ppc_sampled_tick(e, rr, r, zero, 0.0, t + DT, A, cp, cs, out)
        else:
            for j in range(3):
                out[j], _ = ppc.ppc_output(e[j], A, H, 1.0, D, XC, math.inf, 0.0, 0.0)
        tau = np.clip(UNIT * out, -lim, lim)
        if law == "sampled":
            ppc.ppc_sampled_applied(cs, tau, zero, UNIT)
        xs[k], us[k] = e / A, out
        mass_matrix(q, pp, Mv)
        ramp = min(1.0, k * DT / 0.2)      # a push builds up over 0.2 s (a step in one tick
        qd = qd + DT * np.linalg.solve(Mv.reshape(3, 3), tau + ramp * dist)   # is no law's)
        q = q + DT * qd
    return xs, us, A


@pytest.mark.parametrize("name", ["phantom_omni", "phantom_desktop"])
def test_sampled_closed_loop_holds_a_push_inside_without_chatter(name):
    """A push of 40 mN m per joint (built up over 0.2 s) at A ~ Ainf, where the printed
    slope 9 d/A^2 is 2-4 times the 2 J/h a held torque allows on the lightest joint: the
    sampled law holds e inside the envelope, settles without switching and ends at the
    printed barrier's value; the printed law on the same loop chatters between the torque
    limits."""
    dist = np.array([0.04, 0.04, 0.04])
    xs, us, A = _toy_loop("sampled", name, dist)
    assert np.all((xs > -H) & (xs < 1.0))
    du = np.diff(us, axis=0)
    assert np.abs(du[300:]).max() <= 1e-5 * np.abs(us[-1]).max()      # settled
    assert np.all((np.diff(np.sign(du[1:]), axis=0) != 0).sum(axis=0) < 20)   # no switching
    for j in range(3):                        # steady state: u = F(e) and u holds the push
        assert us[-1, j] == pytest.approx(nv.ppc_printed_plus(xs[-1, j], H, D, A), rel=1e-5)
        assert -UNIT * us[-1, j] == pytest.approx(dist[j], rel=1e-3)
    xp, up, _ = _toy_loop("printed", name, dist, n=1000)
    pp = make_plant_params(name)
    at_limit = np.abs(UNIT * up) >= pp[PP_TAU_MAX:PP_TAU_MAX + 3] - 1e-12
    assert at_limit[100:].mean() > 0.5                                 # bang-bang
    assert np.mean(np.diff(np.sign(np.diff(up[100:], axis=0)), axis=0) != 0) > 0.5


def _linearised_radius(name, inertia_scale, n=400, seed=0):
    """Largest spectral radius of the sampled law's closed loop, linearised at random
    slopes and postures over the joint range: e_{k+1} = e_k - h unit M(q)^-1 u_k, the law
    u_k = S (2 e_k - e_{k-1} + kappa u_{k-1}) (rr held) with S the derivative of the
    kernel's output in its prediction, taken by finite differences."""
    rng = np.random.default_rng(seed)
    pp, cp = _arm(name)
    kappa = 1.0 / cp[L.CP_PPC_GMAX]
    assert kappa == pytest.approx(DT * UNIT / min_joint_inertia(pp))
    lo, hi = pp[PP_Q_MIN:PP_Q_MIN + 3], pp[PP_Q_MAX:PP_Q_MAX + 3]
    Mv, worst = np.zeros(9), 0.0
    for _ in range(n):
        q = np.array([0.0, rng.uniform(lo[1], hi[1]), rng.uniform(lo[2], hi[2])])
        mass_matrix(q, pp, Mv)
        Kt = DT * UNIT * np.linalg.inv(Mv.reshape(3, 3) * inertia_scale)
        A = rng.uniform(0.2, 2.0)
        s = np.zeros(3)
        for j in range(3):
            e0 = rng.uniform(-0.45, 0.95) * A + kappa * rng.uniform(0, 200)
            h_ = 1e-7 * A
            u1, _, _, _ = ppc.ppc_output_sampled(e0 - h_, A, H, 1.0, D, XC, kappa, 0, 0, 0)
            u2, _, _, _ = ppc.ppc_output_sampled(e0 + h_, A, H, 1.0, D, XC, kappa, 0, 0, 0)
            s[j] = (u2 - u1) / (2 * h_)
        S, I, Z = np.diag(s), np.eye(3), np.zeros((3, 3))
        T = np.block([[I - 2 * Kt @ S, Kt @ S, -kappa * Kt @ S], [I, Z, Z],
                      [2 * S, -S, kappa * S]])
        worst = max(worst, float(np.abs(np.linalg.eigvals(T)).max()))
    return worst


@pytest.mark.parametrize("name", ["phantom_omni", "phantom_desktop"])
def test_linearised_loop_is_stable_over_the_joint_range_and_where_it_ends(name):
    """docs/model.md section 7: stable for any slope of the barrier as long as the true
    inertia is at least 3/4 of the bound the law predicts with (J_min); at 0.6 of it (a
    lighter arm than the law assumes) the same loop is unstable."""
    assert _linearised_radius(name, 1.0) < 1.0
    assert _linearised_radius(name, 0.8) < 1.0
    assert _linearised_radius(name, 0.6) > 1.0


# ---- lockstep runs --------------------------------------------------------------------------

SHIPPED = [("slow_varying", "free"), ("slow_varying", "contact"),
           ("sharp_varying", "free"), ("sharp_varying", "contact")]


def _run(ctrl, prof, scen, duration=20.0, operator=None):
    return sim.run_experiment(sim.make_experiment(ctrl, prof, scen, duration, 0,
                                                  operator=operator))


def _viol(res):
    return res.metrics["ppc_violations_master"] + res.metrics["ppc_violations_slave"]


def _round_trip_change(res):
    """max over t and joints of |r_m(t) - r_m(t - T2(t) - T1(t - T2(t)))|: by (18)-(19) the
    sum e_m(t) + e_s(t - T2) that both envelopes together must hold."""
    r = res.rec_m[:, L.R_R:L.R_R + 3]
    n = len(r)
    k = np.arange(n)
    k2 = k - np.rint(res.delays[:, 1] / DT).astype(int)
    ok = k2 >= 0
    k2c = np.clip(k2, 0, n - 1)
    k12 = k2c - np.rint(res.delays[k2c, 0] / DT).astype(int)
    ok &= k12 >= 0
    return float(np.abs(r[k[ok]] - r[k12[ok]]).max())


# An operator slow enough for the envelope (the shipped one moves 0.3-0.4 rad at 0.25-0.4 Hz
# and pushes in 1 s): 0.1 rad at 0.05 Hz, contact approach and withdrawal over 6 s.
SLOW_OPERATOR = {"free": "sine,amp=0.1,freq=0.05", "contact": "push,t_move=6,t_on=8"}


@pytest.mark.parametrize("prof,scen", SHIPPED)
def test_sampled_keeps_the_envelope_when_the_operator_is_slow_enough(prof, scen):
    res = _run("proposed", prof, scen, operator=SLOW_OPERATOR[scen])
    bound = (1 + H) * 0.2
    assert _round_trip_change(res) < bound            # the precondition, measured on the run
    assert _viol(res) == 0
    m = res.metrics
    assert max(m["saturation_frac_master"], m["saturation_frac_slave"]) == 0.0


@pytest.mark.parametrize("prof,scen", SHIPPED)
def test_sampled_keeps_the_envelope_at_least_as_well_as_slope_limited(prof, scen):
    """The shipped (fast) operator breaks the round-trip bound, so both laws violate; the
    sampled law (the default) less, and far less on the master, where no side passivity
    controller takes its push away."""
    a, b = _run("proposed,ppc=sampled", prof, scen), _run("proposed,ppc=slope_limited", prof, scen)
    assert _round_trip_change(a) > (1 + H) * 0.2
    assert _viol(a) <= _viol(b)
    assert a.metrics["ppc_violations_master"] * 5 <= b.metrics["ppc_violations_master"]


def _ratios(rec):
    """Second half: output/e per joint-tick, and how far e is towards the edge it
    approaches (y / 1 above 0, -y / H below, y = sign e / A)."""
    h = len(rec) // 2
    e, A, u = rec[h:, L.R_E:L.R_E + 3], rec[h:, L.R_A][:, None], rec[h:, L.R_PPC:L.R_PPC + 3]
    sign = np.where(rec[0, L.R_E:L.R_E + 3] >= 0, 1.0, -1.0)
    y = sign * e / A
    frac = np.where(y >= 0, y, -y / H)
    ok = np.abs(y) > 0.02
    return (u / np.where(ok, e, 1.0))[ok], frac[ok], e[ok], u[ok]


@pytest.mark.parametrize("prof,scen", SHIPPED)
def test_sampled_is_a_barrier_where_slope_limited_is_a_p_gain(prof, scen):
    """Master: the slope-limited law is exactly g_max e on every tick once g_max A^2/d <=
    (1/H + 1)^2 (the audit's finding; from t* ~ 10.4 s), while in the second half the sampled
    law is not, and its output/e ratio rises towards the envelope's edge."""
    pp = make_plant_params("phantom_omni")
    g_max = min_joint_inertia(pp) / (DT * UNIT)
    t_star = -math.log((math.sqrt((1 / H + 1) ** 2 * D / g_max) - 0.2) / 1.8) / 0.2
    rec = _run("proposed,ppc=slope_limited", prof, scen).rec_m
    late = rec[:, L.R_T] >= t_star
    e, u = rec[late, L.R_E:L.R_E + 3], rec[late, L.R_PPC:L.R_PPC + 3]
    assert late.mean() > 0.4
    assert np.all(np.abs(u - g_max * e) <= 1e-12 * np.abs(g_max * e) + 1e-15)
    ratio, frac, e, u = _ratios(_run("proposed,ppc=sampled", prof, scen).rec_m)
    assert np.mean(np.abs(u - g_max * e) <= 1e-3 * np.abs(g_max * e)) < 0.01
    inner, outer = np.median(ratio[frac < 0.3]), np.median(ratio[(frac > 0.6) & (frac < 1)])
    assert ((frac > 0.6) & (frac < 1)).sum() > 500
    assert outer > 1.2 * inner


@pytest.mark.parametrize("prof,scen", [("slow_varying", "free"), ("sharp_varying", "contact")])
def test_printed_chatters_between_the_torque_limits_sampled_does_not(prof, scen):
    p, s = _run("proposed,ppc=printed", prof, scen), _run("proposed", prof, scen)
    for side, plant in (("master", "phantom_omni"), ("slave", "phantom_desktop")):
        lim = make_plant_params(plant)[PP_TAU_MAX:PP_TAU_MAX + 3].min()
        assert p.metrics[f"saturation_frac_{side}"] > 0.1
        assert p.metrics[f"chatter_p99_Nm_{side}"] > lim            # limit to limit per tick
        assert s.metrics[f"saturation_frac_{side}"] < 0.01
        assert s.metrics[f"chatter_p99_Nm_{side}"] < 0.1 * p.metrics[f"chatter_p99_Nm_{side}"]
