"""Sweeps (teleop_net.sweep): spec parsing and expansion, rows equal to direct runs bit
for bit, restart, failures in rows, the report, paper on the sweep machinery, and a real
dask cluster (scheduler + two workers as processes on loopback) with a worker SIGKILLed
mid-sweep."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from teleop_net import sweep as sw
from teleop_net.cli import main
from teleop_net.model.profiles import profile_from_spec
from teleop_net.sim import make_experiment, run_experiment

TN = [sys.executable, "-m", "teleop_net.cli"]

SPEC8 = """
name = "eight"
duration = 1.5
controller = ["proposed", "wave-tdpa"]
profile = ["constant_200ms", "sine,mean=0.3,amp=0.1"]
scenario = ["free", "contact"]
"""

# the old paper.EXPERIMENTS, to check the shipped spec against
PAPER = (
    ("slow-free", "slow_varying", "free", ("proposed", "pd-d", "wave", "proposed,observer=paper")),
    ("slow-contact", "slow_varying", "contact", ("proposed", "pd-d", "wave", "proposed,observer=paper")),
    ("sharp-free", "sharp_varying", "free", ("proposed", "wave-tdpa", "wave", "proposed,observer=paper")),
    ("sharp-contact", "sharp_varying", "contact", ("proposed", "wave-tdpa", "wave", "proposed,observer=paper")),
)


def _spec(tmp_path, text, name="spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _direct_row(row: dict) -> dict:
    """The flattened metrics of the row's experiment run here, directly."""
    from teleop_net.model.netem import parse_netem
    netem = parse_netem(row["netem"]) if row["netem"] else None
    exp = make_experiment(row["controller"], profile_from_spec(row["profile"]), row["scenario"],
                          row["duration_s"], row["seed"], netem)
    return sw.flatten_metrics(run_experiment(exp).metrics)


def _assert_rows_equal_direct(rows):
    for r in rows:
        assert r["error"] is None, r["error"]
        d = _direct_row(r)
        assert len(d) > 100
        bad = [k for k in d if not _same(d[k], r[k])]
        assert not bad, f"{r['controller']} {r['profile']} {r['scenario']}: {bad[:5]}"


def _run(args, tmp_path, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- the spec

def test_grid_expansion_params_apply_where_known_and_hash_is_stable(tmp_path):
    p = _spec(tmp_path, """
controller = ["proposed", "pd-d", "proposed,observer=paper"]
seed = {start = 0, stop = 2}
duration = 2
[params]
d = [3.0, 5.0]
K = {start = 1.0, stop = 3.0, num = 2}
""")
    pts = sw.expand(sw.load_spec(p))
    # per seed: proposed x d (2), pd-d x K (2), proposed,observer=paper x d (2)
    # (d, the PPC gain, is proposed's only; the envelope's H is every controller's)
    assert len(pts) == 3 * 6
    assert len({q.exp_id for q in pts}) == len(pts)
    ctrls = {q.controller for q in pts if q.seed == 0}
    assert ctrls == {"proposed,d=3.0", "proposed,d=5.0", "pd-d,K=1.0", "pd-d,K=3.0",
                     "proposed,observer=paper,d=3.0", "proposed,observer=paper,d=5.0"}
    again = sw.expand(sw.load_spec(p))
    assert [q.exp_id for q in again] == [q.exp_id for q in pts]
    # the hash is of what the run depends on: an equal experiment spelled differently has
    # the same id; a different one another
    a = sw.expand(sw.parse_spec({"controller": "proposed,H=0.5", "duration": 2}))[0]
    b = sw.expand(sw.parse_spec({"controller": "proposed", "params": {"H": 0.5},
                                 "duration": 2.0}))[0]
    c = sw.expand(sw.parse_spec({"controller": "proposed,H=0.5", "duration": 2, "seed": 1}))[0]
    assert a.exp_id == b.exp_id != c.exp_id
    assert sw.expand(sw.parse_spec({"controller": "proposed,d=5.0", "duration": 2}))[0].exp_id \
        in {q.exp_id for q in pts}


def test_random_sample_is_reproducible_and_inside_its_ranges():
    raw = {"sample": "random", "samples": 40, "sample_seed": 7, "duration": 1,
           "seed": {"min": 0, "max": 1000}, "scenario": ["free", "contact"],
           "params": {"H": {"min": 0.1, "max": 0.9}, "beta": {"min": 0.5, "max": 50, "log": True}}}
    a = sw.expand(sw.parse_spec(raw))
    b = sw.expand(sw.parse_spec(raw))
    assert [p.exp_id for p in a] == [p.exp_id for p in b]
    assert len(a) == 40
    Hs = [dict(p.params)["H"] for p in a]
    betas = [dict(p.params)["beta"] for p in a]
    assert all(0.1 <= h <= 0.9 for h in Hs) and all(0.5 <= x <= 50 for x in betas)
    assert min(betas) < 5 < max(betas)  # log-uniform reaches both decades
    assert {p.scenario for p in a} == {"free", "contact"}
    other = sw.expand(sw.parse_spec({**raw, "sample_seed": 8}))
    assert [p.exp_id for p in other] != [p.exp_id for p in a]


@pytest.mark.parametrize("text, needle", [
    ("colour = 1\n", "colour: unknown key"),
    ("[[grid]]\nprofle = ['slow_varying']\n", "profle: unknown key"),
    ("[params]\nHH = [1]\n", "params.HH: unknown key"),
    ("scenario = []\n", "scenario: empty axis"),
    ("[params]\nH = []\n", "params.H: empty axis"),
    ("[params]\nH = {min = 0.1, max = 0.9}\n", "continuous range"),
    ("controller = ['proposed,zz=1']\n", "zz"),
    ("profile = ['no_such_profile']\n", "no_such_profile"),
    ("netem = ['delay banana']\n", "banana"),
    ("[params]\nH = [1.5]\n", "H: must be in (0, 1)"),
    ("duration = [1, -1]\n", "duration"),
    ("operator = ['fast']\n", "operator"),
    ("this is not toml\n", "TOML"),
])
def test_bad_spec_is_one_line_and_exit_2(tmp_path, capsys, text, needle):
    p = _spec(tmp_path, text)
    code, out, err = _run(["sweep", str(p), "--workers", "0", "--out", str(tmp_path / "o")],
                          tmp_path, capsys)
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert needle in err and str(p) in err
    assert not (tmp_path / "o").exists()


def test_more_than_the_limit_needs_yes(tmp_path, capsys):
    p = _spec(tmp_path, f"duration = 0.2\nseed = {{start = 0, stop = {sw.MAX_WITHOUT_YES}}}\n")
    code, out, err = _run(["sweep", str(p), "--dry-run", "--workers", "2"], tmp_path, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"{sw.MAX_WITHOUT_YES + 1} experiments" in err and "--yes" in err
    code, out, err = _run(["sweep", str(p), "--dry-run", "--workers", "2", "--yes", "--json",
                           "--out", str(tmp_path / "o")], tmp_path, capsys)
    assert code == 0
    d = json.loads(out)
    assert d["experiments"] == d["todo"] == sw.MAX_WITHOUT_YES + 1
    assert d["timed_run"]["seconds"] > 0
    # one timed run of 0.2 s, scaled to every experiment's simulated time over 2 workers
    assert d["estimate_s"] == pytest.approx(
        d["timed_run"]["seconds"] / 0.2 * d["simulated_s"] / 2, rel=0.02)
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- running

def test_rows_equal_direct_runs_and_a_restart_skips_what_it_has(tmp_path, capsys):
    half = _spec(tmp_path, SPEC8.replace('["free", "contact"]', '["free"]'), "half.toml")
    full = _spec(tmp_path, SPEC8, "full.toml")
    out = tmp_path / "o"
    code, o, _ = _run(["sweep", str(half), "--workers", "0", "--out", str(out), "--json"],
                      tmp_path, capsys)
    assert code == 0 and json.loads(o)["ran"] == 4
    n_parts = len(list((out / "parts").iterdir()))
    assert n_parts == 4  # one part file per finished batch (batch = 1 here)
    code, o, _ = _run(["sweep", str(full), "--workers", "0", "--out", str(out), "--json"],
                      tmp_path, capsys)
    d = json.loads(o)
    assert code == 0 and (d["experiments"], d["skipped"], d["ran"], d["failed"]) == (8, 4, 4, 0)
    rows = sw.read_table(out / "results.parquet")
    pts = sw.expand(sw.load_spec(full))
    assert [r["exp_id"] for r in rows] == [p.exp_id for p in pts]
    assert [r["index"] for r in rows] == list(range(8))
    _assert_rows_equal_direct(rows)
    # nothing left to run: a third call runs nothing and writes the same table
    code, o, _ = _run(["sweep", str(full), "--workers", "0", "--out", str(out), "--json"],
                      tmp_path, capsys)
    assert json.loads(o)["ran"] == 0
    again = sw.read_table(out / "results.parquet")
    assert len(again) == 8
    assert all(r.keys() == q.keys() and all(_same(r[k], q[k]) for k in r)
               for r, q in zip(again, rows))


def test_csv_format_holds_the_same_values(tmp_path, capsys):
    p = _spec(tmp_path, 'duration = 1\nnetem = ["none", "delay 5ms 1ms loss 2%"]\n')
    for fmt in ("parquet", "csv"):
        code, _, _ = _run(["sweep", str(p), "--workers", "0", "--format", fmt, "--out",
                           str(tmp_path / fmt), "--no-progress"], tmp_path, capsys)
        assert code == 0
    a = sw.read_table(tmp_path / "parquet" / "results.parquet")
    b = sw.read_table(tmp_path / "csv" / "results.csv")
    assert len(a) == len(b) == 2 and a[1]["netem"] == "delay 5ms 1ms loss 2%"
    assert a[1]["link_fwd.lost"] > 0
    skip = {"elapsed_s"}
    for ra, rb in zip(a, b):
        assert set(ra) == set(rb)
        assert all(_same(ra[k], rb[k]) for k in ra if k not in skip and ra[k] is not None)


def test_a_failing_experiment_is_a_row_and_the_sweep_goes_on(tmp_path, capsys):
    # 1e9 s of recordings would not fit in memory: make_experiment refuses it on the worker
    p = _spec(tmp_path, "duration = [1, 1e9, 1.5]\n")
    code, o, _ = _run(["sweep", str(p), "--workers", "0", "--out", str(tmp_path / "o"),
                       "--json"], tmp_path, capsys)
    d = json.loads(o)
    assert code == 0 and d["failed"] == 1 and d["ran"] == 3
    rows = sw.read_table(tmp_path / "o" / "results.parquet")
    assert [r["error"] is None for r in rows] == [True, False, True]
    assert rows[1]["error"].startswith("InputError: --duration") and "\n" not in rows[1]["error"]
    assert "ticks" in rows[1]["error"] and "memory" in rows[1]["error"]
    assert rows[1]["e_ps_rms_rad.1"] is None and rows[2]["e_ps_rms_rad.1"] > 0
    # a restart keeps the failed row; --retry-failed runs it again
    code, o, _ = _run(["sweep", str(p), "--workers", "0", "--out", str(tmp_path / "o"),
                       "--json", "--retry-failed"], tmp_path, capsys)
    assert json.loads(o)["ran"] == 1
    assert len(sw.read_table(tmp_path / "o" / "results.parquet")) == 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_unreachable_scheduler_is_one_line_within_10_s(tmp_path):
    p = _spec(tmp_path, "duration = 1\n")
    addr = f"tcp://127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    r = subprocess.run([*TN, "sweep", str(p), "--scheduler", addr, "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)
    assert time.monotonic() - t0 < 10
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and addr in r.stderr


# --------------------------------------------------------------------------- report

def test_report_plots_the_swept_axes_and_its_tables_hold_the_rows_means(tmp_path, capsys):
    p = _spec(tmp_path, 'duration = 1\ncontroller = ["proposed", "wave-tdpa"]\n'
                        'scenario = ["free", "contact"]\n[params]\nH = [0.3, 0.7]\n')
    out = tmp_path / "o"
    assert _run(["sweep", str(p), "--workers", "0", "--out", str(out), "--no-progress"],
                tmp_path, capsys)[0] == 0
    code, o, _ = _run(["sweep", "report", str(out), "--metric", "e_ps_rms_rad_2nd_half",
                       "--x", "ctrl.H", "--y", "scenario", "--json"], tmp_path, capsys)
    assert code == 0
    d = json.loads(o)
    assert set(d["axes"]) == {"controller", "scenario", "ctrl.H"}
    assert len(d["figures"]) == 2
    for f in d["figures"]:
        assert Path(f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = sw.read_table(out / "results.parquet")
    cell = [max(r[f"e_ps_rms_rad_2nd_half.{j}"] for j in (1, 2, 3)) for r in rows
            if r["ctrl.H"] == 0.3 and r["scenario"] == "free"]
    assert len(cell) == 2  # proposed and wave-tdpa
    md = Path(d["summary"]).read_text()
    assert "mean over controller" in md
    assert f"| free | {sum(cell) / 2:.4g} |" in md
    code, _, err = _run(["sweep", "report", str(out), "--x", "nope"], tmp_path, capsys)
    assert code == 2 and "nope" in err and len(err.strip().splitlines()) == 1


# --------------------------------------------------------------------------- paper

def test_paper_spec_is_the_seeds_experiments():
    from teleop_net.paper import experiment_name, paper_points
    got = [(experiment_name(p), p.profile, p.scenario, p.controller) for p in paper_points(20, 0)]
    want = [(e, prof, sc, c) for e, prof, sc, cs in PAPER for c in cs]
    assert got == want
    assert {p.duration for p in paper_points(3, 5)} == {3.0}
    assert {p.seed for p in paper_points(3, 5)} == {5}


def test_paper_on_the_sweep_machinery_is_the_direct_table(tmp_path, capsys):
    from teleop_net.cli.output import finite as _finite
    from teleop_net.paper import paper_headline
    from teleop_net.observe.recording import json_default
    code, o, _ = _run(["paper", "--duration", "1", "--json", "--workers", "0"], tmp_path, capsys)
    assert code == 0
    rows = []
    for e, prof, sc, cs in PAPER:
        for c in cs:
            res = run_experiment(make_experiment(c, prof, sc, 1.0, 0))
            rows.append({"experiment": e, "profile": prof, "scenario": sc, "controller": c,
                         "gravity": "on",
                         "headline": paper_headline(res.metrics, res.experiment.controller.name),
                         "metrics": res.metrics})
    want = _finite(json.loads(json.dumps({"rows": rows}, default=json_default)))
    assert json.loads(o) == want


# --------------------------------------------------------------------------- a real cluster

class DaskCluster:
    """``dask scheduler`` and ``dask worker`` processes on loopback (no nanny: a killed
    worker stays dead)."""

    def __init__(self, tmp: Path, n_workers: int = 2):
        self.tmp = tmp
        self.file = tmp / "scheduler.json"
        env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
        self.log = open(tmp / "cluster.log", "w")
        self.scheduler = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", "0", "--no-dashboard", "--scheduler-file", str(self.file)],
            stdout=self.log, stderr=subprocess.STDOUT, env=env)
        self._wait(lambda: self.file.is_file() and self.file.stat().st_size > 0, "scheduler")
        self.address = json.loads(self.file.read_text())["address"]
        self.workers = [subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", self.address, "--nthreads", "1",
             "--no-nanny", "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}"],
            stdout=self.log, stderr=subprocess.STDOUT, env=env) for i in range(n_workers)]
        self._wait(lambda: self.n_workers() == n_workers, "workers")

    def _wait(self, ok, what, timeout=120):
        t0 = time.monotonic()
        while not ok():
            if time.monotonic() - t0 > timeout:
                self.close()
                raise AssertionError(f"dask {what} did not start: "
                                     + (self.tmp / "cluster.log").read_text()[-2000:])
            time.sleep(0.2)

    def info(self) -> dict:
        from distributed import Client
        with Client(self.address, timeout="10s") as c:
            return c.scheduler_info(n_workers=-1)["workers"]

    def n_workers(self) -> int:
        try:
            return len(self.info())
        except OSError:
            return 0

    def close(self):
        for p in [*self.workers, self.scheduler]:
            if p.poll() is None:
                p.terminate()
        for p in [*self.workers, self.scheduler]:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.log.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two workers shared by the tests that kill nothing."""
    c = DaskCluster(tmp_path_factory.mktemp("dask"))
    yield c
    c.close()


@pytest.mark.slow
def test_cluster_rows_equal_direct_runs_bit_for_bit(cluster, tmp_path):
    p = _spec(tmp_path, SPEC8.replace('scenario = ["free", "contact"]',
                                      'scenario = ["free", "contact"]\n'
                                      'netem = "delay 2ms 1ms loss 1% duplicate 1%"'))
    r = subprocess.run([*TN, "sweep", str(p), "--scheduler", cluster.address, "--batch", "1",
                        "--out", str(tmp_path / "o"), "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert (d["experiments"], d["ran"], d["failed"], d["workers"]) == (8, 8, 0, 2)
    rows = sw.read_table(tmp_path / "o" / "results.parquet")
    assert len(rows) == 8
    assert {r["worker"] for r in rows} <= set(cluster.info())
    _assert_rows_equal_direct(rows)


@pytest.mark.slow
def test_cluster_failing_experiment_is_reported_in_its_row(cluster, tmp_path):
    p = _spec(tmp_path, 'duration = [1, 1e9]\ncontroller = ["proposed", "wave"]\n')
    r = subprocess.run([*TN, "sweep", str(p), "--scheduler", cluster.address,
                        "--out", str(tmp_path / "o"), "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["failed"] == 2
    rows = sw.read_table(tmp_path / "o" / "results.parquet")
    assert [row["duration_s"] for row in rows if row["error"]] == [1e9, 1e9]
    assert all(row["error"].startswith("InputError: --duration") for row in rows if row["error"])
    assert all(row["worker"] in cluster.info() for row in rows)
    _assert_rows_equal_direct([row for row in rows if not row["error"]])


@pytest.mark.slow
def test_a_stopped_sweep_restarted_skips_its_rows(cluster, tmp_path):
    p = _spec(tmp_path, SPEC8.replace("duration = 1.5", "duration = 40"))
    out = tmp_path / "o"
    args = [*TN, "sweep", str(p), "--scheduler", cluster.address, "--batch", "1", "--out",
            str(out), "--json", "--no-progress"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 300 and proc.poll() is None:
        if (out / "parts").is_dir() and len(list((out / "parts").glob("*.parquet"))) >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=120)
    have = len(list((out / "parts").glob("*.parquet")))
    assert 2 <= have < 8
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["skipped"] == have and d["ran"] == 8 - have
    rows = sw.read_table(out / "results.parquet")
    assert len({row["exp_id"] for row in rows}) == len(rows) == 8


@pytest.mark.slow
def test_sigkill_a_worker_mid_sweep_every_row_once(cluster, tmp_path):
    # last in the module: it kills one of the shared cluster's workers
    # 8 experiments of ~0.3-0.5 s each on 2 workers: a kill after the first row lands
    # while the other worker holds a task
    p = _spec(tmp_path, SPEC8.replace("duration = 1.5", "duration = 60")
              .replace('["proposed", "wave-tdpa"]', '["proposed", "proposed,observer=paper"]'))
    out = tmp_path / "o"
    proc = subprocess.Popen([*TN, "sweep", str(p), "--scheduler", cluster.address, "--batch", "1",
                             "--out", str(out), "--json", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    parts = []
    while not parts and time.monotonic() - t0 < 300 and proc.poll() is None:
        parts = list((out / "parts").glob("*.parquet")) if (out / "parts").is_dir() else []
        time.sleep(0.02)
    victim = cluster.workers[0]
    victim.send_signal(signal.SIGKILL)
    n_at_kill = len(list((out / "parts").glob("*.parquet")))
    o, e = proc.communicate(timeout=600)
    assert victim.wait(10) == -signal.SIGKILL
    assert proc.returncode == 0, e
    assert 1 <= n_at_kill < 8, "the kill came after the sweep ended"
    d = json.loads(o)
    assert (d["experiments"], d["ran"], d["failed"]) == (8, 8, 0)
    rows = sw.read_table(out / "results.parquet")
    assert sorted(r["exp_id"] for r in rows) == sorted(q.exp_id for q in sw.expand(sw.load_spec(p)))
    assert len({r["exp_id"] for r in rows}) == 8 and all(r["error"] is None for r in rows)
    # every part file holds rows the merged table has, and no experiment is in two parts
    ids = [r["exp_id"] for f in (out / "parts").glob("*.parquet") for r in sw.read_table(f)]
    assert sorted(ids) == sorted(r["exp_id"] for r in rows)
    survivor = cluster.workers[1]
    assert survivor.poll() is None
    _assert_rows_equal_direct(rows[:2])


TUNE_PROBE = r"""
import json, resource, sys
from teleop_net import sweep as sw
from teleop_net.sim import make_experiment, run_experiment

def faults_of_second_run():
    run_experiment(make_experiment("proposed", "slow_varying", "free", 10.0, 0))
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    run_experiment(make_experiment("proposed", "slow_varying", "free", 10.0, 0))
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0

before = faults_of_second_run()
tuned = sw.tune_malloc()
after = faults_of_second_run()
print(json.dumps({"before": before, "tuned": tuned, "after": after}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
def test_tuned_worker_reuses_its_memory_instead_of_faulting_it_in_again():
    """A dask worker's environment (MALLOC_TRIM_THRESHOLD_=65536, from the nanny) makes
    every recording a fresh mmap: the same 10 s experiment run twice faults its arrays in
    again (thousands of page faults). After :func:`teleop_net.sweep.tune_malloc` (what the
    worker plugin calls) the second run reuses the first one's memory."""
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    r = subprocess.run([sys.executable, "-c", TUNE_PROBE], capture_output=True, text=True,
                       timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["tuned"] is True
    assert got["before"] > 2500, got   # 10 s of two recordings: ~3800 pages here
    assert got["after"] < got["before"] / 5, got


@pytest.mark.parametrize("n, b", [(64, 8), (256, 32), (10, 3), (5, 8), (1, 1), (33, 4)])
def test_batches_hold_every_experiment_once_and_mix_the_grids_runs(n, b):
    todo = list(range(n))
    batches = sw.interleaved_batches(todo, b)
    assert sorted(x for bt in batches for x in bt) == todo
    assert len(batches) == -(-n // b) and all(0 < len(bt) <= b for bt in batches)
    # a grid whose costly half comes in one run (e.g. contact after free): every batch
    # gets its share of it, where cutting runs gave some batches all of it
    costly = [x >= n // 2 for x in todo]
    shares = [sum(costly[x] for x in bt) / len(bt) for bt in batches]
    if n >= 2 * b:
        assert max(shares) - min(shares) <= 2 / min(len(bt) for bt in batches)
