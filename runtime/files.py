"""A process's result files, fetched over Zenoh by ``ncs start`` when it runs on another host.

A hand-started plant or controller given ``--serve-files`` opens a second session of its
own before its run (:class:`FileServer`): it declares the liveliness token
``ncs/<run>/alive/<role>-files`` and a queryable ``ncs/<run>/ctl/files/<role>/<name>`` for each
file. Queries are taken from a channel on the main thread, never answered in a Zenoh
callback, and only once the run has ended and the files are complete: a query made earlier
waits in the channel. The server lingers until each file has been fetched once, or
:data:`LINGER_S` passes.

``ncs start`` asks the liveliness tokens who serves files and fetches them
(:func:`fetch_served_files`) before it stops listening; files of processes that do not
serve theirs must be in its own ``--out`` (the processes were given the same directory).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from ncs.core.errors import ProcessFailure
from ncs.loop.tracefile import write_bytes_atomic
from ncs.network.keys import RunKeys
from ncs.runtime.session import ZenohOptions, live_keys

#: What each role serves (the files ``ncs start`` needs to merge the trace).
SERVED_FILES = {"plant": ("plant_trace.csv",), "controller": ("controller_log.csv",)}
#: How long a file server waits for its files to be fetched after the run.
LINGER_S = 30.0
#: How long ``ncs start`` waits for one file.
FETCH_TIMEOUT_S = 30.0
SERVER_SUFFIX = "-files"
#: How long a file server keeps its session open after the last file was fetched (its reply still leaving).
FLUSH_S = 1.0


def file_key(keys: RunKeys, role: str, name: str) -> str:
    """``ncs/<run>/ctl/files/<role>/<name>``."""
    return f"{keys.root}/ctl/files/{role}/{name}"


class FileServer:
    """Serve ``names`` from ``directory`` for ``role`` of run ``keys`` (see the module); a context manager.

    ``name``: the process's name on the keys if not its role (a fleet worker's, ``plant-w0``); its
    names may then be paths under ``directory`` (``robots/r0/plant_trace.csv``).
    """

    def __init__(self, keys: RunKeys, role: str, options: ZenohOptions, directory: Path,
                 names: Iterable[str] | None = None, name: str | None = None) -> None:
        self.keys = keys
        self.role = role
        self.name = name or role
        self.options = options
        self.directory = directory
        self.names = tuple(SERVED_FILES[role] if names is None else names)

    def __enter__(self) -> FileServer:
        import zenoh

        self.session = zenoh.open(self.options.build(self.role))
        self._queryables = {name: self.session.declare_queryable(file_key(self.keys, self.name, name))
                            for name in self.names}
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name + SERVER_SUFFIX))
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self._token.undeclare()
            for queryable in self._queryables.values():
                queryable.undeclare()
        finally:
            self.session.close()

    def serve(self, linger_s: float = LINGER_S) -> set[str]:
        """Answer queries until every file has been fetched once and ``FLUSH_S`` more have passed, or
        ``linger_s`` passes; the names fetched.

        The last reply is queued, not sent, when it returns: closing the session at once lost it
        (a fleet worker's last trace, every time through a router here), so the server keeps
        answering a little longer before it closes.
        """
        fetched: set[str] = set()
        deadline = time.monotonic() + linger_s
        print(f"{time.strftime('%H:%M:%S')} {self.name}: serving {', '.join(self.names)} to ncs start "
              f"for up to {linger_s:.0f} s", file=sys.stderr, flush=True)
        all_fetched: float | None = None
        while time.monotonic() < deadline:
            if all_fetched is None and len(fetched) == len(self.names):
                all_fetched = time.monotonic()
            if all_fetched is not None and time.monotonic() - all_fetched >= FLUSH_S:
                break
            answered = False
            for name, queryable in self._queryables.items():
                query = queryable.try_recv()
                if query is None:
                    continue
                answered = True
                self._answer(query, name)
                fetched.add(name)
            if not answered:
                time.sleep(0.02)
        return fetched

    def _answer(self, query: Any, name: str) -> None:
        try:
            payload = (self.directory / name).read_bytes()
        except OSError as exc:
            query.reply_err(f"{self.name}: cannot read {self.directory / name}: {exc.strerror}".encode())
        else:
            query.reply(query.key_expr, payload)
        finally:
            query.drop()


def serving_roles(session: Any, keys: RunKeys) -> set[str]:
    """The roles whose file server is up, from their liveliness tokens."""
    servers = live_keys(session, f"{keys.root}/alive/*", lambda key: key.endswith(SERVER_SUFFIX))
    return {key.rsplit("/", 1)[-1][: -len(SERVER_SUFFIX)] for key in servers}


def fetch_file(session: Any, keys: RunKeys, role: str, name: str, target: Path,
               timeout_s: float = FETCH_TIMEOUT_S) -> None:
    """Fetch ``name`` from ``role``'s file server into ``target`` (written atomically)."""
    deadline = time.monotonic() + timeout_s
    last_error = "no reply"
    while time.monotonic() < deadline:
        for reply in session.get(file_key(keys, role, name), timeout=min(5.0, timeout_s)):
            if reply.ok is not None:
                write_bytes_atomic(target, reply.ok.payload.to_bytes())
                return
            last_error = reply.err.payload.to_string()
        time.sleep(0.1)
    raise ProcessFailure(f"ncs start: expected {name} from the {role}'s file server within {timeout_s:.0f} s, "
                         f"got {last_error}")


def serving(work: Callable[[], dict], keys: RunKeys, role: str, options: ZenohOptions, directory: Path,
            names: Iterable[str] | None = None, name: str | None = None) -> Callable[[], dict]:
    """``work``, with the files ``names`` (by default its role's) served to ``ncs start`` once it is done."""

    def served() -> dict:
        with FileServer(keys, role, options, directory, names, name) as server:
            report = work()
            server.serve()
        return report

    return served


def fetch_served_files(session: Any, keys: RunKeys, directory: Path) -> list[Path]:
    """Fetch the files of every role that serves them into ``directory``; the files fetched."""
    fetched = []
    for role in sorted(serving_roles(session, keys)):
        for name in SERVED_FILES.get(role, ()):
            fetch_file(session, keys, role, name, directory / name)
            fetched.append(directory / name)
    return fetched
