"""The local run registry: which run is live on this host, and how to attach to it.

``teleop-net run`` (and ``conduct``) register each run in its folder and point
``<runs>/latest`` at it, so that a second terminal attaches with no flags
(``teleop-net dash``, ``teleop-net report``)::

    runs/<id>/launcher.json   the run's entry (below), written when the run starts,
                              rewritten with ``ended_at`` and ``ok`` when it ends
    runs/latest               symlink to the newest run folder (relative: ``latest -> <id>``)

Entry fields: ``run_id``, ``key_base`` (``<prefix>/<run_id>``, the keys of the run),
``endpoint`` (the zenoh endpoint a client connects to: the hub the roles connect to),
``listen`` (the hub's listen endpoints), ``site`` (absolute path of the site file the run's
roles use; null for the embedded default site), ``run_dir``, ``pid`` and ``pid_start``
(the launcher's process and its start time in clock ticks since boot, from
``/proc/<pid>/stat``, so a reused pid is not taken for the launcher), ``started_at`` and
``ended_at`` (Unix time, ``ended_at`` null while running), ``ok``, ``by`` (``run`` or
``conduct``), ``login`` (``{"user": "dash", "password_file": PATH}``: how a client logs
in to a run with per-run credentials, a path to a 0600 file, never the password; null for
a site without ``[auth]`` password files). A run is *live* while its entry has no
``ended_at`` and its launcher process exists. A launcher killed by SIGKILL leaves an
entry without ``ended_at``: its dead pid marks it stale.

Nothing here touches zenoh; :func:`site_of` gives the site to open a session with.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError

ENTRY = "launcher.json"
LATEST = "latest"
DEFAULT_RUNS_DIR = "runs"


@dataclass(frozen=True)
class RunEntry:
    """One registered run (the fields of ``launcher.json``, see the module docstring)."""

    run_id: str
    key_base: str
    endpoint: str | None
    listen: tuple[str, ...]
    site: str | None
    run_dir: str
    pid: int
    pid_start: int | None
    started_at: float
    ended_at: float | None = None
    ok: bool | None = None
    by: str = "run"
    login: dict | None = None   # {"user", "password_file"} of the dash role, or None
    path: str = ""              # the entry file (not written)

    def to_json(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "path"}
        d["listen"] = list(self.listen)
        return d


# ---- processes ---------------------------------------------------------------------------

def _proc_start(pid: int) -> int | None:
    """Start time of ``pid`` in clock ticks since boot (Linux ``/proc``), None elsewhere."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(stat[stat.rindex(")") + 2:].split()[19])
    except (ValueError, IndexError):
        return None


def pid_alive(pid: int, start: int | None = None) -> bool:
    """The process ``pid`` exists (and, when ``start`` is given and ``/proc`` can tell,
    started at ``start``: the same process, not a reused pid)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass                      # exists, another user's
    if start is not None:
        now = _proc_start(pid)
        if now is not None and now != start:
            return False
    return True


def is_live(e: RunEntry) -> bool:
    """Registered as running and its launcher process is still there."""
    return e.ended_at is None and pid_alive(e.pid, e.pid_start)


# ---- writing -----------------------------------------------------------------------------

def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)        # readers see the old or the new file, never half of one


def _point_latest(runs_dir: Path, run_dir: Path) -> None:
    """``runs_dir/latest -> run_dir`` (relative when inside), replaced atomically."""
    link = runs_dir / LATEST
    try:
        target = os.path.relpath(run_dir.resolve(), runs_dir.resolve())
    except ValueError:
        target = str(run_dir.resolve())
    tmp = runs_dir / f".{LATEST}.{os.getpid()}.tmp"
    try:
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        os.symlink(target, tmp)
        os.replace(tmp, link)
    except OSError:              # no symlinks here (some file systems): the entries suffice
        try:
            tmp.unlink()
        except OSError:
            pass


def endpoint_of(site) -> tuple[str | None, tuple[str, ...]]:
    """``(endpoint, listen)``: where a client of ``site`` connects (the dashboard role's
    first connect endpoint, else the hub's, i.e. the link's, first listen endpoint), and
    the link's listen endpoints."""
    _, listen, _ = site.role("link")
    if not listen and site.role("router")[0] == "router":   # the hub is a router
        listen = site.role("router")[1]
    _, _, connect = site.role("dash")
    ep = connect[0] if connect else (listen[0] if listen else None)
    return ep, tuple(listen)


def register(run_dir, site, site_path=None, *, by: str = "run") -> RunEntry:
    """Register a starting run: write ``run_dir/launcher.json`` and point
    ``<parent>/latest`` at ``run_dir``. ``site_path``: the file the roles read the site
    from (None: the embedded default site with ``site.run_id``)."""
    run_dir = Path(run_dir)
    ep, listen = endpoint_of(site)
    from ..config import role_credentials, role_password_file
    user, pw_file = role_credentials(site, "dash")[0], role_password_file(site, "dash")
    login = {"user": user, "password_file": pw_file} if pw_file is not None else None
    e = RunEntry(login=login, run_id=site.run_id,
                 key_base=f"{site.key_prefix}/{site.run_id}", endpoint=ep,
                 listen=listen, site=str(Path(site_path).resolve()) if site_path else None,
                 run_dir=str(run_dir.resolve()), pid=os.getpid(), pid_start=_proc_start(os.getpid()),
                 started_at=time.time(), by=by, path=str(run_dir / ENTRY))
    _write_json(run_dir / ENTRY, e.to_json())
    _point_latest(run_dir.parent, run_dir)
    return e


def mark_ended(e: RunEntry, ok: bool | None) -> RunEntry:
    """Rewrite the entry with ``ended_at`` (now) and ``ok``; the run is no longer live."""
    import dataclasses
    e = dataclasses.replace(e, ended_at=time.time(), ok=ok)
    try:
        _write_json(Path(e.path), e.to_json())
    except OSError:              # the folder went away under us: nothing to mark
        pass
    return e


def attach_hint(e: RunEntry, runs_dir=None) -> str:
    """The one line the launcher prints on stderr: how to attach to this run."""
    rd = Path(runs_dir) if runs_dir is not None else Path(e.run_dir).parent
    flag = "" if _same_dir(rd, Path(DEFAULT_RUNS_DIR)) else f" --runs-dir {rd}"
    return (f"attach: teleop-net dash{flag}   (zenoh endpoint {e.endpoint}, run id {e.run_id}, "
            f"keys {e.key_base}/**)")


def _same_dir(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


# ---- reading -----------------------------------------------------------------------------

def read_entry(path) -> RunEntry:
    """Read one ``launcher.json``; :class:`InputError` naming the file and field if bad."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(str(path), ENTRY, "missing: not a registered run") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(str(path), ENTRY, f"unreadable ({err})") from None
    if not isinstance(d, dict):
        raise InputError(str(path), ENTRY, "expected a JSON object")

    def get(k, types, optional=False):
        v = d.get(k)
        if v is None and optional:
            return None
        if isinstance(v, bool) and bool not in types or not isinstance(v, types):
            raise InputError(str(path), k, f"missing or of the wrong type ({type(v).__name__})")
        return v
    listen = d.get("listen") or []
    if not isinstance(listen, list) or not all(isinstance(x, str) for x in listen):
        raise InputError(str(path), "listen", "expected a list of endpoint strings")
    return RunEntry(run_id=get("run_id", (str,)), key_base=get("key_base", (str,)),
                    endpoint=get("endpoint", (str,), True), listen=tuple(listen),
                    site=get("site", (str,), True), run_dir=get("run_dir", (str,)),
                    pid=get("pid", (int,)), pid_start=get("pid_start", (int,), True),
                    started_at=float(get("started_at", (int, float))),
                    ended_at=(None if d.get("ended_at") is None
                              else float(get("ended_at", (int, float)))),
                    ok=get("ok", (bool,), True), by=str(d.get("by", "run")),
                    login=get("login", (dict,), True), path=str(path))


def entries(runs_dir=DEFAULT_RUNS_DIR) -> list[RunEntry]:
    """Every readable entry under ``runs_dir``, newest start first (unreadable ones are
    skipped: a half-deleted folder must not stop an attach to another run)."""
    runs_dir = Path(runs_dir)
    out = []
    if not runs_dir.is_dir():
        return out
    for p in runs_dir.glob(f"*/{ENTRY}"):
        if p.parent.name == LATEST:
            continue
        try:
            out.append(read_entry(p))
        except InputError:
            continue
    return sorted(out, key=lambda e: e.started_at, reverse=True)


def _ago(t: float) -> str:
    s = max(0.0, time.time() - t)
    return f"{s:.0f} s ago" if s < 120 else f"{s / 60:.0f} min ago" if s < 7200 else f"{s / 3600:.1f} h ago"


def _why_stale(e: RunEntry) -> str:
    when = time.strftime("%H:%M:%S", time.localtime(e.started_at))
    if e.ended_at is not None:
        return (f"run {e.run_id} (started {when}) ended {_ago(e.ended_at)}"
                + ("" if e.ok is None else f", ok={str(e.ok).lower()}"))
    return (f"run {e.run_id} (started {when}) is stale: its launcher (pid {e.pid}) is gone "
            "without ending it (killed?)")


NO_RUN_HINT = "start one with 'teleop-net run', or pass --site FILE"


def resolve_live(runs_dir=DEFAULT_RUNS_DIR, run_id: str | None = None) -> tuple[RunEntry, list[RunEntry]]:
    """The newest live run under ``runs_dir`` (or the run ``run_id``) and the other live
    ones. :class:`InputError` (one line, exit 2) when there is none: naming the newest
    entry and why it is not live (ended, or its launcher died), or the folder when no run
    is registered there."""
    runs_dir = Path(runs_dir)
    if run_id is not None:
        p = runs_dir / run_id / ENTRY
        e = read_entry(p)
        if not is_live(e):
            raise InputError(str(p), "pid" if e.ended_at is None else "ended_at",
                             f"{_why_stale(e)}; {NO_RUN_HINT}")
        return e, []
    es = entries(runs_dir)
    live = [e for e in es if is_live(e)]
    if live:
        return live[0], live[1:]
    if not es:
        raise InputError(str(runs_dir), ENTRY, f"no run registered here; {NO_RUN_HINT}")
    e = es[0]
    raise InputError(e.path, "pid" if e.ended_at is None else "ended_at",
                     f"{_why_stale(e)}; no live run in {runs_dir}; {NO_RUN_HINT}")


def site_of(e: RunEntry):
    """The site to open a session for the run of ``e`` (its file, else the embedded
    default, with the entry's run id)."""
    from .. import config
    if e.site is not None:
        if not Path(e.site).is_file():
            raise InputError(e.path, "site", f"{e.site}: the run's site file is gone")
        site = config.load_site(e.site)
    else:
        site = config.default_site()
    if site.run_id != e.run_id:
        site = config.with_overrides(site, run_id=e.run_id, where=e.path)
    return site


def newest_run_dir(runs_dir=DEFAULT_RUNS_DIR) -> tuple[Path, list[RunEntry]]:
    """The newest run folder under ``runs_dir`` that holds merged recordings
    (``meta.json``), for ``teleop-net report`` with no RUN_DIR; also the live runs newer
    than it (still recording). Newest by the registered start time, else by the folder's
    ``meta.json`` time. :class:`InputError` when there is none."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise InputError(str(runs_dir), "RUN_DIR", "no runs folder here; give RUN_DIR")
    started = {Path(e.run_dir).name: e for e in entries(runs_dir)}
    cands = []
    for d in runs_dir.iterdir():
        if d.name == LATEST or d.name.startswith(".") or not d.is_dir():
            continue
        meta = d / "meta.json"
        e = started.get(d.name)
        if meta.is_file():
            cands.append((e.started_at if e else meta.stat().st_mtime, d))
    if not cands:
        raise InputError(str(runs_dir), "RUN_DIR", "no run folder with recordings (meta.json) "
                         "here; give RUN_DIR")
    t, d = max(cands)
    newer_live = [e for e in started.values() if e.started_at > t and is_live(e)]
    return d, newer_live


def attach_site(site_file=None, run_id: str | None = None, runs_dir=DEFAULT_RUNS_DIR):
    """The site ``teleop-net dash`` watches: ``(site, entry, other_live)``.

    With ``site_file``: that site (``run_id`` overriding its own), no entry. Without: the
    newest live run registered under ``runs_dir`` (the run ``run_id`` when given).
    ``run_id`` with no entry under ``runs_dir`` falls back to the embedded default site
    with that run id (roles started by hand with the default site). :class:`InputError`
    (one line) when no live run is found.
    """
    from .. import config
    if site_file is not None:
        site = config.load_site(site_file)
        if run_id is not None:
            site = config.with_overrides(site, run_id=run_id)
        return site, None, []
    if run_id is not None and not (Path(runs_dir) / run_id / ENTRY).exists():
        return config.with_overrides(config.default_site(), run_id=run_id), None, []
    e, others = resolve_live(runs_dir, run_id)
    return site_of(e), e, others


class LiveWatch:
    """``done()`` turns true once the run of ``e`` is no longer live (checked at most every
    ``every_s`` seconds: it reads the entry file and probes the launcher's pid)."""

    def __init__(self, e: RunEntry, every_s: float = 1.0):
        self.e, self.every_s, self._next, self._done = e, every_s, 0.0, False

    def done(self) -> bool:
        now = time.monotonic()
        if not self._done and now >= self._next:
            self._next = now + self.every_s
            try:
                self._done = not is_live(read_entry(self.e.path))
            except InputError:
                self._done = True
        return self._done
