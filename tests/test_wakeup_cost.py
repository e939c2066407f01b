"""``tools/wakeup_cost.py`` runs and prints its figures (what they are is the machine's business)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.integration
@pytest.mark.lockstep  # no wall-clock bound: it prints what it measures
def test_wakeup_cost_prints_the_sleep_loop_and_each_rate_of_the_zenoh_pair() -> None:
    command = [sys.executable, str(ROOT / "tools" / "wakeup_cost.py"), "--rates", "200,2000", "--messages", "100",
               "--ticks", "50"]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    lines = result.stdout.splitlines()
    assert re.fullmatch(r"a bare 100-Hz sleep loop: \d+ us of CPU per tick", lines[0]), lines
    for line, rate in zip(lines[1:], ("200", "2000"), strict=True):
        assert re.fullmatch(rf"a bare Zenoh pair at {rate} Hz: \d+ us of CPU per put, \d+ us per message taken",
                            line), lines


@pytest.mark.integration
@pytest.mark.lockstep
def test_the_zenoh_pair_tries_another_port_when_its_port_is_taken_meanwhile(monkeypatch) -> None:
    """CI failed once: the port found free was taken by a test beside it before the publisher listened."""
    import importlib.util
    import socket

    spec = importlib.util.spec_from_file_location("wakeup_cost", ROOT / "tools" / "wakeup_cost.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        ports = iter([taken.getsockname()[1]])
        real = tool.free_port
        monkeypatch.setattr(tool, "free_port", lambda: next(ports, None) or real())
        put, take = tool.pair_us(200.0, 20)
    assert put > 0 and take > 0
