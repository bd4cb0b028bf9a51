"""Hostile input (issue 5): the site/profile/netem loaders and the packet decoder survive
arbitrary bytes and documents. Each case is accepted or rejected with the module's own
error (``InputError``: one line naming the source; ``DecodeError`` with a known reason);
nothing else escapes, no case takes more than :data:`TIME_BOUND_S`, and the decoder's
rejection counters add up.

The checkers (``check_*``) and strategies (``*_st``) are shared with ``benchmarks/fuzz.py``,
which runs them for longer (and optionally under atheris).
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
import time
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleop_net.net import codec
from teleop_net.net.codec import (REASONS, SAMPLE_BYTES, DecodeCounters, DecodeError, decode_sample,
                              encode_sample)
from teleop_net.config import SiteConfig, load_site, parse_site
from teleop_net.errors import InputError
from teleop_net.kernels.layout import PK_SEQ, PK_WIDTH, ROLE_MASTER, ROLE_SLAVE
from teleop_net.model.netem import KEYWORDS, NetemSpec, parse_netem
from teleop_net.model.profiles import Profile, profile_from_spec, read_profile_csv

TIME_BOUND_S = 1.0        # per case, loaders and decoder
SPEC_TIME_BOUND_S = 10.0  # profile generator specs: up to profiles.MAX_SAMPLES samples
FUZZ = dict(deadline=None, database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                   HealthCheck.data_too_large])

_TMP = Path(tempfile.mkdtemp(prefix="teleop-fuzz-"))


# ---- checkers: return "accepted" or "rejected:<reason>"; raise on an escape ----------------

def _one_line(err: InputError, where: str) -> None:
    msg = str(err)
    assert len(msg.splitlines()) == 1 and "\n" not in msg and "\r" not in msg, msg
    assert msg.startswith(where), (where, msg)


def _timed(t0: float, bound: float = TIME_BOUND_S) -> None:
    dt = time.perf_counter() - t0
    assert dt < bound, f"one case took {dt:.2f} s"


def _site_reason(e: InputError) -> str:
    return re.split(r"[.\[]", e.what, maxsplit=1)[0] or "?"


def check_site_text(text: str, where: str = "fuzz.toml") -> str:
    t0 = time.perf_counter()
    try:
        site = parse_site(text, where, _TMP)
    except InputError as e:
        _one_line(e, where)
        out = "rejected:" + _site_reason(e)
    else:
        assert isinstance(site, SiteConfig) and site.source == where
        out = "accepted"
    _timed(t0)
    return out


def _write(name: str, data: bytes) -> Path:
    p = _TMP / f"{name}-{os.getpid()}"
    p.write_bytes(data)
    return p


def check_site_file(data: bytes) -> str:
    p = _write("site.toml", data)
    t0 = time.perf_counter()
    try:
        site = load_site(p)
    except InputError as e:
        _one_line(e, str(p))
        out = "rejected:" + _site_reason(e)
    else:
        assert isinstance(site, SiteConfig) and site.source == str(p)
        out = "accepted"
    _timed(t0)
    return out


def _why(e: InputError) -> str:
    """The reason without the values in it: ``"not a number"``, ``"negative delay"``."""
    w = re.split(r"[;:(]", e.why, maxsplit=1)[0]
    w = re.sub(r"'[^']*'|\"[^\"]*\"|[-+]?\b\d[\w.+-]*", "", w)
    return " ".join(w.split())[:40] or "?"


def check_profile_file(data: bytes) -> str:
    p = _write("profile.csv", data)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # np.diff of +-1e308: inf, fine
            prof = read_profile_csv(p)
    except InputError as e:
        _one_line(e, str(p))
        out = f"rejected:{e.what if e.what in ('t_s', 'T1_s', 'T2_s') else e.what.split()[0]}:{_why(e)}"
    else:
        assert isinstance(prof, Profile) and prof.t.size >= 1
        assert prof.t.shape == prof.T1.shape == prof.T2.shape
        assert np.isfinite(prof.t).all() and np.isfinite(prof.T1).all() and np.isfinite(prof.T2).all()
        assert (prof.T1 >= 0).all() and (prof.T2 >= 0).all()
        assert (np.diff(prof.t) > 0).all()
        out = "accepted"
    _timed(t0)
    return out


def check_profile_spec(spec: str) -> str:
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # sin(huge) = nan: rejected
            prof = profile_from_spec(spec)
    except InputError as e:
        assert len(str(e).splitlines()) == 1, str(e)
        out = "rejected:" + _why(e)
    else:
        assert isinstance(prof, Profile) and np.isfinite(prof.T1).all() and (prof.T1 >= 0).all()
        out = "accepted"
    _timed(t0, SPEC_TIME_BOUND_S)
    return out


def check_netem(spec: str) -> str:
    t0 = time.perf_counter()
    try:
        n = parse_netem(spec)
    except InputError as e:
        _one_line(e, "netem spec")
        out = "rejected:" + _why(e)
    else:
        assert isinstance(n, NetemSpec)
        assert parse_netem(n.describe()) == n          # the canonical form reads back
        p = n.to_params()
        assert p.dtype == np.float64
        out = "accepted"
    _timed(t0)
    return out


class DecodeStream:
    """Packets through the node's receive path (``node.py``: decode_sample, count rejects by
    ``err.reason``; a packet claiming the receiver's own role is a "role" reject), with a
    :class:`DecodeCounters` alongside; the two must agree."""

    def __init__(self, own_role: int | None = None) -> None:
        self.own_role = own_role
        self.accepted = 0
        self.rejects: dict[str, int] = {}
        self.counters = DecodeCounters()
        self.out = np.empty(PK_WIDTH)

    def feed(self, blob) -> str:
        t0 = time.perf_counter()
        try:
            src = codec.decode_sample(blob, self.out)
        except codec.DecodeError as err:
            assert err.reason in REASONS, err.reason
            self.rejects[err.reason] = self.rejects.get(err.reason, 0) + 1
            self.counters.add(err)
            out = "rejected:" + err.reason
        else:
            if src == self.own_role:   # node.py: an echo of our own role (or a flipped role bit)
                self.rejects["role"] = self.rejects.get("role", 0) + 1
                self.counters.add("role")
                return "rejected:role"
            self.accepted += 1
            out = "accepted"
        _timed(t0)
        return out


def check_decode(blob: bytes, stream: DecodeStream | None = None) -> str:
    """One packet; also the other decoders and peek_seq (DecodeError only)."""
    out = (stream or DecodeStream()).feed(blob)
    for fn in (codec.decode_telemetry, codec.decode_control, codec.peek_seq, codec.decode_probe,
               codec.decode_probe_report):
        try:
            fn(blob)
        except DecodeError as e:
            assert e.reason in REASONS
    return out


# ---- strategies -----------------------------------------------------------------------------

SCHEMA = {
    "name": "str", "run_id": "str", "key_prefix": "str", "record_dir": "str",
    "zenoh": {"mode": "mode", "listen": "eps", "connect": "eps", "multicast_scouting": "bool",
              "raw": "any"},
    "roles": {r: {"mode": "mode", "listen": "eps", "connect": "eps",
                  "tls": {"cert": "path", "key": "path"},
                  "auth": {"user": "str", "password": "str"}}
              for r in ("master", "slave", "link", "dash", "router")},
    "tls": {"root_ca": "path", "cert": "path", "key": "path", "mtls": "bool",
            "verify_name_on_connect": "bool"},
    "auth": {"user": "str", "password": "str", "password_file": "path", "dictionary_file": "path"},
    "acl": {"enabled": "bool", "policy_file": "path"},
    "experiment": {"controller": "str", "profile": "str", "scenario": "str",
                   "duration_s": "num", "seed": "int"},
    "link": {"netem": "netem", "order": "str"},
    "realtime": {"sched_fifo": "bool", "spin_us": "int", "priority": "int",
                 "max_miss_frac": "num", "max_lateness_p99_ms": "num",
                 "max_delay_error_p99_ms": "num", "max_late_frac": "num"},
}

_junk_name = st.sampled_from(["", " ", "a\nb", "mode ", "Name", "zenoh.mode", "x" * 300,
                              "\u2028", "é", "[", "#", "listen"]) | st.text(max_size=8)
_big_ints = st.sampled_from([0, 1, -1, 80, 99, 100, 999, 1000, 2**31, 2**63 - 1, 2**63,
                             -2**63, 2**64, 10**30, 10**400])
_floats = st.sampled_from([0.0, -0.0, 20.0, 1e-300, 5e-324, 1e308, -1.0,
                           math.nan, math.inf, -math.inf]) | st.floats()
_strs = (st.sampled_from(["local", "default", "teleop", "teleop/x", "a/b/c", "bad key*", "$",
                          "", " ", "a" * 3000, "{role}", "~", "~nosuchuser/x", "\x00",
                          "runs", "proposed", "slow_varying", "a\nb", "\udcff"])
         | st.text(max_size=20))
_endpoint = (st.sampled_from(["tcp/127.0.0.1:7447", "udp/[::1]:0", "tls/host.example:65535",
                              "quic/h:1", "tcp/127.0.0.1:65536", "tcp/:1", "tcp/h", "ws/h:1",
                              "tcp/h:99999", "tcp/-h:1", "tcp/h:1?x=y", "tcp/h:1 x"])
             | st.builds(lambda p, h, n: f"{p}/{h}:{n}",
                         st.sampled_from(["tcp", "udp", "tls", "quic", "xx"]),
                         st.text(max_size=10), st.integers(-5, 10**6)))
_paths = st.sampled_from(["ca.pem", "certs/{role}.pem", "/abs/key.pem", "{x}.pem", "{role",
                          "~/k.pem", "~nosuchuser/k.pem", "a\x00b", "", "nonexistent/policy.json5"])
_netem_words = st.sampled_from(list(KEYWORDS) + [
    "random", "gemodel", "state", "ecn", "uniform", "normal", "pareto", "paretonormal", "fifo",
    "reorder", "slow_varying", "100ms", "0ms", "10ms", "1s", "5us", "1e308s", "1e-320s", "-1ms",
    "100", "1%", "0%", "100%", "101%", "25", "1e-320%", "nan%", "1mbit", "1e308tbit", "5e-324bit",
    "0bit", "10kbps", "1", "0", "-1", "3", "99999999999999999999", "x", "", "%", "1e", "msx"])


def _scalar_st():
    return st.one_of(st.booleans(), _big_ints, st.integers(), _floats, _strs)


def _any_st(max_leaves=12):
    return st.recursive(_scalar_st(), lambda ch: st.lists(ch, max_size=4)
                        | st.dictionaries(_junk_name | st.sampled_from(["a", "b"]), ch, max_size=4),
                        max_leaves=max_leaves)


_ANY_SMALL = _any_st(4)


def _deep(n: int, leaf=1, key="a"):
    d = leaf
    for _ in range(n):
        d = {key: d}
    return d


def _value_st(kind):
    """Mostly right-typed (and often valid) values for ``kind``, sometimes anything."""
    good = {
        "str": _strs, "bool": st.booleans(), "int": _big_ints | st.integers(-10, 2000),
        "num": _floats | _big_ints | st.integers(-10, 100),
        "mode": st.sampled_from(["peer", "client", "router", "Peer", "", "p2p"]),
        "eps": st.lists(_endpoint, max_size=3) | _endpoint,
        "path": _paths | _strs,
        "netem": st.lists(_netem_words, max_size=6).map(" ".join),
        "any": _any_st() | st.integers(0, 40).map(_deep),
    }[kind]
    return st.one_of(good, good, good, good, good, good, _ANY_SMALL)


def _table_st(spec: dict):
    """A random table of the schema: a subset of its fields, plus a junk key sometimes."""
    opt = {}
    for k, sub in spec.items():
        if isinstance(sub, dict):
            t = _table_st(sub)
            opt[k] = st.one_of(t, t, t, t, t, t, _ANY_SMALL)   # a table, or something else
        else:
            opt[k] = _value_st(sub)
    junk = st.lists(st.tuples(_junk_name, _ANY_SMALL), max_size=1)
    return st.tuples(st.fixed_dictionaries({}, optional=opt), junk, st.integers(0, 9)).map(
        lambda t: {**t[0], **dict(t[1] if t[2] == 0 else [])})


def site_dict_st():
    return st.tuples(_table_st(SCHEMA), st.booleans(), _strs).map(
        lambda t: ({"name": t[2] if t[2].strip() else "local", **t[0]} if t[1] else t[0]))


def _key(k) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def toml_value(v) -> str:
    """A tiny TOML writer (inline form); strings as JSON (surrogates stay invalid)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v) if abs(v) < 10**4000 else "1" + "0" * 4400
    if isinstance(v, float):
        return repr(v)   # nan, inf, -inf, 1e+308 are TOML
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v).__name__)


def to_toml(d: dict, headers: bool = True) -> str:
    """``d`` as TOML: sub-tables as ``[a.b]`` headers (``headers``) or inline."""
    out: list[str] = []

    def walk(tbl, path):
        subs = {}
        if path:
            out.append(f"[{'.'.join(_key(p) for p in path)}]")
        for k, v in tbl.items():
            if isinstance(v, dict) and headers and v and len(path) < 40:
                subs[k] = v
            else:
                out.append(f"{_key(k)} = {toml_value(v)}")
        for k, v in subs.items():
            walk(v, path + (k,))

    walk(d, ())
    return "\n".join(out) + "\n"


def _mutate(text: str, ops) -> str:
    """Insert, delete, duplicate lines, swap characters (TOML syntax errors, duplicate keys)."""
    lines = text.split("\n")
    for op, i, s in ops:
        i %= max(len(lines), 1)
        if op == 0:
            lines.insert(i, s)
        elif op == 1 and lines:
            del lines[i]
        elif op == 2 and lines:
            lines.insert(i, lines[i])
        elif op == 3 and lines:
            j = len(lines[i]) // 2
            lines[i] = lines[i][:j] + s + lines[i][j:]
    return "\n".join(lines)


_toml_chars = st.text(alphabet="[]{}=\"'.,#\n\t ab01-+_:\\ue", max_size=80)
_mut_ops = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 50), _toml_chars | _junk_name),
                    max_size=3)


def site_text_st():
    doc = st.builds(to_toml, site_dict_st(), st.booleans())
    return st.one_of(
        doc, doc, doc,
        st.builds(_mutate, doc, _mut_ops),
        _toml_chars,
        st.integers(1, 3000).map(lambda n: 'name = "x"\na = ' + "[" * n + "]" * n),
        st.integers(1, 3000).map(lambda n: 'name = "x"\na = ' + "{b=" * n + "1" + "}" * n),
        st.binary(max_size=300).map(lambda b: b.decode("utf-8", "replace")),
        st.binary(max_size=300).map(lambda b: b.decode("utf-8", "surrogateescape")),
    )


def site_bytes_st():
    doc = st.builds(to_toml, site_dict_st(), st.booleans()).map(
        lambda s: s.encode("utf-8", "surrogatepass"))
    return st.one_of(st.binary(max_size=400), doc,
                     st.tuples(doc, st.binary(max_size=8), st.integers(0, 400)).map(
                         lambda t: t[0][:t[2]] + t[1] + t[0][t[2]:]))


_cell = (st.sampled_from(["0", "0.01", "1", "-1", "-0", "nan", "NaN", "inf", "-inf", "1e999",
                          "1e-999", "", " ", "x", "1,5", "0x10", "1_000", "+.5", "1e308", "\"1\"",
                          "١", "½"])
         | st.floats().map(repr) | st.integers(-10**20, 10**20).map(str) | st.text(max_size=6))
_header = st.one_of(st.just("t_s,T1_s,T2_s"), st.just(" t_s , T1_s , T2_s "),
                    st.permutations(["t_s", "T1_s", "T2_s"]).map(",".join),
                    st.lists(st.sampled_from(["t_s", "T1_s", "T2_s", "T3_s", "", "t"]),
                             max_size=5).map(",".join))


def _valid_rows(n, seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(1e-3, 1.0, n)) - 1.0
    return [f"{float(a)!r},{float(b)!r},{float(c)!r}" for a, b, c in
            zip(t, rng.uniform(0, 3, n), rng.uniform(0, 3, n))]


def profile_bytes_st():
    random_rows = st.lists(st.lists(_cell, min_size=2, max_size=4).map(",".join), max_size=12)
    mostly_valid = st.builds(_valid_rows, st.integers(1, 30), st.integers(0, 2**32 - 1))
    body = st.one_of(random_rows, mostly_valid,
                     st.tuples(mostly_valid, st.integers(0, 29), random_rows).map(
                         lambda t: t[0][:t[1]] + t[2] + t[0][t[1]:]))
    extras = st.lists(st.tuples(st.integers(0, 40), st.sampled_from(
        ["", "# comment", "   ", "\r", "\ufeff", "\x00", "1,2,3", "t_s,T1_s,T2_s"])), max_size=2)

    def doc_(h, rows, nl, ext):
        lines = [h] + rows
        for i, x in ext:
            lines.insert(i % (len(lines) + 1), x)
        return nl.join(lines)
    doc = st.builds(doc_, st.one_of(st.just("t_s,T1_s,T2_s"), st.just("t_s,T1_s,T2_s"), _header),
                    body, st.sampled_from(["\n", "\r\n", "\r", "\n\n"]), extras)
    return st.one_of(doc.map(lambda s: s.encode("utf-8", "surrogatepass")),
                     st.tuples(st.sampled_from([b"", b"\xef\xbb\xbf"]), doc).map(
                         lambda t: t[0] + t[1].encode("utf-8", "surrogatepass")),
                     st.binary(max_size=300))


_spec_num = st.sampled_from(["0", "1", "-1", "0.01", "1e-300", "5e-324", "1e308", "nan", "inf",
                             "60", "10", "0.001", "3", "99999999999999999999", "x", "",
                             "0.2:0.8", "1:", ":", "nan:1"])
_spec_key = st.sampled_from(["T1", "T2", "duration", "mean1", "amp1", "mean2", "amp2", "freq",
                             "dt", "phase2", "mean", "amp", "spread", "max_rate", "seed",
                             "spread2", "corr_time", "hold", "ramp", "bogus", ""])


def profile_spec_st():
    gen = st.sampled_from(["constant", "sine", "random_walk", "steps", "bogus", "slow_varying",
                           "", "no/such.csv"])
    kv = st.builds(lambda k, v, eq: f"{k}{eq}{v}", _spec_key, _spec_num, st.sampled_from(["=", ""]))
    return st.builds(lambda g, kvs: ",".join([g] + kvs), gen, st.lists(kv, max_size=4))


def netem_st():
    return st.one_of(st.lists(_netem_words | st.text(max_size=5), max_size=10).map(" ".join),
                     st.text(max_size=40))


def _row(seed: int, seq: int) -> np.ndarray:
    r = np.random.default_rng(seed).normal(size=PK_WIDTH)
    r[PK_SEQ] = seq
    return r


_VALID = encode_sample(_row(0, 1), ROLE_MASTER)


def hostile_packet_st():
    """Packets that must be rejected: never a valid encoding (checked with the CRC)."""
    def bitflips(t):
        b = bytearray(_VALID)
        for i in t:
            b[i % len(b)] ^= 1 << (i // len(b) % 8)
        return bytes(b)
    return st.one_of(
        st.binary(max_size=600),
        st.integers(0, SAMPLE_BYTES - 1).map(lambda n: _VALID[:n]),
        st.lists(st.integers(0, 8 * SAMPLE_BYTES - 1), min_size=1, max_size=4).map(bitflips),
        st.binary(min_size=1, max_size=8).map(lambda b: _VALID + b),
        st.binary(min_size=SAMPLE_BYTES - 6, max_size=SAMPLE_BYTES - 6).map(
            lambda b: _VALID[:6] + b),
    ).filter(lambda b: b != _VALID)


# ---- tests: loaders -------------------------------------------------------------------------

@settings(max_examples=1000, **FUZZ)
@given(site_text_st())
def test_site_text_fuzz(text):
    check_site_text(text)


@settings(max_examples=400, **FUZZ)
@given(site_bytes_st())
def test_site_file_fuzz(data):
    check_site_file(data)


@settings(max_examples=700, **FUZZ)
@given(profile_bytes_st())
def test_profile_file_fuzz(data):
    check_profile_file(data)


@settings(max_examples=300, **FUZZ)
@given(profile_spec_st())
def test_profile_spec_fuzz(spec):
    check_profile_spec(spec)


@settings(max_examples=1000, **FUZZ)
@given(netem_st())
def test_netem_fuzz(spec):
    check_netem(spec)


def test_generators_can_be_accepted():
    """The fuzzers' writers make valid documents too (acceptance rates: benchmarks/fuzz.py)."""
    import tomllib
    for p in sorted((Path(__file__).resolve().parents[1] / "sites").glob("*.toml")):
        d = tomllib.loads(p.read_text())
        for headers in (True, False):
            text = to_toml(d, headers)
            assert tomllib.loads(text) == d
            try:
                assert check_site_text(text) == "accepted"
            except AssertionError:   # a policy_file resolved against the fuzz folder
                assert "acl" in d
    body = "\n".join(["t_s,T1_s,T2_s"] + _valid_rows(20, 1)).encode()
    assert check_profile_file(body) == "accepted"
    assert check_netem("delay 100ms 10ms 25% distribution normal loss 1% rate 1mbit") == "accepted"
    assert check_profile_spec("steps,T1=0.2:0.8,hold=5") == "accepted"


# ---- regressions: escapes the fuzzers found (fixed in config.py, netem.py, profiles.py) -----

@pytest.mark.parametrize("text", [
    'name = "x"\na = ' + "[" * 5000 + "]" * 5000,                 # RecursionError in tomllib
    'name = "x"\na = ' + "{b=" * 3000 + "1" + "}" * 3000,
    'name = "x"\n[zenoh.raw]\na = ' + "{a=" * 200 + "1" + "}" * 200,  # json/deepcopy depth
    'name = "x"\n[zenoh.raw.' + ".".join(["a"] * 3000) + "]",
    'name = "x"\n[experiment]\nduration_s = 1' + "0" * 400,         # OverflowError: float(int)
    'name = "x"\n[experiment]\nseed = 1' + "0" * 5000,               # ValueError: int > 4300 digits
    'name = "x"\n[tls]\nroot_ca = "~nosuchuser/ca.pem"',             # RuntimeError: expanduser
    'name = "x"\n"a\\nb" = 1',                                       # a two-line message
    'name = "x"\n[zenoh]\n"mo\\u2028de" = 1',
    'name = "x"\nacl = {enabled = false, policy_file = "a\\n"}',  # a line break in a file name
    'name = "x"\nacl = {enabled = false, policy_file = "a\\u2029\\r\\t"}',
])
def test_site_regressions(text):
    assert check_site_text(text).startswith("rejected:")


def test_site_raw_nesting_limit_keeps_real_configs():
    s = parse_site('name = "x"\n[zenoh.raw]\n' + "a = " + toml_value(_deep(30)), "f.toml")
    assert s.zenoh.raw == {"a": _deep(30)}


@pytest.mark.parametrize("spec", ["rate 1e308tbit", "rate 5e-324bit"])
def test_netem_rate_overflow_regression(spec):
    with pytest.raises(InputError, match="token 2.*a rate must be finite and > 0"):
        parse_netem(spec)


@pytest.mark.parametrize("spec", ["sine,dt=1e-300", "sine,dt=5e-324", "sine,duration=1e308,dt=1",
                                  "steps,hold=1e-300,ramp=1e-301", "random_walk,seed=-1"])
def test_profile_spec_regressions(spec):
    """Were a ValueError/OverflowError from numpy, or a hang (steps: 6e301 holds)."""
    assert check_profile_spec(spec).startswith("rejected:")


# ---- tests: decoder -------------------------------------------------------------------------

def test_every_single_bit_flip_of_a_packet_is_rejected():
    """All 123 * 8 single-bit flips of a valid packet (header, payload, CRC) are rejected by
    the receiver: a CRC32 detects every single-bit error in the payload; a flip elsewhere
    breaks the layout or the version/kind/role/CRC field, except bit 0 of the role byte
    (not under the CRC): 0 <-> 1 decodes, as the receiver's own role, which node.py rejects."""
    for role in (ROLE_MASTER, ROLE_SLAVE):
        data = encode_sample(_row(3, 42), 1 - role)
        b = bytearray(data)
        b[3] ^= 1
        assert decode_sample(bytes(b), np.empty(PK_WIDTH)) == role   # decodes: role flipped
    s = DecodeStream(own_role=ROLE_MASTER)
    for own in (ROLE_MASTER, ROLE_SLAVE):
        s.own_role = own
        data = encode_sample(_row(3, 42), 1 - own)
        for bit in range(8 * len(data)):
            b = bytearray(data)
            b[bit // 8] ^= 1 << (bit % 8)
            assert s.feed(bytes(b)).startswith("rejected:"), bit
    assert s.accepted == 0 and sum(s.rejects.values()) == 2 * 8 * SAMPLE_BYTES
    assert s.counters.total == 2 * 8 * SAMPLE_BYTES and s.counters.as_dict() == s.rejects
    assert s.rejects["crc"] >= 2 * 8 * (SAMPLE_BYTES - 11) and s.rejects["role"] >= 2


def test_every_truncation_is_rejected():
    s = DecodeStream()
    for n in range(SAMPLE_BYTES):
        assert s.feed(_VALID[:n]).startswith("rejected:")
    assert s.accepted == 0 and s.counters.total == SAMPLE_BYTES


@settings(max_examples=300, **FUZZ)
@given(st.lists(st.tuples(st.booleans(), st.integers(0, 2**20), hostile_packet_st()),
                min_size=1, max_size=40))
def test_decode_stream_counters_match(stream):
    """A mix of valid and hostile packets through the node's receive path: accepted = the
    valid ones (each row exactly as encoded), rejected counts sum to the hostile ones."""
    s = DecodeStream(own_role=ROLE_SLAVE)       # the slave's receive loop
    n_valid = n_bad = 0
    for valid, seq, bad in stream:
        if valid:
            r = _row(seq, seq)
            assert s.feed(encode_sample(r, ROLE_MASTER)) == "accepted"
            assert s.out.tobytes() == r.tobytes()
            n_valid += 1
        else:
            before = s.out.copy()
            assert s.feed(bad).startswith("rejected:")
            assert s.out.tobytes() == before.tobytes()   # out_row untouched on a reject
            n_bad += 1
    assert s.accepted == n_valid
    assert sum(s.rejects.values()) == n_bad == s.counters.total
    assert s.counters.as_dict() == s.rejects


@settings(max_examples=1000, **FUZZ)
@given(hostile_packet_st() | st.binary(max_size=SAMPLE_BYTES + 4))
def test_decode_fuzz(blob):
    s = DecodeStream()
    if check_decode(blob, s) == "accepted":   # only a valid encoding of some row can be
        import msgpack
        ver, kind, role, payload, crc = msgpack.unpackb(blob)
        assert (ver, kind) == (1, 1) and zlib.crc32(payload) == crc
        assert s.out.tobytes() == payload
