"""The link: a netem-like injector process between master and slave.

It subscribes to ``.../m2s/tx`` and ``.../s2m/tx`` and decides each packet's fate when it
arrives, with the simulator's own delivery policy (:mod:`teleop_net.kernels.delayline`):
the delay T1/T2 of the profile at the packet's *send instant* (``PK_TSEND``, the sender's
run time, as in the lockstep simulator) plus netem's jitter, loss, duplication,
reordering, corruption, rate and limit. Each surviving copy is then

* forwarded at once on ``.../m2s/ahead`` / ``.../s2m/ahead`` with its due instant
  (:func:`teleop_net.net.codec.encode_ahead`); the receiving node holds it until its own loop
  reaches that instant (:mod:`teleop_net.runtime.node`), so the delay the controllers see is the
  planned one to the tick, whatever the link's or the transport's scheduling, as long as
  the copy reaches the receiver before it is due (else the receiver counts it late);
* published again on ``.../m2s/rx`` / ``.../s2m/rx`` when due (the link's own release
  loop), for anyone watching the delayed traffic (dashboards, zenoh clients, recorders).

Arrivals are handled as they come, on zenoh's callback thread (raised to the link's
SCHED_FIFO priority; one lock guards the policy's state against the release loop, which
only sleeps until the next release); ``[link] poll_us > 0`` drains them from ring
subscribers on that grid instead (the earlier design: half the grid on average is added
to the ``*/rx`` path).

Due instants are in the run's time base (seconds since the common start instant), which
every role derives from the launcher's start message and its own clock. On one host that
is one clock. Across hosts, the seen delay is exact up to the offset between the sender's
and the receiver's clocks (the same agreement the common start already relies on; chrony
on a LAN gives well under 1 ms); the link's own clock does not enter. A send stamp more
than :data:`MAX_STAMP_SKEW_S` from the link's clock (a bogus or far-off sender) is planned
from the arrival instant instead, and counted (``stamp_fallback``).

The per-packet log is written in chunks as the run goes (``chunks/link-g<gen>-<dir>-<i>.npy``,
twice a second, the rows before the oldest packet still in flight, i.e. final), so a killed
link loses only the rows of the packets in flight and of the last 0.5 s. A link started with ``join`` (``teleop-net link
--join``) enters a run already going: it takes the run's start instant from
``<out>/start.json`` (written by the launcher when it sends the start) instead of waiting
for the start message, and logs as the next generation.
"""

from __future__ import annotations

import collections
import gc
import json
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..net import codec
from .chunks import ChunkWriter, merge_chunks
from ..kernels import delayline as dlk
from ..model.profiles import Profile, profile_arrays
from ..observe.recording import LINK_LOG_DTYPE
from .rtloop import ControlListener, log, try_sched_fifo

DIRS = ("m2s", "s2m")
TELEMETRY_PERIOD_S = 0.05
POLL_S = 0.0              # 0: each arrival is planned on arrival; > 0: on this grid [s] ([link] poll_us)
IDLE_WAKE_S = 0.01        # the release loop's longest wait with nothing due (stop, telemetry) [s]
MAX_STAMP_SKEW_S = 10.0   # a send stamp further than this from the link's clock is not used [s]


@dataclass
class LinkOptions:
    out_dir: Path
    duration_s: float
    sched_fifo: bool = True
    priority: int = 80
    spin_s: float = 0.0   # the release loop feeds observers only (the receivers hold): no spin
    poll_s: float = POLL_S  # 0: arrivals planned on arrival; > 0: polled on this grid [s]
    start_timeout_s: float = 180.0  # > the launcher's ALIVE_TIMEOUT_S (as node.START_TIMEOUT_S)
    telemetry: bool = True
    join: bool = False                 # enter a run already going (restart of the link)
    t_start_wall: float | None = None  # the run's start instant; default <out>/start.json


class Direction:
    """One direction of the link: the shared delivery policy plus a table of raw bytes."""

    def __init__(self, name: str, idx: int, t_prof, T_prof, nm, seed: int, cap: int, log_cap: int):
        self.name, self.idx = name, idx
        self.t_prof, self.T_prof = t_prof, T_prof
        self.nm = nm
        self.dl = dlk.make_delay_line(cap, 1)
        self.rng = dlk.make_rng(seed, idx)
        self.plan = dlk.make_plan_state()
        self.arrivals: collections.deque = collections.deque(maxlen=16384)  # (as the ring)
        self.table: dict[int, list] = {}
        self.next_id = 0
        self.row = np.zeros(1)
        self.out_seq = np.zeros(256, dtype=np.int64)
        self.out_pay = np.zeros((256, 1))
        self.out_rel = np.zeros(256)
        self.out_flags = np.zeros(256, dtype=np.int64)
        self.log = np.zeros(log_cap, dtype=LINK_LOG_DTYPE)
        self.n_log = 0
        self.pending_log: dict[int, int] = {}
        self.bad = 0
        self.stamp_fallback = 0
        self.forwarded = 0
        self.forwarded_late = 0   # copies forwarded after their due instant
        self.lead_ms: collections.deque = collections.deque(maxlen=500)  # due - forward
        self.err_us: collections.deque = collections.deque(maxlen=500)   # last 0.5 s
        self.flushed = 0          # log rows [0, flushed) handed to the chunk writer
        self.n_chunks = 0
        self.writer = None

    def flush_log(self, final_only: bool = True) -> None:
        """Hand the final log rows to the writer: those before the oldest packet still in
        flight (every copy released, or lost); all of them with ``final_only=False``."""
        if self.writer is None:
            return
        stop = self.n_log
        if final_only and self.pending_log:
            stop = min(stop, min(self.pending_log.values()))
        if stop > self.flushed:
            self.writer.submit(self.flushed, stop, self.n_chunks)
            self.flushed = stop
            self.n_chunks += 1

    def poll(self, sub) -> int:
        """Take what arrived from the ring subscriber (no GIL needed on zenoh's side, so a
        busy link never back-pressures the senders), stamped with the link's clock."""
        msgs = sub.drain(4096)
        if msgs:
            t_ns = time.perf_counter_ns()
            self.arrivals.extend((t_ns, m) for m in msgs)
        return len(msgs)

    def admit(self, t0_ns: int, ahead_pub=None) -> None:
        """Plan every queued arrival and forward its copies ahead of due (link loop thread)."""
        dl = self.dl
        while self.arrivals:
            t_ns, data = self.arrivals.popleft()
            t_arr = (t_ns - t0_ns) * 1e-9
            try:
                seq = codec.peek_seq(data)
                t = codec.peek_tsend(data)
            except codec.DecodeError:
                self.bad += 1          # not ours to judge further: forwarded nowhere
                continue
            if abs(t - t_arr) > MAX_STAMP_SKEW_S:
                t = t_arr
                self.stamp_fallback += 1
            base = dlk.base_delay_at(self.nm, self.t_prof, self.T_prof, t)
            k = self.next_id
            self.next_id += 1
            self.row[0] = k
            dups = dl.counters[dlk.DL_DUPLICATED]
            n = dlk.delay_line_push(dl, t, seq, self.row, base, float(len(data)),
                                    self.nm, self.rng, self.plan)
            corrupted = None
            if n:
                # the copies just planned: rows of the line's plan scratch (2 if duplicated)
                for i in range(dlk.planned_rows(dl, dups)):
                    f = int(dl.plan[i, dlk.PL_FLAGS])
                    if f & (dlk.FLAG_LOST | dlk.FLAG_OVERFLOW):
                        continue
                    out = data
                    if f & dlk.FLAG_CORRUPT:
                        if corrupted is None:
                            corrupted = codec.corrupt_bytes(
                                data, int(dlk.rng_below(self.rng, 1 << 30)))
                        out = corrupted
                    if ahead_pub is not None:
                        due = float(dl.plan[i, dlk.PL_RELEASE])
                        ahead_pub.put(codec.encode_ahead(out, due))
                        lead = due - (time.perf_counter_ns() - t0_ns) * 1e-9
                        self.forwarded += 1
                        if lead < 0.0:
                            self.forwarded_late += 1
                        self.lead_ms.append(lead * 1e3)
                self.table[k] = [data, n, corrupted]
            if self.n_log < len(self.log):
                e = self.log[self.n_log]
                e["dir"], e["seq"], e["t_arrival"] = self.idx, seq, t_arr
                e["t_due"], e["t_sent"], e["flags"] = np.nan, np.nan, 0
                if n:                  # (a lost packet is never released: nothing pending)
                    self.pending_log[k] = self.n_log
                self.n_log += 1

    def release(self, t0_ns: int, pub) -> int:
        """Publish every copy whose release time has come; returns how many."""
        now = (time.perf_counter_ns() - t0_ns) * 1e-9
        n = dlk.delay_line_pop(self.dl, now, self.out_seq, self.out_pay, self.out_rel,
                               len(self.out_seq), self.out_flags)
        for i in range(n):
            k = int(self.out_pay[i, 0])
            entry = self.table[k]
            data = entry[0]
            if self.out_flags[i] & dlk.FLAG_CORRUPT:   # the bytes the receiver got
                data = entry[2] if entry[2] is not None else codec.corrupt_bytes(
                    data, int(dlk.rng_below(self.rng, 1 << 30)))
            pub.put(data)
            sent = (time.perf_counter_ns() - t0_ns) * 1e-9
            self.err_us.append((sent - self.out_rel[i]) * 1e6)
            j = self.pending_log.pop(k, None) if entry[1] == 1 else self.pending_log.get(k)
            if j is not None:
                self.log[j]["t_due"] = self.out_rel[i]
                self.log[j]["t_sent"] = sent
                self.log[j]["flags"] = self.out_flags[i]
            entry[1] -= 1
            if entry[1] == 0:
                del self.table[k]
        return n

    def next_release(self) -> float:
        return dlk.delay_line_next_release(self.dl)

    def counters(self) -> dict:
        c = dlk.counters_dict(self.dl)
        c["undecodable"] = self.bad
        c["stamp_fallback"] = self.stamp_fallback
        c["forwarded"] = self.forwarded
        c["forwarded_late"] = self.forwarded_late
        return c


def _arrival_handler(d: Direction, pub, ahead, lock, wake, clock, fifo: int | None,
                     fifo_threads: set):
    """The callback of one direction's ``*/tx`` subscriber (on a zenoh thread): stamp the
    arrival with the link's clock, plan it and forward its copies ahead of due at once, and
    release on ``*/rx`` whatever is due already (a zero delay), so that neither waits for the
    release loop to wake. Before the run starts (and after it ends) arrivals only queue.

    ``fifo``: the first call on each zenoh thread raises that thread (only it, not zenoh's
    whole runtime) to SCHED_FIFO at this priority (the link's), as the release loop is:
    an ordinary thread that holds ``lock`` can be preempted by the sides' loops, and the
    release loop then waits behind it (the observers' delay error p99 rose from 0.5 to 2 ms
    with two dashboards watching; BENCHMARKS.md, session 8). Raising every zenoh thread of
    the link before its session opens did as well for the delay, at +0.1 CPU s per s."""
    def fn(data: bytes, _key: str) -> None:
        t_ns = time.perf_counter_ns()
        if fifo is not None and threading.get_ident() not in fifo_threads:
            fifo_threads.add(threading.get_ident())
            try_sched_fifo(fifo)      # this zenoh thread only (Linux: per thread)
        with lock:
            d.arrivals.append((t_ns, data))
            t0_ns = clock["t0_ns"]
            if t0_ns is None:
                return
            d.admit(t0_ns, ahead)
            d.release(t0_ns, pub)
            if d.next_release() < clock["wake_at"]:
                wake.set()
    return fn


def warm_policy(profile: Profile, netem, seed: int) -> None:
    """Run the delivery policy of both directions once on throw-away lines, so that its
    kernels are compiled (or loaded from the cache) before the first packet."""
    t_prof, T1, T2 = profile_arrays(profile)
    nm = dlk.make_netem_params() if netem is None else netem.to_params()
    for idx, T in enumerate((T1, T2)):
        w = Direction("warm", idx, t_prof, T, nm.copy(), seed, 64, 8)
        w.arrivals.append((0, codec.encode_sample(np.zeros(codec_width()), 0)))
        w.admit(0, _NullPub())
        w.release(-(10 ** 12), _NullPub())
        w.next_release()


def run_link(site, profile: Profile, netem, seed: int, opts: LinkOptions) -> dict:
    """Run the link until the run's duration (plus the longest delay) has passed."""
    from ..net import transport

    t_prof, T1, T2 = profile_arrays(profile)
    nm = dlk.make_netem_params() if netem is None else netem.to_params()
    max_delay = float(max(T1.max(), T2.max()) + nm[dlk.NM_DELAY] + 4 * nm[dlk.NM_JITTER])
    cap = dlk.queue_capacity(1000.0, max_delay + 0.5, float(nm[dlk.NM_DUP_P]))
    log_cap = int((opts.duration_s + max_delay + 5) * 1000 * 1.2)
    dirs = [Direction(name, i, t_prof, T, nm.copy(), seed, cap, log_cap)
            for i, (name, T) in enumerate(zip(DIRS, (T1, T2)))]
    warm_policy(profile, netem, seed)  # the policy kernels, before the first packet
    status = {"role": "link", "state": "ready"}
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    gen = _generation(opts.out_dir) if opts.join else 0

    control = ControlListener()
    start_evt, stop_evt, start_msg = control.start, control.stop, control.start_msg

    keys = transport.Keys.of(site)
    on_arrival = opts.poll_s <= 0.0
    lock = threading.Lock()          # the directions' state: the loop and zenoh's callbacks
    wake = threading.Event()         # an arrival due before the loop's planned wake-up
    clock = {"t0_ns": None, "wake_at": 0.0}
    fifo_threads: set = set()        # zenoh threads the arrival callbacks raised to FIFO
    with transport.open_session(site, "link") as sess:
        pubs = [sess.publisher(keys.m2s_rx, realtime=True), sess.publisher(keys.s2m_rx, realtime=True)]
        aheads = [sess.publisher(keys.m2s_ahead, realtime=True),
                  sess.publisher(keys.s2m_ahead, realtime=True)]
        tx_keys = (keys.m2s_tx, keys.s2m_tx)
        if on_arrival:
            subs = [None, None]
            for d, key, pub, ahead in zip(dirs, tx_keys, pubs, aheads):
                sess.callback_subscriber(key, _arrival_handler(
                    d, pub, ahead, lock, wake, clock,
                    opts.priority if opts.sched_fifo else None, fifo_threads))
        else:
            subs = [sess.ring_subscriber(key, capacity=16384) for key in tx_keys]
        sess.callback_subscriber(keys.control, control)
        tel = sess.publisher(keys.telemetry("link"), realtime=False)
        sess.queryable(keys.status("link"), lambda: json.dumps(status).encode())
        warn = try_sched_fifo(opts.priority) if opts.sched_fifo else "SCHED_FIFO disabled"
        if warn:
            log("link", f"warning: {warn}")
        sys.setswitchinterval(2e-4)
        gc.collect()
        gc.freeze()                   # no GC pauses in the release loop
        gc.disable()
        sess.liveliness_token(keys.alive("link"))
        log("link", f"ready: {profile.name}, netem {netem.describe() if netem else 'none'}")
        if opts.join:
            t_start_wall = _join_instant(opts)
            delay = t_start_wall - time.time()     # negative: the run is going
            t0_ns = time.perf_counter_ns() + int(delay * 1e9)
            t_join = -delay
            log("link", f"joined the run at t = {t_join:.3f} s (generation {gen})")
        else:
            if not start_evt.wait(opts.start_timeout_s):
                raise TimeoutError(f"link: no start signal within {opts.start_timeout_s:g} s")
            delay = float(start_msg.get("t_start_wall", time.time())) - time.time()
            t0_ns = time.perf_counter_ns() + int(max(delay, 0.0) * 1e9)
            t_join = None
        for d in dirs:
            d.writer = ChunkWriter(opts.out_dir, f"link-g{gen:02d}-{d.name}", d.log,
                                   convert=np.copy)
        status["state"] = "running"
        end = opts.duration_s + max_delay + 0.5
        poll_ns = max(int(round(opts.poll_s * 1e9)), 10_000)
        next_tel = 0.0
        next_flush = 0.5
        with lock:
            clock["t0_ns"] = t0_ns    # from here on, the callbacks plan what arrives
        while not stop_evt.is_set():
            now = (time.perf_counter_ns() - t0_ns) * 1e-9
            if now > end:
                break
            wake.clear()              # before planning: a later arrival's set() is not lost
            with lock:
                for d, sub, pub, ahead in zip(dirs, subs, pubs, aheads):
                    if sub is not None:
                        d.poll(sub)
                    d.admit(t0_ns, ahead)    # (on arrival: only what came before the start)
                    d.release(t0_ns, pub)
                if now >= next_flush:
                    next_flush = now + 0.5
                    for d in dirs:
                        d.flush_log()
                if opts.telemetry and now >= next_tel:
                    next_tel = now + TELEMETRY_PERIOD_S
                    snap = _telemetry(now, dirs)
                else:
                    snap = None
                nxt = min(d.next_release() for d in dirs)
                now_ns = time.perf_counter_ns()
                now = (now_ns - t0_ns) * 1e-9
                if on_arrival:        # the loop only releases: wake for the next one
                    nxt_idle = min(now + IDLE_WAKE_S, next_flush,
                                   next_tel if opts.telemetry else next_flush)
                else:                 # arrivals wait for the poll grid
                    nxt_idle = (int((now_ns - t0_ns) // poll_ns) + 1) * poll_ns * 1e-9
                clock["wake_at"] = min(nxt, nxt_idle)
            if snap is not None:
                tel.put(codec.encode_telemetry(snap))
            # Wait for the next release or the next idle instant, whichever comes first.
            # With arrivals handled on arrival (``[link] poll_us = 0``, the default) a copy
            # that is due at once is released by the arrival's callback, and one due before
            # the planned wake-up sets ``wake``. With a poll grid (``poll_us`` > 0, the
            # earlier design) arrivals wait for the grid: 200 us cost the */rx path ~0.1 ms
            # at p50 (BENCHMARKS.md). Only the last spin_s before a release is a busy wait
            # (sleep overshoots by ~60 us here); the rest is a plain wait.
            if nxt - now <= opts.spin_s:
                target_ns = t0_ns + int(nxt * 1e9)
                while time.perf_counter_ns() < target_ns:
                    pass
            else:   # never sleep past (next release - spin_s)
                wake.wait(max(0.0, min(nxt_idle - now, nxt - now - opts.spin_s)))
        with lock:
            clock["t0_ns"] = None     # the callbacks stop planning (late arrivals are dropped)
        status["state"] = "done"
        for d in dirs:
            d.flush_log(final_only=False)
            d.writer.close()
        # results are on disk before the liveliness token goes (conductors merge on it)
        logs = np.concatenate([d.log[:d.n_log] for d in dirs])
        merge_chunks(opts.out_dir, "link", LINK_LOG_DTYPE)   # every generation's log
        # packets due while the run lasts (later ones reach nobody: the sides have stopped)
        sent = logs[np.isfinite(logs["t_sent"]) & (logs["t_due"] <= opts.duration_s)]
        err = (sent["t_sent"] - sent["t_due"]) * 1e3
        summary = {
            "role": "link", "sched_fifo": warn is None, "profile": profile.name,
            "netem": netem.describe() if netem else None,
            "generation": gen, "t_join_s": t_join,
            "counters": {d.name: d.counters() for d in dirs},
            "delay_error_p50_ms": float(np.percentile(err, 50)) if len(err) else None,
            "delay_error_p99_ms": float(np.percentile(err, 99)) if len(err) else None,
            "delay_error_max_ms": float(err.max()) if len(err) else None,
        }
        (opts.out_dir / "link.summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _generation(out_dir: Path) -> int:
    """Generation of a joining link: one more than any link log chunk already there."""
    gens = [int(p.name.split("-")[1][1:]) for p in (Path(out_dir) / "chunks").glob("link-g*-*.npy")]
    return max(gens, default=0) + 1


def _join_instant(opts: LinkOptions) -> float:
    """The run's start instant (wall clock): ``opts.t_start_wall`` or ``<out>/start.json``."""
    if opts.t_start_wall is not None:
        return float(opts.t_start_wall)
    path = Path(opts.out_dir) / "start.json"
    deadline = time.monotonic() + opts.start_timeout_s
    while time.monotonic() < deadline:
        try:
            return float(json.loads(path.read_text())["t_start_wall"])
        except (OSError, ValueError, KeyError):
            time.sleep(0.05)
    raise TimeoutError(f"link --join: no {path} with t_start_wall within {opts.start_timeout_s:g} s")


def codec_width() -> int:
    from ..kernels.layout import PK_WIDTH
    return PK_WIDTH


class _NullPub:
    def put(self, _data) -> None:
        pass


def _telemetry(now: float, dirs) -> dict:
    out = {"v": codec.SCHEMA_VERSION, "role": "link", "t": now}
    for d in dirs:
        c = d.counters()
        out[f"T_{d.name}"] = float(dlk.base_delay_at(d.nm, d.t_prof, d.T_prof, now))
        for k, v in c.items():
            out[f"{d.name}_{k}"] = int(v)
        errs = sorted(d.err_us) or [0.0]      # cheap: this runs between two releases
        out[f"{d.name}_err_p99_us"] = float(errs[min(len(errs) - 1, int(0.99 * len(errs)))])
        out[f"{d.name}_lead_min_ms"] = float(min(d.lead_ms)) if d.lead_ms else 0.0
    return out
