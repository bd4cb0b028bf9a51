"""Run statistics of the per-tick recordings in one jitted pass (:func:`teleop_net.model.metrics.compute_metrics`).

The recordings are row-major (n, REC_WIDTH): :func:`rec_stats` reads each row once and
adds into the accumulators the metrics need, in the order of the plain numpy expressions
they replaced (tests/test_metrics.py keeps those as the reference): numpy sums an (n, k)
array over axis 0 row after row, and so do these loops (no reassociation: the JIT's exact
IEEE options, :mod:`teleop_net.jit`). What numpy sums pairwise (the chatter and contact
means) is gathered into buffers here and summed by numpy itself, so equal bit for bit.
Then a second pass over q_ref, q_m, q_s for their standard deviations (numpy's two passes).

:func:`top_values` gives the largest values of a non-negative array, enough of them for an
order statistic (a radix pass on the top 16 bits of the IEEE pattern): the chatter's 99th
percentile without sorting or partitioning the whole array.
"""

from __future__ import annotations

import math

import numpy as np

from ..jit import helper, kernel, njit
from ..pages import mapped
from .layout import (
    R_A, R_CIN, R_COUT, R_E, R_E_CHAN, R_E_SIDE, R_G_CHAN, R_G_SIDE, R_NSAT, R_NVIOL, R_P_CHAN_PAPER, R_P_CHAN_STAR, R_P_CHAN_EXACT,
    R_P_SIDE, R_P_SIDE_STAR, R_Q, R_QD, R_QR, R_SAFE, R_TAU, R_TEST, R_TEXT, R_TR, R_VI,
)

N_ERR = 12  # e_ps, e_pm, e_tm, e_ts (3 joints each), then q_ref - q_m (3) in the sums

# per-side scalars: rows of the (2, N_SIDE) array rec_stats returns
S_NVIOL = 0     # sum of n_viol
S_NSAT = 1      # sum of n_sat
S_A_POS = 2     # 1: A > 0 at every tick (False for NaN)
S_E_OVER_A = 3  # max of the non-NaN |e|/A (-inf: none)
S_MIN_PCS = 4   # finite minima (inf: none): P_chan_star, P_side_star, E_chan, E_side
S_MIN_PSS = 5
S_MIN_EC = 6
S_MIN_ES = 7
S_N_GC = 8      # ticks with G_chan != 0, G_side != 0, safe > 0
S_N_GS = 9
S_N_SAFE = 10
S_QD_MAX = 11   # max |qd| (NaN if any is NaN)
S_MIN_PS = 12   # finite minimum of P_side, the side observer before its controller (inf: none)
N_SIDE = 13

# run scalars: the (N_RUN,) array
U_FINITE = 0    # 1: every q, qd of both sides finite
U_N_CONTACT = 1
U_RES_X = 2     # max |P_com - P_cm* - P_cs* - dE/dt|, exact and paper observers (NaN-propagating)
U_RES_P = 3
U_P_SCALE = 4   # max |P_com|
U_E_MIN = 5     # min of cumsum(dE) dt
N_RUN = 6

@helper
def _nan_max(a, b):
    """max(a, b), NaN if either is (np.max over both)."""
    return a if (a != a or a >= b) else b


@helper
def _nan_min(a, b):
    """min(a, b), NaN if either is (np.min over both)."""
    return a if (a != a or a <= b) else b


def make_stats(n: int) -> tuple:
    """The output arrays of :func:`rec_stats` for n ticks: (sq_all, sq_half, mx_all,
    mx_half, cnt_all, cnt_half, q_sum, q_m2, side, run, dtau_m, dtau_s, te_buf, th_buf)
    (the contact buffers mapped lazily: only the contact ticks' part is written)."""
    ne = N_ERR + 3
    side = np.zeros((2, N_SIDE))
    side[:, S_E_OVER_A] = -np.inf
    side[:, [S_MIN_PCS, S_MIN_PSS, S_MIN_EC, S_MIN_ES, S_MIN_PS]] = np.inf
    side[:, S_QD_MAX] = -np.inf
    side[:, S_A_POS] = 1.0
    n_dtau = 3 * max(n - 1, 0)
    return (np.zeros(ne), np.zeros(ne), np.full(N_ERR, -np.inf), np.full(N_ERR, -np.inf),
            np.zeros(4, dtype=np.int64), np.zeros(4, dtype=np.int64), np.zeros(9), np.zeros(9),
            side, np.zeros(N_RUN), mapped(n_dtau), mapped(n_dtau), np.empty(n), np.empty(n))


@helper
def _err_group(a0, a1, a2, g, second, sq_all, sq_half, mx_all, mx_half, cnt_all, cnt_half):
    """One tick of error group g (three joints): counted only when all three are finite
    (the rows numpy's ``seg[np.all(np.isfinite(seg), axis=1)]`` keeps)."""
    if not (math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2)):
        return
    a0 = abs(a0)
    a1 = abs(a1)
    a2 = abs(a2)
    _acc3(g, a0, a1, a2, sq_all, mx_all, cnt_all)
    if second:
        _acc3(g, a0, a1, a2, sq_half, mx_half, cnt_half)


@helper
def _acc3(g, a0, a1, a2, sq, mx, cnt):
    """Add one tick's |errors| of group g to a sum of squares, a max and a count."""
    c = 3 * g
    cnt[g] += 1
    sq[c] += a0 * a0
    sq[c + 1] += a1 * a1
    sq[c + 2] += a2 * a2
    mx[c] = max(mx[c], a0)
    mx[c + 1] = max(mx[c + 1], a1)
    mx[c + 2] = max(mx[c + 2], a2)


@helper
def _finite_min(acc, v):
    """min(acc, v) over the finite v (acc = inf: none yet)."""
    return v if (math.isfinite(v) and v < acc) else acc


@helper
def _side_row(r, i, sd, dtau):
    """One tick of a side's recording ``r``: its S_* scalars in ``sd``, its |dtau| row;
    False if a q or qd is not finite."""
    sd[S_NVIOL] += r[i, R_NVIOL]
    sd[S_NSAT] += r[i, R_NSAT]
    if sd[S_A_POS] > 0.0:
        A = r[i, R_A]
        if A > 0.0:  # False for NaN
            v0 = abs(r[i, R_E]) / A
            v1 = abs(r[i, R_E + 1]) / A
            v2 = abs(r[i, R_E + 2]) / A
            v = sd[S_E_OVER_A]
            v = v0 if v0 > v else v  # the comparisons skip NaN (np.nanmax)
            v = v1 if v1 > v else v
            v = v2 if v2 > v else v
            sd[S_E_OVER_A] = v
        else:
            sd[S_A_POS] = 0.0
    sd[S_MIN_PCS] = _finite_min(sd[S_MIN_PCS], r[i, R_P_CHAN_STAR])
    sd[S_MIN_PSS] = _finite_min(sd[S_MIN_PSS], r[i, R_P_SIDE_STAR])
    sd[S_MIN_PS] = _finite_min(sd[S_MIN_PS], r[i, R_P_SIDE])
    sd[S_MIN_EC] = _finite_min(sd[S_MIN_EC], r[i, R_E_CHAN])
    sd[S_MIN_ES] = _finite_min(sd[S_MIN_ES], r[i, R_E_SIDE])
    if r[i, R_G_CHAN] != 0.0:
        sd[S_N_GC] += 1.0
    if r[i, R_G_SIDE] != 0.0:
        sd[S_N_GS] += 1.0
    if r[i, R_SAFE] > 0.0:
        sd[S_N_SAFE] += 1.0
    qd0 = r[i, R_QD]
    qd1 = r[i, R_QD + 1]
    qd2 = r[i, R_QD + 2]
    v = sd[S_QD_MAX]
    v = _nan_max(v, abs(qd0))
    v = _nan_max(v, abs(qd1))
    v = _nan_max(v, abs(qd2))
    sd[S_QD_MAX] = v
    if i > 0:
        k = 3 * (i - 1)
        dtau[k] = abs(r[i, R_TAU] - r[i - 1, R_TAU])
        dtau[k + 1] = abs(r[i, R_TAU + 1] - r[i - 1, R_TAU + 1])
        dtau[k + 2] = abs(r[i, R_TAU + 2] - r[i - 1, R_TAU + 2])
    return (math.isfinite(r[i, R_Q]) and math.isfinite(r[i, R_Q + 1])
            and math.isfinite(r[i, R_Q + 2]) and math.isfinite(qd0) and math.isfinite(qd1)
            and math.isfinite(qd2))


@kernel
def rec_stats(m, s, qr, has_qr, dt, thr, sq_all, sq_half, mx_all, mx_half, cnt_all,
              cnt_half, q_sum, q_m2, side, run, dtau_m, dtau_s, te_buf, th_buf):
    """One pass over the n rows of the recordings ``m``, ``s`` (n, REC_WIDTH), with the
    operator's reference ``qr`` (3, n) if ``has_qr``; ``thr``: the contact threshold
    [N m]; the other arrays from :func:`make_stats` (filled here).

    Fills ``dtau_m``/``dtau_s`` (3 (n - 1),) with |tau(t) - tau(t - dt)| (the rows of
    np.diff's (n - 1, 3) array), ``te_buf``/``th_buf`` (n,) with tau_e, tau_h of the
    contact ticks (the first n_contact of them); ``sq_all``, ``sq_half``: sums of squares of
    the 12 error signals (e_ps, e_pm, e_tm, e_ts) over the ticks finite in all three joints
    of their group, then 3 of q_ref - q_m over all ticks, over the run and its second half
    (ticks from n // 2 on); ``mx_all``, ``mx_half``: their max |.|; ``cnt_all``,
    ``cnt_half``: the ticks counted per group; ``q_sum``, ``q_m2``: sums of q_ref, q_m, q_s
    (9) and of their squared deviations from the means (a second pass);
    ``side``, ``run``: the per-side and the run's scalars (S_*, U_*)."""
    n = m.shape[0]
    h = n // 2
    finite = True
    n_contact = 0
    res_x = -np.inf
    res_p = -np.inf
    p_scale = -np.inf
    e_min = np.inf
    e_cum = 0.0
    sd_m = side[0]
    sd_s = side[1]
    for i in range(n):
        second = i >= h
        # error signals: e_ps = q_m(t-T1) - q_s, e_pm = q_s(t-T2) - q_m, e_tm = tau_h* -
        # tau_e*(t-T2), e_ts = tau_h*(t-T1) - tau_e* (the rows as recorded)
        _err_group(s[i, R_QR] - s[i, R_Q], s[i, R_QR + 1] - s[i, R_Q + 1],
                   s[i, R_QR + 2] - s[i, R_Q + 2], 0, second, sq_all, sq_half, mx_all,
                   mx_half, cnt_all, cnt_half)
        _err_group(m[i, R_QR] - m[i, R_Q], m[i, R_QR + 1] - m[i, R_Q + 1],
                   m[i, R_QR + 2] - m[i, R_Q + 2], 1, second, sq_all, sq_half, mx_all,
                   mx_half, cnt_all, cnt_half)
        _err_group(m[i, R_TEST] - m[i, R_TR], m[i, R_TEST + 1] - m[i, R_TR + 1],
                   m[i, R_TEST + 2] - m[i, R_TR + 2], 2, second, sq_all, sq_half, mx_all,
                   mx_half, cnt_all, cnt_half)
        _err_group(s[i, R_TR] - s[i, R_TEST], s[i, R_TR + 1] - s[i, R_TEST + 1],
                   s[i, R_TR + 2] - s[i, R_TEST + 2], 3, second, sq_all, sq_half, mx_all,
                   mx_half, cnt_all, cnt_half)
        # q_ref, q_m, q_s: sums (their deviations: the second pass)
        for j in range(3):
            qm = m[i, R_Q + j]
            q_sum[3 + j] += qm
            q_sum[6 + j] += s[i, R_Q + j]
            if has_qr:
                qrj = qr[j, i]
                q_sum[j] += qrj
                d = qrj - qm
                sq_all[N_ERR + j] += d * d
                if second:
                    sq_half[N_ERR + j] += d * d
        ok_m = _side_row(m, i, sd_m, dtau_m)
        ok_s = _side_row(s, i, sd_s, dtau_s)
        finite = finite and ok_m and ok_s
        # contact: how much of the human's torque reaches the wall
        te = s[i, R_TEXT]
        if te > thr:
            te_buf[n_contact] = te
            th_buf[n_contact] = m[i, R_TEXT]
            n_contact += 1
        # channel energy audit: P_com - (P_cm* + P_cs* + dE/dt), exact and paper observers
        p_com = m[i, R_VI] - s[i, R_VI]
        dE = m[i, R_CIN] - m[i, R_COUT]
        dE += s[i, R_CIN]
        dE -= s[i, R_COUT]
        res_x = _nan_max(res_x, abs(p_com - m[i, R_P_CHAN_EXACT] - s[i, R_P_CHAN_EXACT] - dE))
        res_p = _nan_max(res_p, abs(p_com - m[i, R_P_CHAN_PAPER] - s[i, R_P_CHAN_PAPER] - dE))
        p_scale = _nan_max(p_scale, abs(p_com))
        e_cum = dE if i == 0 else e_cum + dE  # np.cumsum
        e_min = _nan_min(e_min, e_cum * dt)
    # np.std's second pass: squared deviations from the means
    if n > 0 and has_qr:
        mr0, mr1, mr2 = q_sum[0] / n, q_sum[1] / n, q_sum[2] / n
        mm0, mm1, mm2 = q_sum[3] / n, q_sum[4] / n, q_sum[5] / n
        ms0, ms1, ms2 = q_sum[6] / n, q_sum[7] / n, q_sum[8] / n
        a0 = a1 = a2 = b0 = b1 = b2 = c0 = c1 = c2 = 0.0
        for i in range(n):
            d = qr[0, i] - mr0
            a0 += d * d
            d = qr[1, i] - mr1
            a1 += d * d
            d = qr[2, i] - mr2
            a2 += d * d
            d = m[i, R_Q] - mm0
            b0 += d * d
            d = m[i, R_Q + 1] - mm1
            b1 += d * d
            d = m[i, R_Q + 2] - mm2
            b2 += d * d
            d = s[i, R_Q] - ms0
            c0 += d * d
            d = s[i, R_Q + 1] - ms1
            c1 += d * d
            d = s[i, R_Q + 2] - ms2
            c2 += d * d
        q_m2[0], q_m2[1], q_m2[2] = a0, a1, a2
        q_m2[3], q_m2[4], q_m2[5] = b0, b1, b2
        q_m2[6], q_m2[7], q_m2[8] = c0, c1, c2
    run[U_FINITE] = 1.0 if finite else 0.0
    run[U_N_CONTACT] = n_contact
    run[U_RES_X] = res_x
    run[U_RES_P] = res_p
    run[U_P_SCALE] = p_scale
    run[U_E_MIN] = e_min


@njit
def top_values(x, need):
    """At least the ``need`` largest values of ``x`` (1-D, >= 0 or +inf, no NaN), in no
    particular order: every value whose top 16 bits (sign, exponent, 4 bits of mantissa)
    are at least those of the ``need``-th largest, i.e. the largest ``len(result)``
    values (numpy sorts them: a sort here would add seconds to the first compile)."""
    bits = x.view(np.int64)
    hist = np.zeros(1 << 16, dtype=np.int64)
    for i in range(bits.shape[0]):
        hist[bits[i] >> 48] += 1
    b = (1 << 16) - 1
    acc = hist[b]
    while acc < need and b > 0:
        b -= 1
        acc += hist[b]
    out = np.empty(acc)
    k = 0
    for i in range(bits.shape[0]):
        if (bits[i] >> 48) >= b:
            out[k] = x[i]
            k += 1
    return out
