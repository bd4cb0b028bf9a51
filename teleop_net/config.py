"""Site configuration: defaults -> site TOML -> CLI overrides, as frozen dataclasses.

A *site* says where the processes of one run live and how their zenoh sessions find each
other (``sites/*.toml``, see ``sites/README.md``). It is read and validated once, at the
edge (:func:`load_site`); everything after that trusts it. Errors are
:class:`~teleop_net.errors.InputError` naming the file (and line for TOML syntax), the
field as a dotted path and the reason.

Schema (every table and field optional except ``name``; unknown ones are errors)::

    name = "local"               # str
    run_id = "default"           # one key-expression chunk: teleop/<run_id>/...
    key_prefix = "teleop"        # key-expression prefix (may contain '/')
    record_dir = "runs"          # where run folders go

    [zenoh]                      # defaults for every role
    mode = "peer"                # peer | client | router
    listen = ["tcp/127.0.0.1:0"] # endpoints: tcp|udp|tls|quic/HOST:PORT
    connect = ["tcp/127.0.0.1:7447"]
    multicast_scouting = false
    [zenoh.raw]                  # extra zenoh config (JSON5 schema), deep-merged last

    [roles.<master|slave|link|dash|router>]   # per-role mode/listen/connect overrides
    [roles.<role>.tls]  cert, key (paths)     # per-role certificate (overrides [tls])
    [roles.<role>.auth] user, password        # per-role credentials (overrides [auth])
    [tls]         root_ca, cert, key (paths; cert/key may contain "{role}"),
                  mtls (bool, false), verify_name_on_connect (bool, true)
    [auth]        user ("{role}" allowed), password or password_file (path, "{role}"
                  allowed: the file holds that role's password), dictionary_file (path,
                  required): every role has its own password (two roles sharing one are
                  refused); the dictionary goes only to sessions that accept connections
    [acl]         enabled (bool, false), policy_file (path: JSON, JSON5 or TOML)

Paths are relative to the site file's folder. Certificate, key and dictionary files are
checked when a role's session is opened (:func:`check_files`, naming the file, field and
path), so a host holds only the keys of the roles it runs.
    [experiment]  controller, profile, scenario (str), duration_s (float > 0), seed (int >= 0),
                  operator (str: sine,... | push,... | moves,... | file:PATH; absent = the
                  scenario's: sine for free, push for contact)
    [link]        netem (str, netem-style spec; absent = none), order (str), poll_us
                  (int, 0 or 50..5000: 0 = plan each arrival as it comes, the default;
                  > 0 = poll arrivals on this grid [us], the earlier design)
    [[bridge]]    src (key expression), dst (key prefix), profile (spec), netem (spec):
                  one rule of ``teleop-net link`` in bridge mode (teleop_net.runtime.bridge)
    [realtime]    sched_fifo (bool), spin_us (int, 0..999), priority (int, 1..99),
                  canary (bool, true: a bare loop per CPU beside a one-host run's roles),
                  affinity (bool, false: master loop on the 1st CPU, slave on the 2nd),
                  link_priority (int, 0..99; 0: priority - 1, or + 5 with a spin);
                  fidelity tolerances (teleop_net.runtime.fidelity): max_miss_frac (0.05),
                  max_lateness_p99_ms (20), max_delay_error_p99_ms (1), max_late_frac (0.001)
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import InputError

ROLES = ("master", "slave", "link", "dash", "router")
MODES = ("peer", "client", "router")
DEFAULT_SITE_RESOURCE = "local.toml"

_ENDPOINT_RE = re.compile(
    r"(?P<proto>tcp|udp|tls|quic)/"
    r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.\-]*[A-Za-z0-9])?)"
    r":(?P<port>[0-9]{1,5})"
    r"(?:[?#]\S*)?\Z")
_CHUNK_RE = re.compile(r"[A-Za-z0-9_\-.]+\Z")
_BARE_KEY_RE = re.compile(r"[A-Za-z0-9_\-]+\Z")
_RUN_ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._\-]{0,63}\Z")   # no '/', not '.' or '..'

MAX_RAW_DEPTH = 32    # nesting of [zenoh.raw] tables/arrays (zenoh's own config is < 10 deep)


# ---- dataclasses ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ZenohConf:
    """Zenoh session settings shared by all roles (per-role overrides in :class:`RoleConf`)."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    raw: dict = field(default_factory=dict, hash=False)  # extra zenoh JSON5 config; read-only


@dataclass(frozen=True)
class RoleTls:
    """A role's own certificate (overrides ``[tls] cert/key``)."""

    cert: str | None = None
    key: str | None = None


@dataclass(frozen=True)
class RoleAuth:
    """A role's own credentials (override ``[auth] user/password``)."""

    user: str | None = None
    password: str | None = None


@dataclass(frozen=True)
class RoleConf:
    """Overrides for one role's session; ``None`` inherits :class:`ZenohConf`."""

    mode: str | None = None
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    tls: RoleTls | None = None
    auth: RoleAuth | None = None


@dataclass(frozen=True)
class TlsConf:
    """TLS for ``tls/`` (and ``quic/``) endpoints. ``cert``/``key`` may contain ``{role}``.
    With ``mtls`` both ends present a certificate: the remote's CN is its identity for
    the access-control policy (``teleop_net.net.acl``)."""

    root_ca: str | None = None
    cert: str | None = None
    key: str | None = None
    mtls: bool = False
    verify_name_on_connect: bool = True


@dataclass(frozen=True)
class AuthConf:
    """Zenoh user/password authentication (``transport.auth.usrpwd``). ``user`` may
    contain ``{role}``; each role's password is ``password`` (per role in ``[roles.<role>.auth]``)
    or the contents of ``password_file`` (``{role}`` filled in, read when the session opens,
    so a site file need not hold secrets); ``dictionary_file`` (lines ``user:password``, one
    per role) lists who may connect to a session that accepts connections (router, peer)."""

    user: str | None = None
    password: str | None = None
    password_file: str | None = None    # path ("{role}" allowed): the role's password, read on use
    dictionary_file: str | None = None


@dataclass(frozen=True)
class AclConf:
    """Zenoh access control: the policy generated from the site (``teleop_net.net.acl``) or
    the one in ``policy_file`` (the ``access_control`` table, JSON/JSON5/TOML)."""

    enabled: bool = False
    policy_file: str | None = None


@dataclass(frozen=True)
class RolesConf:
    master: RoleConf = RoleConf()
    slave: RoleConf = RoleConf()
    link: RoleConf = RoleConf()
    dash: RoleConf = RoleConf()
    router: RoleConf = RoleConf()


@dataclass(frozen=True)
class ExperimentConf:
    """What to run; plain values, validated by the experiment code (registries)."""

    controller: str = "proposed"
    profile: str = "slow_varying"
    scenario: str = "free"
    duration_s: float = 20.0
    seed: int = 0
    operator: str | None = None   # operator model spec (teleop_net.model.operators); None: the scenario's


@dataclass(frozen=True)
class LinkConf:
    netem: str | None = None   # netem-style spec (teleop_net.model.netem); None: no impairment
    order: str = "fifo"        # delivery order policy (teleop_net.model.netem.ORDERS)
    poll_us: int = 0           # 0: arrivals planned as they come; > 0: polled on this grid [us]


@dataclass(frozen=True)
class BridgeConf:
    """A ``[[bridge]]`` rule (:class:`teleop_net.runtime.bridge.BridgeRule`'s fields)."""

    src: str
    dst: str
    profile: str | None = None   # None: the site's experiment profile
    netem: str | None = None

    @property
    def label(self) -> str:
        return f"{self.src}=>{self.dst}/"


@dataclass(frozen=True)
class RealtimeConf:
    sched_fifo: bool = True    # try SCHED_FIFO (falls back with a warning when not permitted)
    spin_us: int = 0           # busy-wait this long before each deadline [us] (0: sleep only)
    priority: int = 80         # SCHED_FIFO priority, 1..99
    canary: bool = True        # one-host run: a bare loop per CPU beside the roles, whole run
    affinity: bool = False     # pin the master's loop thread to the first CPU, the slave's to
    #                            the second (the link, zenoh's threads, the canary: free)
    link_priority: int = 0     # the link's SCHED_FIFO priority; 0: priority - 1 (spin_us 0),
    #                            else priority + 5 (it must preempt the sides' spin-waits)

    def link_fifo_priority(self) -> int:
        """The link's (and a probe end's) SCHED_FIFO priority."""
        if self.link_priority:
            return self.link_priority
        return max(1, self.priority - 1) if self.spin_us == 0 else min(99, self.priority + 5)
    # fidelity tolerances (teleop_net.runtime.fidelity): a run beyond any of them is not faithful
    max_miss_frac: float = 0.05          # ticks started more than one period late, per side
    max_lateness_p99_ms: float = 20.0    # 99th percentile of a side's tick lateness [ms]
    max_delay_error_p99_ms: float = 1.0  # receiving loop: consuming tick - due, p99 [ms]
    max_late_frac: float = 0.001         # samples that reached a side after they were due


@dataclass(frozen=True)
class SiteConfig:
    name: str
    run_id: str = "default"
    key_prefix: str = "teleop"
    zenoh: ZenohConf = ZenohConf()
    roles: RolesConf = RolesConf()
    experiment: ExperimentConf = ExperimentConf()
    link: LinkConf = LinkConf()
    realtime: RealtimeConf = RealtimeConf()
    record_dir: str = "runs"
    tls: TlsConf | None = None
    auth: AuthConf | None = None
    acl: AclConf = AclConf()
    bridge: tuple[BridgeConf, ...] = ()
    source: str = field(default="<defaults>", compare=False)  # file it came from

    def role(self, role: str) -> tuple[str, tuple[str, ...], tuple[str, ...]]:
        """Effective ``(mode, listen, connect)`` of ``role``'s zenoh session."""
        if role not in ROLES:
            raise InputError(self.source, "role", f"unknown role {role!r}; one of {', '.join(ROLES)}")
        r: RoleConf = getattr(self.roles, role)
        z = self.zenoh
        return (r.mode or z.mode,
                z.listen if r.listen is None else r.listen,
                z.connect if r.connect is None else r.connect)


# ---- validation ----------------------------------------------------------------------------

class _V:
    """Field checkers: ``(where, dotted name, value) -> converted value`` or InputError."""

    def __init__(self, where: str):
        self.where = where

    def fail(self, what: str, why: str):
        raise InputError(self.where, what, why)

    def str_(self, what, v, *, empty=False):
        if not isinstance(v, str):
            self.fail(what, f"expected a string, got {_tname(v)}")
        if not empty and not v.strip():
            self.fail(what, "must not be empty")
        return v

    def bool_(self, what, v):
        if not isinstance(v, bool):
            self.fail(what, f"expected true or false, got {_tname(v)}")
        return v

    def int_(self, what, v, lo=None, hi=None):
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(what, f"expected an integer, got {_tname(v)}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self.fail(what, f"{v} is outside {lo}..{hi}")
        return v

    def float_(self, what, v, *, positive=False):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(what, f"expected a number, got {_tname(v)}")
        try:
            v = float(v)
        except OverflowError:  # a TOML integer of hundreds of digits
            self.fail(what, "too large")
        if not math.isfinite(v) or (positive and v <= 0):
            self.fail(what, f"{v} must be finite{' and > 0' if positive else ''}")
        return v

    def choice(self, what, v, choices):
        self.str_(what, v)
        if v not in choices:
            self.fail(what, f"{v!r} is not one of {', '.join(choices)}")
        return v

    def endpoints(self, what, v):
        if not isinstance(v, (list, tuple)):
            self.fail(what, f"expected a list of endpoints, got {_tname(v)}")
        out = []
        for i, e in enumerate(v):
            w = f"{what}[{i}]"
            self.str_(w, e)
            m = _ENDPOINT_RE.match(e)
            if not m:
                self.fail(w, f"bad endpoint {e!r}: expected PROTO/HOST:PORT with PROTO one of "
                             "tcp, udp, tls, quic (e.g. tcp/127.0.0.1:7447)")
            if int(m["port"]) > 65535:
                self.fail(w, f"bad endpoint {e!r}: port > 65535")
            out.append(e)
        return tuple(out)

    def chunk(self, what, v, *, slashes=False):
        self.str_(what, v)
        parts = v.split("/") if slashes else [v]
        if not all(_CHUNK_RE.match(p) for p in parts):
            self.fail(what, f"{v!r} is not usable in a key expression (letters, digits, _ - ."
                            f"{', chunks separated by /' if slashes else ''}; no * $ ? #)")
        return v

    def run_id(self, what, v):
        self.str_(what, v)
        if not _RUN_ID_RE.match(v):
            self.fail(what, f"{v!r} is not a run name: 1-64 letters, digits, . _ - starting "
                            "with a letter or digit (it names the run folder and a key "
                            "expression chunk)")
        return v

    def parsed(self, what, v, parse):
        """``v`` (a string) if ``parse(v)`` accepts it; its InputError, under ``what``."""
        self.str_(what, v)
        try:
            parse(v)
        except InputError as err:
            self.fail(what, str(err))
        return v

    def table(self, what, v):
        if not isinstance(v, dict):
            self.fail(what, f"expected a table, got {_tname(v)}")
        return v

    def path(self, what, v, base):
        """A file path (``{role}`` allowed), made absolute against ``base``."""
        self.str_(what, v)
        if "\0" in v:
            self.fail(what, "NUL in path")
        bad = re.sub(r"\{role\}", "", v)
        if "{" in bad or "}" in bad:
            self.fail(what, f"{v!r}: the only placeholder is {{role}}")
        try:
            p = Path(v).expanduser()
        except RuntimeError:  # "~nosuchuser/..."
            self.fail(what, f"{v!r}: cannot expand '~' (no such user or no home folder)")
        return str(p if p.is_absolute() else (base / p))


# the experiment's and the link's specs, checked when the site loads (the parsers the roles
# use; imported when needed: they bring numpy and the kernels' modules)
SCENARIOS = ("free", "contact")    # teleop_net.model.experiment.SCENARIOS
ORDERS = ("fifo", "reorder")       # teleop_net.model.netem.ORDERS


def _parse_controller(s: str) -> None:
    from .model.controllers import parse_controller
    parse_controller(s, where=repr(s))


def _parse_operator(s: str) -> None:
    from .model.operators import parse_operator
    parse_operator(s, where=repr(s))


def _parse_netem(s: str) -> None:
    from .model.netem import parse_netem
    parse_netem(s, where="netem")


def _profile_spec(s: str) -> None:
    from .model.profiles import profile_from_spec
    profile_from_spec(s)


def _bridge(v: "_V", what: str, val: Any) -> tuple:
    from .net.keys import check_dst, check_rules, check_src
    if not isinstance(val, list):
        v.fail(what, f"expected an array of tables ([[bridge]]), got {_tname(val)}")
    out = []
    for i, tbl in enumerate(val):
        w = f"{what}[{i}]"
        f = _fields(v, w, tbl, {
            "src": lambda w2, y: check_src(v.str_(w2, y), v.where, w2),
            "dst": lambda w2, y: check_dst(v.str_(w2, y), v.where, w2),
            "profile": lambda w2, y: v.parsed(w2, y, _profile_spec),
            "netem": lambda w2, y: (v.parsed(w2, y.strip(), _parse_netem)
                                    if v.str_(w2, y, empty=True).strip() else None)})
        for k in ("src", "dst"):
            if k not in f:
                v.fail(f"{w}.{k}", "missing (a rule needs src and dst)")
        out.append(BridgeConf(**f))
    check_rules(out, v.where)
    return tuple(out)


def _poll_us(v, what, x) -> int:
    x = v.int_(what, x, 0, 5000)
    if 0 < x < 50:
        v.fail(what, f"{x} is neither 0 (on arrival) nor in 50..5000")
    return x


def _duration(v: "_V", what: str, val: Any) -> float:
    from .limits import check_duration
    d = v.float_(what, val, positive=True)
    try:
        return check_duration(d, what)
    except InputError as err:
        v.fail(what, err.why)


def _tname(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(v), type(v).__name__)


def _fraction(v: "_V", what: str, val: Any) -> float:
    x = v.float_(what, val)
    if not 0.0 <= x <= 1.0:
        v.fail(what, f"{x!r} is not a fraction in [0, 1]")
    return x


def _fields(v: _V, what: str, tbl: Any, spec: dict) -> dict:
    """Check a table against ``{key: checker(dotted, value)}``; unknown keys are errors."""
    v.table(what or "<top level>", tbl)
    out = {}
    for k, val in tbl.items():
        ks = k if _BARE_KEY_RE.match(k) else json.dumps(k)  # one line, even for "a\nb" = 1
        dotted = f"{what}.{ks}" if what else ks
        if k not in spec:
            known = ", ".join(spec)
            v.fail(dotted, f"unknown {'table' if isinstance(val, dict) else 'field'} "
                           f"(known here: {known})")
        out[k] = spec[k](dotted, val)
    return out


def _depth(x: Any) -> int:
    """Nesting depth of dicts/lists, without recursion (hostile input may be deep)."""
    deepest, stack = 0, [(x, 1)]
    while stack:
        y, d = stack.pop()
        if isinstance(y, (dict, list)):
            deepest = max(deepest, d)
            if d <= MAX_RAW_DEPTH:
                stack.extend((z, d + 1) for z in (y.values() if isinstance(y, dict) else y))
    return deepest


def _raw(v: _V, what: str, val: Any) -> dict:
    v.table(what, val)
    if _depth(val) > MAX_RAW_DEPTH:
        v.fail(what, f"nested deeper than {MAX_RAW_DEPTH} levels")
    try:
        json.dumps(val, allow_nan=False)
    except (TypeError, ValueError) as e:
        v.fail(what, f"not representable as zenoh JSON config ({e})")
    return copy.deepcopy(val)


def _role_conf(v: _V, what: str, tbl: Any, base: Path) -> RoleConf:
    return RoleConf(**_fields(v, what, tbl, {
        "mode": lambda w, x: v.choice(w, x, MODES),
        "listen": v.endpoints, "connect": v.endpoints,
        "tls": lambda w, x: RoleTls(**_fields(v, w, x, {
            "cert": lambda w2, y: v.path(w2, y, base),
            "key": lambda w2, y: v.path(w2, y, base)})),
        "auth": lambda w, x: RoleAuth(**_fields(v, w, x, {
            "user": v.str_, "password": lambda w2, y: v.str_(w2, y, empty=True)})),
    }))


def _check_security(v: _V, site: SiteConfig) -> None:
    """Cross-field checks of [tls], [auth], [acl] (file contents are checked on use)."""
    t, a = site.tls, site.auth
    if t is not None and t.root_ca is None:
        v.fail("tls.root_ca", "missing (the CA certificate that signs every role's)")
    for role in ROLES:
        r = getattr(site.roles, role)
        if t is None and r.tls is not None:
            v.fail(f"roles.{role}.tls", "needs a [tls] table (root_ca, mtls)")
        if a is None and r.auth is not None:
            v.fail(f"roles.{role}.auth", "needs an [auth] table")
    if a is not None:
        if a.password is not None and a.password_file is not None:
            v.fail("auth.password_file", "give password or password_file, not both")
        users: dict = {}
        secrets: dict = {}      # (table, inline password or password file) -> roles
        for role in ROLES:
            user, pw = role_credentials(site, role)
            pw_file = role_password_file(site, role)
            r = getattr(site.roles, role).auth
            has_pw = pw is not None or pw_file is not None
            if (user is None) != (not has_pw):
                tbl = f"roles.{role}.auth" if r is not None else "auth"
                v.fail(f"{tbl}.{'password' if not has_pw else 'user'}",
                       f"missing for role {role} (user and password go together)")
            if user is None:
                continue
            users.setdefault(user, []).append(role)
            if pw is not None:
                own = r is not None and r.password is not None
                secrets.setdefault(("p", pw), (f"roles.{role}.auth.password" if own
                                               else "auth.password", []))[1].append(role)
            else:
                secrets.setdefault(("f", pw_file), ("auth.password_file", []))[1].append(role)
        for user, rs in users.items():
            if len(rs) > 1:
                v.fail("auth.user", f"{user!r} is the user of roles {', '.join(rs)}: every role "
                                    "logs in as itself (user = \"{role}\")")
        for (kind, _), (what, rs) in secrets.items():
            if len(rs) > 1:
                how = ("put {role} in the path" if kind == "f" else
                       "give each role its own ([roles.<role>.auth] password, or "
                       "password_file = \"DIR/{role}.pw\")")
                v.fail(what, f"shared by roles {', '.join(rs)}: a login as one role must not "
                             f"be able to act as another; {how}")
        if a.dictionary_file is None:
            v.fail("auth.dictionary_file", "missing: the file of user:password lines (one per "
                                           "role) that a session accepting connections checks "
                                           "logins against (without it zenoh refuses every login)")
    if site.acl.enabled:
        certs = t is not None and t.mtls
        users = a is not None and (a.user is not None
                                   or any(getattr(site.roles, r).auth for r in ROLES))
        if not (certs or users):
            v.fail("acl.enabled", "the policy matches identities: needs [tls] mtls = true "
                                  "(certificate CNs) or [auth] user/password (usernames)")
        if certs and not users:
            eps = [("zenoh.listen", site.zenoh.listen), ("zenoh.connect", site.zenoh.connect)]
            for role in ROLES:
                r = getattr(site.roles, role)
                eps += [(f"roles.{role}.listen", r.listen or ()),
                        (f"roles.{role}.connect", r.connect or ())]
            for what, lst in eps:
                for i, e in enumerate(lst):
                    if not e.startswith(("tls/", "quic/")):
                        v.fail(f"{what}[{i}]", f"{e!r}: with [acl] identities from certificates "
                                               "every endpoint must be tls/ or quic/")
    if site.acl.policy_file is not None:
        from .net.acl import load_policy_file
        load_policy_file(site.acl.policy_file, where=site.source)


def _site_from_dict(d: dict, where: str, base: Path | None = None) -> SiteConfig:
    v = _V(where)
    base = (base or Path(".")).resolve()
    top = _fields(v, "", d, {
        "name": v.str_,
        "run_id": v.run_id,
        "key_prefix": lambda w, x: v.chunk(w, x, slashes=True),
        "record_dir": v.str_,
        "zenoh": lambda w, x: ZenohConf(**_fields(v, w, x, {
            "mode": lambda w2, y: v.choice(w2, y, MODES),
            "listen": v.endpoints, "connect": v.endpoints,
            "multicast_scouting": v.bool_,
            "raw": lambda w2, y: _raw(v, w2, y)})),
        "roles": lambda w, x: RolesConf(**_fields(
            v, w, x, {r: (lambda w2, y: _role_conf(v, w2, y, base)) for r in ROLES})),
        "tls": lambda w, x: TlsConf(**_fields(v, w, x, {
            "root_ca": lambda w2, y: v.path(w2, y, base),
            "cert": lambda w2, y: v.path(w2, y, base),
            "key": lambda w2, y: v.path(w2, y, base),
            "mtls": v.bool_, "verify_name_on_connect": v.bool_})),
        "auth": lambda w, x: AuthConf(**_fields(v, w, x, {
            "user": v.str_, "password": lambda w2, y: v.str_(w2, y, empty=True),
            "password_file": lambda w2, y: v.path(w2, y, base),
            "dictionary_file": lambda w2, y: v.path(w2, y, base)})),
        "acl": lambda w, x: AclConf(**_fields(v, w, x, {
            "enabled": v.bool_, "policy_file": lambda w2, y: v.path(w2, y, base)})),
        "experiment": lambda w, x: ExperimentConf(**_fields(v, w, x, {
            "controller": lambda w2, y: v.parsed(w2, y, _parse_controller),
            "profile": lambda w2, y: v.parsed(w2, y, _profile_spec),
            "scenario": lambda w2, y: v.choice(w2, y, SCENARIOS),
            "duration_s": lambda w2, y: _duration(v, w2, y),
            "seed": lambda w2, y: v.int_(w2, y, 0, 2**63 - 1),
            "operator": lambda w2, y: v.parsed(w2, y, _parse_operator)})),
        "link": lambda w, x: LinkConf(**_fields(v, w, x, {
            "netem": lambda w2, y: (v.parsed(w2, y.strip(), _parse_netem) if v.str_(w2, y, empty=True).strip()
                                    else None),
            "order": lambda w2, y: v.choice(w2, y, ORDERS),
            "poll_us": lambda w2, y: _poll_us(v, w2, y)})),
        "realtime": lambda w, x: RealtimeConf(**_fields(v, w, x, {
            "sched_fifo": v.bool_,
            "spin_us": lambda w2, y: v.int_(w2, y, 0, 999),
            "priority": lambda w2, y: v.int_(w2, y, 1, 99),
            "canary": v.bool_,
            "affinity": v.bool_,
            "link_priority": lambda w2, y: v.int_(w2, y, 0, 99),
            "max_miss_frac": lambda w2, y: _fraction(v, w2, y),
            "max_lateness_p99_ms": lambda w2, y: v.float_(w2, y, positive=True),
            "max_delay_error_p99_ms": lambda w2, y: v.float_(w2, y, positive=True),
            "max_late_frac": lambda w2, y: _fraction(v, w2, y)})),
        "bridge": lambda w, x: _bridge(v, w, x),
    })
    if "name" not in top:
        v.fail("name", "missing (every site file names itself)")
    site = SiteConfig(**top, source=where)
    _check_security(v, site)
    return site


# ---- public API ----------------------------------------------------------------------------

def parse_site(text: str, where: str = "<string>", base: str | Path | None = None) -> SiteConfig:
    """Parse and validate site TOML text; ``where`` names it in errors; relative paths
    are taken from ``base`` (default: the current folder)."""
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = str(e)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        loc = f"{where}:{m[1]}" if m else where
        raise InputError(loc, "TOML", re.sub(r"\s*\(at line.*\)", "", msg) or "syntax error") from None
    except RecursionError:  # tomllib recurses into nested arrays and inline tables
        raise InputError(where, "TOML", "arrays or inline tables nested too deep") from None
    except ValueError as e:  # tomllib's int(): "Exceeds the limit (4300 digits) ..."
        raise InputError(where, "TOML", f"bad value ({' '.join(str(e).split())[:120]})") from None
    return _site_from_dict(d, where, Path(base) if base is not None else None)


def load_site(path: str | Path) -> SiteConfig:
    """Read and validate a site file (see the module docstring for the schema)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(str(p), "site", "no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(str(p), "site", f"cannot read ({e.__class__.__name__}: {e})") from None
    return parse_site(text, str(p), p.parent)


def default_site() -> SiteConfig:
    """The shipped one-host site (``teleop_net/data/local.toml`` = ``sites/local.toml``)."""
    ref = resources.files("teleop_net").joinpath("data", DEFAULT_SITE_RESOURCE)
    return parse_site(ref.read_text(encoding="utf-8"), f"<package>/data/{DEFAULT_SITE_RESOURCE}")


def deep_merge(base: dict, extra: dict) -> dict:
    """``extra`` merged into a copy of ``base``, tables recursively (``[zenoh.raw]``)."""
    out = dict(base)
    for k, val in extra.items():
        if isinstance(val, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], val)
        else:
            out[k] = copy.deepcopy(val)
    return out


def _fill(path: str | None, role: str) -> str | None:
    return None if path is None else path.replace("{role}", role)


def role_tls(site: SiteConfig, role: str) -> tuple[str | None, str | None]:
    """``role``'s effective ``(cert, key)`` paths (``{role}`` filled in), or Nones."""
    t = site.tls
    if t is None:
        return None, None
    site.role(role)  # checks the role name
    r = getattr(site.roles, role).tls or RoleTls()
    return (_fill(r.cert if r.cert is not None else t.cert, role),
            _fill(r.key if r.key is not None else t.key, role))


def role_credentials(site: SiteConfig, role: str) -> tuple[str | None, str | None]:
    """``role``'s effective ``(user, password)`` for usrpwd auth, or Nones; the password
    is the inline one (``None`` when it comes from :func:`role_password_file`)."""
    a = site.auth
    if a is None:
        return None, None
    r = getattr(site.roles, role).auth or RoleAuth()
    return (_fill(r.user if r.user is not None else a.user, role),
            r.password if r.password is not None else a.password)


def role_password_file(site: SiteConfig, role: str) -> str | None:
    """The file holding ``role``'s password (``[auth] password_file``, ``{role}`` filled
    in), unless the role has its own inline password; else None."""
    a = site.auth
    if a is None or a.password_file is None:
        return None
    r = getattr(site.roles, role).auth or RoleAuth()
    return None if r.password is not None else _fill(a.password_file, role)


def accepts_connections(site: SiteConfig, role: str) -> bool:
    """A session that others connect to (router or peer): it needs the usrpwd dictionary;
    a client only logs in (and so holds no one's password but its own)."""
    return site.role(role)[0] != "client"


def check_files(site: SiteConfig, role: str) -> None:
    """The certificate, key, dictionary and policy files ``role``'s session needs exist and
    are readable; else :class:`InputError` naming the site file, the field and the path.
    Called when the session is opened (a host needs only its own roles' keys)."""
    cert, key = role_tls(site, role)
    r = getattr(site.roles, role)
    rt = r.tls or RoleTls()
    need = []
    if site.tls is not None:
        need.append(("tls.root_ca", site.tls.root_ca))
        if site.tls.mtls and (cert is None or key is None):
            raise InputError(site.source, f"tls.{'cert' if cert is None else 'key'}",
                             f"mtls = true needs a certificate and key for role {role} "
                             f"([tls] or [roles.{role}.tls])")
        if (cert is None) != (key is None):
            raise InputError(site.source, f"tls.{'cert' if cert is None else 'key'}",
                             f"missing for role {role} (cert and key go together)")
        need += [(f"roles.{role}.tls.cert" if rt.cert is not None else "tls.cert", cert),
                 (f"roles.{role}.tls.key" if rt.key is not None else "tls.key", key)]
    if site.auth is not None:
        if accepts_connections(site, role):
            need.append(("auth.dictionary_file", site.auth.dictionary_file))
        need.append(("auth.password_file", role_password_file(site, role)))
    if site.acl.enabled:
        need.append(("acl.policy_file", site.acl.policy_file))
    for what, path in need:
        if path is None:
            continue
        p = Path(path)
        if not p.is_file():
            raise InputError(site.source, what, f"{path}: no such file"
                             + (f" (role {role}; make them with 'teleop-net certs')"
                                if what.startswith(("tls", "roles")) else ""))
        try:
            with open(p, "rb") as f:
                f.read(1)
        except OSError as e:
            raise InputError(site.source, what, f"{path}: cannot read ({e.strerror})") from None


_TOP_TABLES = {"zenoh": ZenohConf, "roles": RolesConf, "experiment": ExperimentConf,
               "link": LinkConf, "realtime": RealtimeConf, "tls": TlsConf, "auth": AuthConf,
               "acl": AclConf}


def with_overrides(site: SiteConfig, *, where: str = "command line", **kw: Any) -> SiteConfig:
    """A new SiteConfig with CLI overrides, validated like the file.

    Keywords are top-level fields (``run_id="r2"``) or tables given as a partial dict
    (``experiment={"seed": 3}``) or a dataclass instance; ``None`` values are ignored,
    so argparse defaults of ``None`` mean "keep the site's value".
    """
    d = _to_dict(site)
    for k, val in kw.items():
        if val is None:
            continue
        if dataclasses.is_dataclass(val):
            val = _to_dict(val)
        if k in _TOP_TABLES and isinstance(val, dict):
            d[k] = deep_merge(d.get(k, {}), val)
        else:
            d[k] = val
    out = _site_from_dict(d, where)
    return dataclasses.replace(out, source=site.source)


def _to_dict(obj: Any) -> Any:
    """Dataclass -> TOML-like dict (tuples as lists, ``None`` fields left out)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if f.name != "source" and getattr(obj, f.name) is not None}
    if isinstance(obj, tuple):
        return [_to_dict(x) for x in obj]
    if isinstance(obj, dict):
        return {k: _to_dict(x) for k, x in obj.items()}
    return obj


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)            # a JSON string is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_lines(d: dict, path: tuple[str, ...], out: list[str]) -> None:
    arrays = {k: v for k, v in d.items()
              if isinstance(v, list) and v and all(isinstance(x, dict) for x in v)}
    scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and k not in arrays
               and not (isinstance(v, list) and not v and k == "bridge")}
    tables = {k: v for k, v in d.items() if isinstance(v, dict)}
    if path and (scalars or not (tables or arrays)):
        out.append(f"\n[{'.'.join(path)}]")
    for k, v in scalars.items():
        out.append(f"{k} = {_toml_value(v)}")
    for k, v in tables.items():
        _toml_lines(v, path + (k,), out)
    for k, lst in arrays.items():       # arrays of tables ([[bridge]]), flat ones only
        for x in lst:
            out.append(f"\n[[{'.'.join(path + (k,))}]]")
            for k2, v2 in x.items():
                out.append(f"{k2} = {_toml_value(v2)}")


def site_to_toml(site: SiteConfig) -> str:
    """The site as a TOML document that :func:`parse_site` reads back to an equal site
    (the launcher hands its effective site to the roles it spawns this way)."""
    out = [f"# effective site (from {site.source})"]
    _toml_lines(_to_dict(site), (), out)
    return "\n".join(out) + "\n"


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on now (bind to port 0, read it, release it)."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def for_local_run(site: SiteConfig, run_id: str) -> SiteConfig:
    """The site for one ``teleop-net run`` on this host: its own run id (so key
    expressions never mix two runs) and, for the loopback hub topology of
    ``sites/local.toml``, a fresh hub port (so a stale or concurrent run cannot collide)."""
    site = with_overrides(site, run_id=run_id, where="teleop-net run")
    hub = site.roles.link.listen or ()
    if len(hub) == 1 and hub[0].startswith("tcp/127.0.0.1:"):
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        old = hub[0]
        connect = [ep if c == old else c for c in site.zenoh.connect]
        site = with_overrides(site, where="teleop-net run", zenoh={"connect": connect},
                              roles={"link": {"listen": [ep]}})
    return site
