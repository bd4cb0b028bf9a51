"""``teleop-net conduct``: start and watch a run whose roles were started elsewhere.

The roles (``teleop-net link|slave|master``) run in other processes, containers or hosts
with the same site and run id and write their recordings into one shared folder; the
conductor waits for their liveliness tokens, sends the common start, waits until every
token is gone, merges the folder into metrics and writes ``<out>/summary.json``
(:func:`teleop_net.runtime.launcher.conduct`). Exit status 0 iff the run is ok, 1 if not, 2 on
bad input (as every subcommand). Used by the ``conductor`` service of
``docker/compose.yaml``. The run is registered like a launcher's (``<out>/launcher.json``,
``<out>/../latest``: :mod:`teleop_net.runtime.runs`), so ``teleop-net dash`` on the same host
attaches with no flags.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ..errors import InputError

ROLE_FILES_WAIT_S = 10.0


def _wait_role_summaries(run_dir: Path, roles, timeout_s: float) -> list[str]:
    """A role writes ``<role>.summary.json`` just after its session (and liveliness token)
    is gone, so the conductor may see the tokens go before the files exist: wait for
    them. Returns the roles still missing after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        missing = [r for r in roles if not (run_dir / f"{r}.summary.json").exists()]
        if not missing or time.monotonic() >= deadline:
            return missing
        time.sleep(0.1)


def cmd_conduct(args) -> int:
    from ..runtime import launcher
    from .runtime import _experiment, _site

    site = _site(args)
    exp = _experiment(site)            # validates controller/profile/scenario before waiting
    netem = site.link.netem
    if netem:
        from ..model.netem import parse_netem
        parse_netem(netem, where="--netem / [link] netem")
    run_dir = Path(args.out) if args.out else Path(site.record_dir) / site.run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    if args.alive_timeout <= 0:
        raise InputError("--alive-timeout", str(args.alive_timeout), "must be > 0 seconds")
    from ..runtime import runs
    entry = runs.register(run_dir, site, args.site, by="conduct")   # for `teleop-net dash`
    print(runs.attach_hint(entry), file=sys.stderr)
    try:
        summary = launcher.conduct(site, exp, run_dir, netem=netem,
                                   alive_timeout_s=float(args.alive_timeout),
                                   attach=launcher.attach_info(entry))
    except BaseException:
        runs.mark_ended(entry, False)
        raise
    missing = _wait_role_summaries(run_dir, launcher.ROLES, args.files_timeout)
    if any(summary.get("roles", {}).get(r) is None for r in launcher.ROLES if r not in missing) \
            or "metrics" not in summary:
        # merged too early (files still being written when the tokens went): merge again
        summary.update(launcher.merge_run(run_dir, exp, site, netem))
    summary["roles_missing"] = missing
    from ..runtime.fidelity import verdict
    summary["completed"] = bool(not summary.get("interrupted") and "metrics" in summary
                                and not missing)
    summary["fidelity"] = verdict(summary.get("roles"), site.realtime)
    summary["ok"] = summary["completed"] and summary["fidelity"]["faithful"]
    if args.mcap is not None:
        summary["mcap"] = launcher.export_mcap(run_dir, args.mcap or None)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    runs.mark_ended(entry, summary["ok"])
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        m = summary.get("metrics", {})
        keys = ("min_P_cm_star", "min_P_cs_star", "min_P_m_star", "min_P_s_star",
                "e_ps_rms_rad_2nd_half")
        print(f"conduct {site.run_id}: ok={summary['ok']} -> {run_dir / 'summary.json'}"
              + "".join(f"\n  {k} = {m[k]}" for k in keys if k in m)
              + (f"\n  missing role summaries: {', '.join(missing)}" if missing else ""),
              file=sys.stderr)
    from .runtime import run_exit_status
    return run_exit_status(summary)


def add_commands(sub) -> None:
    p = sub.add_parser("conduct", help="start and watch roles running elsewhere (containers, "
                                       "hosts), merge their shared run folder")
    p.add_argument("--site", default=None, help="site TOML (default: embedded one-host site)")
    p.add_argument("--run-id", default=None, help="the roles' run id (default: the site's)")
    p.add_argument("--out", default=None,
                   help="the run folder the roles write into (default <record_dir>/<run-id>)")
    p.add_argument("--controller", default=None)
    p.add_argument("--profile", default=None)
    p.add_argument("--scenario", default=None)
    p.add_argument("--duration", default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--netem", default=None, help="the link's netem spec (recorded only)")
    p.add_argument("--alive-timeout", type=float, default=120.0,
                   help="seconds to wait for every role's liveliness token (default 120)")
    p.add_argument("--files-timeout", type=float, default=ROLE_FILES_WAIT_S,
                   help="seconds to wait for the roles' summaries after their tokens are gone")
    p.add_argument("--mcap", nargs="?", const="", default=None, metavar="PATH",
                   help="after the merge, write the run as MCAP: PATH or OUT/recording.mcap")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=cmd_conduct)
