"""Faults seen and handled: a killed process loses at most 1 s of simulated time from any trace,
and ``ncs show`` says which process died and where each trace ends."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ncs.loop.tracefile import trace_extent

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


@pytest.mark.parametrize("victim", ["controller", "plant"])
def test_a_killed_process_loses_at_most_a_second_of_its_trace(tmp_path: Path, victim: str) -> None:
    out = tmp_path / "run"
    run = ncs("run", "--trigger", "time", "--duration", "40", "--out", str(out))
    pid = pid_of(out, victim)
    while (trace_extent(out / "plant_trace.csv") or {"rows": 0})["rows"] < 800:
        time.sleep(0.01)
    import os

    os.kill(pid, signal.SIGKILL)
    _, stderr = run.communicate(timeout=60)
    assert run.returncode == 2 and f"process '{victim}' (pid {pid}) died: killed by signal 9" in stderr
    failure = json.loads((out / "failure.json").read_text())
    assert failure["process"]["role"] == victim and failure["process"]["how"] == "killed by signal 9"
    plant, controller = failure["traces"]["plant_trace.csv"], failure["traces"]["controller_log.csv"]
    # Lockstep: the survivor stopped where the victim did, so their traces end within 1 s of each other.
    assert plant["rows"] >= 800 and controller["rows"] > 0
    assert abs(plant["t_last"] - controller["t_last"]) <= 1.0 + 0.01
    shown = subprocess.run([sys.executable, "-m", "ncs.cli.app", "show", str(out)], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
    assert shown.returncode == 0, shown.stderr
    assert f"{victim} (pid {pid}) died: killed by signal 9" in shown.stdout
    assert "plant_trace.csv:" in shown.stdout and "rows, ends at t =" in shown.stdout
