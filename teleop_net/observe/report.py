"""``teleop-net report RUN_DIR``: PNG figures and a one-page ``summary.md`` of a run folder.

Works alike for ``teleop-net run`` folders (``runs/<id>/``) and ``teleop-net sim --out``
folders: both are read with :func:`teleop_net.observe.recording.read_run`. The figures follow the
seed's Figs. 5-18 (Sun, Naghdy, Du 2017, section 5):

(a) ``position.png``: q_m, q_s per joint; the slave's position error e_ps = q_m(t-T1) - q_s
    (12)-(13) and its total error e_s (19) with the PPC envelope (26)-(27):
    (-H A, A) when e_s(0) >= 0, (-A, H A) otherwise.
(b) ``torque.png``: tau_h (master) and tau_e (slave) with their measured tau_h*, tau_e*.
(c) ``power.png``: observed power before / after control, P_cm, P_cm*, P_cs, P_cs* (45)-(48)
    and P_m, P_m*, P_s, P_s* (49)-(54), and the passivity controllers' gains.
(d) ``fuzzy.png``: fuzzy outputs f^ (57) of both sides (Figs. 11, 18).
(e) ``delays.png``: T1(t), T2(t) and the age of the held sample on each side.
(f) ``envelope.png``: e/A(t) per joint on both sides, against the envelope's edges (1, -H)
    (mirrored to (H, -1) for a joint whose e(0) < 0), with the ticks outside counted: how
    well the run's PPC law kept its envelope (docs/model.md section 7).
    :func:`figure_envelope_compare` draws it for several runs, one row each (e.g. the PPC
    laws side by side: ``docs/figures/ppc_e_over_A.py``).

Each figure is built by a ``figure_*(run) -> (fig, series)`` function: ``series`` maps a
name to the exact array plotted, and every plotted line carries that name as its ``gid``
(so tests can compare ``line.get_ydata()`` with the recording).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from .recording import read_run

H_DEFAULT = 0.5      # envelope asymmetry H (26) when the config does not name one
DPI = 110
JOINTS = (0, 1, 2)


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def envelope_H(config: dict) -> float:
    """H of the run's controller spec (``name,H=0.3,...``), else :data:`H_DEFAULT`."""
    spec = str(config.get("controller", ""))
    for part in spec.split(",")[1:]:
        k, _, v = part.partition("=")
        if k.strip() == "H":
            try:
                h = float(v)
            except ValueError:
                break
            if 0 < h < 1:
                return h
    return H_DEFAULT


def _line(ax, t, y, key, series, **kw):
    series[key] = np.asarray(y)
    (ln,) = ax.plot(t, series[key], **kw)
    ln.set_gid(key)
    return ln


def _title(run: dict, what: str) -> str:
    c = run.get("config", {})
    bits = [str(c.get(k)) for k in ("controller", "profile", "scenario") if c.get(k) is not None]
    return f"{what} — {' / '.join(bits)}" if bits else what


def _sides(run: dict):
    """Master and slave recordings cut to a common length, their time axis, and a figure's
    ``series`` dict started with it."""
    m, s = run["master"], run["slave"]
    n = min(len(m), len(s))
    m, s = m[:n], s[:n]
    t = m["t"]
    series: dict[str, np.ndarray] = {"t": t}
    return m, s, t, series


def _finish(fig, run: dict, what: str, series: dict):
    """Title a figure with what it shows and the run's configuration; lay it out."""
    fig.suptitle(_title(run, what))
    fig.tight_layout()
    return fig, series


def figure_position(run: dict):
    """(a) Position tracking per joint and the slave's errors against the PPC envelope.

    Returns ``(fig, series)``; ``series`` keys: ``t``, ``q_m{j}``, ``q_s{j}``,
    ``e_ps{j}`` (= qr - q of the slave), ``e_s{j}`` (slave total error), and where the
    controller has an envelope (A > 0) ``env_hi{j}``, ``env_lo{j}`` [rad].
    """
    plt = _plt()
    m, s = run["master"], run["slave"]
    n = min(len(m), len(s))
    m, s = m[:n], s[:n]
    t = s["t"]
    H = envelope_H(run.get("config", {}))
    series: dict[str, np.ndarray] = {"t": t}
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True, squeeze=False)
    A = s["A"]
    has_env = n > 0 and bool(np.all(A > 0))
    for j in JOINTS:
        ax = axes[j, 0]
        _line(ax, t, m[f"q{j}"], f"q_m{j}", series, label="q_m", color="tab:blue")
        _line(ax, t, s[f"q{j}"], f"q_s{j}", series, label="q_s", color="tab:orange", ls="--")
        ax.set_ylabel(f"joint {j + 1} [rad]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
        ax = axes[j, 1]
        _line(ax, t, s[f"qr{j}"] - s[f"q{j}"], f"e_ps{j}", series, label="e_ps = q_m(t-T1) - q_s",
              color="tab:green")
        _line(ax, t, s[f"e{j}"], f"e_s{j}", series, label="e_s (total, PPC)", color="tab:purple",
              lw=0.8)
        if has_env:
            sign = 1.0 if s[f"e{j}"][0] >= 0 else -1.0
            hi, lo = (A, -H * A) if sign > 0 else (H * A, -A)
            _line(ax, t, hi, f"env_hi{j}", series, label=f"envelope (H={H:g})", color="tab:red",
                  ls=":")
            _line(ax, t, lo, f"env_lo{j}", series, color="tab:red", ls=":")
        ax.set_ylabel(f"error {j + 1} [rad]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    return _finish(fig, run, "Position tracking (cf. seed Figs. 6, 9, 13, 16)", series)


def figure_torque(run: dict):
    """(b) Torque tracking per joint: tau_h, tau_e and the measured tau_h*, tau_e* [N m].

    ``series`` keys: ``t``, ``tau_h{j}``, ``tau_e{j}``, ``tau_h_meas{j}``, ``tau_e_meas{j}``.
    """
    plt = _plt()
    m, s, t, series = _sides(run)
    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True, squeeze=False)
    for j in JOINTS:
        ax = axes[j, 0]
        _line(ax, t, m[f"text{j}"], f"tau_h{j}", series, label="tau_h", color="tab:blue")
        _line(ax, t, s[f"text{j}"], f"tau_e{j}", series, label="tau_e", color="tab:orange")
        _line(ax, t, m[f"test{j}"], f"tau_h_meas{j}", series, label="tau_h* (measured)",
              color="tab:blue", ls="--", lw=0.8)
        _line(ax, t, s[f"test{j}"], f"tau_e_meas{j}", series, label="tau_e* (measured)",
              color="tab:orange", ls="--", lw=0.8)
        ax.set_ylabel(f"joint {j + 1} [N m]")
        ax.legend(loc="upper right", fontsize=8, ncol=2)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    return _finish(fig, run, "Torque tracking (cf. seed Figs. 7, 10, 14, 17)", series)


def figure_power(run: dict):
    """(c) Observed power before / after control and the passivity controllers' gains.

    ``series`` keys: ``t``, ``P_cm``, ``P_cm_star``, ``P_cs``, ``P_cs_star``, ``P_m``,
    ``P_m_star``, ``P_s``, ``P_s_star``, ``G_cm``, ``G_cs``, ``G_m``, ``G_s``.
    """
    plt = _plt()
    m, s, t, series = _sides(run)
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True, squeeze=False)
    for col, (rec, cn, sn) in enumerate(((m, "cm", "m"), (s, "cs", "s"))):
        ax = axes[0, col]
        _line(ax, t, rec["P_chan"], f"P_{cn}", series, label=f"P_{cn} (before)", color="tab:gray")
        _line(ax, t, rec["P_chan_star"], f"P_{cn}_star", series, label=f"P_{cn}* (after)",
              color="tab:blue", lw=0.8)
        ax.set_title(f"channel observer P_{cn}", fontsize=10)
        ax = axes[1, col]
        _line(ax, t, rec["P_side"], f"P_{sn}", series, label=f"P_{sn} (before)", color="tab:gray")
        _line(ax, t, rec["P_side_star"], f"P_{sn}_star", series, label=f"P_{sn}* (after)",
              color="tab:green", lw=0.8)
        ax.set_title(f"{'master' if sn == 'm' else 'slave'} observer P_{sn}", fontsize=10)
        ax = axes[2, col]
        _line(ax, t, rec["G_chan"], f"G_{cn}", series, label=f"G_{cn} (channel PC)", color="tab:red")
        _line(ax, t, rec["G_side"], f"G_{sn}", series, label=f"G_{sn} (side PC)",
              color="tab:purple", lw=0.8)
        ax.set_title("passivity controller gains", fontsize=10)
        for r in range(3):
            axes[r, col].axhline(0.0, color="k", lw=0.5)
            axes[r, col].legend(loc="upper right", fontsize=8)
            axes[r, col].grid(alpha=0.3)
        axes[2, col].set_xlabel("t [s]")
    axes[0, 0].set_ylabel("observed power [W-like]")
    axes[1, 0].set_ylabel("observed power [W-like]")
    axes[2, 0].set_ylabel("gain")
    return _finish(fig, run, "Observed power and passivity controllers (cf. seed Figs. 13, 16)",
                   series)


def figure_fuzzy(run: dict):
    """(d) Fuzzy approximator outputs f^ (57) of master and slave [controller units].

    ``series`` keys: ``t``, ``f_m{j}``, ``f_s{j}``.
    """
    plt = _plt()
    m, s, t, series = _sides(run)
    fig, axes = plt.subplots(2, 1, figsize=(12, 6), sharex=True, squeeze=False)
    for row, (rec, tag, name) in enumerate(((m, "m", "master"), (s, "s", "slave"))):
        ax = axes[row, 0]
        for j in JOINTS:
            _line(ax, t, rec[f"f{j}"], f"f_{tag}{j}", series, label=f"joint {j + 1}")
        ax.set_ylabel(f"{name} f^")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    return _finish(fig, run, "Fuzzy logic controller outputs (cf. seed Figs. 11, 18)", series)


def figure_delays(run: dict):
    """(e) Delays T1 (m2s), T2 (s2m) from ``delays.npy`` and the held samples' age [s].

    ``series`` keys: ``t_delay``, ``T1``, ``T2`` (when the folder has delays), ``t``,
    ``rx_age_m``, ``rx_age_s`` (NaN before the first sample arrived).
    """
    plt = _plt()
    m, s = run["master"], run["slave"]
    n = min(len(m), len(s))
    m, s = m[:n], s[:n]
    series: dict[str, np.ndarray] = {"t": m["t"]}
    fig, axes = plt.subplots(2, 1, figsize=(12, 6), sharex=True, squeeze=False)
    ax = axes[0, 0]
    d = run.get("delays")
    if d is not None and len(d):
        series["t_delay"] = d["t"]
        _line(ax, d["t"], d["T1"], "T1", series, label="T1 (master -> slave)", color="tab:blue")
        _line(ax, d["t"], d["T2"], "T2", series, label="T2 (slave -> master)", color="tab:orange",
              ls="--")
        ax.legend(loc="upper right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no delays.npy in this folder", ha="center", transform=ax.transAxes)
    ax.set_ylabel("delay [s]")
    ax.grid(alpha=0.3)
    ax = axes[1, 0]
    _line(ax, m["t"], m["rx_age"], "rx_age_m", series, label="master: age of held slave sample")
    _line(ax, s["t"], s["rx_age"], "rx_age_s", series, label="slave: age of held master sample",
          ls="--")
    ax.set_ylabel("rx age [s]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return _finish(fig, run, "Time delays and received-sample age", series)


E_OVER_A_YLIM = 1.6   # e/A axes span +-this; ticks beyond it are counted in the legend


def _e_over_A(rec, j):
    """e_j/A and whether joint j's envelope is (-H, 1) (e_j(0) >= 0) rather than (-1, H)."""
    x = rec[f"e{j}"] / rec["A"]
    return x, bool(x[0] >= 0) if len(x) else True


def _envelope_axes(ax, rec, side: str, H: float, series: dict, prefix: str, t):
    """e/A of the three joints of one side in one axes, the edges, and the counts."""
    colors = ("tab:blue", "tab:orange", "tab:green")
    for j in JOINTS:
        x, pos = _e_over_A(rec, j)
        hi, lo = (1.0, -H) if pos else (H, -1.0)
        out = int(np.count_nonzero(~((x > lo) & (x < hi))))
        beyond = int(np.count_nonzero(np.abs(x) > E_OVER_A_YLIM))
        edges = "(-H, 1)" if pos else "(-1, H)"
        label = (f"joint {j + 1} {edges}: {out} outside"
                 + (f", {beyond} off the axes" if beyond else ""))
        _line(ax, t, x, f"{prefix}x_{side}{j}", series, label=label, color=colors[j], lw=0.7)
    # the edges: (1, -H) for joints with e(0) >= 0, (H, -1) for the others
    for v, style in ((1.0, "-"), (-H, "--"), (H, "--"), (-1.0, "-")):
        ax.axhline(v, color="tab:red", ls=style, lw=0.8, alpha=0.6)
    ax.set_ylim(-E_OVER_A_YLIM, E_OVER_A_YLIM)
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3)


def figure_envelope(run: dict):
    """(f) e/A(t) per joint, master and slave, against the envelope (26)-(27).

    The envelope in units of A is (-H, 1) for a joint whose e(0) >= 0 and (-1, H) for the
    others (red: solid 1 / -1, dashed H / -H); each joint's legend counts its ticks outside.
    ``series`` keys: ``t``, ``x_m{j}``, ``x_s{j}`` (e_j / A of master and slave).
    """
    plt = _plt()
    m, s, t, series = _sides(run)
    H = envelope_H(run.get("config", {}))
    fig, axes = plt.subplots(2, 1, figsize=(12, 7), sharex=True, squeeze=False)
    for ax, rec, side, name in ((axes[0, 0], m, "m", "master e_m/A"),
                                (axes[1, 0], s, "s", "slave e_s/A")):
        _envelope_axes(ax, rec, side, H, series, "", t)
        ax.set_ylabel(f"{name} [1]")
    axes[-1, 0].set_xlabel("t [s]")
    return _finish(fig, run, f"Errors over the PPC envelope, e/A (H={H:g})", series)


def figure_envelope_compare(runs):
    """e/A(t) of several runs, one row each, master and slave side by side.

    Parameters
    ----------
    runs : sequence of (label, run)
        ``run`` as :func:`teleop_net.recording.read_run` returns it.

    Returns ``(fig, series)``; ``series`` keys ``t{i}``, ``{i}:x_m{j}``, ``{i}:x_s{j}`` for
    run ``i`` (0-based).
    """
    plt = _plt()
    series: dict[str, np.ndarray] = {}
    fig, axes = plt.subplots(len(runs), 2, figsize=(13, 2.6 * len(runs) + 0.8), sharex=True,
                             squeeze=False)
    for i, (label, run) in enumerate(runs):
        m, s, t, _ = _sides(run)
        series[f"t{i}"] = t
        H = envelope_H(run.get("config", {}))
        for k, (rec, side) in enumerate(((m, "m"), (s, "s"))):
            ax = axes[i, k]
            _envelope_axes(ax, rec, side, H, series, f"{i}:", t)
            ax.set_title(f"{label}: {'master e_m/A' if side == 'm' else 'slave e_s/A'}",
                         fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    c = runs[0][1].get("config", {}) if runs else {}
    bits = [str(c.get(k)) for k in ("profile", "scenario") if c.get(k) is not None]
    fig.suptitle("Errors over the PPC envelope, e/A" + (f" — {' / '.join(bits)}" if bits else ""))
    fig.tight_layout()
    return fig, series


FIGURES = (
    ("position", figure_position, "Position tracking and errors against the PPC envelope"),
    ("torque", figure_torque, "Torque tracking: tau_h, tau_e and measured tau*"),
    ("power", figure_power, "Observed power before/after control, passivity controller gains"),
    ("fuzzy", figure_fuzzy, "Fuzzy logic controller outputs"),
    ("delays", figure_delays, "Delays T1/T2 and held-sample age"),
    ("envelope", figure_envelope, "Errors over the PPC envelope, e/A per joint"),
)


# ---- summary.md -------------------------------------------------------------------------------

def _f(v, spec=".4g") -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, float)):
        return "nan" if isinstance(v, float) and math.isnan(v) else format(v, spec)
    return str(v)


PER_JOINT = (
    ("e_ps_rms_rad_2nd_half", "e_ps rms, 2nd half [rad]"),
    ("e_ps_max_rad_2nd_half", "e_ps max, 2nd half [rad]"),
    ("e_pm_rms_rad_2nd_half", "e_pm rms, 2nd half [rad]"),
    ("e_ts_rms_Nm_2nd_half", "e_ts rms, 2nd half [N m]"),
    ("e_tm_rms_Nm_2nd_half", "e_tm rms, 2nd half [N m]"),
    ("e_ps_rms_rad", "e_ps rms, whole run [rad]"),
    ("e_ts_rms_Nm", "e_ts rms, whole run [N m]"),
)
SCALARS = (
    ("min_P_cm_star", "min P_cm*"), ("min_P_cs_star", "min P_cs*"),
    ("min_P_m_star", "min P_m* (nan: no side controller)"),
    ("min_P_s_star", "min P_s* (nan: no side controller)"),
    ("min_P_m", "min P_m (before control)"), ("min_P_s", "min P_s (before control)"),
    ("min_E_cm", "min E_cm"), ("min_E_cs", "min E_cs"), ("min_E_m", "min E_m"),
    ("min_E_s", "min E_s"),
    ("active_frac_cm", "PC active fraction cm"), ("active_frac_cs", "PC active fraction cs"),
    ("active_frac_m", "PC active fraction m"), ("active_frac_s", "PC active fraction s"),
    ("ppc_violations_master", "envelope violations master"),
    ("ppc_violations_slave", "envelope violations slave"),
    ("saturation_frac_master", "saturation master"), ("saturation_frac_slave", "saturation slave"),
    ("chatter_p99_Nm_master", "dtau p99 master [N m]"), ("chatter_p99_Nm_slave", "dtau p99 slave [N m]"),
    ("contact_force_ratio", "tau_e / tau_h in contact"),
    ("safe_frac_master", "safe-state fraction master"), ("safe_frac_slave", "safe-state fraction slave"),
    ("T1_mean_s", "T1 mean [s]"), ("T1_max_s", "T1 max [s]"),
    ("T2_mean_s", "T2 mean [s]"), ("T2_max_s", "T2 max [s]"),
    ("master_lateness_p99_us", "master lateness p99 [us]"), ("master_misses", "master misses"),
    ("slave_lateness_p99_us", "slave lateness p99 [us]"), ("slave_misses", "slave misses"),
    ("link_delay_error_p99_ms", "link delay error p99 [ms]"),
    ("audit_residual_exact", "channel energy audit residual (exact)"),
    ("finite", "all states finite"),
)


def summary_markdown(run: dict, figures: list[tuple[str, str]]) -> str:
    """The one-page summary: config, headline metrics per joint, other metrics, figures."""
    meta, cfg, met = run.get("meta", {}), run.get("config", {}), run.get("metrics", {})
    lines = [f"# teleop-net report: {Path(run['dir']).name}", "",
             f"Folder `{run['dir']}` (kind `{meta.get('kind', '?')}`, schema {meta.get('schema')}), "
             f"{len(run['master'])} ticks.", "", "## Configuration", "",
             "| key | value |", "|---|---|"]
    for k, v in cfg.items():
        lines.append(f"| {k} | {_f(v)} |")
    lines += ["", "## Metrics per joint", "", "| metric | joint 1 | joint 2 | joint 3 |",
              "|---|---:|---:|---:|"]
    for key, label in PER_JOINT:
        v = met.get(key)
        if isinstance(v, list) and len(v) == 3:
            lines.append(f"| {label} | " + " | ".join(_f(x) for x in v) + " |")
    lines += ["", "## Other metrics", "", "| metric | value |", "|---|---:|"]
    for key, label in SCALARS:
        if key in met:
            lines.append(f"| {label} | {_f(met[key])} |")
    lines += ["", "Definitions: docs/metrics.md.", "", "## Figures", ""]
    for fname, caption in figures:
        lines.append(f"- [{fname}]({fname}): {caption}")
    return "\n".join(lines) + "\n"


# ---- the command ------------------------------------------------------------------------------

def make_report(run_dir, out_dir=None, *, progress: bool = True) -> list[Path]:
    """Write the figures and ``summary.md`` of a run folder; the files written.

    Parameters
    ----------
    run_dir : path
        A ``teleop-net run`` or ``teleop-net sim --out`` folder.
    out_dir : path, optional
        Where to write (default ``RUN_DIR/report``).
    progress : bool
        A rich progress bar on stderr over the figures.

    Raises
    ------
    InputError
        Missing folder, corrupt or other-schema recording (from ``read_run``), or an
        output folder that cannot be created.
    """
    run = read_run(run_dir)
    out = Path(out_dir) if out_dir is not None else Path(run_dir) / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(str(out), "--out", f"cannot create the folder ({err.strerror})") from None
    plt = _plt()
    written: list[Path] = []
    figs: list[tuple[str, str]] = []

    def work(advance):
        for name, fn, caption in FIGURES:
            fig, _ = fn(run)
            p = out / f"{name}.png"
            fig.savefig(p, dpi=DPI)
            plt.close(fig)
            written.append(p)
            figs.append((p.name, caption))
            advance(name)

    if progress:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
        with Progress(TextColumn("report {task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=Console(stderr=True), transient=False) as pb:
            task = pb.add_task(Path(run_dir).name, total=len(FIGURES))
            work(lambda name: pb.update(task, advance=1, description=f"{Path(run_dir).name}: {name}"))
    else:
        work(lambda name: None)
    p = out / "summary.md"
    p.write_text(summary_markdown(run, figs))
    written.append(p)
    return written

