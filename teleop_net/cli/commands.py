"""The ``teleop-net`` command line: thin subcommands over library functions.

``--json`` prints exactly one JSON object on stdout; logs go to stderr. Bad input gives one
line on stderr naming what and where, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys

from ..errors import InputError
from .output import print_json


class _Parser(argparse.ArgumentParser):
    """argparse with exit status 2 and one line for usage errors (its default too)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: {message}\n")


def _add_experiment_flags(p):
    p.add_argument("--controller", default="proposed",
                   help="controller spec name[,k=v...]: proposed, wave-tdpa, pd-d, wave")
    p.add_argument("--profile", default="slow_varying",
                   help="delay profile: a shipped name, a CSV path or a generator spec")
    p.add_argument("--scenario", default="free", choices=None, help="free | contact")
    p.add_argument("--operator", default=None,
                   help="operator model: sine[,amp=..,freq=..] | push[,...] | moves[,amp=..,"
                        "move=..,hold=..] | file:PATH (default: sine for free, push for contact)")
    p.add_argument("--duration", default="20", help="seconds of simulated time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--netem", default=None, help='netem-style spec, e.g. "delay 10ms 2ms loss 1%%"')
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--out", default=None, help="write a run folder here")
    p.add_argument("--mcap", nargs="?", const="", default=None, metavar="PATH",
                   help="also write the recording as MCAP (Foxglove, PlotJuggler): PATH, "
                        "or recording.mcap in the run folder (docs/recordings.md)")


def _duration(s: str) -> float:
    from ..limits import check_duration
    try:
        d = float(s)
    except ValueError:
        raise InputError("--duration", s, "is not a number of seconds") from None
    return check_duration(d, "--duration", s)


def _netem(spec):
    if spec is None:
        return None
    from ..model.netem import parse_netem
    return parse_netem(spec, where="--netem")


def cmd_sim(args) -> int:
    from ..observe.recording import write_run
    from ..model.experiment import make_experiment
    from ..sim import run_experiment
    exp = make_experiment(args.controller, args.profile, args.scenario, _duration(args.duration),
                          args.seed, _netem(args.netem), operator=args.operator)
    res = run_experiment(exp)
    config = {"controller": exp.controller.describe(), "profile": exp.profile.name,
              "profile_source": exp.profile.source, "scenario": exp.scenario,
              "operator": exp.operator_spec.describe(),
              "duration_s": exp.duration, "seed": exp.seed, "dt_s": exp.dt,
              "netem": args.netem}
    if args.mcap == "" and not args.out:
        raise InputError("--mcap", "PATH", "give a file (sim --mcap PATH) or a run folder (--out DIR)")
    if args.out:
        write_run(args.out, "sim", config, res.metrics,
                  {"master": res.rec_m, "slave": res.rec_s}, res.delays, exp.dt)
    mcap = None
    if args.mcap is not None:
        from ..observe.mcap_export import export_run, write_mcap
        if args.out:       # the folder just written, as `report --mcap` converts it
            mcap = export_run(args.out, args.mcap or None)
        else:
            from ..observe.recording import delays_structured, run_texts
            mcap = write_mcap(args.mcap, {"master": res.rec_m, "slave": res.rec_s},
                              delays_structured(res.delays, exp.dt), dt=exp.dt,
                              **run_texts("sim", config, res.metrics))
    if args.json:
        print_json({"config": config, "metrics": res.metrics}
                    | ({"mcap": mcap} if mcap is not None else {}))
    else:
        from rich.console import Console
        from ..model.metrics import headline
        h = headline(res.metrics)
        Console(stderr=False).print(
            f"[bold]{config['controller']}[/] {exp.profile.name} {exp.scenario} "
            f"{exp.duration:g} s: " + ", ".join(f"{k}={v:.4g}" for k, v in h.items()))
    return 0


def cmd_paper(args) -> int:
    from pathlib import Path
    from ..paper import markdown_table, rich_table, run_paper
    from rich.console import Console
    err = Console(stderr=True)
    # the shipped sweep spec teleop_net/data/paper_sweep.toml, on the sweep machinery
    from ..limits import check_seed
    from ..paper import check_update_target, gravity_policies, update_file
    gravity_policies(args.gravity)   # bad input before anything runs
    if args.update:
        check_update_target(args.update, args.gravity)
    rows = run_paper(_duration(args.duration), check_seed(args.seed, "--seed"), workers=args.workers,
                     scheduler=args.scheduler, out=args.out, show_progress=True,
                     gravity=args.gravity)
    md = markdown_table(rows)
    if args.update:
        done = update_file(args.update, rows)
        err.print(f"updated {args.update}: the generated table(s) of gravity {', '.join(done)}")
    if args.out:
        out = Path(args.out)
        (out / "paper.md").write_text(md + "\n")
        if not getattr(args, "no_figures", False):   # teleop_net.observe.report per run folder
            from rich.progress import Progress
            from ..observe.report import make_report
            with Progress(console=err, transient=True) as pb:
                task = pb.add_task("figures", total=len(rows))
                for r in rows:
                    make_report(r["run_dir"], progress=False)
                    pb.advance(task)
    if args.json:
        print_json({"rows": [{k: r[k] for k in ("experiment", "profile", "scenario", "controller",
                                                 "gravity", "headline", "metrics")} for r in rows]})
    elif args.markdown:
        print(md)
    else:
        Console().print(rich_table(rows))
    return 0


def cmd_sweep(args) -> int:
    """``sweep SPEC.toml`` runs a sweep; ``sweep report RESULTS`` plots one."""
    from .sweep import report as cli_report, run as cli_run
    if args.target == "report":
        if not args.results:
            raise InputError("sweep report", "RESULTS", "give a results file or sweep folder")
        summary = cli_report(args)
    elif args.results:
        raise InputError("sweep", args.results, "unexpected argument (sweep SPEC.toml [flags])")
    else:
        summary = cli_run(args)
    if args.json:
        print_json(summary)
    return 0


def cmd_profiles(args) -> int:
    from ..model.profiles import load_profile, profile_from_spec, profile_stats, shipped_names, write_profile
    if args.action == "list":
        rows = []
        for name in shipped_names():
            st = profile_stats(load_profile(name))
            rows.append({"name": name, **st})
        if args.json:
            print_json({"profiles": rows})
        else:
            for r in rows:
                print(r["name"], {k: (round(v, 4) if isinstance(v, float) else v)
                                  for k, v in r.items() if k != "name"})
    elif args.action == "show":
        if not args.spec:
            raise InputError("profiles show", "NAME", "give a profile name, path or spec")
        p = profile_from_spec(args.spec)
        st = profile_stats(p)
        if args.json:
            print_json({"name": p.name, "source": p.source, **st})
        else:
            print(p.name, p.source, st)
    elif args.action == "generate":
        if not args.spec or not args.output:
            raise InputError("profiles generate", "SPEC/-o", "give a generator spec and -o FILE")
        p = profile_from_spec(args.spec)
        write_profile(p, args.output)
        print(args.output, file=sys.stderr)
    return 0


def cmd_warm(args) -> int:
    from ..runtime.warm import warm
    summary = warm(jobs=args.jobs)
    if args.json:
        print_json(summary)
    else:
        print(f"kernels warm: {summary['compiled']} compiled in {summary['seconds']:.1f} s, "
              f"cache {summary['cache_dir']}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="teleop-net", description=__doc__,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("sim", help="lockstep simulation of one experiment")
    _add_experiment_flags(p)
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("paper", help="the seed's four experiments with their baselines")
    p.add_argument("--duration", default="20")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.add_argument("--markdown", action="store_true", help="print the table as markdown")
    p.add_argument("--gravity", default="on",
                   help="gravity policy of every controller: on (model-based compensation, the "
                        "default) | off (none) | both (side by side)")
    p.add_argument("--update", default=None, metavar="FILE",
                   help="rewrite FILE's generated tables in place (docs/findings.md: its "
                        "'<!-- begin generated: ... -->' regions of the policies run)")
    p.add_argument("--out", default=None, help="write paper.md and one run folder per row")
    p.add_argument("--no-figures", action="store_true", help="with --out: skip the report figures")
    p.add_argument("--workers", type=int, default=None,
                   help="sweep workers (default: all cores; 0: in this process)")
    p.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a running dask scheduler")
    p.set_defaults(func=cmd_paper)

    p = sub.add_parser("sweep", help="many lockstep experiments from a TOML spec on dask "
                                     "(sweep SPEC.toml | sweep report RESULTS)")
    p.add_argument("target", help="SPEC.toml, or 'report'")
    p.add_argument("results", nargs="?", help="report: results file or sweep folder")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: all cores; 0: in this process)")
    p.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of a running dask scheduler")
    p.add_argument("--out", default=None, help="sweep folder (default sweeps/<spec name>); "
                                               "report: figures folder (default RESULTS/report)")
    p.add_argument("--dry-run", action="store_true", help="count and time estimate only")
    p.add_argument("--yes", action="store_true", help="run a sweep of any size")
    p.add_argument("--batch", type=int, default=None, help="experiments per dask task")
    p.add_argument("--format", choices=["parquet", "csv"], default=None,
                   help="results format (default parquet; csv where pyarrow is absent)")
    p.add_argument("--retry-failed", action="store_true", help="rerun rows with an error")
    p.add_argument("--keep-runs", action="store_true", help="write OUT/runs/<exp_id> run folders")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--metric", action="append", default=None, help="report: metric (repeatable)")
    p.add_argument("--x", default=None, help="report: axis along x")
    p.add_argument("--y", default=None, help="report: axis along y")
    p.add_argument("--agg", default="mean", choices=["mean", "median", "min", "max"],
                   help="report: over the other swept axes")
    p.add_argument("--where", action="append", default=None, metavar="COLUMN=VALUE",
                   help="report: only these rows (repeatable; a column repeated: any of its values)")
    p.add_argument("--by", action="append", default=None, metavar="COLUMN",
                   help="report: one panel per value (at most two: panel rows, panel columns)")
    p.add_argument("--bound", action="store_true",
                   help="report: draw the envelope's (1+H)Ainf per round trip bound on maps over "
                        "in.op_speed_rad_s and in.rtt_s (spec: describe = true)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("profiles", help="list, show or generate delay profiles")
    p.add_argument("action", choices=["list", "show", "generate"])
    p.add_argument("spec", nargs="?", help="name, path or generator spec (e.g. sine,mean=0.6)")
    p.add_argument("-o", "--output", help="CSV to write (generate)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_profiles)

    p = sub.add_parser("warm", help="compile the kernels now (first run on a machine), "
                                    "so that later commands start at once")
    p.add_argument("--jobs", type=int, default=2,
                   help="processes compiling at once on an empty cache (default 2)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_warm)

    _add_runtime_commands(sub)
    return parser


def _add_runtime_commands(sub) -> None:
    """Real-time roles, launcher, dashboard, report (teleop_net.cli.runtime)."""
    from ..net import certs
    from . import conduct as conduct_cli, runtime as runtime_cli
    runtime_cli.add_commands(sub, _add_experiment_flags)
    conduct_cli.add_commands(sub)
    certs.add_commands(sub)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from ..runtime.warm import CompileProgress
    try:
        with CompileProgress():
            return int(args.func(args) or 0)
    except InputError as err:
        print(f"teleop-net: {err}", file=sys.stderr)
        return err.exit_status
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
