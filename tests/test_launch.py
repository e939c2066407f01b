"""The launcher: children forked from the preloaded server behave as ``subprocess.Popen`` would start them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from ncs.runtime.launch import LAUNCH_ENV, ForkedChild, launch, module_command

CHILD = [sys.executable, "-m", "ncs.cli.app"]
WAIT_S = 60.0


@pytest.mark.parametrize(("cmd", "expected"), [
    ([sys.executable, "-m", "ncs.cli.app", "ls"], ("ncs.cli.app", ["ls"])),
    ([sys.executable, "-m", "ncs.cli.app"], ("ncs.cli.app", [])),
    (["ip", "netns", "exec", "h1", sys.executable, "-m", "ncs.cli.app", "ls"], None),
    (["/usr/bin/python3-other", "-m", "ncs.cli.app", "ls"], None),
    ([sys.executable, "-c", "pass"], None),
    ([sys.executable, "-m"], None),
])
def test_only_this_interpreter_running_a_module_is_forked(cmd: list[str], expected: tuple | None) -> None:
    assert module_command(cmd) == expected


@pytest.mark.slow
def test_a_forked_child_gets_its_log_environment_and_folder_and_its_exit_code(tmp_path: Path,
                                                                              monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    # A file named relative to the launcher's working folder (the fork server has another).
    (tmp_path / "scenario.toml").write_text("[controller]\nepsilon = 0.25\n")
    ok = launch([*CHILD, "config", "show", "--config", "scenario.toml"], tmp_path / "show.log", dict(os.environ))
    # A bad value, with NCS_DEBUG set in the child's environment only: the traceback shows that it
    # took effect (the exit code stays 2).
    bad = launch([*CHILD, "config", "show", "--set", "controller.epsilon=abc"], tmp_path / "bad.log",
                 {**os.environ, "NCS_DEBUG": "1"})
    assert isinstance(ok, ForkedChild) and isinstance(bad, ForkedChild)
    assert (ok.wait(WAIT_S), bad.wait(WAIT_S)) == (0, 2)
    assert (ok.returncode, ok.poll()) == (0, 0)
    assert "epsilon = 0.25" in (tmp_path / "show.log").read_text()
    bad_log = (tmp_path / "bad.log").read_text()
    assert "controller.epsilon" in bad_log and "Traceback" in bad_log


@pytest.mark.slow
def test_a_forked_child_leads_its_own_session_and_reports_the_signal_that_killed_it(tmp_path: Path) -> None:
    child = launch([*CHILD, "plant", "--run-id", "launch-test", "--listen", "tcp/127.0.0.1:0", "--insecure"],
                   tmp_path / "plant.log", dict(os.environ))
    try:
        assert os.getpgid(child.pid) == child.pid != os.getpgid(0)
        assert os.getsid(child.pid) == child.pid
        # ps and pgrep -f see the command line, as they would see an exec'd child's.
        assert b"ncs.cli.app plant --run-id launch-test" in Path(f"/proc/{child.pid}/cmdline").read_bytes()
        assert child.poll() is None and child.returncode is None
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(timeout=0.01)
    finally:
        os.killpg(child.pid, signal.SIGKILL)
    assert child.wait(WAIT_S) == -signal.SIGKILL


@pytest.mark.slow
@pytest.mark.parametrize(("cmd", "env"), [
    (["env", *CHILD, "ls"], {}),
    ([*CHILD, "ls"], {LAUNCH_ENV: "exec"}),
])
def test_a_wrapped_command_or_ncs_launch_exec_is_started_with_subprocess(cmd: list[str], env: dict,
                                                                           tmp_path: Path) -> None:
    child = launch(cmd, tmp_path / "child.log", {**os.environ, **env})
    assert isinstance(child, subprocess.Popen)
    assert child.wait(WAIT_S) == 0
    assert "runs" in (tmp_path / "child.log").read_text()


CHILD_MODULE_TEXT = '''
import os
import sys
import time

print("printed at import, on the server's stdout")


def main():
    print("argv", " ".join(sys.argv[1:]), "umask", oct(os.umask(0)), flush=True)
    if len(sys.argv) > 1:
        time.sleep(float(sys.argv[1]))
    sys.exit(int(sys.argv[2]) if len(sys.argv) > 2 else 0)
'''


@pytest.fixture
def child_module(tmp_path: Path, monkeypatch) -> str:
    """A module of its own (so a fork server of its own) that prints at import, sleeps, then exits.

    Named uniquely in the process, not after tmp_path: a second pytest session in one process (as
    mutmut runs them) gives the same tmp_path names, and would find the first's server, started with
    another PYTHONPATH."""
    name = f"launch_child_{uuid.uuid4().hex}"
    (tmp_path / f"{name}.py").write_text(CHILD_MODULE_TEXT)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    return name


@pytest.mark.slow
def test_a_module_that_prints_at_import_does_not_garble_the_replies(child_module: str, tmp_path: Path) -> None:
    children = [launch([sys.executable, "-m", child_module, "0", str(code)], tmp_path / f"{code}.log",
                       dict(os.environ)) for code in (0, 3, 7)]
    assert all(isinstance(child, ForkedChild) for child in children)
    assert [child.wait(WAIT_S) for child in children] == [0, 3, 7]
    assert (tmp_path / "3.log").read_text() == f"argv 0 3 umask {oct(_this_umask())}\n"


def _this_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.slow
def test_a_forked_child_has_the_launchers_umask_not_the_servers(child_module: str, tmp_path: Path) -> None:
    launch([sys.executable, "-m", child_module, "0"], tmp_path / "first.log", dict(os.environ)).wait(WAIT_S)
    previous = os.umask(0o027)  # after the server started (with the umask before)
    try:
        child = launch([sys.executable, "-m", child_module, "0"], tmp_path / "c.log", dict(os.environ))
        assert isinstance(child, ForkedChild) and child.wait(WAIT_S) == 0
    finally:
        os.umask(previous)
    assert (tmp_path / "c.log").read_text() == "argv 0 umask 0o27\n"


@pytest.mark.slow
def test_another_python_startup_environment_gets_a_fresh_interpreter(child_module: str, tmp_path: Path) -> None:
    child = launch([sys.executable, "-m", child_module, "0"], tmp_path / "c.log",
                   {**os.environ, "PYTHONHASHSEED": "123"})
    assert isinstance(child, subprocess.Popen)
    assert child.wait(WAIT_S) == 0


@pytest.mark.slow
def test_a_launch_that_gave_up_waiting_kills_its_child_and_the_next_gets_its_own(child_module: str, tmp_path: Path,
                                                                                  monkeypatch) -> None:
    from ncs.runtime import launch as launcher

    first = launch([sys.executable, "-m", child_module, "0"], tmp_path / "first.log", dict(os.environ))
    assert first.wait(WAIT_S) == 0
    server = launcher.LAUNCHER.server(child_module)
    monkeypatch.setattr(launcher, "FORK_WAIT_S", 0.5)
    os.kill(server._process.pid, signal.SIGSTOP)
    try:
        with pytest.raises(OSError, match=r"did not fork within 0\.5 s"):
            launch([sys.executable, "-m", child_module, "30", "11"], tmp_path / "abandoned.log", dict(os.environ))
    finally:
        os.kill(server._process.pid, signal.SIGCONT)
    monkeypatch.setattr(launcher, "FORK_WAIT_S", WAIT_S)
    # It sleeps 2 s, so that its command line can still be read (an exited child's reads empty).
    second = launch([sys.executable, "-m", child_module, "2", "22"], tmp_path / "second.log", dict(os.environ))
    assert b"-m %s 2 22" % child_module.encode() in Path(f"/proc/{second.pid}/cmdline").read_bytes()
    assert second.wait(WAIT_S) == 22
    # The abandoned child (30 s of sleep) was killed when its reply came.
    leftover = subprocess.run(["pgrep", "-f", f"{child_module} 30 11"], capture_output=True, text=True).stdout
    assert leftover == ""


@pytest.mark.slow
def test_a_child_outliving_its_server_is_waited_for_and_reported_unknown(child_module: str, tmp_path: Path) -> None:
    from ncs.runtime import launch as launcher

    child = launch([sys.executable, "-m", child_module, "3"], tmp_path / "c.log", dict(os.environ))
    launcher.LAUNCHER.server(child_module)._process.kill()
    # Its server gone (killed well within the child's 3 s), the child sees its parent die (a run's process
    # ends then); whatever it does, the wait ends once it is gone, and its code, lost with the server,
    # reads as UNKNOWN_EXIT.
    assert child.wait(WAIT_S) == launcher.UNKNOWN_EXIT
    assert launcher.LAUNCHER.server(child_module).running  # a new one on the next use


ENDINGS_MODULE_TEXT = '''
import atexit
import os
import signal
import sys
import threading
import time

FORK_PRELOAD = ("no_such_module_to_preload",)  # the server skips what it cannot import


def main():
    atexit.register(print, "atexit ran")
    print("unflushed output")  # no flush: the exit must flush it
    how = sys.argv[1]
    if how == "message":
        sys.exit("a message instead of a code")
    if how == "raise":
        raise ValueError("boom")
    if how == "interrupt":
        raise KeyboardInterrupt
    if how == "code":
        sys.exit(300)  # as the system keeps it: 300 & 0xff
    if how == "huge":
        sys.exit(2 ** 70)  # beyond a C long: Python's exit makes it -1, so 255
    if how == "thread":  # one not a daemon, still running: Python waits for it, then runs atexit
        threading.Thread(target=lambda: (time.sleep(0.3), print("thread ended", flush=True))).start()
    if how == "thread-interrupt":  # a Ctrl-C while Python waits for it: reported, and the exit goes on without it
        returned = threading.Event()

        def interrupt_the_wait():
            returned.wait()
            time.sleep(0.3)
            # To the main thread, as a terminal's Ctrl-C reaches it: a process-directed signal may be
            # taken by this thread instead, and then the main thread's wait for it is not interrupted.
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
            time.sleep(30)
            print("thread ended", flush=True)  # never: the exit does not wait for it once interrupted

        threading.Thread(target=interrupt_the_wait).start()
        returned.set()


if __name__ == "__main__":
    main()
'''


@pytest.mark.slow
@pytest.mark.parametrize(("how", "code", "logged"), [
    ("return", 0, ["unflushed output", "atexit ran"]),
    ("code", 300 & 0xFF, ["unflushed output", "atexit ran"]),
    ("huge", 255, ["unflushed output", "atexit ran"]),
    ("message", 1, ["a message instead of a code", "atexit ran"]),
    ("raise", 1, ["Traceback", "ValueError: boom", "atexit ran"]),
    ("interrupt", -signal.SIGINT, ["Traceback", "KeyboardInterrupt", "atexit ran"]),
    ("thread", 0, ["unflushed output", "thread ended", "atexit ran"]),
    # (stderr is not buffered: its report comes before the output the exit flushes)
    ("thread-interrupt", 0, ["Exception ignored in: <module 'threading'", "KeyboardInterrupt", "unflushed output",
                             "atexit ran"]),
])
def test_a_forked_child_ends_as_a_fresh_interpreter_would(tmp_path: Path, monkeypatch, how: str, code: int,
                                                          logged: list[str]) -> None:
    """The fork's exit skips the interpreter's teardown (os._exit): its code, output and atexit handlers,
    in their order, must still be what ``python -m`` gives."""
    name = f"launch_endings_{uuid.uuid4().hex}"
    (tmp_path / f"{name}.py").write_text(ENDINGS_MODULE_TEXT)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.delenv("PYTHONUNBUFFERED", raising=False)  # so that output waits in a buffer for the exit
    cmd = [sys.executable, "-m", name, how]
    forked = launch(cmd, tmp_path / "forked.log", dict(os.environ))
    fresh = launch(cmd, tmp_path / "fresh.log", {**os.environ, LAUNCH_ENV: "exec"})
    assert isinstance(forked, ForkedChild) and isinstance(fresh, subprocess.Popen)
    assert (forked.wait(WAIT_S), fresh.wait(WAIT_S)) == (code, code)
    for log in ("forked.log", "fresh.log"):
        assert_logged_in_order((tmp_path / log).read_text(), logged, log)
        if how == "thread-interrupt":
            assert "thread ended" not in (tmp_path / log).read_text(), log


def assert_logged_in_order(text: str, logged: list[str], log: str) -> None:
    """Each of ``logged`` is in ``text``, in that order."""
    places = [text.find(line) for line in logged]
    assert -1 not in places and places == sorted(places), (log, text)


SERVER_HERE_ENDING_SCRIPT = '''
import os, sys
from pathlib import Path
from ncs.runtime import launch as launcher

name, how, log = sys.argv[1], sys.argv[2], Path(sys.argv[3])
launcher.prestart(name, here=True)
child = launcher.launch([sys.executable, "-m", name, how], log, dict(os.environ))
print(launcher.LAUNCHER.server(name).here, type(child).__name__, child.wait(60))
'''


@pytest.mark.slow
@pytest.mark.parametrize(("how", "code", "logged"), [
    ("return", 0, ["unflushed output", "atexit ran"]),
    ("message", 1, ["a message instead of a code", "atexit ran"]),
    ("raise", 1, ["Traceback", "ValueError: boom", "atexit ran"]),
    # A thread not a daemon still running at main's end: its SystemExit once reached the server's own
    # handler, which printed it as a failure and gave 1 (what a liveliness query's thread did to a run).
    ("thread", 0, ["unflushed output", "thread ended", "atexit ran"]),
    ("thread-interrupt", 0, ["Exception ignored in: <module 'threading'", "KeyboardInterrupt", "unflushed output",
                             "atexit ran"]),
])
def test_a_child_of_a_server_forked_from_the_launcher_ends_as_a_fresh_interpreter_would(
        tmp_path: Path, how: str, code: int, logged: list[str]) -> None:
    name = f"launch_here_endings_{uuid.uuid4().hex}"
    (tmp_path / f"{name}.py").write_text(ENDINGS_MODULE_TEXT)
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    env.pop("PYTHONUNBUFFERED", None)
    done = subprocess.run([sys.executable, "-c", SERVER_HERE_ENDING_SCRIPT, name, how, str(tmp_path / "child.log")],
                          env=env, capture_output=True, text=True, timeout=WAIT_S)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "ForkedChild", str(code)], done.stdout
    text = (tmp_path / "child.log").read_text()
    assert_logged_in_order(text, logged, "child.log")
    assert "SystemExit" not in text, text
    if how == "thread-interrupt":
        assert "thread ended" not in text, text


@pytest.mark.slow
def test_output_lost_at_the_exit_gives_120_as_python_does(tmp_path: Path, monkeypatch) -> None:
    """stdout on a full device: the flush at the exit fails, which Python reports with exit code 120."""
    name = f"launch_full_{uuid.uuid4().hex}"
    (tmp_path / f"{name}.py").write_text(ENDINGS_MODULE_TEXT)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.delenv("PYTHONUNBUFFERED", raising=False)
    cmd = [sys.executable, "-m", name, "return"]
    forked = launch(cmd, Path("/dev/full"), dict(os.environ))
    fresh = launch(cmd, Path("/dev/full"), {**os.environ, LAUNCH_ENV: "exec"})
    assert isinstance(forked, ForkedChild) and isinstance(fresh, subprocess.Popen)
    assert (forked.wait(WAIT_S), fresh.wait(WAIT_S)) == (120, 120)


HERE_SCRIPT = '''
import atexit, json, os, signal, sys, threading
from pathlib import Path
from ncs.runtime import launch as launcher

out, with_thread = Path(sys.argv[1]), sys.argv[2] == "thread"
atexit.register(lambda: open(out / "atexit", "a").write(f"{os.getpid()} "))  # the launcher's own
held = open(out / "held", "w")  # a file of the launcher's: not the server's
signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup: stays ignored
signal.signal(signal.SIGUSR1, lambda *_: None)  # a handler of the launcher's: not the server's
stop = threading.Event()
if with_thread:
    threading.Thread(target=stop.wait, daemon=True).start()
launcher.prestart(launcher.CHILD_MODULE, here=True)
server = launcher.LAUNCHER.server(launcher.CHILD_MODULE)
child = launcher.launch([sys.executable, "-m", launcher.CHILD_MODULE, "--help"], out / "child.log", dict(os.environ))
code = child.wait(60)
pid = server._process.pid
fds = sorted(os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd"))
threads = len(os.listdir(f"/proc/{pid}/task"))
masks = {line.split(":")[0]: int(line.split()[1], 16) for line in open(f"/proc/{pid}/status")
         if line.startswith(("SigIgn", "SigCgt"))}
hup, usr1 = 1 << (signal.SIGHUP - 1), 1 << (signal.SIGUSR1 - 1)
fds.append(f"hup ignored {bool(masks['SigIgn'] & hup)}, usr1 caught {bool(masks['SigCgt'] & usr1)}")
print("", server.here, type(child).__name__, code, os.getpid(), threads, json.dumps(fds), sep="|")
stop.set()
'''


@pytest.mark.slow
@pytest.mark.parametrize(("thread", "here"), [("none", True), ("thread", False)])
def test_a_server_forked_from_the_launcher_starts_children_as_a_fresh_one_does(tmp_path: Path, thread: str,
                                                                                here: bool) -> None:
    # BLAS on one thread, as ``ncs run`` has it: numpy's threads would make the launcher unfit to fork.
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", HERE_SCRIPT, str(tmp_path), thread], env=env, capture_output=True,
                          text=True, timeout=WAIT_S)
    assert done.returncode == 0, done.stderr
    fields = done.stdout.rsplit("|", 6)
    assert fields[1:4] == [str(here), "ForkedChild", "0"]
    launcher_pid, threads, fds = fields[4], int(fields[5]), json.loads(fields[6])
    assert threads == 1
    assert fds.pop() == "hup ignored True, usr1 caught False"
    # Its stdin (requests), stdout (/dev/null), stderr, the reply pipe and its own wake-up pipe's two ends:
    # nothing of the launcher's.
    assert len(fds) == 6 and fds.count("/dev/null") == 1 and str(tmp_path / "held") not in fds
    log = (tmp_path / "child.log").read_text()
    assert "Usage" in log
    # The launcher's atexit handler ran in the launcher only, not in the server or the child.
    assert (tmp_path / "atexit").read_text().split() == [launcher_pid]


@pytest.mark.parametrize(("args", "env", "expected"), [
    (["run"], {}, "1"),
    (["compare", "--robots", "2"], {}, "1"),
    (["run"], {"OPENBLAS_NUM_THREADS": "4"}, "4"),  # the user's choice stays (the server is then a fresh one)
    (["run", "--help"], {}, None),
    (["ls"], {}, None),
    ([], {}, None),
])
def test_only_a_command_that_starts_processes_runs_blas_on_one_thread(monkeypatch, args: list[str], env: dict,
                                                                      expected: str | None) -> None:
    from ncs.cli.launching import prepare_children

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    prepare_children(args)
    assert os.environ.get("OPENBLAS_NUM_THREADS") == expected


BROKEN_SERVER_SCRIPT = """
import os, sys
from ncs.runtime import launch as launcher

launcher.prestart(launcher.CHILD_MODULE, here=True)
server = launcher.LAUNCHER.server(launcher.CHILD_MODULE)
server._process.stdin.write(b"not a request\\n")
server._process.stdin.flush()
_, status = os.waitpid(server._process.pid, 0)
print(server.here, os.waitstatus_to_exitcode(status))
"""


@pytest.mark.slow
def test_a_server_forked_from_the_launcher_that_fails_says_why_and_exits_1(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-c", BROKEN_SERVER_SCRIPT], env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
                          capture_output=True, text=True, timeout=WAIT_S)
    assert done.stdout.split() == ["True", "1"], done.stderr
    assert "Traceback" in done.stderr and "JSONDecodeError" in done.stderr


TERMINAL_SCRIPT = """
import os, sys
from pathlib import Path
from ncs.runtime import launch as launcher

launcher.prestart(launcher.CHILD_MODULE, here=True)
assert sys.stdout.isatty() and launcher.LAUNCHER.server(launcher.CHILD_MODULE).here
log = Path(sys.argv[1])
child = launcher.launch([sys.executable, "-m", launcher.CHILD_MODULE, "relay", "--describe"], log, dict(os.environ))
sys.exit(child.wait(60))
"""


@pytest.mark.slow
def test_a_child_of_a_command_run_on_a_terminal_writes_its_log_as_a_file_not_a_terminal(tmp_path: Path) -> None:
    import pty

    primary, secondary = pty.openpty()
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "TERM": "xterm-256color"}
    env.pop("NO_COLOR", None)
    try:
        done = subprocess.run([sys.executable, "-c", TERMINAL_SCRIPT, str(tmp_path / "relay.log")], env=env,
                              stdin=subprocess.DEVNULL, stdout=secondary, stderr=subprocess.PIPE, timeout=WAIT_S)
    finally:
        os.close(secondary)
        os.close(primary)
    assert done.returncode == 0, done.stderr
    log = (tmp_path / "relay.log").read_text()
    # The table, not folded to the terminal's 80 columns, with no colour codes in it.
    assert "effective model" in log and "\x1b[" not in log


@pytest.mark.slow
@pytest.mark.parametrize("closed", [1, 2])
@pytest.mark.parametrize(("args", "code"), [(["--help"], 0), (["relay", "--describe", "--json"], 0),
                                            (["ls", "--no-such-flag"], 2)])
def test_ncs_with_stdout_or_stderr_closed_ends_with_its_own_code_as_python_does(closed: int, args: list[str],
                                                                               code: int) -> None:
    # ncs … >&- (or 2>&-): Python starts with that stream None and has nothing to flush at the exit.
    done = subprocess.run([sys.executable, "-m", "ncs.cli.app", *args], preexec_fn=lambda: os.close(closed),
                          stdout=None if closed == 1 else subprocess.PIPE,
                          stderr=None if closed == 2 else subprocess.PIPE, timeout=WAIT_S)
    assert done.returncode == code
    assert b"Traceback" not in (done.stdout or b"") + (done.stderr or b"")


def test_a_launch_mode_that_is_neither_fork_nor_exec_is_refused_before_anything(tmp_path: Path) -> None:
    """NCS_LAUNCH=bogus was taken for the default, in silence (found by a careless-input helper)."""
    ncs = Path(sys.executable).with_name("ncs")
    done = subprocess.run([str(ncs), "run", "--duration", "1", "--out", str(tmp_path / "run")], capture_output=True,
                          text=True, timeout=60, env={**os.environ, LAUNCH_ENV: "bogus"})
    assert (done.returncode, done.stderr) == (2, "error: NCS_LAUNCH: expected fork or exec (or unset: fork), "
                                                 "got 'bogus'\n")
    assert not (tmp_path / "run").exists()
