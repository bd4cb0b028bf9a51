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
