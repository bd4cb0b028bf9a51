"""The real-time runtime, as real processes on loopback (and in two network namespaces).

These start ``teleop-net run`` (link, slave and master as child processes over Zenoh) and
check what the run folder and the launcher's summary say.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from teleop_net.kernels.layout import R_Q
from teleop_net.observe.recording import as_plain, read_run
from teleop_net.sim import make_experiment, run_experiment

from proc_helpers import (
    TN, netns_teardown, netns_unavailable, run_cli, torque_beyond_gravity, two_host_netns,
)

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parent.parent


def _summary(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def _completed(rc: int, out: str, err: str) -> dict:
    """The summary of a run that completed; faithful (exit 0) or, on a loaded machine, not
    (exit 3, ok false, the reason: the fidelity verdict is tested in test_fidelity.py).
    These tests check what the run computed, which the receivers' hold makes independent
    of the loops' timing."""
    assert rc in (0, 3), err[-2000:]
    s = _summary(out)
    assert s["completed"], s.get("exit_codes")
    assert s["ok"] == (rc == 0) == s["fidelity"]["faithful"], s["fidelity"]
    return s


def _agrees_with_lockstep(s: dict, profile: str, duration: float, operator=None) -> None:
    """The run's master and slave trajectories against the lockstep run of the same
    experiment. The link plans each sample with the simulator's policy from its send
    stamp and the receiver holds it until due, so every sample reaches the same tick as
    in the simulator: bit for bit the same run, unless a sample arrived after it was due
    (counted per role as ``rx_late``; then within a few mrad)."""
    run = read_run(s["run_dir"])
    sim = run_experiment(make_experiment("proposed", profile, "free", duration, 0,
                                         operator=operator))
    n = min(len(run["slave"]), len(sim.rec_s))
    assert n == int(round(duration * 1000))
    rt_m, rt_s = as_plain(run["master"])[:n], as_plain(run["slave"])[:n]
    dq_m = np.abs(rt_m[:, R_Q:R_Q + 3] - sim.rec_m[:n, R_Q:R_Q + 3]).max()
    dq_s = np.abs(rt_s[:, R_Q:R_Q + 3] - sim.rec_s[:n, R_Q:R_Q + 3]).max()
    late = {r: s["roles"][r]["rx_late"] for r in ("master", "slave")}
    for r in ("master", "slave"):
        rs = s["roles"][r]
        assert rs["rx_consumed"] > 0.5 * n and rs["rx_hold_overflow"] == 0, rs
        if rs["rx_late"] == 0:   # every sample seen at the first tick at or after its due
            assert 0.0 <= rs["rx_delay_error_max_ms"] < 1.0, rs
    assert sum(late.values()) <= 20, late          # a VM hiccup at most, not the rule
    if sum(late.values()) == 0:
        assert dq_m == 0.0 and dq_s == 0.0, (dq_m, dq_s)
    else:
        assert dq_m < 3e-3 and dq_s < 3e-3, (dq_m, dq_s, late)


async def test_constant_delay_run_agrees_with_lockstep(tmp_path):
    """Same profile, constant delays, no jitter: the distributed run is the lockstep run."""
    rc, out, err = await run_cli(["run", "--no-dash", "--no-fifo", "--duration", "4", "--profile",
                               "constant_200ms", "--json", "--runs-dir", str(tmp_path)], tmp_path)
    s = _completed(rc, out, err)
    _agrees_with_lockstep(s, "constant_200ms", 4.0)


async def test_link_polling_its_arrivals_agrees_with_lockstep(tmp_path):
    """``[link] poll_us > 0``: the link plans arrivals on a poll grid instead of as they
    come (the default); the run is still the lockstep run."""
    site = tmp_path / "poll.toml"
    text = (REPO / "teleop_net" / "data" / "local.toml").read_text()
    assert 'order = "fifo"\n' in text
    site.write_text(text.replace('order = "fifo"\n', 'order = "fifo"\npoll_us = 500\n'))
    rc, out, err = await run_cli(["run", "--no-dash", "--no-fifo", "--duration", "3", "--profile",
                                  "constant_200ms", "--site", str(site), "--json",
                                  "--runs-dir", str(tmp_path)], tmp_path)
    s = _completed(rc, out, err)
    _agrees_with_lockstep(s, "constant_200ms", 3.0)


async def test_operator_model_is_the_lockstep_ones(tmp_path):
    """``run --operator``: the real-time master follows the same q_ref(t) as the lockstep
    simulator (one array of human parameters from the experiment), so the run is the
    lockstep run of that operator, and the merged metrics' operator error is its."""
    op = "moves,amp=0.15,move=1,hold=0.5,start=0.2"
    rc, out, err = await run_cli(["run", "--no-dash", "--no-fifo", "--duration", "4", "--profile",
                                  "constant_200ms", "--operator", op, "--json",
                                  "--runs-dir", str(tmp_path)], tmp_path)
    s = _completed(rc, out, err)
    _agrees_with_lockstep(s, "constant_200ms", 4.0, operator=op)
    sim = run_experiment(make_experiment("proposed", "constant_200ms", "free", 4.0, 0, operator=op))
    if sum(s["roles"][r]["rx_late"] for r in ("master", "slave")) == 0:
        assert s["metrics"]["operator_error_rms_rad"] == sim.metrics["operator_error_rms_rad"]
    default = run_experiment(make_experiment("proposed", "constant_200ms", "free", 4.0, 0))
    assert sim.metrics["operator_error_rms_rad"] != default.metrics["operator_error_rms_rad"]


async def test_link_stopped_50ms_changes_no_delay(tmp_path):
    """The link is SIGSTOPped for 50 ms while samples are in flight (the launcher's fault
    injector): the receiving loops still see every sample exactly when it is due, and the
    run is still the lockstep run. The link's own observer copies (``*/rx``) are late by
    up to the stop, which is what its delay error says."""
    rc, out, err = await run_cli(["run", "--no-dash", "--no-fifo", "--duration", "4", "--profile",
                                  "constant_200ms", "--fault", "stop:link@2:0.05", "--json",
                                  "--runs-dir", str(tmp_path)], tmp_path)
    s = _completed(rc, out, err)
    faults = [e["fault"] for e in s["events"] if e.get("event") == "fault"]
    assert faults == ["sigstop", "sigcont"], s["events"]
    assert s["roles"]["link"]["delay_error_max_ms"] >= 40.0, s["roles"]["link"]
    _agrees_with_lockstep(s, "constant_200ms", 4.0)


async def test_sharp_varying_run_stays_passive(tmp_path):
    rc, out, err = await run_cli(["run", "--no-dash", "--no-fifo", "--duration", "6", "--profile",
                               "sharp_varying", "--json", "--runs-dir", str(tmp_path)], tmp_path)
    s = _completed(rc, out, err)
    m = s["metrics"]
    _agrees_with_lockstep(s, "sharp_varying", 6.0)
    sim = run_experiment(make_experiment("proposed", "sharp_varying", "free", 6.0, 0)).metrics
    for k in ("min_P_cm_star", "min_P_cs_star", "min_P_m_star", "min_P_s_star",
              "min_E_cm", "min_E_cs", "min_E_m", "min_E_s"):
        assert m[k] >= -1e-9, (k, m[k])
        assert sim[k] >= -1e-9
    assert m["audit_residual_exact"] <= 1e-9 * max(1.0, m["audit_scale"])


def _pids(pattern: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


async def test_killing_the_slave_puts_the_master_in_safe_state(tmp_path):
    run_id = "kill-" + uuid.uuid4().hex[:6]
    task = asyncio.create_task(run_cli(
        ["run", "--no-dash", "--no-fifo", "--duration", "8", "--profile", "constant_200ms",
         "--json", "--runs-dir", str(tmp_path), "--run-id", run_id], tmp_path))
    pids = []
    for _ in range(600):
        await asyncio.sleep(0.1)
        pids = _pids(f"teleop_net.cli slave .*--run-id {run_id}")
        if pids and (tmp_path / run_id / "chunks" / "slave-000001.npy").exists():
            break
    assert pids, "slave never started"
    os.kill(pids[0], signal.SIGKILL)
    t_kill = time.monotonic()
    rc, out, err = await task
    s = _summary(out)
    assert rc == 1 and not s["ok"]                       # the launcher reports the failure
    assert s["exit_codes"]["slave"] == -signal.SIGKILL
    assert s["exit_codes"]["master"] == 0
    gone = [e for e in s["events"] if e.get("event") == "gone" and e.get("role") == "slave"]
    assert gone, s["events"]
    # (a loaded machine may also show short "no sample for 100 ms" episodes before)
    eps = [e for e in s["safe_state"]["master"] if "slave gone" in e["reason"]]
    assert len(eps) == 1 and "t_exit_s" not in eps[0]     # never resumed: the slave is dead
    # the slave's recording survives up to its last complete chunk (1 s bound)
    slave_rows = np.load(tmp_path / run_id / "slave.npy")
    assert len(slave_rows) % 1000 == 0 and len(slave_rows) >= 1000
    assert np.array_equal(slave_rows["t"], np.arange(len(slave_rows)) * 1e-3)
    assert 0 <= eps[0]["t_enter_s"] - slave_rows["t"][-1] < 1.1
    master = np.load(tmp_path / run_id / "master.npy")
    in_safe = master["safe"] > 0
    assert in_safe.any()
    # safe state: no coupling torque, damping only (the torque beyond gravity compensation,
    # which every controller applies by default, opposes the velocity)
    k = np.where(master["t"] >= eps[0]["t_enter_s"])[0][10:]
    assert in_safe[k].all()
    tau = torque_beyond_gravity(master, "master", k)
    qd = np.stack([master[f"qd{j}"][k] for j in range(3)], 1)
    assert np.all(tau * qd <= 1e-12)
    _ = t_kill


async def test_garbage_on_the_run_keys_is_counted_not_fatal(tmp_path):
    from teleop_net import config
    from teleop_net.net import transport
    run_id = "junk-" + uuid.uuid4().hex[:6]
    task = asyncio.create_task(run_cli(
        ["run", "--no-dash", "--no-fifo", "--duration", "5", "--profile", "constant_200ms",
         "--json", "--runs-dir", str(tmp_path), "--run-id", run_id], tmp_path))
    site_file = tmp_path / run_id / "site.toml"
    for _ in range(600):
        await asyncio.sleep(0.1)
        if (tmp_path / run_id / "chunks" / "master-000001.npy").exists():
            break
    site = config.load_site(site_file)
    keys = transport.Keys.of(site)
    junk = [b"", b"\x00", b"\xff" * 600, b"\x95\x02\x01\x00\xc4\x00\x00", os.urandom(123)]
    # the run's access control lets each key be put only by its role's login, so the junk
    # comes from a second session of each (the logins of the run's own credential files)
    by_role = {"link": (keys.m2s_rx, keys.s2m_rx, keys.m2s_ahead, keys.s2m_ahead),
               "master": (keys.m2s_tx,), "slave": (keys.s2m_tx,)}
    with contextlib.ExitStack() as stack:
        pubs = []
        for role, ks in by_role.items():
            sess = stack.enter_context(transport.open_session(site, role))
            pubs += [sess.publisher(k) for k in ks]
        await asyncio.sleep(0.3)
        for _ in range(20):
            for p in pubs:
                for j in junk:
                    p.put(j)
            await asyncio.sleep(0.02)
    rc, out, err = await task
    s = _completed(rc, out, err)
    assert s["roles"]["master"]["rejected_total"] > 0
    assert s["roles"]["slave"]["rejected_total"] > 0
    assert s["roles"]["link"]["counters"]["m2s"]["undecodable"] > 0


async def test_two_network_namespaces(tmp_path):
    """Master host 10.200.0.1 (link + master + conductor), slave host 10.200.0.2, joined
    by a veth pair; addresses exist only inside the namespaces; torn down after."""
    why = netns_unavailable()
    if why:
        pytest.skip(why)
    tag = uuid.uuid4().hex[:4]
    a, b = f"tna{tag}", f"tnb{tag}"
    va, vb = f"va{tag}", f"vb{tag}"
    run_id = "ns-" + tag
    out_dir = tmp_path / run_id
    procs = []
    try:
        two_host_netns(a, b, va, vb)
        common = ["--run-id", run_id, "--out", str(out_dir), "--duration", "3", "--no-fifo"]
        site_m = str(REPO / "sites" / "two_host_master.toml")
        site_s = str(REPO / "sites" / "two_host_slave.toml")

        def spawn(ns, *args):
            p = subprocess.Popen(["ip", "netns", "exec", ns, *TN, *args], cwd=tmp_path,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            procs.append(p)
            return p
        spawn(a, "link", "--site", site_m, "--profile", "constant_200ms", *common)
        spawn(a, "master", "--site", site_m, *common)
        spawn(b, "slave", "--site", site_s, *common)
        code = (
            "import json,sys; from pathlib import Path; from teleop_net import config;"
            "from teleop_net.runtime.launcher import conduct; from teleop_net.sim import make_experiment;"
            f"site=config.with_overrides(config.load_site({site_m!r}), run_id={run_id!r});"
            "exp=make_experiment('proposed','constant_200ms','free',3.0,0);"
            f"s=conduct(site, exp, Path({str(out_dir)!r}));"
            "print(json.dumps({'ok': s['ok'], 'completed': s['completed'],"
            " 'metrics': s.get('metrics', {})}, default=str))"
        )
        cond = await asyncio.create_subprocess_exec(
            "ip", "netns", "exec", a, sys.executable, "-c", code, cwd=tmp_path,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        out, err = await asyncio.wait_for(cond.communicate(), 240)
        logs = []
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
            logs.append(p.stdout.read().decode(errors="replace")[-800:])
        assert cond.returncode == 0, (err.decode()[-1500:], logs)
        s = json.loads(out.decode().strip().splitlines()[-1])
        assert s["completed"], s
        assert [p.returncode for p in procs] == [0, 0, 0]
        m = s["metrics"]
        assert m["ticks"] == 3000
        assert m["min_P_cs_star"] >= -1e-9 and m["min_P_s_star"] >= -1e-9
        slave = np.load(out_dir / "slave.npy")
        assert np.isfinite(slave["qr0"][500:]).all()       # samples crossed the veth
    finally:
        netns_teardown(procs, a, b)
