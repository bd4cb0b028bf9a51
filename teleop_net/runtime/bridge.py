"""The bridge: a netem for Zenoh key expressions (``teleop-net link --bridge 'SRC=>DST'``).

Each *rule* subscribes to any zenoh traffic on the key expression ``SRC`` and republishes
every sample under ``DST`` (a key prefix without wildcards) through the link's delivery
policy (:mod:`teleop_net.kernels.delayline`, the same kernel and the same netem semantics
as the teleoperation link): profile replay, fifo or reorder, loss, duplicate, corrupt,
rate, limit. Each rule has its own profile, netem spec, random stream and delay line.

* The key suffix after ``SRC``'s non-wildcard prefix is kept: ``demo/**=>delayed/`` maps
  ``demo/a/b`` to ``delayed/a/b`` (:func:`map_key`); a ``SRC`` without wildcards maps to
  ``DST`` itself.
* Payloads are opaque bytes, kept in a table beside the delay line (as the link's
  ``Direction.table``); the encoding and the attachment are republished unchanged.
  ``corrupt`` flips one bit of the payload (:func:`teleop_net.net.codec.corrupt_bytes`).
* Third-party traffic carries no send stamp the bridge could trust, so each sample is
  planned at its **arrival instant at the bridge** (its monotonic clock, seconds since the
  bridge started): the delay added is ``T(arrival)`` plus netem's; the delay a receiver
  sees also holds the two transport legs (publisher -> bridge -> subscriber, ~0.1-0.5 ms
  on loopback) and the bridge loop's lateness. The profile's ``T1`` column is replayed
  from the bridge's start (its end value beyond its end).
* Loops are refused: a rule whose ``DST/**`` intersects any rule's ``SRC`` would see its
  own output again (a zenoh session receives its own puts).

Samples the bridge's subscriber could not take in time are dropped by zenoh's ring
channel (capacity :data:`RING_CAPACITY`); the delay line itself drops beyond its capacity
or the netem ``limit`` (``overflow``). Counters per rule: see docs/metrics.md.
"""

from __future__ import annotations

import collections
import signal
import threading
import time
from dataclasses import dataclass

from ..net.keys import literal_prefix, map_key

RING_CAPACITY = 65536       # samples waiting in a rule's zenoh subscriber
RATE_HZ_SIZING = 20000.0    # the delay line is sized for this many samples/s per rule
POLL_S = 200e-6             # longest wait between polls of the subscribers [s]



@dataclass(frozen=True)
class BridgeRule:
    """One ``SRC=>DST`` rule: ``profile`` (spec, None: the link's) and ``netem`` (spec)."""

    src: str
    dst: str
    profile: str | None = None
    netem: str | None = None

    @property
    def label(self) -> str:
        return f"{self.src}=>{self.dst}/"


# ---- the runtime ---------------------------------------------------------------------------

class BridgeLine:
    """One rule at run time: the delivery policy plus a table of (key, bytes, enc, att)."""

    def __init__(self, rule: BridgeRule, idx: int, profile, netem, seed: int):
        import numpy as np
        from ..kernels import delayline as dlk
        from ..model.profiles import profile_arrays
        self.rule, self.idx = rule, idx
        self.profile, self.netem = profile, netem
        self.prefix = literal_prefix(rule.src)
        t_prof, T1, _T2 = profile_arrays(profile)
        self.t_prof, self.T_prof = t_prof, T1
        self.nm = dlk.make_netem_params() if netem is None else netem.to_params()
        nm = self.nm
        self.max_delay = float(T1.max() + nm[dlk.NM_DELAY] + 4 * nm[dlk.NM_JITTER])
        cap = dlk.queue_capacity(RATE_HZ_SIZING, self.max_delay + 0.5, float(nm[dlk.NM_DUP_P]))
        self.dl = dlk.make_delay_line(cap, 1)
        self.rng = dlk.make_rng(seed, idx)
        self.plan = dlk.make_plan_state()
        self.cursor = np.zeros(1, dtype=np.int64)
        self.row = np.zeros(1)
        self.table: dict[int, list] = {}
        self.next_id = 0
        self.out_seq = np.zeros(256, dtype=np.int64)
        self.out_pay = np.zeros((256, 1))
        self.out_rel = np.zeros(256)
        self.out_flags = np.zeros(256, dtype=np.int64)
        self.received = 0
        self.bytes_in = 0
        self.bytes_out = 0
        self.err_us: collections.deque = collections.deque(maxlen=100000)  # publish - due
        self._dlk = dlk

    def admit(self, t_arr: float, samples) -> None:
        """Plan every sample that arrived at ``t_arr`` (bridge time, s)."""
        dlk, dl = self._dlk, self.dl
        base = dlk.base_delay_at_cursor(self.nm, self.t_prof, self.T_prof, t_arr, self.cursor)
        for key, data, enc, att in samples:
            self.received += 1
            self.bytes_in += len(data)
            k = self.next_id
            self.next_id += 1
            self.row[0] = k
            dups = dl.counters[dlk.DL_DUPLICATED]
            n = dlk.delay_line_push(dl, t_arr, k, self.row, base, float(len(data)),
                                    self.nm, self.rng, self.plan)
            if n:
                corrupted = None
                if self.nm[dlk.NM_CORRUPT_P] > 0.0:
                    for i in range(dlk.planned_rows(dl, dups)):
                        f = int(dl.plan[i, dlk.PL_FLAGS])
                        if f & dlk.FLAG_CORRUPT and not f & (dlk.FLAG_LOST | dlk.FLAG_OVERFLOW):
                            from ..net.codec import corrupt_bytes
                            corrupted = corrupt_bytes(data, int(dlk.rng_below(self.rng, 1 << 30)))
                            break
                self.table[k] = [map_key(key, self.prefix, self.rule.dst), data, enc, att, n,
                                 corrupted]

    def release(self, now: float, put, clock) -> int:
        """Publish every copy due by ``now``; ``clock()`` gives bridge time after each put."""
        dlk = self._dlk
        n = dlk.delay_line_pop(self.dl, now, self.out_seq, self.out_pay, self.out_rel,
                               len(self.out_seq), self.out_flags)
        for i in range(n):
            k = int(self.out_pay[i, 0])
            e = self.table[k]
            data = e[1]
            if self.out_flags[i] & dlk.FLAG_CORRUPT:
                if e[5] is None:
                    from ..net.codec import corrupt_bytes
                    e[5] = corrupt_bytes(data, int(dlk.rng_below(self.rng, 1 << 30)))
                data = e[5]
            put(e[0], data, e[2], e[3])
            self.bytes_out += len(data)
            self.err_us.append((clock() - self.out_rel[i]) * 1e6)
            e[4] -= 1
            if e[4] == 0:
                del self.table[k]
        return n

    def next_release(self) -> float:
        return self._dlk.delay_line_next_release(self.dl)

    def counters(self) -> dict:
        c = {"received": self.received}
        c.update(self._dlk.counters_dict(self.dl))
        c["in_flight"] = len(self.table)
        c["bytes_in"], c["bytes_out"] = self.bytes_in, self.bytes_out
        return c

    def summary(self) -> dict:
        import numpy as np
        err = np.asarray(self.err_us) * 1e-3
        return {
            "src": self.rule.src, "dst": self.rule.dst + "/", "profile": self.profile.name,
            "netem": self.netem.describe() if self.netem else None,
            "counters": self.counters(),
            "release_error_p50_ms": float(np.percentile(err, 50)) if len(err) else None,
            "release_error_p99_ms": float(np.percentile(err, 99)) if len(err) else None,
            "release_error_max_ms": float(err.max()) if len(err) else None,
        }


def run_bridge(site, rules: list[tuple[BridgeRule, object, object]], seed: int,
               duration_s: float | None = None, stop: threading.Event | None = None,
               ready=None, sched_fifo: bool = False, priority: int = 85) -> dict:
    """Run the rules (``(rule, Profile, NetemSpec | None)``) until ``duration_s`` (None:
    until SIGINT/SIGTERM or ``stop``), then release what is still in flight (its delays
    are kept) and return the summary."""
    from ..net import transport
    from .link import warm_policy
    from .rtloop import log

    lines = [BridgeLine(r, i, p, n, seed) for i, (r, p, n) in enumerate(rules)]
    for r, p, n in rules:
        warm_policy(p, n, seed)     # the policy kernels, before the first sample
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    with transport.open_session(site, "link") as sess:
        subs = [sess.sample_subscriber(ln.rule.src, RING_CAPACITY) for ln in lines]
        put = sess.put_sample
        if sched_fifo:   # this (the release loop's) thread only, after zenoh's threads exist
            from .rtloop import try_sched_fifo
            warn = try_sched_fifo(priority)
            if warn:
                log("bridge", f"warning: {warn}")
        t0 = time.perf_counter_ns()
        t_start_wall = time.time()          # the bridge's time 0 on the wall clock

        def clock() -> float:
            return (time.perf_counter_ns() - t0) * 1e-9

        for ln in lines:
            log("bridge", f"ready: {ln.rule.src} => {ln.rule.dst}/, profile {ln.profile.name}, "
                          f"netem {ln.netem.describe() if ln.netem else 'none'}")
        if ready is not None:
            ready()
        draining_until = None
        while True:
            now = clock()
            if draining_until is None and (stop.is_set() or (duration_s is not None and now >= duration_s)):
                draining_until = now + max(ln.max_delay for ln in lines) + 0.5
            if draining_until is not None and (now >= draining_until or not any(ln.table for ln in lines)):
                break
            if draining_until is None:
                for ln, sub in zip(lines, subs):
                    got = sub.drain(4096)
                    if got:
                        ln.admit(clock(), got)
            for ln in lines:     # everything due (pop returns at most 256 at a time)
                while ln.release(clock(), put, clock) == len(ln.out_seq):
                    pass
            nxt = min(ln.next_release() for ln in lines)
            now = clock()
            if nxt > now:
                time.sleep(min(POLL_S, nxt - now))
    summary = {"role": "bridge", "seed": seed, "time_base": "arrival at the bridge",
               "t_start_wall": t_start_wall,
               "rules": [ln.summary() for ln in lines]}
    return summary
