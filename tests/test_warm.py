"""`teleop-net warm` and the compile progress line (issue 12: the first run on a machine)."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys

import numba
import pytest

from teleop_net.runtime.warm import PROGRESS_PREFIX, CompileProgress, count_kernels

TN = [sys.executable, "-m", "teleop_net.cli"]


def test_progress_line_only_when_something_compiles():
    @numba.njit(cache=False)
    def fresh(x):
        return x + 1.0

    out = io.StringIO()
    with CompileProgress(stream=out) as prog:
        assert fresh(1.0) == 2.0
    text = out.getvalue()
    assert text.splitlines()[0].startswith(PROGRESS_PREFIX + ": 0 of ")
    assert "(fresh)" in text and "compiled 1 kernels in" in text
    assert prog.compiled == 1
    quiet = io.StringIO()
    with CompileProgress(stream=quiet) as prog:   # compiled already: nothing to say
        fresh(2.0)
    assert quiet.getvalue() == "" and prog.compiled == 0


def test_nested_progress_reports_once():
    @numba.njit(cache=False)
    def fresh2(x):
        return x * 2.0

    out = io.StringIO()
    with CompileProgress(stream=out):
        with CompileProgress(stream=out) as inner:
            fresh2(1.0)
        assert inner.compiled == 1
    assert out.getvalue().count("compiled 1 kernels") == 1


def test_count_kernels_sees_the_model_kernels():
    from teleop_net.kernels.side import side_tick  # noqa: F401
    assert count_kernels() >= 50


@pytest.mark.slow
def test_warm_from_an_empty_cache_then_sim_compiles_nothing(tmp_path):
    """From an empty cache: ``warm --json`` prints one JSON object on stdout and the
    progress on stderr; afterwards a sim, a netem sim and the node/link warm-ups compile
    nothing more (no progress line)."""
    env = dict(os.environ, TELEOP_NET_CACHE=str(tmp_path / "cache"))
    env.pop("NUMBA_CACHE_DIR", None)
    r = subprocess.run([*TN, "warm", "--json"], capture_output=True, text=True, env=env,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout)            # stdout is exactly the one object
    assert r.stdout.count("\n") == 1
    assert summary["compiled"] > 40 and summary["compiled"] <= summary["kernels"]
    assert summary["cache_dir"].startswith(str(tmp_path / "cache"))
    assert r.stderr.splitlines()[0].startswith(PROGRESS_PREFIX)
    for args in (["sim", "--duration", "0.2", "--scenario", "contact", "--json"],
                 ["sim", "--duration", "0.2", "--netem", "delay 5ms 1ms loss 1% duplicate 1%",
                  "--json"],
                 ["warm", "--json"]):
        r2 = subprocess.run([*TN, *args], capture_output=True, text=True, env=env, timeout=900)
        assert r2.returncode == 0, r2.stderr[-2000:]
        assert PROGRESS_PREFIX not in r2.stderr, (args, r2.stderr[-2000:])
        json.loads(r2.stdout)
    assert json.loads(r2.stdout)["compiled"] == 0
