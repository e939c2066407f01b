"""Start a run's children from a preloaded fork server rather than a fresh interpreter each.

A child's command line is ``python -m MODULE ARGS``. Started with :mod:`subprocess`, every child
imports numpy, pydantic, Zenoh's bindings and the testbed again: about 0.75 s of CPU each, and a
run has four children or more on two cores. Here the first launch starts a fork server: a fresh
interpreter (exec'd, so it never holds a Zenoh session or another thread) that imports ``MODULE``
once and then forks on request. ``ncs run`` instead forks its server from itself, once it has
imported the application and ``MODULE`` and before it opens a session (:func:`prestart` with
``here``): its imports then serve the children too, where a fresh server would import the same
again (0.4–0.5 s of CPU, which on two shared cores the command's own imports slowed to 1 s). It
does so only while it runs one thread (:func:`forkable`: none of BLAS's, none of Zenoh's); the
fork drops the caller's files, atexit and signal handlers, as an exec'd server never had them.
Each child is such a fork: it takes the command line as its process title (what ``ps`` and
``pgrep -f`` show), its own session (``setsid``), umask, environment, working folder and log
file, as :class:`subprocess.Popen` would give it, and calls ``MODULE.main()`` with
``sys.argv = [MODULE, *ARGS]``, ending as ``python -m`` would but without the interpreter's
teardown (:func:`end_as_main`). The server reaps its children and reports
each exit code, as ``Popen.wait`` does (−N: killed by signal N). It exits when the process that
started it does; children still running go on, as ``Popen``'s would (and then end themselves:
their parent, the server, is gone).

Requests go to the server's stdin and replies come back on a pipe of their own (its stdout is
/dev/null, so nothing a module prints at import can garble them), each request with an id that
its reply echoes: a launch that gives up waiting (a timeout, a Ctrl-C) has its child killed when
the reply comes. Each child's exit code is kept in a record of its own, so a pid the system
reuses never inherits one. Unlike :mod:`multiprocessing`'s fork server, it pickles nothing and
does not import the caller's main module again in each child.

What an interpreter reads as it starts (``PYTHON*``, the locale) is the server's in a fork, so a
launch whose environment differs there gets a fresh interpreter; so does any other command line
(a wrapper such as ``ip netns exec`` in front) and every launch under ``NCS_LAUNCH=exec``. BLAS
runs on one thread in forked children (``OPENBLAS_NUM_THREADS=1``).
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import itertools
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Protocol

from ncs.core.filemode import umask

#: The module every child of a run runs: ``python -m CHILD_MODULE ROLE ...`` (the command line).
CHILD_MODULE = "ncs.cli.process_app"
#: ``NCS_LAUNCH=exec`` starts every child with ``subprocess`` (a fresh interpreter each).
LAUNCH_ENV = "NCS_LAUNCH"
#: What it may say (unset: fork).
LAUNCH_MODES = ("fork", "exec")
#: How long a fork may take to be reported and to become its own session leader (it takes ms).
FORK_WAIT_S = 30.0
#: The exit code of a child whose server died before reporting it (its code is lost with it).
UNKNOWN_EXIT = 255
#: With the server gone, how often a wait looks whether the child still runs, s.
GONE_POLL_S = 0.05
#: Besides PYTHON*: what an interpreter reads as it starts, so a child must see the server's.
STARTUP_VARIABLES = frozenset({"LANG", "LC_ALL", "LC_CTYPE"})


class Child(Protocol):
    """What the supervisor needs of a started child (a subset of :class:`subprocess.Popen`)."""

    pid: int

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...


class _Exit:
    """One forked child's exit code, filled in by the reader thread (its own record, so that a pid the
    system reuses for a later child never inherits it)."""

    __slots__ = ("code",)

    def __init__(self) -> None:
        self.code: int | None = None


class ForkServer:
    """A fork server importing ``module``, and the children it forked (one per module and process).

    Requests and replies carry an id, so that a reply always reaches the launch that asked: a child
    whose launch gave up waiting (a timeout, a Ctrl-C) is killed when its reply comes.
    """

    def __init__(self, module: str, here: bool = False) -> None:
        self.module = module
        self.owner = os.getpid()
        self.startup_env = _startup_env(os.environ)
        replies_r, replies_w = os.pipe()
        if here:
            # What the children import, imported here first: the caller has most of it already.
            _preload(module)
        try:
            if here and forkable():
                self._process: subprocess.Popen | _ServerHere = _ServerHere(module, replies_w)
            else:
                # The children's matrices are small: BLAS threads (numpy starts them at its import, in
                # the server) would only compete with the loop, and a process with threads should not fork.
                env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
                self._process = subprocess.Popen(
                    [sys.executable, "-c", "from ncs.runtime.launch import serve; serve()", module, str(replies_w)],
                    stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, env=env, pass_fds=(replies_w,),
                    start_new_session=True)
        finally:
            os.close(replies_w)
        #: Whether the server is a fork of this process (else a fresh interpreter).
        self.here = isinstance(self._process, _ServerHere)
        self._replies = os.fdopen(replies_r, "rb")
        self._changed = threading.Condition()
        self._ids = itertools.count()
        self._answers: dict[int, tuple[int, _Exit]] = {}
        self._abandoned: set[int] = set()
        self._children: dict[int, _Exit] = {}
        self._gone = False
        self._send = threading.Lock()
        threading.Thread(target=self._read_replies, name=f"fork-server-{module}", daemon=True).start()

    def _read_replies(self) -> None:
        try:
            for line in self._replies:
                kind, *fields = json.loads(line)
                with self._changed:
                    if kind == "forked":
                        request_id, pid = fields
                        record = self._children[pid] = _Exit()
                        if request_id in self._abandoned:
                            self._abandoned.discard(request_id)
                            _kill(pid)
                        else:
                            self._answers[request_id] = (pid, record)
                    elif kind == "exited":
                        pid, code = fields
                        record = self._children.pop(pid, None)
                        if record is not None:
                            record.code = code
                    self._changed.notify_all()
        except (ValueError, TypeError):  # not the protocol: the server is no use any more
            self._process.kill()
        finally:
            with self._changed:
                self._gone = True
                self._changed.notify_all()

    def fork(self, args: Sequence[str], log: Path, env: Mapping[str, str], title: str) -> tuple[int, _Exit]:
        """Ask for one child: its pid and exit record."""
        request_id = next(self._ids)
        request = {"id": request_id, "args": list(args), "log": str(log), "env": dict(env), "cwd": os.getcwd(),
                   "umask": umask(), "title": title}
        assert self._process.stdin is not None
        try:
            with self._send:
                self._process.stdin.write(json.dumps(request).encode() + b"\n")
                self._process.stdin.flush()
            with self._changed:
                if not self._changed.wait_for(lambda: request_id in self._answers or self._gone, FORK_WAIT_S):
                    raise OSError(f"the fork server for {self.module} did not fork within {FORK_WAIT_S:g} s")
                if request_id not in self._answers:
                    raise OSError(f"the fork server for {self.module} exited (its error, if any, is above)")
                return self._answers.pop(request_id)
        except BaseException:
            with self._changed:
                answered = self._answers.pop(request_id, None)
                if answered is None:
                    self._abandoned.add(request_id)
            if answered is not None:
                _kill(answered[0])
            raise

    def wait(self, pid: int, record: _Exit, timeout: float | None) -> int | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._changed:
            while (code := self._code(pid, record)) is None:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                # Once the server is gone, nothing notifies: look again every so often.
                step = GONE_POLL_S if self._gone else remaining
                if step is not None and remaining is not None:
                    step = min(step, remaining)
                self._changed.wait(step)
            return code

    def returncode(self, pid: int, record: _Exit) -> int | None:
        with self._changed:
            return self._code(pid, record)

    def _code(self, pid: int, record: _Exit) -> int | None:
        if record.code is None and self._gone and not _alive(pid):
            record.code = UNKNOWN_EXIT  # reaped by the system instead, its code lost with the server
        return record.code

    @property
    def running(self) -> bool:
        return not self._gone and self._process.poll() is None

    def forget(self) -> None:
        """In a forked copy of the owner: drop the server's pipes, so that it still ends with the owner."""
        for stream in (self._process.stdin, self._replies):
            with contextlib.suppress(OSError, AttributeError):
                os.close(stream.fileno())


class _ServerHere:
    """The fork server as a fork of this process, which has imported ``module`` already (what
    :class:`ForkServer` needs of a :class:`subprocess.Popen`: ``pid``, ``stdin``, ``poll``, ``kill``)."""

    def __init__(self, module: str, replies: int) -> None:
        requests_r, requests_w = os.pipe()
        for stream in (sys.stdout, sys.stderr):  # else the server and its children would print it again
            with contextlib.suppress(Exception):
                stream.flush()
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                os.close(requests_w)
                _serve_here(module, requests_r, replies)
            except BaseException:  # as the exec'd server's would: its traceback on stderr, exit code 1
                code = 1
                with contextlib.suppress(Exception):
                    traceback.print_exc()
                    sys.stderr.flush()
            finally:
                os._exit(code)
        os.close(requests_r)
        self.pid = pid
        self.stdin = os.fdopen(requests_w, "wb")
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:
                self.returncode = UNKNOWN_EXIT
            else:
                if pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGKILL)


def forkable() -> bool:
    """Whether this process may fork a server of its own: one thread only, native ones included
    (BLAS's, Zenoh's: a process holding a Zenoh session has some), as far as /proc tells."""
    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:
        return False


class ForkedChild:
    """A child forked by the server, with :class:`subprocess.Popen`'s ``pid``, ``poll`` and ``wait``."""

    def __init__(self, server: ForkServer, pid: int, record: _Exit, args: Sequence[str]) -> None:
        self._server = server
        self._record = record
        self.pid = pid
        self.args = list(args)

    @property
    def returncode(self) -> int | None:
        """The exit code, −N if killed by signal N, None while it runs."""
        return self._server.returncode(self.pid, self._record)

    def poll(self) -> int | None:
        return self._server.returncode(self.pid, self._record)

    def wait(self, timeout: float | None = None) -> int:
        code = self._server.wait(self.pid, self._record, timeout)
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code


class Launcher:
    """Starts children: forked from a fork server per module where it can, else with ``subprocess``."""

    def __init__(self) -> None:
        self._servers: dict[str, ForkServer] = {}
        self._lock = threading.Lock()
        os.register_at_fork(after_in_child=self._forget)

    def _forget(self) -> None:
        for server in self._servers.values():
            server.forget()
        self._servers = {}
        self._lock = threading.Lock()

    def server(self, module: str, here: bool = False) -> ForkServer:
        """This process's fork server for ``module``, started now if it is not running (``here``: as
        a fork of this process, which then imports ``module``, if it is :func:`forkable`)."""
        with self._lock:
            server = self._servers.get(module)
            if server is None or server.owner != os.getpid() or not server.running:
                server = self._servers[module] = ForkServer(module, here)
            return server

    def launch(self, cmd: Sequence[str], log: Path, env: Mapping[str, str]) -> Child:
        """Start ``cmd`` in a session of its own, stdout and stderr to ``log``, stdin from /dev/null."""
        log = Path(log).absolute()
        parsed = module_command(cmd)
        if parsed is not None and env.get(LAUNCH_ENV, "fork") != "exec":
            module, args = parsed
            server = self.server(module)
            # What Python reads at its own start (PYTHONPATH, PYTHONHASHSEED, the locale…) is the
            # server's: a child asking for other values gets a fresh interpreter.
            if _startup_env(env) == server.startup_env:
                log.open("wb").close()  # a bad path fails here, as Popen's open would
                pid, record = server.fork(args, log, env, " ".join(cmd))
                child = ForkedChild(server, pid, record, cmd)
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


def prestart(module: str, here: bool = False) -> None:
    """Start the fork server for ``module`` now: a fresh interpreter, which imports while the caller
    goes on; ``here``: a fork of the caller, once it has imported what its children need.
    """
    LAUNCHER.server(module, here)


def module_command(cmd: Sequence[str]) -> tuple[str, list[str]] | None:
    """``(MODULE, ARGS)`` of a command line ``[sys.executable, "-m", MODULE, *ARGS]``, else None."""
    if len(cmd) >= 3 and cmd[0] == sys.executable and cmd[1] == "-m":
        return cmd[2], list(cmd[3:])
    return None


def _startup_env(env: Mapping[str, str]) -> dict[str, str]:
    """The variables an interpreter reads as it starts (OPENBLAS_NUM_THREADS aside: always 1 here)."""
    return {k: v for k, v in env.items() if k.startswith("PYTHON") or k in STARTUP_VARIABLES}


def _await_session(child: ForkedChild) -> None:
    """Popen(start_new_session=True) returns with the child its own session leader; so does launch(),
    or a signal to its process group right after the launch could miss it."""
    deadline = time.monotonic() + FORK_WAIT_S
    while time.monotonic() < deadline and child.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            if os.getsid(child.pid) == child.pid:
                return
        time.sleep(0.0005)


def _kill(pid: int) -> None:
    """SIGKILL a child and its group (it may not have made its session yet)."""
    for kill in (os.killpg, os.kill):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    """Whether ``pid`` still runs (a zombie does not)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            return stat.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# -- the server's side -------------------------------------------------------------------------
def serve() -> None:
    """The fork server's main (``argv``: MODULE, the reply fd): import, then fork on each request line.

    Besides MODULE it imports the modules MODULE names in ``FORK_PRELOAD``: those its children
    import only when they run (once in the server, rather than once in every child); then it
    calls MODULE's ``FORK_PREPARE`` (work every child would do first, done once).
    """
    import setproctitle

    module, replies = sys.argv[1], int(sys.argv[2])
    # `pkill -f ncs.cli.process_app` is for the children, not for the server that forks them.
    setproctitle.setproctitle(f"ncs fork server of pid {os.getppid()}")
    _preload(module)
    _serve_loop(module, sys.stdin.fileno(), replies)


def _preload(module: str) -> None:
    """Import ``module`` and what it names in ``FORK_PRELOAD``, then call its ``FORK_PREPARE``, if any."""
    imported = importlib.import_module(module)
    for name in getattr(imported, "FORK_PRELOAD", ()):
        # Only to save the children the import: one this Python lacks is theirs to miss (or not).
        with contextlib.suppress(ImportError):
            importlib.import_module(name)
    prepare = getattr(imported, "FORK_PREPARE", None)
    if prepare is not None:
        prepare()


def _serve_here(module: str, requests: int, replies: int) -> None:
    """In a fork of the launching process: become a server as :func:`serve`'s Popen would start it."""
    import setproctitle

    setproctitle.setproctitle(f"ncs fork server of pid {os.getppid()}")
    os.setsid()
    # What the launching process had registered to run at its exit is not the children's; logging's
    # own handler (registered at its import, as in an exec'd server) stays.
    atexit._clear()
    if "logging" in sys.modules:
        atexit.register(sys.modules["logging"].shutdown)
    null = os.open(os.devnull, os.O_RDWR)
    os.dup2(requests, 0)
    os.dup2(null, 1)
    # Only its stdin, stdout, stderr and the reply pipe, as subprocess's close_fds leaves a child.
    for fd in (null, requests):
        os.close(fd)
    os.closerange(3, replies)
    os.closerange(replies + 1, os.sysconf("SC_OPEN_MAX"))
    # No handler of the launcher's (SIGINT and SIGCHLD: the loop sets its own); a signal ignored where
    # it started (nohup) stays ignored, as an exec'd interpreter keeps it.
    for number in signal.valid_signals() - {signal.SIGINT, signal.SIGCHLD, signal.SIGKILL, signal.SIGSTOP}:
        with contextlib.suppress(OSError, ValueError):
            if callable(signal.getsignal(number)):
                signal.signal(number, signal.SIG_DFL)
    _serve_loop(module, 0, replies)


def _serve_loop(module: str, requests: int, replies: int) -> None:
    """Fork a child on each request line read from ``requests``; report on ``replies``."""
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
                request = json.loads(line)
                pid = os.fork()
                if pid == 0:
                    # The child leaves the server's loop for good: MODULE.main() then the exit, with
                    # its atexit handlers, traceback or SystemExit code, as `python -m` would.
                    signal.set_wakeup_fd(-1)
                    for fd in (wake_r, wake_w, replies):
                        os.close(fd)
                    _become_child(module, request)
                    end_as_main(importlib.import_module(module).main)
                _reply(replies, ["forked", request["id"], pid])
        _reap(replies)


def end_as_main(main: Callable[[], object]) -> None:
    """Run the process's ``main`` and end the process as ``python -m`` would, without the teardown.

    A ``SystemExit`` gives its code (a message is printed, code 1), any other exception goes to
    ``sys.excepthook`` and gives 1, an uncaught ``KeyboardInterrupt`` ends the process by
    SIGINT; the atexit handlers run, and stdout and stderr are flushed (a failed flush is
    reported and gives 120, as Python's own exit does). Then the process leaves with
    ``os._exit``: the interpreter's own teardown, which frees every object of every module one
    by one, took 0.5–0.8 s of CPU in a run's child with numpy, pydantic and Zenoh loaded, and
    0.2–0.3 s at the end of ``ncs``, while nothing is left to it (sessions and files are closed
    by ``with``), as :mod:`multiprocessing`'s forked children also skip it. A thread still
    running that is not a daemon (zenoh-python runs a callback handler's in one) is waited for
    first, as Python waits for such threads before its atexit handlers.
    """
    code, interrupted = _call_main(main)
    try:
        while waiting := [thread for thread in threading.enumerate()
                          if thread is not threading.main_thread() and not thread.daemon]:
            for thread in waiting:  # again, until none is left: a thread may have started another
                thread.join()
    except KeyboardInterrupt:  # a Ctrl-C while waiting for them: as Python's exit, reported, and the exit goes on
        with contextlib.suppress(Exception):
            print(f"Exception ignored in: {threading!r}", file=sys.stderr)
            traceback.print_exc()
    os._exit(_finish_as_main(code, interrupted))


def _call_main(main: Callable[[], object]) -> tuple[int, bool]:
    """``main``'s exit code as ``python -m`` would make it, and whether a KeyboardInterrupt ended it."""
    try:
        main()
    except SystemExit as exc:
        return _exit_code(exc.code), False
    except KeyboardInterrupt:
        sys.excepthook(*sys.exc_info())
        return 128 + signal.SIGINT, True
    except BaseException:
        sys.excepthook(*sys.exc_info())
        return 1, False
    return 0, False


def _finish_as_main(code: int, interrupted: bool) -> int:
    """What Python does after ``main``: atexit, the flush of stdout and stderr; the final exit code."""
    atexit._run_exitfuncs()
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is None:  # closed when the process started (ncs … >&-): Python has nothing to flush there
            continue
        try:
            stream.flush()
        except Exception:  # as Python's exit: reported, and the exit code becomes 120
            with contextlib.suppress(Exception):
                print(f"Exception ignored on flushing sys.{name}:", file=sys.__stderr__)
                traceback.print_exc(file=sys.__stderr__)
                sys.__stderr__.flush()
            code = 120
    if interrupted:  # as Python itself ends on an uncaught KeyboardInterrupt: killed by SIGINT
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
    return code


#: The range of a C long, which Python's exit converts a SystemExit code to (else 255: -1 & 0xff).
_C_LONG = range(-(2 ** 63), 2 ** 63)


def _exit_code(code: object) -> int:
    """The process exit code of ``sys.exit(code)``: None is 0, an int itself (its low byte), anything
    else printed, 1."""
    if code is None:
        return 0
    if isinstance(code, int):
        return (code if code in _C_LONG else -1) & 0xFF
    with contextlib.suppress(Exception):
        print(code, file=sys.stderr)
    return 1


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
    os.umask(request["umask"])
    os.chdir(request["cwd"])
    # Over the server's request pipe (0), its /dev/null stdout (1) and its stderr (2).
    out = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    null = os.open(os.devnull, os.O_RDONLY)
    for fd, target in ((null, 0), (out, 1), (out, 2)):
        os.dup2(fd, target)
    os.close(out)
    os.close(null)
    # Line-buffered as a fresh interpreter's would be on its log (a server forked from a command run
    # on a terminal has the terminal's).
    with contextlib.suppress(Exception):
        sys.stdout.reconfigure(line_buffering=os.isatty(1))
    os.environ.clear()
    os.environ.update(request["env"])
    sys.argv = [module, *request["args"]]
