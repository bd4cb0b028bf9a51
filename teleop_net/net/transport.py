"""Zenoh transport: the only module that imports zenoh.

Sessions come from a site config (:mod:`teleop_net.config`); everything here moves
``bytes`` (meaning is :mod:`teleop_net.net.codec`'s) under the key expressions of
:mod:`teleop_net.net.keys`.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable

import zenoh

from ..config import SiteConfig, check_files
from ..errors import InputError
from .keys import Keys
from .zenoh_config import zenoh_config_json

MAX_PUT_PUBLISHERS = 1024    # keys of put_sample with their own declared publisher

_log_once = threading.Lock()
_log_done = False


def _init_log() -> None:
    global _log_done
    with _log_once:
        if not _log_done:
            zenoh.init_log_from_env_or("error")
            _log_done = True


class Publisher:
    """``put(bytes)`` on one key; see :meth:`Session.publisher`."""

    __slots__ = ("_pub", "key")

    def __init__(self, pub, key: str):
        self._pub, self.key = pub, key

    def put(self, data: bytes) -> None:
        self._pub.put(data)

    @property
    def matching(self) -> bool:
        """True when some subscriber matches this key (somewhere in the network)."""
        return self._pub.matching_status


class RingSubscriber:
    """Non-blocking receive for the 1 kHz loop: the newest ``capacity`` payloads are kept,
    older ones dropped when the loop falls behind (``zenoh.handlers.RingChannel``)."""

    __slots__ = ("_sub", "key")

    def __init__(self, sub, key: str):
        self._sub, self.key = sub, key

    def try_recv(self) -> bytes | None:
        s = self._sub.try_recv()
        return None if s is None else s.payload.to_bytes()

    @staticmethod
    def _item(s):
        return s.payload.to_bytes()

    def drain(self, max_n: int) -> list:
        """Up to ``max_n`` waiting items (payloads here), oldest first."""
        out = []
        recv = self._sub.try_recv
        item = self._item
        while len(out) < max_n:
            s = recv()
            if s is None:
                break
            out.append(item(s))
        return out


class SampleRingSubscriber(RingSubscriber):
    """:class:`RingSubscriber` for third-party traffic (the bridge): every sample as
    ``(key, payload bytes, encoding, attachment bytes or None)``. The encoding is an opaque
    token to hand back to :meth:`Session.put_sample` unchanged (``str()`` of it is the
    MIME-like text, e.g. ``text/plain;utf-8``)."""

    __slots__ = ()

    @staticmethod
    def _item(s):
        a = s.attachment
        return (str(s.key_expr), s.payload.to_bytes(), s.encoding,
                None if a is None else a.to_bytes())


def _bind_error(site: SiteConfig, role: str, err: Exception) -> InputError | None:
    msg = str(err)
    mode, listen, connect = site.role(role)
    if "listener" in msg or "in use" in msg or "bind" in msg.lower():
        m = re.search(r"bound to (\S+?):?\s", msg)
        ep = m[1] if m else ", ".join(listen)
        why = ("address already in use (another run on this port?)" if "in use" in msg
               else msg.split(" at ")[0])
        return InputError(site.source, f"{role} listen {ep}", f"cannot listen: {why}")
    if "tls" in msg.lower() and ("certificate" in msg.lower() or "key" in msg.lower()):
        return InputError(site.source, f"{role} tls", f"zenoh rejects the TLS setup: "
                          + " ".join(msg.split())[:300])
    if "Unable to connect" in msg:
        return InputError(site.source, f"{role} connect {', '.join(connect)}",
                          "cannot connect (is the router/peer running?)")
    return None


class Session:
    """A zenoh session for one role. Context manager; everything declared through it is
    undeclared on :meth:`close`."""

    def __init__(self, site: SiteConfig, role: str):
        _init_log()
        self.site, self.role = site, role
        self.keys = Keys.of(site)
        check_files(site, role)   # certificates, keys, dictionary, policy: one line if missing
        try:
            conf = zenoh.Config.from_json5(zenoh_config_json(site, role))
        except zenoh.ZError as e:  # unknown/ill-typed key, in practice from [zenoh.raw]
            raise InputError(site.source, "zenoh.raw", f"zenoh rejects the config: {e}") from None
        try:
            self._z = zenoh.open(conf)
        except zenoh.ZError as e:
            ie = _bind_error(site, role, e)
            if ie is not None:
                raise ie from None
            raise
        self._decl: list = []
        self._put_pubs: dict = {}
        self._closed = False

    # -- context manager --
    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _keep(self, obj):
        self._decl.append(obj)
        return obj

    @property
    def zenoh(self) -> zenoh.Session:
        """The underlying zenoh session (for what this wrapper lacks)."""
        return self._z

    def peers(self) -> list[str]:
        info = self._z.info
        return [str(z) for z in info.peers_zid()] + [str(z) for z in info.routers_zid()]

    # -- publish / subscribe --
    def publisher(self, key: str, *, realtime: bool = True) -> Publisher:
        """A publisher. ``realtime=True`` (samples, control): express (no batching delay),
        priority REAL_TIME, congestion control BLOCK: with DROP zenoh drops a message when
        its transmission queue is momentarily full, which loses samples even on TCP (seen
        in bursts); at ~1 kHz x 123 bytes BLOCK only waits when the link is truly stuck,
        and losses are then the link process's (netem's) business, counted there.
        ``realtime=False`` (telemetry): DATA priority, DROP (never stalls a loop)."""
        if realtime:
            p = self._z.declare_publisher(key, express=True, priority=zenoh.Priority.REAL_TIME,
                                          congestion_control=zenoh.CongestionControl.BLOCK)
        else:
            p = self._z.declare_publisher(key, priority=zenoh.Priority.DATA,
                                          congestion_control=zenoh.CongestionControl.DROP)
        return Publisher(self._keep(p), key)

    def ring_subscriber(self, key: str, capacity: int = 4096) -> RingSubscriber:
        """Non-blocking subscriber (``try_recv``/``drain``) for the 1 kHz loop."""
        sub = self._z.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        return RingSubscriber(self._keep(sub), key)

    def sample_subscriber(self, key: str, capacity: int = 65536) -> SampleRingSubscriber:
        """Non-blocking subscriber yielding ``(key, payload, encoding, attachment)``; the
        oldest samples are dropped beyond ``capacity`` waiting (``RingChannel``)."""
        sub = self._z.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        return SampleRingSubscriber(self._keep(sub), key)

    def put_sample(self, key: str, data: bytes, encoding=None, attachment: bytes | None = None) -> None:
        """Put ``data`` on ``key`` with the encoding (as given by
        :meth:`SampleRingSubscriber.drain`, or a string) and attachment kept; REAL_TIME +
        BLOCK + express like :meth:`publisher`. A publisher is declared for each of the first
        :data:`MAX_PUT_PUBLISHERS` keys (a declared publisher puts faster)."""
        pub = self._put_pubs.get(key)
        if pub is None:
            if len(self._put_pubs) >= MAX_PUT_PUBLISHERS:   # many keys: no publisher each
                self._z.put(key, data, encoding=encoding, attachment=attachment,
                            priority=zenoh.Priority.REAL_TIME,
                            congestion_control=zenoh.CongestionControl.BLOCK, express=True)
                return
            pub = self._put_pubs[key] = self._keep(self._z.declare_publisher(
                key, express=True, priority=zenoh.Priority.REAL_TIME,
                congestion_control=zenoh.CongestionControl.BLOCK))
        pub.put(data, encoding=encoding, attachment=attachment)

    def callback_subscriber(self, key: str, fn: Callable[[bytes, str], None]) -> None:
        """Call ``fn(payload, key)`` for every sample (on a zenoh-owned Python thread)."""
        def cb(s: zenoh.Sample) -> None:
            fn(s.payload.to_bytes(), str(s.key_expr))
        self._keep(self._z.declare_subscriber(key, cb))

    # -- liveliness --
    def liveliness_token(self, key: str):
        """Declare a liveliness token on ``key``; it vanishes when undeclared or the
        session dies (also by crash: remote peers see the transport close)."""
        return self._keep(self._z.liveliness().declare_token(key))

    def watch_liveliness(self, key_expr: str, fn: Callable[[str, bool], None], *,
                         history: bool = True) -> None:
        """Call ``fn(key, alive)``: True when a token appears (PUT), False when it goes
        (DELETE). ``history=True`` also reports the tokens already present."""
        def cb(s: zenoh.Sample) -> None:
            fn(str(s.key_expr), s.kind == zenoh.SampleKind.PUT)
        self._keep(self._z.liveliness().declare_subscriber(key_expr, cb, history=history))

    # -- query --
    def queryable(self, key: str, fn: Callable[[], bytes]) -> None:
        """Answer every query on ``key`` with ``fn()`` (e.g. a status telemetry map)."""
        def cb(q: zenoh.Query) -> None:
            try:
                q.reply(key, fn())
            except Exception as e:  # noqa: BLE001: report to the querier, keep serving
                q.reply_err(f"{type(e).__name__}: {e}")
        self._keep(self._z.declare_queryable(key, cb))

    def get(self, key: str, timeout_s: float = 1.0) -> list[bytes]:
        """Query ``key`` (may contain wildcards); the ok replies' payloads."""
        out = []
        for reply in self._z.get(key, timeout=timeout_s):
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
        return out

    def put(self, key: str, data: bytes) -> None:
        """One-off put (control messages), REAL_TIME + BLOCK like :meth:`publisher`."""
        self._z.put(key, data, priority=zenoh.Priority.REAL_TIME,
                    congestion_control=zenoh.CongestionControl.BLOCK, express=True)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for obj in reversed(self._decl):
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001: already gone with a dying session
                pass
        self._decl.clear()
        self._z.close()


def open_session(site: SiteConfig, role: str, connect_wait_s: float = 0.0) -> Session:
    """Open ``role``'s zenoh session as the site says (``with open_session(...) as s:``).

    Raises :class:`InputError` naming the endpoint when a listen endpoint cannot be bound
    or a client cannot reach its router. ``connect_wait_s``: keep trying that long for a
    router that is not up yet (a dashboard started beside ``teleop-net run``, which
    writes the run's site file before its router listens).
    """
    t_end = time.monotonic() + max(connect_wait_s, 0.0)
    while True:
        try:
            return Session(site, role)
        except InputError as e:
            if "cannot connect" not in e.why or time.monotonic() >= t_end:
                raise
        time.sleep(0.2)


def run_router(site: SiteConfig, stop: threading.Event | None = None) -> None:
    """Run the site's ``router`` role (mode from ``[roles.router]``) until ``stop`` is set
    or KeyboardInterrupt; the session forwards everything, nothing else to do."""
    stop = stop or threading.Event()
    with open_session(site, "router") as s:
        s.liveliness_token(s.keys.alive("router"))
        try:
            while not stop.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass


def wait_until(pred: Callable[[], bool], timeout_s: float, poll_s: float = 0.01) -> bool:
    """Poll ``pred`` until true or ``timeout_s`` passes; its last value."""
    end = time.monotonic() + timeout_s
    while True:
        if pred():
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(poll_s)
