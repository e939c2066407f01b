"""Speed benchmarks (skipped in the normal suite; run with ``--benchmark-only``).

    .venv/bin/python -m pytest tests/test_bench.py --benchmark-only

Targets: a 50-s in-process event-triggered run ≤ 0.3 s; distributed lockstep runs
≤ 1.5 s (event) and ≤ 4 s (time). The distributed runs are also printed as ratios to
the in-process run measured in the same session.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ncs.config.scenario import ScenarioConfig
from ncs.loop.simulation import simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ScenarioConfig()
TIME_TRIGGERED = PAPER.replace(trigger=PAPER.trigger.replace(kind="time"))
_measured: dict[str, float] = {}


def test_bench_in_process_event_triggered(benchmark) -> None:
    run = benchmark.pedantic(simulate, args=(PAPER, 0), rounds=5, iterations=1, warmup_rounds=1)
    _measured["in_process_event"] = benchmark.stats.stats.min
    assert run.trace.t.size == 5001


def test_bench_in_process_time_triggered(benchmark) -> None:
    run = benchmark.pedantic(simulate, args=(TIME_TRIGGERED, 0), rounds=3, iterations=1)
    _measured["in_process_time"] = benchmark.stats.stats.min
    assert run.trace.transmit.all()


def _time_in_process() -> float:
    import time

    started = time.perf_counter()
    simulate(PAPER, 0)
    return time.perf_counter() - started


def _distributed_wall(trigger: str, out: Path, *extra: str) -> float:
    """The run's own wall time from start to the plant's end (excludes process start-up)."""
    result = subprocess.run([sys.executable, "-m", "ncs.cli.app", "run", "--json", "--trigger", trigger,
                             "--out", str(out), *extra], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)["wall_s"]


@pytest.mark.parametrize("pinned", [True, False], ids=["default", "no-pin-loop"])
@pytest.mark.parametrize("trigger", ["event", "time"])
def test_bench_distributed_lockstep(benchmark, tmp_path: Path, trigger: str, pinned: bool) -> None:
    walls: list[float] = []
    extra = () if pinned else ("--no-pin-loop",)

    def once() -> None:
        walls.append(_distributed_wall(trigger, tmp_path / f"run{len(walls)}", *extra))

    benchmark.pedantic(once, rounds=3, iterations=1)
    best = min(walls)
    base = _measured.get("in_process_event") or _time_in_process()
    same = _measured.get(f"in_process_{trigger}") if trigger != "event" else None
    like_for_like = f", in-process {trigger} run {same:.3f} s, ratio {best / same:.1f}x" if same else ""
    print(f"\n{trigger}-triggered lockstep 50 s{'' if pinned else ' --no-pin-loop'}: run wall {best:.3f} s "
          f"(best of 3), in-process event run {base:.3f} s, ratio {best / base:.1f}x{like_for_like}")
    benchmark.extra_info["run_wall_s"] = best
    benchmark.extra_info["ratio_to_in_process"] = best / base


@pytest.mark.parametrize("pinned", [False, True], ids=["default", "one-cpu"])
def test_bench_bare_zenoh_chain(benchmark, pinned: bool) -> None:
    """The transport's floor: four hops per round (tools/zenoh_chain.py), with a passive monitor."""
    import os

    cpus = sorted(os.sched_getaffinity(0))
    args = ["--rounds", "5001"]
    if pinned and len(cpus) > 1:
        args += ["--cpus", str(cpus[-1]), "--monitor-cpus", str(cpus[0])]
    else:
        args += ["--monitor-cpus", ",".join(map(str, cpus))]
    means: list[float] = []

    def once() -> None:
        result = subprocess.run([sys.executable, str(ROOT / "tools" / "zenoh_chain.py"), *args], cwd=ROOT,
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, result.stderr
        means.append(json.loads(result.stdout)["mean_round_ms"])

    benchmark.pedantic(once, rounds=3, iterations=1)
    best = min(means)
    print(f"\nbare four-hop Zenoh chain{' on one CPU' if pinned else ''}: {best:.3f} ms per round (best of 3), "
          f"{best * 5001 / 1e3:.2f} s for 5001 rounds")
    benchmark.extra_info["mean_round_ms"] = best
