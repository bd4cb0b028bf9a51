"""Delay profiles: interpolation, validation, generators, shipped files."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from teleop_net.kernels import delayline as D
from teleop_net.model import profiles as P
from teleop_net.errors import InputError


def rate(t, d):
    return np.diff(d) / np.diff(t)


_NM = D.make_netem_params()   # no constant delay: base_delay_at is the profile alone


def test_profile_lookup_matches_numpy_on_random_points():
    """The look-up the sim and the link use (delay line's base_delay_at) is numpy.interp."""
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.001, 0.5, 200))
    d = rng.uniform(0, 3, 200)
    q = np.concatenate([rng.uniform(t[0] - 5, t[-1] + 5, 2000), t, [t[0], t[-1]]])
    got = np.array([D.base_delay_at(_NM, t, d, x) for x in q])
    np.testing.assert_allclose(got, np.interp(q, t, d), rtol=0, atol=1e-12)
    assert D.base_delay_at(_NM, t, d, t[-1] + 100) == d[-1]
    assert D.base_delay_at(_NM, np.array([1.0]), np.array([0.3]), 5.0) == 0.3


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.001, 10.0), min_size=1, max_size=30), st.floats(-20, 200), st.integers(0, 10**6))
def test_profile_lookup_property(steps, x, seed):
    t = np.cumsum(np.array(steps))
    d = np.random.default_rng(seed).uniform(0, 2, t.size)
    assert abs(D.base_delay_at(_NM, t, d, x) - np.interp(x, t, d)) <= 1e-12


@pytest.mark.parametrize("name", ["slow_varying", "sharp_varying", "constant_200ms", "constant_600ms", "constant_asym"])
def test_shipped_profiles_load_and_validate(name):
    p = P.load_profile(name)
    assert p.name == name and p.t.dtype == np.float64
    assert np.all(np.diff(p.t) > 0) and np.all(p.T1 >= 0) and np.all(p.T2 >= 0)
    assert p.source.endswith(f"{name}.csv")
    t, a, b = P.profile_arrays(p)
    assert t.flags.c_contiguous and a.dtype == np.float64


def test_shipped_repo_and_package_copies_identical_and_up_to_date():
    for name in P.SHIPPED:
        repo = (P.REPO_PROFILES_DIR / f"{name}.csv").read_bytes()
        pkg = (P.PACKAGE_PROFILES_DIR / f"{name}.csv").read_bytes()
        assert repo == pkg, name
    assert P.regenerate(check=True) == []


def test_slow_varying_stats():
    p = P.load_profile("slow_varying")
    assert p.t[-1] == pytest.approx(60.0)
    for d in (p.T1, p.T2):
        assert 0.5 - 1e-9 <= d.min() and d.max() <= 0.7 + 1e-9
        assert np.abs(rate(p.t, d)).max() <= 0.12
        assert abs(d.mean() - 0.6) < 0.06
    assert np.abs(p.T1 - p.T2).max() > 0.02  # asymmetric


def test_sharp_varying_has_faster_than_real_time_falls():
    p = P.load_profile("sharp_varying")
    assert p.t[-1] == pytest.approx(60.0)
    for d in (p.T1, p.T2):
        r = rate(p.t, d)
        assert (r < -1).sum() > 50  # at least 0.5 s of falls faster than real time
        assert 1.5 < d.mean() < 2.5
        assert np.abs(r).max() <= 1.5 + 1e-6
    assert np.abs(p.T1 - p.T2).max() > 0.1


def test_constant_shipped_values():
    a = P.load_profile("constant_asym")
    assert np.all(a.T1 == 0.5) and np.all(a.T2 == 0.7)
    assert np.all(P.load_profile("constant_200ms").T1 == 0.2)
    assert np.all(P.load_profile("constant_600ms").T2 == 0.6)


def test_package_data_fallback(monkeypatch, tmp_path):
    monkeypatch.setattr(P, "REPO_PROFILES_DIR", tmp_path / "nowhere")
    p = P.load_profile("constant_asym")
    assert "data" in Path(p.source).parts and p.T2[0] == 0.7


# ---------------------------------------------------------------- malformed files

BAD = {
    "empty": ("", "header", None),
    "missing_col": ("t_s,T1_s\n0,0.1\n", "T2_s", 1),
    "extra_col": ("t_s,T1_s,T2_s,x\n0,0.1,0.1,0\n", "x", 1),
    "misnamed": ("t,T1_s,T2_s\n0,0.1,0.1\n", "t_s", 1),
    "order": ("T1_s,t_s,T2_s\n0.1,0,0.1\n", "header", 1),
    "non_monotone": ("t_s,T1_s,T2_s\n0,0.1,0.1\n1,0.1,0.1\n1,0.2,0.2\n", "t_s", 4),
    "decreasing": ("t_s,T1_s,T2_s\n0,0.1,0.1\n2,0.1,0.1\n1,0.2,0.2\n", "t_s", 4),
    "negative": ("t_s,T1_s,T2_s\n0,0.1,0.1\n1,0.1,-0.2\n", "T2_s", 3),
    "nan": ("t_s,T1_s,T2_s\n0,nan,0.1\n", "T1_s", 2),
    "inf": ("t_s,T1_s,T2_s\n0,0.1,0.1\n1,inf,0.1\n", "T1_s", 3),
    "non_numeric": ("t_s,T1_s,T2_s\n0,0.1,0.1\n1,abc,0.1\n", "T1_s", 3),
    "short_row": ("t_s,T1_s,T2_s\n0,0.1\n", "row", 2),
    "header_only": ("t_s,T1_s,T2_s\n", "rows", None),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_csv_errors_name_file_line_field(tmp_path, case):
    text, field, line = BAD[case]
    f = tmp_path / f"{case}.csv"
    f.write_text(text)
    with pytest.raises(InputError) as ei:
        P.load_profile(f)
    msg = str(ei.value)
    assert str(f) in msg and field in msg, msg
    if line is not None:
        assert f"{f}:{line}:" in msg, msg
    assert "\n" not in msg


def test_single_row_is_constant_and_comments_ok(tmp_path):
    f = tmp_path / "one.csv"
    f.write_text("# a comment\nt_s,T1_s,T2_s\n\n5,0.3,0.4\n")
    p = P.load_profile(f)
    assert p.T1_at(-10.0) == 0.3 and p.T2_at(1e6) == 0.4


@pytest.mark.parametrize("name", ["slow_varying", "sharp_varying", "constant_asym"])
def test_plain_file_reader_equals_the_line_by_line_one(tmp_path, name, monkeypatch):
    """The vectorised path for plain files (header, then rows of three fields) gives the
    line-by-line reader's arrays; with a comment or blank line the latter reads it."""
    src = P.load_profile(name).source
    text = open(src).read()
    assert P._read_plain_csv(text) is not None
    fast = P.read_profile_csv(src)
    monkeypatch.setattr(P, "_read_plain_csv", lambda text: None)
    slow = P.read_profile_csv(src)
    for a, b in ((fast.t, slow.t), (fast.T1, slow.T1), (fast.T2, slow.T2)):
        assert a.dtype == b.dtype and a.flags.c_contiguous and not a.flags.writeable
        assert np.array_equal(a, b)
    monkeypatch.undo()
    for variant in (text.replace("\n", "\n\n", 1), "# c\n" + text, text.replace("\n", "\r\n"),
                    text.replace(",", " , ")):
        f = tmp_path / "v.csv"
        f.write_text(variant)
        got = P.read_profile_csv(f)
        assert np.array_equal(got.t, fast.t) and np.array_equal(got.T2, fast.T2)
    assert P._read_plain_csv("t_s,T1_s,T2_s\n0,1,2\n# 1,2,3\n") is None
    assert P._read_plain_csv("t_s,T1_s,T2_s\n0,1,2,3\n1,2\n") is None


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        P.load_profile(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="shipped"):
        P.load_profile("no_such_profile_name")


def test_write_read_roundtrip(tmp_path):
    p = P.sine(0.6, 0.1, 0.7, 0.05, 0.2, 10.0)
    f = P.write_profile(p, tmp_path / "s.csv")
    q = P.load_profile(f)
    np.testing.assert_array_equal(q.t, p.t)
    np.testing.assert_allclose(q.T1, p.T1, atol=1e-9)
    np.testing.assert_allclose(q.T2, p.T2, atol=1e-9)


# ---------------------------------------------------------------- generators

def test_constant_generator():
    p = P.constant(0.5, 0.7, 30)
    assert p.T1_at(12.3) == 0.5 and p.T2_at(99) == 0.7


def test_sine_generator():
    p = P.sine(mean1=0.6, amp1=0.1, freq=0.2, duration=20)
    assert p.T1.max() == pytest.approx(0.7, abs=1e-3) and p.T1.min() == pytest.approx(0.5, abs=1e-3)
    assert np.abs(rate(p.t, p.T1)).max() == pytest.approx(2 * np.pi * 0.2 * 0.1, rel=1e-2)
    with pytest.raises(InputError, match="amp1"):
        P.sine(mean1=0.1, amp1=0.2)


@settings(max_examples=20, deadline=None)
@given(st.floats(0.2, 3), st.floats(0.0, 1.0), st.floats(0.01, 3), st.integers(0, 10**6))
def test_random_walk_bounded(mean, frac, max_rate, seed):
    spread = frac * mean
    p = P.random_walk(mean=mean, spread=spread, max_rate=max_rate, duration=5, seed=seed)
    for d in (p.T1, p.T2):
        assert d.min() >= mean - spread - 1e-9 and d.max() <= mean + spread + 1e-9
        assert np.abs(rate(p.t, d)).max() <= max_rate * (1 + 1e-9)


def test_random_walk_deterministic_and_seeded():
    a = P.random_walk(seed=3, duration=5)
    b = P.random_walk(seed=3, duration=5)
    c = P.random_walk(seed=4, duration=5)
    np.testing.assert_array_equal(a.T1, b.T1)
    assert not np.array_equal(a.T1, c.T1)
    assert not np.array_equal(a.T1, a.T2)


def test_steps_generator():
    p = P.steps(T1=(0.2, 0.8), T2=(0.5,), hold=5, ramp=0.01, duration=20)
    assert p.T1_at(2.0) == 0.2
    assert p.T1_at(7.0) == pytest.approx(0.8)
    assert p.T1_at(12.0) == pytest.approx(0.2)
    assert rate(p.t, p.T1).min() < -1  # the fall 0.8 -> 0.2 in 10 ms
    assert np.all(p.T2 == 0.5)


@pytest.mark.parametrize("spec", [
    "sine,mean=0.6,amp=0.1,freq=0.2",
    "random_walk,mean=2,spread=1,max_rate=1.5,seed=3,duration=10",
    "steps,T1=0.2:0.8,hold=5",
    "constant,T1=0.5,T2=0.7",
    "constant",
    "slow_varying",
])
def test_profile_from_spec(spec):
    p = P.profile_from_spec(spec)
    assert p.t.size >= 2 and np.all(np.diff(p.t) > 0)


def test_profile_from_spec_values():
    p = P.profile_from_spec("sine,mean=0.6,amp=0.1,freq=0.2,duration=10")
    assert p.T1.max() == pytest.approx(0.7, abs=1e-3) and p.T2.mean() == pytest.approx(0.6, abs=0.01)
    p = P.profile_from_spec(str(P.REPO_PROFILES_DIR / "constant_asym.csv"))
    assert p.T2[0] == 0.7


@pytest.mark.parametrize("spec,token", [
    ("sine,mean=0.6,bogus=1", "bogus"),
    ("sine,mean=abc", "mean"),
    ("sine,mean", "mean"),
    ("wobble,a=1", "wobble"),
    ("random_walk,seed=1.5", "seed"),
    ("sine,freq=nan", "freq"),
])
def test_profile_from_spec_errors(spec, token):
    with pytest.raises(InputError) as ei:
        P.profile_from_spec(spec)
    assert spec in str(ei.value) and token in str(ei.value)
