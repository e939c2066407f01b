"""Zenoh session configuration shared by every process command.

The default works on one machine out of the box: peer mode, multicast scouting off, and
explicit ``tcp/127.0.0.1:PORT`` endpoints on free ports. ``--mode``, ``--connect``,
``--listen`` and ``--zenoh-config FILE.json5`` take processes to other hosts or behind a
router without code changes; explicit options win over the file. A file name with ``{role}``
in it is a template: each process opens the file of its own role (``ncs run --zenoh-config
'secure/{role}.json5'`` gives each child its own certificate and password, see
:mod:`runtime.secure`).

The options also say how the process authenticates its frames (:mod:`network.auth`): with
the run's key from ``--key-file`` (``ncs run`` makes one per run and hands each child its
own copy of the path; the key never appears on a command line), or not at all with
``--insecure``.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import re
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ncs.core.errors import ConfigError
from ncs.network.auth import RunSecret
from ncs.runtime.callbacks import direct_callback

Mode = Literal["peer", "client", "router"]
#: In a --zenoh-config file name, the role of the process that opens it.
ROLE_FIELD = "{role}"


@dataclass(frozen=True)
class ZenohOptions:
    """What every process needs to open its session."""

    mode: Mode | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    key_file: str | None = None
    insecure: bool = False

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in ("peer", "client", "router"):
            raise ConfigError(f"--mode: expected peer, client or router, got {self.mode!r}")
        for flag, endpoints in (("--connect", self.connect), ("--listen", self.listen)):
            for endpoint in endpoints:
                check_endpoint(flag, endpoint)
            twice = sorted({e for e in endpoints if endpoints.count(e) > 1})
            if twice:  # (else Zenoh's "Can not create a new TCP listener", after the start)
                raise ConfigError(f"{flag}: expected each endpoint once, got {twice[0]!r} {endpoints.count(twice[0])} "
                                  "times")
        if self.config_file is not None and ROLE_FIELD not in self.config_file:
            _check_file(self.config_file)
        elif self.config_file is not None and not _template_folder_may_exist(self.config_file):
            raise ConfigError(f"--zenoh-config: expected a file name in an existing folder, got {self.config_file!r}")

    def as_args(self) -> list[str]:
        """The command-line form, to pass the same options on to a child process."""
        args: list[str] = []
        if self.mode is not None:
            args += ["--mode", self.mode]
        for endpoint in self.connect:
            args += ["--connect", endpoint]
        for endpoint in self.listen:
            args += ["--listen", endpoint]
        if self.config_file is not None:
            args += ["--zenoh-config", str(Path(self.config_file).resolve())]
        if self.key_file is not None:
            args += ["--key-file", str(Path(self.key_file).resolve())]
        if self.insecure:
            args += ["--insecure"]
        return args

    def check(self, roles: tuple[str, ...]) -> None:
        """Refuse now what a process of each of ``roles`` would refuse as it starts (its Zenoh
        configuration, the key file), so that a bad one stops a run before anything is written."""
        if self.key_file is not None and not self.insecure:
            RunSecret.load(Path(self.key_file))
        for role in roles:
            self.build(role)
        for endpoint in self.listen:
            if _parts(endpoint)[3] == "0" and not self.connect:
                raise ConfigError(f"--listen: expected a port of its own (the run's processes connect to it), got "
                                  f"{endpoint!r}")
            _check_free(endpoint)
        peer = self.mode == "peer" or (self.mode is None and self.config_file is None)  # Zenoh's default mode
        if (self.mode == "client" or peer) and self.connect:
            # A run's processes meet only through these endpoints: none reachable, none would ever meet.
            _check_reachable(self.connect, "a Zenoh router to connect to in client mode" if self.mode == "client"
                             else "a Zenoh router or peer to connect to, where the run's processes meet")

    def with_key(self, key_file: str | None, insecure: bool) -> ZenohOptions:
        """These options with the run's key file (or ``--insecure``) in place of their own."""
        return dataclasses.replace(self, key_file=None if insecure else key_file, insecure=insecure)

    def secret(self) -> RunSecret | None:
        """The run's key, None with ``--insecure``; an error if neither is given."""
        if self.insecure:
            return None
        if self.key_file is None:
            raise ConfigError("--key-file: expected the run's key file (ncs keygen FILE makes one; ncs run hands "
                              "its own to its processes), or --insecure to run without authentication")
        return RunSecret.load(Path(self.key_file))

    def with_connect(self, *endpoints: str) -> ZenohOptions:
        """These options with extra connect endpoints, unless a file or endpoints are given."""
        if self.config_file is not None or self.connect:
            return self
        return dataclasses.replace(self, connect=tuple(endpoints))

    def config_of(self, role: str | None) -> str | None:
        """The configuration file of ``role``: ``config_file`` with ``{role}`` replaced."""
        if self.config_file is None or ROLE_FIELD not in self.config_file:
            return self.config_file
        if role is None:
            raise ConfigError(f"--zenoh-config: expected a file name without {ROLE_FIELD} here, "
                              f"got {self.config_file!r}")
        return _check_file(self.config_file.replace(ROLE_FIELD, role))

    def build(self, role: str | None = None):  # -> zenoh.Config; imported lazily so the pure core never loads zenoh
        """The zenoh.Config of ``role``'s process: the file if given, then the loopback defaults, then the options."""
        import zenoh

        if self.mode == "client" and not self.connect and self.config_file is None:
            # (else Zenoh's own "No peer specified and multicast scouting deactivated!", once the session opens)
            raise ConfigError("--connect: expected the endpoint of a router to connect to in client mode "
                              "(--mode client), got none")
        config_file = self.config_of(role)
        if config_file is not None:
            try:
                conf = zenoh.Config.from_file(config_file)
            except Exception as exc:
                raise ConfigError(f"--zenoh-config: expected a Zenoh configuration file (JSON5), got "
                                  f"{config_file!r}: {zenoh_error_text(exc)}") from exc
        else:
            conf = zenoh.Config()
            conf.insert_json5("mode", json.dumps(self.mode or "peer"))
            conf.insert_json5("scouting/multicast/enabled", "false")
        if config_file is not None:
            _check_file_endpoints(conf, config_file)
        if self.mode is not None:
            conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        return conf


def _check_file_endpoints(conf: Any, config_file: str) -> None:
    """The endpoints a Zenoh configuration file lists, checked as --connect and --listen are (else Zenoh's own
    "invalid port value", naming nothing, once the session opens after the start)."""
    for section in ("connect", "listen"):
        try:
            listed = json.loads(conf.get_json(f"{section}/endpoints"))
        except Exception:  # (no such key, or a form this check does not know: Zenoh judges it)
            continue
        # A list, or one per mode ({"router": [...], "peer": [...]}).
        groups = listed.values() if isinstance(listed, dict) else [listed]
        for group in groups:
            for endpoint in group if isinstance(group, list) else []:
                if isinstance(endpoint, str):
                    try:
                        check_endpoint(f"--{section}", endpoint)
                    except ConfigError as exc:
                        raise ConfigError(f"--zenoh-config {config_file}: {section}/endpoints: "
                                          f"{str(exc).split(': ', 1)[1]}") from None


#: Zenoh's link protocols whose address is HOST:PORT.
HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
#: Those whose address is something else (a path, a device, a vsock address): passed on unchecked.
OTHER_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?)$")


def _parts(endpoint: str) -> tuple[str, str, str, str]:
    """(proto, address, host, port) of ``proto/host:port``, Zenoh's ``#metadata`` and ``?configuration``
    left out of the address."""
    proto, _, address = endpoint.partition("/")
    address = address.split("#", 1)[0].split("?", 1)[0]
    host, _, port = address.rpartition(":")
    return proto, address, host, port


def check_endpoint(flag: str, endpoint: str) -> str:
    """``endpoint`` if it is a Zenoh endpoint ``<proto>/<address>``, with HOST:PORT for IP protocols
    (port 0, any free port, only to listen on)."""
    form = f"<proto>/<host>:<port>, e.g. tcp/127.0.0.1:7447 (proto one of {', '.join(HOST_PORT_PROTOCOLS)})"
    proto, address, host, port = _parts(endpoint)
    if proto in OTHER_PROTOCOLS and address:
        return endpoint
    if proto not in HOST_PORT_PROTOCOLS or not _HOST.match(host) or not port.isdigit() \
            or not (0 if flag == "--listen" else 1) <= int(port) <= 65535 or _bad_ipv4(host):
        raise ConfigError(f"{flag}: expected {form}, got {endpoint!r}")
    return endpoint


def reachable(endpoint: str) -> str:
    """The endpoint to connect to a process listening on ``endpoint`` from this host (0.0.0.0: loopback)."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto not in HOST_PORT_PROTOCOLS or not host:
        return endpoint
    return f"{proto}/{ {'0.0.0.0': '127.0.0.1', '[::]': '[::1]'}.get(host, host)}:{port}"


def _socket_address(endpoint: str) -> tuple[str, socket.SocketKind, tuple[Any, ...], int] | None:
    """(proto, socket type, address, family) of a tcp or udp endpoint, None for any other or unresolved."""
    proto, _, host, port = _parts(endpoint)
    kind = {"tcp": socket.SOCK_STREAM, "udp": socket.SOCK_DGRAM}.get(proto)
    if kind is None:
        return None
    try:
        family, _, _, _, resolved = socket.getaddrinfo(host.strip("[]"), int(port), type=kind)[0]
    except (OSError, ValueError, IndexError):
        return None
    return proto, kind, resolved, family


def _check_free(endpoint: str) -> None:
    """Refuse a --listen endpoint that this host cannot listen on now (a port in use, an address not here)."""
    found = _socket_address(endpoint)
    if found is None or found[2][1] == 0:
        return
    _, kind, address, family = found
    with socket.socket(family, kind) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh's listener binds
        try:
            probe.bind(address)
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EADDRNOTAVAIL, errno.EACCES):
                raise ConfigError(f"--listen: expected an endpoint this host can listen on now, got {endpoint!r} "
                                  f"({exc.strerror})") from None


def _check_reachable(endpoints: tuple[str, ...], expected: str, timeout_s: float = 1.0) -> None:
    """Refuse --connect when none of its tcp endpoints takes a connection (a router down, a wrong port)."""
    reasons = []
    for endpoint in endpoints:
        found = _socket_address(endpoint)
        if found is None or found[0] != "tcp":
            return  # another protocol: left to Zenoh
        _, kind, address, family = found
        with socket.socket(family, kind) as probe:
            probe.settimeout(timeout_s)
            try:
                probe.connect(address)
                return
            except OSError as exc:
                reasons.append(f"{endpoint}: {exc.strerror or 'no answer'}")
    raise ConfigError(f"--connect: expected {expected}, got none reachable ({'; '.join(reasons)})")


def _bad_ipv4(host: str) -> bool:
    """Whether ``host`` looks like an IPv4 address (four numbers) with a part above 255."""
    parts = host.split(".")
    return len(parts) == 4 and all(p.isdigit() for p in parts) and any(int(p) > 255 for p in parts)


def _template_folder_may_exist(template: str) -> bool:
    """Whether the folder of a ``{role}`` file name exists (or is itself a template)."""
    folder = Path(template).parent
    return ROLE_FIELD in str(folder) or folder.is_dir()


def _check_file(path: str) -> str:
    if not Path(path).is_file():
        raise ConfigError(f"--zenoh-config: expected an existing file, got {path!r}")
    return path


def zenoh_error_text(exc: BaseException) -> str:
    """Zenoh's message in one line, without the Rust source location it ends with."""
    text = " ".join(str(exc).split())
    return re.sub(r"\s+at /\S+\.rs:\d+\.?$", "", text)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago on ``host``."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def open_session(options: ZenohOptions, role: str | None = None):
    """Open a Zenoh session (``role``'s); use it as ``with open_session(opts) as session:``."""
    import zenoh

    return zenoh.open(options.build(role))


#: At most this many live tokens a query keeps (those its caller's filter accepts).
MAX_LIVE_KEYS = 4096
#: How long a liveliness query may take before its replies so far are taken as the answer.
LIVE_QUERY_S = 5.0


def live_keys(session: Any, key_expr: str, keep: Callable[[str], bool], limit: int = MAX_LIVE_KEYS,
              timeout_s: float = LIVE_QUERY_S) -> set[str]:
    """The key expressions of the live liveliness tokens matching ``key_expr`` that ``keep`` accepts.

    Replies are taken by a callback on Zenoh's network thread (:func:`~runtime.callbacks.direct_callback`,
    no Python thread of its own to outlive the query), not zenoh's default channel: that channel
    holds 256 replies, and a query with more (an outsider's tokens need no key) never returns. Tokens are not
    authenticated, so only those ``keep`` accepts are kept, at most ``limit`` of them; a query
    that has not ended after ``timeout_s`` gives what came so far.
    """
    found: set[str] = set()
    lock = threading.Lock()
    ended = threading.Event()

    def on_reply(reply: Any) -> None:
        ok = reply.ok
        if ok is None:
            return
        key = str(ok.key_expr)
        if keep(key):
            with lock:
                if len(found) < limit:
                    found.add(key)

    session.liveliness().get(key_expr, direct_callback(on_reply, ended.set), timeout=timeout_s)
    ended.wait(timeout_s + 1.0)
    with lock:
        return set(found)
