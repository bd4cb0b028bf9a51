"""Trust on one host: per-role credentials, per-run secrets of the default run, safe names.

Fast tests: what a site with ``[auth]`` must say (a dictionary, one password per role),
which session gets which secret, the per-run credential files (modes, contents) and the
site the launcher hands its roles (no password in it), ``run_id`` names.

Slow test: a real ``teleop-net run`` of the default site while strangers on the same host
try what the issue-13 attacker did (connect to the hub, find the run with a liveliness
``get`` on ``**``, put 50 forged samples on ``m2s/rx`` and ``m2s/ahead``): one with no
credential, one logging in as ``link`` with a wrong password; and, as the control that
shows the route is open to a real login, a process with the run's ``dash`` login: it sees
the roles, and its forged puts are dropped by the per-role access control. Nothing forged
reaches the slave (its recorded ``rx_seq`` and rejection counters).
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from teleop_net.net import zenoh_config
from teleop_net import config
from teleop_net.errors import InputError
from teleop_net.runtime import credentials

from proc_helpers import TN

HUGE_SEQ = 1e9


def _site(tmp_path, text):
    p = tmp_path / "site.toml"
    p.write_text('name = "x"\n' + text)
    return p


# ---- run_id --------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", ["..", ".", "a/b", "/abs", "-x", ".hidden", "_x", "x" * 65,
                                 "", "a b", "a\nb", "é"])
def test_run_id_must_be_a_safe_name(tmp_path, bad):
    p = _site(tmp_path, f"run_id = {json.dumps(bad)}\n")
    with pytest.raises(InputError) as ei:
        config.load_site(p)
    assert ei.value.what == "run_id" and "\n" not in str(ei.value), ei.value
    with pytest.raises(InputError) as ei:
        config.with_overrides(config.default_site(), run_id=bad)
    assert ei.value.what == "run_id"


@pytest.mark.parametrize("good", ["r1", "20261216-132037-7323", "a.b_c-d", "0", "x" * 64])
def test_safe_run_ids_are_accepted(good):
    assert config.with_overrides(config.default_site(), run_id=good).run_id == good


def test_run_with_unsafe_run_id_is_one_line_exit_2_and_makes_no_folder(tmp_path):
    r = subprocess.run([*TN, "run", "--run-id", "..", "--duration", "1", "--no-dash",
                        "--runs-dir", str(tmp_path / "runs")], capture_output=True, text=True,
                       timeout=600, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "run_id" in lines[0] and "'..'" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


# ---- [auth]: one credential per role, a dictionary --------------------------------------------

@pytest.mark.parametrize("text, field, why", [
    ('[auth]\nuser = "{role}"\npassword_file = "{role}.pw"\n', "auth.dictionary_file", "missing"),
    ('[auth]\nuser = "{role}"\npassword = "pw"\ndictionary_file = "d"\n', "auth.password",
     "shared by roles master, slave, link, dash, router"),
    ('[auth]\nuser = "{role}"\npassword_file = "all.pw"\ndictionary_file = "d"\n',
     "auth.password_file", "{role}"),
    ('[auth]\nuser = "tn"\npassword_file = "{role}.pw"\ndictionary_file = "d"\n', "auth.user",
     "every role logs in as itself"),
    ('[auth]\nuser = "{role}"\npassword = "a"\npassword_file = "{role}.pw"\n'
     'dictionary_file = "d"\n', "auth.password_file", "not both"),
    ('[auth]\nuser = "{role}"\ndictionary_file = "d"\n' + "".join(
        f'[roles.{r}.auth]\npassword = "same"\n' for r in ("master", "slave", "link", "dash",
                                                          "router")),
     "roles.master.auth.password", "shared by roles master, slave, link, dash, router"),
])
def test_auth_site_errors(tmp_path, text, field, why):
    p = _site(tmp_path, text)
    with pytest.raises(InputError) as ei:
        config.load_site(p)
    e = ei.value
    assert e.where == str(p) and e.what == field and why in e.why and "\n" not in str(e), e


def test_router_site_without_dictionary_cli_exit_2(tmp_path):
    p = _site(tmp_path, '[roles.router]\nmode = "router"\nlisten = ["tcp/127.0.0.1:0"]\n'
                        '[auth]\nuser = "{role}"\npassword_file = "{role}.pw"\n')
    r = subprocess.run([*TN, "router", "--site", str(p)], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()
    assert len(line) == 1 and "auth.dictionary_file" in line[0] and str(p) in line[0], r.stderr


def test_each_session_gets_its_own_password_and_only_acceptors_the_dictionary(tmp_path):
    for r in config.ROLES:
        (tmp_path / f"{r}.pw").write_text(f"pw-of-{r}\n")
    (tmp_path / "users.txt").write_text("".join(f"{r}:pw-of-{r}\n" for r in config.ROLES))
    p = _site(tmp_path, '[zenoh]\nmode = "client"\nconnect = ["tcp/127.0.0.1:7447"]\n'
                        '[roles.router]\nmode = "router"\nlisten = ["tcp/127.0.0.1:7447"]\n'
                        '[roles.slave.auth]\npassword = "own-inline"\n'
                        '[auth]\nuser = "{role}"\npassword_file = "{role}.pw"\n'
                        'dictionary_file = "users.txt"\n[acl]\nenabled = true\n')
    site = config.load_site(p)
    for role in config.ROLES:
        config.check_files(site, role)
        u = zenoh_config.zenoh_config_dict(site, role)["transport"]["auth"]["usrpwd"]
        want = "own-inline" if role == "slave" else f"pw-of-{role}"
        assert u["user"] == role and u["password"] == want
        assert ("dictionary_file" in u) == (role == "router"), (role, u)
    assert "access_control" in zenoh_config.zenoh_config_dict(site, "router")
    assert "pw-of" not in config.site_to_toml(site)          # the site names files only
    (tmp_path / "link.pw").unlink()                          # a client needs only its own file
    config.check_files(site, "master")
    with pytest.raises(InputError) as ei:
        config.check_files(site, "link")
    assert ei.value.what == "auth.password_file" and "link.pw" in ei.value.why


# ---- per-run credentials of the default run ----------------------------------------------------

def test_run_credentials_are_private_fresh_and_outside_the_run_folder(tmp_path):
    d = credentials.make("r1")
    try:
        assert stat.S_IMODE(d.stat().st_mode) == 0o700
        pws = {}
        for r in config.ROLES:
            f = d / f"{r}.pw"
            assert stat.S_IMODE(f.stat().st_mode) == 0o600
            pws[r] = f.read_text().strip()
            assert len(pws[r]) >= 32
        assert len(set(pws.values())) == len(pws)            # one secret per role
        dic = d / credentials.DICTIONARY
        assert stat.S_IMODE(dic.stat().st_mode) == 0o600
        assert dic.read_text().splitlines() == [f"{r}:{pws[r]}" for r in config.ROLES]
        d2 = credentials.make("r1")
        assert d2 != d and (d2 / "link.pw").read_text() != (d / "link.pw").read_text()
        credentials.remove(d2)

        base = config.for_local_run(config.default_site(), "r1")
        assert credentials.is_open_local(base)
        site = credentials.secure_local(base, d)
        assert not credentials.is_open_local(site)
        hub = base.roles.link.listen[0]
        assert site.role("router") == ("router", (hub,), ())
        for r in ("master", "slave", "link", "dash"):
            assert site.role(r) == ("client", (), (hub,))
            config.check_files(site, r)
        text = config.site_to_toml(site)
        assert not any(pw in text for pw in pws.values())   # runs/<id>/site.toml: paths only
        assert config.parse_site(text) == site
        assert not str(d).startswith(str(Path.cwd() / "runs"))
    finally:
        credentials.remove(d)
    assert not d.exists()


# ---- slow: a stranger on the host tries to publish into a default run --------------------------

# A process on the same host. argv: endpoint, key_base, user ('' = no credential), password,
# seq0. Opens a zenoh session to the hub (as a peer when it has no credential, as a client
# logging in otherwise), asks liveliness for '**' and for the run's alive/*, puts 50
# forged samples (sequence numbers from seq0) on m2s/rx and m2s/ahead, prints one JSON line.
STRANGER = r"""
import json, sys, time
import zenoh
from teleop_net.net import codec
from teleop_net.kernels.layout import PK_SEQ, PK_WIDTH, ROLE_MASTER
import numpy as np
ep, base, user, password, seq0 = sys.argv[1:6]
res = {"opened": False, "error": None, "alive": [], "routers": 0, "peers": 0, "sent": 0}
c = {"mode": "peer" if not user else "client", "connect": {"endpoints": [ep]},
     "listen": {"endpoints": ["tcp/127.0.0.1:0"] if not user else []},
     "scouting": {"multicast": {"enabled": False}}}
if user:
    c["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
try:
    s = zenoh.open(zenoh.Config.from_json5(json.dumps(c)))
    res["opened"] = True
    time.sleep(0.5)
    for k in ("**", base + "/alive/*"):   # the attacker's query, and the run's own keys
        res["alive"] += [str(r.ok.key_expr) for r in s.liveliness().get(k, timeout=1.0)
                         if r.ok is not None]
    res["routers"] = len(list(s.info.routers_zid()))
    res["peers"] = len(list(s.info.peers_zid()))
    row = np.zeros(PK_WIDTH)
    for i in range(50):
        row[PK_SEQ] = float(seq0) + i
        blob = codec.encode_sample(row, ROLE_MASTER)
        s.put(base + "/m2s/rx", blob)
        s.put(base + "/m2s/ahead", codec.encode_ahead(blob, 0.0))
        res["sent"] += 1
        time.sleep(0.002)
    time.sleep(0.3)
    s.close()
except Exception as e:
    res["error"] = " ".join(str(e).split())[:300]
print(json.dumps(res), flush=True)
"""


def _stranger(entry, user="", password="", seq0=HUGE_SEQ):
    r = subprocess.run([sys.executable, "-c", STRANGER, entry["endpoint"], entry["key_base"],
                        user, password, str(seq0)], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert lines, r.stdout[-1000:] + r.stderr[-2000:]
    return json.loads(lines[-1])


@pytest.mark.slow
def test_a_stranger_on_the_host_cannot_publish_into_a_default_run(tmp_path):
    runs_dir = tmp_path / "runs"
    run = subprocess.Popen([*TN, "run", "--no-dash", "--no-fifo", "--duration", "8", "--json",
                            "--runs-dir", str(runs_dir), "--profile", "constant_200ms"],
                           cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        latest = runs_dir / "latest"
        t_end = time.monotonic() + 300
        while not (latest / "chunks" / "slave-000001.npy").exists():   # 1 s into the run
            assert run.poll() is None, run.communicate()[1].decode()[-3000:]
            assert time.monotonic() < t_end, "the run never got going"
            time.sleep(0.05)
        entry = json.loads((latest / "launcher.json").read_text())
        login = entry["login"]
        secrets_dir = Path(login["password_file"]).parent
        assert login["user"] == "dash" and stat.S_IMODE(secrets_dir.stat().st_mode) == 0o700
        assert not secrets_dir.is_relative_to(runs_dir)
        assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in secrets_dir.iterdir())
        pws = [ln.split(":", 1)[1] for ln in
               (secrets_dir / credentials.DICTIONARY).read_text().splitlines()]
        dash_pw = Path(login["password_file"]).read_text().strip()

        nobody = _stranger(entry)
        wrong = _stranger(entry, "link", "not-the-password", 2 * HUGE_SEQ)
        insider = _stranger(entry, "dash", dash_pw, 3 * HUGE_SEQ)
        out, err = run.communicate(timeout=300)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    # 3: completed but not faithful (the strangers' start-up loads a busy 2-core machine);
    # fidelity is not what this test is about
    assert run.returncode in (0, 3), err.decode()[-3000:]
    summary = json.loads(out)
    assert summary["completed"], summary.get("exit_codes")
    # no credential: its session opens (a peer retries in the background) but no one lets
    # it in: it finds no run, no router, no peer
    assert nobody["opened"] and nobody["error"] is None and nobody["sent"] == 50, nobody
    assert nobody["alive"] == [] and nobody["routers"] == 0 and nobody["peers"] == 0, nobody
    # another role's name with a wrong password: the router refuses the login
    assert not wrong["opened"] and "Unable to connect" in wrong["error"], wrong
    # the control: the run's real dash login gets in and sees the roles ...
    key_base = entry["key_base"]
    assert insider["opened"] and insider["routers"] == 1, insider
    assert {f"{key_base}/alive/{r}" for r in ("master", "slave", "link")} <= set(insider["alive"])
    # ... and nothing any of them put reached the slave (nor the master)
    for role in ("slave", "master"):
        rs = summary["roles"][role]
        assert rs["rejected_total"] == 0, rs["rejected"]
    import numpy as np
    run_dir = Path(summary["run_dir"])
    rec = np.load(run_dir / "slave.npy")
    seq = rec["rx_seq"][np.isfinite(rec["rx_seq"])]
    assert len(seq) > 1000 and seq.max() < 10 * len(rec) < HUGE_SEQ, seq.max()
    # the secrets are gone with the run, and never were in its folder
    assert not secrets_dir.exists()
    for f in run_dir.rglob("*"):
        if f.is_file() and f.suffix in (".toml", ".json", ".log"):
            text = f.read_text(errors="replace")
            assert not any(pw in text for pw in pws), f
