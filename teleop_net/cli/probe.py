"""``teleop-net probe``: the command line of :mod:`teleop_net.runtime.probe` (flags checked
here, at the edge: one line and exit status 2 for bad input)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..errors import InputError
from ..runtime.probe import OFFSETS, VIAS, ProbeOptions, raw_path_for, run_probe, run_responder
from ..runtime.rtloop import log
from .output import print_json

MAX_PACKETS = 3_600_000     # per direction (1 h at 1 kHz): the tables stay ~200 MB
LIMITS = {"--duration": (0.1, 3600.0), "--rate": (1.0, 10000.0),
          "--resolution": (0.001, 10.0), "--window": (0.05, 600.0), "--timeout": (0.1, 3600.0)}


def number(flag: str, text) -> float:
    """``text`` as a float within :data:`LIMITS` of ``flag``; one line otherwise."""
    lo, hi = LIMITS[flag]
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise InputError(flag, str(text), "is not a number") from None
    if not lo <= v <= hi:   # (also nan)
        raise InputError(flag, str(text), f"must be within {lo:g} .. {hi:g}")
    return v


def check_out_path(flag: str, text: str) -> Path:
    """A file path we can write: not a directory, in an existing writable directory."""
    p = Path(text)
    if not text or p.is_dir():
        raise InputError(flag, text or "(empty)", "is a directory, not a file to write")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(flag, text, f"no such directory {parent}")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise InputError(flag, text, "not writable")
    return p


def add_command(sub) -> None:
    p = sub.add_parser("probe", help="capture a path's one-way delays into a delay profile "
                                     "(both ends; --respond: the slave end)")
    p.add_argument("--site", default=None, help="site TOML (default: the embedded one-host site)")
    p.add_argument("--run-id", default=None, help="key space <prefix>/<run-id>/probe (default: the site's)")
    p.add_argument("--duration", default="10", help="seconds of probing (default 10)")
    p.add_argument("-o", "--out", default=None, help="profile CSV to write (t_s,T1_s,T2_s)")
    p.add_argument("--raw", default=None, help="raw samples CSV (default OUT with .raw.csv)")
    p.add_argument("--rate", default="1000", help="probe packets per second per direction")
    p.add_argument("--resolution", default="0.01", help="profile bin [s] (median per bin)")
    p.add_argument("--window", default="1", help="min-RTT window of the offset estimate [s]")
    p.add_argument("--via", default="direct", choices=VIAS,
                   help="direct: the raw zenoh path; link: through the site's running link")
    p.add_argument("--offset", default="auto", choices=OFFSETS,
                   help="clock offset the one-way delays use (auto: zero on one host, else ntp)")
    p.add_argument("--respond", action="store_true", help="be the slave end (on the slave's host)")
    p.add_argument("--no-spawn", action="store_true",
                   help="wait for a slave end started elsewhere even on a one-host site")
    p.add_argument("--timeout", default=None,
                   help="wait this long for the other end [s] (default 10; --respond: 300)")
    p.add_argument("--no-fifo", action="store_true", help="do not try SCHED_FIFO")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_probe)


def cmd_probe(args) -> int:
    from .. import config
    site = config.load_site(args.site) if args.site else config.default_site()
    if args.run_id is not None:
        site = config.with_overrides(site, run_id=args.run_id)
    if site.acl.enabled:   # the generated policy (teleop_net.acl) allows the run's keys only
        raise InputError(site.source, "[acl] enabled", "the run's access-control policy allows "
                         "no probe traffic; probe with the site without [acl] (TLS may stay)")
    timeout = number("--timeout", args.timeout if args.timeout is not None
                     else ("300" if args.respond else "10"))
    fifo = site.realtime.sched_fifo and not args.no_fifo
    if args.respond:
        summary = run_responder(site, timeout, fifo)
        log("probe", f"slave end done: sent {summary['sent']}, received {summary['received']}")
        if args.json:
            print_json(summary)
        return 0
    if args.out is None:
        raise InputError("-o", "(missing)", "give the profile CSV to write (-o out.csv)")
    out = check_out_path("-o", args.out)
    raw = check_out_path("--raw", args.raw) if args.raw else raw_path_for(out)
    if args.raw is None:
        check_out_path("-o", str(raw))
    opts = ProbeOptions(duration_s=number("--duration", args.duration),
                        rate_hz=number("--rate", args.rate),
                        resolution_s=number("--resolution", args.resolution),
                        window_s=number("--window", args.window), via=args.via,
                        offset=args.offset, timeout_s=timeout, spawn=not args.no_spawn,
                        sched_fifo=fifo, out=out, raw=raw)
    if opts.resolution_s > opts.duration_s:
        raise InputError("--resolution", args.resolution, "is longer than --duration")
    if opts.rate_hz * opts.duration_s > MAX_PACKETS:
        raise InputError("--duration", args.duration, f"x --rate {args.rate} is more than "
                         f"{MAX_PACKETS} probe packets per direction")
    s = run_probe(site, opts)
    if args.json:
        print_json(s)
    else:
        ntp = s["offset_ntp_ms"]
        print(f"probe ({s['via']}): m2s p50 {s['m2s'].get('delay_p50_ms', float('nan')):.3f} ms, "
              f"s2m p50 {s['s2m'].get('delay_p50_ms', float('nan')):.3f} ms, offset "
              f"{s['offset_mode']} (ntp estimate "
              f"{'none' if ntp is None else f'{ntp:.3f} ms'}), lost "
              f"{s['m2s']['lost']} / {s['s2m']['lost']} -> {s.get('out')}, {s.get('raw')}")
    if not s["faithful"]:   # written all the same; as `teleop-net run`, exit 3 and say why
        print(f"teleop-net probe: not faithful: {s['reason']}", file=sys.stderr)
        return 3
    return 0
