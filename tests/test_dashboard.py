"""Dashboard: snapshots built from the telemetry the node and the link really produce,
rendered into a capture console (style item 13; rich ``tests/test_live.py``)."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import threading
import time
import types
import uuid
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from rich.style import Style

from teleop_net.net import codec

from teleop_net.runtime import link, node
from teleop_net.observe import dashboard as dash
from teleop_net.kernels import delayline as dlk
from teleop_net.kernels.layout import (
    N_CS, R_A, R_E, R_G_CHAN, R_G_SIDE, R_NVIOL, R_P_CHAN, R_P_CHAN_STAR, R_P_SIDE, R_P_SIDE_STAR, R_RXAGE, R_T, REC_WIDTH,
)
from teleop_net.model.profiles import load_profile, profile_arrays
from teleop_net.net.keys import Keys

NOW = 100.0   # monotonic "now" of the synthetic snapshots [s]


# ---- telemetry as node._telemetry / link._telemetry make it ----------------------------------

def side_rec(n=3000, p_chan=-0.0123, g_chan=0.0, g_side=0.0, e=(0.01, -0.02, 0.0), A=0.05):
    """A recording whose last rows carry the given values (the 1 s window of telemetry)."""
    rec = np.zeros((n, REC_WIDTH))
    rec[:, R_T] = np.arange(n) * 1e-3
    rec[:, R_P_CHAN] = np.linspace(0.02, p_chan, n)
    rec[:, R_P_CHAN_STAR] = np.abs(rec[:, R_P_CHAN])
    rec[:, R_P_SIDE] = 0.5
    rec[:, R_P_SIDE_STAR] = 0.5
    rec[:, R_E:R_E + 3] = e
    rec[:, R_A] = A
    rec[n - 300:, R_G_CHAN] = g_chan
    rec[n - 300:, R_G_SIDE] = g_side
    rec[:, R_RXAGE] = 0.2
    return rec


def side_telemetry(role, rec, k=None, safe=False, reason="", alive=None, misses=0):
    k = len(rec) - 1 if k is None else k
    loop = types.SimpleNamespace(lateness_ns=np.full(len(rec), 12_000.0), k=k + 1, misses=misses)
    live = node.Liveness(alive=alive or {"master": True, "slave": True, "link": True})
    peer = "slave" if role == "master" else "master"
    d = node._telemetry(role, k, k * 1e-3, rec, np.zeros(N_CS), loop, {}, live, peer, safe, reason)
    return codec.decode_telemetry(codec.encode_telemetry(d))     # as the dashboard gets it


def link_dirs(lost=0):
    t_prof, T1, T2 = profile_arrays(load_profile("constant_200ms"))
    nm = dlk.make_netem_params()
    dirs = [link.Direction(name, i, t_prof, T, nm.copy(), 0, 64, 8)
            for i, (name, T) in enumerate(zip(link.DIRS, (T1, T2)))]
    dirs[0].dl.counters[dlk.DL_NAMES.index("sent")] = 1000
    dirs[0].dl.counters[dlk.DL_NAMES.index("delivered")] = 1000 - lost
    dirs[0].dl.counters[dlk.DL_NAMES.index("lost")] = lost
    return dirs


def link_telemetry(now, dirs):
    return codec.decode_telemetry(codec.encode_telemetry(link._telemetry(now, dirs)))


def make_snapshot(master=None, slave=None, lost=7, alive=("master", "slave", "link")):
    """A snapshot fed 1 s of 50 Hz side telemetry and 20 Hz link telemetry, ending at NOW."""
    snap = dash.Snapshot(base="teleop/test", duration_s=20.0, started_at=NOW - 5)
    rec_m = side_rec() if master is None else master
    rec_s = side_rec() if slave is None else slave
    for k in range(len(rec_m) - 1000, len(rec_m), 20):
        t_rx = NOW - (len(rec_m) - 1 - k) * 1e-3
        snap.update("master", side_telemetry("master", rec_m, k), now=t_rx)
        snap.update("slave", side_telemetry("slave", rec_s, k), now=t_rx)
    dirs = link_dirs(lost)
    for i in range(20):
        snap.update("link", link_telemetry(2.0 + 0.05 * i, dirs), now=NOW - 1 + 0.05 * i)
    for r in alive:
        snap.set_alive(r, True, now=NOW - 5)
    return snap


def render(renderable, width=140, height=45):
    c = Console(record=True, width=width, height=height, color_system="truecolor",
                file=io.StringIO(), legacy_windows=False)
    c.print(renderable)
    return Captured(c)


class Captured:
    """What a capture console recorded: ``export_text()`` and the styled segments."""

    def __init__(self, console):
        self.segments = list(console._record_buffer)
        self.styled = console.export_text(styles=True, clear=False)
        self.text = console.export_text(clear=True)

    def export_text(self):
        return self.text


def styles_of(cap, needle):
    """Styles of the recorded segments whose text contains ``needle``."""
    return [seg.style for seg in cap.segments if needle in seg.text and seg.style]


def has_style(styles, style: str) -> bool:
    want = Style.parse(style)
    return any(s.color == want.color and s.bgcolor == want.bgcolor and s.bold == want.bold
               for s in styles)


# ---- panels -------------------------------------------------------------------------------------

def test_side_panel_shows_observed_powers_with_sign_colours():
    snap = make_snapshot()
    c = render(dash.render_side(snap, "slave", now=NOW, spark_width=30), width=80)
    text = c.export_text()
    for label in ("P_cs", "P_cs*", "P_s", "P_s*", "E_cs", "E_s", "G_cs", "G_s", "e0", "A="):
        assert label in text
    d = snap.latest["slave"]
    p = dash.fmt(d["P_chan"])
    assert p.startswith("-0.012") and p in text           # P_cs printed with its value
    assert has_style(styles_of(c, p), dash.NEG_STYLE)      # negative: red
    p_star = dash.fmt(d["P_chan_star"])
    assert has_style(styles_of(c, p_star), dash.POS_STYLE)  # positive: green
    assert any(ch in text for ch in dash.SPARK)             # sparklines from the history


def test_master_panel_uses_master_names():
    text = render(dash.render_side(make_snapshot(), "master", now=NOW), width=90).export_text()
    assert "P_cm" in text and "P_m*" in text and "G_cm" in text and "P_cs" not in text


def test_active_controller_is_highlighted():
    snap = make_snapshot(slave=side_rec(g_chan=0.4))
    d = snap.latest["slave"]
    assert d["act_chan_1s"] > 0 and d["G_chan"] == 0.4
    c = render(dash.render_side(snap, "slave", now=NOW), width=100)
    assert has_style(styles_of(c, "G_cs"), dash.ACTIVE_STYLE)
    assert "ACTIVE" in c.export_text()
    # the side controller is idle: not highlighted
    assert not has_style(styles_of(c, "G_s "), dash.ACTIVE_STYLE)
    assert has_style(styles_of(c, "G_s"), "dim")


def test_idle_controllers_not_highlighted():
    c = render(dash.render_side(make_snapshot(), "slave", now=NOW), width=100)
    assert not any(has_style([s], dash.ACTIVE_STYLE) for s in
                   [seg.style for seg in c.segments if seg.style])
    assert "ACTIVE" not in c.export_text()


def test_envelope_violation_is_red():
    rec = side_rec(e=(0.01, -0.08, 0.0), A=0.05)
    rec[-100:, R_NVIOL] = 1
    snap = make_snapshot(slave=rec)
    c = render(dash.render_side(snap, "slave", now=NOW), width=100)
    assert "-1.60 A" in c.export_text()
    assert has_style(styles_of(c, "-1.60 A"), "bold red")
    d = snap.latest["slave"]
    assert d["viol_1s"] > 0
    assert has_style(styles_of(c, f"viol 1s {d['viol_1s']}"), "bold red")


def test_lost_peer_shows_gone_and_safe_state():
    rec = side_rec()
    snap = make_snapshot()
    # the master's token vanished; the slave went to the safe state because of it
    snap.set_alive("master", False, now=NOW - 2)
    snap.update("slave", side_telemetry("slave", rec, safe=True, reason="master gone",
                                        alive={"slave": True, "link": True}), now=NOW)
    c = render(dash.make_layout(snap, 140, 45, now=NOW))
    text = c.export_text()
    assert "SAFE STATE: master gone" in text
    assert has_style(styles_of(c, "SAFE STATE"), dash.SAFE_STYLE)
    assert "master gone 2.0 s" in text and "MASTER GONE" in text
    assert has_style(styles_of(c, "MASTER GONE"), dash.GONE_STYLE)
    assert "sees: master gone" in text
    assert has_style(styles_of(c, "master gone"), dash.GONE_STYLE)
    assert snap.state("master", NOW) == "gone"


def test_silent_role_is_stale():
    snap = make_snapshot()
    later = NOW + 0.8
    assert snap.state("master", later) == "stale" and snap.state("link", later) == "stale"
    assert snap.state("slave", NOW + 0.1) == "live"
    c = render(dash.render_side(snap, "master", now=later))
    assert "stale (0.8 s silent)" in c.export_text()
    assert has_style(styles_of(c, "stale"), dash.STALE_STYLE)
    assert dash.Snapshot().state("slave", NOW) == "waiting"


def test_link_panel_counters_and_delays():
    snap = make_snapshot(lost=7)
    c = render(dash.render_link(snap, now=NOW, spark_width=30), width=120)
    text = c.export_text()
    assert "T1 m2s 200.0 ms" in text and "T2 s2m 200.0 ms" in text
    for name in dash.LINK_COUNTERS:
        assert name in text
    row = next(line for line in text.splitlines() if "m2s  " in line and "1000" in line)
    assert row.split()[1:5] == ["m2s", "1000", "993", "7"]
    assert has_style(styles_of(c, "7"), "red")
    assert "err p99" in text


def test_sparkline():
    s = dash.sparkline(np.arange(8.0), 8)
    assert s.plain == dash.SPARK
    s = dash.sparkline(np.linspace(-1, 1, 1000), 10)
    assert len(s.plain) == 10 and s.plain[0] == "▁" and s.plain[-1] == "█"
    assert s.spans[0].style == dash.NEG_STYLE and s.spans[-1].style == dash.POS_STYLE
    assert dash.sparkline([], 10).plain == "" and dash.sparkline([np.nan], 5).plain == ""
    assert dash.sparkline([1.0, 1.0], 5).plain == "▁▁"


def test_history_is_bounded():
    snap = dash.Snapshot()
    rec = side_rec()
    d = side_telemetry("slave", rec)
    for i in range(2000):
        snap.update("slave", d, now=i * 0.02)
    n = int(dash.HISTORY_S * dash.RATE_HZ["slave"])
    assert len(snap.series("slave", "P_chan")) == n
    assert len(snap.series("slave", "e1")) == n and snap.series("slave", "e1")[-1] == -0.02


def test_hostile_fields_do_not_break_rendering():
    snap = dash.Snapshot()
    snap.update("slave", {"v": 1, "role": "slave", "t": 1.0, "P_chan": "x", "e": [1.0],
                          "A": -1, "safe": True}, now=NOW)
    snap.update("link", {"v": 1, "role": "link", "t": 1.0, "T_m2s": [1.0]}, now=NOW)
    assert not snap.update("router", {"role": "router", "t": 0.0}, now=NOW)
    assert snap.bad_packets == 1
    for w, h in ((140, 45), (80, 30), (60, 15)):
        render(dash.make_layout(snap, w, h, now=NOW), w, h)


# ---- layout by terminal size ----------------------------------------------------------------

def test_wide_layout_shows_three_panels():
    snap = make_snapshot()
    c = render(dash.make_layout(snap, 140, 45, now=NOW), 140, 45)
    text = c.export_text()
    lines = text.splitlines()
    assert len(lines) == 45
    assert "master" in lines[3] and "slave" in lines[3]    # side by side under the header
    assert "P_cm" in text and "P_cs" in text and "T1 m2s" in text and "t=" in text
    assert any(ch in text for ch in dash.SPARK[1:])


def test_narrow_layout_stacks_without_sparklines():
    snap = make_snapshot()
    c = render(dash.make_layout(snap, 80, 50, now=NOW), 80, 50)
    text = c.export_text()
    assert all(len(line) <= 80 for line in text.splitlines())
    assert "P_cm" in text and "P_cs" in text and "T1 m2s" in text
    assert text.index("P_cm") < text.index("P_cs") < text.index("T1 m2s")   # stacked
    assert not any(ch in text for ch in dash.SPARK[1:])      # no sparklines


def test_small_terminal_compact_view():
    snap = make_snapshot(slave=side_rec(g_chan=0.4))
    snap.update("slave", side_telemetry("slave", side_rec(), safe=True, reason="link gone"), now=NOW)
    c = render(dash.make_layout(snap, 60, 15, now=NOW), 60, 15)
    text = c.export_text()
    lines = text.splitlines()
    assert len(lines) == 15 and all(len(line) <= 60 for line in lines)
    assert "compact" in text
    for role in ("master", "slave", "link"):
        assert any(line.split()[:1] == [role] for line in lines)
    assert "SAFE STATE slave: link gone" in text
    assert has_style(styles_of(c, "SAFE"), dash.SAFE_STYLE)


def test_header_progress_and_states():
    snap = make_snapshot()
    snap.set_alive("link", False, now=NOW)
    c = render(dash.render_header(snap, now=NOW), width=140)
    text = c.export_text()
    assert "teleop/test" in text and "t=2.98 s/20 s" in text
    assert has_style(styles_of(c, "link"), dash.GONE_STYLE)


# ---- plumbing with a stand-in session --------------------------------------------------------

class FakeRing:
    """A ring subscriber: samples put by the test wait until the dashboard drains them."""

    def __init__(self):
        self.items, self.lock = [], threading.Lock()

    def put(self, data, key):
        with self.lock:
            self.items.append((key, data, None, None))

    def drain(self, max_n):
        with self.lock:
            out, self.items = self.items[:max_n], self.items[max_n:]
        return out


class FakeSession:
    def __init__(self):
        self.subs, self.live = {}, {}

    def sample_subscriber(self, key, capacity):
        self.subs[key] = FakeRing()
        return self.subs[key]

    def watch_liveliness(self, key, fn, history=True):
        self.live[key] = fn


def test_run_dashboard_until_feeds_snapshot_and_stops():
    sess, keys = FakeSession(), Keys("teleop", "t1")
    rec = side_rec()
    console = Console(file=io.StringIO(), width=120, height=40, force_terminal=True,
                      color_system="truecolor")
    done = threading.Event()

    def feeder():
        while keys.telemetry_all not in sess.subs:
            time.sleep(0.005)
        on_tel, on_alive = sess.subs[keys.telemetry_all].put, sess.live[keys.alive_all]
        on_alive(keys.alive("slave"), True)
        on_alive(keys.alive("master"), True)
        on_alive(keys.alive("master"), False)
        on_alive(keys.alive("dash"), True)                      # not a role shown: ignored
        on_tel(codec.encode_telemetry(side_telemetry("slave", rec)), keys.telemetry("slave"))
        on_tel(codec.encode_telemetry(link._telemetry(1.0, link_dirs())), keys.telemetry("link"))
        on_tel(b"\x00garbage", keys.telemetry("slave"))          # undecodable
        on_tel(codec.encode_telemetry(side_telemetry("slave", rec)), keys.telemetry("master"))
        time.sleep(0.3)                                          # a few refreshes
        done.set()

    th = threading.Thread(target=feeder)
    th.start()
    snap = dash.run_dashboard_until(sess, keys, done.is_set, duration_s=3.0, refresh_hz=20,
                                    console=console)
    th.join()
    assert snap.n_msgs == {"slave": 1, "link": 1}
    assert snap.bad_packets == 2 and snap.bad_reasons == {"trailing": 1, "role": 1}
    assert snap.alive == {"slave": True, "master": False}
    assert snap.duration_s == 3.0 and snap.base == "teleop/t1"
    out = console.file.getvalue()
    assert "P_cs" in out and "\x1b[?1049h" in out               # drew on the alternate screen


# ---- the real thing in a terminal -------------------------------------------------------------

@pytest.mark.slow
def test_run_shows_live_dashboard_in_tmux(tmp_path):
    if shutil.which("tmux") is None:
        pytest.skip("tmux is not installed (apt-get install tmux)")
    exe = Path(sys.executable).parent / "teleop-net"
    if not exe.exists():
        pytest.skip(f"{exe} not installed")
    name = f"tn-dash-{uuid.uuid4().hex[:8]}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("TMUX")}
    cmd = f"cd {tmp_path} && {exe} run --duration 6 --profile constant_200ms --no-fifo; " \
          "echo RUN-EXITED-$?; sleep 60"

    def capture():
        return subprocess.run(["tmux", "capture-pane", "-p", "-t", name], env=env,
                              capture_output=True, text=True).stdout

    subprocess.run(["tmux", "new-session", "-d", "-s", name, "-x", "140", "-y", "45", cmd],
                   env=env, check=True)
    try:
        seen_t = set()
        panels = False
        final = ""
        deadline = time.monotonic() + 180     # first run on a machine compiles the kernels
        while time.monotonic() < deadline:
            screen = capture()
            if "RUN-EXITED-" in screen:
                final = screen
                break
            if all(s in screen for s in ("P_cm", "P_cs", "T1 m2s", "link")):
                panels = True
                for line in screen.splitlines():
                    if "teleop-net" in line and "t=" in line:
                        seen_t.add(line.split("t=", 1)[1].split()[0])
            time.sleep(0.5)
        assert panels, "the dashboard never showed the master/slave/link panels"
        assert len(seen_t) >= 3, f"the run time did not advance on screen: {seen_t}"
        assert final, "the run did not end"
        # the summary table; exit 0, or 3 when the run completed but a loaded machine made
        # it not faithful (the fidelity verdict, tests/test_fidelity.py)
        assert ("RUN-EXITED-0" in final or "RUN-EXITED-3" in final) and "teleop-net run" in final
    finally:
        subprocess.run(["tmux", "kill-session", "-t", name], env=env, capture_output=True)
