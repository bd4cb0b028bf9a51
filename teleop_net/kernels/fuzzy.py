"""Adaptive fuzzy approximator, eqs (20)-(25), (57), (61)-(62).

Singleton fuzzification, product inference, centre-average defuzzification (20)-(22).
Choice (docs/model.md): one approximator per joint j on Z_j = (qd_j, q_j) with N_MF
triangular memberships per input spread evenly over +-range (a partition of unity, so the
normalising sum in (22) is 1 and at most 4 rules fire), N_MF^2 rules. The weights follow
(61)-(62), theta' = Lambda s(Z) (r - r_remote_delayed), projected onto |theta| <= theta_max,
with optional sigma-modification leakage.
"""

from __future__ import annotations

from ..jit import model_helper
from .layout import N_MF


@model_helper
def _tri_index(z, half_range):
    """Left membership index and weight of the right neighbour for z on the grid."""
    # grid position (z + range) / step, step = 2 range / (N_MF - 1); the reciprocal does
    # not depend on z, so no division sits on the chain from z to the rule weights
    s = (z + half_range) * ((N_MF - 1) / (2.0 * half_range))
    if s <= 0.0:
        return 0, 0.0
    if s >= N_MF - 1:
        return N_MF - 2, 1.0
    i = int(s)
    return i, s - i


@model_helper
def fuzzy_rules(qd, q, qd_range, q_range):
    """The (at most 4) active rules of s(Z) for one joint: (rule indices), (weights), as
    tuples (registers, not memory: the rule index feeds the weight loads directly)."""
    i, a = _tri_index(qd, qd_range)
    k, c = _tri_index(q, q_range)
    r = i * N_MF + k
    return ((r, r + 1, r + N_MF, r + N_MF + 1),
            ((1.0 - a) * (1.0 - c), (1.0 - a) * c, a * (1.0 - c), a * c))


@model_helper
def fuzzy_output_and_update(theta_j, qd, q, qd_range, q_range, err, Lam, leak, theta_max, dt):
    """f^_j = theta_j^T s(Z_j) (57), then theta_j += dt Lambda s(Z_j) err (61)-(62).

    ``err`` is r - r_remote_delayed (= -e). Returns f^_j before the update.
    """
    ids, ws = fuzzy_rules(qd, q, qd_range, q_range)
    f = 0.0
    for n in range(4):
        f += theta_j[ids[n]] * ws[n]
    for n in range(4):
        k = ids[n]
        th = theta_j[k] + dt * (Lam * ws[n] * err - leak * theta_j[k])
        if th > theta_max:
            th = theta_max
        elif th < -theta_max:
            th = -theta_max
        theta_j[k] = th
    return f
