"""Honest metrics (issue 15 item 5): the envelope exceedance is counted for every controller
against the same A(t), and P_side_star is defined (NaN: no controlled port) where no side
passivity controller acts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_net.model.controllers import controller_values, parse_controller
from teleop_net.kernels.layout import R_A, R_E, R_E_SIDE, R_NVIOL, R_P_SIDE, R_P_SIDE_STAR, R_T, R_TAU
from teleop_net.kernels.plant import gravity
from teleop_net.kernels.ppc import performance_bound
from teleop_net.model.robots import make_plant_params
from teleop_net.sim import make_experiment, run_experiment

CONTROLLERS = ("proposed", "wave-tdpa", "pd-d", "wave")


@pytest.fixture(scope="module")
def runs():
    return {c: run_experiment(make_experiment(c, "sharp_varying", "free", 6.0)) for c in CONTROLLERS}


def _recount(rec, H):
    """Joint-ticks with e outside (-H A, A) (mirrored by the sign of e(0)), in numpy."""
    e = rec[:, R_E:R_E + 3]
    A = rec[:, R_A:R_A + 1]
    sign = np.where(e[0] >= 0.0, 1.0, -1.0)
    y = e / A * sign
    return int(np.sum(~((-H < y) & (y < 1.0))))


@pytest.mark.parametrize("ctrl", CONTROLLERS)
def test_every_controller_is_judged_against_the_same_envelope(runs, ctrl):
    res = runs[ctrl]
    v = controller_values(parse_controller(ctrl))
    for rec, side in ((res.rec_m, "master"), (res.rec_s, "slave")):
        A = np.array([performance_bound(t, v["A0"], v["Ainf"], v["L"]) for t in rec[:, R_T]])
        assert np.array_equal(rec[:, R_A], A)          # the same A(t) for all four
        n = _recount(rec, v["H"])
        assert res.metrics[f"ppc_violations_{side}"] == n == int(rec[:, R_NVIOL].sum())
        eoa = res.metrics[f"e_over_A_max_{side}"]
        assert eoa is not None and math.isfinite(eoa)
        assert eoa == pytest.approx(float(np.max(np.abs(rec[:, R_E:R_E + 3]) / rec[:, R_A:R_A + 1])))
    # sharp delays with the default operator: the envelope is infeasible (docs/findings.md),
    # so every controller exceeds it somewhere, the baselines included
    assert res.metrics["ppc_violations_master"] + res.metrics["ppc_violations_slave"] > 0


def test_P_side_star_only_where_a_side_controller_acts(runs):
    for ctrl in CONTROLLERS:
        m = runs[ctrl].metrics
        for rec in (runs[ctrl].rec_m, runs[ctrl].rec_s):
            controlled = ctrl == "proposed"
            assert np.all(np.isfinite(rec[:, R_P_SIDE_STAR])) == controlled
            assert np.all(np.isnan(rec[:, R_P_SIDE_STAR])) != controlled
            assert np.all(np.isnan(rec[:, R_E_SIDE])) != controlled
            observed = ctrl in ("proposed", "wave-tdpa")   # the side observers (49)-(50)
            assert np.all(np.isfinite(rec[:, R_P_SIDE])) == observed
        for k in ("min_P_m_star", "min_P_s_star", "min_E_m", "min_E_s"):
            assert math.isnan(m[k]) != (ctrl == "proposed"), (ctrl, k)
        for k in ("min_P_m", "min_P_s"):
            assert math.isnan(m[k]) != (ctrl in ("proposed", "wave-tdpa")), (ctrl, k)
    # with its controller off, what the master/slave observers see is not kept >= 0 (the
    # audit's case: sharp delays, contact, no gravity compensation)
    m = run_experiment(make_experiment("wave-tdpa,grav_comp=0", "sharp_varying", "contact", 20.0)).metrics
    assert min(m["min_P_m"], m["min_P_s"]) < 0
    # where the controller acts, the controlled power is >= 0 (round-off)
    assert runs["proposed"].metrics["min_P_m_star"] >= -1e-12
    assert runs["proposed"].metrics["min_P_s_star"] >= -1e-12


@pytest.mark.parametrize("ctrl", CONTROLLERS)
@pytest.mark.parametrize("grav", [0, 1])
def test_gravity_policy_reaches_the_torque(ctrl, grav):
    """At t = 0 both arms rest at home with nothing received: every controller's own output
    is zero, so the applied torque is exactly the compensation g(q) of the nominal model
    (grav_comp=1, the default of all four) or zero (grav_comp=0)."""
    res = run_experiment(make_experiment(f"{ctrl},grav_comp={grav}", "constant_200ms", "free", 0.002))
    for rec, plant in ((res.rec_m, "phantom_omni"), (res.rec_s, "phantom_desktop")):
        g = np.zeros(3)
        gravity(np.zeros(3), make_plant_params(plant), g)
        assert np.abs(g).max() > 0
        assert np.allclose(rec[0, R_TAU:R_TAU + 3], grav * g, rtol=1e-12, atol=1e-15)
