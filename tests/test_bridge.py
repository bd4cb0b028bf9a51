"""The bridge (``teleop-net link --bridge 'SRC=>DST'``): rule parsing and key mapping
(fast), and a real run between two plain zenoh-python processes (slow)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from teleop_net import config
from teleop_net.net.keys import check_rules, intersects, literal_prefix, map_key, parse_rule
from teleop_net.config import BridgeConf
from teleop_net.errors import InputError

from proc_helpers import TN

REPO = Path(__file__).resolve().parent.parent


# ---- fast: rules, keys, site tables ---------------------------------------------------------

def test_parse_rule_and_mapping():
    assert parse_rule("demo/**=>delayed/") == ("demo/**", "delayed")
    assert parse_rule(" a/*/c => out/x ") == ("a/*/c", "out/x")
    assert literal_prefix("demo/**") == "demo"
    assert literal_prefix("demo/*/x/**") == "demo"
    assert literal_prefix("**") == ""
    assert map_key("demo/a/b", "demo", "delayed") == "delayed/a/b"
    assert map_key("demo/a/b", literal_prefix("demo/*/b"), "d") == "d/a/b"
    assert map_key("x/y", "", "d") == "d/x/y"
    assert map_key("demo/a", "demo/a", "d") == "d"        # a literal SRC maps to DST itself


@pytest.mark.parametrize("text, needle", [
    ("demo/**", "expected SRC_KEYEXPR=>DST_PREFIX"),
    ("=>out", "empty key expression"),
    ("demo/**=>", "empty key prefix"),
    ("demo//a=>out", "empty chunk"),
    ("demo/a#=>out", "bad chunk"),
    ("demo/**=>out/*", "literal chunks only"),
    ("a=>b=>c", "one '=>'"),
    ("demo/**=>demo/delayed", "loop"),
    ("**=>out", "loop"),
])
def test_bad_rules_are_one_line(text, needle):
    with pytest.raises(InputError) as ei:
        src, dst = parse_rule(text)
        check_rules([BridgeConf(src, dst)], "--bridge")
    msg = str(ei.value)
    assert needle in msg and "\n" not in msg


def test_intersects():
    assert intersects("a/**", "a/b/c") and intersects("a/*/c", "a/b/**")
    assert intersects("**", "x") and not intersects("a/*", "a/b/c")
    assert not intersects("delayed/**", "demo/**")
    assert intersects("a/b$*", "a/bc")


def test_bridge_tables_in_the_site(tmp_path):
    site = tmp_path / "s.toml"
    site.write_text('name = "t"\n[[bridge]]\nsrc = "demo/**"\ndst = "out/"\n'
                    'profile = "constant_200ms"\nnetem = "loss 5%"\n')
    s = config.load_site(site)
    assert s.bridge == (BridgeConf("demo/**", "out", "constant_200ms", "loss 5%"),)
    assert config.parse_site(config.site_to_toml(s)) == s
    for body, field in [('src = "a/**"\ndst = "b"\nfoo = 1', "bridge[0].foo"),
                        ('src = ""\ndst = "b"', "bridge[0].src"),
                        ('src = "a/**"\ndst = "b"\nnetem = "los 1%"', "bridge[0].netem"),
                        ('src = "a/**"\ndst = "b"\nprofile = "nope_profile"', "bridge[0].profile"),
                        ('src = "a/**"', "bridge[0].dst"),
                        ('src = "a/**"\ndst = "a/b"', "loop")]:
        site.write_text(f'name = "t"\n[[bridge]]\n{body}\n')
        r = subprocess.run([*TN, "link", "--site", str(site), "--duration", "1"],
                           capture_output=True, text=True, cwd=REPO, timeout=120)
        assert r.returncode == 2, (body, r.stderr)
        line = r.stderr.strip()
        assert "\n" not in line and str(site) in line and field in line, line


# ---- slow: real processes --------------------------------------------------------------------

# Plain zenoh-python (no teleop_net): 500 Hz on demo/<id>/... and lossy/<id>/..., each
# sample stamped with time.time() (same host: one clock), a custom encoding and an
# attachment holding the key it was put on.
PUB = r'''
import json, struct, sys, time
import zenoh
ep, n, pid = sys.argv[1], int(sys.argv[2]), sys.argv[3]
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([ep]))
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(conf) as s:
    lossy = len(sys.argv) < 5
    pa = s.declare_publisher(f"demo/{pid}/arm/joint")
    pb = s.declare_publisher(f"lossy/{pid}/x") if lossy else None
    t_end = time.monotonic() + 20
    while not (pa.matching_status.matching and (pb is None or pb.matching_status.matching)):
        assert time.monotonic() < t_end, "no bridge"
        time.sleep(0.01)
    time.sleep(0.3)
    t_next = time.monotonic()
    for i in range(n):
        t_next += 0.002
        while time.monotonic() < t_next:
            time.sleep(max(0.0, min(0.0005, t_next - time.monotonic())))
        body = struct.pack("<qd", i, time.time()) + b"x" * 48
        pa.put(body, encoding="text/x-demo;v=1", attachment=f"a/{i}".encode())
        if pb is not None:
            pb.put(body, encoding="text/x-demo;v=1", attachment=f"b/{i}".encode())
    time.sleep(0.2)
print(json.dumps({"teleop_net_imported": "teleop_net" in sys.modules}))
'''

SUB = r'''
import json, struct, sys, time
import zenoh
ep, out, wait_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([ep]))
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("scouting/multicast/enabled", "false")
rows = []
def cb(s):
    t = time.time()
    i, t0 = struct.unpack_from("<qd", s.payload.to_bytes())
    a = s.attachment
    rows.append((str(s.key_expr), i, t - t0, str(s.encoding), None if a is None else a.to_bytes().decode(),
                 len(s.payload.to_bytes()), t0))
with zenoh.open(conf) as s:
    s.declare_subscriber("delayed/**", cb)
    s.declare_subscriber("lossout/**", cb)
    t_end = time.monotonic() + 20
    while not list(s.info.peers_zid()):      # connected to the bridge (it retries)
        assert time.monotonic() < t_end, "no bridge"
        time.sleep(0.01)
    time.sleep(0.3)                          # our subscriptions reach it
    print("ready", flush=True)
    deadline = time.monotonic() + wait_s
    last = 0
    while time.monotonic() < deadline:
        time.sleep(0.5)
        if rows and len(rows) == last:
            break
        last = len(rows)
json.dump({"rows": rows, "teleop_net_imported": "teleop_net" in sys.modules}, open(out, "w"))
'''


def _site_file(tmp_path, bridge=None):
    port = config.free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = config.with_overrides(
        config.default_site(), zenoh={"connect": [ep]}, roles={"link": {"listen": [ep], "connect": []}},
        bridge=bridge)
    site_file = tmp_path / "site.toml"
    site_file.write_text(config.site_to_toml(site))
    (tmp_path / "pub.py").write_text(PUB)
    (tmp_path / "sub.py").write_text(SUB)
    return site_file, ep


def _run(tmp_path, site_file, ep, n, bridge_args, pub_args=(), wait_s=25):
    """Bridge, plain subscriber, plain publisher; (bridge summary, subscriber's rows)."""
    bridge = subprocess.Popen([*TN, "link", "--site", str(site_file), *bridge_args,
                               "--json"],
                              cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sub = pub = None
    try:
        sub = subprocess.Popen([sys.executable, str(tmp_path / "sub.py"), ep, str(tmp_path / "rx.json"),
                                str(wait_s)], stdout=subprocess.PIPE, text=True)
        assert sub.stdout.readline().strip() == "ready"
        pub = subprocess.run([sys.executable, str(tmp_path / "pub.py"), ep, str(n), "7", *pub_args],
                             capture_output=True, text=True, timeout=60)
        assert pub.returncode == 0, pub.stderr
        bridge.send_signal(signal.SIGINT)    # stops taking samples, releases those in flight
        assert json.loads(pub.stdout)["teleop_net_imported"] is False
        out, err = bridge.communicate(timeout=60)
        assert bridge.returncode == 0, err[-2000:]
        assert sub.wait(timeout=30) == 0
    finally:
        for p in (bridge, sub):
            if p is not None and p.poll() is None:
                p.kill()
    rx = json.loads((tmp_path / "rx.json").read_text())
    assert rx["teleop_net_imported"] is False
    return json.loads(out.strip().splitlines()[-1]), rx["rows"]


@pytest.mark.slow
def test_bridge_between_plain_zenoh_processes(tmp_path):
    site_file, ep = _site_file(tmp_path, [{"src": "lossy/**", "dst": "lossout/", "profile": "constant_200ms",
                                           "netem": "loss 10% duplicate 5%"}])
    n = 2500                                         # 5 s at 500 Hz
    summary, rows = _run(tmp_path, site_file, ep, n,
                         ["--bridge", "demo/**=>delayed/", "--profile", "constant_200ms"])
    plain, lossy = summary["rules"]
    assert (plain["src"], plain["dst"], lossy["dst"]) == ("demo/**", "delayed/", "lossout/")

    a = [r for r in rows if r[0].startswith("delayed/")]
    b = [r for r in rows if r[0].startswith("lossout/")]
    # keys, encoding, attachment and payload kept
    assert {r[0] for r in a} == {"delayed/7/arm/joint"} and {r[0] for r in b} == {"lossout/7/x"}
    assert all(r[3] == "text/x-demo;v=1" and r[5] == 64 for r in rows)
    assert all(r[4] == f"a/{r[1]}" for r in a) and all(r[4] == f"b/{r[1]}" for r in b)
    # the plain rule: every sample, once, in order, 200 ms later
    assert sorted(r[1] for r in a) == list(range(n))
    d = np.array([r[2] for r in a]) * 1e3
    p50 = float(np.percentile(d, 50))
    print(f"bridge: p50 {p50:.3f} ms, p1/p99 {np.percentile(d, [1, 99])}, lossy {lossy}")
    assert abs(p50 - 200.0) < 1.0, (p50, np.percentile(d, [1, 99]))
    c = plain["counters"]
    assert c["received"] == c["sent"] == c["delivered"] == n and c["lost"] == c["duplicated"] == 0, c
    # the lossy rule: counters in netem's proportions, and what the subscriber got
    c = lossy["counters"]
    assert c["received"] == c["sent"] == n
    assert 0.06 < c["lost"] / n < 0.14, c
    assert 0.025 < c["duplicated"] / n < 0.08, c
    assert c["delivered"] == n + c["duplicated"] - c["lost"] - c["overflow"], c
    assert len(b) == c["delivered"], (len(b), c)
    assert len(b) - len({r[1] for r in b}) > 0               # some duplicates arrived
    db = np.array([r[2] for r in b]) * 1e3
    assert abs(float(np.percentile(db, 50)) - 200.0) < 1.0, np.percentile(db, [1, 50, 99])


def test_bridge_line_corrupts_one_bit_and_keeps_key_encoding_attachment():
    from teleop_net.runtime.bridge import BridgeLine, BridgeRule
    from teleop_net.model.netem import parse_netem
    from teleop_net.model.profiles import profile_from_spec
    ln = BridgeLine(BridgeRule("demo/**", "out"), 0, profile_from_spec("constant_200ms"),
                    parse_netem("corrupt 100%"), seed=1)
    data = bytes(range(64))
    ln.admit(1.0, [("demo/a/b", data, "ENC", b"att")])
    got = []
    assert ln.release(1.1, lambda *a: got.append(a), lambda: 1.2) == 0     # not due yet
    assert ln.release(1.2 + 1e-9, lambda *a: got.append(a), lambda: 1.2) == 1
    (key, out, enc, att), = got
    assert (key, enc, att) == ("out/a/b", "ENC", b"att") and len(out) == len(data)
    flips = sum(bin(x ^ y).count("1") for x, y in zip(out, data))
    assert flips == 1
    c = ln.counters()
    assert c["corrupted"] == c["delivered"] == 1 and c["in_flight"] == 0


@pytest.mark.slow
def test_bridge_replays_a_sharply_varying_profile(tmp_path):
    """sharp_varying (1-3 s, slopes up to 1.5 s/s) with 'order reorder' (no fifo hold on a
    step down): each sample's delay is T1 at its arrival at the bridge, i.e. at its send
    instant plus the first transport leg (~0.1-0.3 ms here), from the bridge's start."""
    from teleop_net.model.profiles import profile_from_spec
    site_file, ep = _site_file(tmp_path)
    n = 2000                                         # 4 s at 500 Hz
    summary, rows = _run(tmp_path, site_file, ep, n, ["--bridge", "demo/**=>delayed/", "--profile",
                                                      "sharp_varying", "--netem", "order reorder"],
                         pub_args=["demo-only"])
    assert sorted(r[1] for r in rows) == list(range(n))
    p = profile_from_spec("sharp_varying")
    t_send = np.array([r[6] for r in rows]) - summary["t_start_wall"]
    want = p.T1_at(np.asarray(t_send))
    err = (np.array([r[2] for r in rows]) - want) * 1e3
    q = np.percentile(np.abs(err), [50, 99])
    print(f"sharp_varying: |delay - T1(send)| p50 {q[0]:.3f} ms, p99 {q[1]:.3f} ms, "
          f"delays {want.min():.3f}..{want.max():.3f} s")
    assert want.max() - want.min() > 0.5              # the profile did vary over the run
    # p50: the legs and the loop's lateness, as with the constant profile (~0.6 ms); the
    # p99 is the bridge loop's scheduling on a loaded 2-core machine (the constant
    # profile's p99 is 1-4 ms above 200 ms here too): loose bound
    assert q[0] < 1.5 and q[1] < 10.0, q
