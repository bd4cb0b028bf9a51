"""Lockstep simulator: channel exactness, energy audit, passivity invariant, sign conventions."""


import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from teleop_net.model import profiles
from teleop_net.kernels import delayline as dlk
from teleop_net.kernels.layout import (
    PK_WIDTH, R_E, R_G_CHAN, R_G_SIDE, R_NRX, R_P_CHAN_STAR, R_P_SIDE, R_P_SIDE_STAR, R_E_CHAN, R_E_SIDE, R_Q, R_R, R_RR,
    R_RXSEQ, R_TAU, REC_WIDTH,
)
from teleop_net.sim import Experiment, make_experiment, run_experiment


def _exp(ctrl, prof, scenario="free", duration=3.0, seed=0, netem=None):
    e = make_experiment(ctrl, prof, scenario, duration, seed)
    return Experiment(e.controller, e.profile, e.scenario, e.duration, e.seed, e.dt, netem)


def test_wave_channel_delivers_delayed_r_exactly():
    """V_s(t) = V_m(t - T1) and I_m(t) = I_s(t - T2): each side's decoded remote r equals
    the other side's r at the send tick of the held sample."""
    res = run_experiment(_exp("proposed", profiles.constant(0.137, 0.213, 10), duration=2.0))
    m, s = res.rec_m, res.rec_s
    for rec, other in ((s, m), (m, s)):
        got = rec[:, R_RXSEQ]
        have = got >= 0
        k = got[have].astype(int)
        assert np.allclose(rec[have, R_RR:R_RR + 3], other[k, R_R:R_R + 3], rtol=1e-12, atol=1e-12)
    # and the held sample is exactly T ticks old (fifo, constant delay: one delivery per tick)
    age = np.arange(len(s)) - s[:, R_RXSEQ]
    assert set(np.unique(age[s[:, R_RXSEQ] >= 0])) == {137}
    age = np.arange(len(m)) - m[:, R_RXSEQ]
    assert set(np.unique(age[m[:, R_RXSEQ] >= 0])) == {213}


@pytest.mark.parametrize("prof", ["constant_asym", "sharp_varying"])
def test_energy_audit_closes_for_exact_observers_not_for_paper(prof):
    res = run_experiment(_exp("proposed", prof, duration=6.0))
    m = res.metrics
    assert m["audit_residual_exact"] <= 1e-10 * max(1.0, m["audit_scale"])
    if prof == "sharp_varying":
        # the seed's eps observers leave a residual of the order of the signals
        assert m["audit_residual_paper"] > 1e-3 * m["audit_scale"]
    assert m["channel_energy_min"] >= -1e-12  # energy stored in flight never negative


def _random_profile(draw_knots, duration):
    t = np.cumsum(np.r_[0.0, draw_knots[:, 0]])
    T = draw_knots[:, 1:]
    T = np.vstack([T[:1], T])[: len(t)]
    return profiles.make_profile(t, T[:, 0], T[:, 1], name="hypothesis", source="test")


# every controller x loss x order (5 x 3 x 2 = 30 combinations), 7 derandomized examples of
# 1.5-6 s each (free or contact) plus one long explicit example per combination: 14 s of
# contact, past the wall contact at t = 11.3 s where wave-tdpa's uncontrolled side power
# goes negative (asserting P_side >= 0 for it fails there): 240 runs
PASSIVITY_CTRLS = ("proposed", "proposed,observer=paper", "wave-tdpa", "pd-d", "wave")
# a 24 s sawtooth of delays: rises slowly, falls at T' = -1.5 .. -4 (faster than real
# time), 0.1 .. 1.9 s, the two directions out of phase; for the long example
_LONG_KNOTS = [(0.5 if i % 3 else 0.2, 0.1 + 0.6 * (i % 4), 1.9 - 0.6 * (i % 4))
               for i in range(60)]


@pytest.mark.parametrize("order", ["fifo", "reorder"])
@pytest.mark.parametrize("loss", [0.0, 0.05, 0.3])
@pytest.mark.parametrize("ctrl", PASSIVITY_CTRLS)
@settings(max_examples=7, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(
    knots=st.lists(st.tuples(st.floats(0.02, 0.6), st.floats(0.0, 2.0), st.floats(0.0, 2.0)),
                   min_size=3, max_size=16),
    duration=st.sampled_from([1.5, 3.0, 6.0]),
    scenario=st.sampled_from(["free", "contact"]),
    seed=st.integers(0, 1000),
)
@example(knots=_LONG_KNOTS, duration=14.0, scenario="contact", seed=7)
def test_passivity_invariant_over_random_delay_profiles(ctrl, loss, order, knots, duration,
                                                        scenario, seed):
    """What each controller's design guarantees, at every tick, whatever the delays do
    (T' < -1 included: knots 20 ms apart, 2 s apart in delay), with loss, 5 % duplicates
    and reordering:

    - ``proposed`` (exact observers) and ``proposed,observer=paper``: channel and side
      passivity controllers; the observed powers after control, ``P_chan_star`` and
      ``P_side_star``, and the cumulative energies ``E_chan``, ``E_side`` are >= 0 (the
      paper's observers may misjudge the true channel power, but the controllers make
      what they observe non-negative).
    - ``wave-tdpa``: channel passivity controllers only: ``P_chan_star`` and ``E_chan``
      >= 0 (the channel never creates energy as its observer sees it); no side controller
      acts (``G_side`` = 0; ``P_side_star``, ``E_side`` undefined: NaN), and the sign of its
      uncontrolled side power is not claimed: on the master it goes negative at the wall
      contact (t = 11.3 s of the contact scenario).
    - ``pd-d``, ``wave``: no passivity observer or controller: no gain ever acts (``G_chan``
      = ``G_side`` = 0; ``P_side``, ``P_side_star`` NaN); the state and torques stay finite
      (torque saturation, damping).
    """
    check_passivity(ctrl, loss, order, knots, duration, scenario, seed)


def check_passivity(ctrl, loss, order, knots, duration, scenario, seed) -> str:
    """The property of :func:`test_passivity_invariant_over_random_delay_profiles` for one
    case (also ``benchmarks/fuzz.py``'s long ``passivity`` target); "accepted" or raises."""
    prof = _random_profile(np.array(knots), duration)
    nm = dlk.make_netem_params(loss=loss, order=order, dup=0.05)
    res = run_experiment(_exp(ctrl, prof, scenario, duration=duration, seed=seed, netem=nm))
    name = ctrl.split(",")[0]
    nonneg = {"proposed": (R_P_CHAN_STAR, R_P_SIDE_STAR, R_E_CHAN, R_E_SIDE), "wave-tdpa": (R_P_CHAN_STAR, R_E_CHAN)}.get(name, ())
    for rec in (res.rec_m, res.rec_s):
        assert len(rec) == round(duration / 1e-3)
        assert np.all(np.isfinite(rec[:, R_Q:R_Q + 3]))
        assert np.all(np.isfinite(rec[:, R_TAU:R_TAU + 3]))
        for col in nonneg:
            x = rec[:, col]
            assert np.all(np.isfinite(x))
            tol = 1e-9 * (1.0 + np.max(np.abs(x)))
            assert x.min() >= -tol, (col, x.min(), int(np.argmin(x)))
        if name != "proposed":   # no controlled side port: undefined, and no gain acts
            assert np.all(rec[:, R_G_SIDE] == 0.0)
            assert np.all(np.isnan(rec[:, R_P_SIDE_STAR])) and np.all(np.isnan(rec[:, R_E_SIDE]))
        if name in ("pd-d", "wave"):   # no observer, no passivity controller at all
            assert np.all(rec[:, R_G_CHAN] == 0.0) and np.all(np.isnan(rec[:, R_P_SIDE]))
    return "accepted"


def test_profile_with_fast_falling_delay_is_exercised():
    p = profiles.load_profile("sharp_varying")
    rate = np.diff(p.T1) / np.diff(p.t)
    assert rate.min() < -1.0
    res = run_experiment(_exp("proposed", p, duration=20.0))
    # more than one new sample accepted in some tick: the delay fell faster than real time
    assert res.rec_s[:, R_NRX].max() >= 2 or res.rec_m[:, R_NRX].max() >= 2


def test_static_push_gives_zero_torque_error():
    """Sign convention (docs/model.md section 3): master pushed by tau_h, slave held by a
    wall with tau_e = tau_h, both at rest at the same posture: e_s = r_m(t-T1) - r_s = 0."""
    from teleop_net.kernels.layout import CS_TAU_EXT, PK_WAVE, PK_SEQ, PK_TSEND
    from teleop_net.kernels.side import side_tick
    from teleop_net.kernels.wave import wave_forward
    from teleop_net.sim import make_sides
    e = make_experiment("proposed,ideal_sensor=1", "constant_200ms", "contact", 1.0, 0)
    master, slave = make_sides(e)
    tau = 0.1
    q = np.array([0.3, 0.1, -0.2])
    delta, k = 1.0, 1.0
    r_m = delta * q - k * tau                      # (6) at rest, tau_h* = tau
    rx = np.zeros((1, PK_WIDTH))
    rx[0, PK_SEQ], rx[0, PK_TSEND] = 0, 0.0
    rx[0, PK_WAVE:PK_WAVE + 3] = [wave_forward(x, 2.5) for x in r_m]
    slave.state.x[:3] = q
    slave.state.x[3:] = 0.0
    slave.state.cs[CS_TAU_EXT:CS_TAU_EXT + 3] = tau   # tau_e* = tau (ideal sensor)
    rec = np.zeros(REC_WIDTH)
    side_tick(0.2, slave.state, slave.params, rx, 1, np.zeros(PK_WIDTH), rec)
    assert np.allclose(rec[R_E:R_E + 3], 0.0, atol=1e-12)


@pytest.mark.parametrize("nominal_differs", [False, True])
def test_observer_friction_goes_to_the_plant_only_when_the_models_agree(nominal_differs):
    """side_tick leaves the force observer's friction at the end state in the plant scratch,
    and the next tick's plant step takes it only when the nominal friction parameters are
    the true ones: poisoning the stored value changes the next tick exactly then."""
    from teleop_net.kernels import plant as P
    from teleop_net.kernels.side import side_tick
    from teleop_net.sim import make_sides
    master, _ = make_sides(make_experiment("proposed", "constant_200ms", "free", 1.0, 0))
    st, prm = master.state, master.params
    if nominal_differs:
        prm.pp_nominal[P.PP_FC] *= 1.1
    rx = np.zeros((1, PK_WIDTH))
    tx = np.zeros(PK_WIDTH)
    rec = np.zeros(REC_WIDTH)
    for k in range(300):        # the human moves the master off rest
        side_tick(k * 1e-3, st, prm, rx, 0, tx, rec)
    w = st.work
    assert w[P.PS_FRIC_V:P.PS_FRIC_V + 3].tolist() == st.x[3:].tolist()
    assert np.abs(st.x[3:]).max() > 1e-3
    want = P.friction3(st.x[3], st.x[4], st.x[5], prm.pp_nominal)
    np.testing.assert_allclose(w[P.PS_FRIC:P.PS_FRIC + 3], want, rtol=1e-15, atol=1e-18)
    a = st._replace(**{f: getattr(st, f).copy() for f in st._fields})
    b = st._replace(**{f: getattr(st, f).copy() for f in st._fields})
    b.work[P.PS_FRIC:P.PS_FRIC + 3] += 0.01
    side_tick(0.3, a, prm, rx, 0, tx, rec)
    side_tick(0.3, b, prm, rx, 0, tx, rec)
    assert (a.x.tolist() == b.x.tolist()) == nominal_differs


@pytest.mark.parametrize("ctrl", ["proposed", "wave-tdpa", "pd-d", "wave"])
@pytest.mark.parametrize("prof,scenario", [("slow_varying", "free"), ("sharp_varying", "contact")])
def test_every_controller_is_stable_at_1khz(ctrl, prof, scenario):
    """No limit cycle at the torque limits: finite, bounded speeds, little saturation."""
    res = run_experiment(_exp(ctrl, prof, scenario, duration=20.0))
    m = res.metrics
    assert m["finite"]
    assert m["qd_max_rad_s_master"] < 20 and m["qd_max_rad_s_slave"] < 20
    assert m["saturation_frac_master"] < 0.01 and m["saturation_frac_slave"] < 0.01


def test_seeded_runs_reproduce():
    nm = dlk.make_netem_params(loss=0.1, jitter=0.01)
    a = run_experiment(_exp("proposed", "slow_varying", duration=2.0, seed=3, netem=nm))
    b = run_experiment(_exp("proposed", "slow_varying", duration=2.0, seed=3, netem=nm))
    c = run_experiment(_exp("proposed", "slow_varying", duration=2.0, seed=4, netem=nm))
    assert np.array_equal(a.rec_s, b.rec_s, equal_nan=True)
    assert not np.array_equal(a.rec_s, c.rec_s, equal_nan=True)


def _run_with_chunk(monkeypatch, exp, chunk):
    from teleop_net import sim

    if chunk is not None:
        monkeypatch.setattr(sim, "lockstep_chunk", lambda *a: chunk)
    res = run_experiment(exp)
    monkeypatch.undo()
    return res


def _same_run(a, b):
    return (np.array_equal(a.rec_m, b.rec_m, equal_nan=True)
            and np.array_equal(a.rec_s, b.rec_s, equal_nan=True)
            and np.array_equal(a.delays, b.delays) and a.counters == b.counters)


@pytest.mark.parametrize("case", ["slow", "contact_jitter", "reorder_order_loss_dup", "5ms"])
def test_chunked_lockstep_equals_reference_order(monkeypatch, case):
    """The lockstep loop runs the master for C ticks, then the slave for the same C ticks,
    when no packet can be due within C ticks of its send instant (sim.lockstep_chunk). The
    run is then bit for bit the reference order (chunk 1: both sides every tick): every
    recorded column, the delays, the link counters; with netem jitter, loss, duplicates,
    corruption and overtaking (order=reorder), and at a 5 ms delay where C is small."""
    from teleop_net import sim

    nm = None
    scen = "free"
    prof = "slow_varying"
    if case == "contact_jitter":
        scen = "contact"
        nm = dlk.make_netem_params(delay=0.01, jitter=0.03, dist="normal", corrupt=0.02)
    elif case == "reorder_order_loss_dup":
        prof = "sharp_varying"
        nm = dlk.make_netem_params(jitter=0.05, loss=0.1, loss_corr=0.25, dup=0.1,
                                   order="reorder")
    elif case == "5ms":
        prof = profiles.constant(0.005, 0.005, 10.0)
    exp = _exp("proposed", prof, scen, duration=4.0, seed=5, netem=nm)
    pt, pT1, pT2 = profiles.profile_arrays(exp.profile)
    nm_f, nm_b = sim.netem_params_for(exp)
    chunk = sim.lockstep_chunk(exp.dt, pT1, pT2, nm_f, nm_b)
    assert chunk == (4 if case == "5ms" else sim.LOCKSTEP_CHUNK_MAX)
    assert _same_run(_run_with_chunk(monkeypatch, exp, None), _run_with_chunk(monkeypatch, exp, 1))
    if case == "5ms":
        # the test can fail: a chunk longer than the delay misses packets due inside it
        assert not _same_run(_run_with_chunk(monkeypatch, exp, 8),
                             _run_with_chunk(monkeypatch, exp, 1))


def test_lockstep_chunk_is_one_where_a_packet_can_be_due_at_once():
    from teleop_net import sim

    T = np.array([0.3, 0.5])
    plain = dlk.make_netem_params()
    assert sim.lockstep_chunk(1e-3, T, T, plain, plain) == sim.LOCKSTEP_CHUNK_MAX
    # netem reorder sends some packets at once; a netem limit drops by queue length
    for nm in (dlk.make_netem_params(reorder=0.01), dlk.make_netem_params(limit=500)):
        assert sim.lockstep_chunk(1e-3, T, T, plain, nm) == 1
    # jitter: 4 sigma below the smallest delay (0.3 - 4 * 0.07 = 20 ms -> 19 ticks)
    nm = dlk.make_netem_params(jitter=0.07, dist="normal")
    assert sim.lockstep_chunk(1e-3, T, T, nm, plain) == 19
    assert sim.lockstep_chunk(1e-3, np.array([0.0, 0.5]), T, plain, plain) == 1
    assert sim.lockstep_chunk(1e-3, np.array([]), np.array([]), plain, plain) == 1


@pytest.mark.parametrize("fill", [0.0, np.nan, -1e300])
def test_recordings_do_not_depend_on_the_buffers_initial_contents(monkeypatch, fill):
    """The kernel writes every element of the recordings and the delays each tick, so
    sim._touched may hand it unzeroed memory (pages mapped by the OS, contents unspecified)."""
    from teleop_net import sim
    exp = make_experiment("proposed", "sharp_varying", "contact", 1.5, 3,
                          netem=None)
    ref = run_experiment(exp)

    def filled(shape):
        a = np.empty(shape)
        a.fill(fill)
        return a

    monkeypatch.setattr(sim, "_touched", filled)
    got = run_experiment(exp)
    for a, b in ((got.rec_m, ref.rec_m), (got.rec_s, ref.rec_s), (got.delays, ref.delays)):
        assert np.array_equal(a, b, equal_nan=True)
    assert got.metrics.keys() == ref.metrics.keys()


def test_touched_arrays_are_mapped_float64(monkeypatch):
    from teleop_net import pages
    from teleop_net import sim
    for shape in ((5000, 57), (0, 57), (10, 2)):
        a = sim._touched(shape)
        assert a.shape == shape and a.dtype == np.float64 and a.flags.c_contiguous
        a[...] = 1.0
    monkeypatch.setattr(pages, "populate", lambda a, huge=False: False)  # no madvise
    a = pages.mapped((5000, 57))
    assert a.shape == (5000, 57) and not a.any()  # the fallback fills with zeros


def test_operator_reference_beside_the_kernel_gives_the_same_metrics(monkeypatch):
    import json
    from teleop_net import sim
    exp = make_experiment("proposed", "slow_varying", "contact", 2.5, 1)
    monkeypatch.setattr(sim, "THREAD_MIN_TICKS", 10 ** 9)
    inline = json.dumps(run_experiment(exp).metrics)  # NaN-aware, every float's repr
    monkeypatch.setattr(sim, "THREAD_MIN_TICKS", 0)
    assert json.dumps(run_experiment(exp).metrics) == inline

    def boom(*a):
        raise RuntimeError("reference failed")

    from teleop_net.model import experiment
    monkeypatch.setattr(experiment, "operator_reference", boom)   # what the thread computes
    with pytest.raises(RuntimeError, match="reference failed"):
        run_experiment(exp)
