"""Plain-numpy references of the control kernels (the same equations, written plainly)."""

import numpy as np


def wave_channel(r_m_hist, r_s_hist, b, B):
    """Encode on both sides, pass the waves through pure delays of k1/k2 samples, decode."""
    u_m = np.sqrt(b / 2) * r_m_hist                    # (33), V_m = r_m
    v_s = B * (-r_s_hist) / np.sqrt(2 * b)             # (34), I_s = -r_s
    return u_m, v_s


def decode_slave(u_m_delayed, v_s, b, B):
    u_s = (B + 1) / B * u_m_delayed + v_s / B
    I_s = v_s * np.sqrt(2 * b) / B
    V_s = (np.sqrt(2 * b) * u_s - I_s) / (b * (1 + 1 / B))
    return u_s, V_s


def decode_master(u_m, v_s_delayed, b, B):
    v_m = (B + 1) / B * v_s_delayed - u_m
    V_m = u_m * np.sqrt(2 / b)
    I_m = (np.sqrt(2 * b) * v_m + b * V_m) / (B + 1)
    return v_m, I_m


def P_cm0(u, v, B, M):
    return 2 * u**2 / (1 + B) + 2 * v**2 / (M * (1 + B)) - (v - M * u) ** 2 / (M * (1 + B))


def P_cs0(u, v, B, M):
    return 2 * v**2 / (B * (1 + B)) + 2 * M * u**2 / (1 + B) - (v + M * u) ** 2 / (M * (1 + B))


def performance_bound(t, A0, Ainf, L):
    return (A0 - Ainf) * np.exp(-L * t) + Ainf


def ppc_unlimited(e, A, H, e0_nonneg, d):
    """d dR R with R of (29), both branches written out as printed."""
    x = e / A
    if e0_nonneg:
        R = np.log((H + x) / (H * (1 - x)))
        dRdx = 1 / (H + x) + 1 / (1 - x)
    else:
        R = np.log(H * (1 + x) / (H - x))
        dRdx = 1 / (1 + x) + 1 / (H - x)
    return d * dRdx / A * R


def fuzzy_basis(qd, q, qd_range, q_range, n_mf):
    """Full normalised basis s(Z) (22) for triangular memberships, product inference."""
    def mu(z, half):
        c = np.linspace(-half, half, n_mf)
        w = c[1] - c[0]
        m = np.clip(1 - np.abs(z - c) / w, 0, 1)
        if z <= c[0]:
            m[0] = 1.0
        if z >= c[-1]:
            m[-1] = 1.0
        return m
    s = np.outer(mu(qd, qd_range), mu(q, q_range)).ravel()
    return s / s.sum()


def ppc_printed_plus(y, H, d, A):
    """The printed law d R'(y) R(y) / A on the e(0) >= 0 branch, y = e / A."""
    R = np.log((H + y) / (H * (1 - y)))
    return d * (1 / (H + y) + 1 / (1 - y)) * R / A


def ppc_sampled_root(z, c, H, lo, hi, iters=200):
    """The y in [lo, hi] with y + c R(y) R'(y) = z, by plain bisection (ends when beyond)."""
    def phi(y):
        R = np.log((H + y) / (H * (1 - y)))
        return y + c * R * (1 / (H + y) + 1 / (1 - y)) - z
    if phi(hi) <= 0:
        return hi
    if phi(lo) >= 0:
        return lo
    a, b = lo, hi
    for _ in range(iters):
        m = 0.5 * (a + b)
        if phi(m) < 0:
            a = m
        else:
            b = m
    return 0.5 * (a + b)


def rr_prime(y, H):
    """(R R')'(y) = R'^2 + R R'' on the e(0) >= 0 branch."""
    R = np.log((H + y) / (H * (1 - y)))
    R1 = 1 / (H + y) + 1 / (1 - y)
    R2 = -1 / (H + y) ** 2 + 1 / (1 - y) ** 2
    return R1 * R1 + R * R2
