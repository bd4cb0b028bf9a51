"""``teleop-net probe``: capture a path's one-way delays into a delay profile.

Two ends exchange stamped probe packets (:func:`teleop_net.net.codec.encode_probe`) at a stated
rate (``--rate``, default 1000 Hz, the control rate) in each direction for ``--duration``
seconds:

* the **master end** (this command) stands where the master's traffic enters the path;
* the **slave end** (``teleop-net probe --site F --respond``) where the slave is. On a site
  whose slave endpoints are all loopback (one host) the command starts the slave end itself
  as a child process; otherwise it waits (``--timeout``) for one started on the slave's host.

The path (``--via``):

* ``direct`` (default): the raw zenoh path between the two hosts. The master end opens its
  session with the site's ``link`` role endpoints (the hub the slave connects to, which runs
  on the master's host in ``sites/two_host_*``); packets go on ``P/probe/m2s`` and
  ``P/probe/s2m``.
* ``link``: through a running ``teleop-net link`` of the site (the master end is the site's
  master, the slave end its slave): packets are sample packets on ``P/m2s/tx`` / ``P/s2m/tx``,
  planned by the link from their send stamps, and received on ``P/m2s/rx`` / ``P/s2m/rx``,
  the copies the link publishes when due (the delayed traffic any observer sees). The
  probe sends the link its start message (the run's t = 0 is the probe's t = 0), so the
  captured profile is on the link's time axis, and its stop message at the end. Use a run
  id no run is using.

Every packet stamps its send instant on its sender's clock and echoes the newest packet
received from the other end (seq, its send stamp t1, its arrival t2), so each packet the
master end receives (sent at t3, arriving at t4) closes a round trip (NTP symmetric mode).

**Clock offset** (slave end's clock minus the master end's), the NTP estimator: per round
trip ``theta = ((t2 - t1) + (t3 - t4)) / 2`` and ``delta = (t4 - t1) - (t3 - t2)`` (the
round trip without the slave end's hold); in each window of ``--window`` seconds (1 s) the
round trip of least ``delta`` is kept (min-RTT filter: the one least disturbed by queueing),
and ``theta(t)`` is interpolated linearly between the windows (so a slow drift is followed).
Its assumption: the *minimum* one-way delays of the two directions are equal. A path whose
directions differ (an asymmetric route, or our link replaying T1 != T2) biases it by half the
difference: ``theta = true offset + (d_m2s - d_s2m) / 2``.

``--offset`` chooses what the one-way delays use: ``ntp`` the estimate (needed when the
hosts' clocks are not synchronised; the one-way *sum* is exact, the *split* carries the
bias above), ``zero`` none (the stamps are on one clock: one host, or hosts synchronised by
PTP/chrony far better than the path's asymmetry), ``auto`` (default) ``zero`` when this
command started the slave end itself (same host, same clock), else ``ntp``. The estimate
is reported either way (``offset_ntp_ms``), so on one host it shows the path's asymmetry.

One-way delays: ``m2s = t2 - t1 - theta``, ``s2m = t4 - t3 + theta``, each at its send
instant on the master end's clock (t1, or t3 - theta). The **profile** (``-o out.csv``, the
shipped format ``t_s,T1_s,T2_s``, :mod:`teleop_net.model.profiles`) is the median delay of each
direction per bin of ``--resolution`` seconds (10 ms) of send time, at the bin's centre; a
bin without samples in a direction (losses) is interpolated from its neighbours. The raw
samples go to ``out.raw.csv`` (``--raw``): ``dir,seq,t_send_s,t_recv_s,offset_s,delay_s``
with the stamps on their own clocks. What was captured includes everything on the path
(transport legs, stacks, the receiving process's wake-up): replaying it through the link
adds the local transport again (~0.5 ms on loopback).
"""

from __future__ import annotations

import ipaddress
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..kernels.layout import ROLE_MASTER, ROLE_SLAVE
from ..model.profiles import make_profile, write_profile
from ..net import codec, transport
from ..net.keys import Keys
from .rtloop import log, try_sched_fifo

START_LEAD_S = 0.3          # the start message names an instant this far ahead
FIRST_PACKET_S = 3.0        # after the start, the slave end's first packet must arrive by then
MAX_DRAIN_S = 30.0          # longest wait for packets in flight after the last send [s]
CHILD_START_S = 60.0        # a spawned slave end: Python, zenoh, imports on a loaded machine
RESULT_TIMEOUT_S = 10.0
VIAS = ("direct", "link")
OFFSETS = ("auto", "zero", "ntp")



@dataclass(frozen=True)
class ProbeOptions:
    """A capture, as the master end runs it (validated by :mod:`teleop_net.cli.probe`)."""

    duration_s: float = 10.0
    rate_hz: float = 1000.0
    resolution_s: float = 0.01
    window_s: float = 1.0
    via: str = "direct"
    offset: str = "auto"
    timeout_s: float = 10.0
    spawn: bool = True              # start the slave end here when the site is one host
    sched_fifo: bool = True
    out: Path | None = None
    raw: Path | None = None


def raw_path_for(out: Path) -> Path:
    """``out.csv`` -> ``out.raw.csv`` (the raw samples beside the profile)."""
    return out.with_name((out.name[:-4] if out.name.endswith(".csv") else out.name) + ".raw.csv")


def _loopback(ep: str) -> bool:
    host = ep.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def one_host(site) -> bool:
    """True when the slave's endpoints (listen and connect) are all loopback."""
    _mode, listen, connect = site.role("slave")
    eps = list(listen) + list(connect)
    return bool(eps) and all(_loopback(e) for e in eps)


def _priority(site) -> int:
    """SCHED_FIFO priority of a probe end: the link's (``[realtime] link_priority``),
    since the arrival stamp is part of what is measured."""
    return site.realtime.link_fifo_priority()


# ---- one end's clock and arrivals -------------------------------------------------------

class _Clock:
    """Seconds since the capture's start instant ``t_start_wall`` (wall clock), read from
    ``perf_counter_ns`` (monotonic, ns) anchored once, as the link's run clock is."""

    def __init__(self, t_start_wall: float):
        self.t0_ns = time.perf_counter_ns() + int((t_start_wall - time.time()) * 1e9)

    def now(self) -> float:
        return (time.perf_counter_ns() - self.t0_ns) * 1e-9


class _Arrivals:
    """Probe packets received by one end, stamped on arrival (zenoh's callback thread),
    into a table allocated at the start (:meth:`start`; arrivals beyond it are counted in
    ``overflow``).

    Rows: (seq, t_send, t_recv, echo_seq, echo_t1, echo_t2); ``last``: the echo this end
    puts into its next packet (seq, t_send, t_recv of the newest arrival)."""

    def __init__(self, expect_role: int):
        self.expect_role = expect_role
        self.clock: _Clock | None = None
        self.table = np.zeros((0, 6))
        self.n = 0
        self.last = (-1, 0.0, 0.0)
        self.bad = 0
        self.overflow = 0
        self.lock = threading.Lock()

    def start(self, clock: _Clock, expected: int) -> None:
        """Take arrivals from now on, on ``clock``; room for ``expected`` packets plus
        duplicates (netem ``duplicate``) and slack."""
        self.table = np.zeros((int(expected * 1.25) + 1024, 6))
        self.clock = clock

    def __call__(self, data: bytes, _key: str) -> None:
        clock = self.clock
        if clock is None:
            return
        t = clock.now()
        try:
            role, seq, ts, eseq, e1, e2 = codec.decode_probe(data)
        except codec.DecodeError:
            self.bad += 1
            return
        if role != self.expect_role:
            self.bad += 1
            return
        with self.lock:
            if self.n < len(self.table):
                self.table[self.n] = (seq, ts, t, eseq, e1, e2)
                self.n += 1
            else:
                self.overflow += 1
            if seq >= self.last[0]:
                self.last = (seq, ts, t)

    def array(self) -> np.ndarray:
        with self.lock:
            return self.table[:self.n].copy()


class _Sender:
    """Sends probe packets at ``rate_hz`` over ``[0, duration_s)`` on absolute deadlines,
    each with the newest echo of ``arrivals``, and keeps how late each send was (its own
    host's scheduling, which the arrival stamps of this process share)."""

    def __init__(self, pub, clock: _Clock, arrivals: _Arrivals, role: int, rate_hz: float,
                 duration_s: float):
        self.pub, self.clock, self.arrivals, self.role = pub, clock, arrivals, role
        self.period = 1.0 / rate_hz
        self.n = int(round(duration_s * rate_hz))
        self.late = np.zeros(self.n)
        self.sent = 0

    def run(self, until: int | None = None, stop: threading.Event | None = None) -> None:
        """Send packets ``sent .. until`` (all by default); ``stop`` ends early."""
        clock, period, enc = self.clock, self.period, codec.encode_probe
        for k in range(self.sent, self.n if until is None else min(until, self.n)):
            wait = k * period - clock.now()
            if wait > 0:
                time.sleep(wait)
            if stop is not None and stop.is_set():
                return
            echo = self.arrivals.last
            t = clock.now()
            self.pub.put(enc(k, t, echo[0], echo[1], echo[2], self.role))
            self.late[k] = t - k * period
            self.sent = k + 1

    def stats(self) -> dict:
        """``send_late_p50_ms``, ``send_late_p99_ms``, ``send_late_max_ms`` over the sends."""
        ms = self.late[:self.sent] * 1e3
        if not len(ms):
            return {}
        return {"send_late_p50_ms": float(np.percentile(ms, 50)),
                "send_late_p99_ms": float(np.percentile(ms, 99)),
                "send_late_max_ms": float(ms.max())}


class _Alive:
    def __init__(self):
        self.keys: set = set()

    def __call__(self, key: str, alive: bool) -> None:
        (self.keys.add if alive else self.keys.discard)(key)


def _keys_of(keys: Keys, via: str) -> tuple[str, str, str, str]:
    """(master send, slave receive, slave send, master receive) keys of the path."""
    if via == "link":
        return keys.m2s_tx, keys.m2s_rx, keys.s2m_tx, keys.s2m_rx
    return keys.probe_m2s, keys.probe_m2s, keys.probe_s2m, keys.probe_s2m


# ---- the slave end ----------------------------------------------------------------------

def run_responder(site, timeout_s: float = 300.0, sched_fifo: bool = True) -> dict:
    """The slave end: wait (``timeout_s``) for a master end's start, send probe packets back
    at its rate and duration, answer its result query, exit on its stop."""
    keys = Keys.of(site)
    arrivals = _Arrivals(ROLE_MASTER)
    start, stop, msg = threading.Event(), threading.Event(), {}

    def on_control(data: bytes, _key: str) -> None:
        try:
            m = codec.decode_control(data)
        except codec.DecodeError:
            return
        if m.get("cmd") == "start" and not start.is_set():
            msg.update(m)
            start.set()
        elif m.get("cmd") == "stop":
            stop.set()

    def report() -> bytes:
        a = arrivals.array()
        snd = sender[0]
        extra = {"sched_fifo": fifo[0], "undecodable": arrivals.bad,
                 "overflow": arrivals.overflow, **(snd.stats() if snd else {})}
        return codec.encode_probe_report(a[:, 0].astype(np.int64), a[:, 1], a[:, 2],
                                         snd.sent if snd else 0, extra)

    sender, fifo = [None], [False]
    with transport.open_session(site, "slave") as sess:
        for via in VIAS:   # the master end says which path at the start: listen on both
            sess.callback_subscriber(_keys_of(keys, via)[1], arrivals)
        sess.callback_subscriber(keys.probe_control, on_control)
        sess.queryable(keys.probe_result, report)
        pubs = {via: sess.publisher(_keys_of(keys, via)[2], realtime=True) for via in VIAS}
        warn = try_sched_fifo(_priority(site)) if sched_fifo else "SCHED_FIFO disabled"
        if sched_fifo and warn:
            log("probe", f"warning: {warn}")
        fifo[0] = warn is None
        sys.setswitchinterval(2e-4)
        sess.liveliness_token(keys.alive("probe-slave"))
        log("probe", f"slave end ready on {keys.base}/probe (waiting {timeout_s:g} s for a start)")
        if not start.wait(timeout_s):
            raise InputError(site.source, "probe --respond",
                             f"no master end started a capture on {keys.probe_control} within "
                             f"{timeout_s:g} s")
        via = msg.get("via") if msg.get("via") in VIAS else "direct"
        rate, dur = float(msg.get("rate_hz", 1000.0)), float(msg.get("duration_s", 10.0))
        clock = _Clock(float(msg["t_start_wall"]))
        arrivals.start(clock, int(round(rate * dur)))
        sender[0] = _Sender(pubs[via], clock, arrivals, ROLE_SLAVE, rate, dur)
        sender[0].run(stop=stop)
        stop.wait(dur + MAX_DRAIN_S + 2 * RESULT_TIMEOUT_S)
        time.sleep(0.2)    # the reply to the result query leaves before the session closes
    a = arrivals.array()
    return {"role": "probe-slave", "via": via, "rate_hz": rate, "duration_s": dur,
            "sent": int(sender[0].sent), **sender[0].stats(), "received": int(len(a)), "undecodable": int(arrivals.bad)}


# ---- the master end ---------------------------------------------------------------------

def _spawn_responder(site, timeout_s: float, sched_fifo: bool, tmpdir: Path) -> subprocess.Popen:
    from ..config import site_to_toml
    path = tmpdir / "probe-site.toml"
    path.write_text(site_to_toml(site))
    cmd = [sys.executable, "-m", "teleop_net.cli", "probe", "--site", str(path), "--respond",
           "--timeout", str(max(timeout_s, CHILD_START_S) + 30)]
    if not sched_fifo:
        cmd.append("--no-fifo")
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)


def _child_line(child: subprocess.Popen) -> str:
    err = child.stderr.read().decode(errors="replace") if child.stderr else ""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit status {child.returncode}"


def run_probe(site, opts: ProbeOptions) -> dict:
    """The master end: capture for ``opts.duration_s``; write the profile and the raw
    samples; return the summary (docs/metrics.md, ``teleop-net probe --json``)."""
    keys = Keys.of(site)
    spawned = opts.spawn and one_host(site)
    offset_mode = opts.offset if opts.offset != "auto" else ("zero" if spawned else "ntp")
    send_key, _, _, recv_key = _keys_of(keys, opts.via)
    arrivals = _Arrivals(ROLE_SLAVE)
    alive = _Alive()
    child = None
    with tempfile.TemporaryDirectory(prefix="teleop-probe-") as tmp, \
            transport.open_session(site, "link" if opts.via == "direct" else "master") as sess:
        try:
            sess.callback_subscriber(recv_key, arrivals)
            pub = sess.publisher(send_key, realtime=True)
            sess.watch_liveliness(keys.alive_all, alive, history=True)
            if spawned:
                child = _spawn_responder(site, opts.timeout_s, opts.sched_fifo, Path(tmp))
            need = [keys.alive("probe-slave")] + ([keys.alive("link")] if opts.via == "link" else [])
            wait_s = max(opts.timeout_s, CHILD_START_S) if spawned else opts.timeout_s
            end = time.monotonic() + wait_s
            while not all(k in alive.keys for k in need):
                if child is not None and child.poll() is not None:
                    raise InputError(site.source, "probe slave end", f"exited: {_child_line(child)}")
                if time.monotonic() > end:
                    missing = [k for k in need if k not in alive.keys]
                    what = ("no link (start `teleop-net link --site F` first)" if
                            keys.alive("link") in missing else
                            "no slave end (start `teleop-net probe --site F --respond` on the "
                            "slave's host)")
                    raise InputError(site.source, "probe", f"timeout: {what}: no liveliness "
                                     f"token {', '.join(missing)} within {wait_s:g} s")
                time.sleep(0.01)
            warn = try_sched_fifo(_priority(site)) if opts.sched_fifo else "SCHED_FIFO disabled"
            if opts.sched_fifo and warn:
                log("probe", f"warning: {warn}")
            sys.setswitchinterval(2e-4)
            t_start_wall = time.time() + START_LEAD_S
            start = {"cmd": "start", "t_start_wall": t_start_wall, "run": site.run_id,
                     "via": opts.via, "rate_hz": opts.rate_hz, "duration_s": opts.duration_s}
            clock = _Clock(t_start_wall)
            arrivals.start(clock, int(round(opts.rate_hz * opts.duration_s)))
            for _ in range(2):   # idempotent; a second copy in case the first met a fresh route
                sess.put(keys.probe_control, codec.encode_control(start))
                if opts.via == "link":
                    sess.put(keys.control, codec.encode_control(
                        {"cmd": "start", "t_start_wall": t_start_wall, "run": site.run_id}))
            log("probe", f"capturing {opts.duration_s:g} s at {opts.rate_hz:g} Hz per direction "
                         f"({opts.via}, run {keys.base})")
            sender = _Sender(pub, clock, arrivals, ROLE_MASTER, opts.rate_hz, opts.duration_s)
            while sender.sent < sender.n:      # in steps of 0.1 s, checking the other end
                sender.run(until=sender.sent + max(1, int(0.1 * opts.rate_hz)))
                if not arrivals.n and clock.now() > FIRST_PACKET_S:
                    raise InputError(site.source, "probe", "timeout: no probe packet from the "
                                     f"slave end within {FIRST_PACKET_S:g} s of the start "
                                     f"(via {opts.via})")
            # packets in flight: wait for twice the longest round trip seen, at least 0.5 s
            a = arrivals.array()
            rtt = _rtts(a)
            drain = min(MAX_DRAIN_S, 0.5 + 2.0 * (float(rtt.max()) if len(rtt) else 1.0))
            time.sleep(max(0.0, opts.duration_s + drain - clock.now()))
            replies = sess.get(keys.probe_result, timeout_s=RESULT_TIMEOUT_S)
            sess.put(keys.probe_control, codec.encode_control({"cmd": "stop"}))
            if opts.via == "link":   # the run this probe started: the link ends it too
                sess.put(keys.control, codec.encode_control({"cmd": "stop"}))
            if not replies:
                raise InputError(site.source, "probe", "timeout: the slave end did not answer "
                                 f"the result query on {keys.probe_result} within "
                                 f"{RESULT_TIMEOUT_S:g} s")
            try:
                report = codec.decode_probe_report(replies[0])
            except codec.DecodeError as e:
                raise InputError(site.source, "probe", f"bad report from the slave end: {e}") from None
            mine = arrivals.array()
        finally:
            if child is not None:
                try:
                    child.wait(5.0)
                except subprocess.TimeoutExpired:
                    child.kill()
                    child.wait()
    ends = {"master": {"sched_fifo": warn is None, "undecodable": arrivals.bad,
                       "overflow": arrivals.overflow, **sender.stats()},
            "slave": {k: report[4].get(k) for k in ("sched_fifo", "undecodable", "overflow",
                                                    "send_late_p50_ms", "send_late_p99_ms",
                                                    "send_late_max_ms")}}
    return analyse(mine, report, sender.sent, opts, offset_mode, spawned, ends,
                   site.realtime.max_delay_error_p99_ms)


def _rtts(a: np.ndarray) -> np.ndarray:
    """Round trips [s] closed by the master end's arrivals ``a`` (rows of _Arrivals)."""
    ok = a[:, 3] >= 0
    t3, t4, t1, t2 = a[ok, 1], a[ok, 2], a[ok, 4], a[ok, 5]
    return (t4 - t1) - (t3 - t2)


# ---- analysis (pure) --------------------------------------------------------------------

def ntp_windows(t1, t2, t3, t4, window_s: float):
    """Min-RTT NTP estimate per window of ``t1``: ``(t_w, theta_w, delta_w)`` arrays, with
    ``t_w`` the master-clock midpoint of the window's best round trip, ``theta`` the offset
    (slave end's clock minus the master end's) and ``delta`` its round trip [s]."""
    t1, t2, t3, t4 = (np.asarray(x, dtype=np.float64) for x in (t1, t2, t3, t4))
    theta = ((t2 - t1) + (t3 - t4)) / 2.0
    delta = (t4 - t1) - (t3 - t2)
    if not len(t1):
        return np.zeros(0), np.zeros(0), np.zeros(0)
    w = np.floor(t1 / window_s).astype(np.int64)
    order = np.lexsort((delta, w))         # by window, then by round trip
    w_sorted = w[order]
    first = order[np.flatnonzero(np.r_[True, w_sorted[1:] != w_sorted[:-1]])]
    return (t1[first] + t4[first]) / 2.0, theta[first], delta[first]


def bin_medians(t: np.ndarray, d: np.ndarray, duration_s: float, res: float):
    """Median of ``d`` per bin ``[k res, (k+1) res)`` of ``t`` over ``[0, duration_s)``; bins
    without a sample are interpolated from their neighbours (held beyond the ends).
    Returns ``(bin centres, medians, number of bins that had samples)``."""
    nb = max(1, int(np.ceil(duration_s / res - 1e-9)))
    centres = (np.arange(nb) + 0.5) * res
    k = np.floor(t / res).astype(np.int64)
    ok = (k >= 0) & (k < nb) & np.isfinite(d)
    k, d = k[ok], d[ok]
    if not len(k):
        return centres, np.full(nb, np.nan), 0
    order = np.lexsort((d, k))
    k, d = k[order], d[order]
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    ends = np.r_[starts[1:], len(k)]
    have = k[starts]
    mid_lo, mid_hi = starts + (ends - starts - 1) // 2, starts + (ends - starts) // 2
    med = (d[mid_lo] + d[mid_hi]) / 2.0
    return centres, np.interp(centres, centres[have], med), int(len(have))


def _dir_stats(sent: int, recv_seq: np.ndarray, d: np.ndarray) -> dict:
    uniq = len(np.unique(recv_seq))
    out = {"sent": int(sent), "received": int(len(recv_seq)), "lost": int(max(0, sent - uniq)),
           "duplicates": int(len(recv_seq) - uniq)}
    if len(d):
        ms = d * 1e3
        out.update(delay_min_ms=float(ms.min()), delay_p50_ms=float(np.percentile(ms, 50)),
                   delay_p99_ms=float(np.percentile(ms, 99)), delay_max_ms=float(ms.max()))
    return out


def verdict(ends: dict, tol_ms: float) -> str | None:
    """Why the capture is not faithful (None: it is): an end whose own sends ran more than
    ``tol_ms`` late at p99 (the site's ``[realtime] max_delay_error_p99_ms``): its arrival
    stamps, taken by the same process, carry that much of its host's scheduling."""
    for name, e in ends.items():
        p99 = e.get("send_late_p99_ms")
        if p99 is None:
            return f"the {name} end reported no send timing"
        if p99 > tol_ms:
            return (f"the {name} end's own sends ran late (p99 {p99:.3f} ms > {tol_ms:g} ms): "
                    f"its host's scheduling is in the capture")
    return None


def analyse(mine: np.ndarray, report, sent: int, opts: ProbeOptions, offset_mode: str,
            same_host: bool, ends: dict | None = None, tol_ms: float = 1.0) -> dict:
    """One-way delays, offset, profile and raw files from the two ends' stamps."""
    r_seq, r_t1, r_t2, r_sent = report[:4]
    ok = mine[:, 3] >= 0
    t_w, th_w, de_w = ntp_windows(mine[ok, 4], mine[ok, 5], mine[ok, 1], mine[ok, 2],
                                  opts.window_s)
    if offset_mode == "ntp" and not len(t_w):
        raise InputError("probe", "--offset ntp", "no round trip closed: no offset estimate")

    def theta(t):
        if offset_mode == "zero":
            return np.zeros_like(np.asarray(t, dtype=np.float64))
        return np.interp(t, t_w, th_w)

    # m2s: sent at t1 (master clock), arrived at t2 (slave clock)
    off_m = theta(r_t1)
    d_m = r_t2 - r_t1 - off_m
    # s2m: sent at t3 (slave clock), arrived at t4 (master clock); its master-clock send time
    s_seq, t3, t4 = mine[:, 0].astype(np.int64), mine[:, 1], mine[:, 2]
    off_s = theta(t4)
    d_s = t4 - t3 + off_s
    ts_s = t3 - off_s
    centres, T1, n1 = bin_medians(r_t1, d_m, opts.duration_s, opts.resolution_s)
    _, T2, n2 = bin_medians(ts_s, d_s, opts.duration_s, opts.resolution_s)
    if not n1 or not n2:
        raise InputError("probe", "samples", "no probe packet arrived "
                         + ("master -> slave" if not n1 else "slave -> master"))
    clipped = int((T1 < 0).sum() + (T2 < 0).sum())
    T1, T2 = np.maximum(T1, 0.0), np.maximum(T2, 0.0)
    out = opts.out
    files = {}
    if out is not None:
        prof = make_profile(np.round(centres, 9), np.round(T1, 9), np.round(T2, 9),
                            name=out.stem, source=str(out))
        write_profile(prof, out)
        files["out"] = str(out)
        raw = opts.raw or raw_path_for(out)
        _write_raw(raw, [("m2s", r_seq, r_t1, r_t2, off_m, d_m), ("s2m", s_seq, t3, t4, off_s, d_s)])
        files["raw"] = str(raw)
    rtt = de_w * 1e3
    all_rtt = _rtts(mine) * 1e3
    summary = {
        "command": "probe", "via": opts.via, "duration_s": opts.duration_s,
        "rate_hz": opts.rate_hz, "resolution_s": opts.resolution_s, "window_s": opts.window_s,
        "same_host": bool(same_host), "offset_mode": offset_mode,
        "offset_applied_ms": float(np.median(theta(t4)) * 1e3) if len(t4) else 0.0,
        "offset_ntp_ms": float(np.median(th_w) * 1e3) if len(th_w) else None,
        "offset_ntp_spread_ms": float(np.ptp(th_w) * 1e3) if len(th_w) else None,
        "offset_ntp_drift_ppm": (float(np.polyfit(t_w, th_w, 1)[0] * 1e6)
                                 if len(t_w) >= 2 else None),
        "offset_windows": int(len(th_w)),
        "rtt_min_ms": float(all_rtt.min()) if len(all_rtt) else None,
        "rtt_p50_ms": float(np.percentile(all_rtt, 50)) if len(all_rtt) else None,
        "rtt_window_min_p50_ms": float(np.median(rtt)) if len(rtt) else None,
        "m2s": _dir_stats(sent, r_seq, d_m),
        "s2m": _dir_stats(r_sent, s_seq, d_s),
        "rows": int(len(centres)), "bins_with_samples": {"m2s": n1, "s2m": n2},
        "negative_clipped": clipped,
        **files,
    }
    if ends is not None:
        reason = verdict(ends, tol_ms)
        summary.update(ends=ends, tolerance_ms=tol_ms, faithful=reason is None, reason=reason)
    return summary


def _write_raw(path: Path, groups) -> None:
    lines = ["dir,seq,t_send_s,t_recv_s,offset_s,delay_s"]
    for name, seq, ts, tr, off, d in groups:
        order = np.argsort(ts, kind="stable")
        for i in order:
            lines.append(f"{name},{int(seq[i])},{ts[i]:.9f},{tr[i]:.9f},{off[i]:.9f},{d[i]:.9f}")
    Path(path).write_text("\n".join(lines) + "\n")
