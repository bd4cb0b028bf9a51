"""Live dashboard of a run: master, slave and link telemetry in a terminal (rich).

Structure (style item 13, after rich's ``examples/top_lite_simulator.py`` and
``examples/fullscreen.py``): a :class:`Snapshot` holds the latest telemetry per role, ~10 s
of history and the liveliness seen; pure functions turn a snapshot into panels
(:func:`render_side`, :func:`render_link`, :func:`render_header`, :func:`render_compact`)
and :func:`make_layout` arranges them for the terminal's size; :func:`run_dashboard_until`
feeds a snapshot from zenoh callbacks and shows it with ``Live(get_renderable=...)``.

rich never enters a 1 kHz loop: the dashboard is its own process (``teleop-net dash``) or
the launcher's, and only subscribes to ``P/telemetry/*`` and ``P/alive/*``.

Names follow the seed (Sun, Naghdy, Du 2017): on the master the channel observer is
P_cm (45) and the side observer P_m (49); on the slave P_cs (46) and P_s (50); a star
marks the value after the passivity controller; G_* are the controllers' gains
(47)-(48), (53)-(54); e is the total error (18)-(19) and A the PPC envelope (27).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from rich.console import Group
from rich.layout import Layout
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

ROLES = ("master", "slave", "link")
SIDES = ("master", "slave")
STALE_S = 0.5            # a role silent this long is shown as stale [s]
HISTORY_S = 10.0         # sparkline span [s]
RATE_HZ = {"master": 50.0, "slave": 50.0, "link": 20.0}   # telemetry rates (node, link)
SIDE_HISTORY = ("t", "P_chan", "P_chan_star", "P_side", "P_side_star", "E_chan", "E_side",
                "e0", "e1", "e2", "A", "G_chan", "G_side", "late_p99_us", "rx_age")
LINK_HISTORY = ("t", "T_m2s", "T_s2m")
LINK_COUNTERS = ("sent", "delivered", "lost", "duplicated", "reordered", "corrupted", "overflow")
SPARK = "▁▂▃▄▅▆▇█"

# styles (tests look for these)
POS_STYLE = "green"
NEG_STYLE = "red"
ACTIVE_STYLE = "bold yellow on red"        # a passivity controller acting
SAFE_STYLE = "bold white on red"           # the SAFE STATE banner
GONE_STYLE = "bold red"
STALE_STYLE = "bold yellow"
LIVE_STYLE = "bold green"
WAIT_STYLE = "dim"
STATE_STYLES = {"live": LIVE_STYLE, "stale": STALE_STYLE, "gone": GONE_STYLE, "waiting": WAIT_STYLE}

# layout thresholds
NARROW_COLS = 100        # below: panels stacked, no sparklines
COMPACT_ROWS = 20        # below: one summary table

# observer names per side (paper notation)
_NAMES = {
    "master": {"chan": "P_cm", "side": "P_m", "E_chan": "E_cm", "E_side": "E_m",
               "G_chan": "G_cm", "G_side": "G_m", "peer": "slave"},
    "slave": {"chan": "P_cs", "side": "P_s", "E_chan": "E_cs", "E_side": "E_s",
              "G_chan": "G_cs", "G_side": "G_s", "peer": "master"},
}


# ---- the snapshot ---------------------------------------------------------------------------

def _num(x, default=math.nan) -> float:
    """A telemetry field as float (NaN for missing / wrong-typed: hostile maps decode fine)."""
    if type(x) is bool:
        return float(x)
    if isinstance(x, (int, float)):
        return float(x)
    return default


def _vec(x, n=3) -> list[float]:
    if isinstance(x, list):
        v = [_num(a) for a in x[:n]]
        return v + [math.nan] * (n - len(v))
    return [math.nan] * n


@dataclass
class Snapshot:
    """What the dashboard knows: latest telemetry, short histories, liveliness.

    Written by zenoh callback threads (:meth:`update`, :meth:`set_alive`, :meth:`count_bad`)
    and read by the render thread; both hold :attr:`lock`. Times are ``time.monotonic()``
    seconds unless passed explicitly (``now=``), which keeps the render functions pure.
    """

    base: str = ""                       # key prefix of the run, e.g. teleop/<run-id>
    duration_s: float | None = None      # run duration, for the header's progress
    history_s: float = HISTORY_S
    started_at: float = field(default_factory=time.monotonic)
    latest: dict = field(default_factory=dict)         # role -> last telemetry dict
    received_at: dict = field(default_factory=dict)    # role -> monotonic time of it
    n_msgs: dict = field(default_factory=dict)         # role -> telemetry maps received
    alive: dict = field(default_factory=dict)          # role -> liveliness token present
    alive_since: dict = field(default_factory=dict)    # role -> monotonic time of the change
    hist: dict = field(default_factory=dict)           # role -> name -> deque
    bad_packets: int = 0                               # undecodable / mislabelled maps
    bad_reasons: dict = field(default_factory=dict)
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False, compare=False)

    def __post_init__(self) -> None:
        for role in ROLES:
            names = LINK_HISTORY if role == "link" else SIDE_HISTORY
            n = max(2, int(self.history_s * RATE_HZ[role]))
            self.hist.setdefault(role, {k: deque(maxlen=n) for k in names})

    def update(self, role: str, d: dict, now: float | None = None) -> bool:
        """Take one telemetry map of ``role``; False (and counted bad) for an unknown role."""
        now = time.monotonic() if now is None else now
        if role not in ROLES or not isinstance(d, dict):
            self.count_bad("role")
            return False
        with self.lock:
            self.latest[role] = d
            self.received_at[role] = now
            self.n_msgs[role] = self.n_msgs.get(role, 0) + 1
            h = self.hist[role]
            if role == "link":
                for k in LINK_HISTORY:
                    h[k].append(_num(d.get(k)))
            else:
                e = _vec(d.get("e"))
                for k in SIDE_HISTORY:
                    if k[0] == "e" and len(k) == 2 and k[1].isdigit():
                        h[k].append(e[int(k[1])])
                    else:
                        h[k].append(_num(d.get(k)))
        return True

    def set_alive(self, role: str, alive: bool, now: float | None = None) -> None:
        """Liveliness token of ``role`` appeared (True) or vanished (False)."""
        now = time.monotonic() if now is None else now
        with self.lock:
            if self.alive.get(role) != alive:
                self.alive_since[role] = now
            self.alive[role] = bool(alive)

    def count_bad(self, reason: str) -> None:
        with self.lock:
            self.bad_packets += 1
            self.bad_reasons[reason] = self.bad_reasons.get(reason, 0) + 1

    def state(self, role: str, now: float | None = None) -> str:
        """``waiting`` (nothing yet), ``live``, ``stale`` (silent > STALE_S) or ``gone``
        (liveliness token vanished)."""
        now = time.monotonic() if now is None else now
        if self.alive.get(role) is False:
            return "gone"
        rx = self.received_at.get(role)
        if rx is None:
            return "stale" if self.alive.get(role) and now - self.alive_since.get(role, now) > STALE_S \
                else "waiting"
        return "stale" if now - rx > STALE_S else "live"

    def since(self, role: str, now: float | None = None) -> float | None:
        """Seconds since the role's liveliness last changed (None if never seen)."""
        now = time.monotonic() if now is None else now
        t = self.alive_since.get(role)
        return None if t is None else now - t

    def series(self, role: str, name: str) -> np.ndarray:
        with self.lock:
            return np.array(self.hist[role][name], dtype=float)

    def run_time(self) -> float:
        """The furthest run time [s] any role reported."""
        ts = [_num(d.get("t")) for d in self.latest.values()]
        ts = [t for t in ts if math.isfinite(t)]
        return max(ts) if ts else 0.0


# ---- small pure helpers -----------------------------------------------------------------------

def sign_style(v: float) -> str:
    """Red for negative, green for positive, dim for zero / not a number."""
    if not math.isfinite(v) or v == 0.0:
        return "dim"
    return NEG_STYLE if v < 0 else POS_STYLE


def fmt(v: float, spec: str = "+.4g") -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


def sparkline(values, width: int, *, signed: bool = True) -> Text:
    """Unicode block sparkline of the last values, resampled to ``width`` cells (bucket
    means); with ``signed`` each cell is coloured by the sign of its bucket."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    out = Text()
    if width <= 0 or v.size == 0:
        return out
    if v.size > width:
        cells = np.array([c.mean() for c in np.array_split(v, width)])
    else:
        cells = v
    lo, hi = float(cells.min()), float(cells.max())
    span = hi - lo
    run, run_style = [], None
    for c in cells:
        i = 0 if span <= 0 else int(round((c - lo) / span * (len(SPARK) - 1)))
        style = sign_style(c) if signed else "cyan"
        if style != run_style and run:
            out.append("".join(run), style=run_style)
            run = []
        run_style = style
        run.append(SPARK[i])
    if run:
        out.append("".join(run), style=run_style)
    return out


def _state_text(snap: Snapshot, role: str, now: float) -> Text:
    st = snap.state(role, now)
    s = snap.since(role, now)
    label = st if st != "live" else "alive"
    if st == "stale" and role in snap.received_at:
        label += f" ({now - snap.received_at[role]:.1f} s silent)"
    elif s is not None and st in ("live", "gone"):
        label += f" {s:.1f} s"
    return Text(f"● {role} {label}", style=STATE_STYLES[st])


def _safe_banner(reason: str) -> Panel:
    t = Text(f"SAFE STATE: {reason or 'no reason given'}", style=SAFE_STYLE, justify="center")
    return Panel(t, style=SAFE_STYLE, border_style=SAFE_STYLE, padding=(0, 1))


def _envelope_bar(e: float, A: float, width: int) -> Text:
    """A gauge over [-A, A]: '│' the centre, '•' the error; clipped ends as '◀' / '▶'."""
    width = max(5, width | 1)
    x = e / A
    style = "green" if abs(x) < 0.8 else ("yellow" if abs(x) < 1.0 else "bold red")
    cells = ["─"] * width
    mid = width // 2
    cells[mid] = "│"
    pos = int(round(mid + x * mid))
    if pos < 0:
        cells[0] = "◀"
    elif pos >= width:
        cells[-1] = "▶"
    else:
        cells[pos] = "•"
    out = Text("[", style="dim")
    for i, c in enumerate(cells):
        out.append(c, style=style if c in "•◀▶" else "dim")
    out.append("]", style="dim")
    return out


class _Grid:
    """``Table.grid``'s look at a fraction of its cost (the dashboard redraws 10 times a
    second): cells padded to their column's widest, one line of one Text per row."""

    def __init__(self, justify: tuple[str, ...] = (), styles: tuple[str, ...] = (), pad: int = 1):
        self.justify, self.styles, self.pad = justify, styles, pad
        self.rows: list[list[Text]] = []

    def add_row(self, *cells) -> None:
        row = []
        for i, c in enumerate(cells):
            t = c.copy() if isinstance(c, Text) else Text(str(c))
            if i < len(self.styles) and self.styles[i]:
                t.stylize(self.styles[i], 0, len(t))
            row.append(t)
        self.rows.append(row)

    def render(self) -> Text:
        n = max((len(r) for r in self.rows), default=0)
        widths = [max((r[i].cell_len for r in self.rows if i < len(r)), default=0) for i in range(n)]
        out = Text(no_wrap=True, overflow="ellipsis")
        for k, row in enumerate(self.rows):
            if k:
                out.append("\n")
            for i, cell in enumerate(row):
                gap = widths[i] - cell.cell_len
                right = i < len(self.justify) and self.justify[i] == "right"
                if right and gap:
                    out.append(" " * gap)
                out.append_text(cell)
                if i < len(row) - 1:
                    out.append(" " * ((0 if right else gap) + self.pad))
        return out


# ---- panels -----------------------------------------------------------------------------------

def render_side(snap: Snapshot, role: str, now: float | None = None, *, spark_width: int = 24,
                detail: bool = True) -> Panel:
    """One side's panel: observed powers and energies, passivity controllers, tracking
    errors against the envelope, loop timing, safe state and liveness.

    Parameters
    ----------
    snap : Snapshot
    role : {"master", "slave"}
    now : float, optional
        ``time.monotonic()`` of the render (for stale detection).
    spark_width : int
        Sparkline cells (0: none).
    detail : bool
        False: the brief form (no sparklines, fewer rows) for narrow terminals.
    """
    now = time.monotonic() if now is None else now
    nm = _NAMES[role]
    d = snap.latest.get(role, {})
    st = snap.state(role, now)
    spark = spark_width if detail else 0
    parts: list = []

    head = Text()
    head.append(f"t={fmt(_num(d.get('t')), '.3f')} s", style="bold")
    head.append(f"  tick {int(_num(d.get('tick'), 0))}  ")
    head.append_text(_state_text(snap, role, now))
    parts.append(head)
    if st == "gone":
        parts.append(Text(f"{role.upper()} GONE (liveliness token vanished)", style=GONE_STYLE))
    if d.get("safe") is True:
        parts.append(_safe_banner(str(d.get("safe_reason", ""))))
    if not d:
        parts.append(Text("no telemetry yet", style="dim"))
        return Panel(Group(*parts), title=f"[b]{role}[/]", border_style=_border(snap, role, now))

    # observed powers and energies
    pw = _Grid(justify=("left", "right"), styles=("bold",))
    rows = [(nm["chan"], "P_chan"), (nm["chan"] + "*", "P_chan_star"),
            (nm["side"], "P_side"), (nm["side"] + "*", "P_side_star"),
            (nm["E_chan"], "E_chan"), (nm["E_side"], "E_side")]
    if not detail:
        rows = rows[:4]
    for label, key in rows:
        v = _num(d.get(key))
        cells = [label, Text(fmt(v), style=sign_style(v))]
        if spark:
            cells.append(sparkline(snap.hist[role][key], spark))
        pw.add_row(*cells)
    if not detail:
        e_row = Text()
        for label, key in ((nm["E_chan"], "E_chan"), (nm["E_side"], "E_side")):
            v = _num(d.get(key))
            e_row.append(f"{label} ", style="bold")
            e_row.append(fmt(v), style=sign_style(v))
            e_row.append("  ")
        parts.append(pw.render())
        parts.append(e_row)
    else:
        parts.append(pw.render())

    # passivity controllers: gain now, max |G| and active fraction over the last second
    pc = _Grid()
    for label, g, act, gmax in ((nm["G_chan"], "G_chan", "act_chan_1s", "G_chan_max_1s"),
                                (nm["G_side"], "G_side", "act_side_1s", "G_side_max_1s")):
        a = _num(d.get(act), 0.0)
        gv = _num(d.get(g), 0.0)
        active = a > 0 or (math.isfinite(gv) and gv != 0.0)
        style = ACTIVE_STYLE if active else "dim"
        pc.add_row(Text(label, style=style), Text(f"{fmt(gv, '.3g')}", style=style),
                   Text(f"max 1s {fmt(_num(d.get(gmax)), '.3g')}", style=style),
                   Text(f"active {100 * a:.0f}%" + (" ACTIVE" if active else ""), style=style))
    parts.append(pc.render())

    # tracking error e against the envelope A
    e = _vec(d.get("e"))
    A = _num(d.get("A"))
    viol_1s = int(_num(d.get("viol_1s"), 0))
    tr = _Grid()
    has_env = math.isfinite(A) and A > 0
    for j, ej in enumerate(e):
        x = ej / A if has_env else math.nan
        bad = has_env and abs(x) >= 1.0
        st_e = "bold red" if bad else ""
        cells = [Text(f"e{j}", style="bold"), Text(fmt(ej, "+.4f"), style=st_e),
                 Text(f"{fmt(x, '+.2f')} A" if has_env else "no envelope", style=st_e or "dim")]
        if detail:
            cells.append(_envelope_bar(ej, A, 15) if has_env else Text(""))
        tr.add_row(*cells)
    parts.append(tr.render())
    env = Text()
    env.append(f"A={fmt(A, '.4f')}  ")
    env.append(f"viol 1s {viol_1s}", style="bold red" if viol_1s else "dim")
    env.append(f"  total {int(_num(d.get('viol'), 0))}", style="red" if _num(d.get("viol"), 0) else "dim")
    parts.append(env)

    # loop timing and receive health
    rx_age = _num(d.get("rx_age"))
    misses = int(_num(d.get("misses"), 0))
    lp = Text()
    lp.append(f"late p99 {fmt(_num(d.get('late_p99_us')), '.0f')} us  "
              f"max {fmt(_num(d.get('late_max_us')), '.0f')} us  ")
    lp.append(f"misses {misses}", style="bold red" if misses else "")
    rx_late = int(_num(d.get("rx_late"), 0))
    lp.append(f"  rx late {rx_late}", style="bold red" if rx_late else "dim")
    lp.append(f"  rej {int(_num(d.get('rejected'), 0))}  sat {int(_num(d.get('sat'), 0))}  "
              f"rx age {fmt(1e3 * rx_age, '.0f') if rx_age >= 0 else '-'} ms")
    parts.append(lp)
    if detail and spark:
        ls = Text("lateness p99 ")
        ls.append_text(sparkline(snap.hist[role]["late_p99_us"], spark, signed=False))
        parts.append(ls)

    # peer and link as this side sees them, and as the dashboard sees them
    lv = Text("sees: ")
    for who, key in ((nm["peer"], "peer_alive"), ("link", "link_alive")):
        ok = d.get(key)
        lv.append(f"{who} {'alive' if ok else 'gone'}", style=LIVE_STYLE if ok else GONE_STYLE)
        lv.append("  ")
    parts.append(lv)
    return Panel(Group(*parts), title=f"[b]{role}[/]", border_style=_border(snap, role, now))


def _border(snap: Snapshot, role: str, now: float) -> str:
    st = snap.state(role, now)
    if st == "gone" or snap.latest.get(role, {}).get("safe") is True:
        return "red"
    return {"live": "green", "stale": "yellow"}.get(st, "dim")


def render_link(snap: Snapshot, now: float | None = None, *, spark_width: int = 40) -> Panel:
    """The link's panel: current T1/T2 (m2s / s2m base delay at the link's clock) with
    sparklines, netem counters per direction, delay error p99."""
    now = time.monotonic() if now is None else now
    d = snap.latest.get("link", {})
    parts: list = []
    head = Text()
    head.append(f"t={fmt(_num(d.get('t')), '.3f')} s  ", style="bold")
    head.append_text(_state_text(snap, "link", now))
    parts.append(head)
    if snap.state("link", now) == "gone":
        parts.append(Text("LINK GONE (liveliness token vanished)", style=GONE_STYLE))
    if not d:
        parts.append(Text("no telemetry yet", style="dim"))
        return Panel(Group(*parts), title="[b]link[/]", border_style=_border(snap, "link", now))
    dl = _Grid(justify=("left", "right"), styles=("bold",))
    for label, key in (("T1 m2s", "T_m2s"), ("T2 s2m", "T_s2m")):
        v = _num(d.get(key))
        cells = [label, f"{fmt(1e3 * v, '.1f')} ms"]
        if spark_width:
            cells.append(sparkline(snap.hist["link"][key], spark_width, signed=False))
        dl.add_row(*cells)
    parts.append(dl.render())
    ct = _Grid(justify=("left",) + ("right",) * (len(LINK_COUNTERS) + 1), pad=2)
    ct.add_row(*(Text(h, style="bold") for h in
                 ["dir"] + [c[:5] if spark_width == 0 else c for c in LINK_COUNTERS] + ["err p99"]))
    for dname in ("m2s", "s2m"):
        cells = [dname]
        for c in LINK_COUNTERS:
            v = int(_num(d.get(f"{dname}_{c}"), 0))
            bad = c in ("lost", "corrupted", "overflow") and v > 0
            cells.append(Text(str(v), style="red" if bad else ""))
        cells.append(f"{fmt(_num(d.get(f'{dname}_err_p99_us')), '.0f')} us")
        ct.add_row(*cells)
    parts.append(ct.render())
    return Panel(Group(*parts), title="[b]link[/]", border_style=_border(snap, "link", now))


def render_header(snap: Snapshot, now: float | None = None, *, width: int = 120) -> Panel:
    """One line: run key, run time (and progress), role states, bad packets."""
    now = time.monotonic() if now is None else now
    t = snap.run_time()
    h = Text()
    h.append("teleop-net ", style="bold cyan")
    if snap.base:
        h.append(f"{snap.base}  ", style="cyan")
    h.append(f"t={t:.2f} s", style="bold")
    if snap.duration_s:
        h.append(f"/{snap.duration_s:g} s")
        frac = min(1.0, max(0.0, t / snap.duration_s))
        if width >= NARROW_COLS:
            n = 12
            k = int(round(frac * n))
            h.append(" " + "█" * k + "░" * (n - k), style="cyan")
    h.append(f"  wall {now - snap.started_at:.0f} s  ")
    for role in ROLES:
        h.append_text(Text(f"● {role} ", style=STATE_STYLES[snap.state(role, now)]))
    h.append(f" bad {snap.bad_packets}", style="red" if snap.bad_packets else "dim")
    return Panel(h, padding=(0, 1), style="", border_style="cyan")


def render_compact(snap: Snapshot, now: float | None = None) -> Group:
    """A one-table summary for small terminals (below COMPACT_ROWS rows), plus one red
    line per side in the safe state."""
    now = time.monotonic() if now is None else now
    tab = Table(title=f"teleop-net (compact) t={snap.run_time():.2f} s", box=None,
                padding=(0, 1), header_style="bold", title_justify="left", expand=False)
    for c in ("role", "state", "Pc*", "Pside*", "act", "e/A", "late", "safe"):
        tab.add_column(c, no_wrap=True, overflow="ellipsis")
    banners = []
    for role in SIDES:
        d = snap.latest.get(role, {})
        st = snap.state(role, now)
        pcs, pss = _num(d.get("P_chan_star")), _num(d.get("P_side_star"))
        act = max(_num(d.get("act_chan_1s"), 0.0), _num(d.get("act_side_1s"), 0.0))
        A = _num(d.get("A"))
        e = _vec(d.get("e"))
        x = max((abs(v) / A for v in e if math.isfinite(v)), default=math.nan) if A > 0 else math.nan
        safe = d.get("safe") is True
        if safe:
            banners.append(Text(f"SAFE STATE {role}: {d.get('safe_reason', '')}", style=SAFE_STYLE))
        tab.add_row(role, Text(st, style=STATE_STYLES[st]),
                    Text(fmt(pcs, "+.2g"), style=sign_style(pcs)),
                    Text(fmt(pss, "+.2g"), style=sign_style(pss)),
                    Text(f"{100 * act:.0f}%", style=ACTIVE_STYLE if act > 0 else "dim"),
                    Text(fmt(x, ".2f"), style="bold red" if x >= 1 else ""),
                    f"{fmt(_num(d.get('late_p99_us')), '.0f')}us",
                    Text("SAFE" if safe else "no", style=SAFE_STYLE if safe else "dim"))
    d = snap.latest.get("link", {})
    st = snap.state("link", now)
    lost = sum(int(_num(d.get(f"{k}_lost"), 0)) for k in ("m2s", "s2m"))
    tab.add_row("link", Text(st, style=STATE_STYLES[st]),
                f"T1 {fmt(1e3 * _num(d.get('T_m2s')), '.0f')}ms",
                f"T2 {fmt(1e3 * _num(d.get('T_s2m')), '.0f')}ms",
                Text(f"lost {lost}", style="red" if lost else ""), "", "", "")
    return Group(tab, *banners)


def make_layout(snap: Snapshot, width: int, height: int, now: float | None = None) -> Layout:
    """Arrange the panels for a ``width`` x ``height`` terminal.

    - ``height < COMPACT_ROWS``: the one-table summary only;
    - ``width < NARROW_COLS``: header, master, slave, link stacked, no sparklines;
    - otherwise: header, master | slave side by side, link below, with sparklines.
    """
    now = time.monotonic() if now is None else now
    with snap.lock:   # callbacks append to the deques; build everything under the lock
        root = Layout(name="root")
        if height < COMPACT_ROWS:
            root.update(render_compact(snap, now))
            return root
        if width < NARROW_COLS:
            root.split_column(
                Layout(render_header(snap, now, width=width), name="header", size=3),
                Layout(render_side(snap, "master", now, detail=False), name="master", ratio=1),
                Layout(render_side(snap, "slave", now, detail=False), name="slave", ratio=1),
                Layout(render_link(snap, now, spark_width=0), name="link", size=8),
            )
            return root
        spark = max(8, min(60, width // 2 - 36))
        root.split_column(
            Layout(render_header(snap, now, width=width), name="header", size=3),
            Layout(name="body", ratio=1),
            Layout(render_link(snap, now, spark_width=max(8, min(80, width - 40))), name="link",
                   size=9),
        )
        root["body"].split_row(
            Layout(render_side(snap, "master", now, spark_width=spark), name="master"),
            Layout(render_side(snap, "slave", now, spark_width=spark), name="slave"),
        )
        return root


# ---- running it -------------------------------------------------------------------------------

TELEMETRY_RING = 4096   # telemetry maps waiting for the dashboard (3 roles at 50 Hz: 27 s)


def attach(sess, keys, snap: Snapshot):
    """Subscribe ``snap`` to the run's telemetry and liveliness; returns ``pump()``, which
    applies the telemetry that arrived (call it from the dashboard's own loop).

    Telemetry waits in a ring (``RingChannel``), not in a Python callback: no Python runs
    on zenoh's threads for it, and in a one-host run the launcher's zenoh threads also route
    every sample between the roles (a callback waiting for the GIL would hold them up)."""
    from ..net import codec

    def on_telemetry(data: bytes, key: str) -> None:
        role = key.rsplit("/", 1)[-1]
        try:
            d = codec.decode_telemetry(data)
        except codec.DecodeError as err:
            snap.count_bad(err.reason)
            return
        if d.get("role") != role:
            snap.count_bad("role")
            return
        snap.update(role, d)

    def on_alive(key: str, alive: bool) -> None:
        role = key.rsplit("/", 1)[-1]
        if role in ROLES:
            snap.set_alive(role, alive)

    tel = sess.sample_subscriber(keys.telemetry_all, TELEMETRY_RING)
    sess.watch_liveliness(keys.alive_all, on_alive, history=True)

    def pump() -> int:
        items = tel.drain(TELEMETRY_RING)
        for key, data, _enc, _att in items:
            on_telemetry(data, key)
        return len(items)
    return pump


def run_dashboard_until(sess, keys, done_fn, duration_s: float | None = None,
                        refresh_hz: float = 10, *, console=None, poll_s: float = 0.05,
                        snap: Snapshot | None = None) -> Snapshot:
    """Show the live dashboard until ``done_fn()`` is true; returns the final snapshot.

    Parameters
    ----------
    sess : teleop_net.net.transport.Session
        An open session (the launcher's or :func:`run_dash`'s).
    keys : teleop_net.net.keys.Keys
    done_fn : callable () -> bool
        Polled every ``poll_s`` seconds.
    duration_s : float, optional
        Run duration [s], for the header's progress.
    refresh_hz : float
        Screen refreshes per second.
    console : rich.console.Console, optional
        Where to draw (default: a new console on stdout).
    snap : Snapshot, optional
        Fill this snapshot (default: a new one); the caller keeps it on Ctrl-C.

    KeyboardInterrupt (Ctrl-C) propagates to the caller after the screen is restored.
    """
    from rich.console import Console
    from rich.live import Live

    if snap is None:
        snap = Snapshot(base=keys.base, duration_s=duration_s)
    pump = attach(sess, keys, snap)
    console = console or Console()

    def renderable():
        return make_layout(snap, console.width, console.height)

    with Live(console=console, screen=True, refresh_per_second=refresh_hz,
              get_renderable=renderable):
        while not done_fn():
            pump()
            time.sleep(poll_s)
        pump()
    return snap


def run_dash(site, refresh_hz: float = 10, done_fn=None, connect_wait_s: float = 0.0) -> Snapshot:
    """``teleop-net dash``: watch the run of ``site`` (its ``run_id``) until Ctrl-C (or
    until ``done_fn()`` is true, e.g. the registered run ended).

    For a ``teleop-net run`` on this host the effective site it wrote,
    ``runs/<id>/site.toml`` (its own run id and hub port), is what
    :func:`teleop_net.runtime.runs.attach_site` finds when no ``--site`` is given.
    ``connect_wait_s``: how long to keep trying a router that is not up yet.
    """
    from ..net import transport
    keys = transport.Keys.of(site)
    snap = Snapshot(base=keys.base)
    with transport.open_session(site, "dash", connect_wait_s) as sess:
        try:
            run_dashboard_until(sess, keys, done_fn or (lambda: False), refresh_hz=refresh_hz,
                                snap=snap)
        except KeyboardInterrupt:
            pass
    return snap


def watch_until_telemetry(site, timeout_s: float, roles=ROLES, poll_s: float = 0.05,
                          connect_wait_s: float = 0.0) -> Snapshot:
    """Subscribe like the dashboard, without a screen, until every role of ``roles`` has
    sent telemetry or ``timeout_s`` passed (``teleop-net dash --until-telemetry S``);
    returns the snapshot (see :func:`snapshot_report`)."""
    from ..net import transport
    keys = transport.Keys.of(site)
    snap = Snapshot(base=keys.base)
    with transport.open_session(site, "dash", connect_wait_s) as sess:
        pump = attach(sess, keys, snap)
        transport.wait_until(lambda: pump() >= 0 and all(snap.n_msgs.get(r) for r in roles),
                             timeout_s, poll_s)
    return snap


def snapshot_report(snap: Snapshot, now: float | None = None) -> dict:
    """What a snapshot saw, as plain JSON: per role ``state``, ``n_msgs``, ``t_s`` (the
    role's last run time), ``alive`` and ``fields`` (the keys of its last telemetry map);
    ``bad_packets``."""
    now = time.monotonic() if now is None else now
    with snap.lock:
        roles = {}
        for r in ROLES:
            d = snap.latest.get(r) or {}
            t = _num(d.get("t"))
            roles[r] = {"state": snap.state(r, now), "n_msgs": snap.n_msgs.get(r, 0),
                        "t_s": t if math.isfinite(t) else None, "alive": snap.alive.get(r),
                        "fields": sorted(d)}
        return {"key_base": snap.base, "roles": roles, "bad_packets": snap.bad_packets}


__all__ = [
    "Snapshot", "render_side", "render_link", "render_header", "render_compact", "make_layout",
    "run_dashboard_until", "run_dash", "watch_until_telemetry", "snapshot_report", "attach",
    "sparkline", "ACTIVE_STYLE", "SAFE_STYLE",
    "GONE_STYLE",
]
