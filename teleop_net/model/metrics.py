"""Run metrics from the per-tick recordings (after the run). Documented in
docs/metrics.md; every key there is produced here and nowhere else.

A recording is a row-major (n, REC_WIDTH) float64 array, 0.46 kB per row.
:func:`compute_metrics` reads both recordings once, row after row, in one jitted pass
(:func:`teleop_net.kernels.stats.rec_stats`), and adds in the order of the plain numpy
expressions it replaced (kept as the reference in tests/test_metrics.py): numpy sums an
(n, k) array over axis 0 row after row, and so does the pass (the rms, the standard
deviations' two passes). What numpy sums pairwise (the chatter and contact means) the pass
gathers into buffers for numpy to sum, and the chatter's 99th percentile is numpy's
interpolation between order statistics taken from the largest values
(:func:`teleop_net.kernels.stats.top_values`): equal to the reference bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from ..kernels.layout import REC_WIDTH
from ..pages import mapped

CONTACT_THRESHOLD_NM = 0.005  # tau_e above this counts as "in contact" [N m]


def _smoothstep5(u: np.ndarray) -> np.ndarray:
    """``operator._smoothstep5`` (value only) elementwise: the same expression, clamped."""
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    s[u <= 0.0] = 0.0
    s[u >= 1.0] = 1.0
    return s


def _ramp(t: np.ndarray, t0: float, tm: float) -> tuple:
    """smoothstep5((t - t0) / tm) over the ticks t (ascending) where it is neither 0 nor
    1: (first index, values); 0 before them, 1 after them."""
    u = (t - t0) / tm if t0 else t / tm
    if not tm > 0.0:  # not monotone: the whole range
        return 0, _smoothstep5(u)
    a = int(np.searchsorted(u, 0.0, side="right"))  # u <= 0 before a
    b = int(np.searchsorted(u, 1.0, side="left"))   # u >= 1 from b on
    return a, _smoothstep5(u[a:max(a, b)])


def operator_reference(scenario: int, n: int, dt: float, hp: np.ndarray | None = None) -> np.ndarray:
    """The operator model's intended motion q_ref(t) at the n ticks t = k dt [rad], shape
    (n, 3) (Fortran order: each joint's column contiguous):
    :func:`teleop_net.kernels.operator.human_reference` evaluated with numpy over all
    ticks at once, the same expressions in the same order: equal to the kernel's values
    to the last bit or one ulp (numpy's ``sin``, the kernel's FMA contraction;
    tests/test_metrics.py).
    ``hp``: human parameters (default ``make_human_params(scenario)``)."""
    from ..kernels.operator import (
        HP_AMP, HP_FREQ, HP_PHASE, HP_Q_HOME, HP_Q_PUSH, HP_SCENARIO, HP_T_MOVE, HP_T_OFF,
        HP_T_ON, HP_T_RAMP, OP_TABLE, SCENARIO_CONTACT, make_human_params, table_reference,
    )
    if hp is None:
        hp = make_human_params(scenario)
    hp = np.asarray(hp, dtype=np.float64)
    out = mapped((3, n))  # every element written below
    if int(hp[HP_SCENARIO]) == OP_TABLE:  # a knot table: the kernel's own interpolation
        table_reference(n, float(dt), hp, out)
        return out.T
    t = np.arange(n, dtype=np.float64) * dt  # k * dt, as the per-tick call took it
    home = hp[HP_Q_HOME:HP_Q_HOME + 3]
    if int(hp[HP_SCENARIO]) == SCENARIO_CONTACT:
        tm = hp[HP_T_MOVE]
        dq = hp[HP_Q_PUSH] - home[0]
        # home + dq (s_in - s_out), s = smoothstep5 of (t - (t_on - tm)) / tm, (t - t_off) / tm
        s_in = np.zeros(n)
        s_out = np.zeros(n)
        for sv, t0 in ((s_in, hp[HP_T_ON] - tm), (s_out, hp[HP_T_OFF])):
            a, v = _ramp(t, t0, tm)
            sv[a:a + len(v)] = v
            sv[a + len(v):] = 1.0
        np.subtract(s_in, s_out, out=s_in)
        s_in *= dq
        np.add(s_in, home[0], out=out[0])
        out[1] = home[1]
        out[2] = home[2]
        return out.T
    # home + (w amp) sin(om t + phase), w = smoothstep5(t / t_ramp); w amp = amp for w = 1
    a, w = _ramp(t, 0.0, hp[HP_T_RAMP])
    b = a + len(w)
    two_pi = 2.0 * np.pi
    sn = np.empty(n)
    for j in range(3):
        om = two_pi * hp[HP_FREQ + j]
        amp = hp[HP_AMP + j]
        np.multiply(om, t, out=sn)
        sn += hp[HP_PHASE + j]
        np.sin(sn, out=sn)
        q = out[j]
        q[:a] = 0.0 * amp * sn[:a]          # w = 0
        q[a:b] = (w * amp) * sn[a:b]
        np.multiply(amp, sn[b:], out=q[b:])  # w = 1: 1.0 * amp = amp exactly
        q += home[j]
    return out.T


# the error statistics: prefix and unit, three joints each (kernels.stats.rec_stats' order)
_STATS = (("e_ps", "rad"), ("e_pm", "rad"), ("e_tm", "Nm"), ("e_ts", "Nm"))


def _plain(a: np.ndarray, n: int) -> np.ndarray:
    """The first n rows of a recording as a writeable C-contiguous float64 array (a view
    when it is one already): the one argument type the jitted pass is compiled for."""
    a = np.asarray(a)[:n]
    if a.dtype != np.float64 or not a.flags.c_contiguous or not a.flags.writeable:
        a = np.array(a, dtype=np.float64, order="C")
    return a


def _percentile_top(top: np.ndarray, n: int, q: float) -> float:
    """``float(np.percentile(a, q))`` (method 'linear') of n values (no NaN among them),
    from ``top``: their largest values, ascending (:func:`kernels.stats.top_values`, sorted),
    at least the ``n - floor(v)`` ones numpy's virtual index v = (n - 1) q / 100 needs.
    numpy's interpolation (``_lerp``) between the two order statistics."""
    v = (n - 1) * np.true_divide(np.asanyarray(q), 100)
    lo = int(np.floor(v))
    gamma = float(v - lo)
    r = lo - (n - top.size)  # rank of order statistic lo within top
    x_lo = top[r]
    x_hi = top[min(r + 1, top.size - 1)]
    d = x_hi - x_lo
    if gamma >= 0.5:
        return float(x_hi - d * (1 - gamma))
    return float(x_lo + d * gamma)


def _p99_need(n: int) -> int:
    """How many of the largest of n values the 99th percentile reads (order statistics
    floor(v) and floor(v) + 1, v = (n - 1) 0.99)."""
    v = (n - 1) * np.true_divide(np.asanyarray(99), 100)
    return int(n - int(np.floor(v)))


def load_kernels() -> None:
    """Load (or compile) the jitted pass of :func:`compute_metrics` now, on empty input:
    :func:`teleop_net.sim.run_experiment` does it beside the simulation kernel, so the
    metrics do not pay for it after the run."""
    from ..kernels import stats as ks
    e = np.empty((0, REC_WIDTH))
    ks.rec_stats(e, e, np.empty((3, 0)), True, 1e-3, CONTACT_THRESHOLD_NM, *ks.make_stats(0))
    ks.top_values(np.zeros(1), 1)


def compute_metrics(rec_m: np.ndarray, rec_s: np.ndarray, delays: np.ndarray | None = None,
                    dt: float = 1e-3, q_ref: np.ndarray | None = None) -> dict:
    """Metrics of one run (docs/metrics.md).

    Parameters
    ----------
    rec_m, rec_s : ndarray (n, REC_WIDTH)
        Master and slave recordings (:data:`teleop_net.kernels.layout.REC_COLUMNS`).
    delays : ndarray (n, 2), optional
        T1(t), T2(t) at the send instants [s].
    dt : float
        Control period [s].
    q_ref : ndarray (>= n, 3), optional
        The operator's reference at the ticks (:func:`operator_reference`) [rad].
    """
    from ..kernels import stats as ks

    n = min(len(rec_m), len(rec_s))
    m = _plain(rec_m, n)
    s = _plain(rec_s, n)
    if q_ref is not None and n:
        qr = np.asarray(q_ref, dtype=np.float64)[:n]
        if qr.shape != (n, 3):
            raise ValueError(f"q_ref has shape {qr.shape}, expected ({n}, 3)")
        qr = np.ascontiguousarray(qr.T)  # (3, n): a view of operator_reference's array
    else:
        qr = None
    n_dtau = 3 * max(n - 1, 0)
    arrs = ks.make_stats(n)
    (sq_all, sq_half, mx_all, mx_half, cnt_all, cnt_half, q_sum, q_m2, side, run,
     dtau_m, dtau_s, te_buf, th_buf) = arrs
    dtau = (dtau_m, dtau_s)
    ks.rec_stats(m, s, qr if qr is not None else np.empty((3, 0)), qr is not None, float(dt),
                 CONTACT_THRESHOLD_NM, *arrs)
    ne = ks.N_ERR

    out: dict = {"ticks": int(n), "duration_s": float(n * dt)}
    # position errors (12)-(13): e_pm = q_s(t-T2) - q_m (master), e_ps = q_m(t-T1) - q_s;
    # torque errors: e_tm = tau_h*(t) - tau_e*(t-T2), e_ts = tau_h*(t-T1) - tau_e*(t)
    for g, (prefix, unit) in enumerate(_STATS):
        c = slice(3 * g, 3 * g + 3)
        for name, sq, cnt, mx in (("", sq_all, cnt_all, mx_all),
                                  ("_2nd_half", sq_half, cnt_half, mx_half)):
            if cnt[g]:
                out[f"{prefix}_rms_{unit}{name}"] = np.sqrt(sq[c] / cnt[g]).tolist()
                out[f"{prefix}_max_{unit}{name}"] = mx[c].tolist()
            else:
                out[f"{prefix}_rms_{unit}{name}"] = [math.nan] * 3
                out[f"{prefix}_max_{unit}{name}"] = [math.nan] * 3
    # motion: did the operator get the master where intended, did the slave move at all?
    if qr is not None:
        std = np.sqrt(q_m2 / n)
        out["operator_error_rms_rad"] = np.sqrt(sq_all[ne:ne + 3] / n).tolist()
        sd = np.where(std[0:3] > 1e-9, std[0:3], np.nan)
        out["master_motion_ratio"] = (std[3:6] / sd).tolist()
        out["slave_motion_ratio"] = (std[6:9] / sd).tolist()
    # total errors against the prescribed envelope A(t), every controller (PPC on or off)
    for k, name in enumerate(("master", "slave")):
        out[f"ppc_violations_{name}"] = int(side[k, ks.S_NVIOL])
        v = float(side[k, ks.S_E_OVER_A])
        ok = n and side[k, ks.S_A_POS] > 0.0 and v > -math.inf
        out[f"e_over_A_max_{name}"] = v if ok else math.nan
    # passivity: observed power and cumulative energy after control, per port
    for key, k, col in (("min_P_cm_star", 0, ks.S_MIN_PCS), ("min_P_cs_star", 1, ks.S_MIN_PCS),
                        ("min_P_m_star", 0, ks.S_MIN_PSS), ("min_P_s_star", 1, ks.S_MIN_PSS),
                        ("min_P_m", 0, ks.S_MIN_PS), ("min_P_s", 1, ks.S_MIN_PS),
                        ("min_E_cm", 0, ks.S_MIN_EC), ("min_E_cs", 1, ks.S_MIN_EC),
                        ("min_E_m", 0, ks.S_MIN_ES), ("min_E_s", 1, ks.S_MIN_ES)):
        v = float(side[k, col])
        out[key] = v if math.isfinite(v) else math.nan
    counts = {key: int(side[k, col]) for key, k, col in (
        ("cm", 0, ks.S_N_GC), ("cs", 1, ks.S_N_GC), ("m", 0, ks.S_N_GS), ("s", 1, ks.S_N_GS))}
    for key in ("cm", "cs", "m", "s"):
        out[f"active_frac_{key}"] = counts[key] / n if n else 0.0
    out["audit_residual_exact"] = float(run[ks.U_RES_X]) if n else 0.0
    out["audit_residual_paper"] = float(run[ks.U_RES_P]) if n else 0.0
    out["audit_scale"] = max(float(run[ks.U_P_SCALE]) if n else 0.0, 1e-300)
    out["channel_energy_min"] = float(run[ks.U_E_MIN]) if n else 0.0
    # actuator health: saturation, chatter (tick-to-tick torque change), speed
    for k, name in enumerate(("master", "slave")):
        out[f"saturation_frac_{name}"] = float(side[k, ks.S_NSAT] / (3 * max(n, 1)))
        if n_dtau:
            mean = float(np.mean(dtau[k]))  # numpy's pairwise sum, as np.mean(dtau) took it
            if mean != mean:  # a NaN among them: np.percentile's NaN
                p99 = math.nan
            else:
                need = _p99_need(n_dtau)
                p99 = _percentile_top(np.sort(ks.top_values(dtau[k], need)), n_dtau, 99)
        else:
            mean = p99 = 0.0
        out[f"chatter_mean_Nm_{name}"] = mean
        out[f"chatter_p99_Nm_{name}"] = p99
        out[f"qd_max_rad_s_{name}"] = float(side[k, ks.S_QD_MAX]) if n else 0.0
        out[f"safe_frac_{name}"] = int(side[k, ks.S_N_SAFE]) / n if n else 0.0
    out["finite"] = bool(run[ks.U_FINITE] > 0.0)
    # contact: how much of the human's torque reaches the wall
    n_contact = int(run[ks.U_N_CONTACT])
    out["contact_frac"] = n_contact / n if n else 0.0
    if n_contact:
        te_mean = np.mean(te_buf[:n_contact])
        th_mean = np.mean(th_buf[:n_contact])
        out["contact_tau_e_mean_Nm"] = float(te_mean)
        out["contact_tau_h_mean_Nm"] = float(th_mean)
        out["contact_force_ratio"] = float(te_mean / max(th_mean, 1e-12))
    else:
        out["contact_tau_e_mean_Nm"] = 0.0
        out["contact_tau_h_mean_Nm"] = 0.0
        out["contact_force_ratio"] = math.nan
    if delays is not None and len(delays):
        d = np.asarray(delays)[:n]
        out["T1_mean_s"], out["T2_mean_s"] = float(d[:, 0].mean()), float(d[:, 1].mean())
        out["T1_max_s"], out["T2_max_s"] = float(d[:, 0].max()), float(d[:, 1].max())
        if len(d) > 1:
            # min (max) of diff / dt is min (max) of diff, / dt: rounding is monotone
            dd = d[1:] - d[:-1]
            out["T_rate_min"] = float(dd.min() / dt) if dt > 0 else float((dd / dt).min())
            out["T_rate_max"] = float(dd.max() / dt) if dt > 0 else float((dd / dt).max())
        else:
            out["T_rate_min"] = out["T_rate_max"] = 0.0
    return out


def _nanmin(v) -> float:
    if v is None:
        return math.nan
    v = np.asarray(v, dtype=float)
    return float(np.nanmin(v)) if np.isfinite(v).any() else math.nan


def headline(metrics: dict) -> dict:
    """A few scalars for tables: worst joint of each error, second half."""
    def worst(key):
        v = metrics.get(key)
        if v is None:
            return math.nan
        v = np.asarray(v, dtype=float)
        return float(np.nanmax(v)) if np.isfinite(v).any() else math.nan
    return {
        "e_ps_rms": worst("e_ps_rms_rad_2nd_half"),
        "e_ps_max": worst("e_ps_max_rad_2nd_half"),
        "e_pm_rms": worst("e_pm_rms_rad_2nd_half"),
        "e_ts_rms": worst("e_ts_rms_Nm_2nd_half"),
        "e_tm_rms": worst("e_tm_rms_Nm_2nd_half"),
        "act_cs": metrics["active_frac_cs"],
        "act_s": metrics["active_frac_s"],
        "viol": metrics["ppc_violations_slave"] + metrics["ppc_violations_master"],
        "sat": max(metrics["saturation_frac_master"], metrics["saturation_frac_slave"]),
        "op_err": worst("operator_error_rms_rad"),
        "motion": _nanmin(metrics.get("slave_motion_ratio")),
    }
