"""The key expressions of a run (:class:`Keys`), with
``P = <key_prefix>/<run_id>`` (default ``teleop/default``)::

    P/m2s/tx             master -> link   (samples the master sends)
    P/m2s/rx             link -> observers (the same samples, published when due: delayed)
    P/m2s/ahead          link -> slave    (each sample at once, with the instant it is due:
                                           the slave holds it until then; codec.encode_ahead)
    P/s2m/tx             slave -> link
    P/s2m/rx             link -> observers
    P/s2m/ahead          link -> master
    P/telemetry/<role>   30-60 Hz telemetry maps (codec.encode_telemetry)
    P/alive/<role>       liveliness token: present while the role's session lives
    P/status/<role>      queryable: the role's status (codec telemetry map)
    P/control            control maps (codec.encode_control): start, stop
    P/probe/m2s          teleop-net probe: master end -> slave end, straight (codec.encode_probe)
    P/probe/s2m          teleop-net probe: slave end -> master end
    P/probe/control      teleop-net probe: start/stop of the slave end (codec.encode_control)
    P/probe/result       teleop-net probe: queryable of the slave end, its arrivals
                         (codec.encode_probe_report)

Watch a run with any zenoh client: connect to the run's hub endpoint (``teleop-net run``
prints it; ``runs/<id>/launcher.json`` holds it) and subscribe to ``<prefix>/<run>/**``
(README, "Watching a run with any Zenoh client").

Bridge rules (``teleop-net link --bridge 'SRC=>DST'``) are checked here too: a source key
expression, a destination prefix, and no loop between rules. Nothing here imports zenoh.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import InputError

_CHUNK_OK = re.compile(r"[^*$?#/]+\Z")     # a literal chunk (zenoh forbids *, $, ?, # in it)


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run: ``<prefix>/<run>/...`` (see the module docstring)."""

    prefix: str = "teleop"
    run: str = "default"

    @classmethod
    def of(cls, site) -> Keys:
        """The keys of ``site``'s run (a :class:`teleop_net.config.SiteConfig`)."""
        return cls(site.key_prefix, site.run_id)

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.run}"

    @property
    def m2s_tx(self) -> str:
        return f"{self.base}/m2s/tx"

    @property
    def m2s_rx(self) -> str:
        return f"{self.base}/m2s/rx"

    @property
    def s2m_tx(self) -> str:
        return f"{self.base}/s2m/tx"

    @property
    def s2m_rx(self) -> str:
        return f"{self.base}/s2m/rx"

    @property
    def m2s_ahead(self) -> str:
        return f"{self.base}/m2s/ahead"

    @property
    def s2m_ahead(self) -> str:
        return f"{self.base}/s2m/ahead"

    def telemetry(self, role: str) -> str:
        return f"{self.base}/telemetry/{role}"

    @property
    def telemetry_all(self) -> str:
        return f"{self.base}/telemetry/*"

    def alive(self, role: str) -> str:
        return f"{self.base}/alive/{role}"

    @property
    def alive_all(self) -> str:
        return f"{self.base}/alive/*"

    def status(self, role: str) -> str:
        return f"{self.base}/status/{role}"

    @property
    def status_all(self) -> str:
        return f"{self.base}/status/*"

    @property
    def control(self) -> str:
        return f"{self.base}/control"

    @property
    def all(self) -> str:
        return f"{self.base}/**"

    @property
    def probe_m2s(self) -> str:
        return f"{self.base}/probe/m2s"

    @property
    def probe_s2m(self) -> str:
        return f"{self.base}/probe/s2m"

    @property
    def probe_control(self) -> str:
        return f"{self.base}/probe/control"

    @property
    def probe_result(self) -> str:
        return f"{self.base}/probe/result"


# ---- bridge rules' key expressions ---------------------------------------------------------

def _is_wild(chunk: str) -> bool:
    return "*" in chunk


def check_src(src: str, where: str, what: str = "SRC") -> str:
    """A subscribable key expression (chunks: literal, ``*``, ``**``, or with ``$*``)."""
    if not src or not src.strip():
        raise InputError(where, what, "empty key expression")
    if src != src.strip() or src.startswith("/") or src.endswith("/"):
        raise InputError(where, what, f"{src!r}: no leading/trailing '/' or spaces in a key expression")
    for c in src.split("/"):
        if c == "":
            raise InputError(where, what, f"{src!r}: empty chunk ('//')")
        if c in ("*", "**"):
            continue
        if "#" in c or "?" in c or ("*" in c and "$*" not in c) or \
                ("$" in c.replace("$*", "")) or "**" in c:
            raise InputError(where, what, f"{src!r}: bad chunk {c!r} (literal, *, ** or with $*)")
    return src


def check_dst(dst: str, where: str, what: str = "DST") -> str:
    """A key prefix without wildcards; a trailing ``/`` is dropped."""
    d = dst.strip().rstrip("/") if dst else ""
    if not d:
        raise InputError(where, what, "empty key prefix")
    if d != dst.strip().rstrip("/") or d.startswith("/"):
        raise InputError(where, what, f"{dst!r}: no leading '/' in a key prefix")
    for c in d.split("/"):
        if c == "" or not _CHUNK_OK.match(c) or c != c.strip():
            raise InputError(where, what, f"{dst!r}: a destination prefix has literal chunks "
                                          "only (no * $ ? #, no empty chunk)")
    return d


def literal_prefix(src: str) -> str:
    """``SRC``'s chunks before its first wildcard chunk (``demo/**`` -> ``demo``)."""
    out = []
    for c in src.split("/"):
        if _is_wild(c):
            break
        out.append(c)
    return "/".join(out)


def map_key(key: str, src_prefix: str, dst: str) -> str:
    """``dst`` + the suffix of ``key`` after ``src_prefix`` (both without trailing '/')."""
    if not src_prefix:
        return f"{dst}/{key}"
    suffix = key[len(src_prefix):]          # "" or "/a/b" (key matched SRC: it has the prefix)
    return dst + suffix


def _chunk_match(a: str, b: str) -> bool:
    if a == "*" or b == "*":
        return True
    if "$*" in a or "$*" in b:                   # conservative: any sub-chunk wildcard matches
        pa = re.escape(a).replace(r"\$\*", ".*")
        pb = re.escape(b).replace(r"\$\*", ".*")
        return bool(re.fullmatch(pa, b.replace("$*", "")) or re.fullmatch(pb, a.replace("$*", ""))
                    or ("$*" in a and "$*" in b))
    return a == b


def intersects(a: str, b: str) -> bool:
    """Whether key expressions ``a`` and ``b`` share a key (``*``, ``**``, ``$*``)."""
    A, B = a.split("/"), b.split("/")
    memo: dict = {}

    def go(i: int, j: int) -> bool:
        if (i, j) in memo:
            return memo[i, j]
        if i == len(A) and j == len(B):
            r = True
        elif i < len(A) and A[i] == "**":
            r = go(i + 1, j) or (j < len(B) and go(i, j + 1)) or (j < len(B) and B[j] == "**" and go(i + 1, j + 1))
        elif j < len(B) and B[j] == "**":
            r = go(i, j + 1) or (i < len(A) and go(i + 1, j))
        elif i < len(A) and j < len(B):
            r = _chunk_match(A[i], B[j]) and go(i + 1, j + 1)
        else:
            r = False
        memo[i, j] = r
        return r

    return go(0, 0)


def parse_rule(text: str, where: str = "--bridge") -> tuple[str, str]:
    """``'SRC=>DST'`` -> ``(src, dst)`` checked (dst without trailing '/'); one-line errors."""
    if not isinstance(text, str) or "=>" not in text:
        raise InputError(where, repr(text), "expected SRC_KEYEXPR=>DST_PREFIX, e.g. 'demo/**=>delayed/'")
    src, _, dst = text.partition("=>")
    if "=>" in dst:
        raise InputError(where, repr(text), "one '=>' per rule")
    src, dst = src.strip(), dst.strip()
    return check_src(src, where, f"{text!r}: SRC"), check_dst(dst, where, f"{text!r}: DST")


def check_rules(rules, where: str) -> None:
    """Refuse loops: a rule's ``DST/**`` intersecting any rule's ``SRC``."""
    for r in rules:
        for q in rules:
            if intersects(f"{r.dst}/**", q.src) or intersects(r.dst, q.src):
                what = r.label if q is r else f"{r.label} and {q.label}"
                raise InputError(where, what, f"loop: what is published under {r.dst}/ matches "
                                              f"the source {q.src} (it would be bridged again)")
