"""Controller registry: ``name,k=v,...`` specs into the flat parameter arrays of the kernels.

Names: ``proposed`` (the seed), ``wave-tdpa`` (the authors' earlier scheme, ref [20]),
``pd-d`` (PD+d, ref [17]) and ``wave`` (Niemeyer-Slotine). Every parameter has a default
taken from the seed's section 5 where it prints one; the others are choices documented in
docs/model.md. One parameter set serves all experiments, and the four controllers share
one gravity policy (:data:`GRAVITY_POLICY`) and one prescribed envelope (A0, Ainf, L, H).

Units: the printed gains are read as controller units with ``torque_unit`` = 1e-3 N m per
unit (OpenHaptics' joint-torque command is in mN m; docs/model.md "Units"), while r keeps
SI torques (k_m tau_h* with tau_h* in N m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..kernels import layout as L
from .specs import split_spec

# user-facing parameter name -> (CP index, default, description)
_COMMON = {
    "torque_unit": (L.CP_TORQUE_UNIT, 1e-3, "N m per controller unit (printed gains in mN m)"),
    "delta": (L.CP_DELTA, 1.0, "delta of r = qd + delta q - k tau* (6)-(7) [1/s]"),
    "k_m": (L.CP_K_SELF, 1.0, "k_m of (6) [rad/(s N m)]"),
    "k_s": (L.CP_K_OTHER, 1.0, "k_s of (7) [rad/(s N m)]"),
    "grav_comp": (L.CP_GRAV_COMP, 1.0,
                  "1: model-based gravity compensation g(q) of the nominal plant (every "
                  "controller's default: GRAVITY_POLICY); 0: none"),
    "ideal_sensor": (L.CP_IDEAL_SENSOR, 0.0, "1: tau* = true torque (no force observer)"),
    "fo_gain": (L.CP_FO_GAIN, 100.0, "momentum force-observer gain K_O [1/s]"),
    "n_sub": (L.CP_N_SUB, 1.0, "plant RK4 substeps per 1 ms tick (error per tick: tests/test_plant.py)"),
    "safe_damp": (L.CP_SAFE_DAMP, 3.0, "safe-state damping [unit s/rad]"),
    # the prescribed envelope (26)-(27): the PPC's when its term is on, and for every
    # controller the envelope that ppc_violations / e_over_A_max are counted against
    "L": (L.CP_L_PPC, 0.2, "envelope convergence rate L [1/s] (27)"),
    "A0": (L.CP_A0, 2.0, "envelope A(0) (27)"),
    "Ainf": (L.CP_AINF, 0.2, "envelope A(inf) (27)"),
    "H": (L.CP_H_PPC, 0.5, "envelope asymmetry H (26) (not printed: chosen)"),
}
_WAVE_TDPA = {
    "b": (L.CP_B_WAVE, 2.5, "wave impedance b (33)-(34)"),
    "B": (L.CP_B_IMP, 2.0, "impedance B (33)-(34)"),
    "M": (L.CP_M_IMP, 1.0, "impedance M (37)"),
    "beta": (L.CP_BETA, 3.0, "coupling gain beta (59)-(60)"),
    "observer": (L.CP_OBSERVER, float(L.OBS_EXACT), "exact | paper channel observers"),
    "eps": (L.CP_EPS, -1.0, "eps_1,2 of (41)-(42); -1: estimated T' clipped to <= 1 (ref [20])"),
    "gain_cap": (L.CP_GAIN_CAP, math.inf, "cap on passivity gains (inf: none, invariant kept)"),
    "floor": (L.CP_NORM_FLOOR, 1e-30,
              "floor on squared norms in the gain divisions (below it P* = P (1 - |r|^2/floor))"),
    "Lambda": (L.CP_LAMBDA, 0.2, "fuzzy adaptation gain Lambda (61)-(62)"),
    "theta_max": (L.CP_THETA_MAX, 500.0, "fuzzy weight projection bound [unit]"),
    "leak": (L.CP_LEAK, 0.0, "fuzzy sigma-modification leakage [1/s]"),
    "fuzzy": (L.CP_FUZZY_ON, 1.0, "1: fuzzy approximator on"),
    "q_range": (L.CP_Q_RANGE, 1.5, "fuzzy memberships span +- q_range [rad]"),
    "qd_range": (L.CP_QD_RANGE, 3.0, "fuzzy memberships span +- qd_range [rad/s]"),
    "chan_pc": (L.CP_CHAN_PC_ON, 1.0, "1: channel observers/controllers (45)-(48)"),
}
_PPC = {
    "d": (L.CP_D_PPC, 4.0, "PPC gain d_m = d_s (55)-(56)"),
    "x_clip": (L.CP_X_CLIP, 1e-3, "PPC keeps e/A this far inside the envelope"),
    "ppc_gmax": (L.CP_PPC_GMAX, -1.0,
                 "J_min/(h torque_unit) [unit per unit e]: slope limit of slope_limited, inverse "
                 "of the per-tick effect kappa sampled predicts with; -1: from the plant; inf: none"),
    "ppc": (L.CP_PPC_ON, float(L.PPC_SAMPLED),
            "PPC law: sampled | slope_limited | printed | off (0 and 1 as off and the default)"),
    "side_pc": (L.CP_SIDE_PC_ON, 1.0, "1: master/slave observers/controllers (49)-(54)"),
}
_PD_D = {
    "K": (L.CP_KP, 3.0, "proportional gain K_l = K_r [unit/rad]"),
    "Kd": (L.CP_KD, 3.0, "derivative gain K_d [unit s/rad]"),
    "Bd": (L.CP_DAMP, 1.5, "damping B_l = B_r [unit s/rad]"),
    "mu": (L.CP_MU, 0.1, "delay-rate bound mu >= |T'| (velocity scaling sqrt(1 - mu))"),
}
_WAVE = {
    "b": (L.CP_B_WAVE, 2.5, "wave impedance b"),
    "rate_gain": (L.CP_WAVE_RATE_GAIN, 0.0, "1: scale received waves by sqrt(1 - T')"),
}


@dataclass(frozen=True)
class ControllerSpec:
    """A parsed ``name,k=v`` controller spec."""

    name: str
    overrides: tuple = field(default_factory=tuple)

    def describe(self) -> str:
        return ",".join([self.name] + [f"{k}={_show(k, v)}" for k, v in self.overrides])


REGISTRY = {
    "proposed": (L.CTRL_PROPOSED, {**_COMMON, **_WAVE_TDPA, **_PPC}, {}),
    "wave-tdpa": (L.CTRL_WAVE_TDPA, {**_COMMON, **_WAVE_TDPA, **_PPC},
                  {"ppc": 0.0, "side_pc": 0.0}),
    "pd-d": (L.CTRL_PD_D, {**_COMMON, **_PD_D}, {}),
    "wave": (L.CTRL_WAVE, {**_COMMON, **_WAVE}, {}),
}
# [choice] One gravity policy for all four controllers: model-based gravity compensation
# g(q) of the nominal plant on both sides (``grav_comp=1``, the default of every controller;
# ``grav_comp=0`` per controller, or ``teleop-net paper --gravity off|both``). Gravity sag
# is not what the coupling schemes are compared on (with it off, wave-TDPA's worst joint is
# joint 2 sagging under gravity), and a haptic master and a slave arm are gravity
# compensated in practice; the seed's fuzzy approximators then learn the model error only.
GRAVITY_POLICY = "on"
GRAVITY = {"on": 1.0, "off": 0.0}
# named values of parameters: name -> code; NUMERIC_ALIASES: numbers still accepted
_ENUMS = {
    "observer": {"exact": L.OBS_EXACT, "paper": L.OBS_PAPER},
    "ppc": {"sampled": L.PPC_SAMPLED, "slope_limited": L.PPC_SLOPE_LIMITED,
            "printed": L.PPC_PRINTED, "off": L.PPC_OFF},
}
_NUMERIC_ALIASES = {"ppc": {0.0: L.PPC_OFF, 1.0: L.PPC_SAMPLED}}   # ppc=0/1 of old specs


def parse_controller(spec: str, where: str = "--controller") -> ControllerSpec:
    """Parse ``name,k=v,...``; unknown names or parameters raise :class:`InputError`."""
    name, pairs = split_spec(spec, where, "controller",
                             {n: entry[1] for n, entry in REGISTRY.items()})
    out = ControllerSpec(name, tuple((k, _value(k, v, where)) for k, v in pairs))
    _check(out, controller_values(out), where)   # at the edge, before anything runs
    return out


def _show(k: str, v: float) -> str:
    """A parameter's value as a spec writes it (named values by name)."""
    names = [n for n, c in _ENUMS.get(k, {}).items() if c == v]
    return names[0] if names else str(v)


def _value(k: str, v: str, where: str) -> float:
    if k in _ENUMS:
        if v in _ENUMS[k]:
            return float(_ENUMS[k][v])
        try:
            code = _NUMERIC_ALIASES.get(k, {}).get(float(v))
        except ValueError:
            code = None
        if code is None:
            raise InputError(where, k, f"{v!r} is not one of {', '.join(_ENUMS[k])}")
        return float(code)
    try:
        x = float(v)
    except ValueError:
        raise InputError(where, k, f"{v!r} is not a number") from None
    if math.isnan(x):
        raise InputError(where, k, "NaN is not a value")
    if math.isinf(x) and (k not in _MAY_BE_INF or x < 0):
        raise InputError(where, k, f"must be finite (got {v}; only {', '.join(_MAY_BE_INF)} may be +inf)")
    return x


# parameters whose inf means "no limit"; every other parameter is a finite physical quantity
_MAY_BE_INF = ("gain_cap", "ppc_gmax")
# the plant integrator's substeps per 1 ms tick: at most 1000 (1 us RK4 substeps; the
# real-time loop has 1 ms of wall time for a whole tick, and 1e9 made a run hang)
N_SUB_MAX = 1000


def controller_values(spec: ControllerSpec) -> dict:
    """Every parameter of the spec with its value (defaults, then overrides)."""
    _, table, extra = REGISTRY[spec.name]
    vals = {k: d for k, (_, d, _) in table.items()}
    vals.update(extra)
    vals.update(dict(spec.overrides))
    return vals


def make_controller_params(spec: ControllerSpec, role: int, dt: float, ext_kind: int,
                           where: str = "--controller") -> np.ndarray:
    """The ``CP_*`` array of one side for this controller spec."""
    cid, table, _ = REGISTRY[spec.name]
    vals = controller_values(spec)
    cp = np.zeros(L.N_CP)
    for k, v in vals.items():
        cp[table[k][0]] = v
    if role == L.ROLE_SLAVE:  # k_self / k_other swap roles on the slave
        cp[L.CP_K_SELF], cp[L.CP_K_OTHER] = vals["k_s"], vals["k_m"]
    cp[L.CP_CONTROLLER] = cid
    cp[L.CP_ROLE] = role
    cp[L.CP_DT] = dt
    cp[L.CP_EXT_KIND] = ext_kind
    _check(spec, vals, where)
    return cp


def resolve_plant_dependent(cp: np.ndarray, pp: np.ndarray) -> np.ndarray:
    """Fill the defaults that depend on the plant (in place): the PPC slope limit
    J_min / (h torque_unit), J_min the smallest eigenvalue of M(q) over the joint range
    (half the zero-order-hold stability bound 2J/h of a damper on the lightest joint)."""
    from .robots import min_joint_inertia
    if cp[L.CP_PPC_GMAX] < 0:
        cp[L.CP_PPC_GMAX] = min_joint_inertia(pp) / (cp[L.CP_DT] * cp[L.CP_TORQUE_UNIT])
    if cp[L.CP_PPC_ON] == L.PPC_PRINTED:   # the slope-limited code with no limit
        cp[L.CP_PPC_GMAX] = math.inf
    return cp


def _check(spec, vals, where):
    positive = ["torque_unit", "n_sub", "b", "B", "M", "beta", "A0", "Ainf", "L", "floor",
                "theta_max", "fo_gain"]
    for k in positive:
        if k in vals and not vals[k] > 0:
            raise InputError(where, k, f"must be > 0 (got {vals[k]})")
    if "H" in vals and not 0 < vals["H"] < 1:
        raise InputError(where, "H", f"must be in (0, 1) (got {vals['H']})")
    if "A0" in vals and vals["Ainf"] > vals["A0"]:
        raise InputError(where, "Ainf", "must not exceed A0")
    if "ppc_gmax" in vals and not (vals["ppc_gmax"] > 0 or vals["ppc_gmax"] == -1):
        raise InputError(where, "ppc_gmax", f"must be > 0, or -1 for the plant's (got {vals['ppc_gmax']})")
    if "x_clip" in vals and not 0 < vals["x_clip"] < 0.5:
        raise InputError(where, "x_clip", "must be in (0, 0.5)")
    if vals["n_sub"] != int(vals["n_sub"]) or not 1 <= vals["n_sub"] <= N_SUB_MAX:
        raise InputError(where, "n_sub", f"must be an integer in 1..{N_SUB_MAX} (got {vals['n_sub']:g})")

