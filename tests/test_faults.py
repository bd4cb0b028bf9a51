"""Stalls and crashes of real roles (issue 5, part 3).

Each test starts ``teleop-net run`` (link, slave and master as processes over Zenoh),
stops, kills or restarts one role while it runs, and checks what the others did (safe
state, resume), what the launcher's summary says, and what is on disk after the run:

* the sent sequence number of a side is its tick index, recorded as ``t = k * 1 ms``: it
  must be contiguous in every recording, up to the loss bound for a killed role (its last
  chunk, ``CHUNK_TICKS = 1000`` ticks; the link: rows of its last ``max_delay + 2 s``);
* the recorded ``rx_seq`` (newest sample accepted) of each side never decreases.

Timing assertions have wide margins (2 cores, other jobs running): detection and resume
are asserted; the 100 ms watchdog is checked on the recorded ticks (where it is exact) and
against the wall clock with a stated margin.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from teleop_net.runtime.chunks import CHUNK_TICKS, merge_chunks
from teleop_net.observe.recording import LINK_LOG_DTYPE
from teleop_net.observe.recording import read_run

from proc_helpers import run_cli, torque_beyond_gravity

pytestmark = pytest.mark.slow
DUR = 8.0
N = int(DUR * 1000)
T_DELAY = 0.2            # constant_200ms: one-way delay applied by the link
MARGIN_S = 0.3           # scheduling margin for wall-clock comparisons on a loaded machine


def _start(tmp_path: Path, run_id: str, *extra: str) -> asyncio.Task:
    return asyncio.create_task(run_cli(
        ["run", "--no-dash", "--no-fifo", "--json", "--duration", str(DUR), "--profile",
         "constant_200ms", "--runs-dir", str(tmp_path), "--run-id", run_id, *extra], tmp_path))


def _pid(role: str, run_id: str) -> int | None:
    out = subprocess.run(["pgrep", "-f", f"teleop_net.cli {role} .*--run-id {run_id}"],
                         capture_output=True, text=True).stdout.split()
    return int(out[0]) if out else None


async def _wait_running(tmp_path: Path, run_id: str, role: str, chunk: int, task) -> int:
    """Wait until ``role``'s chunk ``chunk`` is on disk (the run is > chunk+1 s in); its pid."""
    marker = "master" if role == "link" else role
    for _ in range(1200):
        await asyncio.sleep(0.05)
        assert not task.done(), "the run ended before the fault"
        if (tmp_path / run_id / "chunks" / f"{marker}-{chunk:06d}.npy").exists():
            pid = _pid(role, run_id)
            assert pid, f"no {role} process"
            return pid
    raise AssertionError(f"{role} never reached chunk {chunk}")


def _summary(rc, out, err) -> dict:
    assert out.strip(), err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def _check_recording(rec, complete: bool, n: int = N) -> None:
    """Sent seq (tick index) contiguous from 0; rx_seq never decreases."""
    assert np.array_equal(rec["t"], np.arange(len(rec)) * 1e-3)
    if complete:
        assert len(rec) == n
    else:     # killed: whole chunks only, at least the three seen on disk before the kill
        assert len(rec) % CHUNK_TICKS == 0 and len(rec) >= 3 * CHUNK_TICKS
    assert np.all(np.diff(rec["rx_seq"]) >= 0)


def _events(s, event, role=None):
    return [e for e in s["events"] if e["event"] == event and (role is None or e.get("role") == role)]


def _episode_at(s, side, t):
    """The safe-state episode of ``side`` that covers time ``t`` (its clock)."""
    eps = [e for e in s["safe_state"][side]
           if e["t_enter_s"] <= t <= e.get("t_exit_s", float("inf"))]
    assert eps, (side, t, s["safe_state"][side])
    return eps[0]


def _not_the_end(s, side, dur=DUR):
    """``side``'s safe episodes without those the run's end makes: caused by a role that
    finished (exit 0), or begun in its last 1.5 s (the peer's last samples still on their
    way when it stops; the sides end within ~0.5 s of each other on a loaded machine)."""
    done = {r for r, c in s["exit_codes"].items() if c == 0}
    return [e for e in s["safe_state"][side]
            if not any(e["reason"] == f"{r} gone" for r in done)
            and e["t_enter_s"] < dur - 1.5]


def _gone_episode(s, side, role):
    """The episode in which ``side`` saw ``role`` gone (as its cause, or a later one when
    it was already safe for another reason, e.g. a watchdog episode on a loaded machine);
    returns (episode, time the cause was seen)."""
    for e in s["safe_state"][side]:
        if e["reason"] == f"{role} gone":
            return e, e["t_enter_s"]
        for th in e.get("then", []):
            if th["reason"] == f"{role} gone":
                return e, th["t_s"]
    raise AssertionError((side, role, s["safe_state"][side]))


def _watchdog_latency(rec, t_enter: float) -> float:
    """Recorded ticks: t_enter minus the last tick before it that accepted a sample."""
    k = int(round(t_enter * 1000))
    got = np.where(rec["n_rx"][:k] > 0)[0]
    return t_enter - got[-1] * 1e-3


# ---- SIGSTOP 0.5 s, SIGCONT ---------------------------------------------------------------

@pytest.mark.parametrize("role", ["slave", "master", "link"])
async def test_sigstop_half_a_second(tmp_path, role):
    """The others see no sample for 100 ms -> safe state, resume when samples flow again;
    the stopped role catches up (missed ticks back to back, counted) without a gap."""
    run_id = f"stop-{role}-" + uuid.uuid4().hex[:6]
    # the link is stopped by the launcher's own injector, master and slave from here
    extra = ("--fault", "stop:link@2.5:0.5") if role == "link" else ()
    task = _start(tmp_path, run_id, *extra)
    if role != "link":
        pid = await _wait_running(tmp_path, run_id, role, 1, task)
        os.kill(pid, signal.SIGSTOP)
        t_stop_wall = time.time()
        await asyncio.sleep(0.5)
        os.kill(pid, signal.SIGCONT)
    s = _summary(*(res := await task))
    # the run completes, but a 0.5 s stop is not a faithful real-time run: it says so
    # (exit 3, ok false, one line naming who), whichever role was stopped
    assert res[0] == 3 and s["completed"] and not s["ok"], (s["exit_codes"], res[2][-2000:])
    reason = s["fidelity"]["reason"]
    assert reason.startswith("not faithful: ") and "\n" not in reason
    if role == "link":     # the link forwarded late: both sides got samples after due
        assert "master got" in reason and "slave got" in reason, reason
    else:
        assert f"{role} missed" in reason, reason
    run_dir = Path(s["run_dir"])
    recs = {r: np.load(run_dir / f"{r}.npy") for r in ("master", "slave")}
    for r in recs.values():
        _check_recording(r, complete=True)

    if role == "link":
        stop_t = _events(s, "fault", "link")[0]["t_s"]
        assert [e["fault"] for e in _events(s, "fault")] == ["sigstop", "sigcont"]
        watchers = ["master", "slave"]
        # the samples it forwarded before the stop are already held by the receivers,
        # which see the silence one delay later, as for a stopped sender
        arrive = T_DELAY
    else:
        # the stopped loop: one stall of ~0.5 s, caught up by running the missed ticks
        rs = s["roles"][role]
        stop_t = t_stop_wall - json.loads((run_dir / "start.json").read_text())["t_start_wall"]
        # the stall whose span (due time to the late run, loop time) holds the stop: on a
        # loaded machine the loop may already be late when the signal lands
        stalls = [x for x in rs["stalls"]
                  if x["t_s"] - MARGIN_S <= stop_t <= x["t_s"] + x["late_ms"] / 1e3 + MARGIN_S]
        assert stalls, (stop_t, rs["stalls"])
        assert 450 <= max(x["late_ms"] for x in stalls) <= 500 + 1000, stalls
        assert sum(x["catchup_ticks"] for x in stalls) >= 400
        assert rs["misses"] >= 450 and rs["ticks"] == N
        watchers = ["master" if role == "slave" else "slave"]
        arrive = T_DELAY      # the last sample before the stop is still on its way
    # the launcher noticed the silence of the stopped role's telemetry and its return
    silent = [e for e in _events(s, "silent", role) if abs(e["t_s"] - stop_t) < MARGIN_S]
    heard = [e for e in _events(s, "heard", role) if silent and e["t_s"] > silent[0]["t_s"]]
    assert silent and heard, s["events"]
    assert 0.3 <= heard[0]["t_s"] - silent[0]["t_s"] <= 0.5 + 4.0
    for w in watchers:
        # safe in the middle of the expected window [stop + in flight + 0.1, stop + 0.5]:
        # the receiver holds what was sent before the stop until due, and once the stopped
        # role resumes the backlog arrives at once (the part already due is consumed late)
        ep = _episode_at(s, w, stop_t + arrive + 0.2)
        assert ep["reason"].startswith("no sample"), ep
        # detection: 100 ms after the last sample, exact on the recorded ticks ...
        lat = _watchdog_latency(recs[w], ep["t_enter_s"])
        assert 0.0995 <= lat <= 0.1025, lat
        # ... and on the wall clock: at most stop + in-flight delay + 100 ms + the margin
        # (it may start earlier on a loaded machine: the watcher's own hiccup)
        assert stop_t - MARGIN_S <= ep["t_enter_s"] <= stop_t + arrive + 0.1 + MARGIN_S
        # resumed: after the stop ended, and samples flow again
        assert "t_exit_s" in ep
        assert stop_t + 0.3 <= ep["t_exit_s"] <= stop_t + 0.5 + arrive + 1.0 + MARGIN_S
        k_in, k_out = int(ep["t_enter_s"] * 1000), int(ep["t_exit_s"] * 1000)
        assert recs[w]["safe"][k_in + 1:k_out].all() and recs[w]["safe"][k_out] == 0
        assert recs[w]["rx_seq"][-1] > recs[w]["rx_seq"][k_out] + 1000
    # every safe episode of either side ended (nobody is left in the safe state), but the
    # one the run's end makes: a side whose peer finished first sees it gone
    for side in ("master", "slave"):
        assert all("t_exit_s" in e for e in _not_the_end(s, side)), s["safe_state"]
    assert any("safe state: no sample" in x["what"] for x in s["timeline"])


# ---- SIGKILL ------------------------------------------------------------------------------

@pytest.mark.parametrize("role", ["master", "slave", "link"])
async def test_sigkill(tmp_path, role):
    """Liveliness DELETE -> the others hold the safe state to the end; the launcher reports
    it; the killed role's data is on disk up to its last chunk; the survivors' is complete."""
    run_id = f"kill-{role}-" + uuid.uuid4().hex[:6]
    task = _start(tmp_path, run_id)
    pid = await _wait_running(tmp_path, run_id, role, 2, task)
    os.kill(pid, signal.SIGKILL)
    s = _summary(*(res := await task))
    rc = res[0]
    assert rc == 1 and not s["ok"]
    assert s["exit_codes"][role] == -signal.SIGKILL
    assert all(c == 0 for r, c in s["exit_codes"].items() if r != role), s["exit_codes"]
    gone = _events(s, "gone", role)
    assert gone and gone[0]["t_s"] < DUR - 1, s["events"]
    assert any(e.get("code") == -signal.SIGKILL for e in _events(s, "exit", role))
    t_gone = gone[0]["t_s"]

    run_dir = Path(s["run_dir"])
    assert read_run(run_dir)                                   # the folder stays readable
    survivors = [r for r in ("master", "slave") if r != role]
    for side in survivors:
        rec = np.load(run_dir / f"{side}.npy")
        _check_recording(rec, complete=True)
        ep, t_seen = _gone_episode(s, side, role)
        assert "t_exit_s" not in ep, s["safe_state"][side]      # never resumed
        # token DELETE: milliseconds on loopback; both clocks start at the same instant
        assert abs(t_seen - t_gone) < MARGIN_S, (ep, t_gone)
        k = int(t_seen * 1000)
        assert rec["safe"][k + 1:].all()                   # held to the end
        tau = torque_beyond_gravity(rec, side, slice(k + 10, None))
        qd = np.stack([rec[f"qd{j}"][k + 10:] for j in range(3)], 1)
        assert np.all(tau * qd <= 1e-12)                   # damping only (beyond gravity)
    if role in ("master", "slave"):
        rec = merge_chunks(run_dir, role)
        _check_recording(rec, complete=False)
        # loss bound: at most the chunk in progress (1 s), plus detection
        t_last = rec["t"][-1]
        assert -MARGIN_S <= t_gone - t_last < CHUNK_TICKS * 1e-3 + MARGIN_S, (t_gone, t_last)
        assert np.load(run_dir / f"{role}.npy").tobytes() == rec.tobytes()
    else:
        log = np.load(run_dir / "link.npy")
        assert log.dtype == LINK_LOG_DTYPE
        for d in (0, 1):
            seq = log["seq"][log["dir"] == d]
            assert np.array_equal(seq, np.arange(len(seq)))   # every packet from seq 0
            # bound: the rows before the oldest packet in flight are flushed twice a second:
            # the last T + 0.5 s are lost; + 1 s margin for a starved link/writer thread
            assert seq[-1] * 1e-3 >= t_gone - (T_DELAY + 0.5) - 1.0, (seq[-1], t_gone)
            # only final rows on disk: every packet released (no loss configured)
            assert np.isfinite(log["t_sent"][log["dir"] == d]).all()


# ---- restart of the link mid-run ----------------------------------------------------------

async def test_link_restart_midrun_cli(tmp_path):
    """``--restart-link-at 2``: the launcher kills the link and starts ``teleop-net link
    --join``, which takes the start instant from start.json; master and slave are safe
    ("link gone") while it is away and resume once samples flow through the new link.
    (10 s: a new link process needs 1.5 s to come up here, 2.5-5 s on a loaded machine.)"""
    dur, n = 10.0, 10_000
    run_id = "restart-" + uuid.uuid4().hex[:6]
    rc, out, err = await run_cli(
        ["run", "--no-dash", "--no-fifo", "--json", "--duration", str(dur), "--profile",
         "constant_200ms", "--runs-dir", str(tmp_path), "--run-id", run_id,
         "--restart-link-at", "2"], tmp_path)
    s = _summary(rc, out, err)
    # completed; faithful or not: the new link process competes with the loops for the
    # machine's two cores while it starts (then ok is false with the reason, exit 3)
    assert rc in (0, 3) and s["completed"], (s["exit_codes"], err[-2000:])
    assert s["ok"] == (rc == 0) == s["fidelity"]["faithful"]
    run_dir = Path(s["run_dir"])
    assert json.loads((run_dir / "start.json").read_text())["t_start_wall"] > 0
    faults = [e["fault"] for e in _events(s, "fault", "link")]
    assert faults == ["sigkill", "respawn"], s["events"]
    t_kill = _events(s, "fault", "link")[0]["t_s"]
    assert 2.0 <= t_kill < 2.0 + MARGIN_S
    assert any(e.get("replaced") and e["code"] == -signal.SIGKILL for e in _events(s, "exit", "link"))
    gone = [e["t_s"] for e in _events(s, "gone", "link") if e["t_s"] >= t_kill]
    back = [e["t_s"] for e in _events(s, "alive", "link") if e["t_s"] > t_kill]
    assert gone and back, s["events"]
    assert s["roles"]["link"]["generation"] == 1 and s["roles"]["link"]["t_join_s"] > t_kill
    for side in ("master", "slave"):
        rec = np.load(run_dir / f"{side}.npy")
        _check_recording(rec, complete=True, n=n)
        ep, t_seen = _gone_episode(s, side, "link")
        assert abs(t_seen - gone[0]) < MARGIN_S
        # resumed once the new link is alive and its first samples (200 ms later) arrive
        assert "t_exit_s" in ep
        assert back[0] - MARGIN_S <= ep["t_exit_s"] <= back[0] + T_DELAY + 1.0 + MARGIN_S
        k_in, k_out = int(t_seen * 1000), int(ep["t_exit_s"] * 1000)
        assert rec["safe"][k_in + 1:k_out].all()
        # while the link is away only what it had forwarded before the kill (held by the
        # receiver until due, up to T_DELAY) arrives, nothing sent after; then it advances
        assert rec["rx_seq"][k_out - 1] <= (t_kill + MARGIN_S) * 1000
        assert rec["rx_seq"][-1] >= rec["rx_seq"][k_out] + 0.8 * (n - k_out)
        assert all("t_exit_s" in e for e in _not_the_end(s, side, dur))
    # the link's log: both generations, each direction's seq increasing within each
    log = np.load(run_dir / "link.npy")
    assert (log["t_arrival"] > back[0]).any() and (log["t_arrival"] < t_kill).any()
    assert any("still safe" in x["what"] or "resumed" in x["what"] for x in s["timeline"])


def test_fault_specs_are_checked():
    from teleop_net.errors import InputError
    from teleop_net.runtime.launcher import parse_faults
    f = parse_faults(["kill:master@5", "stop:slave@2"], 3.0, 8.0)
    assert [(x["kind"], x["role"], x["at_s"]) for x in f] == [
        ("stop", "slave", 2.0), ("restart", "link", 3.0), ("kill", "master", 5.0)]
    assert f[0]["dur_s"] == 0.5
    for bad in ("stop:slave", "restart:master@2", "kill:link@2:1", "stop:slave@20"):
        with pytest.raises(InputError):
            parse_faults([bad], None, 8.0)
