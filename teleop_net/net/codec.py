"""Wire codec: msgpack messages with a schema version, hostile-input safe.

No zenoh here: the transport moves ``bytes``, this module gives them meaning.

Sample packet (master -> slave wave ``u_m``, slave -> master ``v_s``), a msgpack array::

    [version, kind, role, payload, crc32]

- ``version``: :data:`SCHEMA_VERSION` (positive int).
- ``kind``: :data:`KIND_SAMPLE`.
- ``role``: ``ROLE_MASTER`` (0) or ``ROLE_SLAVE`` (1), the sender.
- ``payload``: bin, the packet row as ``PK_WIDTH`` little-endian float64 (112 bytes); the
  columns are ``kernels.layout.PK_*`` (seq, t_send [s, sender's clock], wave (3), q (3)
  [rad], qd (3) [rad/s], tau* (3) [N m]).
- ``crc32``: ``zlib.crc32(payload)`` as an unsigned int, so a bit flipped on the way (the
  link's netem ``corrupt``) is detected and the packet rejected, as a UDP/TCP checksum
  would have rejected it on a real wire.

:func:`encode_sample` always writes the same 123-byte layout (``fixarray 5``, fixints,
``bin8``, ``uint32``); :func:`decode_sample` has a fast path for exactly that layout and
falls back to a limited ``msgpack.unpackb`` for anything else, so any valid msgpack
encoding of the same array decodes alike.

Ahead envelope (link -> receiving node, ``.../m2s/ahead`` and ``.../s2m/ahead``), a msgpack
array ``[version, KIND_AHEAD, t_due, sample]``: ``t_due`` (float64) the instant [s, run
time] at which the receiver must first see the sample, as the link's delivery policy
decided it, and ``sample`` (bin) the sample packet's bytes as the link forwards them
(corrupted when netem ``corrupt`` hit it). :func:`encode_ahead` writes a fixed 138-byte
layout; :func:`decode_ahead` checks it (any valid msgpack encoding of the same array is
accepted).

Probe packet (``teleop-net probe``, :mod:`teleop_net.runtime.probe`): a sample packet
(the same 123 bytes, so the link plans, delays and forwards it like any sample) whose row
holds ``PK_SEQ`` its sequence number, ``PK_TSEND`` its send instant [s, the sender's
clock], and in the three wave columns (:data:`PR_ECHO_SEQ`, :data:`PR_ECHO_T1`,
:data:`PR_ECHO_T2`) the echo of the newest probe packet the sender has received from the
other end: that packet's seq (-1: none yet), its send instant t1 [s, the other end's clock]
and its arrival t2 [s, this sender's clock] (NTP's symmetric mode: every packet is also the
second half of a round trip). The other columns are 0. The slave end's report
(:func:`encode_probe_report`) is a msgpack map ``{"v", "kind": "probe-report", "sent",
"extra", "seq", "t_send", "t_recv"}`` with the three arrays as little-endian int64/float64
bytes and ``extra`` a map of scalars (the end's own send timing).

Telemetry and control messages are msgpack maps ``{"v": version, ...}`` with flat
``str -> float | int | bool | str | list[float]`` fields (telemetry also requires
``"role"`` (str) and ``"t"`` [s]; control requires ``"cmd"`` (str)).

Every ``decode_*`` raises only :class:`DecodeError` for any input (bytes of any length
and content, any msgpack object), with a short :attr:`DecodeError.reason` code.
"""

from __future__ import annotations

import math
import re
import struct
import zlib
from typing import Any

import msgpack
import numpy as np

from ..kernels.layout import PK_SEQ, PK_TSEND, PK_WAVE, PK_WIDTH, ROLE_MASTER, ROLE_SLAVE

SCHEMA_VERSION = 1

KIND_SAMPLE = 1
KIND_TELEMETRY = 2
KIND_CONTROL = 3
KIND_AHEAD = 4

MAX_PACKET_BYTES = 512        # sample packets: anything larger is rejected before unpacking
MAX_TELEMETRY_BYTES = 16384   # telemetry maps
MAX_CONTROL_BYTES = 4096      # control maps
MAX_FIELDS = 256              # fields per telemetry/control map
MAX_LIST_LEN = 1024           # float list field length
MAX_STR_LEN = 1024            # string values (and keys)

PAYLOAD_BYTES = PK_WIDTH * 8
ROLES = (ROLE_MASTER, ROLE_SLAVE)

REASONS = ("type", "oversized", "truncated", "trailing", "not-msgpack", "structure", "version",
           "kind", "role", "shape", "nonfinite", "crc", "field")

# the fixed layout encode_sample writes: fixarray(5) ver kind role bin8(112) <payload> uint32 <crc>
_HDR = bytes([0x95, SCHEMA_VERSION, KIND_SAMPLE])
_BIN_HDR = bytes([0xC4, PAYLOAD_BYTES])
_P0 = 6                          # payload offset
_P1 = _P0 + PAYLOAD_BYTES        # 118: the 0xce uint32 marker
SAMPLE_BYTES = _P1 + 5           # 123
_UINT32 = 0xCE
_CRC = struct.Struct(">I")
_F64 = struct.Struct("<d")   # one little-endian float64 of the packet row
_ROW = struct.Struct(f"<{PK_WIDTH}d")
_F8 = np.dtype("<f8")

_UNPACK_SAMPLE = dict(raw=False, strict_map_key=True, use_list=True, max_str_len=64,
                      max_bin_len=PAYLOAD_BYTES, max_array_len=8, max_map_len=8, max_ext_len=0)


class DecodeError(ValueError):
    """A received message was rejected. ``reason`` is a short code (see :data:`REASONS`)."""

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


class DecodeCounters:
    """Rejections counted by reason, for telemetry (``as_dict`` gives ``{reason: n}``)."""

    __slots__ = ("counts", "total")

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.total = 0

    def add(self, err: DecodeError | str) -> None:
        """Count one rejection (a :class:`DecodeError` or its reason)."""
        reason = err.reason if isinstance(err, DecodeError) else str(err)
        self.counts[reason] = self.counts.get(reason, 0) + 1
        self.total += 1

    def as_dict(self) -> dict[str, int]:
        return dict(self.counts)

    def __repr__(self) -> str:
        return f"DecodeCounters(total={self.total}, {self.counts})"


# ---- sample packets -----------------------------------------------------------------------

def encode_sample(row: np.ndarray, role: int) -> bytes:
    """Pack one packet row (float64[PK_WIDTH]) sent by ``role`` into 123 bytes.

    Non-finite values are sent as they are (the receiver rejects them); the 1 kHz loop
    never raises here for data, only for a wrong shape or role (programming errors).
    """
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    if row.shape != (PK_WIDTH,):
        raise ValueError(f"row must have shape ({PK_WIDTH},), got {row.shape}")
    payload = row.astype(_F8, copy=False).tobytes()
    return b"".join((_HDR, bytes((role,)), _BIN_HDR, payload, b"\xce",
                     _CRC.pack(zlib.crc32(payload))))


def _as_bytes(data: Any, limit: int) -> bytes:
    if not isinstance(data, bytes):
        if isinstance(data, (bytearray, memoryview)):
            data = bytes(data)
        else:
            raise DecodeError("type", type(data).__name__)
    if len(data) > limit:
        raise DecodeError("oversized", f"{len(data)} > {limit} bytes")
    if not data:
        raise DecodeError("truncated", "empty")
    return data


def _unpack(data: bytes, opts: dict) -> Any:
    try:
        return msgpack.unpackb(data, **opts)
    except msgpack.ExtraData:
        raise DecodeError("trailing", "bytes after the message") from None
    except Exception as e:  # noqa: BLE001: msgpack raises many types on hostile input
        if isinstance(e, ValueError) and "incomplete" in str(e):
            raise DecodeError("truncated", "incomplete msgpack") from None
        if isinstance(e, ValueError) and "exceeds max" in str(e):
            raise DecodeError("oversized", "a string, bin, array or map over its limit") from None
        raise DecodeError("not-msgpack", type(e).__name__) from None


def _is_int(x: Any) -> bool:
    return type(x) is int


def _slow_sample(data: bytes) -> tuple[int, bytes, int]:
    """Full check of a sample packet in any msgpack encoding -> (role, payload, crc)."""
    obj = _unpack(data, _UNPACK_SAMPLE)
    if not isinstance(obj, list) or len(obj) != 5:
        raise DecodeError("structure", "not a 5-element array")
    ver, kind, role, payload, crc = obj
    if not _is_int(ver) or ver != SCHEMA_VERSION:
        raise DecodeError("version", repr(ver)[:32])
    if not _is_int(kind) or kind != KIND_SAMPLE:
        raise DecodeError("kind", repr(kind)[:32])
    if not _is_int(role) or role not in ROLES:
        raise DecodeError("role", repr(role)[:32])
    if not isinstance(payload, bytes) or len(payload) != PAYLOAD_BYTES:
        raise DecodeError("shape", f"payload is not {PAYLOAD_BYTES} bytes")
    if not _is_int(crc) or not 0 <= crc < 2**32:
        raise DecodeError("structure", "crc is not a uint32")
    return role, payload, crc


def decode_sample(data: bytes, out_row: np.ndarray) -> int:
    """Check and unpack a sample packet into ``out_row`` (float64[PK_WIDTH]); return role.

    ``out_row`` is written only when the packet is accepted. Raises :class:`DecodeError`
    (and nothing else) for any rejected input.
    """
    if (type(data) is bytes and len(data) == SAMPLE_BYTES and data[:3] == _HDR
            and data[4:6] == _BIN_HDR and data[_P1] == _UINT32 and data[3] in ROLES):
        role = data[3]
        payload = data[_P0:_P1]
        crc = _CRC.unpack_from(data, _P1 + 1)[0]
    else:
        role, payload, crc = _slow_sample(_as_bytes(data, MAX_PACKET_BYTES))
    if zlib.crc32(payload) != crc:
        raise DecodeError("crc", "payload checksum mismatch")
    vals = _ROW.unpack(payload)
    # plain float sum: nan/inf anywhere makes it non-finite, and no numpy RuntimeWarning
    # on hostile input (a finite row whose sum overflows, |x| ~ 1e307, is rejected too)
    if not math.isfinite(sum(vals)):
        raise DecodeError("nonfinite", "nan or inf in the row")
    out_row[:] = vals
    return role


def _peek(data: bytes, col: int) -> float:
    """Column ``col`` of a sample packet's row, without the CRC or full-row checks."""
    if (type(data) is bytes and len(data) == SAMPLE_BYTES and data[:3] == _HDR
            and data[4:6] == _BIN_HDR and data[_P1] == _UINT32):
        return _F64.unpack_from(data, _P0 + 8 * col)[0]
    payload = _slow_sample(_as_bytes(data, MAX_PACKET_BYTES))[1]
    return _F64.unpack_from(payload, 8 * col)[0]


def peek_seq(data: bytes) -> int:
    """Sequence number of a sample packet without the CRC or full-row checks (the link)."""
    seq = _peek(data, PK_SEQ)
    if not math.isfinite(seq) or seq != int(seq):
        raise DecodeError("shape", "seq is not an integer")
    return int(seq)


def peek_tsend(data: bytes) -> float:
    """Send instant (``PK_TSEND`` [s], the sender's run time) of a sample packet without
    the CRC or full-row checks (the link plans the delay from it). Raises DecodeError."""
    t = _peek(data, PK_TSEND)
    if not math.isfinite(t):
        raise DecodeError("nonfinite", "t_send is not finite")
    return t


# fixarray(4) ver kind 0xcb <t_due f64 big-endian> 0xc4 <len> <sample bytes>
_AHEAD_HDR = bytes([0x94, SCHEMA_VERSION, KIND_AHEAD, 0xCB])
_DUE = struct.Struct(">d")
_A_DATA = 4 + 8 + 2              # offset of the sample bytes in the fixed layout
MAX_AHEAD_BYTES = MAX_PACKET_BYTES + 16
_UNPACK_AHEAD = dict(raw=False, strict_map_key=True, use_list=True, max_str_len=64,
                     max_bin_len=MAX_PACKET_BYTES, max_array_len=8, max_map_len=8,
                     max_ext_len=0)


def encode_ahead(sample: bytes, t_due: float) -> bytes:
    """Wrap a sample packet's bytes with the instant it is due at the receiver."""
    if len(sample) > 255:
        raise ValueError("sample packets are at most 255 bytes in an ahead envelope")
    return b"".join((_AHEAD_HDR, _DUE.pack(float(t_due)), bytes([0xC4, len(sample)]), sample))


def decode_ahead(data: bytes) -> tuple[float, bytes]:
    """``(t_due, sample bytes)`` of an ahead envelope; raises only :class:`DecodeError`.
    The sample itself is checked by :func:`decode_sample`."""
    if (type(data) is bytes and len(data) > _A_DATA and data[:4] == _AHEAD_HDR
            and data[12] == 0xC4 and data[13] == len(data) - _A_DATA):
        t_due = _DUE.unpack_from(data, 4)[0]
        sample = data[_A_DATA:]
    else:
        obj = _unpack(_as_bytes(data, MAX_AHEAD_BYTES), _UNPACK_AHEAD)
        if not isinstance(obj, list) or len(obj) != 4:
            raise DecodeError("structure", "not a 4-element array")
        ver, kind, t_due, sample = obj
        if not _is_int(ver) or ver != SCHEMA_VERSION:
            raise DecodeError("version", repr(ver)[:32])
        if not _is_int(kind) or kind != KIND_AHEAD:
            raise DecodeError("kind", repr(kind)[:32])
        if type(t_due) is not float or not isinstance(sample, bytes):
            raise DecodeError("structure", "t_due is not a float or sample not bin")
    if not math.isfinite(t_due):
        raise DecodeError("nonfinite", "t_due is not finite")
    return t_due, sample


def corrupt_bytes(data: bytes, rng_u64: int) -> bytes:
    """Flip one bit, chosen by ``rng_u64``, inside the payload (netem ``corrupt``).

    For a packet not in :func:`encode_sample`'s layout, a bit of the whole message.
    """
    if not data:
        return data
    b = bytearray(data)
    if len(b) == SAMPLE_BYTES and b[:3] == _HDR and b[4:6] == _BIN_HDR:
        bit = int(rng_u64) % (PAYLOAD_BYTES * 8)
        b[_P0 + bit // 8] ^= 1 << (bit % 8)
    else:
        bit = int(rng_u64) % (len(b) * 8)
        b[bit // 8] ^= 1 << (bit % 8)
    return bytes(b)


# ---- probe packets and report (teleop-net probe) -------------------------------------------

PR_ECHO_SEQ = PK_WAVE        # seq of the newest packet received from the other end (-1: none)
PR_ECHO_T1 = PK_WAVE + 1     # its send instant [s, the other end's clock]
PR_ECHO_T2 = PK_WAVE + 2     # its arrival [s, this sender's clock]
MAX_PROBE_REPORT_BYTES = 1 << 28
_PROBE_KIND = "probe-report"


def encode_probe(seq: int, t_send: float, echo_seq: int, echo_t1: float, echo_t2: float,
                 role: int) -> bytes:
    """A probe packet (a sample packet, see the module docstring) sent by ``role``."""
    row = np.zeros(PK_WIDTH)
    row[PK_SEQ], row[PK_TSEND] = seq, t_send
    row[PR_ECHO_SEQ], row[PR_ECHO_T1], row[PR_ECHO_T2] = echo_seq, echo_t1, echo_t2
    return encode_sample(row, role)


def decode_probe(data: bytes) -> tuple[int, int, float, int, float, float]:
    """``(role, seq, t_send, echo_seq, echo_t1, echo_t2)`` of a probe packet; raises
    only :class:`DecodeError` (a sample packet's checks, then integral seqs)."""
    row = np.empty(PK_WIDTH)
    role = decode_sample(data, row)
    seq, echo = row[PK_SEQ], row[PR_ECHO_SEQ]
    if seq != int(seq) or echo != int(echo) or seq < 0 or echo < -1:
        raise DecodeError("shape", "probe seq is not a non-negative integer")
    return (role, int(seq), float(row[PK_TSEND]), int(echo), float(row[PR_ECHO_T1]),
            float(row[PR_ECHO_T2]))


def encode_probe_report(seq: np.ndarray, t_send: np.ndarray, t_recv: np.ndarray,
                        sent: int, extra: dict | None = None) -> bytes:
    """The slave end's arrivals: seq (int64), the master end's send stamp and this end's
    arrival stamp [s] of each probe packet received, how many it sent itself, and
    ``extra`` scalars (its own timing: ``send_late_p99_ms``, ...)."""
    n = len(seq)
    if not (len(t_send) == len(t_recv) == n):
        raise ValueError("seq, t_send and t_recv must have one length")
    extra = {str(k): v for k, v in (extra or {}).items() if type(v) in (bool, int, float)}
    return msgpack.packb({"v": SCHEMA_VERSION, "kind": _PROBE_KIND, "sent": int(sent),
                          "extra": extra,
                          "seq": np.asarray(seq, "<i8").tobytes(),
                          "t_send": np.asarray(t_send, "<f8").tobytes(),
                          "t_recv": np.asarray(t_recv, "<f8").tobytes()}, use_bin_type=True)


def decode_probe_report(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, dict]:
    """``(seq, t_send, t_recv, sent, extra)`` of a report; raises only :class:`DecodeError`."""
    obj = _unpack(_as_bytes(data, MAX_PROBE_REPORT_BYTES),
                  dict(raw=False, strict_map_key=True, max_bin_len=MAX_PROBE_REPORT_BYTES,
                       max_str_len=64, max_array_len=8, max_map_len=64, max_ext_len=0))
    if not isinstance(obj, dict) or obj.get("kind") != _PROBE_KIND:
        raise DecodeError("kind", "not a probe report")
    if obj.get("v") != SCHEMA_VERSION or type(obj.get("v")) is not int:
        raise DecodeError("version", repr(obj.get("v"))[:32])
    sent = obj.get("sent")
    arrs = [obj.get(k) for k in ("seq", "t_send", "t_recv")]
    if not _is_int(sent) or sent < 0 or not all(isinstance(a, bytes) for a in arrs):
        raise DecodeError("structure", "sent or an array missing")
    if len({len(a) for a in arrs}) != 1 or len(arrs[0]) % 8:
        raise DecodeError("shape", "arrays of different lengths")
    seq = np.frombuffer(arrs[0], "<i8")
    t_send, t_recv = (np.frombuffer(a, "<f8") for a in arrs[1:])
    if not (np.isfinite(t_send).all() and np.isfinite(t_recv).all()):
        raise DecodeError("nonfinite", "nan or inf in a stamp")
    extra = obj.get("extra", {})
    if not isinstance(extra, dict) or len(extra) > 64 or not all(
            isinstance(k, str) and type(v) in (bool, int, float) for k, v in extra.items()):
        raise DecodeError("field", "extra is not a map of scalars")
    return seq, t_send, t_recv, sent, extra


# ---- telemetry and control maps -----------------------------------------------------------

_KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-]{0,63}\Z")
_UNPACK_MAP = dict(raw=False, strict_map_key=True, use_list=True, max_str_len=MAX_STR_LEN,
                   max_bin_len=MAX_STR_LEN, max_array_len=MAX_LIST_LEN, max_map_len=MAX_FIELDS,
                   max_ext_len=0)


def _np_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _check_value(k: str, v: Any) -> bool:
    t = type(v)
    if t is float or t is int or t is bool or t is str:
        return t is not str or len(v) <= MAX_STR_LEN
    if t is list:
        return len(v) <= MAX_LIST_LEN and all(type(x) is float or type(x) is int for x in v)
    return False


def _check_map(obj: Any, required: dict[str, tuple[type, ...]]) -> dict:
    if not isinstance(obj, dict):
        raise DecodeError("structure", "not a map")
    ver = obj.get("v")
    if not _is_int(ver) or ver != SCHEMA_VERSION:
        raise DecodeError("version", repr(ver)[:32])
    for name, types in required.items():
        if type(obj.get(name)) not in types:
            raise DecodeError("field", f"{name!r} missing or of the wrong type")
    for k, v in obj.items():
        if not isinstance(k, str) or not _KEY_RE.match(k):
            raise DecodeError("field", f"bad key {str(k)[:32]!r}")
        if not _check_value(k, v):
            raise DecodeError("field", f"{k!r}: unsupported value type {type(v).__name__}")
    return obj


def _encode_map(d: dict, required: dict[str, tuple[type, ...]], limit: int) -> bytes:
    data = msgpack.packb({"v": SCHEMA_VERSION, **d}, default=_np_default, use_bin_type=True)
    if len(data) > limit:
        raise ValueError(f"message is {len(data)} bytes > {limit}")
    try:  # the sender checks what the receiver will: no message it could not decode
        _check_map(msgpack.unpackb(data, raw=False), required)
    except DecodeError as e:
        raise ValueError(f"cannot encode: {e}") from None
    return data


_TELEMETRY_REQ = {"role": (str,), "t": (float, int)}
_CONTROL_REQ = {"cmd": (str,)}


def encode_telemetry(d: dict) -> bytes:
    """Pack a telemetry map (needs ``role`` (str) and ``t`` [s]; ``v`` is added).

    numpy scalars and 1-d arrays are converted; a field of another type is a ValueError.
    """
    return _encode_map(d, _TELEMETRY_REQ, MAX_TELEMETRY_BYTES)


def decode_telemetry(data: bytes) -> dict:
    """Unpack a telemetry map (including ``v``); :class:`DecodeError` on anything else."""
    obj = _unpack(_as_bytes(data, MAX_TELEMETRY_BYTES), _UNPACK_MAP)
    return _check_map(obj, _TELEMETRY_REQ)


def encode_control(d: dict) -> bytes:
    """Pack a control map, e.g. ``{"cmd": "start", "t0_wall": 1.7e9, "run": "r1"}``."""
    return _encode_map(d, _CONTROL_REQ, MAX_CONTROL_BYTES)


def decode_control(data: bytes) -> dict:
    """Unpack a control map (including ``v``); :class:`DecodeError` on anything else."""
    obj = _unpack(_as_bytes(data, MAX_CONTROL_BYTES), _UNPACK_MAP)
    return _check_map(obj, _CONTROL_REQ)
