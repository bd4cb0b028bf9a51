"""Security of two-host runs: mutual TLS, access control, test certificates.

Fast tests: site errors for missing certificate files and bad policies, the generated
ACL policy, ``teleop-net certs`` output verified by ``openssl verify``.

Slow test (two network namespaces joined by a veth pair, as in test_runtime.py): one TLS
run of the shipped ``two_host_tls_*`` sites (link + master + conductor on 10.200.0.1,
slave on 10.200.0.2, every endpoint tls/ with mTLS, ACL on), during which two attackers
on the slave's host try their luck:

- a *rogue* peer whose certificate (CN=link!) comes from another CA: cannot connect, so
  it receives nothing (no sample, no liveliness);
- an *insider* with a valid certificate but the ``dash`` identity, which publishes
  valid-looking samples with huge sequence numbers on ``.../m2s/rx`` and ``.../s2m/rx``
  and a spoofed ``alive/slave`` token: the slave's and master's ACL drop them, so their
  recorded ``rx_seq`` never reaches those numbers and nothing is counted as rejected.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from teleop_net.net import zenoh_config
from teleop_net import config
from teleop_net.errors import InputError

from proc_helpers import netns_teardown, netns_unavailable, two_host_netns

TN = [sys.executable, "-m", "teleop_net.cli"]
REPO = Path(__file__).resolve().parent.parent
ROLES5 = ("master", "slave", "link", "router", "dash")
HUGE_SEQ = 1e9
ROGUE_LOG = "zenoh::net::runtime::orchestrator=debug"   # its failed connects, with the reason

needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


# ---- fast: config errors, policy, certs ------------------------------------------------------

TLS_SITE = """name = "t"
[zenoh]
listen = ["tls/127.0.0.1:0"]
connect = ["tls/127.0.0.1:7447"]
[tls]
root_ca = "c/ca.crt"
cert = "c/{role}.crt"
key = "c/{role}.key"
mtls = true
[acl]
enabled = true
"""


@pytest.fixture(scope="module")
def certs_dir(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("needs openssl")
    from teleop_net.net.certs import make_certs
    d = tmp_path_factory.mktemp("certs")
    make_certs(d / "c", ips=["127.0.0.1", "10.200.0.1", "10.200.0.2"], dns=["localhost"],
               roles=[*ROLES5, "intruder"])
    return d


def _load(tmp_path, text, name="site.toml"):
    p = tmp_path / name
    p.write_text(text)
    return config.load_site(p), str(p)


def test_missing_certificate_names_file_field_and_path(tmp_path):
    site, path = _load(tmp_path, TLS_SITE)             # loads: files are checked on use
    with pytest.raises(InputError) as ei:
        config.check_files(site, "slave")
    e = ei.value
    assert e.where == path and e.what == "tls.root_ca"
    assert str(tmp_path / "c" / "ca.crt") in e.why and "no such file" in e.why
    assert "\n" not in str(e)


def test_missing_role_key_names_the_role_file(tmp_path, certs_dir):
    shutil.copytree(certs_dir / "c", tmp_path / "c")
    (tmp_path / "c" / "slave.key").unlink()
    site, path = _load(tmp_path, TLS_SITE)
    config.check_files(site, "master")                 # the master's files are all there
    with pytest.raises(InputError) as ei:
        config.check_files(site, "slave")
    assert ei.value.what == "tls.key" and str(tmp_path / "c" / "slave.key") in ei.value.why
    site2, _ = _load(tmp_path, TLS_SITE + '[roles.slave.tls]\ncert = "c/other.crt"\n', "s2.toml")
    with pytest.raises(InputError) as ei:
        config.check_files(site2, "slave")
    assert ei.value.what == "roles.slave.tls.cert" and "other.crt" in ei.value.why


def test_session_open_reports_missing_certificate_as_one_line(tmp_path):
    from teleop_net.net import transport
    site, path = _load(tmp_path, TLS_SITE)
    with pytest.raises(InputError) as ei:
        transport.open_session(site, "master")
    assert ei.value.where == path and ei.value.what == "tls.root_ca"


def test_missing_certificate_cli_exit_2(tmp_path):
    (tmp_path / "site.toml").write_text(TLS_SITE)
    r = subprocess.run([*TN, "master", "--site", str(tmp_path / "site.toml"), "--duration", "1",
                        "--no-fifo"], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "site.toml" in line and "tls.root_ca" in line and "ca.crt" in line


@pytest.mark.parametrize("text, field, why", [
    ('name = "x"\n[tls]\nmtls = true', "tls.root_ca", "missing"),
    ('name = "x"\n[tls]\nroot_ca = 3', "tls.root_ca", "string"),
    ('name = "x"\n[tls]\nroot_ca = "a"\nmtls = "yes"', "tls.mtls", "true or false"),
    ('name = "x"\n[tls]\nroot_ca = "a"\ncert = "{host}.crt"', "tls.cert", "placeholder"),
    ('name = "x"\n[tls]\nroot_ca = "a"\nbogus = 1', "tls.bogus", "unknown field"),
    ('name = "x"\n[roles.slave.tls]\ncert = "a"', "roles.slave.tls", "[tls]"),
    ('name = "x"\n[acl]\nenabled = true', "acl.enabled", "identities"),
    ('name = "x"\n[zenoh]\nlisten = ["tcp/1.2.3.4:1"]\n[tls]\nroot_ca = "a"\nmtls = true\n'
     '[acl]\nenabled = true', "zenoh.listen[0]", "tls/"),
    ('name = "x"\n[auth]\nuser = "u"', "auth.password", "go together"),
    ('name = "x"\n[auth]\nuser = "{role}"\npassword = "p"\n[roles.link.auth]\npassword = 3',
     "roles.link.auth.password", "string"),
])
def test_security_schema_errors(tmp_path, text, field, why):
    p = tmp_path / "site.toml"
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        config.load_site(p)
    assert ei.value.where == str(p) and ei.value.what == field and why in ei.value.why, ei.value


def test_bad_policy_file_names_file_and_why(tmp_path):
    (tmp_path / "pol.json5").write_text('{ default_permission: "alow" }')
    (tmp_path / "pol2.json5").write_text('{ rules: [ {id: "r"')
    (tmp_path / "pol.toml").write_text('rules = [')
    base = ('name = "x"\n[auth]\nuser = "{role}"\npassword_file = "{role}.pw"\n'
            'dictionary_file = "users.txt"\n[acl]\nenabled = true\n')
    for f, why in (("pol.json5", "alow"), ("pol2.json5", "parse"), ("pol.toml", "TOML"),
                   ("nope.json", "no such file")):
        p = tmp_path / "site.toml"
        p.write_text(base + f'policy_file = "{f}"\n')
        with pytest.raises(InputError) as ei:
            config.load_site(p)
        e = ei.value
        assert e.what == "acl.policy_file" and f in str(e) and "\n" not in str(e), str(e)
        assert why in str(e) or (why == "parse" and "valid" in str(e)), str(e)


def test_custom_policy_file_is_used(tmp_path):
    (tmp_path / "pol.json5").write_text(
        '// mine\n{ default_permission: "allow", rules: [], subjects: [], policies: [] }')
    for r in ROLES5:
        (tmp_path / f"{r}.pw").write_text(f"pw-{r}\n")
    p = tmp_path / "site.toml"
    p.write_text('name = "x"\n[auth]\nuser = "{role}"\npassword_file = "{role}.pw"\n'
                 'dictionary_file = "users.txt"\n'
                 '[acl]\nenabled = true\npolicy_file = "pol.json5"\n'
                 '[zenoh]\nmode = "client"\n[roles.router]\nmode = "router"\n')
    site = config.load_site(p)
    d = zenoh_config.zenoh_config_dict(site, "router")
    assert d["access_control"]["default_permission"] == "allow"
    assert d["access_control"]["enabled"] is True
    assert d["transport"]["auth"]["usrpwd"] == {"user": "router", "password": "pw-router",
                                                "dictionary_file": str(tmp_path / "users.txt")}
    # usrpwd identities are known to the accepting side only: without mTLS only a router
    # session enforces the policy (peers/clients get none), and a client gets no dictionary
    d = zenoh_config.zenoh_config_dict(site, "slave")
    assert "access_control" not in d
    assert d["transport"]["auth"]["usrpwd"] == {"user": "slave", "password": "pw-slave"}


def test_zenoh_tls_mapping_and_roundtrip(tmp_path, certs_dir):
    import zenoh
    site = config.parse_site(TLS_SITE + '[roles.link.tls]\ncert = "c/intruder.crt"\n'
                             'key = "c/intruder.key"\n', base=certs_dir)
    c = str(certs_dir / "c")
    d = zenoh_config.zenoh_config_dict(site, "slave")
    assert d["transport"]["link"]["tls"] == {
        "root_ca_certificate": f"{c}/ca.crt", "enable_mtls": True,
        "verify_name_on_connect": True,
        "listen_certificate": f"{c}/slave.crt", "listen_private_key": f"{c}/slave.key",
        "connect_certificate": f"{c}/slave.crt", "connect_private_key": f"{c}/slave.key"}
    assert zenoh_config.zenoh_config_dict(site, "link")["transport"]["link"]["tls"][
        "listen_certificate"] == f"{c}/intruder.crt"
    for role in config.ROLES:
        config.check_files(site, role)
        zenoh.Config.from_json5(zenoh_config.zenoh_config_json(site, role))
    # the effective site the launcher hands its roles reads back equal (absolute paths)
    assert config.parse_site(config.site_to_toml(site)) == site
    assert config.with_overrides(site, run_id="r9").tls == site.tls


def test_acl_policy_structure():
    from teleop_net.net.acl import acl_policy
    site = config.parse_site(TLS_SITE.replace('name = "t"', 'name = "t"\nrun_id = "r1"'))
    pol = acl_policy(site, zenoh_config.role_users(site))
    assert pol["enabled"] is True and pol["default_permission"] == "deny"
    subj = {s["id"]: s for s in pol["subjects"]}
    assert subj["role_link"]["cert_common_names"] == ["link"]
    rules = {r["id"]: r for r in pol["rules"]}
    assert len(rules) == len(pol["rules"])                        # ids unique

    def ingress_puts(role):
        out = set()
        for p in pol["policies"]:
            if f"role_{role}" in p["subjects"]:
                for rid in p["rules"]:
                    r = rules[rid]
                    if "put" in r["messages"] and "ingress" in r["flows"]:
                        out |= set(r["key_exprs"])
        return out
    P = "teleop/r1"
    assert ingress_puts("link") == {f"{P}/m2s/rx", f"{P}/s2m/rx", f"{P}/m2s/ahead",
                                    f"{P}/s2m/ahead", f"{P}/telemetry/link"}
    assert ingress_puts("master") == {f"{P}/m2s/tx", f"{P}/telemetry/master"}
    assert ingress_puts("slave") == {f"{P}/s2m/tx", f"{P}/telemetry/slave"}
    assert ingress_puts("dash") == {f"{P}/control", f"{P}/telemetry/dash"}
    assert ingress_puts("router") == {f"{P}/**"}
    for r in pol["rules"]:
        assert r["permission"] == "allow" and all(k.startswith(P + "/") for k in r["key_exprs"])
    import zenoh
    zenoh.Config.from_json5(json.dumps({"access_control": pol}))  # zenoh accepts it
    # usrpwd identities instead of certificates
    s2 = config.parse_site('name = "u"\n[auth]\nuser = "tn-{role}"\npassword_file = "{role}.pw"\n'
                           'dictionary_file = "d.txt"\n[acl]\nenabled = true\n')
    subj = {s["id"]: s for s in acl_policy(s2, zenoh_config.role_users(s2))["subjects"]}
    assert subj["role_slave"] == {"id": "role_slave", "usernames": ["tn-slave"]}


@needs_openssl
def test_certs_command_verifies_against_ca(tmp_path):
    """``teleop-net certs`` itself (the command, not the library): certificates that
    verify, keys 0600 in a folder made 0700, the printed [tls] table usable as is."""
    r = subprocess.run([*TN, "certs", "--out", str(tmp_path / "c"), "--ip", "10.200.0.1",
                        "--ip", "10.200.0.2", "--dns", "localhost", "--role", "extra"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    c = tmp_path / "c"
    assert stat.S_IMODE(c.stat().st_mode) == 0o700
    assert stat.S_IMODE((c / "ca.key").stat().st_mode) == 0o600
    for role in (*ROLES5, "extra"):
        v = subprocess.run(["openssl", "verify", "-CAfile", str(c / "ca.crt"),
                            "-purpose", "sslserver", str(c / f"{role}.crt")],
                           capture_output=True, text=True)
        assert v.returncode == 0 and ": OK" in v.stdout, v.stdout + v.stderr
        v = subprocess.run(["openssl", "verify", "-CAfile", str(c / "ca.crt"),
                            "-purpose", "sslclient", str(c / f"{role}.crt")],
                           capture_output=True, text=True)
        assert v.returncode == 0, v.stderr
        txt = subprocess.run(["openssl", "x509", "-in", str(c / f"{role}.crt"), "-noout",
                              "-subject", "-ext", "subjectAltName"],
                             capture_output=True, text=True).stdout
        assert f"CN = {role}" in txt or f"CN={role}" in txt
        assert "IP Address:10.200.0.1" in txt and "IP Address:10.200.0.2" in txt
        assert "DNS:localhost" in txt
        assert stat.S_IMODE((c / f"{role}.key").stat().st_mode) == 0o600
    # the snippet is a valid [tls]/[acl] table for a tls/ site
    site_text = ('name = "x"\n[zenoh]\nlisten = ["tls/10.200.0.1:0"]\n'
                 + "\n".join(ln for ln in out.splitlines() if not ln.startswith("#")))
    site = config.parse_site(site_text)
    for role in ROLES5:
        config.check_files(site, role)
    # another CA's certificate does not verify
    from teleop_net.net.certs import make_certs
    make_certs(tmp_path / "rogue", ips=["10.200.0.1"], dns=[], roles=["link"])
    v = subprocess.run(["openssl", "verify", "-CAfile", str(c / "ca.crt"),
                        str(tmp_path / "rogue" / "link.crt")], capture_output=True, text=True)
    assert v.returncode != 0


@needs_openssl
def test_certs_command_tightens_an_existing_folder_to_0700(tmp_path):
    c = tmp_path / "certs"
    c.mkdir(mode=0o755)
    os.chmod(c, 0o755)
    r = subprocess.run([*TN, "certs", "--out", str(c)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(c.stat().st_mode) == 0o700
    assert all(stat.S_IMODE(k.stat().st_mode) == 0o600 for k in c.glob("*.key"))
    assert len(list(c.glob("*.key"))) == 1 + len(ROLES5)


def test_certs_folder_is_ignored_by_git():
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs git and a checkout")
    r = subprocess.run(["git", "check-ignore", "-q", "certs/ca.key"], cwd=REPO)
    assert r.returncode == 0, "certs/ is not in .gitignore: its private keys could be committed"


def test_certs_bad_input():
    from teleop_net.net.certs import make_certs
    with pytest.raises(InputError) as ei:
        make_certs("/nonexistent-never", ips=["10.0.0.300"])
    assert ei.value.where == "--ip"


# ---- slow: two network namespaces ------------------------------------------------------------

def _netns_available() -> str | None:
    if shutil.which("openssl") is None:
        return "needs openssl"
    return netns_unavailable()


# An attacker on the slave's host: a dash-role session of the slave's site with its own
# certificate/CA; subscribes to the whole run (counting what is not its own), publishes
# valid-looking samples with huge sequence numbers on every sample key and (spoof=1) a
# spoofed alive/slave token; prints a JSON line.
ATTACKER = r"""
import json, sys, time, threading
import numpy as np
from teleop_net.net import codec, transport
from teleop_net import config
from teleop_net.kernels.layout import PK_SEQ, PK_WIDTH, ROLE_MASTER, ROLE_SLAVE
site_path, run_id, ca, cert, key, seq0, secs, spoof = sys.argv[1:9]
seq0 = float(seq0)
site = config.with_overrides(config.load_site(site_path), run_id=run_id,
                             tls={"root_ca": ca}, roles={"dash": {"tls": {"cert": cert, "key": key}}})
res = {"opened": False, "received": 0, "alive_seen": [], "sent": 0, "error": None}
lock = threading.Lock()
scratch = np.zeros(PK_WIDTH)
def on_data(data, k):
    try:                       # its own samples come back to it locally: not counted
        if k.endswith("/ahead"):
            data = codec.decode_ahead(data)[1]
        codec.decode_sample(data, scratch)
        if scratch[PK_SEQ] >= seq0:
            return
    except codec.DecodeError:
        pass
    with lock:
        res["received"] += 1
def on_alive(k, up):
    with lock:
        res["alive_seen"].append(k)
try:
    with transport.open_session(site, "dash") as s:
        res["opened"] = True
        keys = s.keys
        s.callback_subscriber(keys.all, on_data)
        s.watch_liveliness(keys.alive_all, on_alive, history=True)
        if spoof == "1":
            s.liveliness_token(keys.alive("slave"))
        pubs = [(s.publisher(keys.m2s_rx), ROLE_MASTER), (s.publisher(keys.s2m_rx), ROLE_SLAVE),
                (s.publisher(keys.m2s_tx), ROLE_MASTER), (s.publisher(keys.s2m_tx), ROLE_SLAVE),
                (s.publisher(keys.m2s_ahead), ROLE_MASTER + 10),
                (s.publisher(keys.s2m_ahead), ROLE_SLAVE + 10)]
        row = np.zeros(PK_WIDTH)
        end = time.monotonic() + float(secs)
        i = 0
        while time.monotonic() < end:
            row[PK_SEQ] = seq0 + i
            row[1] = 0.0
            for p, r in pubs:   # (r >= 10: wrapped as the link does for the receivers)
                blob = codec.encode_sample(row, r % 10)
                p.put(codec.encode_ahead(blob, 0.0) if r >= 10 else blob)
            res["sent"] += 1
            i += 1
            time.sleep(0.005)
        res["peers"] = len(s.peers())
except Exception as e:
    res["error"] = f"{type(e).__name__}: {e}"
print(json.dumps(res), flush=True)
"""


@pytest.fixture(scope="module")
def tls_run(tmp_path_factory):
    why = _netns_available()
    if why:
        pytest.skip(why)
    from teleop_net.net.certs import make_certs
    tmp = tmp_path_factory.mktemp("tlsrun")
    (tmp / "sites").mkdir()
    for f in ("two_host_tls_master.toml", "two_host_tls_slave.toml"):
        shutil.copy(REPO / "sites" / f, tmp / "sites" / f)   # the shipped files, as they are
    make_certs(tmp / "certs", ips=["10.200.0.1", "10.200.0.2"], dns=["localhost"])
    make_certs(tmp / "rogue", ips=["10.200.0.1", "10.200.0.2"], dns=["localhost"],
               roles=["link"])                                  # another CA, CN=link
    tag = uuid.uuid4().hex[:4]
    a, b = f"tsa{tag}", f"tsb{tag}"
    va, vb = f"sa{tag}", f"sb{tag}"
    run_id = "tls-" + tag
    out_dir = tmp / run_id
    site_m = str(tmp / "sites" / "two_host_tls_master.toml")
    site_s = str(tmp / "sites" / "two_host_tls_slave.toml")
    procs = []
    t_begin = time.monotonic()
    try:
        two_host_netns(a, b, va, vb)
        duration = 6
        common = ["--run-id", run_id, "--out", str(out_dir), "--duration", str(duration),
                  "--no-fifo"]

        def spawn(ns, *args, py=False, env=None):
            cmd = ["ip", "netns", "exec", ns, *([sys.executable, "-c"] if py else TN), *args]
            p = subprocess.Popen(cmd, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 env=env)
            procs.append(p)
            return p
        roles = [spawn(a, "link", "--site", site_m, "--profile", "constant_200ms", *common),
                 spawn(a, "master", "--site", site_m, *common),
                 spawn(b, "slave", "--site", site_s, *common)]
        code = (
            "import json,sys; from pathlib import Path; from teleop_net import config;"
            "from teleop_net.runtime.launcher import conduct; from teleop_net.sim import make_experiment;"
            f"site=config.with_overrides(config.load_site({site_m!r}), run_id={run_id!r});"
            f"exp=make_experiment('proposed','constant_200ms','free',{duration}.0,0);"
            f"s=conduct(site, exp, Path({str(out_dir)!r}));"
            "print(json.dumps({'ok': s['ok'], 'completed': s['completed'],"
            " 'metrics': s.get('metrics', {}),"
            " 'roles': s.get('roles'), 'events': s.get('events')}, default=str))"
        )
        cond = spawn(a, code, py=True)
        for _ in range(2400):                      # until the run is 1 s in (or it failed)
            if (out_dir / "chunks" / "slave-000001.npy").exists() or cond.poll() is not None:
                break
            time.sleep(0.05)
        certs, rogue = tmp / "certs", tmp / "rogue"
        insider = spawn(b, ATTACKER, site_s, run_id, str(certs / "ca.crt"), str(certs / "dash.crt"),
                        str(certs / "dash.key"), str(HUGE_SEQ), "3", "1", py=True)
        outsider = spawn(b, ATTACKER, site_s, run_id, str(rogue / "ca.crt"), str(rogue / "link.crt"),
                         str(rogue / "link.key"), str(2 * HUGE_SEQ), "3", "0", py=True,
                         env={**os.environ, "RUST_LOG": ROGUE_LOG})   # says why it failed
        out = {}
        for name, p in (("insider", insider), ("outsider", outsider), ("cond", cond)):
            try:
                o, _ = p.communicate(timeout=240)
            except subprocess.TimeoutExpired:
                p.kill()
                o, _ = p.communicate()
            out[name] = (p.returncode, o.decode(errors="replace"))
        logs = []
        for p in roles:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
            logs.append(p.stdout.read().decode(errors="replace")[-1500:])
        res = {"out": out, "logs": logs, "codes": [p.returncode for p in roles],
               "out_dir": out_dir, "seconds": time.monotonic() - t_begin}

        def last_json(text):
            for ln in reversed(text.strip().splitlines()):
                if ln.startswith("{"):
                    return json.loads(ln)
            return None
        res["summary"] = last_json(out["cond"][1])
        res["insider"] = last_json(out["insider"][1])
        res["outsider"] = last_json(out["outsider"][1])
        yield res
    finally:
        netns_teardown(procs, a, b)


@pytest.mark.slow
def test_tls_two_host_run_works(tls_run):
    s = tls_run["summary"]
    assert s is not None, tls_run["out"]["cond"][1][-3000:]
    assert s["completed"], (s, tls_run["logs"])
    assert tls_run["codes"] == [0, 0, 0], tls_run["logs"]
    m = s["metrics"]
    assert m["ticks"] == 6000
    assert m["min_P_cs_star"] >= -1e-9 and m["min_P_s_star"] >= -1e-9
    slave = np.load(tls_run["out_dir"] / "slave.npy")
    master = np.load(tls_run["out_dir"] / "master.npy")
    assert np.isfinite(slave["qr0"][500:]).all()          # samples crossed the veth, over TLS
    assert slave["n_rx"].sum() > 5000 and master["n_rx"].sum() > 5000


@pytest.mark.slow
def test_peer_without_valid_certificate_gets_nothing(tls_run):
    r = tls_run["outsider"]
    text = tls_run["out"]["outsider"][1]
    assert r is not None, text[-2000:]
    # its session opens (a peer retries connecting in the background: no error of its own)
    # but no TLS handshake succeeds: no peer, no sample, no liveliness token in 3 s of a
    # running run, and zenoh says why: the run's certificate does not verify against the
    # rogue's CA (the two CAs share a name, so it is the signature that fails)
    assert r["opened"] and r["error"] is None and r["sent"] > 100, r
    assert r["peers"] == 0 and r["received"] == 0 and r["alive_seen"] == [], r
    assert "invalid peer certificate" in text, text[-3000:]


@pytest.mark.slow
def test_insider_without_link_identity_changes_nothing(tls_run):
    r = tls_run["insider"]
    assert r is not None, tls_run["out"]["insider"][1][-2000:]
    assert r["opened"] and r["error"] is None and r["sent"] > 100, r
    assert r["peers"] >= 1                                   # it did get in (valid cert)
    assert r["received"] > 0                                 # and sees the run (telemetry)
    # its spoofed alive/slave token reached no one: the run saw the real roles only
    s = tls_run["summary"]
    assert s["completed"], s
    for role in ("slave", "master"):
        rs = s["roles"][role]
        assert rs["rejected_total"] == 0, rs["rejected"]    # nothing reached the decoder
        rec = np.load(tls_run["out_dir"] / f"{role}.npy")
        seq = rec["rx_seq"][np.isfinite(rec["rx_seq"])]
        assert seq.max() < 10 * len(rec) < HUGE_SEQ, seq.max()   # never jumped to the fakes
    link = s["roles"]["link"]["counters"]
    assert all(link[d].get("undecodable", 0) == 0 for d in ("m2s", "s2m")), link
    # (roles go at the end of the run, 6 s; the insider's token came and went at ~1-4 s)
    assert not [e for e in s["events"] if e.get("event") == "gone" and e["t_s"] < 5.5], \
        s["events"]
