"""Codec: bit-exact round trips; every hostile input is a DecodeError with the right reason."""

from __future__ import annotations

import os
import struct
import zlib

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleop_net.net import codec
from teleop_net.net.codec import (MAX_PACKET_BYTES, SAMPLE_BYTES, SCHEMA_VERSION, DecodeCounters,
                              DecodeError, corrupt_bytes, decode_control, decode_sample,
                              decode_telemetry, encode_control, encode_sample,
                              encode_telemetry, peek_seq)
from teleop_net.kernels.layout import PK_SEQ, PK_TSEND, PK_WIDTH, ROLE_MASTER, ROLE_SLAVE


def row(seed=0, seq=7):
    r = np.random.default_rng(seed).normal(size=PK_WIDTH) * 10.0 ** np.arange(-7, 7)
    r[PK_SEQ] = seq
    r[PK_TSEND] = 12.345
    return r


def reason(data, fn=None):
    out = np.full(PK_WIDTH, -1.0)
    with pytest.raises(DecodeError) as ei:
        (fn or (lambda d: decode_sample(d, out)))(data)
    if fn is None:
        assert (out == -1.0).all(), "out_row written on a rejected packet"
    return ei.value.reason


def pack(*items):
    return msgpack.packb(list(items), use_bin_type=True)


# ---- round trips ---------------------------------------------------------------------------

@pytest.mark.parametrize("role", [ROLE_MASTER, ROLE_SLAVE])
def test_round_trip_bit_exact(role):
    r = row()
    r[3] = -0.0
    r[4] = 5e-324  # subnormal
    data = encode_sample(r, role)
    assert len(data) == SAMPLE_BYTES
    out = np.empty(PK_WIDTH)
    assert decode_sample(data, out) == role
    assert out.tobytes() == r.tobytes()
    assert peek_seq(data) == 7


def test_wire_format_is_plain_msgpack():
    r = row()
    ver, kind, role, payload, crc = msgpack.unpackb(encode_sample(r, ROLE_SLAVE))
    assert (ver, kind, role) == (SCHEMA_VERSION, codec.KIND_SAMPLE, ROLE_SLAVE)
    assert payload == r.astype("<f8").tobytes() and crc == zlib.crc32(payload)


def test_other_msgpack_encoding_of_same_packet_decodes():
    r = row()
    p = r.tobytes()
    small_crc = pack(1, 1, 0, p, 5)           # crc in a fixint: not the fast layout
    assert reason(small_crc) == "crc"
    data = msgpack.packb([1, 1, 0, p, zlib.crc32(p)])
    out = np.empty(PK_WIDTH)
    assert decode_sample(data, out) == 0 and out.tobytes() == p
    # non-canonical but valid msgpack (uint8 version, bin16 payload, uint64 crc): slow path
    r[PK_SEQ] = 99
    p = r.tobytes()
    alt = (b"\x95\xcc\x01\x01\x01\xc5\x00\x70" + p + b"\xcf" +
           struct.pack(">Q", zlib.crc32(p)))
    assert msgpack.unpackb(alt) == [1, 1, 1, p, zlib.crc32(p)]
    assert decode_sample(alt, out) == 1 and out.tobytes() == p
    assert peek_seq(alt) == 99


def test_encode_rejects_programming_errors():
    with pytest.raises(ValueError):
        encode_sample(np.zeros(3), 0)
    with pytest.raises(ValueError):
        encode_sample(np.zeros(PK_WIDTH), 5)


# ---- rejections ----------------------------------------------------------------------------

def test_truncated_every_length():
    data = encode_sample(row(), 0)
    for n in range(len(data)):
        assert reason(data[:n]) == "truncated", n


def test_oversized_before_unpacking():
    assert reason(b"\x00" * (MAX_PACKET_BYTES + 1)) == "oversized"


def test_trailing_and_garbage():
    data = encode_sample(row(), 0)
    assert reason(data + b"\x00") == "trailing"
    assert reason(b"\xc1") == "not-msgpack"          # reserved byte
    assert reason(b"hello world") in ("trailing", "not-msgpack")
    assert reason("text") == "type"
    assert reason(None) == "type"


def test_structure_version_kind_role_shape():
    p = row().tobytes()
    c = zlib.crc32(p)
    assert reason(pack(1, 1, 0, p)) == "structure"
    assert reason(msgpack.packb({"v": 1})) == "structure"
    assert reason(pack(2, 1, 0, p, c)) == "version"
    assert reason(pack("1", 1, 0, p, c)) == "version"
    assert reason(pack(True, 1, 0, p, c)) == "version"
    assert reason(pack(1, 2, 0, p, c)) == "kind"
    assert reason(pack(1, 1, 2, p, c)) == "role"
    assert reason(pack(1, 1, 0, p[:-8], zlib.crc32(p[:-8]))) == "shape"
    assert reason(pack(1, 1, 0, "x" * 12, c)) == "shape"
    assert reason(pack(1, 1, 0, "x" * 112, c)) == "oversized"   # over max_str_len
    assert reason(pack(1, 1, 0, p, -1)) == "structure"


def test_version_byte_in_fast_layout():
    data = bytearray(encode_sample(row(), 0))
    data[1] = 2
    assert reason(bytes(data)) == "version"


def test_every_single_bit_flip_of_payload_is_caught():
    data = encode_sample(row(), ROLE_MASTER)
    for bit in range(112 * 8):
        bad = corrupt_bytes(data, bit)
        assert bad != data and len(bad) == len(data)
        assert reason(bad) == "crc"


def test_corrupt_bytes_flips_exactly_one_payload_bit():
    data = encode_sample(row(), 0)
    rng = np.random.default_rng(1)
    for u in rng.integers(0, 2**63, size=200):
        bad = corrupt_bytes(data, int(u))
        diff = [i for i in range(len(data)) if bad[i] != data[i]]
        assert len(diff) == 1 and 6 <= diff[0] < 118
        assert bin(bad[diff[0]] ^ data[diff[0]]).count("1") == 1


def test_nonfinite_rejected():
    for v in (np.nan, np.inf, -np.inf):
        r = row()
        r[9] = v
        assert reason(encode_sample(r, 0)) == "nonfinite"
    r = row()
    r[2] = 1e300
    r[3] = -1.7e308                   # finite, huge: accepted
    out = np.empty(PK_WIDTH)
    decode_sample(encode_sample(r, 0), out)
    assert out[2] == 1e300 and out[3] == -1.7e308


def test_peek_seq():
    assert peek_seq(encode_sample(row(seq=123456), 1)) == 123456
    r = row()
    r[PK_SEQ] = 1.5
    assert reason(encode_sample(r, 0), peek_seq) == "shape"
    assert reason(b"\x95", peek_seq) == "truncated"


def test_decode_counters():
    c = DecodeCounters()
    for data in (b"", b"\xc1", b"\xc1"):
        try:
            decode_sample(data, np.empty(PK_WIDTH))
        except DecodeError as e:
            c.add(e)
    assert c.total == 3 and c.as_dict() == {"truncated": 1, "not-msgpack": 2}


# ---- telemetry and control -----------------------------------------------------------------

def test_telemetry_round_trip():
    d = {"role": "slave", "t": 1.5, "n_rx": np.int64(3), "late_p99_us": np.float64(12.5),
         "q": np.array([0.1, 0.2, 0.3]), "state": "running", "safe": False}
    out = decode_telemetry(encode_telemetry(d))
    assert out == {"v": SCHEMA_VERSION, "role": "slave", "t": 1.5, "n_rx": 3,
                   "late_p99_us": 12.5, "q": [0.1, 0.2, 0.3], "state": "running", "safe": False}


def test_telemetry_rejections():
    r = lambda obj: reason(msgpack.packb(obj, use_bin_type=True), decode_telemetry)  # noqa: E731
    assert r([1, 2]) == "structure"
    assert r({"role": "m", "t": 0.0}) == "version"
    assert r({"v": 9, "role": "m", "t": 0.0}) == "version"
    assert r({"v": 1, "t": 0.0}) == "field"
    assert r({"v": 1, "role": "m", "t": "now"}) == "field"
    assert r({"v": 1, "role": "m", "t": 0.0, "x": {"nested": 1}}) == "field"
    assert r({"v": 1, "role": "m", "t": 0.0, "x": [1.0, "a"]}) == "field"
    assert r({"v": 1, "role": "m", "t": 0.0, "x": b"bin"}) == "field"
    assert r({"v": 1, "role": "m", "t": 0.0, "bad key!": 1}) == "field"
    assert reason(msgpack.packb({1: 2}), decode_telemetry) == "not-msgpack"  # int map key
    assert reason(b"\x00" * 20000, decode_telemetry) == "oversized"
    with pytest.raises(ValueError):
        encode_telemetry({"role": "m"})
    with pytest.raises(ValueError):
        encode_telemetry({"role": "m", "t": 0.0, "x": {"a": 1}})


def test_control_round_trip_and_rejections():
    d = {"cmd": "start", "t0_wall": 1.7e9, "run": "r1"}
    assert decode_control(encode_control(d)) == {"v": 1, **d}
    assert decode_control(encode_control({"cmd": "stop"})) == {"v": 1, "cmd": "stop"}
    assert reason(msgpack.packb({"v": 1}), decode_control) == "field"
    assert reason(msgpack.packb({"v": 1, "cmd": 3}), decode_control) == "field"
    assert reason(encode_sample(row(), 0), decode_control) == "structure"


# ---- hostile input: only DecodeError, ever -------------------------------------------------

def _only_decode_error(data):
    out = np.zeros(PK_WIDTH)
    for fn in (lambda d: decode_sample(d, out), peek_seq, decode_telemetry, decode_control):
        try:
            fn(data)
        except DecodeError as e:
            assert e.reason in codec.REASONS
    corrupt_bytes(data, 12345)


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=700))
def test_arbitrary_bytes_only_decode_error(data):
    _only_decode_error(data)


@settings(max_examples=2000, deadline=None)
@given(st.binary(min_size=SAMPLE_BYTES, max_size=SAMPLE_BYTES))
def test_arbitrary_bytes_with_valid_header(data):
    hdr = encode_sample(row(), 0)[:6]
    _only_decode_error(hdr + data[6:118] + b"\xce" + data[119:])


_leaf = (st.none() | st.booleans() | st.integers(min_value=-2**63, max_value=2**64 - 1)
         | st.floats() | st.text(max_size=12) | st.binary(max_size=120)
         | st.sampled_from(["v", "role", "t", "cmd", 1, 0, 112]))
_inner = _leaf | st.lists(_leaf, max_size=3)   # one nesting level: st.recursive is slow
_obj = (_leaf | st.lists(_inner, max_size=6)
        | st.dictionaries(st.sampled_from(["v", "role", "t", "cmd", "x", 1]), _inner,
                          max_size=6))


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_obj)
def test_arbitrary_msgpack_objects_only_decode_error(obj):
    _only_decode_error(msgpack.packb(obj, use_bin_type=True))


@settings(max_examples=500, deadline=None)
@given(st.lists(_leaf, min_size=5, max_size=5))
def test_arbitrary_five_arrays(items):
    _only_decode_error(msgpack.packb(items, use_bin_type=True))


def test_ext_types_and_deep_nesting():
    _only_decode_error(msgpack.packb(msgpack.ExtType(5, b"xx")))
    _only_decode_error(b"\x91" * 400 + b"\x00")
    _only_decode_error(b"\x81\xa1a" * 100 + b"\x00")
    _only_decode_error(struct.pack(">BI", 0xDD, 2**31))   # array32 claiming 2**31 items
    _only_decode_error(struct.pack(">BI", 0xC6, 2**31))   # bin32 claiming 2 GB


# ---- ahead envelopes (link -> receiving node) ---------------------------------------------

def test_ahead_envelope_round_trips_the_sample_bytes_and_due_instant():
    import numpy as np
    from teleop_net.kernels.layout import PK_SEQ, PK_TSEND, PK_WIDTH
    row = np.arange(PK_WIDTH, dtype=float) * 0.5
    row[PK_SEQ], row[PK_TSEND] = 42.0, 1.234
    sample = codec.encode_sample(row, 0)
    for due in (0.0, 1.434, 3.0e3, -0.5):
        blob = codec.encode_ahead(sample, due)
        t, data = codec.decode_ahead(blob)
        assert t == due and data == sample            # bytes decoded equal bytes sent
    assert codec.peek_seq(sample) == 42 and codec.peek_tsend(sample) == 1.234
    # any valid msgpack encoding of the same array decodes alike
    import msgpack
    alt = msgpack.packb([codec.SCHEMA_VERSION, codec.KIND_AHEAD, 1.5, sample])
    assert codec.decode_ahead(alt) == (1.5, sample)


@pytest.mark.parametrize("blob", [
    b"", b"\x94", b"\x94\x01\x04\xcb" + b"\x00" * 7, os.urandom(200),
    codec.encode_ahead(b"x" * 10, float("nan")), codec.encode_ahead(b"x" * 10, float("inf")),
    bytes([0x94, 0x01, 0x05, 0xCB]) + b"\x00" * 8 + b"\xc4\x01x",      # wrong kind
    bytes([0x94, 0x09, 0x04, 0xCB]) + b"\x00" * 8 + b"\xc4\x01x",      # wrong version
    b"\x93\x01\x04\xcb" + b"\x00" * 8, b"\xc4\x05hello", 12345, None, "str"])
def test_hostile_ahead_envelopes_raise_only_decode_error(blob):
    with pytest.raises(codec.DecodeError):
        codec.decode_ahead(blob)


def test_peek_tsend_rejects_a_non_finite_stamp():
    import numpy as np
    from teleop_net.kernels.layout import PK_TSEND, PK_WIDTH
    row = np.zeros(PK_WIDTH)
    row[PK_TSEND] = float("nan")
    with pytest.raises(codec.DecodeError):
        codec.peek_tsend(codec.encode_sample(row, 1))
