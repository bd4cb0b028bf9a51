"""``teleop-net certs``: a test CA and one certificate per role, for TLS / mutual-TLS sites.

Uses the ``openssl`` command line tool (present on every Linux host that runs the two-host
setup, and the usual way such test PKIs are made), so no Python crypto dependency is
added for a tool that runs once per testbed. Output, in ``--out`` (default ``certs``)::

    ca.crt  ca.key                 # the test CA (EC P-256, self-signed, CA:TRUE)
    <role>.crt  <role>.key         # master, slave, link, router, dash (and --role extras)

Each role certificate has ``CN=<role>`` (the identity the generated ACL policy matches,
``teleop_net.net.acl``), the SANs given by ``--ip``/``--dns`` (checked by
``verify_name_on_connect``: peers connect to each other's IP locators, so give every host
address), EKU serverAuth + clientAuth (a Zenoh peer is both TLS server and client) and is
signed by the CA. Private keys are PKCS#8 PEM, mode 0600, in a folder of mode 0700 (made
so, or tightened to it if it exists: the keys are never readable by others, not even
between openssl writing one and its chmod). ``certs/`` is in ``.gitignore``.
The printed ``[tls]`` table is ready to paste into a site file.
"""

from __future__ import annotations

import ipaddress
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..errors import InputError

CERT_ROLES = ("master", "slave", "link", "router", "dash")
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,62}\Z")


def _openssl(*args: str, cwd: Path | None = None) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise InputError("teleop-net certs", "openssl", "the openssl command is not installed")
    r = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode:
        last = (r.stderr.strip().splitlines() or ["failed"])[-1]
        raise InputError("teleop-net certs", f"openssl {args[0]}", last)


def _check_names(ips, dnss, roles) -> None:
    for ip in ips:
        try:
            ipaddress.ip_address(ip)
        except ValueError:
            raise InputError("--ip", ip, "is not an IP address") from None
    for d in dnss:
        if not re.fullmatch(r"[A-Za-z0-9*](?:[A-Za-z0-9.\-]*[A-Za-z0-9])?", d):
            raise InputError("--dns", d, "is not a host name")
    for r in roles:
        if not _NAME_RE.match(r):
            raise InputError("--role", r, "letters, digits, _ . - only (it becomes the CN)")


def _private_dir(out: Path) -> None:
    """``out`` exists with mode 0700 (a folder of private keys); one line if it cannot."""
    try:
        out.mkdir(parents=True, exist_ok=True, mode=0o700)
        os.chmod(out, 0o700)
    except OSError as e:
        raise InputError("--out", str(out),
                         f"cannot make a private folder ({e.strerror})") from None


def make_ca(out: Path, *, days: int = 825, cn: str = "teleop-net test CA") -> tuple[Path, Path]:
    """A self-signed EC P-256 CA in ``out`` (``ca.crt``, ``ca.key``)."""
    _private_dir(out)
    crt, key = out / "ca.crt", out / "ca.key"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
             "-nodes", "-keyout", str(key), "-out", str(crt), "-days", str(days),
             "-subj", f"/CN={cn}",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign",
             "-addext", "subjectKeyIdentifier=hash")
    os.chmod(key, 0o600)
    return crt, key


def make_role_cert(out: Path, name: str, ca_crt: Path, ca_key: Path, *, ips=(), dns=(),
                   days: int = 825) -> tuple[Path, Path]:
    """``<name>.crt``/``<name>.key`` in ``out``: CN=name, SANs, signed by the CA."""
    crt, key = out / f"{name}.crt", out / f"{name}.key"
    san = [f"IP:{i}" for i in ips] + [f"DNS:{d}" for d in dns]
    with tempfile.TemporaryDirectory() as td:
        csr, ext = Path(td) / "req.csr", Path(td) / "ext.cnf"
        lines = ["basicConstraints=critical,CA:FALSE",
                 "keyUsage=critical,digitalSignature,keyEncipherment",
                 "extendedKeyUsage=serverAuth,clientAuth",
                 "subjectKeyIdentifier=hash", "authorityKeyIdentifier=keyid"]
        if san:
            lines.append("subjectAltName=" + ",".join(san))
        ext.write_text("\n".join(lines) + "\n")
        _openssl("req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                 "-nodes", "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca_crt), "-CAkey", str(ca_key),
                 "-set_serial", str(int.from_bytes(os.urandom(8), "big")), "-days", str(days),
                 "-sha256", "-extfile", str(ext), "-out", str(crt))
    os.chmod(key, 0o600)
    return crt, key


def make_certs(out: str | Path, *, ips=("127.0.0.1",), dns=("localhost",), roles=CERT_ROLES,
               days: int = 825, reuse_ca: bool = True) -> dict[str, tuple[Path, Path]]:
    """A CA (reused if ``out/ca.crt`` + ``ca.key`` exist and ``reuse_ca``) and a certificate
    per role; ``{"ca": (crt, key), role: (crt, key), ...}`` (absolute paths)."""
    out = Path(out).resolve()
    _check_names(ips, dns, roles)
    if days <= 0:
        raise InputError("--days", str(days), "must be > 0")
    _private_dir(out)
    ca = (out / "ca.crt", out / "ca.key")
    if not (reuse_ca and ca[0].exists() and ca[1].exists()):
        ca = make_ca(out, days=days)
    res = {"ca": ca}
    for r in roles:
        res[r] = make_role_cert(out, r, ca[0], ca[1], ips=ips, dns=dns, days=days)
    return res


def site_snippet(out: str | Path, *, mtls: bool = True) -> str:
    """The ``[tls]`` (and ``[acl]``) tables for these certificates."""
    out = Path(out).resolve()
    return (f'[tls]\nroot_ca = "{out / "ca.crt"}"\ncert = "{out}/{{role}}.crt"\n'
            f'key = "{out}/{{role}}.key"\nmtls = {"true" if mtls else "false"}\n'
            'verify_name_on_connect = true\n\n[acl]\nenabled = true\n')


def cmd_certs(args) -> int:
    roles = list(dict.fromkeys([*CERT_ROLES, *(args.role or [])]))
    ips = args.ip or ["127.0.0.1"]
    dns = args.dns if args.dns is not None else ["localhost"]
    res = make_certs(args.out, ips=ips, dns=dns, roles=roles, days=args.days,
                     reuse_ca=not args.new_ca)
    import sys
    for name, (crt, _key) in res.items():
        print(f"wrote {crt}", file=sys.stderr)
    print("# endpoints must be tls/HOST:PORT; paste into the site file:")
    print(site_snippet(args.out), end="")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("certs", help="make a test CA and role certificates (TLS / mTLS sites)")
    p.add_argument("--out", default="certs", help="folder to write into (default: certs)")
    p.add_argument("--ip", action="append", default=None,
                   help="IP address SAN, repeatable (default 127.0.0.1); give every host's")
    p.add_argument("--dns", action="append", default=None,
                   help="DNS name SAN, repeatable (default localhost)")
    p.add_argument("--role", action="append", default=None,
                   help=f"extra identity (CN) besides {', '.join(CERT_ROLES)}, repeatable")
    p.add_argument("--days", type=int, default=825, help="validity (default 825 days)")
    p.add_argument("--new-ca", action="store_true",
                   help="make a new CA even if OUT/ca.crt exists (default: reuse it)")
    p.set_defaults(func=cmd_certs)
