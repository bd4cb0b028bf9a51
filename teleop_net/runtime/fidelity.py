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
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

SIDES = ("master", "slave")


def calibrate(seconds: float = 1.0, spin_s: float = 200e-6, sched_fifo: bool = True,
              priority: int = 80) -> dict:
    """Run a bare 1 kHz deadline loop for ``seconds`` in this process; its stats."""
    from .rtloop import DeadlineLoop, try_sched_fifo
    warn = try_sched_fifo(priority) if sched_fifo else "SCHED_FIFO disabled"
    n = int(round(seconds * 1000))
    loop = DeadlineLoop(1e-3, spin_s, n)
    loop.start()
    for _ in range(n):
        loop.wait()
    st = loop.stats()
    st.pop("stalls", None)
    st["sched_fifo"] = warn is None
    return st


def calibrate_subprocess(seconds: float, spin_s: float, sched_fifo: bool, priority: int,
                         timeout_s: float = 60.0) -> dict | None:
    """:func:`calibrate` in a child process (its scheduling class stays there); None if
    it could not run."""
    args = [sys.executable, "-m", "teleop_net.cli", "calibrate", "--seconds", str(seconds),
            "--spin-us", str(int(round(spin_s * 1e6))), "--priority", str(priority), "--json"]
    if not sched_fifo:
        args.append("--no-fifo")
    try:
        r = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s,
                           env=dict(os.environ))
        return json.loads(r.stdout) if r.returncode == 0 else None
    except (subprocess.TimeoutExpired, ValueError, OSError):
        return None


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


def verdict(roles: dict, tol, calibration: dict | None = None) -> dict:
    """The fidelity verdict of a run from its roles' summaries and the site's tolerances
    (:class:`~teleop_net.config.RealtimeConf`)."""
    reasons = []
    figures = {}
    for side in SIDES:
        rs = (roles or {}).get(side)
        if not rs:
            reasons.append(f"{side}: no summary")
            continue
        f = figures[side] = _side_figures(rs)
        if f["miss_frac"] is not None and f["miss_frac"] > tol.max_miss_frac:
            reasons.append(f"{side} missed {100 * f['miss_frac']:.1f} % of its deadlines "
                           f"(tolerance {100 * tol.max_miss_frac:g} %)")
        if f["lateness_p99_ms"] is not None and f["lateness_p99_ms"] > tol.max_lateness_p99_ms:
            reasons.append(f"{side} tick lateness p99 {f['lateness_p99_ms']:.1f} ms "
                           f"(tolerance {tol.max_lateness_p99_ms:g} ms)")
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
    }
    if calibration and reasons:
        c = calibration
        if c.get("miss_frac", 0) > tol.max_miss_frac or \
                c.get("lateness_p99_us", 0) / 1e3 > tol.max_lateness_p99_ms:
            out["reason"] += (f" (the bare loop alone: {100 * c['miss_frac']:.1f} % misses, "
                              f"p99 {c['lateness_p99_us'] / 1e3:.1f} ms: this machine cannot "
                              "hold 1 kHz now)")
    return out
