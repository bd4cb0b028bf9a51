"""An experiment: what a run depends on (:class:`Experiment`, validated once by
:func:`make_experiment`), and the two sides' kernel state and parameters it gives
(:func:`make_sides`). The lockstep simulator (:mod:`teleop_net.sim`) and the real-time
nodes (:mod:`teleop_net.runtime.node`) both start from here, so a distributed run and a
lockstep run of one experiment start from the same arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..kernels import delayline as dlk
from ..kernels.force_observer import make_force_observer_state
from ..kernels.layout import PK_WIDTH, ROLE_MASTER, ROLE_SLAVE
from ..kernels.operator import (
    EXT_HUMAN, EXT_NONE, EXT_WALL, HP_Q_HOME, SCENARIO_CONTACT, SCENARIO_FREE,
    make_wall_params,
)
from ..kernels.side import SideParams, make_side_state
from ..limits import DT, check_duration, check_seed  # DT: the seed's 1 kHz control loop
from .controllers import (
    ControllerSpec, make_controller_params, parse_controller, resolve_plant_dependent,
)
from .metrics import operator_reference
from .operators import OperatorSpec, default_operator, human_params, parse_operator
from .profiles import Profile, profile_from_spec
from .robots import make_plant_params

SCENARIOS = {"free": SCENARIO_FREE, "contact": SCENARIO_CONTACT}
PACKET_BYTES = 8 * PK_WIDTH + 16  # wire size used for netem 'rate' in the simulator
RELEASE_EPS = 1e-9  # s: a packet due at t is delivered at the tick at t (float round-off)
MAX_RX_PER_TICK = 4096


@dataclass(frozen=True)
class Experiment:
    """Everything a run depends on (validated once, here)."""

    controller: ControllerSpec
    profile: Profile
    scenario: str = "free"
    duration: float = 20.0
    seed: int = 0
    dt: float = DT
    netem: object = None  # teleop_net.model.netem.NetemSpec or None (pure profile replay)
    master_plant: str = "phantom_omni"
    slave_plant: str = "phantom_desktop"
    extra: dict = field(default_factory=dict)
    # the operator model (teleop_net.model.operators); None: the scenario's (sine / push)
    operator: OperatorSpec | None = None

    @property
    def operator_spec(self) -> OperatorSpec:
        """The operator model the run uses (the scenario's default when none was given)."""
        return self.operator if self.operator is not None else default_operator(self.scenario)


def make_experiment(controller: str = "proposed", profile: str = "slow_varying",
                    scenario: str = "free", duration: float = 20.0, seed: int = 0,
                    netem=None, operator=None) -> Experiment:
    """Parse and validate user input into an :class:`Experiment` (raises InputError).
    ``operator``: an operator spec string (``sine,...``, ``moves,...``, ``file:PATH``), an
    :class:`OperatorSpec`, or None (the scenario's default)."""
    spec = parse_controller(controller)
    prof = profile_from_spec(profile)   # a shipped name, a CSV path or a generator spec
    if scenario not in SCENARIOS:
        raise InputError("--scenario", scenario, "must be free or contact")
    duration = check_duration(duration, "--duration")
    seed = check_seed(seed, "--seed")
    if isinstance(operator, str):
        operator = parse_operator(operator) if operator.strip() else None
    return Experiment(spec, prof, scenario, duration, seed, DT, netem, operator=operator)


def human_params_for(exp: Experiment) -> np.ndarray:
    """The master's human parameters of an experiment: the one source of its operator's
    q_ref(t), for the lockstep simulator, the real-time master and the metrics alike."""
    return human_params(exp.operator_spec, exp.duration)


def operator_reference_for(exp: Experiment, n: int, hp: np.ndarray | None = None) -> np.ndarray:
    """The operator's q_ref at the first n ticks of an experiment [rad], shape (n, 3)."""
    if hp is None:
        hp = human_params_for(exp)
    return operator_reference(SCENARIOS[exp.scenario], n, exp.dt, hp)


@dataclass
class SideSetup:
    state: object
    params: SideParams


def make_sides(exp: Experiment):
    """Master and slave kernels' state and parameters for an experiment."""
    scen = SCENARIOS[exp.scenario]
    hp = human_params_for(exp)
    q0 = hp[HP_Q_HOME:HP_Q_HOME + 3].copy()
    x0 = np.concatenate([q0, np.zeros(3)])
    out = []
    for role, plant, ext_kind, ext_p in (
        (ROLE_MASTER, exp.master_plant, EXT_HUMAN, hp),
        (ROLE_SLAVE, exp.slave_plant, EXT_WALL if scen == SCENARIO_CONTACT else EXT_NONE,
         make_wall_params()),
    ):
        pp = make_plant_params(plant)
        cp = resolve_plant_dependent(
            make_controller_params(exp.controller, role, exp.dt, ext_kind), pp)
        st = make_side_state(x0, make_force_observer_state(x0, pp))
        out.append(SideSetup(st, SideParams(cp, pp, pp.copy(), np.asarray(ext_p, float))))
    return out


def netem_params_for(exp: Experiment):
    """NM_* parameter arrays of the two directions (profile replay when no netem spec)."""
    if exp.netem is None:
        p = dlk.make_netem_params()
    elif isinstance(exp.netem, np.ndarray):
        p = exp.netem
    else:
        p = exp.netem.to_params()
    return p.copy(), p.copy()
