"""Bad input at the command line: one line on stderr naming what and where, exit 2, no
traceback. And the JSON contract: exactly one object on stdout."""

import json
import socket
import subprocess
import sys

import pytest

TN = [sys.executable, "-m", "teleop_net.cli"]


def tn(*args, cwd=None, timeout=600):  # a loaded 2-core machine, cold cache
    return subprocess.run([*TN, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def assert_one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [x for x in r.stderr.strip().splitlines() if x.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.mark.parametrize("content,needle", [
    ("t_s,T1_s\n0,0.1\n", "T2_s"),                         # missing column
    ("t_s,T1_s,T2_s\n0,0.1,0.1\n2,0.1,0.1\n1,0.1,0.1\n", "bad.csv:4"),  # non-monotone time
    ("t_s,T1_s,T2_s\n0,-0.1,0.1\n", "T1_s"),               # negative delay
    ("t_s,T1_s,T2_s\n0,nan,0.1\n", "T1_s"),                # NaN
    ("", "empty"),                                          # empty file
])
def test_malformed_profile(tmp_path, content, needle):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    r = tn("sim", "--profile", str(p), "--duration", "0.1")
    assert_one_line_error(r, "bad.csv", needle)


def test_unknown_controller_and_parameter():
    assert_one_line_error(tn("sim", "--controller", "nope", "--duration", "0.1"), "nope", "unknown controller")
    assert_one_line_error(tn("sim", "--controller", "proposed,bogus=1", "--duration", "0.1"), "bogus")
    assert_one_line_error(tn("sim", "--controller", "proposed,beta=abc", "--duration", "0.1"), "beta")


@pytest.mark.parametrize("d", ["0", "-1", "abc", "nan"])
def test_non_positive_duration(d):
    assert_one_line_error(tn("sim", "--duration", d), "--duration")


@pytest.mark.parametrize("args,needles", [
    (["--netem", "delay 1e308s"], ["--netem", "1e308s", "at most 3600 s"]),
    (["--netem", "delay 10ms 1e308s"], ["--netem", "1e308s", "at most 3600 s"]),
    (["--controller", "proposed,n_sub=inf"], ["--controller", "n_sub", "finite"]),
    (["--controller", "proposed,n_sub=1e9"], ["--controller", "n_sub", "1..1000"]),
    (["--controller", "proposed,n_sub=0"], ["--controller", "n_sub"]),
    (["--controller", "proposed,b=inf"], ["--controller", "b:", "finite"]),
    (["--controller", "wave,b=-inf"], ["--controller", "b:", "finite"]),
    (["--duration", "1e9"], ["--duration", "ticks", "memory"]),
    (["--duration", "1e-9"], ["--duration", "one control period"]),
    (["--duration", "inf"], ["--duration"]),
    (["--seed", "-1"], ["--seed", "-1", "0..9223372036854775807"]),
    (["--seed", str(2**63)], ["--seed", str(2**63), "0..9223372036854775807"]),
])
def test_out_of_bounds_sim_input(args, needles):
    """Each gave a traceback, a hang, a MemoryError, NaN metrics or a silent seed 0."""
    d = [] if "--duration" in args else ["--duration", "0.1"]
    assert_one_line_error(tn("sim", *args, *d, timeout=120), *needles)


def test_out_of_bounds_run_input(tmp_path):
    """run and the roles check the same bounds, before anything starts."""
    assert_one_line_error(tn("run", "--no-dash", "--seed", "-1", "--runs-dir", str(tmp_path)), "--seed")
    assert_one_line_error(tn("run", "--no-dash", "--duration", "1e9", "--runs-dir", str(tmp_path)),
                          "--duration", "memory")
    assert_one_line_error(tn("run", "--no-dash", "--run-id", "..", "--runs-dir", str(tmp_path)),
                          "run_id", "not a run name")
    assert_one_line_error(tn("master", "--seed", str(2**63)), "--seed")
    assert not any(tmp_path.iterdir())


def test_site_specs_checked_at_load(tmp_path):
    """A site's controller, scenario, profile and netem fail when the site loads: in any
    command that loads it (here dash, which runs no experiment), naming file and field."""
    site = tmp_path / "s.toml"
    for body, needles in [
        ('[experiment]\ncontroller = "proposed,b=inf"', ["experiment.controller", "finite"]),
        ('[experiment]\nscenario = "moon"', ["experiment.scenario"]),
        ('[experiment]\nprofile = "no_such_profile"', ["experiment.profile"]),
        ('[link]\nnetem = "delay 1e308s"', ["link.netem", "at most"]),
        ('[link]\norder = "random"', ["link.order", "fifo, reorder"]),
        ('run_id = ".."', ["run_id"]),
    ]:
        site.write_text(f'name = "x"\n{body}\n')
        assert_one_line_error(tn("dash", "--site", str(site), "--until-telemetry", "0.1"),
                              "s.toml", *needles)


def test_bad_netem_string():
    assert_one_line_error(tn("sim", "--netem", "delay 10 parsecs", "--duration", "0.1"), "--netem")


def test_unknown_and_malformed_site(tmp_path):
    assert_one_line_error(tn("run", "--site", str(tmp_path / "none.toml"), "--no-dash"), "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[zenoh]\nlisten = ["tcp/nohostport"]\n')
    assert_one_line_error(tn("run", "--site", str(bad), "--no-dash"), "bad.toml", "zenoh.listen")
    bad.write_text('name = "x"\n[zenoh\n')
    assert_one_line_error(tn("run", "--site", str(bad), "--no-dash"), "bad.toml")
    bad.write_text('name = "x"\n[nonsense]\na = 1\n')
    assert_one_line_error(tn("run", "--site", str(bad), "--no-dash"), "bad.toml", "nonsense")
    # valid, but no endpoint listens: the roles could never meet (it used to wait 120 s)
    bad.write_text('name = "x"\n[link]\npoll_us = 200\n')
    assert_one_line_error(tn("run", "--site", str(bad), "--no-dash"), "bad.toml", "never meet")


def test_endpoint_that_cannot_be_bound(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        site = tmp_path / "busy.toml"
        site.write_text(f'name = "busy"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = []\n')
        r = tn("link", "--site", str(site), "--duration", "1", "--no-fifo")
        assert_one_line_error(r, f"127.0.0.1:{port}")


def test_sim_json_is_one_strict_object():
    r = tn("sim", "--duration", "0.5", "--controller", "pd-d", "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)          # exactly one JSON document, strict (no NaN)
    assert r.stdout.count("\n") == 1
    assert obj["metrics"]["ticks"] == 500
    assert obj["metrics"]["contact_force_ratio"] is None


def test_tn_test_with_a_filter_that_matches_nothing_fails():
    """`./tn test -k typo` must not look like a pass: pytest's exit 5 passes through."""
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([str(root / "tn"), "test", "-k", "zzz_no_such_test_zzz", "tests/test_codec.py"],
                       capture_output=True, text=True, cwd=root, timeout=600)
    assert r.returncode == 5, (r.returncode, r.stdout, r.stderr)
    assert "tn: no tests collected" in r.stderr


def test_sim_takes_a_generator_spec_as_the_readme_says(tmp_path):
    r = tn("sim", "--profile", "sine,mean=0.4,amp=0.1,freq=0.2", "--duration", "10", "--json",
           cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    m = out["metrics"]
    assert "sine" in out["config"]["profile"], out["config"]
    assert abs(m["T1_mean_s"] - 0.4) < 0.05 and 0.45 < m["T1_max_s"] <= 0.5 + 1e-9
    bad = tn("sim", "--profile", "sine,mean=-1", "--duration", "1", cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
