"""Transport on loopback: two sessions in one process, explicit endpoints on free ports."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from teleop_net.config import parse_site
from teleop_net.errors import InputError
from teleop_net.net.transport import Keys, open_session, wait_until


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def settle(pub):
    """Wait until the publisher sees the subscriber, plus a short settle: in zenoh-python
    1.10 ``matching`` can already be true right after the remote subscriber is declared
    while a put issued at once (no GIL release in between) is still lost."""
    assert wait_until(lambda: pub.matching, 5.0)
    time.sleep(0.05)


def site_pair(run="t"):
    """A site where the link listens on a free port and the master connects to it."""
    port = free_port()
    text = f"""
name = "test"
run_id = "{run}"
[zenoh]
mode = "peer"
listen = []
connect = ["tcp/127.0.0.1:{port}"]
[zenoh.raw.connect.retry]
period_init_ms = 50
period_max_ms = 200
[roles.link]
listen = ["tcp/127.0.0.1:{port}"]
connect = []
"""
    return parse_site(text, "<test>"), port


@pytest.fixture
def pair():
    site, _ = site_pair()
    with open_session(site, "link") as a, open_session(site, "master") as b:
        assert wait_until(lambda: a.peers() and b.peers(), 5.0)
        yield site, a, b


def test_keys():
    k = Keys("teleop", "r1")
    assert (k.m2s_tx, k.m2s_rx, k.s2m_tx, k.s2m_rx) == (
        "teleop/r1/m2s/tx", "teleop/r1/m2s/rx", "teleop/r1/s2m/tx", "teleop/r1/s2m/rx")
    assert k.telemetry("slave") == "teleop/r1/telemetry/slave"
    assert k.telemetry_all == "teleop/r1/telemetry/*"
    assert k.alive("link") == "teleop/r1/alive/link" and k.alive_all == "teleop/r1/alive/*"
    assert k.status("dash") == "teleop/r1/status/dash" and k.control == "teleop/r1/control"


def test_pub_ring_sub_1000_in_order(pair):
    site, a, b = pair
    k = Keys.of(site)
    sub = a.ring_subscriber(k.m2s_tx, capacity=4096)
    pub = b.publisher(k.m2s_tx)
    settle(pub)
    sent = [i.to_bytes(4, "little") + bytes(range(i % 97)) for i in range(1000)]
    for m in sent:
        pub.put(m)
    got: list[bytes] = []
    wait_until(lambda: got.extend(sub.drain(256)) or len(got) >= 1000, 5.0)
    assert got == sent
    assert sub.try_recv() is None


def test_telemetry_publisher_and_callback(pair):
    site, a, b = pair
    k = Keys.of(site)
    got = []
    a.callback_subscriber(k.telemetry_all, lambda data, key: got.append((key, data)))
    pub = b.publisher(k.telemetry("master"), realtime=False)
    settle(pub)
    pub.put(b"hello")
    assert wait_until(lambda: got, 5.0)
    assert got[0] == (k.telemetry("master"), b"hello")


def test_liveliness_alive_then_gone():
    site, _ = site_pair()
    k = Keys.of(site)
    events = []
    lock = threading.Lock()

    def fn(key, alive):
        with lock:
            events.append((key, alive, time.monotonic()))

    with open_session(site, "link") as watcher:
        watcher.watch_liveliness(k.alive_all, fn)
        other = open_session(site, "master")
        other.liveliness_token(k.alive("master"))
        assert wait_until(lambda: (k.alive("master"), True) in [e[:2] for e in events], 5.0)
        t_close = time.monotonic()
        other.close()
        assert wait_until(lambda: (k.alive("master"), False) in [e[:2] for e in events], 3.0)
        t_gone = [e[2] for e in events if not e[1]][0]
        assert t_gone - t_close < 3.0


def test_liveliness_history():
    site, _ = site_pair()
    k = Keys.of(site)
    seen = []
    with open_session(site, "link") as a, open_session(site, "master") as b:
        a.liveliness_token(k.alive("link"))
        assert wait_until(lambda: b.peers(), 5.0)
        b.watch_liveliness(k.alive_all, lambda key, alive: seen.append((key, alive)))
        assert wait_until(lambda: (k.alive("link"), True) in seen, 5.0)


def test_queryable_get(pair):
    site, a, b = pair
    k = Keys.of(site)
    a.queryable(k.status("link"), lambda: b"status-ok")
    got = []
    assert wait_until(lambda: bool(got.extend(b.get(k.status_all, timeout_s=0.5)) or got), 5.0)
    assert got[0] == b"status-ok"


def test_put_control(pair):
    site, a, b = pair
    k = Keys.of(site)
    sub = a.ring_subscriber(k.control)
    time.sleep(0.1)  # declarations propagate
    got = []
    assert wait_until(lambda: b.put(k.control, b"stop") or
                      bool(got.extend(sub.drain(10)) or got), 5.0, poll_s=0.05)
    assert got[0] == b"stop"


def test_bind_in_use_is_input_error():
    site, port = site_pair()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        with pytest.raises(InputError) as ei:
            open_session(site, "link")
    msg = str(ei.value)
    assert f"tcp/127.0.0.1:{port}" in msg and "in use" in msg and "<test>" in msg


def test_client_without_router_is_input_error():
    port = free_port()
    site = parse_site(f'name = "c"\n[zenoh]\nmode = "client"\n'
                      f'connect = ["tcp/127.0.0.1:{port}"]', "<test>")
    with pytest.raises(InputError) as ei:
        open_session(site, "dash")
    assert f"tcp/127.0.0.1:{port}" in str(ei.value)


def _router_site(port: int):
    """Clients connecting to a ``router`` role that listens on ``port``."""
    return parse_site(f'''
name = "r"
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{port}"]
[roles.router]
mode = "router"
listen = ["tcp/127.0.0.1:{port}"]
connect = []
''', "<test>")


def test_client_waits_for_a_router_that_comes_up_late():
    """``connect_wait_s`` (``teleop-net dash --wait``): a dashboard started before the
    run's router listens connects once it does; without the wait it fails at once."""
    port = free_port()
    site = _router_site(port)
    from teleop_net.net.transport import run_router
    with pytest.raises(InputError):
        open_session(site, "dash")
    stop = threading.Event()
    th = threading.Thread(target=lambda: (time.sleep(1.0), run_router(site, stop)), daemon=True)
    t0 = time.monotonic()
    th.start()
    try:
        with open_session(site, "dash", connect_wait_s=15.0) as s:
            assert time.monotonic() - t0 >= 1.0
            k, alive = Keys.of(site), []
            s.watch_liveliness(k.alive_all, lambda key, up: alive.append((key, up)),
                               history=True)
            assert wait_until(lambda: (k.alive("router"), True) in alive, 5.0)
    finally:
        stop.set()
        th.join(5.0)


def test_bad_raw_config_is_input_error():
    site = parse_site('name = "r"\n[zenoh.raw.connect]\nbogus = 1', "<test>")
    with pytest.raises(InputError) as ei:
        open_session(site, "dash")
    assert ei.value.what == "zenoh.raw" and "bogus" in ei.value.why


def test_router_relays_clients():
    port = free_port()
    site = _router_site(port)
    from teleop_net.net.transport import run_router
    stop = threading.Event()
    th = threading.Thread(target=run_router, args=(site, stop), daemon=True)
    th.start()
    try:
        k = Keys.of(site)
        with open_session(site, "dash") if wait_until(lambda: _can_connect(port), 5.0) else \
                pytest.fail("router did not come up") as a:
            alive = []
            a.watch_liveliness(k.alive_all, lambda key, up: alive.append((key, up)))
            with open_session(site, "master") as b:
                sub = a.ring_subscriber(k.m2s_tx)
                pub = b.publisher(k.m2s_tx)
                settle(pub)
                pub.put(b"x")
                got = []
                assert wait_until(lambda: got.extend(sub.drain(4)) or got, 5.0)
                assert got == [b"x"]
            assert wait_until(lambda: (k.alive("router"), True) in alive, 5.0)
    finally:
        stop.set()
        th.join(5.0)


def _can_connect(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0
