"""The fidelity verdict of a real-time run (issue 11): tolerances, reasons, exit status."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from teleop_net import config
from teleop_net.config import RealtimeConf
from teleop_net.errors import InputError
from teleop_net.runtime.fidelity import canary_figures, shared_misses, verdict
from teleop_net.cli.runtime import run_exit_status

from proc_helpers import TN, run_cli


def _side(**kw) -> dict:
    base = {"ticks": 10000, "misses": 10, "miss_frac": 0.001, "lateness_p99_us": 300.0,
            "rx_consumed": 9800, "rx_late": 0, "rx_late_max_ms": 0.0,
            "rx_delay_error_p99_ms": 0.99}
    base.update(kw)
    return base


def _roles(**sides) -> dict:
    r = {"master": _side(), "slave": _side(),
         "link": {"counters": {"m2s": {"forwarded_late": 0}, "s2m": {"forwarded_late": 0}},
                  "delay_error_p99_ms": 3.0}}
    r.update(sides)
    return r


def test_a_run_within_tolerances_is_faithful():
    v = verdict(_roles(), RealtimeConf())
    assert v["faithful"] and v["reason"] == ""
    assert v["roles"]["master"]["rx_late_frac"] == 0.0
    assert v["roles"]["link"]["forwarded_late"] == 0
    assert v["tolerances"]["max_miss_frac"] == RealtimeConf().max_miss_frac


@pytest.mark.parametrize("side, kw, words", [
    ("slave", {"miss_frac": 0.2, "misses": 2000}, "slave missed 20.0 % of its deadlines"),
    ("master", {"lateness_p99_us": 45_000.0}, "master tick lateness p99 45.0 ms"),
    ("slave", {"rx_delay_error_p99_ms": 7.5}, "slave saw delays off by 7.50 ms p99"),
    ("master", {"rx_late": 50, "rx_late_max_ms": 12.0}, "master got 50 samples after they were due"),
    ("slave", {"rx_hold_overflow": 7}, "slave dropped 7 samples: its hold was full"),
])
def test_each_tolerance_makes_a_run_unfaithful_with_one_line(side, kw, words):
    v = verdict(_roles(**{side: _side(**kw)}), RealtimeConf())
    assert not v["faithful"]
    assert v["reason"].startswith("not faithful: ") and words in v["reason"]
    assert "\n" not in v["reason"]
    other = "master" if side == "slave" else "slave"
    assert f"{other} " not in v["reason"]


def test_tolerances_come_from_the_site_and_calibration_explains_a_bad_machine(tmp_path):
    site = tmp_path / "s.toml"
    site.write_text('name = "s"\n[realtime]\nmax_miss_frac = 0.5\nmax_lateness_p99_ms = 100\n')
    tol = config.load_site(site).realtime
    slow = _side(miss_frac=0.2, misses=2000, lateness_p99_us=45_000.0)
    assert verdict(_roles(slave=slow), tol)["faithful"]          # looser tolerances
    bad = {"ticks": 1000, "misses": 300, "miss_frac": 0.3, "lateness_p99_us": 80_000.0}
    v = verdict(_roles(slave=slow), RealtimeConf(), calibration=bad)
    assert not v["faithful"] and "the bare loop alone" in v["reason"]
    assert v["calibration"] == bad


@pytest.mark.parametrize("field, value, words", [
    ("max_miss_frac", "2.0", "not a fraction"), ("max_late_frac", "-0.1", "not a fraction"),
    ("max_lateness_p99_ms", "0", "must be finite and > 0"),
    ("max_delay_error_p99_ms", '"x"', "expected a number"),
    ("canary", "1", "expected true or false"), ("affinity", "\"yes\"", "expected true or false"),
    ("link_priority", "100", "outside 0..99")])
def test_bad_tolerances_are_refused_with_one_line(tmp_path, field, value, words):
    site = tmp_path / "s.toml"
    site.write_text(f'name = "s"\n[realtime]\n{field} = {value}\n')
    with pytest.raises(InputError) as e:
        config.load_site(site)
    assert f"realtime.{field}" in str(e.value) and words in str(e.value)


def test_exit_status_separates_unfaithful_from_failed(capsys):
    ok = {"ok": True, "completed": True, "fidelity": {"faithful": True}}
    assert run_exit_status(ok) == 0
    slow = {"ok": False, "completed": True,
            "fidelity": {"faithful": False, "reason": "not faithful: slave missed 9 %"}}
    assert run_exit_status(slow) == 3
    assert capsys.readouterr().err.strip() == "teleop-net run: not faithful: slave missed 9 %"
    failed = {"ok": False, "completed": False, "fidelity": {"faithful": False, "reason": "x"}}
    assert run_exit_status(failed) == 1


def test_calibrate_command_reports_a_bare_loop():
    r = subprocess.run([*TN, "calibrate", "--seconds", "0.3", "--no-fifo", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    st = json.loads(r.stdout)
    assert st["ticks"] == 300 and 0 <= st["misses"] <= 300
    assert st["lateness_p50_us"] <= st["lateness_p99_us"] <= st["lateness_max_us"]
    assert st["sched_fifo"] is False


def test_misses_the_canary_shared_are_the_machines_and_the_rest_the_sides_own():
    P = 1_000_000
    can = np.full(1000, 50_000)
    lat = np.full(1000, 80_000)
    can[100] = 5 * P                            # the machine stalls 5 ms at tick 100
    lat[100:106] = [5.1 * P, 4.2 * P, 3.3 * P, 2.4 * P, 1.5 * P, 0.6 * P]  # the side's catch-up
    lat[300] = 1.6 * P                          # the side alone is late (canary quiet)
    can[500], lat[500] = 0.3 * P, 1.2 * P       # a canary blip too small to excuse it
    lat[700] = 1.3 * P                          # a stall that ended long before
    can[650] = 2 * P
    assert shared_misses(lat, can, P) == (5, 3)
    assert shared_misses(lat, can[:400], P) == (5, 3)   # beyond the canary's ticks: own


def test_verdict_names_the_machine_or_the_side_from_the_canary():
    slow = _side(miss_frac=0.2, misses=2000)
    stalled = {"ticks": 10000, "misses": 1900, "miss_frac": 0.19, "lateness_p99_us": 9000.0,
               "sides": {"slave": {"misses_shared": 1800, "misses_own": 200,
                                   "own_miss_frac": 0.02}}}
    v = verdict(_roles(slave=slow), RealtimeConf(), canary=stalled)
    assert not v["faithful"] and "1800 of its misses shared" in v["reason"]
    assert "the machine stalled" in v["reason"] and "\n" not in v["reason"]
    assert v["roles"]["slave"]["misses_own"] == 200
    assert v["roles"]["slave"]["miss_ratio_vs_canary"] == pytest.approx(0.2 / 0.19)
    assert "sides" not in v["canary"] and v["canary"]["miss_frac"] == 0.19
    quiet = {"ticks": 10000, "misses": 3, "miss_frac": 0.0003, "lateness_p99_us": 150.0,
             "sides": {"slave": {"misses_shared": 3, "misses_own": 1997,
                                 "own_miss_frac": 0.1997}}}
    v = verdict(_roles(slave=slow), RealtimeConf(), canary=quiet)
    assert "this side disturbed itself" in v["reason"]


def test_canary_starts_on_the_runs_start_instant_and_saves_its_lateness(tmp_path):
    start = tmp_path / "start.json"
    out = tmp_path / "canary.lateness_ns.npy"
    t_start = time.time() + 1.0
    p = subprocess.Popen([*TN, "calibrate", "--seconds", "0.2", "--no-fifo", "--json",
                          "--start-file", str(start), "--lateness-out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(0.3)
    start.write_text(json.dumps({"t_start_wall": t_start}))
    so, se = p.communicate(timeout=120)
    t_done = time.time()
    assert p.returncode == 0, se
    assert t_done >= t_start + 0.2                      # waited for the common instant
    assert json.loads(so)["ticks"] == 200 and np.load(out).shape == (200,)
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    r = subprocess.run([*TN, "calibrate", "--seconds", "0.1", "--no-fifo",
                        "--start-file", str(bad)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "t_start_wall" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_the_canaries_together_see_a_stall_of_either_cpu(tmp_path):
    """One canary per CPU: a stall that only one of them saw (one vCPU stalled) still
    makes the sides' misses then the machine's, and the canaries' figures together count
    every tick either of them missed; each one's are in ``per_cpu``."""
    P = 1_000_000
    lat = {0: np.full(1000, 40_000), 1: np.full(1000, 40_000)}
    lat[1][200] = 6 * P                     # CPU 1 stalls 6 ms; the canary on CPU 0 is fine
    lat[0][600] = 3 * P                     # later CPU 0 stalls 3 ms
    for cpu, x in lat.items():
        np.save(tmp_path / f"canary.cpu{cpu}.lateness_ns.npy", x)
        st = {"ticks": 1000, "misses": int((x > P).sum()), "miss_frac": (x > P).mean(),
              "lateness_p99_us": 40.0, "sched_fifo": True, "cpu": cpu}
        (tmp_path / f"canary.cpu{cpu}.json").write_text(json.dumps(st))
    side = np.full(1000, 60_000)
    side[200:206] = [6.1 * P, 5.2 * P, 4.3 * P, 3.4 * P, 2.5 * P, 1.6 * P]   # its timer on CPU 1
    side[900] = 1.5 * P                                                     # its own
    np.save(tmp_path / "master.lateness_ns.npy", side)
    f = canary_figures(tmp_path)
    assert f["misses"] == 2 and f["ticks"] == 1000 and f["miss_frac"] == 0.002
    assert [c["cpu"] for c in f["per_cpu"]] == [0, 1]
    assert [c["misses"] for c in f["per_cpu"]] == [1, 1]
    assert f["sides"]["master"]["misses_shared"] == 6
    assert f["sides"]["master"]["misses_own"] == 1
    # with the CPU 0 canary alone the CPU 1 stall would have been the side's own
    assert shared_misses(side, lat[0], P) == (0, 7)


def test_calibrate_pins_to_a_cpu_and_refuses_one_it_cannot_use(tmp_path):
    cpu = sorted(os.sched_getaffinity(0))[-1]
    r = subprocess.run([*TN, "calibrate", "--seconds", "0.05", "--no-fifo", "--json",
                        "--cpu", str(cpu)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["cpu"] == cpu
    r = subprocess.run([*TN, "calibrate", "--seconds", "0.05", "--no-fifo", "--cpu", "4096"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--cpu" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


HOG = r"""
import os, sys, time
cpu, start, bursts, burst_s = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
os.sched_setaffinity(0, {cpu})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(95))   # above the roles (80) and the link (79)
time.sleep(max(0.0, start - time.time()))
for i in range(bursts):
    t_end = start + i + burst_s
    while time.time() < t_end:
        pass
    time.sleep(max(0.0, start + i + 1 - time.time()))
"""


def _fifo_available() -> str | None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return None
    except (PermissionError, OSError, AttributeError) as e:
        return f"SCHED_FIFO not permitted here: {e}"


@pytest.mark.slow
async def test_a_run_starved_by_a_cpu_hog_says_it_was_not_faithful(tmp_path):
    """Two SCHED_FIFO hogs (one per CPU, priority 95 > the roles' 80 and the link's 79) take 350 ms of
    every second for 4 s of a 7 s run: the run completes, but reports ``ok`` false with
    the reason (the sides' misses) and exits 3."""
    why = _fifo_available()
    if why:
        pytest.skip(why)
    run_id = "hog-" + uuid.uuid4().hex[:6]
    task = asyncio.create_task(run_cli(
        ["run", "--no-dash", "--json", "--duration", "7", "--profile", "constant_200ms",
         "--runs-dir", str(tmp_path), "--run-id", run_id], tmp_path))
    for _ in range(6000):                                   # until the run is going
        await asyncio.sleep(0.05)
        if (tmp_path / run_id / "chunks" / "master-000001.npy").exists() or task.done():
            break
    assert not task.done(), "the run ended before the hog"
    start = time.time() + 0.2
    hogs = [subprocess.Popen([sys.executable, "-c", HOG, str(cpu), str(start), "4", "0.35"])
            for cpu in sorted(os.sched_getaffinity(0))[:2]]
    try:
        rc, out, err = await task
    finally:
        for h in hogs:
            h.wait(timeout=30)
    s = json.loads(out.strip().splitlines()[-1])
    assert s["completed"], s.get("exit_codes")
    assert rc == 3 and not s["ok"] and not s["fidelity"]["faithful"], (rc, s["fidelity"])
    reason = s["fidelity"]["reason"]
    assert "missed" in reason and "\n" not in reason, reason
    assert f"teleop-net run: {reason}" in err
    for side in ("master", "slave"):
        assert s["fidelity"]["roles"][side]["miss_frac"] > s["fidelity"]["tolerances"]["max_miss_frac"]
        # the bare loop beside the run (the canary) was starved as well: the machine's
        f = s["fidelity"]["roles"][side]
        assert f["misses_shared"] > f["misses_own"], f
    assert s["fidelity"]["canary"]["miss_frac"] > s["fidelity"]["tolerances"]["max_miss_frac"]
    assert "the machine stalled" in reason, reason


def test_hold_releases_at_due_and_counts_only_real_lateness():
    """A sample due at its send instant (netem reorder's copies sent at once, a 0 ms
    profile) is on time at the next tick, as in the simulator; one pushed after the tick
    that should have taken it is late, by the ticks it missed."""
    import numpy as np
    from teleop_net.kernels.layout import PK_SEQ, PK_TSEND, PK_WIDTH
    from teleop_net.runtime.node import Hold
    dt = 1e-3
    h = Hold(100, dt, 1.0)
    rx = np.zeros((16, PK_WIDTH))

    def push(seq, t_send, due):
        h.row[:] = 0.0
        h.row[PK_SEQ], h.row[PK_TSEND] = seq, t_send
        h.push(due)
    push(1, 0.010, 0.010)            # at once: due at the send instant
    push(2, 0.010, 0.0125)           # due between ticks
    assert h.pop(0.010, rx) == 0     # never in the tick that sent it
    assert h.pop(0.011, rx) == 1 and rx[0, PK_SEQ] == 1
    assert h.pop(0.012, rx) == 0
    assert h.pop(0.013, rx) == 1 and rx[0, PK_SEQ] == 2
    assert h.late == 0
    push(3, 0.010, 0.014)            # arrives after its tick (0.014) has run
    assert h.pop(0.016, rx) == 1
    assert h.late == 1 and abs(h.late_max_s - 0.002) < 1e-12
    st = h.stats()
    assert st["rx_consumed"] == 3 and st["rx_late"] == 1
    assert abs(st["rx_delay_error_max_ms"] - 2.0) < 1e-9


def test_pinning_moves_only_the_loop_thread():
    import threading
    from teleop_net.runtime.rtloop import pin_loop_thread
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("needs two CPUs")
    seen = {}

    def loop_thread():
        seen["why"] = pin_loop_thread(1)          # the slave: the second CPU
        seen["mine"] = os.sched_getaffinity(0)
    t = threading.Thread(target=loop_thread)
    t.start()
    t.join()
    assert seen["why"] is None and seen["mine"] == {cpus[1]}
    assert sorted(os.sched_getaffinity(0)) == cpus   # the process's other threads stay free
