"""The seed's section 5 numbers, reading by reading, from a claims sweep's table.

A *reading* is one consistent choice under which every experiment of the seed's section 5
runs: one parameter set (the printed gains at one ``torque_unit``, one channel observer),
one operator model for free motion and one for contact, no per-experiment tuning. For
each reading among the ``label = "paper"`` rows of ``teleop_net/data/claims_sweep.toml``
(the shipped slow_varying / sharp_varying profiles) this checks the numbers the seed states:

1. e_ps (worst joint, rms over the second half) of the proposed scheme < 0.1 under slow
   delays, free and contact;
2. < 0.2 under sharp delays, free and contact;
3. its passivity controllers nearly idle under slow delays: every activity fraction
   (``active_frac_cm``, ``_cs``, ``_m``, ``_s``) <= :data:`IDLE` in free motion and contact;
4. force ratio (``contact_force_ratio``) near 1 for the proposed scheme in contact, slow and
   sharp: within :data:`RATIO_ONE`;
5. about 0.5 for wave-TDPA in sharp contact: within :data:`RATIO_HALF`;

plus, as a condition of any reading, no actuator saturation worth the name (every
experiment's ``saturation_frac_*`` <= :data:`SAT`). The thresholds are this module's
[choice]s, stated in the table's header; the seed gives only the words.

The proposed scheme without its side passivity controllers (``side_pc=0``) is an ablation,
not a reading: :func:`ablation_markdown` sets it beside the full scheme.

``python -m teleop_net.claims sweeps/claims`` prints the markdown tables
(``--update FILE`` rewrites the region between ``<!-- claims-readings:begin -->`` and
``<!-- claims-readings:end -->`` in FILE; ``--top N`` the best N readings only; ``--rows
CSV`` writes the rows the tables were made from, the columns they use, for a committed copy
that ``tests/test_claims.py`` checks against the code).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

from .errors import InputError

IDLE = 0.10              # "nearly idle": at most this fraction of ticks active
RATIO_ONE = (0.8, 1.25)  # "near 1"
RATIO_HALF = (0.35, 0.65)  # "about 0.5"
SAT = 0.05               # saturated joint-ticks, any experiment of the reading
FINDINGS_TOP = 12        # readings docs/findings.md shows (--update without --top)
E_SLOW, E_SHARP = 0.1, 0.2
BEGIN, END = "<!-- claims-readings:begin -->", "<!-- claims-readings:end -->"
#: the columns the tables read (``--rows`` keeps only these, for a committed copy)
USED = ("exp_id", "label", "controller", "controller_name", "profile", "scenario", "operator",
        "duration_s", "seed", "ctrl.torque_unit", "ctrl.observer", "ctrl.grav_comp", "error",
        *(f"e_ps_rms_rad_2nd_half.{j}" for j in (1, 2, 3)),
        "active_frac_cm", "active_frac_cs", "active_frac_m", "active_frac_s",
        "contact_force_ratio", "saturation_frac_master", "saturation_frac_slave")


def _worst(r, k):
    v = [r.get(f"{k}.{j}") for j in (1, 2, 3)]
    v = [x for x in v if x is not None and not math.isnan(x)]
    return max(v) if v else math.nan


def _f(v, fmt="{:.3f}"):
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def _ratio(v, fmt="{:.2f}"):
    """A force ratio for the tables: '-' without contact, '>100' where the operator's mean
    torque over the contact ticks is about zero (the slave presses a round trip after the
    operator let go)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return ">100" if v > 100 else fmt.format(v)


def _tu(v) -> str:
    """A torque unit as the tables write it: 1e-3, 1 (not 0.001: a cell like the paper
    tables' three-decimal numbers)."""
    return f"{v:.0e}".replace("e-0", "e-").replace("e+00", "") if v and v < 0.01 else f"{v:g}"


def _ok(b):
    return "yes" if b else "**no**"


def readings(rows: list[dict]) -> list[dict]:
    """One dict per reading (torque unit, observer, free operator, contact operator)."""
    rows = [r for r in rows if r.get("label") == "paper" and r.get("error") is None]
    if not rows:
        raise InputError("results", "label", "no rows with label = \"paper\" (not a claims sweep)")
    base = [r for r in rows if str(r.get("controller", "")).split(",")[0] in ("proposed", "wave-tdpa")
            and "side_pc=0" not in str(r.get("controller"))]
    key = lambda r: (r.get("ctrl.torque_unit"), r.get("ctrl.observer"), r.get("ctrl.grav_comp"))  # noqa: E731
    ops = {sc: sorted({r["operator"] for r in base if r["scenario"] == sc}) for sc in ("free", "contact")}
    out = []
    for (tu, obs, grav) in sorted({key(r) for r in base}, key=str):
        sel = [r for r in base if key(r) == (tu, obs, grav)]
        for fo, co in itertools.product(ops["free"], ops["contact"]):
            rs = [r for r in sel if (r["scenario"] == "free" and r["operator"] == fo)
                  or (r["scenario"] == "contact" and r["operator"] == co)]

            def one(ctrl, prof, sc):
                m = [r for r in rs if r["controller_name"] == ctrl and r["profile"] == prof
                     and r["scenario"] == sc]
                return m[0] if m else None

            p = {(prof, sc): one("proposed", prof, sc) for prof in ("slow_varying", "sharp_varying")
                 for sc in ("free", "contact")}
            w = {(prof, sc): one("wave-tdpa", prof, sc) for prof in ("slow_varying", "sharp_varying")
                 for sc in ("free", "contact")}
            if any(v is None for v in p.values()):
                continue
            e_slow = [_worst(p[("slow_varying", s)], "e_ps_rms_rad_2nd_half") for s in ("free", "contact")]
            e_sharp = [_worst(p[("sharp_varying", s)], "e_ps_rms_rad_2nd_half") for s in ("free", "contact")]
            act = max(p[("slow_varying", s)][f"active_frac_{k}"] for s in ("free", "contact")
                      for k in ("cm", "cs", "m", "s"))
            rp = [p[(prof, "contact")].get("contact_force_ratio") for prof in ("slow_varying", "sharp_varying")]
            rp = [math.nan if v is None else v for v in rp]
            rw = w[("sharp_varying", "contact")]
            rw = math.nan if rw is None or rw.get("contact_force_ratio") is None else rw["contact_force_ratio"]
            ew = w[("sharp_varying", "free")]
            ew = _worst(ew, "e_ps_rms_rad_2nd_half") if ew else math.nan
            sat = max(max(r["saturation_frac_master"], r["saturation_frac_slave"]) for r in rs)
            c = [max(e_slow) < E_SLOW, max(e_sharp) < E_SHARP, act <= IDLE,
                 all(RATIO_ONE[0] <= v <= RATIO_ONE[1] for v in rp),
                 RATIO_HALF[0] <= rw <= RATIO_HALF[1]]
            out.append({"torque_unit": tu, "observer": obs, "grav_comp": grav,
                        "free_operator": fo, "contact_operator": co,
                        "e_slow": e_slow, "e_sharp": e_sharp, "act_slow": act, "ratio_proposed": rp,
                        "ratio_wave_tdpa": rw, "e_sharp_free_wave_tdpa": ew, "sat": sat,
                        "claims": c, "sound": sat <= SAT, "held": sum(c)})
    return out


def readings_markdown(rows: list[dict], top: int | None = None) -> str:
    """The readings as a markdown table (best first: claims held, then no saturation, then
    the smallest errors); ``top``: only the first so many rows."""
    rd = readings(rows)
    rd.sort(key=lambda r: (-(r["held"]), not r["sound"], max(r["e_slow"]) + max(r["e_sharp"])))
    lines = [
        f"Claims (seed section 5) per reading, best first; thresholds [choice]: (1) e_ps < {E_SLOW} "
        f"slow, (2) < {E_SHARP} sharp (proposed, worst joint rms over the second half; free / "
        f"contact); (3) every PC active on <= {IDLE:.0%} of the ticks under slow delays "
        f"(proposed, free and contact); (4) proposed force ratio in [{RATIO_ONE[0]}, "
        f"{RATIO_ONE[1]}] (slow / sharp contact); (5) wave-TDPA's in [{RATIO_HALF[0]}, "
        f"{RATIO_HALF[1]}] (sharp contact); 'sat ok': no experiment of the reading saturates on "
        f"more than {SAT:.0%} of its joint-ticks. '-': the slave never pressed the wall "
        f"(no force ratio).",
        "",
        "| torque_unit | observer | grav_comp | free operator | contact operator | e_ps slow | e_ps sharp "
        "| max PC act slow | ratio proposed | ratio wave-tdpa | (1) | (2) | (3) | (4) | (5) "
        "| sat ok | held |",
        "|" + "---|" * 17,
    ]
    for r in rd[:top]:
        lines.append(
            f"| {_tu(r['torque_unit'])} | {r['observer']} | {_f(r['grav_comp'], '{:g}')} | {r['free_operator']} "
            f"| {r['contact_operator']} | {' / '.join(_f(v) for v in r['e_slow'])} "
            f"| {' / '.join(_f(v) for v in r['e_sharp'])} | {_f(r['act_slow'], '{:.2f}')} "
            f"| {' / '.join(_ratio(v) for v in r['ratio_proposed'])} "
            f"| {_ratio(r['ratio_wave_tdpa'])} | "
            + " | ".join(_ok(b) for b in r["claims"])
            + f" | {_ok(r['sound'])} | {r['held']} of 5 |")
    sound = [r for r in rd if r["sound"]]
    full = [r for r in sound if r["held"] == 5]
    lines += ["", f"{len(rd)} readings" + (f" (the first {top} shown)" if top and top < len(rd) else "")
              + f"; {len(full)} hold all five claims without saturation; the most held: "
              f"{max(r['held'] for r in rd)} of 5 by any reading, "
              f"{max((r['held'] for r in sound), default=0)} of 5 by one without saturation."]
    for i, name in enumerate(("(1)", "(2)", "(3)", "(4)", "(5)")):
        n = sum(r["claims"][i] for r in sound)
        lines.append(f"{name} holds in {n} of the {len(sound)} readings without saturation "
                     f"({sum(r['claims'][i] for r in rd)} of all {len(rd)}).")
    return "\n".join(lines)


def ablation_markdown(rows: list[dict], torque_unit: float = 1e-3) -> str:
    """The proposed scheme with and without its master/slave passivity controllers (the
    ``side_pc=0`` rows), exact observers, side by side, at one torque unit."""
    rows = [r for r in rows if r.get("label") == "paper" and r.get("error") is None
            and r.get("controller_name") == "proposed" and r.get("ctrl.torque_unit") == torque_unit
            and r.get("ctrl.observer") == "exact"]
    on = {(r.get("ctrl.grav_comp"), r["profile"], r["scenario"], r["operator"]): r
          for r in rows if "side_pc=0" not in r["controller"]}
    off = {(r.get("ctrl.grav_comp"), r["profile"], r["scenario"], r["operator"]): r
           for r in rows if "side_pc=0" in r["controller"]}
    lines = [f"proposed (exact observers, torque_unit {_tu(torque_unit)}) with its side PCs (49)-(54) "
             "and without (`side_pc=0`): e_ps rms (second half, worst joint), the channel PCs' "
             "activity max(cm, cs), the force ratio.", "",
             "| grav_comp | profile | scenario | operator | e_ps with / without | PC_c act with / without "
             "| force ratio with / without |", "|" + "---|" * 7]
    for k in sorted(set(on) & set(off), key=str):
        a, b = on[k], off[k]
        cact = [max(x["active_frac_cm"], x["active_frac_cs"]) for x in (a, b)]
        fr = [x.get("contact_force_ratio") for x in (a, b)]
        lines.append(f"| {_f(k[0], '{:g}')} | {k[1]} | {k[2]} | {k[3]} "
                     f"| {_f(_worst(a, 'e_ps_rms_rad_2nd_half'))} / {_f(_worst(b, 'e_ps_rms_rad_2nd_half'))} "
                     f"| {_f(cact[0], '{:.2f}')} / {_f(cact[1], '{:.2f}')} "
                     f"| {_ratio(fr[0])} / {_ratio(fr[1])} |")
    return "\n".join(lines)


def update_file(path, text: str) -> None:
    p = Path(path)
    s = p.read_text()
    if BEGIN not in s or END not in s:
        raise InputError(str(p), "--update", f"no {BEGIN} ... {END} region")
    a, rest = s.split(BEGIN, 1)
    _, b = rest.split(END, 1)
    p.write_text(a + BEGIN + "\n" + text + "\n" + END + b)


def tables_markdown(rows: list[dict], top: int | None = None) -> str:
    """The readings table and the ablation table, as the findings quote them."""
    return readings_markdown(rows, top) + "\n\n" + ablation_markdown(rows)


def paper_rows(rows: list[dict]) -> list[dict]:
    """The ``label = "paper"`` rows, only the :data:`USED` columns, in table order."""
    return [{c: r.get(c) for c in USED} for r in rows if r.get("label") == "paper"]


def main(argv=None) -> int:
    from .sweep import read_table, write_table
    from .sweep_report import resolve_results
    ap = argparse.ArgumentParser(prog="python -m teleop_net.claims")
    ap.add_argument("results", help="a claims sweep's folder or results file")
    ap.add_argument("--update", help="rewrite the claims-readings region of this file")
    ap.add_argument("--top", type=int, default=None, help="only the best N readings")
    ap.add_argument("--rows", help="also write the paper rows' used columns to this CSV")
    a = ap.parse_args(argv)
    try:
        rows = read_table(resolve_results(a.results))
        md = tables_markdown(rows, a.top if a.top or not a.update else FINDINGS_TOP)
        if a.rows:
            write_table(paper_rows(rows), Path(a.rows), "csv")
        if a.update:
            update_file(a.update, md)
        else:
            print(md)
    except InputError as e:
        print(f"teleop-net: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
