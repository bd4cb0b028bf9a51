"""MCAP export (issue 16 item 3): read the file back with the mcap reader and compare every
value with the ``.npy`` recording, bit for bit; the time base; bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader

from teleop_net.cli import main
from teleop_net.kernels.layout import REC_COLUMNS
from teleop_net.observe.recording import LINK_LOG_DTYPE
from teleop_net.observe import mcap_export as mx
from teleop_net.observe.recording import read_run, write_run
from teleop_net.sim import make_experiment, run_experiment

from proc_helpers import run_cli

NONFINITE = {"NaN": np.nan, "Infinity": np.inf, "-Infinity": -np.inf}


def read_mcap(path):
    """{topic: [(log_time, publish_time, sequence, decoded dict)]}, schemas, channels,
    metadata, and every message's log time in file order."""
    out, file_order = {}, []
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        for _schema, ch, m in r.iter_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append((m.log_time, m.publish_time, m.sequence,
                                                 json.loads(m.data)))
            file_order.append(m.log_time)
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    return out, summary, meta, file_order


def as_float64(values) -> np.ndarray:
    return np.array([NONFINITE[v] if isinstance(v, str) else v for v in values], dtype=np.float64)


def assert_bit_equal(got: np.ndarray, want: np.ndarray, what: str) -> None:
    want = np.ascontiguousarray(want, dtype=np.float64)
    assert got.shape == want.shape, what
    bad = np.flatnonzero(got.view(np.int64) != want.view(np.int64))
    assert bad.size == 0, f"{what}: {bad.size} values differ, first at row {bad[:1]}"


def check_sides(msgs, run, dt=1e-3):
    """Every column of master.npy, slave.npy and delays.npy against the messages."""
    for role in ("master", "slave"):
        rec = run[role]
        seen = set()
        for group, _title, cols in mx.GROUPS:
            rows = msgs[f"/{role}/{group}"]
            assert len(rows) == len(rec)
            assert list(rows[0][3]) == ["t", *cols]
            for name in ("t", *cols):
                assert_bit_equal(as_float64([m[3][name] for m in rows]), rec[name],
                                 f"/{role}/{group}.{name}")
                seen.add(name)
            tick = np.rint(rec["t"] / dt).astype(np.int64)
            assert [m[0] for m in rows] == (tick * int(round(dt * 1e9))).tolist()
            assert [m[2] for m in rows] == tick.tolist()
        assert seen == set(REC_COLUMNS), f"{role}: columns not in any channel"
    d = run["delays"]
    rows = msgs["/delays"]
    for name in ("t", "T1", "T2"):
        assert_bit_equal(as_float64([m[3][name] for m in rows]), d[name], f"/delays.{name}")


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    # sharp delays with contact: NaN (remote values before the first sample), -0.0 (rr),
    # saturation and passivity-controller activity all appear in the recording
    exp = make_experiment("proposed", "sharp_varying", "contact", 2.5, 0)
    res = run_experiment(exp)
    d = tmp_path_factory.mktemp("mcap") / "sim"
    write_run(d, "sim", {"controller": exp.controller.describe(), "dt_s": exp.dt}, res.metrics,
              {"master": res.rec_m, "slave": res.rec_s}, res.delays, exp.dt)
    return d


@pytest.fixture(scope="module")
def sim_mcap(sim_dir):
    summary = mx.export_run(sim_dir)
    return summary, read_mcap(summary["path"])


def test_every_value_of_a_sim_folder_reads_back_bit_exact(sim_dir, sim_mcap):
    summary, (msgs, _s, _m, _o) = sim_mcap
    run = read_run(sim_dir)
    assert not np.all(np.isfinite(run["slave"]["qr0"])), "fixture lost its NaNs"
    assert np.any(np.signbit(run["master"]["rr0"]) & (run["master"]["rr0"] == 0)), "no -0.0"
    check_sides(msgs, run)
    assert summary["path"] == str(sim_dir / "recording.mcap")
    assert summary["messages"] == sum(len(v) for v in msgs.values())
    assert summary["channels"] == {k: len(v) for k, v in msgs.items()}
    assert set(msgs) == {f"/{r}/{g}" for r in ("master", "slave") for g, _, _ in mx.GROUPS} | {"/delays"}


def test_sim_publish_time_is_log_time_and_file_is_in_log_time_order(sim_mcap):
    _summary, (msgs, summary, _m, order) = sim_mcap
    for rows in msgs.values():
        assert all(m[0] == m[1] for m in rows)
    assert order == sorted(order)
    assert len(summary.chunk_indexes) > 1 and all(
        c.compression == "zstd" for c in summary.chunk_indexes)
    assert all(len(c.message_index_offsets) > 0 for c in summary.chunk_indexes)


def test_schemas_are_jsonschema_foxglove_reads(sim_mcap):
    """One schema per group, JSON Schema objects whose fields each have one plain type
    (Foxglove's JSON-schema reader takes nothing else) and name the message's keys."""
    _summary, (msgs, summary, _m, _o) = sim_mcap
    for ch in summary.channels.values():
        assert ch.message_encoding == "json"
        sch = summary.schemas[ch.schema_id]
        assert sch.encoding == "jsonschema"
        js = json.loads(sch.data)
        assert js["type"] == "object"
        assert all(p["type"] in ("number", "integer") for p in js["properties"].values())
        keys = list(msgs[ch.topic][0][3])
        assert list(js["properties"]) == keys == js["required"]
    assert len(summary.schemas) == len(mx.GROUPS) + 1   # master and slave share theirs


def test_metadata_carries_the_folder_json(sim_dir, sim_mcap):
    _summary, (_msgs, _s, meta, _o) = sim_mcap
    md = meta["teleop_net"]
    for name in ("meta", "config", "metrics"):
        assert md[name] == (sim_dir / f"{name}.json").read_text()
    assert float(md["dt_s"]) == 1e-3 and "log_time" in md["time_base"]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), max_size=50))
def test_format_floats_round_trips_any_double(xs):
    v = np.array(xs + [0.0, -0.0, 5e-324, -1.7976931348623157e308, np.nan, np.inf, -np.inf],
                 dtype=np.float64)
    txt = mx.format_floats(v)
    back = as_float64([json.loads(t) for t in txt])
    # NaN keeps no payload in JSON; every other value bit for bit
    fin = ~np.isnan(v)
    assert_bit_equal(back[fin], v[fin], "format_floats")
    assert np.isnan(back[~fin]).all()
    assert all(t in (b'"NaN"', b'"Infinity"', b'"-Infinity"') for t in txt[~np.isfinite(v)])
    assert txt[len(xs) + 1] == b"-0.0"


def test_sim_mcap_in_memory_equals_the_converted_folder(tmp_path):
    """``sim --mcap PATH`` (no folder) writes what ``report --mcap`` makes of ``sim --out``."""
    args = ["sim", "--controller", "wave-tdpa", "--duration", "1.2", "--profile", "sharp_varying"]
    assert main(args + ["--mcap", str(tmp_path / "direct.mcap")]) == 0
    assert main(args + ["--out", str(tmp_path / "folder")]) == 0
    assert main(["report", "--mcap", str(tmp_path / "folder"), "-o", str(tmp_path / "conv.mcap")]) == 0
    a, sa, ma, _ = read_mcap(tmp_path / "direct.mcap")
    b, sb, mb, _ = read_mcap(tmp_path / "conv.mcap")
    assert a == b and ma == mb
    assert len(a["/slave/joints"]) == 1200
    check_sides(b, read_run(tmp_path / "folder"))


def test_sim_mcap_json_reports_the_file(tmp_path, capsys):
    assert main(["sim", "--duration", "0.5", "--out", str(tmp_path / "s"), "--mcap", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    m = out["mcap"]
    assert m["path"] == str(tmp_path / "s" / "recording.mcap")
    assert m["messages"] == 13 * 500 and m["channels"]["/delays"] == 500
    assert m["bytes"] == (tmp_path / "s" / "recording.mcap").stat().st_size
    assert m["t_end_s"] == pytest.approx(0.499) and m["compression"] == "zstd"


# ---- a run folder --------------------------------------------------------------------------------

def _synthetic_run(tmp_path, sim_dir):
    """A ``run`` folder made by the recording code (write_run) from the sim, with what the
    runtime adds: a gap (a lost chunk), per-tick lateness and a link log (lost packets:
    NaN due/sent; a restarted link's rows out of arrival order)."""
    src = read_run(sim_dir)
    d = tmp_path / "run"
    keep = np.r_[0:700, 900:len(src["slave"])]          # ticks 700..899 lost on the slave
    from teleop_net.observe.recording import as_plain
    write_run(d, "run", {"controller": "proposed", "run_id": "x"}, {"ticks": 1},
              {"master": as_plain(src["master"]), "slave": as_plain(src["slave"][keep])},
              np.stack([src["delays"]["T1"], src["delays"]["T2"]], 1), 1e-3)
    rng = np.random.default_rng(3)
    n = len(src["master"])
    np.save(d / "master.lateness_ns.npy", rng.integers(0, 400_000, n).astype(np.int64))
    np.save(d / "slave.lateness_ns.npy", rng.integers(0, 2_000_000, n - 100).astype(np.int64))
    link = np.zeros(600, dtype=LINK_LOG_DTYPE)
    link["dir"] = np.arange(600) % 2
    link["seq"] = np.arange(600) // 2
    link["t_arrival"] = np.arange(600) * 0.004 + rng.uniform(0, 1e-4, 600)
    link["t_arrival"][400:410] -= 0.05                   # a new link generation's first rows
    link["t_due"] = link["t_arrival"] + 0.2
    link["t_sent"] = link["t_due"] + rng.uniform(0, 1e-4, 600)
    link["flags"] = rng.integers(0, 4, 600)
    link["t_due"][::17] = np.nan
    link["t_sent"][::17] = np.nan
    np.save(d / "link.npy", link)
    return d, link


def test_run_folder_link_log_lateness_and_gaps(tmp_path, sim_dir):
    d, link = _synthetic_run(tmp_path, sim_dir)
    assert main(["report", "--mcap", str(d)]) == 0
    msgs, _summary, meta, _order = read_mcap(d / "recording.mcap")
    run = read_run(d)
    check_sides(msgs, run)
    slave = msgs["/slave/joints"]
    assert slave[699][0] == 699_000_000 and slave[700][0] == 900_000_000   # the gap stays
    for role in ("master", "slave"):
        late = np.load(d / f"{role}.lateness_ns.npy")
        rows = msgs[f"/{role}/control"]
        tick = np.rint(run[role]["t"] / 1e-3).astype(np.int64)
        want = np.where(tick < len(late), tick * 1_000_000 + late[np.minimum(tick, len(late) - 1)],
                        tick * 1_000_000)
        assert [m[1] for m in rows] == want.tolist()
    for k, name in enumerate(mx.LINK_DIRS):
        want = link[link["dir"] == k]       # the file is in log-time (arrival) order
        want = want[np.argsort(np.rint(want["t_arrival"] * 1e9), kind="stable")]
        assert not np.array_equal(want, link[link["dir"] == k]), "fixture lost its disorder"
        rows = msgs[f"/link/{name}"]
        assert len(rows) == len(want)
        for f in ("dir", "seq", "flags"):
            got = [m[3][f] for m in rows]
            assert all(isinstance(x, int) for x in got) and got == want[f].tolist()
        for f in ("t_arrival", "t_due", "t_sent"):
            assert_bit_equal(as_float64([m[3][f] for m in rows]), want[f], f"/link/{name}.{f}")
        assert [m[0] for m in rows] == np.rint(want["t_arrival"] * 1e9).astype(np.int64).tolist()
    assert json.loads(meta["teleop_net"]["meta"])["kind"] == "run"


@pytest.mark.slow
async def test_real_run_writes_its_mcap(tmp_path):
    """``teleop-net run --mcap``: a 2 s run on loopback, its MCAP against its folder."""
    rc, out, err = await run_cli(["run", "--no-dash", "--no-fifo", "--duration", "2", "--profile",
                                  "constant_200ms", "--json", "--runs-dir", str(tmp_path),
                                  "--mcap"], tmp_path)
    assert rc in (0, 3), err[-2000:]
    s = json.loads(out.strip().splitlines()[-1])
    d = s["run_dir"]
    assert s["mcap"]["path"] == str(tmp_path / s["run_id"] / "recording.mcap")
    msgs, _summary, _meta, order = read_mcap(s["mcap"]["path"])
    run = read_run(d)
    check_sides(msgs, run)
    assert order == sorted(order)
    link = np.load(f"{d}/link.npy")
    assert len(link) > 0
    assert sum(len(msgs.get(f"/link/{n}", [])) for n in mx.LINK_DIRS) == len(link)
    late = np.load(f"{d}/slave.lateness_ns.npy")
    rows = msgs["/slave/joints"]
    assert [m[1] - m[0] for m in rows[:len(late)]] == late[:len(rows)].tolist()


# ---- bad input -----------------------------------------------------------------------------------

def _one_line_exit_2(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_bad_input_one_line_exit_2(tmp_path, capsys, sim_dir):
    err = _one_line_exit_2(capsys, ["report", "--mcap", str(tmp_path / "nowhere")])
    assert "does not exist" in err
    (tmp_path / "empty").mkdir()
    assert "not a teleop-net run folder" in _one_line_exit_2(
        capsys, ["report", "--mcap", str(tmp_path / "empty")])
    broken = tmp_path / "broken"
    shutil.copytree(sim_dir, broken)
    (broken / "recording.mcap").unlink(missing_ok=True)
    (broken / "slave.npy").unlink()
    assert "slave.npy" in _one_line_exit_2(capsys, ["report", "--mcap", str(broken)])
    assert not (broken / "recording.mcap").exists()
    shutil.copy(sim_dir / "slave.npy", broken / "slave.npy")
    (broken / "link.npy").write_bytes(b"not numpy")
    assert "link.npy" in _one_line_exit_2(capsys, ["report", "--mcap", str(broken)])
    (broken / "link.npy").unlink()
    np.save(broken / "master.lateness_ns.npy", np.zeros(3))
    assert "lateness" in _one_line_exit_2(capsys, ["report", "--mcap", str(broken)])
    assert "is a folder" in _one_line_exit_2(capsys, ["report", "--mcap", str(sim_dir), "-o",
                                                      str(tmp_path)])
    assert "only with --mcap" in _one_line_exit_2(capsys, ["report", str(sim_dir), "-o", "x.mcap"])
    assert "--out DIR" in _one_line_exit_2(capsys, ["sim", "--duration", "0.1", "--mcap"])
    assert not list(tmp_path.rglob("*.tmp"))
