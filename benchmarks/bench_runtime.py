"""Real-time runtime benchmarks (issue 3), each side by side with its baseline in one run.

    python -m benchmarks.bench_runtime                 # --duration 30 --repeats 1
    python -m benchmarks.bench_runtime --duration 30 --repeats 3 --modes fifo,nofifo

Measures, for each scheduling mode (SCHED_FIFO, the roles' default, and ``--no-fifo``):

1. Loop lateness p50/p99/max and misses at 1 kHz: (a) a bare ``DeadlineLoop`` process
   alone; (b) ``teleop-net run --no-dash --duration D --profile slow_varying`` (link, slave,
   master) with a ``teleop-net dash`` attached (under ``script`` for a terminal); (c) the
   bare loop again while (b) runs. With CPU per role (/proc/<pid>/stat, user+sys seconds
   per wall second over the run), thread counts and runnable threads (sampled at 5 Hz).
2. Link delivered-delay error (``link.npy``: t_sent - t_due) against the profile's delay
   p50/p99, and the delay error as the receiving loop sees it (recording: at each tick a
   new sample arrived, rx_age - T(t_send); tick-quantized).
3. One-way transport latency with zero injected delay (ping-pong, RTT/2): raw zenoh-python
   between two processes vs through a real ``teleop-net link`` (benchmarks.latency_probe).
4. Where the time goes: the per-tick calls timed in-process (side_tick, encode, decode,
   zenoh put, ring drain).

Prints one markdown table per measurement and a final JSON line (``--json-out`` writes it
to a file too). Load averages are recorded at the start and end of every measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

PY = sys.executable
CLK_TCK = os.sysconf("SC_CLK_TCK")


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


# ---- /proc sampling --------------------------------------------------------------------------

def proc_cpu_s(pid: int) -> float | None:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / CLK_TCK       # utime + stime
    except (OSError, IndexError):
        return None


def proc_threads(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/task"))
    except OSError:
        return 0


def runnable_threads() -> int:
    """Threads in state R on the whole machine (what ``ps -eL`` shows as R)."""
    n = 0
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            for t in os.listdir(f"/proc/{p}/task"):
                try:
                    s = Path(f"/proc/{p}/task/{t}/stat").read_text()
                except OSError:
                    continue
                if s.rsplit(")", 1)[1].split()[0] == "R":
                    n += 1
        except OSError:
            continue
    return n


def proc_schedstat(pid: int) -> dict[int, tuple[str, int, int]]:
    """Per thread: (name, ns on CPU, ns waiting on a run queue) from /proc/<pid>/task/*/schedstat."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for t in tids:
        try:
            run, wait, _ = Path(f"/proc/{pid}/task/{t}/schedstat").read_text().split()
            name = Path(f"/proc/{pid}/task/{t}/comm").read_text().strip()
        except (OSError, ValueError):
            continue
        out[int(t)] = (name, int(run), int(wait))
    return out


def find_pids(match: list[str]) -> list[int]:
    out = []
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        s = [c.decode(errors="replace") for c in cmd]
        if s and "python" in os.path.basename(s[0]) and all(m in s for m in match):
            out.append(int(p))
    return out


class Sampler(threading.Thread):
    """CPU seconds of named pids at the first and last sample; runnable threads at 5 Hz."""

    def __init__(self, pids: dict[str, int], period_s: float = 0.2):
        super().__init__(daemon=True)
        self.pids, self.period_s = dict(pids), period_s
        self.first: dict = {}
        self.last: dict = {}
        self.threads: dict[str, int] = {}
        self.runnable: list[int] = []
        self.sched0: dict = {}
        self.sched1: dict = {}
        self.stop_evt = threading.Event()

    def add(self, name: str, pid: int) -> None:
        self.pids[name] = pid

    def run(self) -> None:
        while not self.stop_evt.is_set():
            now = time.monotonic()
            for name, pid in list(self.pids.items()):
                c = proc_cpu_s(pid)
                if c is None:
                    continue
                self.first.setdefault(name, (now, c))
                self.last[name] = (now, c)
                self.threads[name] = max(self.threads.get(name, 0), proc_threads(pid))
                ss = proc_schedstat(pid)
                if name not in self.sched0:
                    self.sched0[name] = (now, ss)
                self.sched1[name] = (now, ss)
            self.runnable.append(runnable_threads())
            self.stop_evt.wait(self.period_s)

    def result(self) -> dict:
        out = {}
        for name in self.pids:
            if name in self.first and name in self.last:
                (t0, c0), (t1, c1) = self.first[name], self.last[name]
                out[name] = {"cpu_per_wall_s": (c1 - c0) / (t1 - t0) if t1 > t0 else None,
                             "wall_s": t1 - t0, "threads": self.threads.get(name)}
                if name in self.sched0 and t1 > t0:
                    (a, s0), (b, s1) = self.sched0[name], self.sched1[name]
                    pid = self.pids[name]
                    main = {"run": 0.0, "wait": 0.0}
                    rest = {"run": 0.0, "wait": 0.0}
                    for tid, (_tn, r1, w1) in s1.items():
                        r0, w0 = s0.get(tid, (None, 0, 0))[1:]
                        d = main if tid == pid else rest
                        d["run"] += (r1 - r0) / 1e9 / (b - a)
                        d["wait"] += (w1 - w0) / 1e9 / (b - a)
                    out[name]["main_thread_run_per_s"] = main["run"]
                    out[name]["main_thread_rq_wait_per_s"] = main["wait"]
                    out[name]["other_threads_run_per_s"] = rest["run"]
                    out[name]["other_threads_rq_wait_per_s"] = rest["wait"]
        r = np.array(self.runnable or [0])
        return {"procs": out, "runnable_mean": float(r.mean()),
                "runnable_p90": float(np.percentile(r, 90)), "runnable_max": int(r.max())}


# ---- the bare deadline loop (a child process) --------------------------------------------------

def bare_worker(duration: float, fifo: bool, spin_us: int, out: str) -> int:
    from teleop_net.runtime.rtloop import DeadlineLoop, try_sched_fifo
    warn = try_sched_fifo(80) if fifo else "disabled"
    n = int(round(duration * 1000))
    loop = DeadlineLoop(1e-3, spin_us * 1e-6, n)
    c0, t0 = time.process_time(), time.perf_counter()
    loop.start()
    for _ in range(n):
        loop.wait()
    st = loop.stats()
    st["cpu_per_wall_s"] = (time.process_time() - c0) / (time.perf_counter() - t0)
    st["sched_fifo"] = warn is None
    st["stalls"] = st.get("stalls", [])[:5]
    Path(out).write_text(json.dumps(st))
    return 0


def start_bare(duration: float, fifo: bool, spin_us: int, tmp: Path, tag: str):
    out = tmp / f"bare-{tag}.json"
    p = subprocess.Popen([PY, "-m", "benchmarks.bench_runtime", "--bare-worker",
                          "--duration", f"{duration:g}", "--spin-us", str(spin_us),
                          "--out", str(out)] + ([] if fifo else ["--no-fifo"]))
    return p, out


def run_bare(duration: float, fifo: bool, spin_us: int, tmp: Path, tag: str) -> dict:
    la0 = loadavg()
    p, out = start_bare(duration, fifo, spin_us, tmp, tag)
    p.wait()
    r = json.loads(out.read_text())
    r["load_start"], r["load_end"] = la0, loadavg()
    return r


# ---- the full run + dashboard + bare loop alongside ---------------------------------------------

def _wait_for(pred, timeout_s: float, what: str, proc=None) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{what}: launcher exited with {proc.returncode}")
        time.sleep(0.05)
    raise RuntimeError(f"timed out waiting for {what}")


def run_full(duration: float, fifo: bool, spin_us: int, tmp: Path, tag: str,
             dash: bool = True, bare_alongside: bool = True, site_path: str | None = None,
             dashes: int = 1) -> dict:
    run_id = f"bench-{tag}-{os.getpid()}"
    runs_dir = tmp / "runs"
    run_dir = runs_dir / run_id
    la0 = loadavg()
    cmd = [PY, "-m", "teleop_net.cli", "run", "--no-dash", "--duration", f"{duration:g}",
           "--profile", "slow_varying", "--run-id", run_id, "--runs-dir", str(runs_dir), "--json"]
    if site_path:
        cmd += ["--site", site_path]
    if not fifo:
        cmd.append("--no-fifo")
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
    out_buf: list[bytes] = []
    reader = threading.Thread(target=lambda: out_buf.append(launcher.stdout.read()), daemon=True)
    reader.start()
    dash_p = None
    dash_ps: list = []
    bare_p = bare_out = None
    sampler = Sampler({})
    ps = ""
    try:
        site = run_dir / "site.toml"
        _wait_for(site.exists, 60, "site.toml", launcher)
        dash_ps = []
        if dash:
            dash_cmd = f"{PY} -m teleop_net.cli dash --site {site}"
            for _ in range(dashes):
                dash_ps.append(subprocess.Popen(
                    ["script", "-q", "-c", dash_cmd, "/dev/null"],
                    stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL, start_new_session=True,
                    env={**os.environ, "COLUMNS": "160", "LINES": "50"}))
            dash_p = dash_ps[0]

        def ready(role):
            p = run_dir / f"{role}.log"
            return p.exists() and "ready" in p.read_text(errors="replace")
        _wait_for(lambda: all(ready(r) for r in ("link", "slave", "master")), 180,
                  "roles ready", launcher)
        for role in ("link", "slave", "master"):
            pids = find_pids([role, "--run-id", run_id])
            if pids:
                sampler.add(role, pids[0])
        if dash:
            _wait_for(lambda: bool(find_pids(["dash", "--site", str(site)])), 30, "dashboard")
            sampler.add("dash", find_pids(["dash", "--site", str(site)])[0])
        sampler.add("launcher", launcher.pid)
        time.sleep(0.8)           # start message is sent 0.3 s after all are alive
        sampler.start()
        if bare_alongside:
            bare_p, bare_out = start_bare(max(duration - 3.0, 1.0), fifo, spin_us, tmp,
                                          f"{tag}-alongside")
            sampler.add("bare", bare_p.pid)
        time.sleep(duration * 0.5)
        ps = subprocess.run(["ps", "-eLo", "pid,tid,cls,rtprio,stat,pcpu,comm"],
                            capture_output=True, text=True).stdout
        if bare_p is not None:
            bare_p.wait()
        # stop sampling before the roles stop (their wind-down is not the run)
        t_end = time.monotonic() + duration + 30
        while time.monotonic() < t_end and launcher.poll() is None:
            s = run_dir / "master.summary.json"
            if s.exists():
                break
            time.sleep(0.1)
        sampler.stop_evt.set()
        launcher.wait(timeout=120)
    finally:
        sampler.stop_evt.set()
        for dp in dash_ps:
            if dp.poll() is not None:
                continue
            try:
                os.killpg(dp.pid, signal.SIGINT)
                dp.wait(5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(dp.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                dp.wait()
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGINT)
            launcher.wait(30)
    reader.join(5)
    la1 = loadavg()
    roles = {}
    for role in ("master", "slave", "link"):
        p = run_dir / f"{role}.summary.json"
        roles[role] = json.loads(p.read_text()) if p.exists() else None
    try:
        fid = json.loads((run_dir / "summary.json").read_text()).get("fidelity") or {}
    except (OSError, ValueError):
        fid = {}
    res = {"run_dir": str(run_dir), "launcher_rc": launcher.returncode, "roles": roles,
           "fidelity": fid,
           "sampler": sampler.result(), "load_start": la0, "load_end": la1,
           "ps_threads": _ps_summary(ps, run_id) if ps else None,
           "delay": delay_errors(run_dir, duration)}
    if bare_out is not None and bare_out.exists():
        res["bare_alongside"] = json.loads(bare_out.read_text())
    return res


def _ps_summary(ps: str, run_id: str) -> dict:
    """Threads per scheduling class and state (snapshot at mid-run, whole machine)."""
    lines = ps.strip().splitlines()[1:]
    cls: dict[str, int] = {}
    running = 0
    for ln in lines:
        f = ln.split(None, 6)
        if len(f) < 7:
            continue
        cls[f[2]] = cls.get(f[2], 0) + 1
        running += f[4].startswith("R")
    return {"threads_total": len(lines), "by_class": cls, "running_R": running}


# ---- delay errors ----------------------------------------------------------------------------

def delay_errors(run_dir: Path, duration: float) -> dict:
    from teleop_net.model.profiles import profile_arrays, profile_from_spec
    out: dict = {}
    t_p, T1, T2 = profile_arrays(profile_from_spec("slow_varying"))
    m = t_p <= duration
    for name, T in (("T1", T1), ("T2", T2)):
        out[f"profile_{name}_p50_ms"] = float(np.percentile(T[m], 50) * 1e3)
        out[f"profile_{name}_p99_ms"] = float(np.percentile(T[m], 99) * 1e3)
    lp = run_dir / "link.npy"
    if lp.exists():
        log = np.load(lp)
        for i, d in enumerate(("m2s", "s2m")):
            L = log[log["dir"] == i]
            s = L[np.isfinite(L["t_sent"])]
            e = (s["t_sent"] - s["t_due"]) * 1e3
            if len(e):
                out[f"link_{d}"] = {"n": int(len(e)), "err_p50_ms": float(np.percentile(e, 50)),
                                    "err_p99_ms": float(np.percentile(e, 99)),
                                    "err_max_ms": float(e.max())}
    # as the receiving loop sees it: ticks where a new sample arrived, rx_age - T(t_send)
    for role, T, d in (("slave", T1, "m2s"), ("master", T2, "s2m")):
        rp = run_dir / f"{role}.npy"
        if not rp.exists():
            continue
        rec = np.load(rp)
        seq, age, t = rec["rx_seq"], rec["rx_age"], rec["t"]
        new = np.zeros(len(seq), bool)
        new[1:] = (seq[1:] != seq[:-1]) & np.isfinite(age[1:]) & np.isfinite(seq[1:])
        if new.sum() < 10:
            continue
        t_send = t[new] - age[new]
        e = (age[new] - np.interp(t_send, t_p, T)) * 1e3
        out[f"rx_{d}"] = {"n": int(new.sum()), "err_p50_ms": float(np.percentile(e, 50)),
                          "err_p99_ms": float(np.percentile(e, 99)),
                          "err_max_ms": float(e.max())}
    return out


# ---- where the time goes: the per-tick calls in-process ----------------------------------------

def _time_calls(fn, n: int) -> dict:
    ts = np.empty(n, np.int64)
    pc = time.perf_counter_ns
    for i in range(n):
        a = pc()
        fn(i)
        ts[i] = pc() - a
    us = ts / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max())}


def tick_costs(n: int = 20000) -> dict:
    from teleop_net.net import codec, transport
    from teleop_net import config
    from teleop_net.kernels.layout import PK_WIDTH, REC_WIDTH, ROLE_MASTER, ROLE_SLAVE
    from teleop_net.kernels.side import side_tick
    from teleop_net.runtime.node import warm_up
    from teleop_net.sim import make_experiment, make_sides
    la0 = loadavg()
    exp = make_experiment("proposed", "slow_varying", "free", 30.0, 0)
    out: dict = {}
    for role, idx in (("master", ROLE_MASTER), ("slave", ROLE_SLAVE)):
        warm_up(idx, exp)
        s = make_sides(exp)[idx]
        rx = np.zeros((256, PK_WIDTH))
        tx = np.zeros(PK_WIDTH)
        rec = np.zeros(REC_WIDTH)
        out[f"side_tick_{role}"] = _time_calls(
            lambda k: side_tick(k * exp.dt, s.state, s.params, rx, 1, tx, rec), n)
    tx = np.random.default_rng(0).normal(size=PK_WIDTH)
    blob = codec.encode_sample(tx, ROLE_MASTER)
    row = np.zeros(PK_WIDTH)
    out["encode_sample"] = _time_calls(lambda k: codec.encode_sample(tx, ROLE_MASTER), n)
    out["decode_sample"] = _time_calls(lambda k: codec.decode_sample(blob, row), n)
    site = config.for_local_run(config.default_site(), f"costs{os.getpid()}")
    with transport.open_session(site, "link") as sess:
        keys = transport.Keys.of(site)
        sub = sess.ring_subscriber(keys.m2s_tx, capacity=8192)
        pub = sess.publisher(keys.m2s_tx, realtime=True)
        for _ in range(1000):
            pub.put(blob)
        time.sleep(0.2)
        sub.drain(8192)

        def put_drain(k):
            pub.put(blob)
        out["zenoh_put (local sub)"] = _time_calls(put_drain, n)
        time.sleep(0.2)
        sub.drain(8192)
        # drain cost with one waiting sample each time
        ts = []
        for _ in range(2000):
            pub.put(blob)
            time.sleep(0.0002)
            a = time.perf_counter_ns()
            sub.drain(256)
            ts.append(time.perf_counter_ns() - a)
        us = np.array(ts) / 1e3
        out["ring drain (1 sample)"] = {"p50_us": float(np.percentile(us, 50)),
                                         "p99_us": float(np.percentile(us, 99)),
                                         "max_us": float(us.max())}
    out["load_start"], out["load_end"] = la0, loadavg()
    return out


# ---- latency probes ----------------------------------------------------------------------------

def probes(n: int, rate: float) -> dict:
    res = {}
    for mode in ("raw", "link"):
        la0 = loadavg()
        p = subprocess.run([PY, "-m", "benchmarks.latency_probe", "--mode", mode, "--n", str(n),
                            "--rate", f"{rate:g}"], capture_output=True, text=True, timeout=600)
        try:
            r = json.loads(p.stdout.strip().splitlines()[-1])
        except (IndexError, ValueError):
            r = {"error": (p.stderr or p.stdout)[-500:]}
        r["load_start"], r["load_end"] = la0, loadavg()
        res[mode] = r
    return res


# ---- report ----------------------------------------------------------------------------------

def machine() -> dict:
    model = cores = "?"
    try:
        lc = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for ln in lc.splitlines():
            if ln.startswith("Model name:"):
                model = ln.split(":", 1)[1].strip()
            if ln.startswith("CPU(s):"):
                cores = ln.split(":", 1)[1].strip()
    except OSError:
        pass
    vers = {}
    for mod, attr in (("numba", "__version__"), ("numpy", "__version__")):
        try:
            vers[mod] = getattr(__import__(mod), attr)
        except ImportError:
            pass
    try:
        from importlib.metadata import version
        vers["eclipse-zenoh"] = version("eclipse-zenoh")
    except Exception:  # noqa: BLE001
        pass
    return {"model": model, "cpus": cores, "kernel": platform.release(),
            "python": platform.python_version(), **vers}


def _med(vals):
    vals = [v for v in vals if v is not None]
    return float(np.median(vals)) if vals else None


def _f(v, spec=".1f"):
    return "n/a" if v is None else format(v, spec)


def summarize(all_res: dict, args) -> dict:
    """Medians over repeats of the numbers the tables show."""
    s: dict = {"machine": all_res["machine"], "duration_s": args.duration,
               "repeats": args.repeats, "modes": {}}
    for mode, reps in all_res["modes"].items():
        m: dict = {}
        keys = ("lateness_p50_us", "lateness_p99_us", "lateness_max_us", "misses", "miss_frac",
                "ticks")
        rows = {"bare alone": [r["bare"] for r in reps],
                "bare alongside": [r["full"].get("bare_alongside") or {} for r in reps],
                "canary (the run's own)": [(r["full"].get("fidelity") or {}).get("canary") or {}
                                           for r in reps],
                "master": [r["full"]["roles"].get("master") or {} for r in reps],
                "slave": [r["full"]["roles"].get("slave") or {} for r in reps]}
        m["lateness"] = {name: {k: _med([x.get(k) for x in xs]) for k in keys}
                         for name, xs in rows.items()}
        m["sched_fifo"] = {name: [x.get("sched_fifo") for x in xs] for name, xs in rows.items()}
        cpu = {}
        for name in ("link", "master", "slave", "dash", "bare", "launcher"):
            vals = [r["full"]["sampler"]["procs"].get(name, {}).get("cpu_per_wall_s")
                    for r in reps]
            thr = [r["full"]["sampler"]["procs"].get(name, {}).get("threads") for r in reps]
            cpu[name] = {"cpu_per_wall_s": _med(vals), "threads": _med(thr)}
            for q in ("main_thread_run_per_s", "main_thread_rq_wait_per_s",
                      "other_threads_run_per_s", "other_threads_rq_wait_per_s"):
                cpu[name][q] = _med([r["full"]["sampler"]["procs"].get(name, {}).get(q)
                                     for r in reps])
        m["cpu"] = cpu
        m["bare_alone_cpu"] = _med([r["bare"].get("cpu_per_wall_s") for r in reps])
        m["runnable_mean"] = _med([r["full"]["sampler"]["runnable_mean"] for r in reps])
        m["runnable_p90"] = _med([r["full"]["sampler"]["runnable_p90"] for r in reps])
        m["runnable_max"] = _med([r["full"]["sampler"]["runnable_max"] for r in reps])
        dl: dict = {}
        for k in ("link_m2s", "link_s2m", "rx_m2s", "rx_s2m"):
            dl[k] = {q: _med([(r["full"]["delay"].get(k) or {}).get(q) for r in reps])
                     for q in ("err_p50_ms", "err_p99_ms", "err_max_ms", "n")}
        for k in ("profile_T1_p50_ms", "profile_T1_p99_ms", "profile_T2_p50_ms",
                  "profile_T2_p99_ms"):
            dl[k] = reps[0]["full"]["delay"].get(k)
        m["delay"] = dl
        m["loads"] = [{"bare": (r["bare"]["load_start"], r["bare"]["load_end"]),
                       "full": (r["full"]["load_start"], r["full"]["load_end"])} for r in reps]
        m["stalls_bare_alone"] = [r["bare"].get("stalls", []) for r in reps]
        m["ps"] = reps[-1]["full"].get("ps_threads")
        s["modes"][mode] = m
    s["probes"] = {}
    for mode in ("raw", "link"):
        reps = [p[mode] for p in all_res["probes"]]
        s["probes"][mode] = {k: _med([r.get(k) for r in reps]) for k in
                             ("one_way_p50_us", "one_way_p90_us", "one_way_p99_us",
                              "one_way_max_us", "received", "n")}
        s["probes"][mode]["loads"] = [(r.get("load_start"), r.get("load_end")) for r in reps]
    s["tick_costs"] = all_res.get("tick_costs")
    return s


def print_tables(s: dict) -> str:
    L = []
    mach = s["machine"]
    L.append(f"Machine: {mach['model']}, {mach['cpus']} CPUs, kernel {mach['kernel']}; "
             f"Python {mach['python']}, eclipse-zenoh {mach.get('eclipse-zenoh')}, "
             f"numba {mach.get('numba')}, numpy {mach.get('numpy')}. "
             f"Duration {s['duration_s']:g} s, repeats {s['repeats']} (medians).")
    L.append("")
    L.append("### 1. Loop lateness at 1 kHz (us) and misses (tick started > 1 period late)")
    L.append("")
    L.append("| sched | loop | ticks | p50 | p99 | max | misses | miss % | target met |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for mode, m in s["modes"].items():
        for name, r in m["lateness"].items():
            ok = (r["lateness_p99_us"] is not None and r["lateness_p99_us"] <= 100
                  and (r["miss_frac"] or 0) <= 1e-3)
            label = {"bare alone": "(a) bare loop alone",
                     "bare alongside": "(c) bare loop during (b)",
                     "canary (the run's own)": "(b) the run's canary",
                     "master": "(b) master", "slave": "(b) slave"}[name]
            L.append(f"| {mode} | {label} | {_f(r['ticks'], '.0f')} | {_f(r['lateness_p50_us'])} "
                     f"| {_f(r['lateness_p99_us'])} | {_f(r['lateness_max_us'])} "
                     f"| {_f(r['misses'], '.0f')} | {_f(None if r['miss_frac'] is None else 100 * r['miss_frac'], '.3f')} "
                     f"| {'yes' if ok else 'no'} |")
    L.append("")
    L.append("Load average (1/5/15 min) at start -> end: " + "; ".join(
        f"{mode}: bare {ld['bare'][0]} -> {ld['bare'][1]}, run {ld['full'][0]} -> {ld['full'][1]}"
        for mode, m in s["modes"].items() for ld in m["loads"]))
    L.append("")
    L.append("### 4. CPU per role during (b) (user+sys s per wall s; threads per process)")
    L.append("")
    L.append("| sched | link | master | slave | dash | bare loop (c) | launcher | bare loop (a) alone | runnable threads mean / p90 / max (machine) |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for mode, m in s["modes"].items():
        c = m["cpu"]

        def cell(n):
            return f"{_f(c[n]['cpu_per_wall_s'], '.2f')} ({_f(c[n]['threads'], '.0f')} thr)"
        L.append(f"| {mode} | {cell('link')} | {cell('master')} | {cell('slave')} | {cell('dash')} "
                 f"| {cell('bare')} | {cell('launcher')} | {_f(m['bare_alone_cpu'], '.2f')} "
                 f"| {_f(m['runnable_mean'], '.1f')} / {_f(m['runnable_p90'], '.0f')} / {_f(m['runnable_max'], '.0f')} |")
    L.append("")
    L.append("Per thread (from /proc/<pid>/task/*/schedstat, s per wall s): the loop thread "
             "(main) on CPU / waiting on a run queue; the process's other threads (zenoh, "
             "writer) on CPU / waiting on a run queue.")
    L.append("")
    L.append("| sched | process | main on CPU | main run-queue wait | others on CPU | others run-queue wait |")
    L.append("|---|---|---|---|---|---|")
    for mode, m in s["modes"].items():
        for n in ("link", "master", "slave", "dash", "bare"):
            c = m["cpu"][n]
            L.append(f"| {mode} | {n} | {_f(c.get('main_thread_run_per_s'), '.3f')} "
                     f"| {_f(c.get('main_thread_rq_wait_per_s'), '.3f')} "
                     f"| {_f(c.get('other_threads_run_per_s'), '.3f')} "
                     f"| {_f(c.get('other_threads_rq_wait_per_s'), '.3f')} |")
    L.append("")
    L.append("### 2. Link delivered-delay error (ms) vs the profile (slow_varying)")
    L.append("")
    L.append("| sched | direction | profile delay p50 / p99 | link t_sent - t_due p50 / p99 / max | receiving loop rx_age - T(t_send) p50 / p99 / max (tick-quantized) |")
    L.append("|---|---|---|---|---|")
    for mode, m in s["modes"].items():
        d = m["delay"]
        for dirn, T in (("m2s", "T1"), ("s2m", "T2")):
            lk, rx = d[f"link_{dirn}"], d[f"rx_{dirn}"]
            L.append(f"| {mode} | {dirn} | {_f(d[f'profile_{T}_p50_ms'])} / {_f(d[f'profile_{T}_p99_ms'])} "
                     f"| {_f(lk['err_p50_ms'], '.3f')} / {_f(lk['err_p99_ms'], '.3f')} / {_f(lk['err_max_ms'], '.2f')} "
                     f"| {_f(rx['err_p50_ms'], '.3f')} / {_f(rx['err_p99_ms'], '.3f')} / {_f(rx['err_max_ms'], '.2f')} |")
    L.append("")
    L.append("### 3. One-way transport latency, zero injected delay (ping-pong RTT/2, us)")
    L.append("")
    L.append("| path | received / sent | p50 | p90 | p99 | max | load start -> end |")
    L.append("|---|---|---|---|---|---|---|")
    pr = s["probes"]
    for mode, label in (("raw", "raw zenoh-python, A <-> B"), ("link", "through `teleop-net link` (constant 0 ms)")):
        r = pr[mode]
        L.append(f"| {label} | {_f(r['received'], '.0f')} / {_f(r['n'], '.0f')} | {_f(r['one_way_p50_us'])} "
                 f"| {_f(r['one_way_p90_us'])} | {_f(r['one_way_p99_us'])} | {_f(r['one_way_max_us'])} "
                 f"| {'; '.join(f'{a} -> {b}' for a, b in r['loads'])} |")
    if pr["raw"]["one_way_p50_us"] is not None and pr["link"]["one_way_p50_us"] is not None:
        L.append(f"| added by the link | | {_f(pr['link']['one_way_p50_us'] - pr['raw']['one_way_p50_us'])} "
                 f"| {_f(pr['link']['one_way_p90_us'] - pr['raw']['one_way_p90_us'])} "
                 f"| {_f(pr['link']['one_way_p99_us'] - pr['raw']['one_way_p99_us'])} | | |")
    tc = s.get("tick_costs")
    if tc:
        L.append("")
        L.append("### Where the time goes: the per-tick calls, timed in-process (us)")
        L.append("")
        L.append("| call | p50 | p99 | max |")
        L.append("|---|---|---|---|")
        for k, v in tc.items():
            if isinstance(v, dict):
                L.append(f"| {k} | {_f(v['p50_us'], '.2f')} | {_f(v['p99_us'], '.2f')} | {_f(v['max_us'], '.1f')} |")
        L.append(f"\n(load {tc['load_start']} -> {tc['load_end']})")
    text = "\n".join(L)
    print(text)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="teleop-net real-time runtime benchmarks (issue 3)")
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per loop/run (30)")
    ap.add_argument("--repeats", type=int, default=1, help="repeats of everything; medians")
    ap.add_argument("--modes", default="fifo,nofifo", help="fifo,nofifo")
    ap.add_argument("--spin-us", type=int, default=200, help="bare loop spin (the roles' 200)")
    ap.add_argument("--probe-n", type=int, default=10000)
    ap.add_argument("--probe-rate", type=float, default=500.0)
    ap.add_argument("--no-dash", action="store_true", help="no dashboard in (b)")
    ap.add_argument("--dashes", type=int, default=1,
                    help="'teleop-net dash' processes watching (b) (the issue's: 2)")
    ap.add_argument("--site", default=None, help="site TOML for the run (b)")
    ap.add_argument("--skip-probes", action="store_true")
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--md-out", default=None)
    ap.add_argument("--keep", action="store_true", help="keep the temporary run folders")
    ap.add_argument("--bare-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-fifo", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.bare_worker:
        return bare_worker(args.duration, not args.no_fifo, args.spin_us, args.out)
    tmp = Path(tempfile.mkdtemp(prefix="tn-bench-"))
    all_res: dict = {"machine": machine(), "modes": {}, "probes": []}
    try:
        print(f"# machine {all_res['machine']}, load {loadavg()}", file=sys.stderr)
        all_res["tick_costs"] = tick_costs()
        for rep in range(args.repeats):
            for mode in args.modes.split(","):
                fifo = mode == "fifo"
                tag = f"{mode}{rep}"
                print(f"# {tag}: bare loop alone ({args.duration:g} s)", file=sys.stderr)
                bare = run_bare(args.duration, fifo, args.spin_us, tmp, tag)
                print(f"# {tag}: full run + dash + bare loop", file=sys.stderr)
                full = run_full(args.duration, fifo, args.spin_us, tmp, tag,
                                dash=not args.no_dash, site_path=args.site,
                                dashes=args.dashes)
                all_res["modes"].setdefault(mode, []).append({"bare": bare, "full": full})
            if not args.skip_probes:
                print(f"# rep {rep}: latency probes", file=sys.stderr)
                all_res["probes"].append(probes(args.probe_n, args.probe_rate))
        if not all_res["probes"]:
            all_res["probes"] = [{"raw": {}, "link": {}}]
        s = summarize(all_res, args)
        text = print_tables(s)
        line = json.dumps(s, default=str)
        print(line)
        if args.json_out:
            Path(args.json_out).write_text(json.dumps(all_res, default=str, indent=1) + "\n")
        if args.md_out:
            Path(args.md_out).write_text(text + "\n")
    finally:
        if args.keep:
            print(f"# kept {tmp}", file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
