"""Per-run secrets of the one-host run: every role logs in as itself, strangers not at all.

``teleop-net run`` on the loopback hub topology of the default site (``sites/local.toml``:
no ``[auth]``, no ``[tls]``) secures each run with fresh credentials:

- :func:`make` draws one password per role (``secrets.token_urlsafe``, 192 bits) and writes
  them to a private folder *outside* the run folder: ``$XDG_RUNTIME_DIR/teleop-net/`` when
  that exists (a per-user tmpfs), else the system temp folder; the folder is made by
  ``tempfile.mkdtemp`` (mode 0700) and every file is created 0600 (``O_EXCL``): ``<role>.pw``
  (one line, that role's password) and ``users.txt`` (the usrpwd dictionary, ``role:password``
  per line). The launcher removes the folder when the run ends.
- :func:`secure_local` turns the site into the router topology of ``two_host_router.toml`` on
  loopback: the launcher's own session is the ``router`` on the hub endpoint, holding the
  dictionary and the per-role access-control policy (:mod:`teleop_net.net.acl`); link,
  master, slave and dashboards are clients of it that listen nowhere and log in as
  themselves. The site handed to the roles (``runs/<id>/site.toml``) names the files, never
  a password (``[auth] password_file = ".../{role}.pw"``), and a client reads only its own
  role's file (``teleop_net.config``): the dictionary goes only to the accepting session.

So a process that lacks the run's credentials (another user, or one that was not handed
them) cannot open a session with the run at all; a login as one role can do only what
that role may (a ``dash`` login cannot put samples), and the router is the single place
that checks both. Nothing here touches zenoh.
"""

from __future__ import annotations

import os
import secrets
import shutil
import tempfile
from pathlib import Path

from ..config import ROLES, SiteConfig, with_overrides

DICTIONARY = "users.txt"
PASSWORD_BYTES = 24      # token_urlsafe(24): 32 characters, 192 bits


def _base() -> Path | None:
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg and os.path.isdir(xdg) and os.access(xdg, os.W_OK | os.X_OK):
        d = Path(xdg) / "teleop-net"
        d.mkdir(mode=0o700, exist_ok=True)
        return d
    return None      # tempfile.gettempdir()


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


def make(run_id: str, roles=ROLES) -> Path:
    """A fresh private folder (0700) with ``<role>.pw`` for each role and the dictionary
    ``users.txt`` (files 0600); returns it. Each role's user name is the role's."""
    folder = Path(tempfile.mkdtemp(prefix=f"teleop-net-{run_id}-", dir=_base()))
    pws = {r: secrets.token_urlsafe(PASSWORD_BYTES) for r in roles}
    for r, pw in pws.items():
        _write_private(folder / f"{r}.pw", pw + "\n")
    _write_private(folder / DICTIONARY, "".join(f"{r}:{pw}\n" for r, pw in pws.items()))
    return folder


def remove(folder: Path | None) -> None:
    """Delete a folder made by :func:`make` (the run is over; nothing else can log in)."""
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def is_open_local(site: SiteConfig) -> bool:
    """The loopback hub topology of the default site with no authentication of its own:
    the run :func:`secure_local` applies to."""
    hub = site.roles.link.listen or ()
    return (site.auth is None and site.tls is None and not site.acl.enabled
            and len(hub) == 1 and hub[0].startswith("tcp/127.0.0.1:"))


def secure_local(site: SiteConfig, folder: Path) -> SiteConfig:
    """The site of a one-host run secured by the credentials in ``folder``: the router
    (the launcher) on the hub endpoint with the dictionary and ACL, every other role a
    client logging in as itself (module docstring)."""
    hub = site.roles.link.listen[0]
    client = {"mode": "client", "listen": [], "connect": [hub]}
    roles = {r: dict(client) for r in ROLES if r != "router"}
    roles["router"] = {"mode": "router", "listen": [hub], "connect": []}
    return with_overrides(
        site, where="teleop-net run", zenoh={"mode": "client", "listen": [], "connect": [hub]},
        roles=roles, acl={"enabled": True},
        auth={"user": "{role}", "password_file": str(folder / "{role}.pw"),
              "dictionary_file": str(folder / DICTIONARY)})
