"""Wave transformation of the seed, eqs (33)-(36) (reconstructed: docs/model.md section 4).

Port mapping (44): V_m = r_m, I_s = -r_s. The master sends u_m, the slave sends v_s; each
side decodes what it receives so that V_s(t) = V_m(t - T1) and I_m(t) = I_s(t - T2) exactly,
for any b, B > 0 and any delays. All functions work per joint on scalars (inlined by LLVM into the kernels).
"""

from __future__ import annotations

import math

from ..jit import model_helper


@model_helper
def wave_forward(V_m, b):
    """u_m = sqrt(b/2) V_m, the wave the master sends (33)."""
    return math.sqrt(0.5 * b) * V_m


@model_helper
def wave_backward(I_s, b, B):
    """v_s = B I_s / sqrt(2b), the wave the slave sends (34)."""
    return B * I_s / math.sqrt(2.0 * b)


@model_helper
def decode_master(u_m, v_s_delayed, b, B):
    """Master side: from its own u_m and the received v_s(t - T2) return (v_m, I_m).

    v_m = ((B+1)/B) v_s(t-T2) - u_m and I_m = (sqrt(2b) v_m + b V_m)/(B+1) (34), which
    equals I_s(t - T2) (36).
    """
    v_m = (B + 1.0) / B * v_s_delayed - u_m
    V_m = u_m / math.sqrt(0.5 * b)
    I_m = (math.sqrt(2.0 * b) * v_m + b * V_m) / (B + 1.0)
    return v_m, I_m


@model_helper
def decode_slave(u_m_delayed, v_s, b, B):
    """Slave side: from the received u_m(t - T1) and its own v_s return (u_s, V_s).

    u_s = ((B+1)/B) u_m(t-T1) + v_s/B and V_s = (sqrt(2b) u_s - I_s)/(b + b/B) (33), which
    equals V_m(t - T1) (35).
    """
    u_s = (B + 1.0) / B * u_m_delayed + v_s / B
    I_s = v_s * math.sqrt(2.0 * b) / B
    V_s = (math.sqrt(2.0 * b) * u_s - I_s) / (b + b / B)
    return u_s, V_s
