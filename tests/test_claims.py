"""Issue 15 item 4, where the claims hold: the shipped sweep spec (teleop_net/data/
claims_sweep.toml), the envelope's (1 + H) A_inf per round trip bound
(teleop_net/model/bound.py) and its overlay in `teleop-net sweep report`."""

from __future__ import annotations

import collections
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from teleop_net import sweep as sw
from teleop_net import sweep_report as rep
from teleop_net.cli import main
from teleop_net.model import bound
from teleop_net.model.profiles import profile_from_spec
from teleop_net.sim import make_experiment, operator_reference_for

SPEC = Path(sw.__file__).resolve().parent / "data" / "claims_sweep.toml"


def _run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- the spec

def test_claims_spec_loads_and_expands_to_the_stated_count():
    spec = sw.load_spec(SPEC)
    pts = sw.expand(spec)
    assert "680 experiments" in SPEC.read_text()
    assert len(pts) == 680
    assert len({p.exp_id for p in pts}) == 680
    by = collections.Counter(p.label for p in pts)
    # 6 speeds x 5 round trips, 4 push speeds x 5, 20 rate profiles x (2 free operators +
    # 1 contact): x 2 controllers x 2 torque units; 2 profiles x (4 free + 2 contact
    # operators) x (2 controllers x 2 observers + the side-PC ablation) x 2 gravity
    # policies x 2 torque units
    assert by == {"speed_rtt": 30 * 4, "speed_rtt_contact": 20 * 4, "rate": 60 * 4,
                  "paper": 12 * 5 * 2 * 2}
    assert {p.controller_name for p in pts} == {"proposed", "wave-tdpa"}
    assert {dict(p.params).get("observer") for p in pts if p.label == "paper"} == {"exact", "paper"}
    assert {dict(p.params)["torque_unit"] for p in pts} == {1e-3, 1.0}
    assert {p.duration for p in pts} == {20.0}
    names = [r["name"] for r in spec.report]
    assert len(names) == 8 and all(n.startswith("claims_") for n in names)
    # the in.* columns are the inputs' own numbers: the sine's peak speed a w after its
    # ramp, the constant profiles' T1 + T2, the sine profiles' 2 pi f amp
    for p in pts:
        c = p.columns()
        if p.label == "speed_rtt":
            amp = float(p.operator.split("amp=")[1].split(",")[0])
            assert c["in.op_speed_rad_s"] == pytest.approx(2 * math.pi * 0.1 * amp, rel=1e-3)
            assert c["in.op_freq_hz"] == 0.1
            T = float(p.profile.split("T1=")[1].split(",")[0])
            assert c["in.rtt_s"] == pytest.approx(2 * T) and c["in.delay_rate"] == 0.0
        if p.label == "rate":
            f = float(p.profile.split("freq=")[1])
            assert c["in.delay_rate"] == pytest.approx(2 * math.pi * f * 0.1, rel=1e-3)
    # one value per cell: the maps' axes have exactly the grid's distinct values
    sp = [p for p in pts if p.label == "speed_rtt"]
    assert len({p.columns()["in.op_speed_rad_s"] for p in sp}) == 6
    assert len({p.columns()["in.rtt_s"] for p in sp}) == 5
    rt = [p for p in pts if p.label == "rate"]
    assert len({p.columns()["in.delay_rate"] for p in rt}) == 5
    assert len({p.columns()["in.rtt_s"] for p in rt}) == 4


def test_describe_off_adds_no_columns_and_bad_report_tables_are_one_line(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('duration = 1\ncontroller = "proposed"\n')
    assert not any(k.startswith("in.") for k in sw.expand(sw.load_spec(p))[0].columns())
    for text, word in (('describe = "yes"\n', "describe"),
                       ('[[report]]\nname = "a"\nnope = 1\n', "nope"),
                       ('[[report]]\nbound = 1\n', "bound"),
                       ('[[report]]\nname = "a"\n[[report]]\nname = "a"\n', "same name")):
        p.write_text(text)
        code, _, err = _run(["sweep", str(p), "--dry-run"], capsys)
        assert code == 2 and word in err and len(err.strip().splitlines()) == 1


# --------------------------------------------------------------------------- the bound

def _max_change(q, dt, lag_s, delta=1.0):
    """max over t of |r(t) - r(t - lag)|, r = q' + delta q (q sampled at dt)."""
    r = np.gradient(q, dt) + delta * q
    k = int(round(lag_s / dt))
    return float(np.max(np.abs(r[k:] - r[:-k])))


@pytest.mark.parametrize("H,Ainf,delta,freq", [(0.5, 0.2, 1.0, 0.1), (0.3, 0.1, 2.0, 0.25),
                                               (0.5, 0.2, 1.0, 0.4)])
def test_speed_bound_is_where_r_changes_by_1_plus_H_Ainf_per_round_trip(H, Ainf, delta, freq):
    """At v*(RTT) a sine of peak speed v* changes r = q' + delta q by at most exactly
    (1 + H) Ainf within windows up to one round trip (brute force over a finely sampled
    sine), at 0.9 v* by less."""
    dt = 1e-4
    w = 2 * math.pi * freq
    t = np.arange(0, 3 / freq, dt)
    for rtt in (0.2, 0.6, 1.2, 2.0, 4.0):
        v = float(bound.speed_bound(rtt, H, Ainf, delta, freq))
        q = (v / w) * np.sin(w * t)
        # the largest change over any window up to the round trip: at the round trip, or at
        # half the operator's period if that is shorter (the full swing of r)
        lag = min(rtt, math.pi / w)
        assert _max_change(q, dt, lag, delta) == pytest.approx((1 + H) * Ainf, rel=2e-3)
        if lag < rtt:
            assert v == pytest.approx(float(bound.speed_bound(math.pi / w, H, Ainf, delta, freq)))
        assert _max_change(0.9 * q, dt, lag, delta) < (1 + H) * Ainf


def test_speed_bound_ramp_limit_and_its_closed_form():
    rtt = np.array([0.1, 0.5, 1.0, 3.0])
    # a ramp q = v t: r = v + delta v t changes by delta v RTT
    np.testing.assert_allclose(bound.speed_bound(rtt, 0.5, 0.2, 1.0), 0.3 / rtt, rtol=1e-12)
    np.testing.assert_allclose(bound.speed_bound(rtt, 0.5, 0.2, 2.0, None), 0.15 / rtt, rtol=1e-12)
    # a slow sine approaches the ramp limit; a faster one differs by the q' term
    # (sqrt(delta^2 + w^2) > delta) and by sin(x) < x
    slow = bound.speed_bound(rtt, 0.5, 0.2, 1.0, 1e-4)
    np.testing.assert_allclose(slow, 0.3 / rtt, rtol=1e-6)
    fast = bound.speed_bound(rtt, 0.5, 0.2, 1.0, 0.1)
    assert not np.allclose(fast, 0.3 / rtt, rtol=1e-3)
    # and is decreasing in the round trip up to half a period
    v = bound.speed_bound(np.linspace(0.1, 5.0, 50), 0.5, 0.2, 1.0, 0.1)
    assert np.all(np.diff(v) < 0)


def test_envelope_load_of_the_operator_model_crosses_1_on_the_curve():
    """The measured in.env_load of a real experiment (the sine operator model's q_ref, a
    constant profile) is 1 at the curve's speed, below it under, above it over."""
    H, Ainf, delta, freq, dur = 0.5, 0.2, 1.0, 0.1, 20.0
    for T in (0.25, 0.5, 1.0):
        v = float(bound.speed_bound(2 * T, H, Ainf, delta, freq))
        for scale, lo, hi in ((1.0, 0.99, 1.01), (0.8, 0.79, 0.81), (1.25, 1.24, 1.26)):
            amp = scale * v / (2 * math.pi * freq)
            exp = make_experiment("proposed", f"constant,T1={T},T2={T}", "free", dur, 0,
                                  operator=f"sine,amp={amp!r},freq={freq}")
            n = int(dur / exp.dt)
            q = np.array(operator_reference_for(exp, n))
            load = bound.envelope_load(q, exp.dt, 2 * T, H, Ainf, delta, start=dur / 2)
            assert lo < load < hi, (T, scale, load)


def test_profile_descriptors_nominal_and_measured(tmp_path):
    d = bound.profile_descriptors(profile_from_spec("constant,T1=0.3,T2=0.5"))
    assert d == {"rtt_s": 0.8, "delay_rate": 0.0}
    d = bound.profile_descriptors(profile_from_spec("sine,mean=0.6,amp=0.1,freq=0.5"))
    assert d["rtt_s"] == 1.2 and d["delay_rate"] == pytest.approx(2 * math.pi * 0.5 * 0.1, rel=1e-3)
    d = bound.profile_descriptors(profile_from_spec("random_walk,mean=1,spread=0.5,max_rate=0.7"))
    assert d == {"rtt_s": 2.0, "delay_rate": 0.7}
    # a CSV file: measured (time-weighted mean of T1 + T2, largest slope)
    f = tmp_path / "p.csv"
    f.write_text("t_s,T1_s,T2_s\n0,0.2,0.2\n1,0.4,0.2\n3,0.4,0.2\n")
    d = bound.profile_descriptors(profile_from_spec(str(f)))
    assert d["rtt_s"] == pytest.approx((0.5 * (0.4 + 0.6) + 2 * 0.6) / 3, rel=1e-3)
    assert d["delay_rate"] == pytest.approx(0.2)


def test_overlay_positions_and_cell_marks():
    vals = [0.2, 0.5, 1.0, 2.0, 4.0]
    np.testing.assert_allclose(rep._index_coord(vals, vals), np.arange(5))
    # log-linear between ticks: the geometric midpoint is half way
    assert float(rep._index_coord(math.sqrt(0.2 * 0.5), vals)) == pytest.approx(0.5)
    assert math.isnan(float(rep._index_coord(0.05, vals)))   # beyond half a cell
    curves = [(0.5, 0.2, 1.0, 0.1)]
    for rtt in vals:
        v = float(bound.speed_bound(rtt, 0.5, 0.2, 1.0, 0.1))
        assert rep.beyond_bound(1.01 * v, rtt, curves) and not rep.beyond_bound(0.99 * v, rtt, curves)
    assert not rep.beyond_bound(10.0, 1.0, [])


# --------------------------------------------------------------------------- end to end

def _toml(v) -> str:
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(a)} = {_toml(b)}" for a, b in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return json.dumps(v)


def _tiny_spec(tmp_path) -> Path:
    """The shipped spec, 1.5 s long, with the first two operators and profiles of each grid."""
    raw = tomllib.loads(SPEC.read_text())
    lines = ['name = "claims-tiny"', "duration = 1.5", "seed = 0", "describe = true",
             f"controller = {_toml(raw['controller'])}", f"params = {_toml(raw['params'])}"]
    for g in raw["grid"]:
        lines.append("[[grid]]")
        for k, v in g.items():
            if k in ("operator", "profile") and isinstance(v, list):
                v = v[:2]
            lines.append(f"{k} = {_toml(v)}")
    for r in raw["report"]:
        lines.append("[[report]]")
        lines += [f"{k} = {_toml(v)}" for k, v in r.items()]
    p = tmp_path / "claims_tiny.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_a_tiny_claims_sweep_runs_end_to_end_with_its_reports(tmp_path, capsys):
    spec = _tiny_spec(tmp_path)
    out = tmp_path / "o"
    code, o, _ = _run(["sweep", str(spec), "--workers", "0", "--out", str(out), "--no-progress",
                       "--json"], capsys)
    assert code == 0
    d = json.loads(o)
    assert d["failed"] == 0 and d["experiments"] == len(sw.expand(sw.load_spec(spec))) > 100
    code, o, _ = _run(["sweep", "report", str(out), "--json"], capsys)
    assert code == 0
    d = json.loads(o)
    shipped = tomllib.loads(SPEC.read_text())["report"]
    assert [r["name"] for r in d["reports"]] == [r["name"] for r in shipped]
    assert len(d["figures"]) == sum(len(r["metrics"]) for r in shipped)
    for f in d["figures"]:
        assert Path(f).name.startswith("claims_") and Path(f).read_bytes()[:4] == b"\x89PNG"
    md = Path(d["summary"]).read_text()
    assert md.count("The envelope's bound") == 2   # the two speed x round-trip tables
    rows = sw.read_table(out / "results.parquet")
    # a cell of the free speed map is its row's value, marked when beyond the curve
    r = next(r for r in rows if r["label"] == "speed_rtt" and r["controller_name"] == "proposed"
             and r["ctrl.torque_unit"] == 1e-3 and r["in.rtt_s"] == 0.2)
    v = max(r[f"e_ps_rms_rad_2nd_half.{j}"] for j in (1, 2, 3))
    assert f"| {rep._fmt(v)} |" in md or f"| {rep._fmt(v)} \u2020 |" in md
    far = [r for r in rows if r["label"] == "speed_rtt" and r["in.rtt_s"] == 0.5]
    vstar = float(bound.speed_bound(0.5, 0.5, 0.2, 1.0, 0.1))
    assert all(r["in.op_speed_rad_s"] < vstar for r in far)   # the tiny grid's speeds
    assert "\u2020" not in md.split("## claims_speed_rtt_free")[1].split("## claims_speed_rtt_contact")[0] \
        .split("### e_ps_rms_rad_2nd_half")[1].split("### active_frac_s")[0]
    # --bound on axes that are not speed x round trip: one line, exit 2
    code, _, err = _run(["sweep", "report", str(out), "--x", "profile", "--y", "operator",
                         "--bound"], capsys)
    assert code == 2 and "--bound" in err and len(err.strip().splitlines()) == 1
    # --where and --by from the command line
    code, o, _ = _run(["sweep", "report", str(out), "--where", "label=speed_rtt", "--x",
                       "in.op_speed_rad_s", "--y", "in.rtt_s", "--by", "controller", "--bound",
                       "--metric", "e_ps_rms_rad_2nd_half", "--out", str(tmp_path / "r2"), "--json"],
                      capsys)
    assert code == 0
    d = json.loads(o)
    assert d["x"] == "in.op_speed_rad_s" and len(d["figures"]) == 1 + 2  # heatmap + 2 lines


# --------------------------------------------------------------------------- readings

def _reading_rows(over=None):
    """Rows of one reading (torque unit 1e-3, exact, grav 1) whose numbers meet every claim;
    ``over``: (controller, profile, scenario) -> {metric: value} replacements."""
    rows = []
    for ctrl in ("proposed", "wave-tdpa"):
        for prof in ("slow_varying", "sharp_varying"):
            for sc, op in (("free", "sine"), ("contact", "push")):
                r = {"label": "paper", "error": None, "controller": f"{ctrl},observer=exact",
                     "controller_name": ctrl, "profile": prof, "scenario": sc, "operator": op,
                     "ctrl.torque_unit": 1e-3, "ctrl.observer": "exact", "ctrl.grav_comp": 1.0,
                     "saturation_frac_master": 0.0, "saturation_frac_slave": 0.0,
                     "contact_force_ratio": (1.0 if ctrl == "proposed" else 0.5) if sc == "contact" else None}
                for j in (1, 2, 3):
                    r[f"e_ps_rms_rad_2nd_half.{j}"] = 0.05 if prof == "slow_varying" else 0.15
                for k in ("cm", "cs", "m", "s"):
                    r[f"active_frac_{k}"] = 0.02
                r.update((over or {}).get((ctrl, prof, sc), {}))
                rows.append(r)
    return rows


def test_readings_hold_exactly_where_the_numbers_meet_the_thresholds(tmp_path):
    from teleop_net import claims
    (r,) = claims.readings(_reading_rows())
    assert r["held"] == 5 and r["sound"]
    cases = [
        ({("proposed", "slow_varying", "contact"): {"e_ps_rms_rad_2nd_half.2": 0.1}}, 0),
        ({("proposed", "sharp_varying", "free"): {"e_ps_rms_rad_2nd_half.3": 0.21}}, 1),
        ({("proposed", "slow_varying", "free"): {"active_frac_cm": 0.11}}, 2),
        ({("proposed", "sharp_varying", "free"): {"active_frac_cm": 0.9}}, None),  # sharp: not judged
        ({("proposed", "sharp_varying", "contact"): {"contact_force_ratio": None}}, 3),
        ({("proposed", "slow_varying", "contact"): {"contact_force_ratio": 0.79}}, 3),
        ({("wave-tdpa", "sharp_varying", "contact"): {"contact_force_ratio": 0.7}}, 4),
    ]
    for over, failed in cases:
        (r,) = claims.readings(_reading_rows(over))
        assert r["claims"] == [i != failed for i in range(5)], (over, r["claims"])
    (r,) = claims.readings(_reading_rows({("wave-tdpa", "slow_varying", "free"):
                                          {"saturation_frac_slave": 0.06}}))
    assert r["held"] == 5 and not r["sound"]
    md = claims.readings_markdown(_reading_rows())
    assert "1 hold all five claims without saturation" in md
    f = tmp_path / "f.md"
    f.write_text(f"a\n{claims.BEGIN}\nold\n{claims.END}\nb\n")
    claims.update_file(f, "new")
    assert f.read_text() == f"a\n{claims.BEGIN}\nnew\n{claims.END}\nb\n"
    assert claims.main([str(tmp_path / "nope")]) == 2


ROWS = Path(__file__).resolve().parents[1] / "docs" / "claims_paper_rows.csv"
FINDINGS = Path(__file__).resolve().parents[1] / "docs" / "findings.md"


def test_committed_claims_tables_are_the_committed_rows_and_those_are_the_codes():
    """docs/findings.md's readings tables are made from docs/claims_paper_rows.csv (exactly),
    and a sample of those rows is what the code gives now, to the digits the tables show
    (regenerate: the commands in docs/findings.md, section 'Where the claims hold')."""
    from teleop_net import claims
    rows = sw.read_table(ROWS)
    text = FINDINGS.read_text()
    region = text.split(claims.BEGIN, 1)[1].split(claims.END, 1)[0]
    assert region.strip() == claims.tables_markdown(rows, claims.FINDINGS_TOP).strip()
    pts = {p.exp_id: p for p in sw.expand(sw.load_spec(SPEC)) if p.label == "paper"}
    assert {r["exp_id"] for r in rows} == set(pts)
    sample = {}
    for r in rows:   # one row per controller, scenario, torque unit and gravity policy
        sample.setdefault((r["controller"].split(",")[0], r["scenario"], r["ctrl.torque_unit"],
                           r["ctrl.grav_comp"]), r)
    for r in sample.values():
        m, err, _ = sw.run_point(pts[r["exp_id"]])
        assert err is None
        flat = sw.flatten_metrics(m)
        for k in claims.USED:
            if k.startswith(("e_ps", "active", "contact", "saturation")):
                fmt = "{:.3f}" if k.startswith("e_ps") else "{:.2f}"
                got, want = flat.get(k), r.get(k)
                if want is None or (isinstance(want, float) and math.isnan(want)):
                    assert got is None or math.isnan(got), (k, r["exp_id"])
                else:
                    assert fmt.format(got) == fmt.format(want), (k, r["exp_id"], got, want)
