"""Report: figures of a short lockstep sim folder; plotted data equal the recording."""

from __future__ import annotations

import json
import shutil

import matplotlib

matplotlib.use("Agg")
import matplotlib.image as mpimg  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from teleop_net.observe import report  # noqa: E402
from teleop_net.cli import main  # noqa: E402
from teleop_net.errors import InputError  # noqa: E402
from teleop_net.observe.recording import read_run, write_run  # noqa: E402
from teleop_net.sim import make_experiment, run_experiment  # noqa: E402


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    exp = make_experiment("proposed,H=0.4", "slow_varying", "contact", 2.5, 0)
    res = run_experiment(exp)
    d = tmp_path_factory.mktemp("report") / "sim"
    write_run(d, "sim", {"controller": exp.controller.describe(), "profile": exp.profile.name,
                         "scenario": exp.scenario, "duration_s": exp.duration, "seed": 0},
              res.metrics, {"master": res.rec_m, "slave": res.rec_s}, res.delays, exp.dt)
    return d


@pytest.fixture(scope="module")
def run(sim_dir):
    return read_run(sim_dir)


def lines_by_gid(fig):
    out = {}
    for ax in fig.axes:
        for ln in ax.get_lines():
            if ln.get_gid():
                assert ln.get_gid() not in out, f"gid {ln.get_gid()} plotted twice"
                out[ln.get_gid()] = ln
    return out


def check_lines_match(fig, series):
    """Every named line plots exactly its series, against the series' time axis."""
    lines = lines_by_gid(fig)
    assert lines, "no named lines"
    for gid, ln in lines.items():
        np.testing.assert_array_equal(ln.get_ydata(), series[gid], err_msg=gid)
    return lines


def test_position_figure_plots_the_recording(run):
    m, s = run["master"], run["slave"]
    fig, series = report.figure_position(run)
    lines = check_lines_match(fig, series)
    H = 0.4                                             # from the controller spec
    for j in range(3):
        np.testing.assert_array_equal(series[f"q_m{j}"], m[f"q{j}"])
        np.testing.assert_array_equal(series[f"q_s{j}"], s[f"q{j}"])
        np.testing.assert_array_equal(series[f"e_ps{j}"], s[f"qr{j}"] - s[f"q{j}"])
        np.testing.assert_array_equal(series[f"e_s{j}"], s[f"e{j}"])
        up, lo = (s["A"], -H * s["A"]) if s[f"e{j}"][0] >= 0 else (H * s["A"], -s["A"])
        np.testing.assert_array_equal(series[f"env_hi{j}"], up)
        np.testing.assert_array_equal(series[f"env_lo{j}"], lo)
        np.testing.assert_array_equal(lines[f"q_m{j}"].get_xdata(), m["t"])
    assert len(lines) == 18


def test_torque_figure_plots_the_recording(run):
    m, s = run["master"], run["slave"]
    fig, series = report.figure_torque(run)
    check_lines_match(fig, series)
    for j in range(3):
        np.testing.assert_array_equal(series[f"tau_h{j}"], m[f"text{j}"])
        np.testing.assert_array_equal(series[f"tau_e{j}"], s[f"text{j}"])
        np.testing.assert_array_equal(series[f"tau_h_meas{j}"], m[f"test{j}"])
        np.testing.assert_array_equal(series[f"tau_e_meas{j}"], s[f"test{j}"])
    assert np.max(np.abs(m["text0"])) > 0      # the operator pushes: not all zero


def test_power_figure_plots_before_and_after_control(run):
    m, s = run["master"], run["slave"]
    fig, series = report.figure_power(run)
    lines = check_lines_match(fig, series)
    expect = {"P_cm": m["P_chan"], "P_cm_star": m["P_chan_star"], "P_m": m["P_side"],
              "P_m_star": m["P_side_star"], "G_cm": m["G_chan"], "G_m": m["G_side"],
              "P_cs": s["P_chan"], "P_cs_star": s["P_chan_star"], "P_s": s["P_side"],
              "P_s_star": s["P_side_star"], "G_cs": s["G_chan"], "G_s": s["G_side"]}
    assert set(lines) == set(expect)
    for k, v in expect.items():
        np.testing.assert_array_equal(series[k], v, err_msg=k)


def test_fuzzy_and_delay_figures(run):
    m, s = run["master"], run["slave"]
    fig, series = report.figure_fuzzy(run)
    check_lines_match(fig, series)
    for j in range(3):
        np.testing.assert_array_equal(series[f"f_m{j}"], m[f"f{j}"])
        np.testing.assert_array_equal(series[f"f_s{j}"], s[f"f{j}"])
    fig, series = report.figure_delays(run)
    check_lines_match(fig, series)
    np.testing.assert_array_equal(series["T1"], run["delays"]["T1"])
    np.testing.assert_array_equal(series["T2"], run["delays"]["T2"])
    np.testing.assert_array_equal(series["rx_age_m"], m["rx_age"])   # NaN before the first rx
    np.testing.assert_array_equal(series["rx_age_s"], s["rx_age"])


def test_envelope_figure_plots_e_over_A_and_counts_the_ticks_outside(run):
    m, s = run["master"], run["slave"]
    fig, series = report.figure_envelope(run)
    lines = check_lines_match(fig, series)
    H = 0.4
    assert set(lines) == {f"x_{side}{j}" for side in "ms" for j in range(3)}
    for side, rec in (("m", m), ("s", s)):
        for j in range(3):
            x = rec[f"e{j}"] / rec["A"]
            np.testing.assert_array_equal(series[f"x_{side}{j}"], x)
            lo, hi = (-H, 1.0) if rec[f"e{j}"][0] >= 0 else (-1.0, H)
            out = int(np.count_nonzero(~((x > lo) & (x < hi))))
            assert f"joint {j + 1} " in lines[f"x_{side}{j}"].get_label()
            assert f": {out} outside" in lines[f"x_{side}{j}"].get_label()
    assert sum(int(np.sum(rec["n_viol"])) for rec in (m, s)) == sum(
        int(lines[k].get_label().split(": ")[1].split(" ")[0]) for k in lines)


def test_envelope_compare_draws_one_row_per_run(run):
    other = {**run, "config": {**run["config"], "controller": "proposed,H=0.4,ppc=slope_limited"}}
    fig, series = report.figure_envelope_compare([("a", run), ("b", other)])
    lines = check_lines_match(fig, series)
    assert len(fig.axes) == 4 and len(lines) == 12
    np.testing.assert_array_equal(series["1:x_s2"], run["slave"]["e2"] / run["slave"]["A"])


def test_delay_figure_without_delays(run):
    fig, series = report.figure_delays({**run, "delays": None})
    assert "T1" not in series and set(lines_by_gid(fig)) == {"rx_age_m", "rx_age_s"}


def test_envelope_H_from_config():
    assert report.envelope_H({"controller": "proposed,H=0.3"}) == 0.3
    assert report.envelope_H({"controller": "proposed"}) == report.H_DEFAULT == 0.5
    assert report.envelope_H({}) == 0.5 and report.envelope_H({"controller": "p,H=x"}) == 0.5


def test_make_report_writes_decodable_pngs_and_summary(sim_dir, tmp_path, capsys):
    out = tmp_path / "rep"
    files = report.make_report(sim_dir, out)
    names = [p.name for p in files]
    assert names == ["position.png", "torque.png", "power.png", "fuzzy.png", "delays.png",
                     "envelope.png", "summary.md"]
    for p in files[:-1]:
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[2] in (3, 4)
        assert img.shape[0] >= 500 and img.shape[1] >= 1000
        assert float(img[..., :3].std()) > 0.01              # not a blank canvas
    md = (out / "summary.md").read_text()
    metrics = json.loads((sim_dir / "metrics.json").read_text())
    assert "proposed,H=0.4" in md and "contact" in md
    row = next(line for line in md.splitlines() if line.startswith("| e_ps rms, 2nd half"))
    cells = [c.strip() for c in row.strip("|").split("|")][1:]
    np.testing.assert_allclose([float(c) for c in cells], metrics["e_ps_rms_rad_2nd_half"], rtol=1e-3)
    for n in names[:-1]:
        assert f"[{n}]({n})" in md
    assert "report" in capsys.readouterr().err                 # the progress bar, on stderr


def test_cli_report_default_out(sim_dir, tmp_path, capsys):
    d = tmp_path / "copy"
    shutil.copytree(sim_dir, d)
    assert main(["report", str(d)]) == 0
    printed = capsys.readouterr().out.split()
    assert printed[-1] == str(d / "report" / "summary.md")
    assert (d / "report" / "power.png").stat().st_size > 10_000


@pytest.mark.parametrize("damage", ["missing", "truncated", "schema", "no-meta", "dtype"])
def test_bad_input_is_input_error(sim_dir, tmp_path, capsys, damage):
    d = tmp_path / "bad"
    shutil.copytree(sim_dir, d)
    if damage == "missing":
        d = tmp_path / "nowhere"
    elif damage == "truncated":
        p = d / "slave.npy"
        p.write_bytes(p.read_bytes()[:5000])
    elif damage == "schema":
        meta = json.loads((d / "meta.json").read_text())
        (d / "meta.json").write_text(json.dumps({**meta, "schema": 999}))
    elif damage == "no-meta":
        (d / "meta.json").unlink()
    elif damage == "dtype":
        np.save(d / "master.npy", np.zeros(10))
    with pytest.raises(InputError):
        report.make_report(d, tmp_path / "out", progress=False)
    assert main(["report", str(d), "--out", str(tmp_path / "out2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("teleop-net: ")
    if damage == "schema":
        assert "999" in err[0]


def test_csv_export_equals_the_recording(tmp_path):
    import numpy as np
    from teleop_net.observe.recording import export_csv, write_run
    from teleop_net.sim import make_experiment, run_experiment
    res = run_experiment(make_experiment("pd-d", "constant_200ms", "free", 0.3, 0))
    d = write_run(tmp_path / "r", "sim", {}, res.metrics, {"master": res.rec_m, "slave": res.rec_s},
                  res.delays)
    files = export_csv(d)
    assert [f.name for f in files] == ["master.csv", "slave.csv", "delays.csv"]
    back = np.genfromtxt(files[1], delimiter=",", names=True)
    rec = np.load(d / "slave.npy")
    assert back.dtype.names == rec.dtype.names
    for name in rec.dtype.names:
        assert np.array_equal(back[name], rec[name], equal_nan=True)
