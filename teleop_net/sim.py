"""Lockstep simulator: both sides and both delay lines in one jitted loop.

Each tick k (t = k dt): the packets whose release time has come are popped from the two
delay lines, master and slave each run :func:`~teleop_net.kernels.side.side_tick`, and the
packets they send are pushed into the lines with the delay the profile gives at the send
instant (the link process of the real-time runtime applies the same policy,
:mod:`teleop_net.kernels.delayline`). Deterministic from the seed.

When no packet can be due less than C ticks after it is sent (the smallest delay of the
profile and netem, :func:`lockstep_chunk`), the loop runs the master for C ticks and then
the slave for the same C ticks: the same run bit for bit, with one side's code and data
hot in the caches and branch predictors at a time (BENCHMARKS.md).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from .jit import helper, kernel
from .kernels import delayline as dlk
from .kernels.layout import PK_SEQ, PK_WIDTH, REC_WIDTH
from .kernels.side import side_tick
from .limits import DT
from .model.experiment import (
    MAX_RX_PER_TICK, PACKET_BYTES, RELEASE_EPS, SCENARIOS, Experiment, make_experiment,
    make_sides, netem_params_for, operator_reference_for,
)
from .model.metrics import compute_metrics
from .model.metrics import load_kernels as load_metrics_kernels
from .model.profiles import profile_arrays
from .pages import mapped

# the simulator's user API: make an experiment, run it (``sim.make_experiment``,
# ``sim.run_experiment``); the experiment itself is :mod:`teleop_net.model.experiment`
__all__ = ["DT", "MAX_RX_PER_TICK", "PACKET_BYTES", "SCENARIOS", "Experiment", "SimResult",
           "lockstep_chunk", "make_experiment", "make_sides", "netem_params_for",
           "run_experiment"]


@helper
def _mark_corrupt(rx, n, flags):
    """A corrupted packet fails the receiver's check: mark it non-finite (counted, dropped)."""
    for i in range(n):
        if flags[i] & dlk.FLAG_CORRUPT:
            rx[i, PK_SEQ] = math.nan


# Ticks per lockstep chunk at most (see _lockstep): the fastest size measured (BENCHMARKS.md).
LOCKSTEP_CHUNK_MAX = 64


@kernel
def _lockstep(n_ticks, dt, chunk, m_st, m_prm, s_st, s_prm, pt, pT1, pT2, fwd, bwd, nm_f,
              nm_b, rng_f, rng_b, plan_f, plan_b, size_bytes, rx_m, rx_s, seq_buf, rel_buf,
              flag_buf, tx_s, rec_m, rec_s, delays, cursor, tx_hold):
    """The lockstep loop, in chunks of ``chunk`` ticks: the master's ticks of the chunk
    (each takes what the backward line releases by t = k dt and runs side_tick; its packet
    is held in ``tx_hold``), then the slave's ticks of the chunk (each takes what the
    forward line releases, then the master's packet of that tick enters the forward line
    with the delay at its send instant, then side_tick, then the slave's packet enters the
    backward line).

    With ``chunk`` = 1 this is the reference order of a tick (both lines release, both
    sides tick, both push), and the forward line sees the same pops and pushes in the same
    order for any chunk. The backward line does too when no packet can be due less than
    ``chunk`` ticks after it was sent (:func:`lockstep_chunk`): the slave's packets of a
    chunk are all due after it, so the master's pops are the same. Then the run is the
    reference run bit for bit (tests/test_sim.py), with one side's code and data hot in
    the caches and branch predictors for ``chunk`` ticks instead of alternating each tick.
    ``cursor`` holds the two directions' profile-interval guesses.
    """
    max_rx = rx_m.shape[0]
    k0 = 0
    while k0 < n_ticks:
        k1 = min(k0 + chunk, n_ticks)
        for k in range(k0, k1):
            t = k * dt
            n_m = dlk.delay_line_pop(bwd, t + RELEASE_EPS, seq_buf, rx_m, rel_buf, max_rx,
                                     flag_buf)
            _mark_corrupt(rx_m, n_m, flag_buf)
            side_tick(t, m_st, m_prm, rx_m, n_m, tx_hold[k - k0], rec_m[k])
            # netem 'delay' adds to the profile (delay at the send instant)
            delays[k, 0] = dlk.base_delay_at_cursor(nm_f, pt, pT1, t, cursor[0:1])
        for k in range(k0, k1):
            t = k * dt
            n_s = dlk.delay_line_pop(fwd, t + RELEASE_EPS, seq_buf, rx_s, rel_buf, max_rx,
                                     flag_buf)
            _mark_corrupt(rx_s, n_s, flag_buf)
            tx = tx_hold[k - k0]
            dlk.delay_line_push(fwd, t, int(tx[0]), tx, delays[k, 0], size_bytes, nm_f, rng_f,
                                plan_f)
            side_tick(t, s_st, s_prm, rx_s, n_s, tx_s, rec_s[k])
            T2 = dlk.base_delay_at_cursor(nm_b, pt, pT2, t, cursor[1:2])
            delays[k, 1] = T2
            dlk.delay_line_push(bwd, t, int(tx_s[0]), tx_s, T2, size_bytes, nm_b, rng_b, plan_b)
        k0 = k1


def lockstep_chunk(dt: float, pT1: np.ndarray, pT2: np.ndarray, nm_f: np.ndarray,
                   nm_b: np.ndarray) -> int:
    """The largest chunk (ticks, <= LOCKSTEP_CHUNK_MAX) that :func:`_lockstep` may run the
    master for before the slave: C such that no packet can be due less than C dt after its
    send instant, i.e. (C - 1) dt + RELEASE_EPS below the smallest possible delay: the
    profile's minimum (piecewise linear: a vertex) plus netem's ``delay`` minus its largest
    negative jitter (4 sigma: the distributions are clipped at +-4). Both directions are
    checked (the rule only needs the backward one; either may be the short one). 1 (the
    reference order) when netem ``reorder`` can send a packet at once or a netem ``limit``
    makes drops depend on how full the line is at the push."""
    lows = []
    for pT, nm in ((pT1, nm_f), (pT2, nm_b)):
        if nm[dlk.NM_REORDER_P] > 0.0 or nm[dlk.NM_LIMIT] > 0.0:
            return 1
        base = float(pT.min()) if len(pT) else 0.0
        lows.append(base + float(nm[dlk.NM_DELAY]) - 4.0 * abs(float(nm[dlk.NM_JITTER])))
    low = min(lows)
    if not math.isfinite(low) or low <= 2 * RELEASE_EPS + dt:
        return 1
    return int(max(1, min(LOCKSTEP_CHUNK_MAX, math.floor((low - 2 * RELEASE_EPS) / dt))))


@dataclass
class SimResult:
    experiment: Experiment
    rec_m: np.ndarray
    rec_s: np.ndarray
    delays: np.ndarray
    metrics: dict
    counters: dict


def _touched(shape) -> np.ndarray:
    """A float64 array for the kernel to write every element of, its pages already mapped
    (:func:`teleop_net.pages.mapped`; contents unspecified). Mapped lazily, the pages would
    fault inside the loop (BENCHMARKS.md)."""
    return mapped(shape)


THREAD_MIN_TICKS = 20_000  # runs this long compute the operator reference in a thread


def _reference_and_metrics_kernels(exp: Experiment, n: int, hp: np.ndarray) -> np.ndarray:
    q_ref = operator_reference_for(exp, n, hp)
    load_metrics_kernels()
    return q_ref


def _in_thread(f, *args):
    """Start ``f(*args)`` in a thread; a function that waits for its result (or raises
    its exception)."""
    box: dict = {}

    def target():
        try:
            box["value"] = f(*args)
        except BaseException as e:  # re-raised in the caller's thread
            box["error"] = e

    th = threading.Thread(target=target, name=getattr(f, "__name__", "worker"), daemon=True)
    th.start()

    def result():
        th.join()
        if "error" in box:
            raise box["error"]
        return box["value"]
    return result


def run_experiment(exp: Experiment) -> SimResult:
    """Run one lockstep experiment and compute its metrics."""
    master, slave = make_sides(exp)
    n = int(round(exp.duration / exp.dt))
    pt, pT1, pT2 = profile_arrays(exp.profile)
    max_delay = float(max(pT1.max(), pT2.max()))
    nm_f, nm_b = netem_params_for(exp)
    extra_delay = float(nm_f[dlk.NM_DELAY] + 4 * nm_f[dlk.NM_JITTER])
    chunk = lockstep_chunk(exp.dt, pT1, pT2, nm_f, nm_b)
    # a chunk lets one side run up to chunk ticks ahead: room for those packets as well
    cap = dlk.queue_capacity(1.0 / exp.dt, max_delay + extra_delay + 0.1 + chunk * exp.dt,
                             float(nm_f[dlk.NM_DUP_P]))
    fwd = dlk.make_delay_line(cap, PK_WIDTH)
    bwd = dlk.make_delay_line(cap, PK_WIDTH)
    rng_f = dlk.make_rng(exp.seed * 2 + 1)
    rng_b = dlk.make_rng(exp.seed * 2 + 2)
    plan_f = dlk.make_plan_state()
    plan_b = dlk.make_plan_state()
    rx_m = np.zeros((MAX_RX_PER_TICK, PK_WIDTH))
    rx_s = np.zeros((MAX_RX_PER_TICK, PK_WIDTH))
    seq_buf = np.zeros(MAX_RX_PER_TICK, dtype=np.int64)
    rel_buf = np.zeros(MAX_RX_PER_TICK)
    flag_buf = np.zeros(MAX_RX_PER_TICK, dtype=np.int64)
    tx_s = np.zeros(PK_WIDTH)
    # The outputs are written once per tick, every element (tests/test_sim.py); allocated
    # with np.zeros (calloc) their pages would be mapped lazily, one page fault per 4 KiB
    # on first write inside the loop (~60 ns per recording row measured, BENCHMARKS.md):
    # map them here instead.
    rec_m = _touched((n, REC_WIDTH))
    rec_s = _touched((n, REC_WIDTH))
    delays = _touched((n, 2))
    cursor = np.zeros(2, dtype=np.int64)   # profile interval of the last look-up, per direction
    tx_hold = np.zeros((chunk, PK_WIDTH))  # the master's packets of a chunk, until pushed
    # the operator's reference depends on the scenario and the ticks only: numpy computes
    # it on another core while the kernel runs (both release the GIL), and the metrics'
    # kernels load from the cache meanwhile
    hp = master.params.ext_p
    q_ref = _in_thread(_reference_and_metrics_kernels, exp, n, hp) \
        if n >= THREAD_MIN_TICKS else operator_reference_for(exp, n, hp)
    _lockstep(n, exp.dt, chunk, master.state, master.params, slave.state, slave.params, pt, pT1, pT2,
              fwd, bwd, nm_f, nm_b, rng_f, rng_b, plan_f, plan_b, float(PACKET_BYTES),
              rx_m, rx_s, seq_buf, rel_buf, flag_buf, tx_s, rec_m, rec_s, delays, cursor, tx_hold)
    if callable(q_ref):
        q_ref = q_ref()
    metrics = compute_metrics(rec_m, rec_s, delays, exp.dt, q_ref)
    counters = {"fwd": dlk.counters_dict(fwd), "bwd": dlk.counters_dict(bwd)}
    metrics["link_fwd"] = counters["fwd"]
    metrics["link_bwd"] = counters["bwd"]
    return SimResult(exp, rec_m, rec_s, delays, metrics, counters)
