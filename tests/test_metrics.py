"""metrics: the jitted compute_metrics and the vectorised operator_reference against
the plain per-column numpy code they replaced (kept here, verbatim, as the reference) and
against the kernel's human_reference called tick by tick."""

import math

import numpy as np
import pytest

from teleop_net.model import metrics
from teleop_net.kernels.layout import (
    R_COUT, R_CIN, R_E, R_E_CHAN, R_E_SIDE, R_G_CHAN, R_G_SIDE, R_NSAT, R_NVIOL, R_P_CHAN_PAPER, R_P_CHAN_STAR, R_P_CHAN_EXACT, R_P_SIDE, R_P_SIDE_STAR,
    R_Q, R_QD, R_QR, R_TAU, R_TEST, R_TEXT, R_TR, R_VI, R_A, R_SAFE, REC_WIDTH,
)
from teleop_net.kernels.operator import (
    SCENARIO_CONTACT, SCENARIO_FREE, human_reference, make_human_params,
)
from teleop_net.model.metrics import CONTACT_THRESHOLD_NM
from teleop_net.sim import DT, SCENARIOS, make_experiment, run_experiment


# ---- the reference: teleop_net/model/metrics.py as of c452e77 ----------------------------------

def _ref_stats(x: np.ndarray, prefix: str, unit: str, out: dict) -> None:
    """rms and max |x| per joint, over the whole run and over its second half."""
    x = np.asarray(x, dtype=np.float64)
    half = x[x.shape[0] // 2:]
    for name, seg in (("", x), ("_2nd_half", half)):
        ok = seg[np.all(np.isfinite(seg), axis=1)]
        if ok.size == 0:
            rms = [math.nan] * 3
            mx = [math.nan] * 3
        else:
            rms = np.sqrt(np.mean(ok ** 2, axis=0)).tolist()
            mx = np.max(np.abs(ok), axis=0).tolist()
        out[f"{prefix}_rms_{unit}{name}"] = rms
        out[f"{prefix}_max_{unit}{name}"] = mx


def _ref_finite_min(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.min()) if a.size else math.nan


def ref_operator_reference(scenario: int, n: int, dt: float) -> np.ndarray:
    """The operator model's intended motion q_ref(t) at the n ticks [rad]."""
    hp = make_human_params(scenario)
    out = np.zeros((n, 3))
    qd = np.zeros(3)
    for k in range(n):
        human_reference(k * dt, hp, out[k], qd)
    return out


def ref_compute_metrics(rec_m: np.ndarray, rec_s: np.ndarray, delays: np.ndarray | None = None,
                    dt: float = 1e-3, q_ref: np.ndarray | None = None) -> dict:
    """Metrics of one run.

    Parameters
    ----------
    rec_m, rec_s : ndarray (n, REC_WIDTH)
        Master and slave recordings (:data:`teleop_net.kernels.layout.REC_COLUMNS`).
    delays : ndarray (n, 2), optional
        T1(t), T2(t) at the send instants [s].
    dt : float
        Control period [s].
    """
    n = min(len(rec_m), len(rec_s))
    m, s = rec_m[:n], rec_s[:n]
    out: dict = {"ticks": int(n), "duration_s": float(n * dt)}
    # position errors (12)-(13): e_pm = q_s(t-T2) - q_m (master), e_ps = q_m(t-T1) - q_s
    _ref_stats(s[:, R_QR:R_QR + 3] - s[:, R_Q:R_Q + 3], "e_ps", "rad", out)
    _ref_stats(m[:, R_QR:R_QR + 3] - m[:, R_Q:R_Q + 3], "e_pm", "rad", out)
    # torque errors: e_tm = tau_h*(t) - tau_e*(t-T2), e_ts = tau_h*(t-T1) - tau_e*(t)
    _ref_stats(m[:, R_TEST:R_TEST + 3] - m[:, R_TR:R_TR + 3], "e_tm", "Nm", out)
    _ref_stats(s[:, R_TR:R_TR + 3] - s[:, R_TEST:R_TEST + 3], "e_ts", "Nm", out)
    # motion: did the operator get the master where intended, did the slave move at all?
    if q_ref is not None and n:
        qr = q_ref[:n]
        out["operator_error_rms_rad"] = np.sqrt(np.mean((qr - m[:, R_Q:R_Q + 3]) ** 2, axis=0)).tolist()
        sd = np.std(qr, axis=0)
        sd = np.where(sd > 1e-9, sd, np.nan)
        out["master_motion_ratio"] = (np.std(m[:, R_Q:R_Q + 3], axis=0) / sd).tolist()
        out["slave_motion_ratio"] = (np.std(s[:, R_Q:R_Q + 3], axis=0) / sd).tolist()
    # total errors against the PPC envelope
    for side, r in (("master", m), ("slave", s)):
        out[f"ppc_violations_{side}"] = int(np.sum(r[:, R_NVIOL]))
        A = r[:, R_A:R_A + 1]
        if n and np.all(A > 0):
            out[f"e_over_A_max_{side}"] = float(np.nanmax(np.abs(r[:, R_E:R_E + 3]) / A))
        else:  # a recording without an envelope (A <= 0 or NaN somewhere)
            out[f"e_over_A_max_{side}"] = math.nan
    # passivity: observed power and cumulative energy after control, per port
    out["min_P_cm_star"] = _ref_finite_min(m[:, R_P_CHAN_STAR])
    out["min_P_cs_star"] = _ref_finite_min(s[:, R_P_CHAN_STAR])
    out["min_P_m_star"] = _ref_finite_min(m[:, R_P_SIDE_STAR])
    out["min_P_s_star"] = _ref_finite_min(s[:, R_P_SIDE_STAR])
    out["min_P_m"] = _ref_finite_min(m[:, R_P_SIDE])
    out["min_P_s"] = _ref_finite_min(s[:, R_P_SIDE])
    out["min_E_cm"] = _ref_finite_min(m[:, R_E_CHAN])
    out["min_E_cs"] = _ref_finite_min(s[:, R_E_CHAN])
    out["min_E_m"] = _ref_finite_min(m[:, R_E_SIDE])
    out["min_E_s"] = _ref_finite_min(s[:, R_E_SIDE])
    out["active_frac_cm"] = float(np.mean(m[:, R_G_CHAN] != 0.0)) if n else 0.0
    out["active_frac_cs"] = float(np.mean(s[:, R_G_CHAN] != 0.0)) if n else 0.0
    out["active_frac_m"] = float(np.mean(m[:, R_G_SIDE] != 0.0)) if n else 0.0
    out["active_frac_s"] = float(np.mean(s[:, R_G_SIDE] != 0.0)) if n else 0.0
    # channel energy audit: P_com - (P_cm* + P_cs* + dE/dt), exact and paper observers
    p_com = m[:, R_VI] - s[:, R_VI]
    dE = m[:, R_CIN] - m[:, R_COUT] + s[:, R_CIN] - s[:, R_COUT]
    scale = max(float(np.max(np.abs(p_com))) if n else 0.0, 1e-300)
    out["audit_residual_exact"] = float(np.max(np.abs(p_com - m[:, R_P_CHAN_EXACT] - s[:, R_P_CHAN_EXACT] - dE))) if n else 0.0
    out["audit_residual_paper"] = float(np.max(np.abs(p_com - m[:, R_P_CHAN_PAPER] - s[:, R_P_CHAN_PAPER] - dE))) if n else 0.0
    out["audit_scale"] = scale
    out["channel_energy_min"] = float(np.min(np.cumsum(dE) * dt)) if n else 0.0
    # actuator health: saturation, chatter (tick-to-tick torque change), speed
    for side, r in (("master", m), ("slave", s)):
        out[f"saturation_frac_{side}"] = float(np.sum(r[:, R_NSAT]) / (3 * max(n, 1)))
        dtau = np.abs(np.diff(r[:, R_TAU:R_TAU + 3], axis=0))
        out[f"chatter_mean_Nm_{side}"] = float(np.mean(dtau)) if len(dtau) else 0.0
        out[f"chatter_p99_Nm_{side}"] = float(np.percentile(dtau, 99)) if len(dtau) else 0.0
        out[f"qd_max_rad_s_{side}"] = float(np.max(np.abs(r[:, R_QD:R_QD + 3]))) if n else 0.0
        out[f"safe_frac_{side}"] = float(np.mean(r[:, R_SAFE] > 0)) if n else 0.0
    out["finite"] = bool(np.all(np.isfinite(m[:, R_Q:R_Q + 6])) and np.all(np.isfinite(s[:, R_Q:R_Q + 6])))
    # contact: how much of the human's torque reaches the wall
    te = s[:, R_TEXT]
    th = m[:, R_TEXT]
    contact = te > CONTACT_THRESHOLD_NM
    out["contact_frac"] = float(np.mean(contact)) if n else 0.0
    if np.any(contact):
        out["contact_tau_e_mean_Nm"] = float(np.mean(te[contact]))
        out["contact_tau_h_mean_Nm"] = float(np.mean(th[contact]))
        out["contact_force_ratio"] = float(np.mean(te[contact]) / max(np.mean(th[contact]), 1e-12))
    else:
        out["contact_tau_e_mean_Nm"] = 0.0
        out["contact_tau_h_mean_Nm"] = 0.0
        out["contact_force_ratio"] = math.nan
    if delays is not None and len(delays):
        d = delays[:n]
        out["T1_mean_s"], out["T2_mean_s"] = float(d[:, 0].mean()), float(d[:, 1].mean())
        out["T1_max_s"], out["T2_max_s"] = float(d[:, 0].max()), float(d[:, 1].max())
        rate = np.diff(d, axis=0) / dt
        out["T_rate_min"] = float(rate.min()) if len(rate) else 0.0
        out["T_rate_max"] = float(rate.max()) if len(rate) else 0.0
    return out




# ---- comparison ------------------------------------------------------------------------

REL = 1e-12  # the bound the rewrite promises; the sums are in the old order (bit-exact)
ABS = 1e-300


def _assert_same(new: dict, old: dict, path="metrics"):
    assert list(new) == list(old), f"{path}: keys or their order differ"
    for k in old:
        a, b = new[k], old[k]
        where = f"{path}[{k!r}]"
        if isinstance(b, dict):
            _assert_same(a, b, where)
        elif isinstance(b, list):
            assert isinstance(a, list) and len(a) == len(b), where
            for x, y in zip(a, b):
                _assert_float(x, y, where)
        elif isinstance(b, float):
            _assert_float(a, b, where)
        else:  # int, bool
            assert type(a) is type(b) and a == b, (where, a, b)


def _assert_float(a, b, where):
    assert isinstance(a, float), (where, type(a))
    if math.isnan(b):
        assert math.isnan(a), (where, a, b)
    elif math.isinf(b):
        assert a == b, (where, a, b)
    else:
        assert abs(a - b) <= REL * abs(b) + ABS, (where, a, b, (a - b) / (b or 1.0))


# ---- the operator reference ------------------------------------------------------------

@pytest.mark.parametrize("scenario", [SCENARIO_FREE, SCENARIO_CONTACT])
@pytest.mark.parametrize("n,dt", [(0, DT), (1, DT), (2, DT), (1999, DT), (25_001, DT),
                                  (40, 0.37)])
def test_operator_reference_is_human_reference_per_tick(scenario, n, dt):
    old = ref_operator_reference(scenario, n, dt)
    new = metrics.operator_reference(scenario, n, dt)
    assert new.shape == old.shape == (n, 3)
    # the same expressions; numpy's sin against libm's and the kernel's compile flags
    # (contraction) differ in the last bit at most (seen: <= 6e-16 at 300 000 ticks)
    assert np.allclose(new, old, rtol=0.0, atol=1e-12)


def test_operator_reference_takes_other_human_parameters():
    for scen in (SCENARIO_FREE, SCENARIO_CONTACT):
        hp = make_human_params(scen, amp=(0.1, -0.2, 0.05), freq=(1.1, 0.05, 2.0),
                               phase=(1.0, -2.0, 0.3), t_ramp=0.123, t_on=0.5, t_off=0.9,
                               t_move=0.25, q_home=(0.1, -0.3, 0.2), q_push=-0.4)
        n = 3000
        old = np.zeros((n, 3))
        qd = np.zeros(3)
        for k in range(n):
            human_reference(k * DT, hp, old[k], qd)
        assert np.allclose(metrics.operator_reference(scen, n, DT, hp), old, rtol=0.0, atol=1e-12)


# ---- compute_metrics on simulated runs -------------------------------------------------

RUNS = [  # (controller, profile, scenario, duration): odd tick counts, both halves
    ("proposed", "slow_varying", "free", 12.3),
    ("proposed", "sharp_varying", "contact", 14.0),
    ("wave-tdpa", "sharp_varying", "contact", 9.001),
    ("pd-d", "slow_varying", "contact", 6.0),
    ("wave", "constant_asym", "free", 5.0),
]


@pytest.fixture(scope="module", params=RUNS, ids=lambda r: "-".join(map(str, r)))
def run(request):
    ctrl, prof, scen, dur = request.param
    return run_experiment(make_experiment(ctrl, prof, scen, dur, 0))


def test_run_metrics_equal_the_per_column_reference(run):
    n = len(run.rec_m)
    q_ref = ref_operator_reference(SCENARIOS[run.experiment.scenario], n, DT)
    old = ref_compute_metrics(run.rec_m, run.rec_s, run.delays, DT, q_ref)
    old["link_fwd"] = run.counters["fwd"]
    old["link_bwd"] = run.counters["bwd"]
    _assert_same(run.metrics, old)  # what run_experiment reports, every key


@pytest.mark.parametrize("rows", [1, 2, 7, 64, 1000, 2500])
def test_short_prefixes_of_a_run(run, rows):
    n = len(run.rec_m)
    q_ref = metrics.operator_reference(SCENARIOS[run.experiment.scenario], n, DT)
    want = ref_compute_metrics(run.rec_m[:rows], run.rec_s[:rows], run.delays[:rows], DT,
                               q_ref[:rows])
    got = metrics.compute_metrics(run.rec_m[:rows], run.rec_s[:rows], run.delays[:rows], DT,
                                  q_ref[:rows])
    _assert_same(got, want)


def test_other_array_types_are_accepted():
    """Read-only, strided, float32 or Fortran-ordered recordings: the same metrics as the
    plain float64 copies (the jitted pass is compiled for one array type only)."""
    m, s, d, q = _synthetic(3000, seed=5)
    want = ref_compute_metrics(m, s, d, DT, q)
    ro_m, ro_s = m.copy(), s.copy()
    ro_m.setflags(write=False)
    ro_s.setflags(write=False)
    _assert_same(metrics.compute_metrics(ro_m, ro_s, d, DT, q), want)
    _assert_same(metrics.compute_metrics(np.asfortranarray(m), s, d, DT, np.asfortranarray(q)),
                 want)
    wide = np.zeros((3000, 2 * REC_WIDTH))
    wide[:, ::2] = m
    _assert_same(metrics.compute_metrics(wide[:, ::2], s, d, DT, q), want)
    m32 = m.astype(np.float32)
    _assert_same(metrics.compute_metrics(m32, s, d, DT, q),
                 ref_compute_metrics(m32.astype(np.float64), s, d, DT, q))


# ---- compute_metrics on synthetic recordings: the edge cases ---------------------------

def _synthetic(n, seed=0):
    rng = np.random.default_rng(seed)
    m = rng.standard_normal((n, REC_WIDTH))
    s = rng.standard_normal((n, REC_WIDTH))
    for r in (m, s):
        r[:, R_A] = rng.uniform(0.1, 2.0, n)
        r[:, R_NVIOL] = rng.integers(0, 4, n)
        r[:, R_NSAT] = rng.integers(0, 4, n)
        r[:, R_G_CHAN] = np.where(rng.random(n) < 0.3, rng.standard_normal(n), 0.0)
        r[:, R_G_SIDE] = np.where(rng.random(n) < 0.2, rng.standard_normal(n), 0.0)
        r[:, R_SAFE] = rng.integers(0, 2, n)
        r[:, R_TEXT] = rng.uniform(-0.01, 0.02, n)
        r[:, R_TAU:R_TAU + 3] = np.round(r[:, R_TAU:R_TAU + 3], 1)  # ties for the percentile
    d = np.cumsum(rng.uniform(-1e-4, 1e-4, (n, 2)), axis=0) + 0.2
    q = rng.standard_normal((n, 3))
    return m, s, d, q


def _both(m, s, d, q, rows=None):
    if rows is not None:
        m, s, d, q = m[:rows], s[:rows], d[:rows], q[:rows]
    want = ref_compute_metrics(m, s, d, DT, q)
    got = metrics.compute_metrics(m, s, d, DT, q)
    _assert_same(got, want)
    return got


@pytest.mark.parametrize("n", [0, 1, 2, 3, 10, 4097, 20_000])
def test_synthetic_sizes(n):
    m, s, d, q = _synthetic(n)
    _both(m, s, d, q if n else None)
    _both(m, s, None, None)


@pytest.mark.filterwarnings("ignore:All-NaN slice")  # the reference's np.nanmax
@pytest.mark.parametrize("rows", [None, 6001])
def test_non_finite_values_are_handled_like_before(rows):
    m, s, d, q = _synthetic(9000, seed=1)
    with np.errstate(all="ignore"):
        _both(m, s, d, q, rows)  # all finite
        m[100, R_QR + 1] = np.nan          # e_pm row left out of its statistics
        s[5000, R_TEST] = np.inf           # e_ts row left out
        s[7000:7010, R_QR:R_QR + 3] = np.nan  # e_ps rows, in the second half
        m[200, R_P_CHAN_STAR] = -np.inf            # finite minima skip +-inf and NaN
        s[300:400, R_E_SIDE] = np.nan
        m[50, R_E_CHAN] = np.inf
        m[10, R_E] = np.nan                # nanmax of |e|/A
        got = _both(m, s, d, q, rows)
        assert got["finite"]
        m[4000, R_QD + 2] = np.nan         # state not finite; qd max NaN
        s[20, R_TAU] = np.inf              # chatter mean inf, p99 inf/nan as numpy's
        got = _both(m, s, d, q, rows)
        assert not got["finite"]
        s[8000, R_Q] = np.inf
        m[:, R_VI] = np.nan                # audit NaN
        s[3:5, R_A] = 0.0                  # no envelope: e_over_A NaN
        _both(m, s, d, q, rows)
        m[:, R_QR:R_QR + 3] = np.nan       # no finite row at all: NaN statistics
        m[:, R_E:R_E + 3] = np.nan
        _both(m, s, d, q, rows)


def test_no_contact_and_constant_signals():
    m, s, d, q = _synthetic(5000, seed=2)
    s[:, R_TEXT] = 0.0                     # no contact: ratio NaN
    q[:, 1] = 0.25                         # a joint the operator does not move: NaN ratio
    m[:, R_Q + 2] = 0.1                    # a joint that does not move: std of a constant
    m[:, R_TAU:R_TAU + 3] = 1.0            # no chatter: all dtau 0
    _both(m, s, d, q)


@pytest.mark.parametrize("n", [70_000, 200_003])
def test_chatter_percentile_is_numpys(n):
    rng = np.random.default_rng(n)
    m = np.zeros((n, REC_WIDTH))
    s = np.zeros((n, REC_WIDTH))
    m[:, R_TAU:R_TAU + 3] = np.cumsum(rng.standard_cauchy((n, 3)), axis=0)  # heavy tail
    s[:, R_TAU:R_TAU + 3] = np.round(rng.standard_normal((n, 3)), 2)          # many ties
    got = metrics.compute_metrics(m, s, None, DT, None)
    for r, side in ((m, "master"), (s, "slave")):
        dtau = np.abs(np.diff(r[:, R_TAU:R_TAU + 3], axis=0))
        assert got[f"chatter_p99_Nm_{side}"] == float(np.percentile(dtau, 99))
        assert got[f"chatter_mean_Nm_{side}"] == pytest.approx(float(np.mean(dtau)), rel=1e-13)

