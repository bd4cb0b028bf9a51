"""``teleop-net run``: link, slave and master on this host, started together, stopped cleanly.

The launcher spawns the three roles as child processes (``teleop-net link|slave|master``),
waits for their liveliness tokens, publishes one start message naming a common instant,
watches the run (live dashboard unless ``--no-dash``), and on the end or on Ctrl-C stops
them (stop message, then SIGINT, then SIGKILL: no orphans, no stale ports). It merges
what the roles recorded into the run folder ``runs/<id>/`` and prints the summary.

What happened when: liveliness changes, process exits, and telemetry silences (a role
whose telemetry stops while its liveliness token stays, e.g. a stopped process: its TCP
session lives on) are launcher events; with the safe-state episodes and the stalls each
role saw in its own loop they make the summary's ``timeline``. The start instant is also
written to ``runs/<id>/start.json``, so that a link restarted mid-run (``teleop-net link
--join``) enters the run on its clock. Faults can be injected by the launcher itself
(``--fault stop:ROLE@S[:DUR]``, ``kill:ROLE@S``, ``restart:link@S``, ``--restart-link-at S``).

Each run is registered in ``runs/<id>/launcher.json`` (hub endpoint, run id, site file,
launcher pid, start and end times) and ``runs/latest`` points at it
(:mod:`teleop_net.runtime.runs`), so ``teleop-net dash`` in a second terminal attaches with no
flags; the launcher prints that hint (``attach: ...``) on stderr when the run starts.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import credentials, runs
from ..errors import InputError
from .rtloop import log

ROLES = ("link", "slave", "master")
ALIVE_TIMEOUT_S = 120.0   # first run on a machine compiles the kernels (cached after)
START_LEAD_S = 0.3
SILENT_S = 0.25           # telemetry (50 Hz nodes, 20 Hz link) missing this long: "silent"


@dataclass
class RunEvents:
    """What happened when: liveliness changes and process exits, on the launcher's clock."""

    t0: float = field(default_factory=time.monotonic)
    started_at: float | None = None
    items: list = field(default_factory=list)
    alive: dict = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def rel(self) -> float:
        base = self.started_at if self.started_at is not None else self.t0
        return round(time.monotonic() - base, 4)

    def on_alive(self, key: str, is_alive: bool) -> None:
        role = key.rsplit("/", 1)[-1]
        with self.lock:
            was = self.alive.get(role)
            self.alive[role] = is_alive
            if self.started_at is not None and was != is_alive:
                self.items.append({"t_s": self.rel(), "event": "alive" if is_alive else "gone",
                                   "role": role})

    def add(self, **kw) -> None:
        with self.lock:
            self.items.append({"t_s": self.rel(), **kw})

    # ---- telemetry silences -------------------------------------------------------------
    heard: dict = field(default_factory=dict)      # role -> monotonic time of last telemetry
    silent: dict = field(default_factory=dict)     # role -> True while silent

    def on_telemetry(self, _data: bytes, key: str) -> None:
        role = key.rsplit("/", 1)[-1]
        now = time.monotonic()
        with self.lock:
            self.heard[role] = now
            if self.silent.pop(role, False) and self.started_at is not None:
                self.items.append({"t_s": self.rel(), "event": "heard", "role": role})

    def check_silence(self, silent_s: float = SILENT_S) -> None:
        """Called every ~20 ms: a live role whose telemetry stopped -> ``silent`` event
        (dated at its last telemetry), ``heard`` when it comes back."""
        now = time.monotonic()
        with self.lock:
            if self.started_at is None:
                return
            for role, last in self.heard.items():
                if (now - last > silent_s and not self.silent.get(role)
                        and self.alive.get(role)):
                    self.silent[role] = True
                    self.items.append({"t_s": round(last - self.started_at, 4),
                                       "event": "silent", "role": role})


TELEMETRY_RING = 4096   # telemetry maps waiting for the watch thread (3 roles at 50 Hz)


def new_run_id() -> str:
    return time.strftime("%Y%m%d-%H%M%S") + f"-{os.getpid() % 10000:04d}"


@dataclass(frozen=True)
class LocalRun:
    """What ``teleop-net run`` asks for: the experiment's specs as given (the roles get
    them on their command lines), validated once by :func:`run_local` before anything
    starts, and how to run it."""

    controller: str = "proposed"
    profile: str = "slow_varying"
    scenario: str = "free"
    duration: float = 20.0
    seed: int = 0
    netem: str | None = None          # netem spec of the link (None: the profile alone)
    operator: str | None = None       # operator spec (None: the site's, else the scenario's)
    site: str | None = None           # site file (None: the shipped one-host site)
    run_id: str | None = None         # None: a new one (new_run_id)
    runs_dir: str | None = None       # None: the site's record_dir
    faults: tuple = ()                # --fault specs, as given
    restart_link_at: float | None = None
    no_fifo: bool = False
    watchdog_ms: float | None = None
    dash: bool = False                # the live dashboard in this terminal
    mcap: str | None = None           # write the run as MCAP ("": run_dir/recording.mcap)


def _child_cmd(role: str, req: LocalRun, run_id: str, run_dir: Path, site_path: Path,
               join: bool = False) -> list[str]:
    cmd = [sys.executable, "-m", "teleop_net.cli", role, "--site", str(site_path),
           "--run-id", run_id, "--out", str(run_dir), "--duration", str(req.duration),
           "--seed", str(req.seed)]
    if role == "link":
        cmd += ["--profile", req.profile]
        if req.netem:
            cmd += ["--netem", req.netem]
        if join:
            cmd.append("--join")
    else:
        cmd += ["--controller", req.controller, "--scenario", req.scenario]
        if req.operator:
            cmd += ["--operator", req.operator]
    if req.no_fifo:
        cmd.append("--no-fifo")
    if req.watchdog_ms is not None and role != "link":
        cmd += ["--watchdog-ms", str(req.watchdog_ms)]
    return cmd


def run_local(req: LocalRun) -> dict:
    """Run the distributed job on this host; returns the merged summary."""
    from .. import config
    from ..model.experiment import make_experiment

    exp = make_experiment(req.controller, req.profile, req.scenario, float(req.duration),
                          req.seed, operator=req.operator)
    # (validates the experiment before anything starts)
    if req.netem:
        from ..model.netem import parse_netem
        parse_netem(req.netem, where="--netem")
    # on a cold machine the three roles would each compile the same kernels at once: here,
    # once, with the progress line; they then load them from the cache
    from .warm import warm
    warm()
    run_id = req.run_id or new_run_id()
    site = config.load_site(req.site) if req.site else config.default_site()
    site = config.for_local_run(site, run_id)
    _check_roles_can_meet(site)
    if req.operator is None and site.experiment.operator:
        # the site's operator model: the roles read it from the site; the merge needs it too
        from dataclasses import replace as _replace
        from ..model.operators import parse_operator
        exp = _replace(exp, operator=parse_operator(site.experiment.operator,
                                                    where="[experiment] operator"))
    # the default one-host topology gets per-run credentials (teleop_net.runtime.credentials):
    # the launcher's session is the router every role logs in to, as itself
    secrets_dir = credentials.make(run_id) if credentials.is_open_local(site) else None
    try:
        return _run_local(req, exp, run_id, site if secrets_dir is None
                          else credentials.secure_local(site, secrets_dir),
                          hub_role="dash" if secrets_dir is None else "router")
    finally:
        credentials.remove(secrets_dir)


def _check_roles_can_meet(site) -> None:
    """One line, before anything starts, for a site whose roles could never find each
    other (no endpoint listens or none connects, and no multicast scouting): such a run
    waited ALIVE_TIMEOUT_S for them. A site file gets the built-in defaults, not
    ``sites/local.toml``'s topology, for the tables it leaves out."""
    from ..errors import InputError
    if site.zenoh.multicast_scouting or site.zenoh.raw:
        return   # scouting, or a raw config that may add endpoints: zenoh decides
    # a router the site names may run elsewhere (`teleop-net router`): its listen counts
    listens = any(site.role(r)[1] for r in (*ROLES, "router"))
    connects = any(site.role(r)[2] for r in ROLES)
    if not (listens and connects):
        raise InputError(site.source, "zenoh", "no role " + ("listens" if not listens else
                         "connects") + " and multicast scouting is off: master, slave and link "
                         "could never meet (start from sites/local.toml, which has the "
                         "one-host topology)")


def _run_local(req: LocalRun, exp, run_id: str, site, hub_role: str) -> dict:
    from .. import config
    run_dir = Path(req.runs_dir or site.record_dir) / run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    site_path = run_dir / "site.toml"
    site_path.write_text(config.site_to_toml(site))   # paths to the secrets, never one
    reg: dict = {}

    def register() -> dict:
        """Once the launcher's session is open (a secured run's hub is then up): register
        the run, so that `teleop-net dash` and other clients find it from here on."""
        reg["entry"] = entry = runs.register(run_dir, site, site_path)
        log("run", runs.attach_hint(entry, Path(req.runs_dir or site.record_dir)))
        return attach_info(entry)
    faults = parse_faults(list(req.faults), req.restart_link_at, float(req.duration))
    # a bare 1 kHz loop with the roles' scheduling, just before them: the machine's own
    # figures beside the run's (teleop_net.runtime.fidelity)
    from .fidelity import calibrate_subprocess
    rt = site.realtime
    calibration = calibrate_subprocess(1.0, rt.spin_us * 1e-6,
                                       rt.sched_fifo and not req.no_fifo,
                                       rt.priority)
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    canary: dict = {}

    def spawn():
        for role in ROLES:
            logs[role] = open(run_dir / f"{role}.log", "wb")
            procs[role] = subprocess.Popen(
                _child_cmd(role, req, run_id, run_dir, site_path), stdout=logs[role],
                stderr=subprocess.STDOUT, start_new_session=True)
        if rt.canary:
            # a bare loop per CPU beside the roles for the whole run (runtime.fidelity)
            from .fidelity import canary_cmd, canary_cpus, canary_files
            for cpu in canary_cpus():
                key = f"canary{'' if cpu is None else cpu}"
                logs[key] = open(run_dir / canary_files(cpu)[0], "wb")
                canary.setdefault("procs", []).append(subprocess.Popen(
                    canary_cmd(run_dir, float(req.duration), rt.spin_us * 1e-6,
                               rt.sched_fifo and not req.no_fifo, rt.priority, cpu),
                    stdout=logs[key], stderr=subprocess.DEVNULL, start_new_session=True))

    def respawn(role: str) -> subprocess.Popen:
        """A new process of ``role`` joining the run (only the link can)."""
        n = sum(1 for k in logs if k.startswith(role))
        logs[f"{role}.{n}"] = f = open(run_dir / f"{role}.{n}.log", "wb")
        return subprocess.Popen(_child_cmd(role, req, run_id, run_dir, site_path, join=True),
                                stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    ok = False   # stays so when the launcher fails before a summary
    try:
        summary = conduct(site, exp, run_dir, spawn=spawn, procs=procs,
                          dash=req.dash, netem=req.netem,
                          faults=faults, respawn=respawn, attach=register,
                          calibration=calibration, mcap=req.mcap,
                          role=hub_role, canary=canary)
        ok = bool(summary.get("ok"))
        return summary
    finally:
        _stop_all(procs)
        for p in canary.get("procs", []):
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs.values():
            f.close()
        if "entry" in reg:
            runs.mark_ended(reg["entry"], ok)


def attach_info(entry) -> dict:
    """The summary's ``attach`` field: where a Zenoh client finds the run."""
    return {"endpoint": entry.endpoint, "key_base": entry.key_base,
            "registry": entry.path, "site": entry.site, "login": entry.login}


FAULT_RE = re.compile(r"^(stop|kill|restart):(master|slave|link)@([0-9.]+)(?::([0-9.]+))?$")


def parse_faults(specs, restart_link_at, duration_s: float) -> list[dict]:
    """``stop:ROLE@S[:DUR]`` (SIGSTOP at S s after the start, SIGCONT DUR later, default
    0.5), ``kill:ROLE@S`` (SIGKILL), ``restart:link@S`` (SIGKILL the link, start a new one
    that joins the run); ``--restart-link-at S`` is ``restart:link@S``."""
    out = []
    specs = list(specs) + ([f"restart:link@{restart_link_at}"] if restart_link_at is not None else [])
    for spec in specs:
        m = FAULT_RE.match(spec.strip())
        if not m:
            raise InputError("--fault", spec, "is not stop:ROLE@S[:DUR], kill:ROLE@S or restart:link@S")
        kind, role, at, dur = m.group(1), m.group(2), float(m.group(3)), m.group(4)
        if kind == "restart" and role != "link":
            raise InputError("--fault", spec, "only the link can be restarted mid-run")
        if kind != "stop" and dur is not None:
            raise InputError("--fault", spec, f"{kind} takes no duration")
        if not 0 <= at < duration_s:
            raise InputError("--fault", spec, f"time must be within the run (0..{duration_s:g} s)")
        out.append({"kind": kind, "role": role, "at_s": at,
                    "dur_s": float(dur) if dur is not None else 0.5})
    return sorted(out, key=lambda f: f["at_s"])


def _inject(faults, procs, events: RunEvents, respawn, stop: threading.Event) -> None:
    """The launcher's fault injector (a thread): runs ``faults`` on the run's clock."""
    def wait_until(t_rel: float) -> bool:
        while not stop.is_set():
            if events.started_at is not None and time.monotonic() - events.started_at >= t_rel:
                return True
            stop.wait(0.005)
        return False
    for f in faults:
        if not wait_until(f["at_s"]):
            return
        p = procs.get(f["role"])
        if p is None or p.poll() is not None:
            events.add(event="fault", fault=f["kind"], role=f["role"], skipped="not running")
            continue
        if f["kind"] == "stop":
            os.kill(p.pid, signal.SIGSTOP)
            events.add(event="fault", fault="sigstop", role=f["role"])
            if not wait_until(f["at_s"] + f["dur_s"]):
                os.kill(p.pid, signal.SIGCONT)
                return
            os.kill(p.pid, signal.SIGCONT)
            events.add(event="fault", fault="sigcont", role=f["role"])
        else:
            os.kill(p.pid, signal.SIGKILL)
            events.add(event="fault", fault="sigkill", role=f["role"])
            rc = p.wait()
            if f["kind"] == "restart":
                p._teleop_reported = True
                events.add(event="exit", role=f["role"], code=rc, replaced=True)
                procs[f["role"]] = respawn(f["role"])
                events.add(event="fault", fault="respawn", role=f["role"],
                           pid=procs[f["role"]].pid)


def conduct(site, exp, run_dir: Path, *, spawn=None, procs=None, dash: bool = False,
            netem: str | None = None, alive_timeout_s: float = ALIVE_TIMEOUT_S,
            faults=(), respawn=None, attach=None,
            calibration: dict | None = None, mcap: str | None = None,
            role: str = "dash", canary: dict | None = None) -> dict:
    """Wait for the roles' liveliness, start them together, watch, stop, merge.

    With ``procs`` (the launcher's children) the run ends when they have exited; without
    (roles started elsewhere: containers, other hosts) it ends when every role's
    liveliness token is gone after the start. The roles must write into ``run_dir``
    (shared folder) for the merged metrics. ``attach`` (how a client finds the run,
    :func:`attach_info`) goes into the summary as is; a callable giving it is called once
    this session is open, before any role is spawned (``run`` registers the run there).
    ``mcap`` (``run --mcap``): after the merge, write the folder as MCAP there ("":
    ``run_dir/recording.mcap``). ``role``: the identity of this session (``dash``;
    ``router`` when the launcher is the run's hub, as in a secured one-host run).
    """
    from ..net import codec, transport

    procs = procs if procs is not None else {}
    events = RunEvents()
    keys = transport.Keys.of(site)
    summary: dict = {"run_id": site.run_id, "run_dir": str(run_dir),
                     "duration_s": float(exp.duration)}
    if attach is not None and not callable(attach):
        summary["attach"] = attach
    interrupted = False
    watch_stop = threading.Event()

    with transport.open_session(site, role) as sess:
        if callable(attach):
            summary["attach"] = attach()
        sess.watch_liveliness(keys.alive_all, events.on_alive, history=True)
        # telemetry waits in a ring that the watch thread drains: no Python on zenoh's
        # threads, which in a one-host run route every sample between the roles
        tel = sess.sample_subscriber(keys.telemetry_all, TELEMETRY_RING)

        def watch() -> None:
            while not watch_stop.wait(0.02):
                for key, data, _enc, _att in tel.drain(TELEMETRY_RING):
                    events.on_telemetry(data, key)
                events.check_silence()
        ctl = sess.publisher(keys.control, realtime=True)
        if spawn is not None:
            spawn()
        threads = [threading.Thread(target=watch, name="run-watch", daemon=True)]
        if faults and procs is not None and respawn is not None:
            threads.append(threading.Thread(target=_inject, name="run-faults", daemon=True,
                                            args=(faults, procs, events, respawn, watch_stop)))

        def done() -> bool:
            if procs:
                return _all_exited(procs, events)
            return all(events.alive.get(r) is False for r in ROLES)
        try:
            _wait_alive(events, procs, run_dir, alive_timeout_s)
            t_start = time.time() + START_LEAD_S
            (run_dir / "start.json").write_text(json.dumps(
                {"t_start_wall": t_start, "run": site.run_id}) + "\n")
            ctl.put(codec.encode_control({"cmd": "start", "t_start_wall": t_start, "run": site.run_id}))
            for th in threads:
                th.start()
            time.sleep(max(0.0, t_start - time.time()))
            events.started_at = time.monotonic()
            events.add(event="start")
            if dash:
                from ..observe.dashboard import run_dashboard_until
                run_dashboard_until(sess, keys, done, duration_s=float(exp.duration))
            else:
                while not done():
                    time.sleep(0.05)
        except KeyboardInterrupt:
            interrupted = True
            events.add(event="interrupted")
            log("run", "Ctrl-C: stopping the roles")
        finally:
            watch_stop.set()
            for th in threads:
                if th.is_alive():
                    th.join(timeout=5)
            try:
                ctl.put(codec.encode_control({"cmd": "stop", "run": site.run_id}))
            except Exception:  # noqa: BLE001 - the session may already be closing
                pass
            if procs:
                _stop_all(procs)
    codes = {r: p.returncode for r, p in procs.items()}
    summary["exit_codes"] = codes
    summary["events"] = events.items
    summary["faults"] = list(faults)
    summary["interrupted"] = interrupted
    summary.update(merge_run(run_dir, exp, site, netem))
    summary["timeline"] = timeline(summary)
    from .fidelity import verdict
    summary["completed"] = (not interrupted and all(c == 0 for c in codes.values())
                            and "metrics" in summary)
    summary["fidelity"] = verdict(summary.get("roles"), site.realtime, calibration,
                                  _canary_result(canary, run_dir, interrupted))
    summary["ok"] = summary["completed"] and summary["fidelity"]["faithful"]
    if mcap is not None:
        summary["mcap"] = export_mcap(run_dir, mcap or None)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _canary_result(canary: dict | None, run_dir: Path, interrupted: bool) -> dict | None:
    """The canaries' figures once they have finished (they run the run's duration from
    the common start); none for a run cut short."""
    ps = (canary or {}).get("procs") or []
    if not ps:
        return None
    for p in ps:
        try:
            p.wait(timeout=0.1 if interrupted else 5.0)
        except subprocess.TimeoutExpired:
            for q in ps:
                if q.poll() is None:
                    q.kill()
                    q.wait()
            return None
    from .fidelity import canary_figures
    return canary_figures(run_dir)


def export_mcap(run_dir: Path, path=None) -> dict:
    """``run --mcap``: the merged run folder as MCAP (teleop_net.observe.mcap_export); a
    folder without both recordings (a role failed) gives ``{"error": reason}``."""
    from ..observe.mcap_export import export_run
    try:
        return export_run(run_dir, path)
    except InputError as err:
        log("run", f"no MCAP file: {err}")
        return {"error": str(err)}


def timeline(summary: dict) -> list[dict]:
    """The run's story in time order: launcher events (its clock from the start), each
    side's safe-state episodes and each role's loop stalls (the role's clock from the same
    start instant; on one host the two agree to a few ms)."""
    out = []
    for e in summary.get("events", []):
        what = e["event"] + (f" {e['fault']}" if "fault" in e else "")
        rest = {k: v for k, v in e.items() if k not in ("t_s", "event", "role", "fault")}
        out.append({"t_s": e["t_s"], "who": e.get("role", "run"), "what": what, **rest})
    for role, eps in (summary.get("safe_state") or {}).items():
        for ep in eps:
            out.append({"t_s": round(ep["t_enter_s"], 4), "who": role,
                        "what": f"safe state: {ep['reason']}"})
            for th in ep.get("then", []):
                out.append({"t_s": round(th["t_s"], 4), "who": role,
                            "what": f"still safe: {th['reason']}"})
            if "t_exit_s" in ep:
                out.append({"t_s": round(ep["t_exit_s"], 4), "who": role,
                            "what": f"resumed ({1e3 * (ep['t_exit_s'] - ep['t_enter_s']):.0f} ms safe)"})
    for role, rs in (summary.get("roles") or {}).items():
        for st in (rs or {}).get("stalls", []):
            out.append({"t_s": round(st["t_s"], 4), "who": role,
                        "what": f"loop stalled {st['late_ms']:.0f} ms, "
                                f"{st['catchup_ticks']} ticks run late to catch up"})
    return sorted(out, key=lambda x: x["t_s"])


def merge_run(run_dir: Path, exp, site, netem) -> dict:
    """Per-role summaries and recordings of a run folder -> merged metrics (written too)."""
    from .chunks import merge_chunks
    from ..observe.recording import LINK_LOG_DTYPE
    from ..model.metrics import compute_metrics
    from ..observe.recording import as_plain, write_run
    from ..model.experiment import operator_reference_for

    out: dict = {}
    roles = {}
    for role in ROLES:
        p = run_dir / f"{role}.summary.json"
        roles[role] = json.loads(p.read_text()) if p.exists() else None
    out["roles"] = roles
    merge_chunks(run_dir, "link", LINK_LOG_DTYPE)   # also when the link was killed
    recs = {}
    for role in ("master", "slave"):
        r = merge_chunks(run_dir, role)
        if r is not None:
            recs[role] = as_plain(r)
    if recs:
        n_all = max(len(r) for r in recs.values())
        t = np.arange(n_all) * exp.dt
        delays = np.stack([np.interp(t, exp.profile.t, exp.profile.T1),
                           np.interp(t, exp.profile.t, exp.profile.T2)], axis=1)
        metrics: dict = {}
        if len(recs) == 2:  # metrics over the ticks both sides ran
            n = min(len(recs["master"]), len(recs["slave"]))
            q_ref = operator_reference_for(exp, n)
            metrics = compute_metrics(recs["master"][:n], recs["slave"][:n], delays[:n], exp.dt, q_ref)
        for role in ROLES:
            rs = roles.get(role) or {}
            for k in ("lateness_p50_us", "lateness_p99_us", "lateness_max_us", "misses",
                      "miss_frac", "rejected_total"):
                if k in rs:
                    metrics[f"{role}_{k}"] = rs[k]
        if roles.get("link"):
            metrics["link"] = roles["link"]["counters"]
            for k in ("delay_error_p50_ms", "delay_error_p99_ms", "delay_error_max_ms"):
                metrics[f"link_{k}"] = roles["link"].get(k)
        if len(recs) == 2:
            out["metrics"] = metrics
        config_d = {"controller": exp.controller.describe(), "profile": exp.profile.name,
                    "scenario": exp.scenario, "operator": exp.operator_spec.describe(), "duration_s": exp.duration, "seed": exp.seed,
                    "netem": netem, "site": site.name, "run_id": site.run_id}
        # every role's recording in full (a role that died early is shorter)
        write_run(run_dir, "run", config_d, metrics, recs, delays, exp.dt)
    out["safe_state"] = {r: (roles[r] or {}).get("safe_episodes", []) for r in ("master", "slave")}
    return out


def _wait_alive(events: RunEvents, procs, run_dir: Path, timeout_s: float = ALIVE_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(events.alive.get(r) for r in ROLES):
            return
        for role, p in procs.items():
            if p.poll() is not None:
                tail = (run_dir / f"{role}.log").read_text(errors="replace").strip().splitlines()[-1:]
                raise InputError(role, "start-up", f"exited with {p.returncode} before it was ready"
                                 + (f": {tail[0]}" if tail else ""))
        time.sleep(0.02)
    raise InputError("run", "start-up", f"roles not alive after {timeout_s:g} s: "
                     + ", ".join(r for r in ROLES if not events.alive.get(r)))


def _all_exited(procs, events: RunEvents) -> bool:
    done = True
    for role, p in procs.items():
        rc = p.poll()
        if rc is None:
            done = False
        elif not getattr(p, "_teleop_reported", False):
            p._teleop_reported = True
            events.add(event="exit", role=role, code=rc)
    return done


def _stop_all(procs, grace_s: float = 5.0) -> None:
    """SIGINT, then SIGKILL after ``grace_s``: every child and its group are gone after."""
    for p in procs.values():
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace_s
    for p in procs.values():
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
