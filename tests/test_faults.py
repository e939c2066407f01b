"""Faults seen and handled: a killed process loses at most 1 s of simulated time from any trace,
and ``ncs show`` says which process died and where each trace ends."""

from __future__ import annotations

import contextlib
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ncs.loop.tracefile import trace_extent
from ncs.runtime.supervisor import FAILED_EXIT_GRACE_S, ROLES

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent


def ncs(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "ncs.cli.app", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def pid_of(out: Path, role: str, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        log = out / "logs" / f"{role}.log"
        found = re.search(rf"{role} \(pid (\d+)\): ready", log.read_text()) if log.is_file() else None
        if found:
            return int(found.group(1))
        time.sleep(0.02)
    raise AssertionError(f"{role} never got ready")


@pytest.mark.parametrize("victim", ["controller"])
def test_a_killed_process_loses_at_most_a_second_of_its_trace(tmp_path: Path, victim: str) -> None:
    out = tmp_path / "run"
    run = ncs("run", "--trigger", "time", "--duration", "40", "--out", str(out))
    pid = pid_of(out, victim)
    while (trace_extent(out / "plant_trace.csv") or {"rows": 0})["rows"] < 800:
        time.sleep(0.01)
    import os

    os.kill(pid, signal.SIGKILL)
    _, stderr = run.communicate(timeout=60)
    assert run.returncode == 1 and f"process '{victim}' (pid {pid}) died: killed by signal 9" in stderr
    assert re.search(rf"; its trace ends at t = [0-9.]+ s; what it wrote is in {re.escape(str(out))} "
                     rf"\(ncs show {re.escape(str(out))}\)$", stderr.splitlines()[0]), stderr
    failure = json.loads((out / "failure.json").read_text())
    assert failure["process"]["role"] == victim and failure["process"]["how"] == "killed by signal 9"
    plant, controller = failure["traces"]["plant_trace.csv"], failure["traces"]["controller_log.csv"]
    # Lockstep: the survivor stopped where the victim did, so their traces end within 1 s of each other.
    assert plant["rows"] >= 800 and controller["rows"] > 0
    assert abs(plant["t_last"] - controller["t_last"]) <= 1.0 + 0.01
    shown = subprocess.run([sys.executable, "-m", "ncs.cli.app", "show", str(out)], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
    assert shown.returncode == 0, shown.stderr
    assert f"'{victim}' (pid {pid}) died: killed by signal 9" in shown.stdout
    for trace in ("plant_trace.csv", "controller_log.csv"):
        assert re.search(rf"{trace} ends at t = [\d.]+ s \(its last row: sample k = \d+ of 0 … \d+\)", shown.stdout), \
            shown.stdout


def wait_rows(out: Path, rows: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while (trace_extent(out / "plant_trace.csv") or {"rows": 0})["rows"] < rows:
        assert time.monotonic() < deadline, "the plant never got that far"
        time.sleep(0.01)


def test_a_realtime_plant_detects_a_stopped_relay_holds_and_recovers(tmp_path: Path) -> None:
    import os

    out = tmp_path / "run"
    run = ncs("run", "--json", "--clock", "realtime", "--trigger", "time", "--duration", "7", "--on-fault",
              "continue", "--failsafe", "zero", "--out", str(out))
    relay = pid_of(out, "relay")
    wait_rows(out, 150)
    stopped_at = (trace_extent(out / "plant_trace.csv") or {})["t_last"]  # at most 0.5 s behind: conservative
    os.kill(relay, signal.SIGSTOP)
    time.sleep(3.0)
    os.kill(relay, signal.SIGCONT)
    stdout, stderr = run.communicate(timeout=60)
    assert run.returncode == 0, stderr
    plant = json.loads(stdout)["processes"]["plant"]
    (fault,) = plant["faults"]
    # The relay is named when it has not forwarded the measurement; stopped between forwarding a
    # measurement and its command, it looks from the plant like a silent controller (see below).
    assert fault["peer"] in ("relay", "controller") and fault["failsafe"] == "zero"
    assert 0.0 < fault["t"] - stopped_at <= 1.0 + 0.5  # detected within 1 s (+ the trace's flush lag)
    assert fault["recovered_t"] is not None and fault["recovered_t"] - fault["t"] >= 2.0
    trace = read_plant_trace(out)
    faulty = trace["fault"] == 1
    # A row is flagged when its interval ends with the fault on, so its input is the failsafe's: the
    # first is the interval the fault was seen in, the last the one before the command that ended it.
    t = trace["t"][faulty]
    assert faulty.any() and 0.0 <= fault["t"] - t[0] < 0.01 and t[-1] + 0.01 <= fault["recovered_t"] + 1e-9
    assert (trace["v"][faulty] == 0.0).all()  # the failsafe held the robot still while the relay was away


def read_plant_trace(out: Path):
    from ncs.loop.tracefile import read_csv

    return read_csv(out / "plant_trace.csv")


def test_on_fault_fail_ends_a_realtime_run_naming_the_silent_peer(tmp_path: Path) -> None:
    import os

    out = tmp_path / "run"
    run = ncs("run", "--clock", "realtime", "--trigger", "time", "--duration", "20", "--on-fault", "fail",
              "--out", str(out))
    relay = pid_of(out, "relay")
    wait_rows(out, 100)
    os.kill(relay, signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        _, stderr = run.communicate(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(relay, signal.SIGCONT)
    # The plant names the relay when it has not forwarded the measurement; a relay stopped between
    # forwarding a measurement and its command looks, from the plant, like a silent controller.
    assert run.returncode == 1 and re.search(r"the (relay|controller) is silent", stderr), stderr
    assert time.monotonic() - stopped < 5.0


@pytest.mark.parametrize("victim", ["controller", "relay", "plant"])
def test_a_silent_peer_ends_a_lockstep_run_within_5_s_naming_it(tmp_path: Path, victim: str) -> None:
    import os

    out = tmp_path / "run"
    run = ncs("run", "--trigger", "time", "--duration", "60", "--out", str(out))
    pid = pid_of(out, victim)
    wait_rows(out, 300)
    os.kill(pid, signal.SIGSTOP)
    stopped = time.monotonic()
    detected = None  # when a process's log first says it failed on the silent victim
    named = re.compile(rf"failed: ({'|'.join(ROLES)}): the {victim} is silent")
    try:
        deadline = stopped + 30
        while run.poll() is None and time.monotonic() < deadline:
            if detected is None and any(named.search(log.read_text(errors="replace"))
                                        for log in (out / "logs").glob("*.log")):
                detected = time.monotonic() - stopped
            time.sleep(0.02)
        _, stderr = run.communicate(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    ended = time.monotonic() - stopped
    assert run.returncode == 1 and f"the {victim} is silent" in stderr, stderr
    assert detected is not None and detected < 5.0, (detected, ended)
    # Then the orchestrator's clean-up: the others' grace to exit, and the stopped one's SIGTERM wait.
    assert ended - detected < FAILED_EXIT_GRACE_S + 2.0 + 0.5, (detected, ended)
