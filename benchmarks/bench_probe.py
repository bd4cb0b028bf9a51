"""``teleop-net probe`` against the ping-pong latency benchmark, side by side.

For each path, first ``benchmarks.latency_probe`` (one-way = RTT / 2 of a ping-pong, the
runtime's QoS), then ``teleop-net probe`` over the same kind of path, at the same rate, one
after the other on this host:

* ``raw``: two zenoh peers on loopback (``latency_probe --mode raw``) vs ``teleop-net probe``
  (``--via direct``, the master end at the hub, the slave end a child process);
* ``link``: ``teleop-net probe --via link`` through a ``teleop-net link`` replaying a 0 ms
  profile (a CSV file: the link's ``--profile`` refuses generator specs at the site check
  today, which also breaks ``latency_probe --mode link``; so no ping-pong for this row).

The probe's one-way delays are measured per direction from stamps on one clock (one host),
the ping-pong's are half of a round trip: they should agree at the median.

    .venv/bin/python -m benchmarks.bench_probe --seconds 10 --rate 500
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PROFILE = "constant,T1=0,T2=0,duration=120"   # written to a CSV for the link
TN = [sys.executable, "-m", "teleop_net.cli"]


def _site(tmp: Path, run_id: str) -> Path:
    from teleop_net import config
    s = config.for_local_run(config.default_site(), run_id)
    p = tmp / f"{run_id}.toml"
    p.write_text(config.site_to_toml(s))
    return p


def ping_pong(mode: str, n: int, rate: float) -> dict:
    out = subprocess.run([sys.executable, "-m", "benchmarks.latency_probe", "--mode", mode,
                          "--n", str(n), "--rate", str(rate)], capture_output=True, text=True,
                         timeout=600)
    if out.returncode:
        raise RuntimeError(out.stderr[-800:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def probe(mode: str, seconds: float, rate: float, tmp: Path) -> dict:
    site = _site(tmp, f"bench-probe-{mode}-{int(time.time())}")
    link = None
    args = ["probe", "--site", str(site), "--duration", str(seconds), "--rate", str(rate),
            "-o", str(tmp / f"{mode}.csv"), "--json"]
    if mode == "link":
        from teleop_net.model.profiles import profile_from_spec, write_profile
        prof = write_profile(profile_from_spec(PROFILE), tmp / "zero.csv")
        link = subprocess.Popen([*TN, "link", "--site", str(site), "--profile", str(prof),
                                 "--duration", str(seconds + 30), "--out", str(tmp / "link")],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        args += ["--via", "link", "--timeout", "60"]
    try:
        r = subprocess.run([*TN, *args], capture_output=True, text=True, timeout=600)
    finally:
        if link is not None:
            try:
                link.wait(30)
            except subprocess.TimeoutExpired:
                link.kill()
                link.wait()
    if r.returncode not in (0, 3):
        raise RuntimeError(r.stderr[-800:])
    return json.loads(r.stdout)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--modes", nargs="+", default=["raw", "link"], choices=["raw", "link"])
    args = ap.parse_args(argv)
    n = int(args.seconds * args.rate)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-probe-") as tmp:
        for mode in args.modes:
            pp = ping_pong(mode, n, args.rate) if mode == "raw" else None
            pr = probe(mode, args.seconds, args.rate, Path(tmp))
            rows.append((mode, pp, pr))
    print("| path | ping-pong RTT/2 p50 / p99 [ms] | probe m2s p50 / p99 [ms] | "
          "probe s2m p50 / p99 [ms] | probe NTP offset [ms] | probe faithful |")
    print("|---|---|---|---|---|---|")
    for mode, pp, pr in rows:
        ping = (f"{pp['one_way_p50_us'] / 1e3:.3f} / {pp['one_way_p99_us'] / 1e3:.3f}"
                if pp else "-")
        print(f"| {mode} | {ping} | "
              f"{pr['m2s']['delay_p50_ms']:.3f} / {pr['m2s']['delay_p99_ms']:.3f} | "
              f"{pr['s2m']['delay_p50_ms']:.3f} / {pr['s2m']['delay_p99_ms']:.3f} | "
              f"{pr['offset_ntp_ms']:.3f} | {pr['faithful']} |")
    print(json.dumps({"rows": [{"mode": m, "ping_pong": pp, "probe": pr} for m, pp, pr in rows]}),
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
