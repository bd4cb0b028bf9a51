"""Operator models (``--operator``): the named defaults are today's reference bit for bit,
``moves`` keeps within the envelope's per-round-trip bound, ``file:PATH`` interpolates a
recording, bad input is one line with exit 2, and the lockstep simulator, the real-time
roles, the metrics, sites and sweeps all take the reference from one place."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_net import config, sweep
from teleop_net.cli import main
from teleop_net.model.controllers import controller_values, parse_controller
from teleop_net.errors import InputError
from teleop_net.kernels import operator as O
from teleop_net.kernels.layout import R_Q
from teleop_net.model import operators as ops
from teleop_net.model.experiment import (
    human_params_for, make_experiment, make_sides, operator_reference_for,
)
from teleop_net.sim import run_experiment

DT = 1e-3


def _kernel_reference(hp, n):
    """q_ref at the ticks from the kernel the plant uses (human_reference, per tick)."""
    q = np.zeros(3)
    qd = np.zeros(3)
    out = np.zeros((n, 3))
    for k in range(n):
        O.human_reference(k * DT, hp, q, qd)
        out[k] = q
    return out


def test_named_defaults_are_the_scenarios_reference_bit_for_bit():
    assert np.array_equal(ops.human_params(ops.parse_operator("sine"), 20.0),
                          O.make_human_params(O.SCENARIO_FREE))
    assert np.array_equal(ops.human_params(ops.parse_operator("push"), 20.0),
                          O.make_human_params(O.SCENARIO_CONTACT))
    for scen in ("free", "contact"):
        a = run_experiment(make_experiment("proposed", "constant_200ms", scen, 1.0))
        b = run_experiment(make_experiment("proposed", "constant_200ms", scen, 1.0,
                                           operator=ops.SCENARIO_DEFAULT[scen]))
        assert np.array_equal(a.rec_m, b.rec_m, equal_nan=True)
        assert np.array_equal(a.rec_s, b.rec_s, equal_nan=True)
        assert a.experiment.operator_spec.describe() == ops.SCENARIO_DEFAULT[scen]


def test_sine_parameters_reach_the_reference():
    op = ops.parse_operator("sine,amp=0.1,freq=0.5:0.2:0.1")
    hp = ops.human_params(op, 10.0)
    assert np.allclose(hp[O.HP_AMP:O.HP_AMP + 3], 0.1)
    assert np.allclose(hp[O.HP_FREQ:O.HP_FREQ + 3], (0.5, 0.2, 0.1))
    ref = _kernel_reference(hp, 10_000)
    assert np.max(np.abs(ref)) <= 0.1 + 1e-12 and np.max(np.abs(ref)) > 0.09


def test_moves_stay_within_the_round_trip_bound():
    """Any window up to ``hold + move`` long sees q_ref move by at most amp (longer than the
    sharp profile's longest round trip), and the defaults keep
    amp below (1 + H) Ainf of the controllers' common envelope; the peak speed is
    15/8 amp / move (the quintic blend)."""
    op = ops.parse_operator("moves")
    v = ops.operator_values(op)
    cv = controller_values(parse_controller("proposed"))
    amp = max(v["amp"])
    assert amp < (1.0 + cv["H"]) * cv["Ainf"]
    exp = make_experiment("proposed", "constant_200ms", "free", 30.0, operator=op)
    n = 30_000
    ref = operator_reference_for(exp, n)
    w = int(round((v["hold"] + v["move"]) / DT))
    from teleop_net.model.profiles import load_profile
    p = load_profile("sharp_varying")
    assert (p.T1 + p.T2).max() < v["hold"] + v["move"]
    for j in range(3):
        q = ref[:, j]
        win = np.lib.stride_tricks.sliding_window_view(q, w + 1)
        assert np.max(win.max(axis=1) - win.min(axis=1)) <= amp + 1e-12
        assert np.ptp(q) >= 2 * amp - 1e-9   # it does move: +amp and -amp both reached
    speed = np.max(np.abs(np.diff(ref, axis=0))) / DT
    assert speed == pytest.approx(ops.moves_peak_speed(op), rel=1e-3)
    # the metrics' reference is the kernel's, tick by tick
    assert np.allclose(ref, _kernel_reference(human_params_for(exp), n), rtol=0, atol=1e-15)
    # holds: zero reference speed for most of each hold
    assert np.mean(np.abs(np.diff(ref[:, 0])) < 1e-15) > 0.5


def test_file_reference_is_linear_between_samples(tmp_path):
    t = np.array([0.0, 0.5, 1.3, 2.0, 4.0])
    q = np.array([[0.1, 0.0, -0.1], [0.2, 0.1, -0.1], [0.0, 0.3, 0.2], [-0.2, 0.0, 0.0],
                  [0.05, -0.1, 0.1]])
    p = tmp_path / "rec.csv"
    p.write_text("t_s,q1_rad,q2_rad,q3_rad\n" + "".join(
        ",".join(repr(float(x)) for x in (a, *row)) + "\n" for a, row in zip(t, q)))
    exp = make_experiment("proposed", "constant_200ms", "free", 5.0, operator=f"file:{p}")
    n = 5000
    ref = operator_reference_for(exp, n)
    tt = np.arange(n) * DT
    for j in range(3):
        assert np.allclose(ref[:, j], np.interp(tt, t, q[:, j]), rtol=0, atol=1e-14)
    assert np.allclose(ref, _kernel_reference(human_params_for(exp), n), rtol=0, atol=1e-15)
    # both plants start where the recording starts
    master, slave = make_sides(exp)
    assert np.array_equal(master.state.x[:3], q[0]) and np.array_equal(slave.state.x[:3], q[0])
    res = run_experiment(exp)
    assert res.metrics["finite"] and res.rec_m[0, R_Q] == q[0, 0]
    assert res.metrics["operator_error_rms_rad"][0] == pytest.approx(
        math.sqrt(np.mean((ref[:, 0] - res.rec_m[:, R_Q]) ** 2)), rel=1e-12)


def test_the_roles_take_the_same_reference(tmp_path):
    """A role's experiment (site + flags, as `teleop-net master` builds it) carries the
    operator, the master kernel gets the same human parameters as in the simulator, and
    `run` passes the flag to its children."""
    from types import SimpleNamespace
    from teleop_net.cli import runtime as runtime_cli
    from teleop_net.runtime import launcher
    args = SimpleNamespace(site=None, controller=None, profile=None, scenario=None, seed=None,
                           duration="3", operator="moves,amp=0.1", run_id=None, netem=None)
    exp = runtime_cli._experiment(runtime_cli._site(args))
    assert exp.operator_spec.describe() == "moves,amp=0.1"
    sim_exp = make_experiment("proposed", "slow_varying", "free", 3.0, operator="moves,amp=0.1")
    assert np.array_equal(make_sides(exp)[0].params.ext_p, make_sides(sim_exp)[0].params.ext_p)
    req = launcher.LocalRun(duration=3, operator="moves,amp=0.1")
    cmd = launcher._child_cmd("master", req, "r1", tmp_path, tmp_path / "site.toml")
    assert cmd[cmd.index("--operator") + 1] == "moves,amp=0.1"
    # a site's [experiment] operator
    site = tmp_path / "s.toml"
    site.write_text('name = "t"\n[experiment]\noperator = "moves,hold=5"\n')
    s = config.load_site(site)
    assert s.experiment.operator == "moves,hold=5"
    assert "moves,hold=5" in config.site_to_toml(s)
    site.write_text('name = "t"\n[experiment]\noperator = "moves,hold=-5"\n')
    with pytest.raises(InputError) as e:
        config.load_site(site)
    assert "s.toml" in str(e.value) and "hold" in str(e.value)


def test_sweep_operator_axis(tmp_path):
    raw = {"duration": 0.5, "profile": "constant_200ms",
           "operator": ["sine", "moves", "moves,amp=0.1"]}
    pts = sweep.expand(sweep.parse_spec(raw))
    assert [p.operator for p in pts] == ["sine", "moves", "moves,amp=0.1"]
    assert len({p.exp_id for p in pts}) == 3
    assert pts[1].columns()["operator"] == "moves"
    # no axis: the scenario's default, the same experiment (and hash) as naming it
    plain = sweep.expand(sweep.parse_spec({"duration": 0.5, "profile": "constant_200ms"}))
    assert plain[0].operator is None and plain[0].exp_id == pts[0].exp_id
    push = sweep.expand(sweep.parse_spec({"duration": 0.5, "profile": "constant_200ms",
                                          "scenario": "contact", "operator": ["sine", "push"]}))
    assert push[0].exp_id != push[1].exp_id   # sine against the wall is another experiment
    m, err, _ = sweep.run_point(pts[2])
    assert err is None
    direct = run_experiment(make_experiment("proposed", "constant_200ms", "free", 0.5,
                                            operator="moves,amp=0.1")).metrics
    assert m["e_ps_rms_rad"] == direct["e_ps_rms_rad"]
    # a recorded file is hashed by its samples, not its name
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for f in (a, b):
        f.write_text("t_s,q1_rad,q2_rad,q3_rad\n0,0,0,0\n1,0.1,0,0\n")
    ids = [p.exp_id for p in sweep.expand(sweep.parse_spec(
        {"duration": 0.5, "operator": [f"file:{a}", f"file:{b}"]}))]
    assert len(ids) == 1


def _one_line_exit_2(code, err, *needles):
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.mark.parametrize("content,needles", [
    ("", ("empty",)),
    ("t_s,q1_rad,q2_rad\n0,0,0\n1,0,0\n", ("rec.csv:1", "q3_rad")),
    ("t_s,q1_rad,q2_rad,q3_rad\n0,0,0,0\n", ("rows", "at least 2")),
    ("t_s,q1_rad,q2_rad,q3_rad\n0,0,0,0\n1,0,x,0\n", ("rec.csv:3", "q2_rad", "not a number")),
    ("t_s,q1_rad,q2_rad,q3_rad\n0,0,0,0\n1,0,0,nan\n", ("rec.csv:3", "q3_rad", "finite")),
    ("t_s,q1_rad,q2_rad,q3_rad\n0,0,0,0\n1,0,0,0\n1,0,0,0\n", ("rec.csv:4", "t_s", "increas")),
    ("t_s,q1_rad,q2_rad,q3_rad\n-1,0,0,0\n1,0,0,0\n", ("rec.csv:2", "t_s", ">= 0")),
    ("t_s,q1_rad,q2_rad,q3_rad\n0,0,0,0\n1,0,0,0,0\n", ("rec.csv:3", "4 comma-separated")),
    ("t_s,q1_rad,q2_rad,q3_rad\n0,0,0,0\n1,7,0,0\n", ("rec.csv:3", "q1_rad", "beyond")),
])
def test_bad_operator_file_is_one_line(tmp_path, capsys, content, needles):
    p = tmp_path / "rec.csv"
    p.write_text(content)
    code = main(["sim", "--operator", f"file:{p}", "--duration", "0.1"])
    _one_line_exit_2(code, capsys.readouterr().err, "rec.csv", *needles)


@pytest.mark.parametrize("spec,needles", [
    ("walk", ("--operator", "walk", "unknown operator")),
    ("moves,speed=2", ("speed", "unknown parameter")),
    ("moves,amp=0.1:0.2", ("amp", "a:b:c")),
    ("moves,move=0", ("move", "> 0")),
    ("moves,hold=x", ("hold", "not a number")),
    ("push,t_off=1", ("t_off", "t_on")),
    ("sine,ramp=inf", ("ramp", "finite")),
    ("file:", ("file", "empty path")),
    ("file:/no/such/file.csv", ("file.csv", "no such file")),
])
def test_bad_operator_spec_is_one_line(capsys, spec, needles):
    code = main(["sim", "--operator", spec, "--duration", "0.1"])
    _one_line_exit_2(code, capsys.readouterr().err, *needles)
