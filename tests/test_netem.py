"""netem-style spec parsing: words, units, round-trip, errors, TOML mapping."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from teleop_net.model import netem as N
from teleop_net.errors import InputError
from teleop_net.kernels import delayline as D

EXAMPLES = [
    "delay 600ms 100ms 25% distribution normal loss 1% duplicate 0.1%",
    "delay 100ms 10ms 25% loss random 0.3% 25%",
    "loss gemodel 1% 10% 70% 0.1%",
    "loss gemodel 2%",
    "delay 50ms reorder 25% 50%",
    "delay 10ms reorder 25% gap 5",
    "corrupt 0.1%",
    "rate 1mbit",
    "limit 1000",
    "profile slow_varying jitter 5ms order reorder seed 3",
    "profile sharp_varying delay 10ms 2ms",
    "delay 2s 1500us 10% distribution paretonormal rate 10mbps limit 3000 order fifo seed 0",
    "drop 5%",
    "",
]


@pytest.mark.parametrize("spec", EXAMPLES)
def test_round_trip(spec):
    x = N.parse_netem(spec)
    d = x.describe()
    assert N.parse_netem(d) == x
    assert N.parse_netem(d).describe() == d
    x.to_params()  # always a valid kernel array


def test_values_and_units():
    x = N.parse_netem("delay 600ms 100ms 25% distribution normal loss 1% duplicate 0.1%")
    assert (x.delay_s, x.jitter_s, x.jitter_corr) == (0.6, 0.1, 0.25)
    assert x.distribution == "normal" and x.loss_model == "random" and x.loss_p == 0.01
    assert x.duplicate_p == 0.001
    assert N.parse_time("250us") == 250e-6 and N.parse_time("2s") == 2.0 and N.parse_time("3msec") == 0.003
    assert N.parse_time("1500ns") == 1.5e-6
    assert N.parse_rate("1mbit") == 125_000.0
    assert N.parse_rate("8bit") == 1.0 and N.parse_rate("8000") == 1000.0
    assert N.parse_rate("1kibit") == 128.0
    assert N.parse_rate("2mbps") == 2e6 and N.parse_rate("100bps") == 100.0
    assert N.parse_percent("0.1%") == 0.001 and N.parse_percent("25") == 0.25
    g = N.parse_netem("loss gemodel 1% 10% 70% 0.1%")
    assert (g.ge_p, g.ge_r, g.ge_1h, g.ge_1k) == (0.01, 0.1, 0.7, 0.001)
    g2 = N.parse_netem("loss gemodel 2%")
    assert (g2.ge_r, g2.ge_1h, g2.ge_1k) == (1.0, 1.0, 0.0)  # simple Gilbert defaults
    r = N.parse_netem("delay 10ms reorder 25% 50%")
    assert (r.reorder_p, r.reorder_corr, r.reorder_gap) == (0.25, 0.5, 1)


def test_to_params_indices():
    nm = N.parse_netem("delay 100ms 10ms 25% distribution pareto loss gemodel 1% 10% 70% 0.1% "
                       "duplicate 1% 5% reorder 2% gap 3 corrupt 0.5% rate 1mbit limit 500 order reorder").to_params()
    assert nm.shape == (D.NM_SIZE,) and nm.dtype == np.float64
    assert nm[D.NM_DELAY] == 0.1 and nm[D.NM_JITTER] == 0.01 and nm[D.NM_JITTER_CORR] == 0.25
    assert nm[D.NM_DIST] == D.DIST_PARETO and nm[D.NM_LOSS_MODEL] == D.LOSS_GEMODEL
    assert (nm[D.NM_GE_P], nm[D.NM_GE_R], nm[D.NM_GE_1H], nm[D.NM_GE_1K]) == (0.01, 0.1, 0.7, 0.001)
    assert nm[D.NM_DUP_P] == 0.01 and nm[D.NM_DUP_CORR] == 0.05
    assert nm[D.NM_REORDER_P] == 0.02 and nm[D.NM_REORDER_GAP] == 3 and nm[D.NM_CORRUPT_P] == 0.005
    assert nm[D.NM_RATE] == 125_000.0 and nm[D.NM_LIMIT] == 500 and nm[D.NM_ORDER] == D.ORDER_REORDER
    nm = N.parse_netem("loss 3% 25%").to_params()
    assert nm[D.NM_LOSS_MODEL] == D.LOSS_RANDOM and nm[D.NM_LOSS_P] == 0.03 and nm[D.NM_LOSS_CORR] == 0.25
    assert N.parse_netem("").to_params()[D.NM_LOSS_MODEL] == D.LOSS_NONE


def test_constructed_spec_canonical_form():
    a = N.NetemSpec(loss_model="random", loss_p=0.01, ge_r=0.3, jitter_corr=0.5, distribution="normal")
    assert a == N.NetemSpec(loss_model="random", loss_p=0.01)  # no-effect fields take defaults
    assert N.NetemSpec(delay_s=0.1, reorder_p=0.2).reorder_gap == 1  # tc's default gap
    with pytest.raises(InputError, match="distribution"):
        N.NetemSpec(distribution="cauchy", jitter_s=0.1)


def test_profile_and_seed():
    x = N.parse_netem("profile constant_asym seed 42")
    assert x.seed == 42 and x.load_profile().T2[0] == 0.7
    assert N.parse_netem("delay 1ms").load_profile() is None


@pytest.mark.parametrize("spec,token,why", [
    ("delay", "delay", "expects"),
    ("delay 100", "'100'", "unit"),
    ("delay 100parsecs", "100parsecs", "unit"),
    ("delay -5ms", "-5ms", ">= 0"),
    ("loss 101%", "101%", "0%..100%"),
    ("loss abc", "abc", "percentage"),
    ("loss state 1% 2%", "state", "not supported"),
    ("wobble 3", "wobble", "unknown keyword"),
    ("delay 10ms delay 20ms", "delay", "twice"),
    ("delay 10ms distribution cauchy", "cauchy", "unknown distribution"),
    ("distribution normal", "distribution", "jitter"),
    ("reorder 25%", "reorder", "delay"),
    ("gap 5", "gap", "reorder"),
    ("rate 1furlong", "1furlong", "unit"),
    ("rate 1mbit 20", "20", "not supported"),
    ("limit -3", "-3", ">= 1"),
    ("limit 1.5", "1.5", "integer"),
    ("order lifo", "order", "fifo"),
    ("seed x", "'x'", "integer"),
    ("delay 10ms 5ms 200%", "200%", "100%"),
])
def test_errors_name_spec_token_and_reason(spec, token, why):
    with pytest.raises(InputError) as ei:
        N.parse_netem(spec, where="--netem")
    msg = str(ei.value)
    assert msg.startswith("--netem") and repr(spec) in msg and token in msg and why in msg, msg


pct = st.one_of(st.just(0.0), st.floats(1e-6, 1.0))
times = st.one_of(st.just(0.0), st.floats(1e-7, 10.0))


@settings(max_examples=50, deadline=None)
@given(delay=st.floats(1e-6, 10.0), jitter=times, jc=pct, dist=st.sampled_from(N.DISTRIBUTIONS),
       loss=pct, lc=pct, dup=pct, reorder=pct, corrupt=pct, rate=st.one_of(st.just(0.0), st.floats(1.0, 1e10)),
       limit=st.integers(0, 10**6), order=st.sampled_from(N.ORDERS), seed=st.one_of(st.none(), st.integers(0, 2**63)))
def test_round_trip_property(delay, jitter, jc, dist, loss, lc, dup, reorder, corrupt, rate, limit, order, seed):
    spec = N.NetemSpec(delay_s=delay, jitter_s=jitter, jitter_corr=jc, distribution=dist,
                       loss_model="random" if loss else "none", loss_p=loss, loss_corr=lc, duplicate_p=dup,
                       reorder_p=reorder, corrupt_p=corrupt, rate_Bps=rate, limit=limit, order=order, seed=seed)
    # the constructor snaps numbers to their canonical words (<= a few ulp): describe/parse is the identity
    assert N.parse_netem(spec.describe()) == spec
    assert spec.delay_s == pytest.approx(delay, rel=1e-12) and spec.rate_Bps == pytest.approx(rate, rel=1e-12)
    assert spec.loss_p == pytest.approx(loss, rel=1e-12) and spec.duplicate_p == pytest.approx(dup, rel=1e-12)
