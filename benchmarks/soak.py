"""Soak benchmark (issue 5, part 4): one long ``teleop-net run`` watched from outside.

Run from the repo root (not in CI)::

    .venv/bin/python -m benchmarks.soak --minutes 10 [--interval 10] [--profile constant_200ms]
                                        [--netem SPEC] [--fifo] [--runs-dir runs]

It starts ``teleop-net run --no-dash --json`` (link, slave, master as processes over
Zenoh; ``--no-fifo`` unless ``--fifo``) for ``--minutes`` minutes and, every ``--interval``
seconds, samples each role's RSS (``/proc/<pid>/status`` VmRSS), CPU time
(``/proc/<pid>/stat`` utime + stime) and its latest telemetry, read over Zenoh with a
``dash`` session of the run (``runs/<id>/site.toml``): tick index, misses, p50/p99 lateness
over the last second, and the recording's size on disk. At the end:

* loop drift: a side's ticks/1000 minus the wall time since the start instant (the tick
  index of its last telemetry against the time it was received; negative = behind);
* memory growth: mean RSS over the last minute minus over the first minute, per role;
* lateness p50 / p99 / max and misses per minute, exact, from the roles' own
  ``<role>.lateness_ns.npy`` (every tick), and the interval samples from telemetry;
* recording size on disk per minute.

Prints a markdown report and writes it with a JSON file into the run folder
(``soak.md``, ``soak.json``); one line ``SOAK_JSON {...}`` on stdout too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

ROLES = ("master", "slave", "link")
CLK_TCK = os.sysconf("SC_CLK_TCK")


def _pid(role: str, run_id: str) -> int | None:
    out = subprocess.run(["pgrep", "-f", f"teleop_net.cli {role} .*--run-id {run_id}"],
                         capture_output=True, text=True).stdout.split()
    return int(out[0]) if out else None


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _cpu_s(pid: int) -> float | None:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / CLK_TCK        # utime, stime
    except (OSError, IndexError, ValueError):
        return None


def _dir_bytes(d: Path) -> int:
    return sum(p.stat().st_size for p in d.rglob("*") if p.is_file())


def _machine() -> str:
    model = "?"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next((ln.split(":", 1)[1].strip() for ln in out.splitlines()
                      if ln.startswith("Model name")), "?")
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


class Telemetry:
    """Latest telemetry per role, with the wall time it was received."""

    def __init__(self):
        self.last: dict[str, tuple[float, dict]] = {}
        self.lock = threading.Lock()

    def on(self, data: bytes, key: str) -> None:
        from teleop_net.net import codec
        try:
            msg = codec.decode_telemetry(data)
        except Exception:  # noqa: BLE001 - a bad snapshot is skipped
            return
        with self.lock:
            self.last[key.rsplit("/", 1)[-1]] = (time.time(), msg)

    def get(self, role: str):
        with self.lock:
            return self.last.get(role)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--interval", type=float, default=10.0, help="sampling period [s]")
    ap.add_argument("--profile", default="constant_200ms")
    ap.add_argument("--netem", default=None)
    ap.add_argument("--fifo", action="store_true", help="let the roles try SCHED_FIFO")
    ap.add_argument("--runs-dir", default="runs")
    ap.add_argument("--run-id", default=None)
    a = ap.parse_args(argv)

    from teleop_net import config

    from teleop_net.net import transport

    duration = a.minutes * 60.0
    run_id = a.run_id or f"soak-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:4]}"
    runs = Path(a.runs_dir).resolve()
    run_dir = runs / run_id
    cmd = [sys.executable, "-m", "teleop_net.cli", "run", "--no-dash", "--json",
           "--duration", str(duration), "--profile", a.profile, "--runs-dir", str(runs),
           "--run-id", run_id]
    if a.netem:
        cmd += ["--netem", a.netem]
    if not a.fifo:
        cmd.append("--no-fifo")
    print(f"soak: {' '.join(cmd[2:])}", file=sys.stderr)
    launcher = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out_chunks: list[str] = []
    err_chunks: list[str] = []
    readers = [threading.Thread(target=lambda: out_chunks.append(launcher.stdout.read()), daemon=True),
               threading.Thread(target=lambda: err_chunks.append(launcher.stderr.read()), daemon=True)]
    for r in readers:
        r.start()

    # wait for the start instant (written by the launcher when it sends the start)
    start_file = run_dir / "start.json"
    while not start_file.exists():
        if launcher.poll() is not None:
            raise SystemExit(f"the run ended before it started: {''.join(err_chunks)[-2000:]}")
        time.sleep(0.1)
    t_start = json.loads(start_file.read_text())["t_start_wall"]
    pids = {r: _pid(r, run_id) for r in ROLES}
    site = config.load_site(run_dir / "site.toml")
    keys = transport.Keys.of(site)
    tel = Telemetry()
    samples: list[dict] = []
    prev_cpu = {r: _cpu_s(p) if p else None for r, p in pids.items()}
    prev_t = time.time()
    with transport.open_session(site, "dash") as sess:
        sess.callback_subscriber(keys.telemetry_all, tel.on)
        next_t = t_start + a.interval
        while launcher.poll() is None:
            time.sleep(max(0.0, min(0.5, next_t - time.time())))
            if time.time() < next_t:
                continue
            next_t += a.interval
            now = time.time()
            row = {"t_s": round(now - t_start, 3), "disk_mb": _dir_bytes(run_dir) / 1e6}
            for r, p in pids.items():
                cpu = _cpu_s(p) if p else None
                rss = _rss_mb(p) if p else None
                row[f"{r}_rss_mb"] = rss
                if cpu is not None and prev_cpu.get(r) is not None:
                    row[f"{r}_cpu_pct"] = 100 * (cpu - prev_cpu[r]) / (now - prev_t)
                prev_cpu[r] = cpu
                last = tel.get(r)
                if last is None:
                    continue
                t_recv, m = last
                if r == "link":
                    row["link_drift_ms"] = 1e3 * (m["t"] - (t_recv - t_start))
                else:
                    row[f"{r}_tick"] = m["tick"]
                    row[f"{r}_drift_ms"] = 1e3 * ((m["tick"] + 1) / 1000 - (t_recv - t_start))
                    row[f"{r}_misses"] = m["misses"]
                    row[f"{r}_late_p50_us"] = m.get("late_p50_us")
                    row[f"{r}_late_p99_us"] = m["late_p99_us"]
                    row[f"{r}_late_max_us"] = m["late_max_us"]
                    row[f"{r}_safe"] = m["safe"]
            prev_t = now
            if row["t_s"] <= duration + 0.5:
                samples.append(row)
                print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v)
                                  for k, v in row.items()}), file=sys.stderr)
    for r in readers:
        r.join(timeout=30)
    out = "".join(out_chunks)
    err = "".join(err_chunks)
    (run_dir / "launcher.err").write_text(err)      # the launcher's stderr, kept for post-mortems
    summary = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    if not summary:
        print(f"soak: the launcher printed no summary (exit {launcher.returncode}); its stderr "
              f"ends: {err[-1500:]}", file=sys.stderr)
    report = analyse(samples, summary, run_dir, duration, a, cmd)
    (run_dir / "soak.json").write_text(json.dumps(report, indent=2, default=str) + "\n")
    md = markdown(report)
    (run_dir / "soak.md").write_text(md)
    print(md)
    print("SOAK_JSON " + json.dumps(report["headline"], default=str))
    return 0 if summary.get("ok") else 1


def _per_minute(lat_ns: np.ndarray) -> list[dict]:
    out = []
    for i in range(0, len(lat_ns), 60_000):
        w = lat_ns[i:i + 60_000] / 1e3
        if len(w) < 1000:
            break
        out.append({"minute": i // 60_000 + 1, "p50_us": float(np.percentile(w, 50)),
                    "p99_us": float(np.percentile(w, 99)), "max_us": float(w.max()),
                    "misses": int(np.sum(w > 1000.0))})
    return out


def analyse(samples, summary, run_dir: Path, duration: float, a, cmd) -> dict:
    rep: dict = {"command": " ".join(["teleop-net"] + cmd[3:]), "machine": _machine(),
                 "minutes": a.minutes, "interval_s": a.interval, "ok": summary.get("ok"),
                 "exit_codes": summary.get("exit_codes"), "samples": samples}
    lat = {}
    for r in ("master", "slave"):
        p = run_dir / f"{r}.lateness_ns.npy"
        if p.exists():
            lat[r] = _per_minute(np.load(p))
    rep["lateness_per_minute"] = lat
    # disk per minute: sampled sizes at whole minutes
    disk = []
    for s in samples:
        m = s["t_s"] / 60.0
        if abs(m - round(m)) * 60 < a.interval / 2 and round(m) >= 1:
            disk.append({"minute": int(round(m)), "disk_mb": s["disk_mb"]})
    rep["disk_per_minute"] = disk
    head: dict = {"ok": summary.get("ok")}
    for r in ROLES:
        rss = [(s["t_s"], s.get(f"{r}_rss_mb")) for s in samples if s.get(f"{r}_rss_mb")]
        first = [v for t, v in rss if t <= 60.0]
        last = [v for t, v in rss if t >= duration - 60.0]
        if first and last:
            head[f"{r}_rss_first_min_mb"] = float(np.mean(first))
            head[f"{r}_rss_last_min_mb"] = float(np.mean(last))
            head[f"{r}_rss_growth_mb"] = float(np.mean(last) - np.mean(first))
            head[f"{r}_rss_growth_mb_per_min"] = head[f"{r}_rss_growth_mb"] / max(a.minutes - 1, 1e-9)
        cpu = [s[f"{r}_cpu_pct"] for s in samples if s.get(f"{r}_cpu_pct") is not None]
        if cpu:
            head[f"{r}_cpu_pct_mean"] = float(np.mean(cpu))
        drift = [s[f"{r}_drift_ms"] for s in samples if s.get(f"{r}_drift_ms") is not None]
        if drift:
            head[f"{r}_drift_ms_last"] = float(drift[-1])
            head[f"{r}_drift_ms_min"] = float(np.min(drift))
            head[f"{r}_drift_ms_max"] = float(np.max(drift))
        rs = (summary.get("roles") or {}).get(r) or {}
        for k in ("ticks", "misses", "miss_frac", "lateness_p50_us", "lateness_p99_us",
                  "lateness_p999_us", "lateness_max_us", "delay_error_p99_ms"):
            if k in rs:
                head[f"{r}_{k}"] = rs[k]
        if r != "link" and rs:
            head[f"{r}_stalls"] = len(rs.get("stalls", []))
            head[f"{r}_safe_episodes"] = len(rs.get("safe_episodes", []))
    for r in ("master", "slave", "link"):
        p = run_dir / f"{r}.npy"
        if p.exists():
            head[f"{r}_npy_mb"] = p.stat().st_size / 1e6
    if disk:
        d = [x["disk_mb"] for x in disk]
        head["disk_mb_per_minute"] = float((d[-1] - d[0]) / max(len(d) - 1, 1)) if len(d) > 1 else d[0]
    head["disk_mb_final"] = _dir_bytes(run_dir) / 1e6
    rep["headline"] = head
    return rep


def _f(v, fmt="{:.1f}"):
    return "-" if v is None else fmt.format(v)


def markdown(rep: dict) -> str:
    h = rep["headline"]
    lines = [f"Command: `{rep['command']}` (sampled every {rep['interval_s']:g} s)",
             f"Machine: {rep['machine']}", f"Run ok: {h.get('ok')}, exit codes {rep['exit_codes']}", ""]
    lines += ["| role | RSS first min [MB] | RSS last min [MB] | growth [MB/min] | CPU [%] | "
              "drift at end [ms] (min / max) | ticks | misses (frac) | lateness p50 / p99 / p99.9 / max [us] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in ROLES:
        lines.append(
            f"| {r} | {_f(h.get(f'{r}_rss_first_min_mb'))} | {_f(h.get(f'{r}_rss_last_min_mb'))} | "
            f"{_f(h.get(f'{r}_rss_growth_mb_per_min'), '{:.2f}')} | {_f(h.get(f'{r}_cpu_pct_mean'))} | "
            f"{_f(h.get(f'{r}_drift_ms_last'), '{:.2f}')} ({_f(h.get(f'{r}_drift_ms_min'), '{:.2f}')} / "
            f"{_f(h.get(f'{r}_drift_ms_max'), '{:.2f}')}) | {h.get(f'{r}_ticks', '-')} | "
            f"{h.get(f'{r}_misses', '-')} ({_f(h.get(f'{r}_miss_frac'), '{:.4f}')}) | "
            f"{_f(h.get(f'{r}_lateness_p50_us'))} / {_f(h.get(f'{r}_lateness_p99_us'))} / "
            f"{_f(h.get(f'{r}_lateness_p999_us'))} / {_f(h.get(f'{r}_lateness_max_us'), '{:.0f}')} |")
    lines += ["", "Per minute (lateness exact from `<role>.lateness_ns.npy`; disk = run folder):", "",
              "| minute | master p50 / p99 / max [us] | master misses | slave p50 / p99 / max [us] | "
              "slave misses | master RSS [MB] | slave RSS [MB] | link RSS [MB] | disk [MB] |",
              "|---|---|---|---|---|---|---|---|---|"]
    lat = rep["lateness_per_minute"]
    disk = {d["minute"]: d["disk_mb"] for d in rep["disk_per_minute"]}
    rss_at = {}
    for s in rep["samples"]:
        m = int(round(s["t_s"] / 60.0))
        if abs(s["t_s"] - 60 * m) < rep["interval_s"] / 2:
            rss_at[m] = s
    for i in range(max((len(v) for v in lat.values()), default=0)):
        row = [str(i + 1)]
        for r in ("master", "slave"):
            x = lat.get(r, [])[i] if i < len(lat.get(r, [])) else None
            row += [f"{x['p50_us']:.0f} / {x['p99_us']:.0f} / {x['max_us']:.0f}" if x else "-",
                    str(x["misses"]) if x else "-"]
        s = rss_at.get(i + 1, {})
        row += [_f(s.get(f"{r}_rss_mb")) for r in ROLES]
        row.append(_f(disk.get(i + 1)))
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", f"Recording on disk: {_f(h.get('disk_mb_per_minute'))} MB/min, "
              f"{_f(h.get('disk_mb_final'))} MB at the end (master.npy {_f(h.get('master_npy_mb'))} MB, "
              f"slave.npy {_f(h.get('slave_npy_mb'))} MB, link.npy {_f(h.get('link_npy_mb'))} MB; "
              "chunks are kept beside the merged files)."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
