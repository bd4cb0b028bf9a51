"""Zenoh access-control policy of a run, generated from the site and its key expressions.

``[acl] enabled = true`` in a site puts :func:`acl_policy` (or the ``[acl] policy_file``)
into every role's ``access_control`` config (:func:`teleop_net.net.zenoh_config.zenoh_config_dict`).

Identities: each role is a *subject* matched by its certificate's common name (``CN=<role>``,
as ``teleop-net certs`` makes them; needs ``[tls] mtls = true``) and/or by its usrpwd user
name (``[auth]``). Default permission ``deny``; with ``P = <prefix>/<run>``, *ingress*
(what a session accepts from a remote) is allowed only as follows:

=========  ==========================================================================
subject    may send (put) / declare
=========  ==========================================================================
master     put ``P/m2s/tx``
slave      put ``P/s2m/tx``
link       put ``P/m2s/rx``, ``P/s2m/rx``, ``P/m2s/ahead``, ``P/s2m/ahead``
dash       put ``P/control`` (the launcher/conductor publishes control as ``dash``)
every role put ``P/telemetry/<own role>``; liveliness token ``P/alive/<own role>``;
           queryable + reply ``P/status/<own role>``; subscribers, liveliness
           subscribers and queries anywhere under ``P/**``; liveliness replies
           ``P/alive/<own role>``
router     everything under ``P/**`` (it forwards for others)
=========  ==========================================================================

*Egress* of every message type under ``P/**`` is allowed towards the role subjects (the
receiving side decides). Anything else (unknown identities, keys outside ``P``) is denied.

Where it is enforced: by the session that *receives* a message, on its ingress, against
the identity of the directly connected remote. In the peer topologies (``two_host_tls_*``)
peers do not forward for each other (Zenoh 1.x), so every message a role receives comes
straight from its origin and every role's own session is the enforcement point: the
slave itself drops a ``P/m2s/ahead`` (or ``rx``) put from anything but the link, before the node sees
it. Through a router, clients see only the router (trusted: forwards everything); the
router's own session then enforces the per-role rules on what clients send it, so the
router must run with the same ``[acl]``.

usrpwd identities (``[auth]`` without mTLS) are known only to the side that *accepts* a
connection (the connecting side authenticates, the acceptor does not), so they cannot
protect a peer mesh: then only a ``router``-mode session gets the policy
(:func:`teleop_net.net.zenoh_config.zenoh_config_dict`), i.e. use the router topology
(``two_host_router.toml`` plus ``[auth]``/``[acl]``), where every role is a client of the
router and the router is the single enforcement point.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from ..errors import InputError

_ROLE_SUBJECTS = ("master", "slave", "link", "dash", "router")
_ALL_MSGS = ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
             "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def acl_policy(site, users: dict) -> dict:
    """The ``access_control`` config (a dict, zenoh 1.x schema) for ``site``'s run;
    ``users``: each role's usrpwd user name or None
    (:func:`teleop_net.net.zenoh_config.role_users`)."""
    from .keys import Keys

    k = Keys.of(site)
    certs = site.tls is not None and site.tls.mtls
    subjects, rules, policies = [], [], []
    for role in _ROLE_SUBJECTS:
        subj: dict = {"id": f"role_{role}"}
        if certs:
            subj["cert_common_names"] = [role]
        user = users.get(role)
        if user is not None:
            subj["usernames"] = [user]
        subjects.append(subj)

    def rule(rid, messages, keys, flows=("ingress",)):
        rules.append({"id": rid, "messages": list(messages), "flows": list(flows),
                      "permission": "allow", "key_exprs": list(keys)})
        return rid

    every = [s["id"] for s in subjects]
    policies.append({"id": "all_roles", "subjects": every, "rules": [
        rule("egress_run", _ALL_MSGS, [k.all], flows=("egress",)),
        rule("subscribe_query_run", ["declare_subscriber", "declare_liveliness_subscriber",
                                     "query", "liveliness_query"], [k.all]),
    ]})
    sample_puts = {"master": [k.m2s_tx], "slave": [k.s2m_tx], "link": [k.m2s_rx, k.s2m_rx, k.m2s_ahead, k.s2m_ahead],
                   "dash": [k.control]}
    for role in _ROLE_SUBJECTS:
        if role == "router":
            ids = [rule("router_forwards", _ALL_MSGS, [k.all])]
        else:
            ids = [rule(f"{role}_put", ["put"], [k.telemetry(role), *sample_puts.get(role, [])]),
                   rule(f"{role}_alive", ["liveliness_token"], [k.alive(role)]),
                   rule(f"{role}_status", ["declare_queryable", "reply"], [k.status(role)]),
                   rule(f"{role}_alive_reply", ["reply"], [k.alive(role)])]
        policies.append({"id": f"{role}_own", "subjects": [f"role_{role}"], "rules": ids})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def load_policy_file(path: str | Path, *, where: str = "[acl] policy_file") -> dict:
    """A custom ``access_control`` table from a JSON, JSON5 (``.json5``) or TOML (``.toml``)
    file (the table itself or a config holding it as ``access_control``), checked by
    zenoh's own config parser; :class:`InputError` naming the file and why when it does
    not parse. ``enabled`` is forced true (``[acl] enabled`` is the switch)."""
    p = Path(path)
    what = "acl.policy_file"
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(where, what, f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(where, what, f"{p}: cannot read ({e})") from None
    if p.suffix == ".toml":
        try:
            d = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise InputError(str(p), what, f"not a TOML policy: {e}") from None
        if "access_control" in d and len(d) == 1:
            d = d["access_control"]
        d = _via_zenoh(json.dumps(d), p, what)
    else:
        try:
            d = json.loads(text)
        except ValueError:
            d = None
        if isinstance(d, dict) and "access_control" in d and len(d) == 1:
            d = d["access_control"]
        d = _via_zenoh(json.dumps(d) if d is not None else text, p, what,
                       whole=text if d is None else None)
    d["enabled"] = True        # [acl] enabled is the switch
    return d


def _via_zenoh(text: str, p: Path, what: str, whole: str | None = None) -> dict:
    """Let zenoh parse (JSON5) and type-check the table as ``access_control`` (or, with
    ``whole``, first try it as a whole zenoh config with an ``access_control`` key)."""
    import zenoh
    if whole is not None and "access_control" in whole:
        try:
            c = zenoh.Config.from_json5(whole)
            return json.loads(c.get_json("access_control"))
        except Exception:  # noqa: BLE001: not a whole config; try it as the table
            pass
    try:
        c = zenoh.Config.from_json5("{access_control: " + text + "\n}")
        d = json.loads(c.get_json("access_control"))
    except zenoh.ZError as e:
        why = " ".join(str(e).split())
        raise InputError(str(p), what, f"not a valid zenoh access_control policy: {why}") from None
    except Exception as e:  # noqa: BLE001: zenoh raises other types for bad syntax
        why = " ".join(str(e).split())
        raise InputError(str(p), what, f"does not parse: {why}") from None
    if not isinstance(d, dict):
        raise InputError(str(p), what, "not a table")
    return d
