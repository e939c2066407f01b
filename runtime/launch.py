"""Start a run's children from a preloaded fork server rather than a fresh interpreter each.

A child's command line is ``python -m MODULE ARGS``. Started with :mod:`subprocess`, every child
imports numpy, pydantic, Zenoh's bindings and the testbed again: about 0.75 s of CPU each, and a
run has four children or more on two cores. Here the first launch starts a fork server: a fresh
interpreter (exec'd, so it never holds a Zenoh session or another thread) that imports ``MODULE``
once and then forks on request. Each child is such a fork: it takes the command line as its
process title (what ``ps`` and ``pgrep -f`` show), its own session (``setsid``), environment,
working folder and log file, as :class:`subprocess.Popen` would give it, and calls
``MODULE.main()`` with ``sys.argv = [MODULE, *ARGS]``. The server reaps its children and reports
each exit code, as ``Popen.wait`` does (−N: killed by signal N). It exits when the process that
started it does; children still running go on, as ``Popen``'s would.

Unlike :mod:`multiprocessing`'s fork server, it pickles nothing and does not import the caller's
main module again in each child. :func:`launch` uses :class:`subprocess.Popen` for any other
command line (a wrapper such as ``ip netns exec`` in front) and where ``NCS_LAUNCH=exec`` is set.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol

#: ``NCS_LAUNCH=exec`` starts every child with ``subprocess`` (a fresh interpreter each).
LAUNCH_ENV = "NCS_LAUNCH"
#: How long a fork may take to be reported and to become its own session leader (it takes ms).
FORK_WAIT_S = 30.0
#: The exit code of a child whose server died before reporting it (its code is lost with it).
UNKNOWN_EXIT = 255


class Child(Protocol):
    """What the supervisor needs of a started child (a subset of :class:`subprocess.Popen`)."""

    pid: int

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...


class ForkServer:
    """A fork server importing ``module``, and the exit codes it reports (one per process)."""

    def __init__(self, module: str) -> None:
        self.module = module
        self.owner = os.getpid()
        # The children's matrices are small: BLAS threads (numpy starts them at its import, in the
        # server) would only compete with the loop, and a process with threads should not fork.
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        self._process = subprocess.Popen(
            [sys.executable, "-c", "from ncs.runtime.launch import serve; serve()", module],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, close_fds=True, start_new_session=True)
        self._changed = threading.Condition()
        self._forked: list[int] = []
        self._codes: dict[int, int] = {}
        self._gone = False
        self._send = threading.Lock()
        threading.Thread(target=self._read_replies, name=f"fork-server-{module}", daemon=True).start()

    def _read_replies(self) -> None:
        assert self._process.stdout is not None
        for line in self._process.stdout:
            kind, pid, *code = json.loads(line)
            with self._changed:
                if kind == "forked":
                    self._forked.append(pid)
                else:
                    self._codes[pid] = code[0]
                self._changed.notify_all()
        with self._changed:
            self._gone = True
            self._changed.notify_all()

    def fork(self, args: Sequence[str], log: Path, env: Mapping[str, str], title: str) -> int:
        """Ask for one child; its pid."""
        request = {"args": list(args), "log": str(log), "env": dict(env), "cwd": os.getcwd(), "title": title}
        assert self._process.stdin is not None
        with self._send:  # one request at a time: its reply is the next "forked"
            with self._changed:
                self._forked.clear()
            self._process.stdin.write(json.dumps(request).encode() + b"\n")
            self._process.stdin.flush()
            with self._changed:
                if not self._changed.wait_for(lambda: self._forked or self._gone, FORK_WAIT_S):
                    raise OSError(f"the fork server for {self.module} did not fork within {FORK_WAIT_S:g} s")
                if not self._forked:
                    raise OSError(f"the fork server for {self.module} exited (its error, if any, is above)")
                return self._forked.pop()

    def returncode(self, pid: int) -> int | None:
        with self._changed:
            return self._code(pid)

    def wait(self, pid: int, timeout: float | None) -> int | None:
        with self._changed:
            self._changed.wait_for(lambda: self._code(pid) is not None, timeout)
            return self._code(pid)

    def _code(self, pid: int) -> int | None:
        if pid in self._codes:
            return self._codes[pid]
        if self._gone and not _alive(pid):
            return UNKNOWN_EXIT
        return None

    @property
    def running(self) -> bool:
        return not self._gone and self._process.poll() is None


class ForkedChild:
    """A child forked by the server, with :class:`subprocess.Popen`'s ``pid``, ``poll`` and ``wait``."""

    def __init__(self, server: ForkServer, pid: int, args: Sequence[str]) -> None:
        self._server = server
        self.pid = pid
        self.args = list(args)

    @property
    def returncode(self) -> int | None:
        """The exit code, −N if killed by signal N, None while it runs."""
        return self._server.returncode(self.pid)

    def poll(self) -> int | None:
        return self._server.returncode(self.pid)

    def wait(self, timeout: float | None = None) -> int:
        code = self._server.wait(self.pid, timeout)
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code


class Launcher:
    """Starts children: forked from a fork server per module where it can, else with ``subprocess``."""

    def __init__(self) -> None:
        self._servers: dict[str, ForkServer] = {}
        self._lock = threading.Lock()

    def server(self, module: str) -> ForkServer:
        """This process's fork server for ``module``, started now if it is not running."""
        with self._lock:
            server = self._servers.get(module)
            if server is None or server.owner != os.getpid() or not server.running:
                server = self._servers[module] = ForkServer(module)
            return server

    def launch(self, cmd: Sequence[str], log: Path, env: Mapping[str, str]) -> Child:
        """Start ``cmd`` in a session of its own, stdout and stderr to ``log``, stdin from /dev/null."""
        parsed = module_command(cmd)
        if parsed is not None and env.get(LAUNCH_ENV, "fork") != "exec":
            module, args = parsed
            server = self.server(module)
            child = ForkedChild(server, server.fork(args, log, env, " ".join(cmd)), cmd)
            _await_session(child)
            return child
        with open(log, "wb") as out:
            return subprocess.Popen(list(cmd), stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=dict(env), start_new_session=True)


#: The process's launcher: a fork server is a resource of the process, like its open files.
LAUNCHER = Launcher()


def launch(cmd: Sequence[str], log: Path, env: Mapping[str, str]) -> Child:
    """:meth:`Launcher.launch` with the process's launcher."""
    return LAUNCHER.launch(cmd, log, env)


def prestart(module: str) -> None:
    """Start the fork server for ``module`` now; it imports while the caller goes on.

    ``ncs run`` calls this first thing, so that the server's imports overlap its own.
    """
    LAUNCHER.server(module)


def module_command(cmd: Sequence[str]) -> tuple[str, list[str]] | None:
    """``(MODULE, ARGS)`` of a command line ``[sys.executable, "-m", MODULE, *ARGS]``, else None."""
    if len(cmd) >= 3 and cmd[0] == sys.executable and cmd[1] == "-m":
        return cmd[2], list(cmd[3:])
    return None


def _await_session(child: ForkedChild) -> None:
    """Popen(start_new_session=True) returns with the child its own session leader; so does launch(),
    or a signal to its process group right after the launch could miss it."""
    deadline = time.monotonic() + FORK_WAIT_S
    while time.monotonic() < deadline and child.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            if os.getsid(child.pid) == child.pid:
                return
        time.sleep(0.0005)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# -- the server's side -------------------------------------------------------------------------
def serve() -> None:
    """The fork server's main: import the module, then fork on each request line and report exits."""
    module = sys.argv[1]
    importlib.import_module(module)
    requests, replies = sys.stdin.fileno(), sys.stdout.fileno()
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # only to wake the select below
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is for the process that started it
    pending = b""
    while True:
        try:
            ready, _, _ = select.select([requests, wake_r], [], [])
        except InterruptedError:
            continue
        if wake_r in ready:
            os.read(wake_r, 4096)
            _reap(replies)
        if requests in ready:
            chunk = os.read(requests, 1 << 16)
            if not chunk:  # the process that started it is gone
                return
            pending += chunk
            while b"\n" in pending:
                line, pending = pending.split(b"\n", 1)
                pid = os.fork()
                if pid == 0:
                    # The child leaves the server's loop for good: MODULE.main() then the exit, with
                    # its atexit handlers, traceback or SystemExit code, as `python -m` would.
                    signal.set_wakeup_fd(-1)
                    os.close(wake_r)
                    os.close(wake_w)
                    _become_child(module, json.loads(line))
                    importlib.import_module(module).main()
                    sys.exit(0)
                _reply(replies, ["forked", pid])
        _reap(replies)


def _reap(replies: int) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        _reply(replies, ["exited", pid, os.waitstatus_to_exitcode(status)])


def _reply(replies: int, message: list) -> None:
    os.write(replies, json.dumps(message).encode() + b"\n")


def _become_child(module: str, request: dict) -> None:
    """In the forked child: become what ``python -m MODULE ARGS`` would be before it runs."""
    import setproctitle

    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    # The title first: launch() returns once the child leads its session, and ps then shows it.
    setproctitle.setproctitle(request["title"])
    os.setsid()
    # Over the server's request and reply pipes (0 and 1) and its stderr (2).
    out = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    null = os.open(os.devnull, os.O_RDONLY)
    for fd, target in ((null, 0), (out, 1), (out, 2)):
        os.dup2(fd, target)
    os.close(out)
    os.close(null)
    os.environ.clear()
    os.environ.update(request["env"])
    os.chdir(request["cwd"])
    sys.argv = [module, *request["args"]]
