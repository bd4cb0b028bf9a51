"""Real-time node: one side (master or slave) per process, one kernel call per 1 kHz tick.

The loop, per tick: drain the samples the link forwarded to this side ahead of their due
instants (decode, count and drop bad packets) into the hold (:class:`Hold`, the shared
delay line), take those due by this tick, call :func:`teleop_net.kernels.side.side_tick`
once, publish the sample it produced, record its row. The controller therefore sees each
sample at the first tick at or after the instant the link's delivery policy planned
(profile at the send instant plus netem), whatever the link's or the transport's
scheduling, as long as the sample arrived before it was due; one that arrives later is
consumed at once and counted late (``rx_late``), with the delay error as this loop saw it
(``rx_delay_error_*``: consuming tick minus due instant, in [0, 1 tick) when on time). Around it, off the fast path: telemetry at 50 Hz, liveliness
of the peer and of the link (tokens), a watchdog on the incoming stream, the safe state
(no coupling torque, damping only) while either is gone, chunked recording.

Everything that touches the network goes through :mod:`teleop_net.net.transport`.
"""

from __future__ import annotations

import gc
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..net import codec
from .chunks import CHUNK_TICKS, ChunkWriter, merge_chunks
from ..kernels.layout import (
    CS_N_CAP, CS_N_CHAN_ACT, CS_N_REJECT, CS_N_SAT, CS_N_SIDE_ACT, CS_N_VIOL, CS_SAFE,
    PK_WIDTH, R_A, R_E, R_E_CHAN, R_E_SIDE, R_G_CHAN, R_G_SIDE, R_P_CHAN, R_P_CHAN_STAR, R_P_SIDE, R_P_SIDE_STAR, R_Q, R_RXAGE,
    R_TEST, R_TEXT, R_TAU, REC_WIDTH, ROLE_MASTER, ROLE_SLAVE,
)
from ..kernels.side import side_tick
from ..kernels.telemetry import (
    TW_ACT_CHAN, TW_ACT_SIDE, TW_G_CHAN_MAX, TW_G_SIDE_MAX, TW_LATE_MAX_US, TW_LATE_P50_US,
    TW_LATE_P99_US, TW_VIOL, TW_WIDTH, TW_WINDOW, telemetry_window,
)
from .rtloop import ControlListener, DeadlineLoop, log, pin_loop_thread, try_sched_fifo
from ..kernels import delayline as dlk
from ..kernels.layout import PK_SEQ, PK_TSEND
from ..model.experiment import MAX_RX_PER_TICK as SIM_MAX_RX_PER_TICK
from ..model.experiment import RELEASE_EPS, Experiment, make_sides

ROLES = {"master": ROLE_MASTER, "slave": ROLE_SLAVE}
TELEMETRY_EVERY = 20      # ticks: 50 Hz
# samples one tick may take: the simulator's bound, since a step down in the delay under
# the fifo rule makes many samples due at the same instant (they must reach the same tick)
MAX_RX_PER_TICK = SIM_MAX_RX_PER_TICK
START_TIMEOUT_S = 180.0  # > the launcher's ALIVE_TIMEOUT_S: the others may still be starting
HOLD_S = 12.0             # longest delay (profile + netem) the hold has room for at 1 kHz [s]


class Hold:
    """Samples the link forwarded ahead of due, held until this loop's tick reaches them.

    A :mod:`~teleop_net.kernels.delayline` line with no impairment and no ordering rule
    (``order reorder``, zero delay): a sample pushed with its due instant is released at
    exactly that instant, in (due, seq) order, as the simulator's line releases it. Stats:
    samples consumed, late ones (consumed at a later tick than the first at or after their
    due instant, and at least one tick after they were sent, as in the simulator: i.e. they
    arrived after it), and the delay error each consumed sample saw.
    """

    def __init__(self, n_ticks: int, dt: float, hold_s: float = HOLD_S,
                 max_rx: int = MAX_RX_PER_TICK):
        self.dt = dt
        self.dl = dlk.make_delay_line(dlk.queue_capacity(1.0 / dt, hold_s, 1.0), PK_WIDTH)
        self.nm = dlk.make_netem_params(order="reorder")
        self.rng = dlk.make_rng(0)
        self.plan = dlk.make_plan_state()
        self.row = np.zeros(PK_WIDTH)          # decode a sample here, then push()
        self.seq = np.zeros(max_rx, dtype=np.int64)
        self.due = np.zeros(max_rx)
        self.flags = np.zeros(max_rx, dtype=np.int64)
        self.err = np.zeros(2 * max(n_ticks, 1) + 64)   # consuming tick - due [s]
        self.n_err = 0
        self.consumed = 0
        self.late = 0
        self.late_max_s = 0.0

    def push(self, t_due: float) -> None:
        """Hold the sample decoded into :attr:`row` until ``t_due`` [s, run time], and at
        least until one tick after it was sent: the simulator's order, where a tick takes
        what is due before the other side's packet of the same tick enters the line (so a
        sample due at its send instant, netem reorder's "at once" or a 0 ms profile, is
        seen at the next tick, however late the receiving loop runs)."""
        t_due = max(t_due, self.row[PK_TSEND] + self.dt)
        dlk.delay_line_push(self.dl, t_due, int(self.row[PK_SEQ]), self.row, 0.0, 0.0,
                            self.nm, self.rng, self.plan)

    def pop(self, t: float, rx: np.ndarray) -> int:
        """Samples due by the tick at ``t`` into ``rx`` rows; returns how many."""
        n = dlk.delay_line_pop(self.dl, t + RELEASE_EPS, self.seq, rx, self.due,
                               rx.shape[0], self.flags)
        for i in range(n):
            e = t - self.due[i]
            if self.n_err < len(self.err):
                self.err[self.n_err] = e
                self.n_err += 1
            if e > self.dt - RELEASE_EPS:       # the tick before was already due: late
                self.late += 1
                if e > self.late_max_s:
                    self.late_max_s = e
        self.consumed += n
        return n

    def stats(self) -> dict:
        err = self.err[:self.n_err] * 1e3
        c = dlk.counters_dict(self.dl)
        return {
            "rx_consumed": int(self.consumed), "rx_late": int(self.late),
            "rx_late_max_ms": float(self.late_max_s * 1e3),
            "rx_delay_error_p50_ms": float(np.percentile(err, 50)) if len(err) else None,
            "rx_delay_error_p99_ms": float(np.percentile(err, 99)) if len(err) else None,
            "rx_delay_error_max_ms": float(err.max()) if len(err) else None,
            "rx_held_at_end": c["in_queue"], "rx_hold_overflow": c["overflow"],
        }


@dataclass
class NodeOptions:
    """Run-time options of a node (from the site file and the command line)."""

    out_dir: Path
    sched_fifo: bool = True
    priority: int = 80
    spin_s: float = 0.0
    watchdog_s: float = 0.1     # no sample from the link for this long -> safe state (0: off)
    start_timeout_s: float = START_TIMEOUT_S
    telemetry: bool = True
    affinity: bool = False      # pin the loop thread (rtloop.pin_loop_thread)


@dataclass
class Liveness:
    """Flags set by the liveliness callbacks (zenoh thread), read by the loop."""

    alive: dict = field(default_factory=dict)

    def on_change(self, key: str, is_alive: bool) -> None:
        self.alive[key.rsplit("/", 1)[-1]] = is_alive

    def up(self, role: str) -> bool:
        return self.alive.get(role, False)


def warm_up(role_idx: int, exp: Experiment) -> float:
    """Compile (or load from cache) the tick kernel on a throw-away state; seconds taken."""
    t0 = time.perf_counter()
    sides = make_sides(exp)
    s = sides[role_idx]
    rx = np.zeros((MAX_RX_PER_TICK, PK_WIDTH))
    tx = np.zeros(PK_WIDTH)
    rec = np.zeros(REC_WIDTH)
    for k in range(50):
        side_tick(k * exp.dt, s.state, s.params, rx, 0, tx, rec)
    blob = codec.encode_ahead(codec.encode_sample(tx, role_idx), 0.01)
    telemetry_window(np.zeros((2, REC_WIDTH)), 0, 2, np.zeros(2, dtype=np.int64), 0, 2,
                     np.zeros(2, dtype=np.int64), np.zeros(TW_WIDTH))
    hold = Hold(1, exp.dt, 0.1)
    t_due, data = codec.decode_ahead(blob)
    codec.decode_sample(data, hold.row)
    hold.push(t_due)
    hold.pop(0.01, rx)
    return time.perf_counter() - t0


def run_node(role: str, site, exp: Experiment, opts: NodeOptions) -> dict:
    """Run one side for ``exp.duration`` seconds of its own clock; returns its summary.

    Parameters
    ----------
    role : {"master", "slave"}
    site : teleop_net.config.SiteConfig
    exp : Experiment
        Controller, scenario, duration (the profile is the link's business).
    opts : NodeOptions
    """
    from ..net import transport

    role_idx = ROLES[role]
    peer = "slave" if role == "master" else "master"
    warm_s = warm_up(role_idx, exp)
    sides = make_sides(exp)
    me = sides[role_idx]
    st, prm = me.state, me.params
    n_ticks = int(round(exp.duration / exp.dt))
    rx = np.zeros((MAX_RX_PER_TICK, PK_WIDTH))
    tx = np.zeros(PK_WIDTH)
    rec = np.zeros((n_ticks, REC_WIDTH))
    loop = DeadlineLoop(exp.dt, opts.spin_s, n_ticks)
    rejects: dict[str, int] = {}
    window = (np.zeros(TW_WIDTH), np.zeros(TW_WINDOW, dtype=np.int64))   # telemetry's
    safe_log: list[dict] = []
    live = Liveness()
    status: dict = {"role": role, "state": "warming"}
    opts.out_dir.mkdir(parents=True, exist_ok=True)

    control = ControlListener()
    start_evt, stop_evt, start_msg = control.start, control.stop, control.start_msg

    keys = transport.Keys.of(site)
    rx_key = keys.s2m_ahead if role == "master" else keys.m2s_ahead
    hold = Hold(n_ticks, exp.dt)
    tx_key = keys.m2s_tx if role == "master" else keys.s2m_tx
    with transport.open_session(site, role) as sess:
        sub = sess.ring_subscriber(rx_key, capacity=8192)
        pub = sess.publisher(tx_key, realtime=True)
        tel = sess.publisher(keys.telemetry(role), realtime=False)
        sess.callback_subscriber(keys.control, control)
        sess.watch_liveliness(keys.alive_all, live.on_change, history=True)
        sess.queryable(keys.status(role), lambda: json.dumps(status).encode())
        writer = ChunkWriter(opts.out_dir, role, rec,
                             fifo_priority=1 if opts.sched_fifo else None)
        # SCHED_FIFO for this (the loop's) thread only, after zenoh's threads exist
        warn = try_sched_fifo(opts.priority) if opts.sched_fifo else "SCHED_FIFO disabled"
        if warn:
            log(role, f"warning: {warn}")
        pinned = None
        if opts.affinity:
            why = pin_loop_thread(role_idx)
            pinned = why is None
            if why:
                log(role, f"warning: {why}; the loop thread is not pinned")
        sys.setswitchinterval(2e-4)   # a callback thread waits at most this for the GIL
        gc.collect()
        gc.freeze()                   # the loop creates no reference cycles: no GC pauses
        gc.disable()
        sess.liveliness_token(keys.alive(role))
        status["state"] = "ready"
        log(role, f"ready (warm-up {warm_s:.2f} s), waiting for start on {keys.control}")
        if not start_evt.wait(opts.start_timeout_s):
            raise TimeoutError(f"{role}: no start signal within {opts.start_timeout_s:g} s")
        # common start: the launcher names a wall-clock instant; on one host all roles
        # start together, across hosts within the hosts' clock offset, which is also how
        # far from exact the held delays are there (the due instants are on this clock).
        delay = float(start_msg.get("t_start_wall", time.time())) - time.time()
        t0_ns = time.perf_counter_ns() + int(max(delay, 0.0) * 1e9)
        status["state"] = "running"
        loop.start(t0_ns)
        last_rx_t = None
        safe = False
        safe_reason = ""
        ran = 0                       # ticks executed (recorded rows)
        try:
            for k in range(n_ticks):
                loop.wait()
                if stop_evt.is_set():
                    break
                t = k * exp.dt
                # ---- receive ------------------------------------------------------------
                for blob in sub.drain(MAX_RX_PER_TICK):
                    try:
                        t_due, data = codec.decode_ahead(blob)
                        src = codec.decode_sample(data, hold.row)
                    except codec.DecodeError as err:
                        rejects[err.reason] = rejects.get(err.reason, 0) + 1
                        continue
                    if src == role_idx:
                        rejects["role"] = rejects.get("role", 0) + 1
                        continue
                    hold.push(t_due)
                n = hold.pop(t, rx)
                if n:
                    last_rx_t = t
                # ---- liveness -> safe state ---------------------------------------------
                reason = ""
                if not live.up(peer):
                    reason = f"{peer} gone"
                elif not live.up("link"):
                    reason = "link gone"
                elif (opts.watchdog_s > 0 and last_rx_t is not None
                      and t - last_rx_t > opts.watchdog_s):
                    reason = f"no sample for {1e3 * (t - last_rx_t):.0f} ms"
                if bool(reason) != safe:
                    safe = bool(reason)
                    if safe:
                        safe_reason = reason
                        safe_log.append({"t_enter_s": t, "reason": reason})
                    else:
                        safe_log[-1]["t_exit_s"] = t
                        last_rx_t = None if n == 0 else t
                elif safe and _cause(reason) != _cause(safe_reason):
                    # still safe, for another cause (the link is back, no sample yet)
                    safe_reason = reason
                    safe_log[-1].setdefault("then", []).append({"t_s": t, "reason": reason})
                st.cs[CS_SAFE] = 1.0 if safe else 0.0
                # ---- control + plant ----------------------------------------------------
                side_tick(t, st, prm, rx, n, tx, rec[k])
                ran = k + 1
                pub.put(codec.encode_sample(tx, role_idx))
                # ---- off the fast path --------------------------------------------------
                if (k + 1) % CHUNK_TICKS == 0:
                    writer.submit(k + 1 - CHUNK_TICKS, k + 1)
                if opts.telemetry and k % TELEMETRY_EVERY == 0:
                    tel.put(codec.encode_telemetry(
                        _telemetry(role, k, t, rec, st.cs, loop, rejects, live, peer, safe,
                                   safe_reason, hold, window)))
        finally:
            if ran % CHUNK_TICKS:
                writer.submit(ran - ran % CHUNK_TICKS, ran)
            writer.close()
            status["state"] = "done"
        stats = loop.stats()
        # results are on disk before the liveliness token goes (conductors merge on it)
        merge_chunks(opts.out_dir, role)
        summary = {
            "role": role, "warmup_s": warm_s, "sched_fifo": warn is None,
            "pinned_cpu": (sorted(os.sched_getaffinity(0))[0] if pinned else None), **stats,
            "rejected": rejects, "rejected_total": int(sum(rejects.values())),
            "kernel_rejected": int(st.cs[CS_N_REJECT]), "safe_episodes": safe_log,
            "ppc_violations": int(st.cs[CS_N_VIOL]), "saturated": int(st.cs[CS_N_SAT]),
            "gain_capped": int(st.cs[CS_N_CAP]),
            "chan_pc_active_ticks": int(st.cs[CS_N_CHAN_ACT]),
            "side_pc_active_ticks": int(st.cs[CS_N_SIDE_ACT]),
            "stopped_early": stop_evt.is_set(), **hold.stats(),
        }
        (opts.out_dir / f"{role}.summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        np.save(opts.out_dir / f"{role}.lateness_ns.npy", loop.lateness_ns[:stats.get("ticks", 0)])
    return summary


def _cause(reason: str) -> str:
    """``"no sample for 123 ms"`` -> ``"no sample"``; other reasons as they are."""
    return reason.split(" for ", 1)[0]


def _telemetry(role, k, t, rec, cs, loop, rejects, live, peer, safe, reason, hold=None,
               window=None) -> dict:
    """A 50 Hz snapshot for dashboards (plain numbers; last second's activity, reduced
    by one kernel call, :func:`teleop_net.kernels.telemetry.telemetry_window`, into
    ``window``: the (figures, int64 scratch) arrays the loop allocated before it ran)."""
    row = rec[k]
    if window is None:
        window = (np.zeros(TW_WIDTH), np.zeros(TW_WINDOW, dtype=np.int64))
    tw, scratch = window
    telemetry_window(rec, max(0, k - TW_WINDOW + 1), k + 1, loop.lateness_ns,
                     max(0, loop.k - TW_WINDOW), min(loop.k, len(loop.lateness_ns)),
                     scratch, tw)
    return {
        "v": codec.SCHEMA_VERSION, "role": role, "t": t, "tick": k,
        "q": row[R_Q:R_Q + 3].tolist(), "e": row[R_E:R_E + 3].tolist(), "A": row[R_A],
        "tau": row[R_TAU:R_TAU + 3].tolist(), "text": row[R_TEXT:R_TEXT + 3].tolist(),
        "test": row[R_TEST:R_TEST + 3].tolist(),
        "P_chan": row[R_P_CHAN], "P_chan_star": row[R_P_CHAN_STAR], "G_chan": row[R_G_CHAN],
        "P_side": row[R_P_SIDE], "P_side_star": row[R_P_SIDE_STAR], "G_side": row[R_G_SIDE],
        "E_chan": row[R_E_CHAN], "E_side": row[R_E_SIDE],
        "act_chan_1s": float(tw[TW_ACT_CHAN]), "act_side_1s": float(tw[TW_ACT_SIDE]),
        "G_chan_max_1s": float(tw[TW_G_CHAN_MAX]), "G_side_max_1s": float(tw[TW_G_SIDE_MAX]),
        "viol_1s": int(tw[TW_VIOL]),
        "rx_age": float(row[R_RXAGE]) if np.isfinite(row[R_RXAGE]) else -1.0,
        "late_p50_us": float(tw[TW_LATE_P50_US]), "late_p99_us": float(tw[TW_LATE_P99_US]),
        "late_max_us": float(tw[TW_LATE_MAX_US]),
        "misses": int(loop.misses), "rejected": int(sum(rejects.values())),
        "peer_alive": bool(live.up(peer)), "link_alive": bool(live.up("link")),
        "safe": bool(safe), "safe_reason": reason if safe else "",
        "sat": int(cs[CS_N_SAT]), "viol": int(cs[CS_N_VIOL]),
        "rx_late": int(hold.late) if hold else 0,
        "rx_late_max_ms": float(hold.late_max_s * 1e3) if hold else 0.0,
    }
