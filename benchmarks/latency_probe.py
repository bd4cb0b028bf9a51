"""One-way transport latency by ping-pong (RTT/2): raw zenoh-python vs through a real link.

Process A (this one) publishes 123-byte sample packets (``codec.encode_sample``, sequence
number in ``PK_SEQ``) at ``--rate`` Hz; process B (a child: ``--echo``) decodes each one and
publishes it back re-encoded as a slave packet; A stamps the return with
``perf_counter_ns`` and takes one-way = RTT / 2. Both processes use the runtime's publisher
QoS (express, REAL_TIME, BLOCK) and callback subscribers, so the only difference between:

* ``raw``:  A -> key1 -> B -> key2 -> A, two zenoh peers (A listens, B connects);
* ``link``: A -> ``m2s/tx`` -> ``teleop-net link`` (profile ``constant,T1=0,T2=0``) ->
  ``m2s/rx`` -> B -> ``s2m/tx`` -> link -> ``s2m/rx`` -> A (``sites/local.toml``'s peer mesh);
* ``hub``: the same through the router topology that ``teleop-net run`` sets up on one host
  (per-run credentials and ACL, every role a client of the launcher's router),

is the link process (two extra zenoh hops + its admit/release). Two more paths bound what
any link process could reach:

* ``relay``:  A -> key1 -> R -> key1r -> B -> key2 -> R -> key2r -> A, where R is the least a
  Python process in the middle can do (a callback subscriber that puts what it gets, as is);
* ``routed``: A -> key1 -> zenoh router -> B -> key2 -> router -> A, A and B zenoh clients of
  a router (zenoh-python in router mode): a hop in the middle with no Python at all, which
  is the floor of a link written as a zenoh plugin or interceptor.

    python -m benchmarks.latency_probe --mode raw  --n 10000 --rate 500
    python -m benchmarks.latency_probe --mode link --n 10000 --rate 500
    python -m benchmarks.latency_probe --mode all  --n 5000 --rounds 3   # alternated
    python -m benchmarks.latency_probe --mode link --poll-us 200,0 --n 5000 --rounds 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

LINK_PROFILE = "constant,T1=0,T2=0,duration=60"


def _qos_pub(z, key):
    import zenoh
    return z.declare_publisher(key, express=True, priority=zenoh.Priority.REAL_TIME,
                               congestion_control=zenoh.CongestionControl.BLOCK)


def _raw_session(listen=(), connect=(), mode="peer"):
    import zenoh
    conf = {"mode": mode, "listen": {"endpoints": list(listen)},
            "connect": {"endpoints": list(connect)},
            "scouting": {"multicast": {"enabled": False}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


# ---- B: the echo process ---------------------------------------------------------------------

def echo_main(args) -> int:
    from teleop_net.net import codec
    from teleop_net.kernels.layout import PK_WIDTH, ROLE_SLAVE
    row = np.zeros(PK_WIDTH)
    lock = threading.Lock()
    if args.mode in ("raw", "relay", "routed"):
        z = _raw_session(connect=[args.endpoint], mode=args.zmode)
        pub = _qos_pub(z, args.key_out)

        def cb(s):
            with lock:
                codec.decode_sample(s.payload.to_bytes(), row)
                pub.put(codec.encode_sample(row, ROLE_SLAVE))
        sub = z.declare_subscriber(args.key_in, cb)
        token = z.liveliness().declare_token(args.key_out + "/alive")
        closer = z.close
    else:
        from teleop_net import config
        from teleop_net.net import transport
        site = config.load_site(args.site)
        sess = transport.open_session(site, "slave")
        keys = transport.Keys.of(site)
        pub = sess.publisher(keys.s2m_tx, realtime=True)

        def fn(data, _key):
            with lock:
                codec.decode_sample(data, row)
                pub.put(codec.encode_sample(row, ROLE_SLAVE))
        sess.callback_subscriber(keys.m2s_rx, fn)
        sess.liveliness_token(keys.alive("slave"))
        closer = sess.close
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    try:
        sys.stdin.read()          # parent closes our stdin to stop us
    finally:
        closer()
    return 0


# ---- R: the middle of the relay and routed paths ----------------------------------------------

def middle_main(args) -> int:
    """``relay``: put each sample of ``key_in`` on ``key_in + "r"`` (and ``key_out`` likewise),
    from zenoh's callback thread, as is. ``routed``: a zenoh router, nothing in Python."""
    z = _raw_session(listen=[args.endpoint], mode="router" if args.middle == "routed" else "peer")
    keep = []
    if args.middle == "relay":
        for key in (args.key_in, args.key_out):
            pub = _qos_pub(z, key + "r")
            keep.append(z.declare_subscriber(key, lambda s, put=pub.put: put(s.payload.to_bytes())))
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    try:
        sys.stdin.read()
    finally:
        z.close()
    return 0


def _spawn_middle(kind: str, ep: str, k1: str, k2: str) -> subprocess.Popen:
    return _spawn_echo(["--middle", kind, "--endpoint", ep, "--key-in", k1, "--key-out", k2])


# ---- A: the ping side ------------------------------------------------------------------------

def _spawn_echo(extra: list[str]) -> subprocess.Popen:
    if "--middle" not in extra:
        extra = ["--echo", *extra]
    p = subprocess.Popen([sys.executable, "-m", "benchmarks.latency_probe", *extra],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    if line.strip() != "ready":
        raise RuntimeError(f"echo process did not start: {line!r}")
    return p


def _ping(pub_put, n: int, rate_hz: float, recv_ns: np.ndarray, warm_fn, send_ns: np.ndarray):
    from teleop_net.net import codec
    from teleop_net.kernels.layout import PK_SEQ, PK_WIDTH, ROLE_MASTER
    row = np.zeros(PK_WIDTH)
    # warm up until echoes flow (mesh formed, link started)
    t_end = time.monotonic() + 20.0
    while not warm_fn() and time.monotonic() < t_end:
        row[PK_SEQ] = -1
        pub_put(codec.encode_sample(row, ROLE_MASTER))
        time.sleep(0.01)
    if not warm_fn():
        raise RuntimeError("no echo within 20 s")
    period = int(1e9 / rate_hz)
    t0 = time.perf_counter_ns() + 50_000_000
    for i in range(n):
        due = t0 + i * period
        while True:
            now = time.perf_counter_ns()
            if now >= due:
                break
            if due - now > 300_000:
                time.sleep((due - now - 200_000) * 1e-9)
        row[PK_SEQ] = i
        row[1] = i * period * 1e-9
        blob = codec.encode_sample(row, ROLE_MASTER)
        send_ns[i] = time.perf_counter_ns()
        pub_put(blob)
    time.sleep(0.5)


def _stats(send_ns, recv_ns) -> dict:
    ok = recv_ns > 0
    ow = (recv_ns[ok] - send_ns[ok]) / 2e3      # one-way [us]
    if not len(ow):
        return {"n": len(send_ns), "received": 0}
    return {"n": int(len(send_ns)), "received": int(ok.sum()),
            "one_way_p50_us": float(np.percentile(ow, 50)),
            "one_way_p90_us": float(np.percentile(ow, 90)),
            "one_way_p99_us": float(np.percentile(ow, 99)),
            "one_way_max_us": float(ow.max()), "one_way_mean_us": float(ow.mean())}


def probe_raw(n: int = 10000, rate_hz: float = 500.0, mode: str = "raw") -> dict:
    """``raw`` (A listens, B connects), ``relay`` or ``routed`` (both connect to R)."""
    from teleop_net.net import codec
    from teleop_net.config import free_tcp_port
    from teleop_net.kernels.layout import PK_SEQ, PK_WIDTH
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    k1, k2 = f"probe/{os.getpid()}/k1", f"probe/{os.getpid()}/k2"
    middle = None
    zmode = "client" if mode == "routed" else "peer"
    if mode == "raw":
        z = _raw_session(listen=[ep])
        ki, ko = k1, k2              # B reads k1, writes k2
    else:
        middle = _spawn_middle(mode, ep, k1, k2)
        z = _raw_session(connect=[ep], mode=zmode)
        ki, ko = (k1 + "r", k2) if mode == "relay" else (k1, k2)
    sub_key = k2 + "r" if mode == "relay" else k2
    send_ns = np.zeros(n, np.int64)
    recv_ns = np.zeros(n, np.int64)
    got = {"warm": False}
    row = np.zeros(PK_WIDTH)

    def cb(s):
        t = time.perf_counter_ns()
        codec.decode_sample(s.payload.to_bytes(), row)
        i = int(row[PK_SEQ])
        if i < 0:
            got["warm"] = True
        elif i < n and recv_ns[i] == 0:
            recv_ns[i] = t
    sub = z.declare_subscriber(sub_key, cb)
    pub = _qos_pub(z, k1)
    echo = _spawn_echo(["--mode", mode, "--zmode", zmode, "--endpoint", ep,
                        "--key-in", ki, "--key-out", ko])
    try:
        _ping(pub.put, n, rate_hz, recv_ns, lambda: got["warm"], send_ns)
    finally:
        echo.stdin.close()
        echo.wait(10)
        sub.undeclare()
        z.close()
        if middle is not None:
            middle.stdin.close()
            middle.wait(10)
    return {"mode": mode, "rate_hz": rate_hz, **_stats(send_ns, recv_ns)}


def probe_link(n: int = 10000, rate_hz: float = 500.0, fifo: bool = True,
               hub: bool = False, poll_us: int = 0) -> dict:
    """Through the link. ``hub=False``: the peer mesh of ``sites/local.toml`` as it is
    (the link listens, the others connect, gossip completes the mesh). ``hub=True``: the
    topology ``teleop-net run`` uses on one host (``runtime.credentials.secure_local``): a
    router (here ``teleop-net router``, in a run the launcher's session) with per-run
    credentials and the ACL, every role a client of it, so every hop goes through it."""
    from teleop_net.net import codec, transport
    from teleop_net import config
    from teleop_net.runtime import credentials
    from teleop_net.kernels.layout import PK_SEQ, PK_WIDTH
    run_id = f"probe{os.getpid()}"
    site = config.for_local_run(config.default_site(), run_id)
    site = config.with_overrides(site, link={"poll_us": poll_us})   # 0: on arrival
    tmp = Path(tempfile.mkdtemp(prefix="tn-probe-"))
    secrets_dir = None
    router = None
    if hub:
        secrets_dir = credentials.make(run_id)
        site = credentials.secure_local(site, secrets_dir)
    site_path = tmp / "site.toml"
    site_path.write_text(config.site_to_toml(site))
    if hub:
        router = subprocess.Popen([sys.executable, "-m", "teleop_net.cli", "router", "--site",
                                   str(site_path)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(1.0)
    duration = n / rate_hz + 15.0
    link_cmd = [sys.executable, "-m", "teleop_net.cli", "link", "--site", str(site_path),
                "--run-id", run_id, "--profile", LINK_PROFILE, "--duration", f"{duration:g}",
                "--out", str(tmp / "link")]
    if not fifo:
        link_cmd.append("--no-fifo")
    link_log = open(tmp / "link.log", "wb")
    link = subprocess.Popen(link_cmd, stdout=link_log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    send_ns = np.zeros(n, np.int64)
    recv_ns = np.zeros(n, np.int64)
    got = {"warm": False}
    row = np.zeros(PK_WIDTH)
    alive: dict = {}
    echo = None
    ctl_sess = None
    try:
        with transport.open_session(site, "master", connect_wait_s=10) as sess:
            keys = transport.Keys.of(site)
            # control as the launcher sends it (the ACL lets only ``dash`` put it)
            ctl_sess = transport.open_session(site, "dash") if hub else sess

            def fn(data, _key):
                t = time.perf_counter_ns()
                codec.decode_sample(data, row)
                i = int(row[PK_SEQ])
                if i < 0:
                    got["warm"] = True
                elif i < n and recv_ns[i] == 0:
                    recv_ns[i] = t
            sess.callback_subscriber(keys.s2m_rx, fn)
            sess.watch_liveliness(keys.alive_all,
                                  lambda k, a: alive.__setitem__(k.rsplit("/", 1)[-1], a))
            pub = sess.publisher(keys.m2s_tx, realtime=True)
            ctl = ctl_sess.publisher(keys.control, realtime=True)
            echo = _spawn_echo(["--mode", "link", "--site", str(site_path)])
            t_end = time.monotonic() + 60
            while not (alive.get("link") and alive.get("slave")) and time.monotonic() < t_end:
                if link.poll() is not None:
                    raise RuntimeError(f"link exited: {(tmp / 'link.log').read_text()[-500:]}")
                time.sleep(0.02)
            time.sleep(0.5)      # let the gossip mesh form
            ctl.put(codec.encode_control({"cmd": "start", "t_start_wall": time.time() + 0.3,
                                          "run": run_id}))
            time.sleep(0.4)
            _ping(pub.put, n, rate_hz, recv_ns, lambda: got["warm"], send_ns)
            ctl.put(codec.encode_control({"cmd": "stop", "run": run_id}))
    finally:
        if echo is not None:
            echo.stdin.close()
            echo.wait(10)
        try:
            link.wait(10)
        except subprocess.TimeoutExpired:
            link.kill()
            link.wait()
        link_log.close()
        if hub:
            if ctl_sess is not None:
                ctl_sess.close()
            router.terminate()
            router.wait(10)
            credentials.remove(secrets_dir)
    return {"mode": "hub" if hub else "link", "profile": LINK_PROFILE, "rate_hz": rate_hz,
            "link_fifo": fifo, "poll_us": poll_us, **_stats(send_ns, recv_ns)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--mode", choices=("raw", "link", "hub", "relay", "routed", "all"),
                    default="raw")
    ap.add_argument("--middle", choices=("relay", "routed"), help=argparse.SUPPRESS)
    ap.add_argument("--zmode", default="peer", help=argparse.SUPPRESS)
    ap.add_argument("--rounds", type=int, default=1, help="rounds (modes alternated in each)")
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--key-in", help=argparse.SUPPRESS)
    ap.add_argument("--key-out", help=argparse.SUPPRESS)
    ap.add_argument("--site", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--no-fifo", action="store_true")
    ap.add_argument("--poll-us", default="0",
                    help="the link's [link] poll_us (0: on arrival); a comma list alternates")
    args = ap.parse_args(argv)
    if args.echo:
        return echo_main(args)
    if args.middle:
        return middle_main(args)
    modes = ("raw", "link", "hub", "relay", "routed") if args.mode == "all" else (args.mode,)
    polls = [int(x) for x in args.poll_us.split(",")]
    for _ in range(args.rounds):
        for mode in modes:
            for poll in (polls if mode in ("link", "hub") else (0,)):
                r = (probe_link(args.n, args.rate, not args.no_fifo, hub=mode == "hub",
                                poll_us=poll)
                     if mode in ("link", "hub") else probe_raw(args.n, args.rate, mode))
                print(json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
