"""Attach with no flags: the run registry (``runs/<id>/launcher.json``, ``runs/latest``),
``teleop-net dash`` / ``report`` without ``--site`` / RUN_DIR, and a plain zenoh-python
client that finds a running ``teleop-net run`` from the registry file alone."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from teleop_net import cli

from teleop_net import config

from teleop_net.runtime import runs
from teleop_net.errors import InputError

from proc_helpers import TN, run_cli

# Cold JIT cache on a loaded 2-core machine: the roles compile for ~2 min before they are
# alive, so every wait of the process test is generous.
PROC_TIMEOUT_S = 600
WAIT_S = 300

# The README's client, standalone: only zenoh and msgpack (no teleop_net). Reads the
# registry entry, logs in to the run's router with the run's dash login (a client, as the
# run's own roles are), decodes telemetry until it has one map of every role.
CLIENT = r'''
import json, sys, time
import msgpack, zenoh
reg = json.load(open(sys.argv[1]))
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([reg["endpoint"]]))
login = reg["login"]                      # the run's per-run credentials: user + 0600 file
conf.insert_json5("transport/auth/usrpwd", json.dumps(
    {"user": login["user"], "password": open(login["password_file"]).read().strip()}))
seen = {}
deadline = time.monotonic() + float(sys.argv[2])
with zenoh.open(conf) as s, s.declare_subscriber(reg["key_base"] + "/telemetry/*") as sub:
    while len(seen) < 3 and time.monotonic() < deadline:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        seen[str(sample.key_expr)] = msgpack.unpackb(sample.payload.to_bytes())
print(json.dumps({"seen": seen, "teleop_net_imported": "teleop_net" in sys.modules}))
'''


async def _proc(cmd, cwd, timeout) -> tuple[int, str, str]:
    """``cmd`` in ``cwd``: (returncode, stdout, stderr); killed on timeout or cancel."""
    proc = await asyncio.create_subprocess_exec(
        *cmd, cwd=cwd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
    except BaseException:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        raise
    return proc.returncode, out.decode(), err.decode()


async def _client(entry_path: Path, cwd: Path, wait_s: float) -> dict:
    rc, out, err = await _proc([sys.executable, "-I", "-c", CLIENT, str(entry_path), str(wait_s)],
                               cwd, wait_s + 60)
    assert rc == 0, err[-2000:]
    return json.loads(out)


def _run_failed(run_dir: Path, run_result) -> str:
    """What to say when the run ended before the attach was done."""
    rc, out, err = run_result
    logs = {p.name: p.read_text(errors="replace")[-600:] for p in sorted(run_dir.glob("*.log"))}
    return f"the run ended first (rc {rc}): {err[-1500:]}\nrole logs: {logs}"


@pytest.mark.slow
async def test_dash_and_a_plain_zenoh_client_attach_to_a_run_with_no_flags(tmp_path):
    runs_dir = tmp_path / "runs"            # = the default "runs" in cwd tmp_path
    run = asyncio.create_task(run_cli(
        ["run", "--no-dash", "--no-fifo", "--duration", "10", "--json",
         "--runs-dir", str(runs_dir)], tmp_path, timeout=PROC_TIMEOUT_S))
    latest = runs_dir / "latest" / runs.ENTRY
    t_end = time.monotonic() + WAIT_S
    while not latest.exists():
        assert not run.done(), run.result()
        assert time.monotonic() < t_end, "the launcher never registered its run"
        await asyncio.sleep(0.1)
    entry = json.loads(latest.read_text())
    assert entry["ended_at"] is None and entry["pid"] > 0
    assert entry["endpoint"].startswith("tcp/127.0.0.1:")
    assert entry["key_base"] == f"teleop/{entry['run_id']}"
    assert (runs_dir / "latest").resolve() == runs_dir / entry["run_id"]

    # (a) the dashboard, no --site, no --run-id, no --runs-dir: it finds the run itself;
    # (b) a zenoh-python client given only the registry file. Both while the run goes.
    attach = asyncio.ensure_future(asyncio.gather(
        _proc([*TN, "dash", "--until-telemetry", str(WAIT_S), "--json"], tmp_path,
              PROC_TIMEOUT_S),
        _client(latest, tmp_path, WAIT_S)))
    await asyncio.wait({attach, run}, return_when=asyncio.FIRST_COMPLETED)
    if not attach.done():                     # the run died (e.g. a role's start-up failed)
        attach.cancel()
        await asyncio.gather(attach, return_exceptions=True)
        pytest.fail(_run_failed(runs_dir / entry["run_id"], run.result()))
    (rc, out, err), client = attach.result()
    assert rc == 0, err[-2000:]
    rep = json.loads(out)                               # one JSON object on stdout
    assert rep["ok"] and rep["run_id"] == entry["run_id"]
    assert rep["endpoint"] == entry["endpoint"] and rep["key_base"] == entry["key_base"]
    for role in ("master", "slave", "link"):
        r = rep["roles"][role]
        assert r["n_msgs"] >= 1 and r["alive"] is True, (role, r)
    assert {"P_chan", "P_side_star", "e", "q", "tick"} <= set(rep["roles"]["master"]["fields"])
    assert {"T_m2s", "T_s2m", "m2s_sent"} <= set(rep["roles"]["link"]["fields"])
    assert f"dash: run {entry['run_id']}, zenoh endpoint {entry['endpoint']}" in err

    assert client["teleop_net_imported"] is False
    seen = client["seen"]
    assert set(seen) == {f"{entry['key_base']}/telemetry/{r}" for r in ("master", "slave", "link")}
    for key, d in seen.items():
        role = key.rsplit("/", 1)[-1]
        assert d["role"] == role and isinstance(d["t"], float) and d["v"] >= 1
    assert {"P_chan", "P_chan_star", "E_chan", "safe"} <= set(seen[f"{entry['key_base']}/telemetry/slave"])
    assert len(seen[f"{entry['key_base']}/telemetry/master"]["q"]) == 3
    assert seen[f"{entry['key_base']}/telemetry/link"]["T_m2s"] > 0

    rc, out, err = await run
    assert rc in (0, 3), err[-2000:]                   # 3: completed, not faithful (loaded)
    summary = json.loads(out)                           # --json stdout: exactly one object
    assert summary["completed"] and summary["run_id"] == entry["run_id"]
    assert summary["attach"] == {"endpoint": entry["endpoint"], "key_base": entry["key_base"],
                                 "registry": str(runs_dir / entry["run_id"] / runs.ENTRY),
                                 "site": entry["site"], "login": entry["login"]}
    assert entry["login"]["user"] == "dash"                # a run of the default site logs in
    hint = [ln for ln in err.splitlines() if "attach: teleop-net dash" in ln]
    assert hint and entry["endpoint"] in hint[0] and entry["run_id"] in hint[0]

    # after the end: the entry says so, the dashboard says so (one line, exit 2), and
    # report's default is this run's folder
    ended = json.loads((runs_dir / entry["run_id"] / runs.ENTRY).read_text())
    assert ended["ended_at"] is not None and ended["ok"] is summary["ok"]
    rc, out, err = await run_cli(["dash"], tmp_path, timeout=PROC_TIMEOUT_S)
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert "ended" in err and entry["run_id"] in err and "Traceback" not in err
    assert runs.newest_run_dir(runs_dir)[0] == runs_dir / entry["run_id"]


# ---- the registry, without processes ------------------------------------------------------

def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _entry(runs_dir: Path, run_id: str, *, pid: int, started_at: float, ended_at=None,
           pid_start=None, ok=None, site=None) -> Path:
    d = runs_dir / run_id
    d.mkdir(parents=True, exist_ok=True)
    e = runs.RunEntry(run_id=run_id, key_base=f"teleop/{run_id}", endpoint="tcp/127.0.0.1:1",
                      listen=("tcp/127.0.0.1:1",), site=site, run_dir=str(d), pid=pid,
                      pid_start=pid_start, started_at=started_at, ended_at=ended_at, ok=ok)
    (d / runs.ENTRY).write_text(json.dumps(e.to_json()))
    return d / runs.ENTRY


def _dash(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main(["dash", *argv])
    c = capsys.readouterr()
    return rc, c.out, c.err


def test_stale_or_missing_runs_give_one_line_and_exit_2(tmp_path, capsys):
    rd = tmp_path / "runs"
    rc, out, err = _dash(capsys, "--runs-dir", str(rd))            # nothing registered
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert err.startswith(f"teleop-net: {rd}: launcher.json: no run registered here")

    now = time.time()
    dead = _dead_pid()
    p_killed = _entry(rd, "r-killed", pid=dead, started_at=now - 60)
    _entry(rd, "r-ended", pid=os.getpid(), started_at=now - 120, ended_at=now - 100, ok=True)
    rc, out, err = _dash(capsys, "--runs-dir", str(rd))
    assert rc == 2 and out == "" and err.count("\n") == 1            # one line, no traceback
    assert err.startswith(f"teleop-net: {p_killed}: pid: run r-killed")
    assert f"launcher (pid {dead}) is gone" in err and "no live run" in err

    rc, out, err = _dash(capsys, "--runs-dir", str(rd), "--run-id", "r-ended")
    assert rc == 2 and err.count("\n") == 1
    assert "ended_at: run r-ended" in err and "ended 100 s ago, ok=true" in err

    # a live pid that is not the launcher (pid reused: another start time) is stale too
    me = runs._proc_start(os.getpid())
    if me is not None:
        _entry(rd, "r-reused", pid=os.getpid(), pid_start=me + 1, started_at=now - 10)
        with pytest.raises(InputError, match="r-reused.*is stale"):
            runs.resolve_live(rd)

    # a broken entry does not hide the others; as the named one it is an error naming it
    (rd / "r-broken").mkdir()
    (rd / "r-broken" / runs.ENTRY).write_text("{not json")
    assert "r-broken" not in [e.run_id for e in runs.entries(rd)]
    with pytest.raises(InputError, match=r"r-broken/launcher\.json: launcher\.json: unreadable"):
        runs.resolve_live(rd, "r-broken")


def test_newest_live_run_is_chosen_and_its_site_is_the_runs(tmp_path):
    rd = tmp_path / "runs"
    site = config.for_local_run(config.default_site(), "r-new")
    site_path = rd / "r-new" / "site.toml"
    site_path.parent.mkdir(parents=True)
    site_path.write_text(config.site_to_toml(site))
    now = time.time()
    me = runs._proc_start(os.getpid())
    _entry(rd, "r-old", pid=os.getpid(), pid_start=me, started_at=now - 50)
    _entry(rd, "r-dead", pid=_dead_pid(), started_at=now)          # newer, but stale
    e = runs.register(rd / "r-new", site, site_path)                 # this process: live
    assert (rd / runs.LATEST).is_symlink() and os.readlink(rd / runs.LATEST) == "r-new"
    assert e.endpoint == site.roles.link.listen[0] and e.pid == os.getpid()

    got, others = runs.resolve_live(rd)
    assert got.run_id == "r-new" and [o.run_id for o in others] == ["r-old"]
    s, entry, _ = runs.attach_site(None, None, rd)
    assert entry.run_id == "r-new" and s.run_id == "r-new" and s == site
    assert "--runs-dir" in runs.attach_hint(e, rd) and e.endpoint in runs.attach_hint(e, rd)

    # an entry without a site file is the embedded default site with the entry's run id
    s, entry, _ = runs.attach_site(None, "r-old", rd)
    assert s.run_id == "r-old" and s.zenoh == config.default_site().zenoh
    # an unregistered run id: the embedded site with that id (roles started by hand)
    s, entry, _ = runs.attach_site(None, "by-hand", rd)
    assert entry is None and s.run_id == "by-hand"

    watch = runs.LiveWatch(e, every_s=0.0)
    assert not watch.done()
    ended = runs.mark_ended(e, True)
    assert watch.done() and not runs.is_live(runs.read_entry(ended.path))
    with pytest.raises(InputError, match="r-new.*ended"):
        runs.resolve_live(rd, "r-new")


def test_report_default_is_the_newest_run_folder_with_recordings(tmp_path):
    rd = tmp_path / "runs"
    with pytest.raises(InputError, match="no runs folder"):
        runs.newest_run_dir(rd)
    now = time.time()
    for name, t in (("r1", now - 300), ("r2", now - 200)):
        _entry(rd, name, pid=_dead_pid(), started_at=t, ended_at=t + 20, ok=True)
        (rd / name / "meta.json").write_text("{}")
    _entry(rd, "r3", pid=os.getpid(), started_at=now)                  # running: no meta yet
    os.symlink("r3", rd / runs.LATEST)
    d, newer_live = runs.newest_run_dir(rd)
    assert d == rd / "r2" and [e.run_id for e in newer_live] == ["r3"]
