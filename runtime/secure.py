"""``ncs secure-config``: certificates, passwords and Zenoh configurations for a deployment on several hosts.

One folder holds everything (made in a temporary folder beside it and renamed into place, so
an error leaves nothing half-written; mode 700)::

    ca.pem                  the certificate authority (its private key is not kept: re-run to re-issue)
    router.pem, router.key  the router's certificate (names: the --router-endpoint host, --host) and key
    <role>.pem, <role>.key  one client certificate per role, common name = the role (plant, controller,
                            relay, monitor, orchestrator), and its key
    usrpwd.txt              user:password, one line per role: the router's usrpwd dictionary
    router.json5            the router: TLS listener with mutual TLS, usrpwd, the ACL (network/acl.py)
    <role>.json5            a client of the router: its certificate, key and password inline

Keys, passwords and every configuration are mode 600 (the configurations carry their key
inline, base64, so one file per role is all a host needs: ``--zenoh-config plant.json5``);
``ca.pem`` and the certificates are 644. Only ``router.json5`` names a file: the usrpwd
dictionary, by its absolute path (``--router-dir`` says where it will be on the router's host).

Certificates are made with the ``cryptography`` package (ECDSA P-256, SHA-256), so nothing
depends on an ``openssl`` binary.
"""

from __future__ import annotations

import base64
import contextlib
import datetime
import ipaddress
import json
import os
import re
import secrets
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ncs.core.errors import ConfigError
from ncs.network.acl import access_control
from ncs.network.keys import ROLES

CREDENTIALS = "usrpwd.txt"
_HOST = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}"
                   r"[A-Za-z0-9])?)*$")


def parse_tls_endpoint(endpoint: str, option: str = "--router-endpoint") -> tuple[str, int]:
    """(host, port) of ``tls/HOST:PORT`` (HOST a name, an IPv4 address or [an IPv6 one])."""
    match = re.fullmatch(r"tls/(\[[0-9A-Fa-f:.]+\]|[^:/\[\]]+):([0-9]{1,5})", endpoint)
    if match is None or not 0 < int(match.group(2)) < 65536:
        raise ConfigError(f"{option}: expected tls/HOST:PORT with a port in 1..65535, got {endpoint!r}")
    host = match.group(1).strip("[]")
    check_host(host, option)
    return host, int(match.group(2))


def check_host(host: str, option: str = "--host") -> str:
    """A host name or an IP address, as a certificate names it."""
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if not _HOST.match(host):
            raise ConfigError(f"{option}: expected a host name or an IP address, got {host!r}") from None
    return host


@dataclass(frozen=True)
class SecureRequest:
    """What ``ncs secure-config`` makes (see the module)."""

    out_dir: Path
    router_endpoint: str = "tls/127.0.0.1:7447"
    listen: str | None = None  # the router's listen endpoint; None: the endpoint's port on every interface
    hosts: tuple[str, ...] = ()  # more names for the router's certificate
    run: str = "*"
    days: int = 365
    router_dir: Path | None = None  # where the folder will be on the router's host (None: out_dir)
    force: bool = False
    roles: tuple[str, ...] = field(default=ROLES)

    def __post_init__(self) -> None:
        parse_tls_endpoint(self.router_endpoint)
        if self.listen is not None:
            parse_tls_endpoint(self.listen, "--listen")
        for name in self.hosts:
            check_host(name)
        if self.router_dir is not None and not self.router_dir.is_absolute():
            raise ConfigError(f"--router-dir: expected an absolute path on the router's host, got "
                              f"{str(self.router_dir)!r}")
        if not 1 <= self.days <= 36500:
            raise ConfigError(f"--days: expected 1..36500 days, got {self.days!r}")
        access_control(self.run, self.roles)  # checks --run

    @property
    def router_names(self) -> tuple[str, ...]:
        host, _ = parse_tls_endpoint(self.router_endpoint)
        return tuple(dict.fromkeys((host, *self.hosts)))

    @property
    def router_listen(self) -> str:
        host, port = parse_tls_endpoint(self.router_endpoint)
        every = "[::]" if ":" in host else "0.0.0.0"  # a router for other hosts: every interface
        return self.listen or f"tls/{every}:{port}"


# -- certificates ----------------------------------------------------------------------------
def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _san(name: str):
    from cryptography import x509

    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        return x509.DNSName(name)


def _certificate(common_name: str, key, issuer: tuple[Any, Any] | None, days: int, names: tuple[str, ...] = (),
                 server: bool = False):
    """A certificate for ``key``: the CA's own (``issuer`` None) or a leaf signed by ``issuer`` = (cert, key)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "ncs testbed"),
                         x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    ca = issuer is None
    issuer_cert, issuer_key = issuer if issuer is not None else (None, key)
    builder = (x509.CertificateBuilder()
               .subject_name(subject)
               .issuer_name(subject if ca else issuer_cert.subject)
               .public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(hours=1))  # some slack for clocks that differ
               .not_valid_after(now + datetime.timedelta(days=days))
               .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=not ca, content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False, key_cert_sign=ca,
                                            crl_sign=ca, encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False))
    if not ca:
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
        builder = (builder.add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
                   .add_extension(x509.SubjectAlternativeName([_san(n) for n in names or (common_name,)]),
                                  critical=False)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(issuer_key.public_key()),
                                  critical=False))
    return builder.sign(issuer_key, hashes.SHA256())


# -- configurations --------------------------------------------------------------------------
def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _tls_config(mode: str, side: str, endpoint: str, ca: bytes, cert: bytes, key: bytes,
                usrpwd: dict[str, str]) -> dict[str, Any]:
    """A TLS-only configuration: ``side`` is listen (the router) or connect (a client)."""
    tls = {"root_ca_certificate_base64": _b64(ca), f"{side}_certificate_base64": _b64(cert),
           f"{side}_private_key_base64": _b64(key), "enable_mtls": True}
    if side == "connect":
        tls["verify_name_on_connect"] = True
    return {"mode": mode, side: {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"protocols": ["tls"], "tls": tls}, "auth": {"usrpwd": usrpwd}}}


def router_config(request: SecureRequest, ca: bytes, cert: bytes, key: bytes, credentials: Path) -> dict[str, Any]:
    return {**_tls_config("router", "listen", request.router_listen, ca, cert, key,
                          {"dictionary_file": str(credentials)}),
            "access_control": access_control(request.run, request.roles)}


def role_config(request: SecureRequest, role: str, ca: bytes, cert: bytes, key: bytes,
                password: str) -> dict[str, Any]:
    return _tls_config("client", "connect", request.router_endpoint, ca, cert, key,
                       {"user": role, "password": password})


def _json5(config: dict[str, Any], what: str) -> bytes:
    header = f"// {what}; made by ncs secure-config. Secret: keep it mode 600.\n"
    return (header + json.dumps(config, indent=2) + "\n").encode()


def _write(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)
    os.chmod(path, mode)  # whatever the umask


def _files(request: SecureRequest) -> dict[str, tuple[bytes, int]]:
    """Every file of the folder: name → (content, mode)."""
    ca_key = _new_key()
    ca = _certificate("ncs testbed CA", ca_key, None, request.days)
    issuer = (ca, ca_key)
    ca_pem = _pem_cert(ca)
    files: dict[str, tuple[bytes, int]] = {"ca.pem": (ca_pem, 0o644)}
    router_key = _new_key()
    router_cert = _pem_cert(_certificate("router", router_key, issuer, request.days, request.router_names, True))
    files["router.pem"] = (router_cert, 0o644)
    files["router.key"] = (_pem_key(router_key), 0o600)
    passwords = {role: secrets.token_urlsafe(24) for role in request.roles}
    files[CREDENTIALS] = ("".join(f"{role}:{pw}\n" for role, pw in passwords.items()).encode(), 0o600)
    credentials = (request.router_dir or request.out_dir).absolute() / CREDENTIALS
    files["router.json5"] = (_json5(router_config(request, ca_pem, router_cert, _pem_key(router_key), credentials),
                                    "Zenoh router: ncs router --zenoh-config router.json5"), 0o600)
    for role in request.roles:
        key = _new_key()
        cert = _pem_cert(_certificate(role, key, issuer, request.days))
        files[f"{role}.pem"] = (cert, 0o644)
        files[f"{role}.key"] = (_pem_key(key), 0o600)
        files[f"{role}.json5"] = (_json5(role_config(request, role, ca_pem, cert, _pem_key(key), passwords[role]),
                                         f"Zenoh client for the {role}: ncs {role} --zenoh-config {role}.json5"),
                                  0o600)
    return files


def write_secure_config(request: SecureRequest) -> dict[str, int]:
    """Make the folder (see the module): written beside it, renamed into place. Returns name → mode."""
    out = request.out_dir
    if out.exists() and not request.force:
        raise ConfigError(f"OUT_DIR: expected a new folder (or --force to replace it), got an existing {str(out)!r}")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"OUT_DIR: expected a folder, got a file {str(out)!r}")
    parent = out.absolute().parent
    if not parent.is_dir():
        raise ConfigError(f"OUT_DIR: expected a folder whose parent exists, got {str(out)!r}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"OUT_DIR: expected a folder that can be written, got {str(out)!r}")
    files = _files(request)
    if out.is_dir():
        # --force replaces an earlier output of this command, never a folder with anything else in it.
        ours = set(files) | {f"{role}.{ext}" for role in ROLES for ext in ("pem", "key", "json5")}
        foreign = sorted(p.name for p in out.iterdir() if p.name not in ours)
        if foreign:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            raise ConfigError(f"OUT_DIR: expected a folder written by ncs secure-config (--force replaces only "
                              f"that), got {str(out)!r} holding {foreign[0]!r}{more}")
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))  # mode 700
    except OSError as exc:
        raise ConfigError(f"OUT_DIR: expected a folder that can be written, got {str(out)!r} "
                          f"({exc.strerror})") from None
    old: Path | None = None
    try:
        for name, (data, mode) in files.items():
            _write(staging / name, data, mode)
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=parent))
            os.replace(out, old / out.name)
        os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if old is not None and not out.exists():
            with contextlib.suppress(OSError):
                os.replace(old / out.name, out)
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    return {name: mode for name, (_, mode) in files.items()}
