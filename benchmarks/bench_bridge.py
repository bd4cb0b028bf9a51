"""Bridge throughput: samples/s through ``teleop-net link --bridge`` vs raw zenoh pub/sub.

One bridge process (``bench/** => out/``, a constant 10 ms profile, no netem) listens on a
free loopback port. A plain zenoh-python publisher process puts as fast as it can for
``--seconds`` on ``bench/x`` (bridged) and then on ``raw/x`` (not bridged, straight to the
subscriber); this process subscribes to ``out/**`` and ``raw/**`` and counts. Reported per
payload size: samples/s offered by the publisher, samples/s the subscriber received (raw
and bridged), and the bridge's own counters (its zenoh ring drops what it cannot take).

    .venv/bin/python -m benchmarks.bench_bridge --seconds 3 --sizes 64 4096
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from teleop_net import config

REPO = Path(__file__).resolve().parent.parent

PUB = r'''
import json, sys, time
import zenoh
ep, key, size, secs = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([ep]))
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(conf) as s:
    p = s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    while not p.matching_status.matching:
        time.sleep(0.01)
    time.sleep(0.5)
    body = b"x" * size
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < secs:
        for _ in range(100):
            p.put(body)
        n += 100
    dt = time.perf_counter() - t0
    time.sleep(0.5)
print(json.dumps({"n": n, "rate": n / dt}))
'''


def _conf(ep: str) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("connect/endpoints", json.dumps([ep]))
    c.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 4096])
    a = ap.parse_args(argv)
    port = config.free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = config.with_overrides(config.default_site(), zenoh={"connect": [ep]},
                                 roles={"link": {"listen": [ep], "connect": []}})
    tmp = Path(tempfile.mkdtemp())
    (tmp / "site.toml").write_text(config.site_to_toml(site))
    (tmp / "pub.py").write_text(PUB)
    total = (a.seconds + 2.5) * 2 * len(a.sizes) + 5
    bridge = subprocess.Popen([sys.executable, "-m", "teleop_net.cli", "link", "--site", str(tmp / "site.toml"),
                               "--no-fifo", "--bridge", "bench/**=>out/", "--profile",
                               "constant,T1=0.01,T2=0.01", "--duration", str(total), "--json"],
                              cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    counts = {"out": 0, "raw": 0}
    lock = threading.Lock()

    def counter(name):
        def cb(_s):
            with lock:
                counts[name] += 1
        return cb

    rows = []
    with zenoh.open(_conf(ep)) as s:
        s.declare_subscriber("out/**", counter("out"))
        s.declare_subscriber("raw/**", counter("raw"))
        while not list(s.info.peers_zid()):
            if bridge.poll() is not None:
                raise SystemExit(f"bridge exited: {bridge.stderr.read()[-500:]}")
            time.sleep(0.05)
        for size in a.sizes:
            row = {"size_B": size}
            for name, key in (("raw", "raw/x"), ("bridged", "bench/x")):
                c = "raw" if name == "raw" else "out"
                before = counts[c]
                r = subprocess.run([sys.executable, str(tmp / "pub.py"), ep, key, str(size), str(a.seconds)],
                                   capture_output=True, text=True, timeout=120)
                pub = json.loads(r.stdout)
                time.sleep(0.5)
                got = counts[c] - before
                row[f"{name}_offered_per_s"] = round(pub["rate"])
                row[f"{name}_received_per_s"] = round(got / a.seconds)
                row[f"{name}_received_frac"] = round(got / pub["n"], 4)
            rows.append(row)
            print(json.dumps(row), flush=True)
    bridge.send_signal(signal.SIGINT)            # stops, releases what is in flight, summary
    out, err = bridge.communicate(timeout=60)
    summ = json.loads(out.strip().splitlines()[-1])
    print(json.dumps({"bridge_counters": summ["rules"][0]["counters"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
