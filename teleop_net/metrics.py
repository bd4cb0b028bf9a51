"""Run metrics from the per-tick recordings (numpy, after the run). Documented in
docs/metrics.md; every key there is produced here and nowhere else.

A recording is a row-major (n, REC_WIDTH) float64 array, 0.46 kB per row: a column
expression over the whole run reads every row's cache line and makes temporaries of the
run's length. :func:`compute_metrics` reads the recordings once, in blocks of
:data:`BLOCK_ROWS` rows, one column at a time into reused scratch rows, and adds in the
order of the plain numpy expressions it replaced (kept as the reference in
tests/test_metrics.py): numpy sums an (n, k) array over axis 0 row after row, which a
block's ``cumsum`` seeded with the earlier blocks' total reproduces bit for bit (the
rms, the standard deviations' two passes). Only the chatter mean (a pairwise sum of all
|dtau| in numpy) is summed per block, equal to ~1e-16 relative; the 99th percentile is
numpy's, from the largest 1 % kept while streaming.
"""

from __future__ import annotations

import math

import numpy as np

from .kernels.layout import (
    R_COUT, R_CIN, R_E, R_EC, R_ES, R_GC, R_GS, R_NSAT, R_NVIOL, R_PCP, R_PCS, R_PCX, R_PSS,
    R_Q, R_QD, R_QR, R_TAU, R_TEST, R_TEXT, R_TR, R_VI, R_A, R_SAFE,
)

CONTACT_THRESHOLD_NM = 0.005  # tau_e above this counts as "in contact" [N m]
BLOCK_ROWS = 4096  # rows per block in compute_metrics (1.9 MB of each recording)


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
    from .kernels.operator import (
        HP_AMP, HP_FREQ, HP_PHASE, HP_Q_HOME, HP_Q_PUSH, HP_SCENARIO, HP_T_MOVE, HP_T_OFF,
        HP_T_ON, HP_T_RAMP, SCENARIO_CONTACT, make_human_params,
    )
    if hp is None:
        hp = make_human_params(scenario)
    hp = np.asarray(hp, dtype=np.float64)
    out = np.empty((3, n))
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


def _pmax(a: float, b: float) -> float:
    """max(a, b), NaN if either is NaN (as np.max over both)."""
    return a if (a != a or a >= b) else b


def _pmin(a: float, b: float) -> float:
    """min(a, b), NaN if either is NaN (as np.min over both)."""
    return a if (a != a or a <= b) else b


def _finite_min_acc(acc: float, col: np.ndarray) -> float:
    """min(acc, the finite values of col) (acc = inf: none yet)."""
    v = float(np.fmin.reduce(col)) if len(col) else math.inf
    if v == -math.inf:  # -inf present: the finite ones only
        fv = col[np.isfinite(col)]
        v = float(fv.min()) if fv.size else math.inf
    if math.isfinite(v) and v < acc:
        return v
    return acc


# Columns of the block buffer of the error signals: e_ps, e_pm, e_tm, e_ts (3 joints each;
# their statistics are over the ticks finite in all three joints), then q_ref - q_m (3).
_STATS = (("e_ps", "rad"), ("e_pm", "rad"), ("e_tm", "Nm"), ("e_ts", "Nm"))
_NE = 3 * len(_STATS)
_ERR_COLS = tuple(  # (side: 0 master / 1 slave, minuend column, subtrahend column)
    (side, a + j, b + j)
    for side, a, b in ((1, R_QR, R_Q), (0, R_QR, R_Q), (0, R_TEST, R_TR), (1, R_TR, R_TEST))
    for j in range(3))


def _seq_sums(x: np.ndarray, seeds, tmp: np.ndarray) -> list:
    """For each seed (k,): seed + x[:, 0] + x[:, 1] + ... per row of x (k, L), added in
    that order (``np.cumsum``): numpy's order for a sum over axis 0 of an (L, k) array, so
    seeded with the earlier blocks' total this is the sum over the whole run, bit for bit.
    ``tmp``: scratch of x's shape. x is left as it was."""
    x0 = x[:, 0].copy()
    out = []
    for sd in seeds:
        np.add(x0, sd, out=x[:, 0])
        np.cumsum(x, axis=1, out=tmp)
        out.append(tmp[:, -1].copy())
    x[:, 0] = x0
    return out


class _TopPool:
    """The largest ``k`` values of a stream of blocks (at least; exact order statistics of
    the top ``k`` at the end): for a percentile without keeping the whole array."""

    def __init__(self, k: int):
        self.k = max(int(k), 1)
        self.parts: list = []
        self.size = 0
        self.thr = -math.inf

    def add(self, x: np.ndarray) -> None:
        x = x[x >= self.thr] if self.thr > -math.inf else x.copy()
        if x.size:
            self.parts.append(x)
            self.size += x.size
        if self.size > 4 * self.k + 65536:
            self._shrink()

    def _shrink(self) -> None:
        a = np.concatenate(self.parts)
        if a.size > self.k:
            a.partition(a.size - self.k)
            a = a[a.size - self.k:]
            self.thr = float(a.min())
        self.parts, self.size = [a], a.size

    def values(self) -> np.ndarray:
        """The pool, ascending order of its k largest at the end (exactly those)."""
        self._shrink()
        return self.parts[0]


def _percentile_top(pool: _TopPool, n: int, q: float) -> float:
    """``float(np.percentile(a, q))`` (method 'linear') of the n values streamed into
    ``pool`` (no NaN among them): numpy's virtual index (n - 1) q / 100 and its
    interpolation (``_lerp``) between the two order statistics, which are among the
    pool's ``n - floor(v)`` largest values."""
    v = (n - 1) * np.true_divide(np.asanyarray(q), 100)
    lo = int(np.floor(v))
    gamma = float(v - lo)
    top = np.sort(pool.values())
    r = lo - (n - top.size)  # rank of order statistic lo within the pool
    x_lo = top[r]
    x_hi = top[min(r + 1, top.size - 1)]
    d = x_hi - x_lo
    if gamma >= 0.5:
        return float(x_hi - d * (1 - gamma))
    return float(x_lo + d * gamma)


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
    n = min(len(rec_m), len(rec_s))
    m = np.asarray(rec_m, dtype=np.float64)[:n]
    s = np.asarray(rec_s, dtype=np.float64)[:n]
    sides = (m, s)
    qr = None
    if q_ref is not None and n:
        qr = np.asarray(q_ref, dtype=np.float64)[:n]
        if qr.shape != (n, 3):
            raise ValueError(f"q_ref has shape {qr.shape}, expected ({n}, 3)")
    B = max(1, min(n, BLOCK_ROWS))
    ebuf = np.empty((_NE + 3, B))   # error signals (rows), then squared
    tbuf = np.empty((_NE + 3, B))   # scratch of the sequential sums
    qall = np.zeros((9, n))         # q_ref, q_m, q_s
    wbuf = np.empty((6, B))         # |e|/A (3 rows), audit (3 rows)
    ne = _NE + (3 if qr is not None else 0)
    sq_all, sq_half = np.zeros(ne), np.zeros(ne)   # sums of squares
    cnt_all, cnt_half = np.zeros(4, dtype=np.int64), np.zeros(4, dtype=np.int64)
    mx_all, mx_half = np.full(_NE, -np.inf), np.full(_NE, -np.inf)
    q_sum = np.zeros(9)
    n_dtau = 3 * max(n - 1, 0)
    pools = [_TopPool(n_dtau - int(np.floor((n_dtau - 1) * 0.99)) + 1) for _ in sides]
    dtau_sum = [0.0, 0.0]
    dtau_nan = [False, False]
    dbuf = np.empty((3, B))
    nviol, nsat = [0.0, 0.0], [0.0, 0.0]
    a_pos = [True, True]                 # A > 0 at every tick so far
    e_over_a = [-math.inf, -math.inf]    # nanmax |e|/A (-inf: no value yet)
    pmin = [[math.inf] * 4, [math.inf] * 4]  # finite minima: P_chan*, P_side*, E_chan, E_side
    n_gc, n_gs, n_safe = [0, 0], [0, 0], [0, 0]
    qd_max = [-math.inf, -math.inf]
    finite = True
    n_contact = 0
    te_c, th_c = [], []
    p_scale = res_x = res_p = -math.inf
    e_min = math.inf
    e_carry = 0.0

    def blocks():
        h = n // 2
        for lo, hi, half in ((0, h, False), (h, n, True)):
            for i in range(lo, hi, B):
                yield i, min(i + B, hi), half

    for i, j, half in blocks():
        L = j - i
        mb, sb = m[i:j], s[i:j]
        blk = (mb, sb)
        # error statistics: rms (sequential sums of squares) and max |x| per joint
        e = ebuf[:ne, :L]
        for c, (k, a, b) in enumerate(_ERR_COLS):
            np.subtract(blk[k][:, a], blk[k][:, b], out=e[c])
        if qr is not None:
            for jj in range(3):
                np.subtract(qr[i:j, jj], mb[:, R_Q + jj], out=e[_NE + jj])
        np.abs(e, out=e)
        mx = np.maximum.reduce(e[:_NE], axis=1)
        cnt = np.full(4, L, dtype=np.int64)
        slow = {}
        if not np.isfinite(mx).all():
            for g in range(4):  # leave out the ticks with a non-finite joint
                c = slice(3 * g, 3 * g + 3)
                if not np.isfinite(mx[c]).all():
                    ok = e[c][:, np.isfinite(e[c]).all(axis=0)]
                    cnt[g] = ok.shape[1]
                    mx[c] = ok.max(axis=1) if cnt[g] else -np.inf
                    slow[g] = ok * ok
        np.multiply(e, e, out=e)
        seeds = (sq_all, sq_half) if half else (sq_all,)
        sums = _seq_sums(e, seeds, tbuf[:ne, :L])
        for g, ok2 in slow.items():
            c = slice(3 * g, 3 * g + 3)
            for r, sd in zip(sums, seeds):
                r[c] = _seq_sums(ok2, (sd[c],), np.empty_like(ok2))[0] if cnt[g] else sd[c]
        sq_all = sums[0]
        cnt_all += cnt
        np.maximum(mx_all, mx, out=mx_all)
        if half:
            sq_half = sums[1]
            cnt_half += cnt
            np.maximum(mx_half, mx, out=mx_half)
        # q_ref, q_m, q_s, kept for their standard deviations (np.std's two passes)
        qb = qall[:, i:j]
        for jj in range(3):
            np.copyto(qb[3 + jj], mb[:, R_Q + jj])
            np.copyto(qb[6 + jj], sb[:, R_Q + jj])
            if qr is not None:
                np.copyto(qb[jj], qr[i:j, jj])
        q_sum = _seq_sums(qb, (q_sum,), tbuf[:9, :L])[0]
        for k, rb in enumerate(blk):
            nviol[k] += float(np.add.reduce(rb[:, R_NVIOL]))
            nsat[k] += float(np.add.reduce(rb[:, R_NSAT]))
            if a_pos[k]:
                A = rb[:, R_A]
                if np.min(A) > 0.0:  # False for NaN
                    ea = wbuf[0:3, :L]
                    for jj in range(3):
                        np.abs(rb[:, R_E + jj], out=ea[jj])
                    ea /= A
                    v = float(np.fmax.reduce(ea, axis=None))  # NaN only if all are
                    if v > e_over_a[k]:
                        e_over_a[k] = v
                else:
                    a_pos[k] = False
            pm = pmin[k]
            pm[0] = _finite_min_acc(pm[0], rb[:, R_PCS])
            pm[1] = _finite_min_acc(pm[1], rb[:, R_PSS])
            pm[2] = _finite_min_acc(pm[2], rb[:, R_EC])
            pm[3] = _finite_min_acc(pm[3], rb[:, R_ES])
            n_gc[k] += int(np.count_nonzero(rb[:, R_GC]))
            n_gs[k] += int(np.count_nonzero(rb[:, R_GS]))
            n_safe[k] += int(np.count_nonzero(rb[:, R_SAFE] > 0))
            i0 = max(i, 1)  # |tau(t) - tau(t - dt)|
            if i0 < j:
                r = sides[k]
                d = dbuf[:, :j - i0]
                for jj in range(3):
                    np.subtract(r[i0:j, R_TAU + jj], r[i0 - 1:j - 1, R_TAU + jj], out=d[jj])
                np.abs(d, out=d)
                ds = float(np.add.reduce(d, axis=None))
                dtau_sum[k] += ds
                if ds != ds:
                    dtau_nan[k] = True
                elif not dtau_nan[k]:
                    pools[k].add(d.reshape(-1))
            for jj in range(3):
                hi_v = float(np.max(rb[:, R_QD + jj]))
                lo_v = float(np.min(rb[:, R_QD + jj]))
                finite = finite and math.isfinite(hi_v) and math.isfinite(lo_v)
                qd_max[k] = _pmax(qd_max[k], _pmax(hi_v, -lo_v))
        # contact: how much of the human's torque reaches the wall
        te = sb[:, R_TEXT]
        contact = te > CONTACT_THRESHOLD_NM
        c = int(np.count_nonzero(contact))
        if c:
            n_contact += c
            te_c.append(te[contact])
            th_c.append(mb[contact, R_TEXT])
        # channel energy audit: P_com - (P_cm* + P_cs* + dE/dt), exact and paper observers
        p_com, dE, res = wbuf[3, :L], wbuf[4, :L], wbuf[5, :L]
        np.subtract(mb[:, R_VI], sb[:, R_VI], out=p_com)
        np.subtract(mb[:, R_CIN], mb[:, R_COUT], out=dE)
        dE += sb[:, R_CIN]
        dE -= sb[:, R_COUT]
        for col in (R_PCX, R_PCP):
            np.subtract(p_com, mb[:, col], out=res)
            res -= sb[:, col]
            res -= dE
            np.abs(res, out=res)
            v = float(np.max(res))
            if col == R_PCX:
                res_x = _pmax(res_x, v)
            else:
                res_p = _pmax(res_p, v)
        np.abs(p_com, out=p_com)
        p_scale = _pmax(p_scale, float(np.max(p_com)))
        dE[0] += e_carry  # np.cumsum over the run, continued
        np.cumsum(dE, out=dE)
        e_carry = float(dE[-1])
        dE *= dt
        e_min = _pmin(e_min, float(np.min(dE)))

    # every state finite? (a non-finite q makes its sum non-finite; else look)
    finite = finite and (bool(np.isfinite(q_sum[3:]).all()) or bool(np.isfinite(qall[3:]).all()))
    std = None
    if qr is not None:  # np.std's second pass: squared deviations from the means
        mean = (q_sum / n)[:, None]
        m2 = np.zeros(9)
        for i, j, _ in blocks():
            d = ebuf[:9, :j - i]
            np.subtract(qall[:, i:j], mean, out=d)
            np.multiply(d, d, out=d)
            m2 = _seq_sums(d, (m2,), tbuf[:9, :j - i])[0]
        std = np.sqrt(m2 / n)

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
    if std is not None:
        out["operator_error_rms_rad"] = np.sqrt(sq_all[_NE:_NE + 3] / n).tolist()
        sd = np.where(std[0:3] > 1e-9, std[0:3], np.nan)
        out["master_motion_ratio"] = (std[3:6] / sd).tolist()
        out["slave_motion_ratio"] = (std[6:9] / sd).tolist()
    # total errors against the PPC envelope
    for k, side in enumerate(("master", "slave")):
        out[f"ppc_violations_{side}"] = int(nviol[k])
        ok = n and a_pos[k] and e_over_a[k] > -math.inf
        out[f"e_over_A_max_{side}"] = e_over_a[k] if ok else math.nan
    # passivity: observed power and cumulative energy after control, per port
    for key, k, col in (("min_P_cm_star", 0, 0), ("min_P_cs_star", 1, 0),
                        ("min_P_m_star", 0, 1), ("min_P_s_star", 1, 1),
                        ("min_E_cm", 0, 2), ("min_E_cs", 1, 2),
                        ("min_E_m", 0, 3), ("min_E_s", 1, 3)):
        v = pmin[k][col]
        out[key] = v if math.isfinite(v) else math.nan
    out["active_frac_cm"] = n_gc[0] / n if n else 0.0
    out["active_frac_cs"] = n_gc[1] / n if n else 0.0
    out["active_frac_m"] = n_gs[0] / n if n else 0.0
    out["active_frac_s"] = n_gs[1] / n if n else 0.0
    out["audit_residual_exact"] = res_x if n else 0.0
    out["audit_residual_paper"] = res_p if n else 0.0
    out["audit_scale"] = max(p_scale if n else 0.0, 1e-300)
    out["channel_energy_min"] = e_min if n else 0.0
    # actuator health: saturation, chatter (tick-to-tick torque change), speed
    for k, side in enumerate(("master", "slave")):
        out[f"saturation_frac_{side}"] = float(nsat[k] / (3 * max(n, 1)))
        if n_dtau:
            mean = dtau_sum[k] / n_dtau
            p99 = math.nan if dtau_nan[k] else _percentile_top(pools[k], n_dtau, 99)
        else:
            mean = p99 = 0.0
        out[f"chatter_mean_Nm_{side}"] = mean
        out[f"chatter_p99_Nm_{side}"] = p99
        out[f"qd_max_rad_s_{side}"] = qd_max[k] if n else 0.0
        out[f"safe_frac_{side}"] = n_safe[k] / n if n else 0.0
    out["finite"] = finite
    # contact: how much of the human's torque reaches the wall
    out["contact_frac"] = n_contact / n if n else 0.0
    if n_contact:
        te_mean = np.mean(np.concatenate(te_c))
        th_mean = np.mean(np.concatenate(th_c))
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
