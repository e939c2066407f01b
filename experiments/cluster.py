"""Running a sweep's points on a Dask distributed cluster (``ncs sweep --scheduler tcp://HOST:PORT``).

Dask (the optional extra ``dask``) is imported only here, and only when a scheduler is named,
so that no other command pays for it. Each point runs on a worker into a temporary directory
there; what that directory holds comes back to the client as bytes (:func:`pack_dir`), and the
client writes it into the sweep directory (:func:`unpack_dir`) whole, in one rename, so that a
run directory with a ``summary.json`` is finished, as with the local pool's runs. A worker
that dies mid-point has written nothing on the client's side: the scheduler runs the point
again on another worker (up to its ``allowed-failures``, then :class:`ProcessFailure`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import secrets
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path, PurePosixPath
from typing import Any, TypeVar

from ncs.core.errors import ConfigError, ProcessFailure
from ncs.loop.tracefile import umask, write_bytes_atomic

R = TypeVar("R")

SCHEDULER_FORM = "tcp://HOST:PORT"
#: How long connecting to the scheduler may take before the sweep gives up (nothing is written before).
CONNECT_TIMEOUT_S = 10.0
INSTALL_HINT = "pip install 'zenoh-ncs-testbed[dask]'"
_ADDRESS = re.compile(r"tcp://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})")


class ClusterError(ConfigError):
    """A scheduler address is malformed or does not answer, or Dask is not installed."""


def parse_scheduler(text: str, option: str = "--scheduler") -> str:
    """``tcp://HOST:PORT`` (a host name, an IPv4 address or a bracketed IPv6 one; port 1 … 65535), as given."""
    match = _ADDRESS.fullmatch(text.strip())
    if match is None or not 1 <= int(match["port"]) <= 65535:
        raise ClusterError(f"{option}: expected a Dask scheduler address {SCHEDULER_FORM} "
                           f"(port 1 … 65535), got {text!r}")
    return text.strip()


def _distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise ClusterError(f"--scheduler: expected Dask distributed installed ({INSTALL_HINT}), "
                           f"got {exc}") from None
    return distributed


@contextlib.contextmanager
def connect(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[Any]:
    """A ``distributed.Client`` of the scheduler at ``address``, closed when the block ends.

    A scheduler that does not answer within ``timeout_s`` is a :class:`ClusterError` naming it.
    """
    distributed = _distributed()
    silent = _silent(address, timeout_s)
    if silent is not None:  # Dask retries a refused port until its timeout, and waits on a silent one for ever
        raise ClusterError(f"--scheduler: expected a Dask scheduler answering at {SCHEDULER_FORM} within "
                           f"{timeout_s:g} s, got {address!r} ({silent})")
    # Its own log lines of a failed connection would repeat the one error line.
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        client = distributed.Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"--scheduler: expected a Dask scheduler answering at {SCHEDULER_FORM} within "
                           f"{timeout_s:g} s, got {address!r} ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else 'no answer'})") from None
    finally:
        quiet.setLevel(level)
    try:
        yield client
    finally:
        client.close()


def _silent(address: str, timeout_s: float) -> str | None:
    """Why no Dask scheduler answers at ``address``, else None.

    A scheduler speaks first: it sends its handshake as soon as it accepts a connection. So a
    refused connection, or one accepted by something that says nothing for ``timeout_s``, is
    no scheduler; a host that does not answer at all is left to Dask's own timeout.
    """
    match = _ADDRESS.fullmatch(address)
    if match is None:
        return None
    try:
        with socket.create_connection((match["host"].strip("[]"), int(match["port"])), timeout=timeout_s) as probe:
            probe.settimeout(timeout_s)
            return None if probe.recv(1) else "it closed the connection at once"
    except ConnectionRefusedError as exc:
        return exc.strerror or "Connection refused"
    except TimeoutError:
        return "no answer"
    except OSError:
        return None


def cluster_map(client: Any, fn: Callable[..., R], arg_tuples: Sequence[tuple[Any, ...]], names: Sequence[str],
                on_done: Callable[[int, R], None]) -> None:
    """``fn(*args)`` for each tuple on the cluster's workers; ``on_done(i, result)`` here as each finishes.

    All are submitted at once, as the local pool does; each result is fetched as soon as it is
    ready and then released, so the cluster holds only what the client has not read yet. An
    error (the point's own, re-raised here, or a worker that died too often) cancels the rest.
    ``names``: one per tuple, in the task's key (what the dashboard shows).
    """
    distributed = _distributed()
    token = secrets.token_hex(4)
    futures = {client.submit(fn, *args, key=f"ncs-point-{name}-{token}", pure=False): i
               for i, (args, name) in enumerate(zip(arg_tuples, names, strict=True))}
    try:
        for future in distributed.as_completed(futures, loop=client.loop):
            i = futures[future]
            try:
                result = future.result()
            except distributed.KilledWorker as exc:
                raise ProcessFailure(f"point {names[i]}: expected a result, got none: every worker that ran it "
                                     f"died ({exc})") from None
            on_done(i, result)
            future.release()
    except BaseException:
        client.cancel(list(futures))
        raise


def pack_dir(path: Path) -> dict[str, bytes]:
    """Every file under ``path``, by its POSIX path relative to it."""
    return {file.relative_to(path).as_posix(): file.read_bytes() for file in sorted(path.rglob("*")) if file.is_file()}


def unpack_dir(files: dict[str, bytes], path: Path) -> None:
    """Write what :func:`pack_dir` read as the directory ``path``, whole or not at all.

    The files go into a hidden folder beside ``path``, which then replaces it in one rename, so
    that an interruption (Ctrl-C) leaves either the earlier directory or this one, never a mix.
    The names come from a worker: each must be a plain relative path inside ``path``.
    """
    for name in files:
        parts = PurePosixPath(name).parts if isinstance(name, str) else ()
        if not parts or PurePosixPath(name).is_absolute() or ".." in parts or "\\" in name:
            raise ProcessFailure(f"{path}: expected file names inside the run directory from the worker, got {name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.incoming-", dir=path.parent))
    try:
        for name, data in files.items():
            target = staging.joinpath(*PurePosixPath(name).parts)
            target.parent.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(target, data)
        os.chmod(staging, 0o777 & ~umask())  # mkdtemp's 0700 is not what a run directory gets
        if path.exists():
            shutil.rmtree(path)  # an unfinished earlier attempt: a point's directory is the sweep's own
        os.replace(staging, path)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
