"""Absolute-deadline periodic loop: sleep, then a short spin; lateness and misses counted.

Tick k is due at ``t0 + k * period`` (integer nanoseconds from ``time.perf_counter_ns``),
never at "last wake + period", so the schedule does not drift however late a tick runs.
A late tick runs at once (the simulated plant must still advance by one period per tick,
so ticks are never skipped); a tick that starts more than one period late is a *miss*.
After a stall (SIGSTOP, a VM pause) the missed ticks run back to back until the loop is on
schedule again; :meth:`DeadlineLoop.stats` lists such stalls (``stalls``).
"""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np

STALL_NS = 50_000_000     # a tick this late [ns] belongs to a stall (listed in the stats)


def try_sched_fifo(priority: int = 80) -> str | None:
    """Switch this process to SCHED_FIFO; returns a warning string when not permitted."""
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO not available on this platform; running SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return None
    except (PermissionError, OSError) as err:
        return f"SCHED_FIFO not permitted ({err.strerror or err}); running SCHED_OTHER"


def pin_loop_thread(role_idx: int) -> str | None:
    """Pin the calling (loop) thread to one CPU: the master (0) to the first CPU it may
    use, the slave (1) to the second; its other threads stay free. None when done, else
    why not (fewer than two CPUs, or not permitted)."""
    if not hasattr(os, "sched_setaffinity"):
        return "CPU affinity not available on this platform"
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return f"CPU affinity needs two CPUs, this process may use {len(cpus)}"
    try:
        os.sched_setaffinity(0, {cpus[role_idx % 2]})   # Linux: pid 0 = this thread
        return None
    except OSError as err:
        return f"CPU affinity not permitted ({err.strerror or err})"


class DeadlineLoop:
    """Periodic deadlines with lateness statistics.

    Parameters
    ----------
    period_s : float
        Period [s] (1e-3 for the 1 kHz loops).
    spin_s : float
        Sleep until this long before the deadline, then busy-wait (sleep alone
        overshoots by 50-100 us on a VM).
    n_ticks : int
        Ticks to run; lateness of each is kept in ``lateness_ns`` (preallocated).
    """

    def __init__(self, period_s: float, spin_s: float, n_ticks: int):
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(round(spin_s * 1e9))
        self.lateness_ns = np.zeros(max(n_ticks, 1), dtype=np.int64)
        self.t0_ns = 0
        self.k = 0
        self.misses = 0

    def start(self, t0_ns: int | None = None) -> None:
        self.t0_ns = time.perf_counter_ns() if t0_ns is None else int(t0_ns)
        self.k = 0
        self.misses = 0

    def wait(self) -> int:
        """Block until tick ``k`` is due; returns its lateness [ns] (>= 0)."""
        due = self.t0_ns + self.k * self.period_ns
        now = time.perf_counter_ns()
        if due - now > self.spin_ns:
            time.sleep((due - now - self.spin_ns) * 1e-9)
        now = time.perf_counter_ns()
        while now < due:
            now = time.perf_counter_ns()
        late = now - due
        if late > self.period_ns:
            self.misses += 1
        if self.k < len(self.lateness_ns):
            self.lateness_ns[self.k] = late
        self.k += 1
        return late

    def stats(self) -> dict:
        """Lateness percentiles [us] and misses over the ticks run (:func:`lateness_stats`),
        and the ``stalls``."""
        n = min(self.k, len(self.lateness_ns))
        st = lateness_stats(self.lateness_ns[:n], self.period_ns)
        if n:
            st["stalls"] = stalls(self.lateness_ns[:n], self.period_ns)
        return st


def lateness_stats(lateness_ns: np.ndarray, period_ns: int) -> dict:
    """``ticks``, ``misses`` (ticks started more than one period late), ``miss_frac`` and
    the lateness percentiles [us] of a loop's per-tick lateness [ns]."""
    lat_ns = np.asarray(lateness_ns)
    n = len(lat_ns)
    if n == 0:
        return {"ticks": 0, "misses": 0}
    lat = lat_ns / 1e3
    misses = int((lat_ns > period_ns).sum())
    return {
        "ticks": int(n),
        "misses": misses,
        "miss_frac": float(misses / n),
        "lateness_p50_us": float(np.percentile(lat, 50)),
        "lateness_p99_us": float(np.percentile(lat, 99)),
        "lateness_p999_us": float(np.percentile(lat, 99.9)),
        "lateness_max_us": float(lat.max()),
    }


def stalls(lateness_ns: np.ndarray, period_ns: int, threshold_ns: int = STALL_NS) -> list[dict]:
    """Stalls of a loop: runs of ticks started more than ``threshold_ns`` late.

    Each: ``tick`` (first late tick), ``t_s`` (its due time), ``late_ms`` (the largest
    lateness, ~ the stall's length), ``catchup_ticks`` (ticks run late before the loop was
    back within the threshold)."""
    late = np.asarray(lateness_ns) > threshold_ns
    if not late.any():
        return []
    edges = np.diff(np.concatenate([[0], late.astype(np.int8), [0]]))
    starts, ends = np.where(edges == 1)[0], np.where(edges == -1)[0]
    return [{"tick": int(a), "t_s": a * period_ns * 1e-9,
             "late_ms": float(lateness_ns[a:b].max() / 1e6), "catchup_ticks": int(b - a)}
            for a, b in zip(starts[:100], ends[:100])]


def log(role: str, msg: str) -> None:
    """One line on stderr (the 1 kHz loop never calls this)."""
    sys.stderr.write(f"[{role}] {msg}\n")
    sys.stderr.flush()


class ControlListener:
    """The launcher's start/stop messages for one role (called on zenoh's callback thread).

    ``start`` is set by ``{"cmd": "start", "t_start_wall": ...}`` (kept in ``start_msg``),
    ``stop`` by ``{"cmd": "stop"}``; anything undecodable is ignored.
    """

    def __init__(self) -> None:
        self.start = threading.Event()
        self.stop = threading.Event()
        self.start_msg: dict = {}

    def __call__(self, data: bytes, _key: str) -> None:
        from ..net import codec
        try:
            msg = codec.decode_control(data)
        except codec.DecodeError:
            return
        if msg.get("cmd") == "start":
            self.start_msg.update(msg)
            self.start.set()
        elif msg.get("cmd") == "stop":
            self.stop.set()
