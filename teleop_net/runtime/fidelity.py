"""Was a real-time run faithful? The verdict a run's summary carries, and the bare-loop
calibration it is judged beside.

A run is *faithful* when, for each side (master, slave):

* its 1 kHz loop missed at most ``max_miss_frac`` of its deadlines (a tick started more
  than one period late) and its tick lateness p99 is at most ``max_lateness_p99_ms``;
* its hold never overflowed (delays longer than the hold's room, 12 s);
* the delay its controller saw is the planned one: the consuming tick minus the sample's
  due instant has p99 at most ``max_delay_error_p99_ms`` (one control period by default:
  on time it is in [0, 1) tick), and at most ``max_late_frac`` of its samples reached it
  after they were due.

The tolerances are the site's ``[realtime]`` table (:class:`teleop_net.config.RealtimeConf`,
defaults stated there). A run beyond any of them has ``ok`` false and one line saying why
(``fidelity.reason``); ``teleop-net run`` exits 3. The calibration is a bare
:class:`~teleop_net.runtime.rtloop.DeadlineLoop` (no kernel, no transport) run for 1 s just before
the roles start, with the roles' scheduling: it tells a machine that cannot hold 1 kHz
apart from a run that disturbed itself.

A 1 s calibration sees few of the VM's stalls (this 2-vCPU VM pauses everything for 1-15
ms a few times in 10 s; a bare loop alone misses 0.2-1.2 % of its deadlines over 10 s,
from run to run). So a one-host run also runs the *canary* (``[realtime] canary``, on by
default): the same bare loop, in its own process with the roles' scheduling, for the
whole run, on the roles' tick grid (it starts at the run's common start instant). Each
side's misses are then split into those the canary shared, the machine's (:func:`shared_misses`),
and the side's own; the verdict names the machine when the canary was beyond the
tolerances too.

The canary is one loop per CPU (up to :data:`MAX_CANARIES`), each pinned to its CPU, and
their figures are taken together (per tick, the latest of them): a VM stall often takes
one vCPU only, and the sides' sleep timers may sit on it while a single canary's sat on the
other (traced on this 2-vCPU VM: both sides woke 5.7 ms late together, with no event at
all on CPU 1 meanwhile, while an unpinned canary woke on time every tick on CPU 0;
BENCHMARKS.md, session 8).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

SIDES = ("master", "slave")


def calibrate(seconds: float = 1.0, spin_s: float = 200e-6, sched_fifo: bool = True,
              priority: int = 80, start_wall: float | None = None,
              lateness_out: str | None = None, cpu: int | None = None) -> dict:
    """Run a bare 1 kHz deadline loop for ``seconds`` in this process; its stats.

    ``start_wall``: tick 0 is due at this wall-clock instant (the run's common start, as
    the roles compute it), else now. ``lateness_out``: save each tick's lateness [ns]
    there (``.npy``, as the roles' ``<role>.lateness_ns.npy``). ``cpu``: pin the loop to
    this CPU first (``cpu`` in the stats: the CPU it was pinned to, null when not)."""
    import time

    import numpy as np

    from .rtloop import DeadlineLoop, try_sched_fifo
    pinned = None
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {int(cpu)})
            pinned = int(cpu)
        except (OSError, ValueError):
            pinned = None
    warn = try_sched_fifo(priority) if sched_fifo else "SCHED_FIFO disabled"
    n = int(round(seconds * 1000))
    loop = DeadlineLoop(1e-3, spin_s, n)
    t0_ns = None
    if start_wall is not None:
        t0_ns = time.perf_counter_ns() + int(max(start_wall - time.time(), 0.0) * 1e9)
    loop.start(t0_ns)
    for _ in range(n):
        loop.wait()
    st = loop.stats()
    st.pop("stalls", None)
    st["sched_fifo"] = warn is None
    st["cpu"] = pinned
    if lateness_out:
        np.save(lateness_out, loop.lateness_ns[:loop.k])
    return st


def calibrate_subprocess(seconds: float, spin_s: float, sched_fifo: bool, priority: int,
                         timeout_s: float = 60.0) -> dict | None:
    """:func:`calibrate` in a child process (its scheduling class stays there); None if
    it could not run."""
    args = _calibrate_args(seconds, spin_s, sched_fifo, priority)
    try:
        r = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s,
                           env=dict(os.environ))
        return json.loads(r.stdout) if r.returncode == 0 else None
    except (subprocess.TimeoutExpired, ValueError, OSError):
        return None


CANARY_JSON = "canary.json"                 # one unpinned canary (runs before session 8)
CANARY_LATENESS = "canary.lateness_ns.npy"
MAX_CANARIES = 4                            # one canary per CPU, on at most this many CPUs


def canary_cpus() -> list:
    """The CPUs to put a canary on: those this process may use, at most
    :data:`MAX_CANARIES`; ``[None]`` (one unpinned canary) where affinity is unknown."""
    try:
        return sorted(os.sched_getaffinity(0))[:MAX_CANARIES]
    except (AttributeError, OSError):
        return [None]


def canary_files(cpu) -> tuple[str, str]:
    """``(json, lateness .npy)`` file names of the canary on ``cpu`` (None: unpinned)."""
    if cpu is None:
        return CANARY_JSON, CANARY_LATENESS
    return f"canary.cpu{cpu}.json", f"canary.cpu{cpu}.lateness_ns.npy"


def canary_cmd(run_dir, seconds: float, spin_s: float, sched_fifo: bool,
               priority: int, cpu: int | None = None) -> list[str]:
    """The command line of the canary on ``cpu``: ``teleop-net calibrate`` waiting for the
    run's ``start.json`` (its common start instant), then ``seconds`` of bare loop pinned
    to ``cpu``; its JSON on stdout (to ``canary_files(cpu)[0]``), its lateness in
    ``run_dir/canary_files(cpu)[1]``."""
    from pathlib import Path
    d = Path(run_dir)
    return _calibrate_args(seconds, spin_s, sched_fifo, priority) + [
        "--start-file", str(d / "start.json"),
        "--lateness-out", str(d / canary_files(cpu)[1])] + (
        [] if cpu is None else ["--cpu", str(cpu)])


def _calibrate_args(seconds: float, spin_s: float, sched_fifo: bool, priority: int) -> list:
    """``teleop-net calibrate --json`` with the roles' scheduling, as a child's argv."""
    return ([sys.executable, "-m", "teleop_net.cli", "calibrate", "--seconds", f"{seconds:g}",
             "--spin-us", str(int(round(spin_s * 1e6))), "--priority", str(priority), "--json"]
            + ([] if sched_fifo else ["--no-fifo"]))


def shared_misses(lateness_ns, canary_ns, period_ns: int = 1_000_000,
                  lookback: int = 100) -> tuple[int, int]:
    """``(shared, own)``: a side's misses split by whether the canary was stalled then.

    Canary tick j started ``L_j`` late: nothing at the roles' priority could run on this
    machine from its due instant ``j * period`` for about ``L_j``. A side's miss at tick
    k is *shared* (the machine's) when such a stall (``L_j`` over half a period, ``j`` up
    to ``lookback`` ticks before k and at most one after) lasted until at least one period
    before k was due: ``L_j >= (k - j - 1) * period``; the catch-up ticks after a stall
    count with it. The rest are the side's *own*. Ticks the canary did not run are own."""
    import numpy as np
    lat = np.asarray(lateness_ns)
    can = np.asarray(canary_ns)
    miss = np.flatnonzero(lat > period_ns)
    shared = 0
    for k in miss:
        lo, hi = max(0, k - lookback), min(len(can), k + 2)
        if hi <= lo:
            continue
        j = np.arange(lo, hi)
        L = can[lo:hi]
        if np.any((L > period_ns // 2) & (L >= (k - j - 1) * period_ns)):
            shared += 1
    return int(shared), int(len(miss) - shared)


def combined_lateness(lateness: list, period_ns: int = 1_000_000) -> tuple:
    """The canaries taken together: per tick the latest of them (over the ticks they all
    ran), and its :func:`~teleop_net.runtime.rtloop.lateness_stats`."""
    import numpy as np

    from .rtloop import lateness_stats
    n = min(len(x) for x in lateness)
    can = np.max(np.stack([np.asarray(x[:n], dtype=np.int64) for x in lateness]), axis=0)
    return can, lateness_stats(can, period_ns)


def canary_figures(run_dir) -> dict | None:
    """The canaries' figures from ``run_dir``, taken together (:func:`combined_lateness`;
    each one's in ``per_cpu``), and, per side, its misses split into ``misses_shared`` /
    ``misses_own`` (:func:`shared_misses` against them together); None without a canary."""
    from pathlib import Path

    import numpy as np
    d = Path(run_dir)
    found = []
    for js in sorted(d.glob("canary.cpu*.json")) + [d / CANARY_JSON]:
        try:
            st = json.loads(js.read_text())
            lat = np.load(d / (js.name[:-len(".json")] + ".lateness_ns.npy"))
        except (OSError, ValueError):
            continue
        found.append((st, lat))
    if not found:
        return None
    can, st = combined_lateness([lat for _, lat in found])
    st["sched_fifo"] = all(bool(s.get("sched_fifo")) for s, _ in found)
    st["per_cpu"] = [{k: s.get(k) for k in ("cpu", "ticks", "misses", "miss_frac",
                                            "lateness_p99_us", "sched_fifo")}
                     for s, _ in found]
    split = {}
    for side in SIDES:
        try:
            lat = np.load(d / f"{side}.lateness_ns.npy")
        except (OSError, ValueError):
            continue
        sh, own = shared_misses(lat, can)
        split[side] = {"misses_shared": sh, "misses_own": own,
                       "own_miss_frac": own / len(lat) if len(lat) else None}
    return {**st, "sides": split}


def _side_figures(rs: dict) -> dict:
    consumed = rs.get("rx_consumed") or 0
    return {
        "misses": rs.get("misses"), "miss_frac": rs.get("miss_frac"),
        "lateness_p99_ms": (rs["lateness_p99_us"] / 1e3) if rs.get("lateness_p99_us") is not None else None,
        "rx_late": rs.get("rx_late"),
        "rx_late_frac": (rs.get("rx_late", 0) / consumed) if consumed else None,
        "rx_late_max_ms": rs.get("rx_late_max_ms"),
        "rx_delay_error_p99_ms": rs.get("rx_delay_error_p99_ms"),
    }


def _beyond(st: dict | None, tol) -> bool:
    """Was a bare loop's ``st`` (calibration or canary) itself beyond the loop tolerances?"""
    return bool(st) and (st.get("miss_frac", 0) > tol.max_miss_frac
                         or st.get("lateness_p99_us", 0) / 1e3 > tol.max_lateness_p99_ms)


def verdict(roles: dict, tol, calibration: dict | None = None,
            canary: dict | None = None) -> dict:
    """The fidelity verdict of a run from its roles' summaries and the site's tolerances
    (:class:`~teleop_net.config.RealtimeConf`); ``canary``: :func:`canary_figures`."""
    reasons = []
    figures = {}
    split = (canary or {}).get("sides", {})
    for side in SIDES:
        rs = (roles or {}).get(side)
        if not rs:
            reasons.append(f"{side}: no summary")
            continue
        f = figures[side] = _side_figures(rs)
        if side in split:
            f.update(split[side])
            if canary.get("miss_frac") is not None and f["miss_frac"] is not None:
                f["miss_ratio_vs_canary"] = (f["miss_frac"] / canary["miss_frac"]
                                             if canary["miss_frac"] > 0 else None)
        loop_reasons = []
        if f["miss_frac"] is not None and f["miss_frac"] > tol.max_miss_frac:
            loop_reasons.append(f"{side} missed {100 * f['miss_frac']:.1f} % of its deadlines "
                                f"(tolerance {100 * tol.max_miss_frac:g} %)")
        if f["lateness_p99_ms"] is not None and f["lateness_p99_ms"] > tol.max_lateness_p99_ms:
            loop_reasons.append(f"{side} tick lateness p99 {f['lateness_p99_ms']:.1f} ms "
                                f"(tolerance {tol.max_lateness_p99_ms:g} ms)")
        if loop_reasons and side in split:
            who = ("the machine stalled" if _beyond(canary, tol)
                   else "this side disturbed itself")
            loop_reasons[-1] += (f" [{f['misses_shared']} of its misses shared with the bare "
                                 f"loops beside the run (one per CPU), which missed "
                                 f"{100 * canary['miss_frac']:.1f} %: {who}]")
        reasons.extend(loop_reasons)
        if (f["rx_delay_error_p99_ms"] is not None   # (1e-9 ms: the tick's float round-off)
                and f["rx_delay_error_p99_ms"] > tol.max_delay_error_p99_ms + 1e-9):
            reasons.append(f"{side} saw delays off by {f['rx_delay_error_p99_ms']:.2f} ms p99 "
                           f"(tolerance {tol.max_delay_error_p99_ms:g} ms)")
        if rs.get("rx_hold_overflow"):
            from .node import HOLD_S
            reasons.append(f"{side} dropped {rs['rx_hold_overflow']} samples: its hold was "
                           f"full (delays beyond {HOLD_S:g} s)")
        if f["rx_late_frac"] is not None and f["rx_late_frac"] > tol.max_late_frac:
            reasons.append(f"{side} got {f['rx_late']} samples after they were due "
                           f"({100 * f['rx_late_frac']:.2f} %, up to {f['rx_late_max_ms']:.1f} ms; "
                           f"tolerance {100 * tol.max_late_frac:g} %)")
    link = (roles or {}).get("link") or {}
    if link:
        figures["link"] = {
            "forwarded_late": sum(int(c.get("forwarded_late", 0))
                                  for c in link.get("counters", {}).values()),
            "observer_delay_error_p99_ms": link.get("delay_error_p99_ms"),
        }
    out = {
        "faithful": not reasons,
        "reason": ("not faithful: " + "; ".join(reasons)) if reasons else "",
        "roles": figures,
        "tolerances": {k: getattr(tol, k) for k in (
            "max_miss_frac", "max_lateness_p99_ms", "max_delay_error_p99_ms", "max_late_frac")},
        "calibration": calibration,
        "canary": ({k: v for k, v in canary.items() if k != "sides"} if canary else None),
    }
    if calibration and reasons:
        c = calibration
        if _beyond(c, tol):
            out["reason"] += (f" (the bare loop alone: {100 * c['miss_frac']:.1f} % misses, "
                              f"p99 {c['lateness_p99_us'] / 1e3:.1f} ms: this machine cannot "
                              "hold 1 kHz now)")
    return out
