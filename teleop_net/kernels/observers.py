"""Passivity observers and controllers of the wave-based TDPA, eqs (37)-(54).

Channel observers (docs/model.md section 5). With
    P_cm0(u, v) = 2u^2/(1+B) + 2v^2/(M(1+B)) - (v - M u)^2/(M(1+B))
    P_cs0(u, v) = 2v^2/(B(1+B)) + 2M u^2/(1+B) - (v + M u)^2/(M(1+B))
the paper's observers (41)-(42) subtract eps_2 v_m^2/(M(1+B)) and M eps_1 u_s^2/(1+B); the
exact local observers subtract [v_m^2 - (1-T2') v_s(t-T2)^2]/(M(1+B)) and
M[u_s^2 - (1-T1') u_m(t-T1)^2]/(1+B). In discrete time (1-T') w(t-T)^2 is the sum of the
squared waves of the samples accepted this tick (each stands for one sender period), so
P_com = P_cm* + P_cs* + dE/dt holds tick by tick with E the energy stored in flight.

All per joint on scalars; the caller sums over joints (observers watch the power of the
3-vector port, the paper's V^T I).
"""

from __future__ import annotations

from ..jit import model_helper


@model_helper
def power_observer_channel_master0(u, v, B, M):
    """P_cm0(u_m, v_m): the part of (41) common to both observers."""
    k = 1.0 + B
    return 2.0 * u * u / k + 2.0 * v * v / (M * k) - (v - M * u) ** 2 / (M * k)


@model_helper
def power_observer_channel_slave0(u, v, B, M):
    """P_cs0(u_s, v_s): the part of (42) common to both observers."""
    k = 1.0 + B
    return 2.0 * v * v / (B * k) + 2.0 * M * u * u / k - (v + M * u) ** 2 / (M * k)


@model_helper
def passivity_gain_channel_master(P_cm, VV, floor, cap):
    """Gamma_cm (47): -P_cm / (V_m^T V_m) when P_cm < 0, else 0 (>= 0). Returns (G, capped)."""
    if P_cm >= 0.0:
        return 0.0, False
    G = -P_cm / max(VV, floor)
    if G > cap:
        return cap, True
    return G, False


@model_helper
def passivity_gain_channel_slave(P_cs, II, floor, cap):
    """Gamma_cs (48): P_cs / (I_s^T I_s) when P_cs < 0, else 0 (<= 0). Returns (G, capped)."""
    if P_cs >= 0.0:
        return 0.0, False
    G = P_cs / max(II, floor)
    if G < -cap:
        return -cap, True
    return G, False


@model_helper
def passivity_gain_master(P_m_net, VV_ou, floor, cap):
    """Gamma_m (53) on P_m - Gamma_cm V_m^T V_m: the net master power after the channel
    controller (the proof of Theorem 3.1 needs it >= 0). Returns (G >= 0, capped)."""
    if P_m_net >= 0.0:
        return 0.0, False
    G = -P_m_net / max(VV_ou, floor)
    if G > cap:
        return cap, True
    return G, False


@model_helper
def passivity_gain_slave(P_s_net, II_ou, floor, cap):
    """Gamma_s (54) on P_s + Gamma_cs I_s^T I_s. Returns (G <= 0, capped)."""
    if P_s_net >= 0.0:
        return 0.0, False
    G = P_s_net / max(II_ou, floor)
    if G < -cap:
        return -cap, True
    return G, False
