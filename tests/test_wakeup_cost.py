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
