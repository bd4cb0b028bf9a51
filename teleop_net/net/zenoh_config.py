"""A role's zenoh session config, built from a site (:mod:`teleop_net.config`): mode,
endpoints, scouting, TLS (``[tls]``), user/password login (``[auth]``), the access policy
(``[acl]``, :mod:`teleop_net.net.acl`) and ``[zenoh.raw]`` merged last. Plain dicts and JSON:
:mod:`teleop_net.net.transport` hands the JSON to zenoh.
"""

from __future__ import annotations

import json

from ..config import (
    ROLES, SiteConfig, deep_merge, role_credentials, role_password_file, role_tls,
)
from ..errors import InputError
from .acl import acl_policy, load_policy_file


def role_users(site: SiteConfig) -> dict:
    """Each role's usrpwd user name (None without ``[auth]``): the ACL's subjects."""
    return {role: role_credentials(site, role)[0] for role in ROLES}


def _read_password(site: SiteConfig, path: str) -> str:
    try:
        with open(path, encoding="utf-8") as f:
            pw = f.read().rstrip("\r\n")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(site.source, "auth.password_file", f"{path}: cannot read ({e})") from None
    if not pw or "\n" in pw:
        raise InputError(site.source, "auth.password_file",
                         f"{path}: expected one line, the password")
    return pw


def _security_dict(site: SiteConfig, role: str, mode: str) -> dict:
    out: dict = {}
    t = site.tls
    if t is not None:
        cert, key = role_tls(site, role)
        tls = {"root_ca_certificate": t.root_ca, "enable_mtls": t.mtls,
               "verify_name_on_connect": t.verify_name_on_connect}
        if cert is not None and key is not None:
            tls.update(listen_certificate=cert, listen_private_key=key)
            if t.mtls:
                tls.update(connect_certificate=cert, connect_private_key=key)
        out["transport"] = {"link": {"tls": tls}}
    a = site.auth
    if a is not None:
        user, pw = role_credentials(site, role)
        pw_file = role_password_file(site, role)
        if pw is None and pw_file is not None:
            pw = _read_password(site, pw_file)
        dictionary = a.dictionary_file if mode != "client" else None   # clients: own login only
        usrpwd = {k: val for k, val in (("user", user), ("password", pw),
                                        ("dictionary_file", dictionary)) if val is not None}
        if usrpwd:
            out.setdefault("transport", {})["auth"] = {"usrpwd": usrpwd}
    if site.acl.enabled and (mode == "router" or (t is not None and t.mtls)):
        # usrpwd identities are only known to the side that accepts a connection (the
        # connecting side authenticates, the acceptor does not): without mTLS, only a
        # router (which every client connects to) can enforce the policy.
        out["access_control"] = (load_policy_file(site.acl.policy_file, where=site.source)
                                 if site.acl.policy_file else acl_policy(site, role_users(site)))
    return out


# The transmission queue of the samples' priority (REAL_TIME), in batches. Samples are
# express (one batch each) with congestion control BLOCK, so zenoh's default of 2 means a
# third put waits for zenoh's tx thread to send the first: on a loaded 2-core machine that
# thread (an ordinary one, behind three SCHED_FIFO loops) is often late, and the 1 kHz loop
# stalled in put for up to 17 ms (p999 3 ms, BENCHMARKS.md). 16, zenoh's largest, lets a
# loop run 16 ticks ahead of its tx thread before it waits.
TX_QUEUE_REAL_TIME = 16


def zenoh_config_dict(site: SiteConfig, role: str) -> dict:
    """The zenoh config of ``role``'s session as a dict (see :func:`zenoh_config_json`):
    mode, endpoints, scouting, the samples' tx queue (:data:`TX_QUEUE_REAL_TIME`), then
    ``transport.link.tls`` ([tls]), ``transport.auth.usrpwd`` ([auth]) and
    ``access_control`` ([acl]), then ``[zenoh.raw]`` deep-merged last."""
    mode, listen, connect = site.role(role)
    base = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": site.zenoh.multicast_scouting}},
        "transport": {"link": {"tx": {"queue": {"size": {"real_time": TX_QUEUE_REAL_TIME}}}}},
    }
    base = deep_merge(base, _security_dict(site, role, mode))
    return deep_merge(base, site.zenoh.raw)


def zenoh_config_json(site: SiteConfig, role: str) -> str:
    """JSON (valid JSON5) for ``zenoh.Config.from_json5``: mode, endpoints, scouting, raw."""
    return json.dumps(zenoh_config_dict(site, role), indent=1, sort_keys=True)
