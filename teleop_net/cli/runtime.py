"""Subcommands of the real-time runtime: ``master``, ``slave``, ``link``, ``run``, ``router``.

Each role takes ``--site FILE`` (default: the embedded one-host site); experiment flags
override the site's ``[experiment]`` table.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..errors import InputError


def _site(args):
    from .. import config
    site = config.load_site(args.site) if args.site else config.default_site()
    exp = {"controller": getattr(args, "controller", None), "profile": getattr(args, "profile", None),
           "scenario": getattr(args, "scenario", None), "seed": getattr(args, "seed", None),
           "operator": getattr(args, "operator", None)}
    if getattr(args, "duration", None) is not None:
        try:
            d = float(args.duration)
        except ValueError:
            raise InputError("--duration", str(args.duration), "is not a number of seconds") from None
        from ..limits import check_duration
        exp["duration_s"] = check_duration(d, "--duration", str(args.duration))
    if getattr(args, "seed", None) is not None:
        from ..limits import check_seed
        check_seed(args.seed, "--seed")
    exp = {k: v for k, v in exp.items() if v is not None}
    netem = getattr(args, "netem", None)
    return config.with_overrides(site, run_id=getattr(args, "run_id", None), experiment=exp,
                                 link={"netem": netem} if netem is not None else None)


def _experiment(site):
    from ..model.experiment import make_experiment
    e = site.experiment
    return make_experiment(e.controller, e.profile, e.scenario, e.duration_s, e.seed,
                           operator=e.operator)


def link_netem(site):
    """The link's :class:`~teleop_net.model.netem.NetemSpec` (None: pure profile replay): the
    site's ``[link] netem`` with its ``[link] order``; an ``order`` word in the netem string
    itself wins."""
    from dataclasses import replace
    from ..model.netem import NetemSpec, parse_netem
    text = site.link.netem
    netem = parse_netem(text, where="--netem / [link] netem") if text else None
    if text and "order" in text.lower().split():
        return netem
    if site.link.order == "fifo":
        return netem
    return replace(netem if netem is not None else NetemSpec(), order=site.link.order)


def _out_dir(args, site) -> Path:
    return Path(args.out) if args.out else Path(site.record_dir) / site.run_id


def cmd_role(args) -> int:
    from ..runtime.node import NodeOptions, run_node
    site = _site(args)
    exp = _experiment(site)
    opts = NodeOptions(out_dir=_out_dir(args, site), sched_fifo=site.realtime.sched_fifo and not args.no_fifo,
                       priority=site.realtime.priority, spin_s=site.realtime.spin_us * 1e-6,
                       affinity=site.realtime.affinity,
                       watchdog_s=(args.watchdog_ms if args.watchdog_ms is not None else 100.0) * 1e-3)
    summary = run_node(args.command, site, exp, opts)
    if args.json:
        from .output import print_json
        print_json(summary)
    return 0


def bridge_rules(args, site, profile=None):
    """The bridge's rules: each ``--bridge`` (with ``--profile``/``--netem``, or the site's
    profile and ``[link]`` netem), then the site's ``[[bridge]]`` tables; loops refused."""
    from ..net.keys import check_rules, parse_rule
    from ..runtime.bridge import BridgeRule
    from ..model.netem import parse_netem
    from ..model.profiles import profile_from_spec
    rules = []
    for text in args.bridge or ():
        src, dst = parse_rule(text, "--bridge")
        rules.append(BridgeRule(src, dst))
    rules += list(site.bridge)
    check_rules(rules, "--bridge / [[bridge]]")
    out = []
    for r in rules:
        if not isinstance(r, BridgeRule):   # a [[bridge]] table: its own profile and netem
            netem = parse_netem(r.netem, where=f"[[bridge]] {r.label} netem") if r.netem else None
            pspec = r.profile or (netem.profile if netem and netem.profile else site.experiment.profile)
        else:
            netem = link_netem(site)
            pspec = profile or (netem.profile if netem and netem.profile else site.experiment.profile)
        out.append((r, profile_from_spec(pspec), netem))
    return out


def cmd_bridge(args, site, profile=None) -> int:
    from ..runtime.bridge import run_bridge
    rules = bridge_rules(args, site, profile)
    seed = site.experiment.seed if args.seed is None else args.seed
    duration = None if args.duration is None else site.experiment.duration_s
    summary = run_bridge(site, rules, int(seed), duration_s=duration,
                         sched_fifo=site.realtime.sched_fifo and not args.no_fifo,
                         priority=site.realtime.link_fifo_priority())
    if args.json:
        from .output import print_json
        print_json(summary)
    else:
        for r in summary["rules"]:
            c = r["counters"]
            print(f"{r['src']} => {r['dst']}: " + ", ".join(f"{k} {v}" for k, v in c.items()
                                                            if not k.startswith("bytes")))
    return 0


def cmd_link(args) -> int:
    from ..runtime.link import LinkOptions, run_link
    from ..model.profiles import profile_from_spec
    if args.bridge:   # --profile: any profile spec (generators too), for the --bridge rules
        profile, args.profile = args.profile, None
        return cmd_bridge(args, _site(args), profile)
    site = _site(args)
    if site.bridge:
        return cmd_bridge(args, site)
    netem = link_netem(site)
    prof = profile_from_spec(netem.profile if netem and netem.profile else site.experiment.profile)
    seed = netem.seed if netem and netem.seed is not None else site.experiment.seed
    opts = LinkOptions(out_dir=_out_dir(args, site), duration_s=site.experiment.duration_s,
                       sched_fifo=site.realtime.sched_fifo and not args.no_fifo,
                       priority=site.realtime.link_fifo_priority(),
                       poll_s=site.link.poll_us * 1e-6,
                       join=args.join or args.t_start_wall is not None,
                       t_start_wall=args.t_start_wall)
    summary = run_link(site, prof, netem, int(seed), opts)
    if args.json:
        from .output import print_json
        print_json(summary)
    return 0


def cmd_router(args) -> int:
    from ..net import transport
    site = _site(args)
    try:
        transport.run_router(site)
    except KeyboardInterrupt:
        pass
    return 0


def cmd_run(args) -> int:
    from ..runtime.launcher import LocalRun, run_local
    text = "20" if args.duration is None else args.duration
    try:
        d = float(text)
    except ValueError:
        raise InputError("--duration", text, "is not a number of seconds") from None
    from ..limits import check_duration
    check_duration(d, "--duration", text)
    if args.mcap and Path(args.mcap).is_dir():
        raise InputError("--mcap", args.mcap, "is a folder: give a file path")
    req = LocalRun(controller=args.controller, profile=args.profile, scenario=args.scenario,
                   duration=d, seed=args.seed, netem=args.netem, operator=args.operator,
                   site=args.site, run_id=args.run_id, runs_dir=args.runs_dir,
                   faults=tuple(args.fault), restart_link_at=args.restart_link_at,
                   no_fifo=args.no_fifo, watchdog_ms=args.watchdog_ms,
                   dash=not args.no_dash and not args.json and sys.stdout.isatty(),
                   mcap=args.mcap)
    summary = run_local(req)
    if args.json:
        from .output import print_json
        print_json(summary)
    else:
        _print_summary(summary)
    return run_exit_status(summary)


def run_exit_status(summary: dict) -> int:
    """0: completed and faithful; 3: completed but not faithful (the reason on stderr);
    1: a role failed or the run was interrupted."""
    if summary.get("ok"):
        return 0
    fid = summary.get("fidelity") or {}
    if summary.get("completed") and not fid.get("faithful", True):
        print(f"teleop-net run: {fid.get('reason')}", file=sys.stderr)
        return 3
    return 1


def cmd_calibrate(args) -> int:
    from ..runtime.fidelity import calibrate
    if not args.seconds > 0:
        raise InputError("--seconds", str(args.seconds), "must be > 0")
    if args.cpu is not None and hasattr(os, "sched_getaffinity") \
            and args.cpu not in os.sched_getaffinity(0):
        raise InputError("--cpu", str(args.cpu), "not a CPU this process may run on "
                         f"({', '.join(map(str, sorted(os.sched_getaffinity(0))))})")
    start_wall = None
    if args.start_file:
        # the canary of a run: wait for the launcher's start.json, start on its instant
        import time
        f, t_end = Path(args.start_file), time.monotonic() + args.start_timeout
        while not f.exists():
            if time.monotonic() > t_end:
                raise InputError(args.start_file, "t_start_wall",
                                 f"no start file within {args.start_timeout:g} s")
            time.sleep(0.01)
        time.sleep(0.01)   # written in one call, but not atomically
        try:
            start_wall = float(json.loads(f.read_text())["t_start_wall"])
        except (ValueError, KeyError, TypeError, OSError) as e:
            raise InputError(args.start_file, "t_start_wall", f"unreadable: {e}") from None
    st = calibrate(float(args.seconds), args.spin_us * 1e-6, not args.no_fifo, args.priority,
                   start_wall=start_wall, lateness_out=args.lateness_out, cpu=args.cpu)
    if args.json:
        from .output import print_json
        print_json(st)
    else:
        print(f"bare 1 kHz loop, {st['ticks']} ticks: misses {st['misses']} "
              f"({100 * st['miss_frac']:.2f} %), lateness p50 {st['lateness_p50_us']:.0f} us, "
              f"p99 {st['lateness_p99_us']:.0f} us, max {st['lateness_max_us']:.0f} us, "
              f"SCHED_FIFO {st['sched_fifo']}")
    return 0


def _print_summary(s: dict) -> None:
    from rich.console import Console
    from rich.table import Table
    c = Console()
    m = s.get("metrics", {})
    t = Table(title=f"teleop-net run {s['run_id']}  ->  {s['run_dir']}")
    t.add_column("metric")
    t.add_column("value", justify="right")

    def worst(k):
        v = m.get(k)
        return f"{max(v):.3f}" if isinstance(v, list) else "-"
    rows = [
        ("e_ps rms / max [rad] (2nd half)", f"{worst('e_ps_rms_rad_2nd_half')} / {worst('e_ps_max_rad_2nd_half')}"),
        ("e_ts rms [N m] (2nd half)", worst("e_ts_rms_Nm_2nd_half")),
        ("min observed P* (cm, cs, m, s)", ", ".join(_e1(m.get(k)) for k in
                                                     ("min_P_cm_star", "min_P_cs_star", "min_P_m_star", "min_P_s_star"))),
        ("PC active (cm, cs, m, s)", ", ".join(f"{m.get(k, 0):.2f}" for k in
                                               ("active_frac_cm", "active_frac_cs", "active_frac_m", "active_frac_s"))),
    ]
    for role in ("master", "slave", "link"):
        if f"{role}_lateness_p99_us" in m:
            rows.append((f"{role} lateness p50 / p99 [us], misses",
                         f"{m[f'{role}_lateness_p50_us']:.0f} / {m[f'{role}_lateness_p99_us']:.0f}, {m[f'{role}_misses']}"))
    if m.get("link_delay_error_p99_ms") is not None:
        rows.append(("link delay error p50 / p99 [ms]",
                     f"{m['link_delay_error_p50_ms']:.3f} / {m['link_delay_error_p99_ms']:.3f}"))
    for item in s.get("timeline", []):
        if item["what"] in ("start",) or (item["what"] == "exit" and not item.get("code")):
            continue
        if item["what"] == "gone" and item["t_s"] >= float(s.get("duration_s") or 1e9):
            continue
        extra = {k: v for k, v in item.items() if k not in ("t_s", "who", "what")}
        rows.append((f"{item['t_s']:8.3f} s  {item['who']}",
                     item["what"] + (f" {json.dumps(extra)}" if extra else "")))
    for role in ("master", "slave"):
        rs = (s.get("roles") or {}).get(role) or {}
        if rs.get("rx_delay_error_p99_ms") is not None:
            rows.append((f"{role} sees delays off by p99 / max [ms], late",
                         f"{rs['rx_delay_error_p99_ms']:.3f} / {rs['rx_delay_error_max_ms']:.3f}, "
                         f"{rs.get('rx_late', 0)}"))
    cal = (s.get("fidelity") or {}).get("calibration")
    if cal:
        rows.append(("bare loop (1 s before) lateness p50 / p99 [us], misses",
                     f"{cal['lateness_p50_us']:.0f} / {cal['lateness_p99_us']:.0f}, {cal['misses']}"))
    can = (s.get("fidelity") or {}).get("canary")
    if can:
        rows.append((f"bare loops beside the run ({len(can.get('per_cpu') or [1])}, one per CPU) "
                     "lateness p50 / p99 [us], misses",
                     f"{can['lateness_p50_us']:.0f} / {can['lateness_p99_us']:.0f}, {can['misses']}"))
        for role in ("master", "slave"):
            f = ((s.get("fidelity") or {}).get("roles") or {}).get(role) or {}
            if "misses_own" in f:
                rows.append((f"{role} misses: shared with that loop / its own",
                             f"{f['misses_shared']} / {f['misses_own']}"))
    rows.append(("exit codes", json.dumps(s.get("exit_codes"))))
    fid = s.get("fidelity") or {}
    rows.append(("faithful", "yes" if fid.get("faithful") else fid.get("reason", "?")))
    rows.append(("ok", str(s.get("ok"))))
    for k, v in rows:
        t.add_row(k, v)
    c.print(t)


def _e1(v) -> str:
    """A power for the summary table: ``-`` where undefined (null/NaN: no controlled port)."""
    if not isinstance(v, (int, float)) or v != v:
        return "-"
    return f"{v:.1e}"


def add_commands(sub, add_experiment_flags) -> None:
    for role in ("master", "slave"):
        p = sub.add_parser(role, help=f"run the {role} role (one process, 1 kHz)")
        p.add_argument("--site", default=None, help="site TOML (default: embedded one-host site)")
        p.add_argument("--run-id", default=None)
        p.add_argument("--controller", default=None)
        p.add_argument("--scenario", default=None)
        p.add_argument("--operator", default=None, help="operator model spec (sim --help)")
        p.add_argument("--duration", default=None)
        p.add_argument("--seed", type=int, default=None)
        p.add_argument("--out", default=None, help="recording folder (default runs/<run-id>)")
        p.add_argument("--no-fifo", action="store_true", help="do not try SCHED_FIFO")
        p.add_argument("--watchdog-ms", type=float, default=None,
                       help="safe state when no sample arrives for this long (0: off; default 100)")
        p.add_argument("--json", action="store_true")
        p.set_defaults(func=cmd_role)

    p = sub.add_parser("link", help="run the netem-like link between master and slave")
    p.add_argument("--site", default=None)
    p.add_argument("--run-id", default=None)
    p.add_argument("--profile", default=None)
    p.add_argument("--netem", default=None, help='netem-style spec, e.g. "delay 600ms 100ms 25%% loss 1%%"')
    p.add_argument("--duration", default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", default=None)
    p.add_argument("--no-fifo", action="store_true")
    p.add_argument("--join", action="store_true",
                   help="join a run already going (restart of the link): take its start "
                        "instant from OUT/start.json instead of waiting for the start message")
    p.add_argument("--t-start-wall", type=float, default=None, metavar="UNIX_S",
                   help="with --join: the run's start instant (wall clock, seconds)")
    p.add_argument("--bridge", action="append", default=[], metavar="'SRC=>DST'",
                   help="bridge mode (repeatable; also the site's [[bridge]] tables): delay any "
                        "zenoh traffic on the key expression SRC through --profile/--netem and "
                        "republish it under the prefix DST (demo/**=>delayed/ maps demo/a/b to "
                        "delayed/a/b); runs until --duration or Ctrl-C, no teleoperation link")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_link)

    from .probe import add_command as add_probe
    add_probe(sub)

    p = sub.add_parser("router", help="a zenoh router (Python session in router mode)")
    p.add_argument("--site", default=None)
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("run", help="the main job: link, slave and master on this host")
    add_experiment_flags(p)
    p.set_defaults(duration=None)
    p.add_argument("--site", default=None, help="site TOML (default: embedded one-host site)")
    p.add_argument("--run-id", default=None)
    p.add_argument("--runs-dir", default=None, help="parent of the run folder (default: runs)")
    p.add_argument("--no-dash", action="store_true", help="no live dashboard")
    p.add_argument("--no-fifo", action="store_true")
    p.add_argument("--watchdog-ms", type=float, default=None)
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable): stop:ROLE@S[:DUR] (SIGSTOP at S s, "
                        "SIGCONT DUR s later, default 0.5), kill:ROLE@S, restart:link@S")
    p.add_argument("--restart-link-at", type=float, default=None, metavar="S",
                   help="kill the link S s into the run and start a new one that joins it")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("calibrate", help="a bare 1 kHz loop: what this machine holds now")
    p.add_argument("--seconds", type=float, default=1.0)
    p.add_argument("--spin-us", type=int, default=200)
    p.add_argument("--priority", type=int, default=80)
    p.add_argument("--no-fifo", action="store_true")
    p.add_argument("--json", action="store_true")
    p.add_argument("--start-file", default=None, metavar="START_JSON",
                   help="wait for a run's start.json and start on its t_start_wall (the "
                        "canary beside a run: the roles' tick grid)")
    p.add_argument("--start-timeout", type=float, default=300.0, metavar="S",
                   help="with --start-file: give up after S s (300)")
    p.add_argument("--lateness-out", default=None, metavar="NPY",
                   help="save each tick's lateness [ns] there")
    p.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="pin the loop to CPU N (a run's canaries: one per CPU)")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("dash", help="live dashboard of a running job (until Ctrl-C)")
    p.add_argument("--site", default=None,
                   help="site TOML (default: the newest live 'teleop-net run' registered "
                        "in --runs-dir, runs/<id>/launcher.json)")
    p.add_argument("--run-id", default=None,
                   help="run id (default: the site's); without --site: that registered run "
                        "(or, if none is registered, the embedded default site with this id)")
    p.add_argument("--runs-dir", default=None,
                   help="where 'teleop-net run' registers its runs (default: runs)")
    p.add_argument("--until-telemetry", type=float, default=None, metavar="SECONDS",
                   help="no screen: wait until master, slave and link have sent telemetry "
                        "(at most SECONDS), print what was seen, exit (0: all three seen)")
    p.add_argument("--json", action="store_true",
                   help="with --until-telemetry: print it as one JSON object")
    p.add_argument("--wait", type=float, default=10.0, metavar="SECONDS",
                   help="keep trying this long to reach a run's router that is not up yet "
                        "(a run just started; default 10)")
    p.set_defaults(func=cmd_dash)

    p = sub.add_parser("report", help="PNG figures and summary.md of a run or sim folder")
    p.add_argument("run_dir", metavar="RUN_DIR", nargs="?", default=None,
                   help="a 'run' or 'sim --out' folder (default: the newest run folder "
                        "with recordings in --runs-dir)")
    p.add_argument("--runs-dir", default=None, help="where to look without RUN_DIR (default: runs)")
    p.add_argument("--out", default=None, help="where to write (default RUN_DIR/report)")
    p.add_argument("--csv", action="store_true", help="also write master/slave/delays.csv")
    p.add_argument("--mcap", action="store_true",
                   help="instead of the figures: convert the folder to MCAP (Foxglove, "
                        "PlotJuggler), RUN_DIR/recording.mcap or -o PATH")
    p.add_argument("-o", "--output", default=None, metavar="PATH",
                   help="with --mcap: the MCAP file to write")
    p.add_argument("--json", action="store_true",
                   help="with --mcap: print the export summary as one JSON object")
    p.set_defaults(func=cmd_report)


def cmd_dash(args) -> int:
    from ..observe import dashboard
    from ..runtime import runs
    if args.until_telemetry is not None and not args.until_telemetry > 0:
        raise InputError("--until-telemetry", str(args.until_telemetry), "must be > 0 seconds")
    if not args.wait >= 0:
        raise InputError("--wait", str(args.wait), "must be >= 0 seconds")
    site, entry, others = runs.attach_site(args.site, args.run_id,
                                           args.runs_dir or runs.DEFAULT_RUNS_DIR)
    ep = entry.endpoint if entry else runs.endpoint_of(site)[0]
    print(f"dash: run {site.run_id}, zenoh endpoint {ep}, keys {site.key_prefix}/{site.run_id}/**"
          + (f" (registered in {entry.path})" if entry else "")
          + (f"; also live: {', '.join(e.run_id for e in others)}" if others else ""),
          file=sys.stderr)
    if args.until_telemetry is None:
        watch = runs.LiveWatch(entry) if entry else None
        dashboard.run_dash(site, done_fn=watch.done if watch else None,
                           connect_wait_s=args.wait)
        if watch and watch.done():
            print(f"dash: run {site.run_id} ended", file=sys.stderr)
        return 0
    snap = dashboard.watch_until_telemetry(site, args.until_telemetry,
                                               connect_wait_s=args.wait)
    rep = dashboard.snapshot_report(snap)
    missing = [r for r, v in rep["roles"].items() if not v["n_msgs"]]
    rep.update(run_id=site.run_id, endpoint=ep, registry=entry.path if entry else None,
               ok=not missing)
    if args.json:
        from .output import print_json
        print_json(rep)
    else:
        from rich.console import Console
        Console().print(dashboard.render_compact(snap))
    if missing:
        print(f"dash: no telemetry from {', '.join(missing)} within {args.until_telemetry:g} s",
              file=sys.stderr)
    return 0 if not missing else 1


def cmd_report(args) -> int:
    from ..observe.report import make_report
    if not args.mcap:
        for flag, given in (("-o/--output", args.output is not None), ("--json", args.json)):
            if given:
                raise InputError("report", flag, "only with --mcap")
    elif args.csv:
        raise InputError("report", "--csv", "not with --mcap (--mcap writes the MCAP file only)")
    if args.run_dir is None:
        from ..runtime import runs
        d, newer_live = runs.newest_run_dir(args.runs_dir or runs.DEFAULT_RUNS_DIR)
        args.run_dir = str(d)
        print(f"report: {d} (the newest run folder with recordings"
              + (f"; still running: {', '.join(e.run_id for e in newer_live)}" if newer_live else "")
              + ")", file=sys.stderr)
    if args.mcap:
        from ..observe.mcap_export import export_run
        summary = export_run(args.run_dir, args.output)
        if args.json:
            from .output import print_json
            print_json(summary)
        else:
            print(summary["path"])
        return 0
    if args.csv:
        from ..observe.recording import export_csv
        for path in export_csv(args.run_dir, args.out):
            print(path)
    for path in make_report(args.run_dir, args.out):
        print(path)
    return 0
