"""The launcher: children forked from the preloaded server behave as ``subprocess.Popen`` would start them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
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
    # A bad value, with NCS_DEBUG set in the child's environment only: the traceback (and exit code 1
    # instead of 2) show that it took effect.
    bad = launch([*CHILD, "config", "show", "--set", "controller.epsilon=abc"], tmp_path / "bad.log",
                 {**os.environ, "NCS_DEBUG": "1"})
    assert isinstance(ok, ForkedChild) and isinstance(bad, ForkedChild)
    assert (ok.wait(WAIT_S), bad.wait(WAIT_S)) == (0, 1)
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
