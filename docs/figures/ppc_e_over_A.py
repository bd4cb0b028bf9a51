"""docs/figures/ppc_e_over_A.png: e/A over time for the PPC laws side by side.

Run from the repo root::

    .venv/bin/python docs/figures/ppc_e_over_A.py [--profile slow_varying]
        [--scenario free] [--duration 20] [--out docs/figures/ppc_e_over_A.png]

One lockstep run (seed 0) of ``proposed,ppc=LAW`` for LAW in sampled, slope_limited and
printed, each written to a temporary run folder and read back as ``teleop-net report``
reads it, then drawn with :func:`teleop_net.observe.report.figure_envelope_compare` (one row per
law, master and slave; each joint's legend counts its ticks outside the envelope).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

LAWS = ("sampled", "slope_limited", "printed")


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="slow_varying")
    ap.add_argument("--scenario", default="free")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--out", default=str(Path(__file__).with_suffix(".png")))
    args = ap.parse_args(argv)

    from teleop_net.observe import report
    from teleop_net.observe.recording import read_run, write_run
    from teleop_net.sim import make_experiment, run_experiment

    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for law in LAWS:
            exp = make_experiment(f"proposed,ppc={law}", args.profile, args.scenario,
                                  args.duration, 0)
            res = run_experiment(exp)
            d = write_run(Path(tmp) / law, "sim",
                          {"controller": exp.controller.describe(), "profile": exp.profile.name,
                           "scenario": exp.scenario, "duration_s": exp.duration, "seed": 0},
                          res.metrics, {"master": res.rec_m, "slave": res.rec_s}, res.delays,
                          exp.dt)
            runs.append((f"ppc={law}", read_run(d)))
        fig, _ = report.figure_envelope_compare(runs)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=report.DPI)
    print(out)
    return out


if __name__ == "__main__":
    main()
