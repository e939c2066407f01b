"""Speed benchmarks (skipped in the normal suite; run with ``--benchmark-only``).

    .venv/bin/python -m pytest tests/test_bench.py --benchmark-only

Targets: a 50-s in-process event-triggered run ≤ 0.3 s; distributed lockstep runs
≤ 1.5 s (event) and ≤ 4 s (time). The distributed runs are also printed as ratios to
the in-process run measured in the same session.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ncs.config.scenario import ScenarioConfig
from ncs.loop.simulation import simulate
from ncs.network.linkconfig import LinkConfig
from ncs.network.links import LinkEmulator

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


def test_bench_link_emulator_offers(benchmark) -> None:
    """The relay's per-frame model cost: 10,000 offers to a link with every netem-class effect on."""
    config = LinkConfig(delay=0.02, jitter=0.005, distribution="paretonormal", correlation=0.3, loss=0.05,
                        ge_p=0.02, ge_r=0.3, ge_loss_bad=0.8, duplicate=0.05, reorder=0.05, corrupt=0.05,
                        rate=1e6, queue_limit=50)

    def offer_10k() -> int:
        link = LinkEmulator(config, 7, (0, 0))
        return sum(1 for i in range(10_000) if link.offer(i * 0.01, 100).delays)

    delivered = benchmark.pedantic(offer_10k, rounds=5, iterations=1, warmup_rounds=1)
    best = benchmark.stats.stats.min
    print(f"\nlink emulator: 10,000 offers in {best * 1e3:.1f} ms (best of 5), {10_000 / best:,.0f} offers/s")
    assert 0 < delivered < 10_000  # losses and outages took some, not all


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


def _whole_s(*args: str) -> float:
    """Wall time of one whole ``ncs`` command, as a user waits for it: from its start to its exit."""
    started = time.perf_counter()
    result = subprocess.run([str(Path(sys.executable).with_name("ncs")), *args], cwd=ROOT, capture_output=True,
                            text=True, timeout=300)
    elapsed = time.perf_counter() - started
    assert result.returncode == 0, result.stderr
    return elapsed


def test_bench_whole_event_triggered_run(benchmark, tmp_path: Path) -> None:
    """Issue 13's target: a whole ``ncs run`` of the event-triggered scenario within 1.2 s.

    Start-up, the loop, the summary and the exit, as a user waits for it. Each round also times
    ``ncs --help`` (the command line's own start-up) and reads the run's ``wall_s`` (its loop).
    """
    wholes: list[float] = []
    helps: list[float] = []
    loops: list[float] = []

    def once() -> None:
        out = tmp_path / f"run{len(wholes)}"
        wholes.append(_whole_s("run", "--out", str(out)))
        loops.append(json.loads((out / "summary.json").read_text())["wall_s"])
        helps.append(_whole_s("--help"))

    benchmark.pedantic(once, rounds=7, iterations=1)
    print(f"\nwhole ncs run, event-triggered, 50 s: best {min(wholes):.2f} s, median {statistics.median(wholes):.2f} s"
          f" of {len(wholes)} (target 1.2 s); its loop median {statistics.median(loops):.2f} s; "
          f"ncs --help median {statistics.median(helps):.2f} s")
    benchmark.extra_info["whole_run_median_s"] = statistics.median(wholes)


CHAIN_VARIANTS = {"default": "", "one-cpu": "on one CPU", "one-cpu-tx": "on one CPU, transmit threads off it"}


def _chain_round_ms(variant: str, rounds: int = 5001) -> float:
    """One run of tools/zenoh_chain.py (with a passive monitor, as ncs run has): mean ms per round."""
    import os

    cpus = sorted(os.sched_getaffinity(0))
    args = ["--rounds", str(rounds)]
    if variant != "default" and len(cpus) > 1:
        args += ["--cpus", str(cpus[-1]), "--monitor-cpus", str(cpus[0])]
        if variant == "one-cpu-tx":
            args += ["--tx-cpus", str(cpus[0])]  # as ncs run --pin-loop moves the loop's
    else:
        args += ["--monitor-cpus", ",".join(map(str, cpus))]
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "zenoh_chain.py"), *args], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)["mean_round_ms"]


@pytest.mark.parametrize("variant", list(CHAIN_VARIANTS))
def test_bench_bare_zenoh_chain(benchmark, variant: str) -> None:
    """The transport's floor: four hops per round (tools/zenoh_chain.py), with a passive monitor."""
    means: list[float] = []
    benchmark.pedantic(lambda: means.append(_chain_round_ms(variant)), rounds=3, iterations=1)
    best = min(means)
    where = f" {CHAIN_VARIANTS[variant]}" if CHAIN_VARIANTS[variant] else ""
    print(f"\nbare four-hop Zenoh chain{where}: {best:.3f} ms per round (best of 3), "
          f"{best * 5001 / 1e3:.2f} s for 5001 rounds")
    benchmark.extra_info["mean_round_ms"] = best


def test_bench_time_triggered_lockstep_against_the_chain(benchmark, tmp_path: Path) -> None:
    """Issue 13's target: the time-triggered lockstep run within 2x the bare four-hop chain.

    Rounds alternate the loop (``ncs run``'s own wall time, 5001 steps) with every variant of
    the chain (5001 rounds each), so both see the same machine; the ratio is the best loop
    against the fastest chain variant, and each round's own ratio is printed too.
    """
    loops: list[float] = []
    chains: dict[str, list[float]] = {variant: [] for variant in CHAIN_VARIANTS}

    def once() -> None:
        loops.append(_distributed_wall("time", tmp_path / f"run{len(loops)}"))
        for variant, means in chains.items():
            means.append(_chain_round_ms(variant) * 5001 / 1e3)

    benchmark.pedantic(once, rounds=3, iterations=1)
    for i, loop in enumerate(loops):
        fastest = min(means[i] for means in chains.values())
        print(f"\nround {i + 1}: lockstep {loop:.2f} s, fastest chain {fastest:.2f} s, ratio {loop / fastest:.2f}x"
              f"  ({', '.join(f'{v} {m[i]:.2f} s' for v, m in chains.items())})", end="")
    best_chain = min(min(means) for means in chains.values())
    print(f"\ntime-triggered lockstep against the bare chain: {min(loops):.2f} s against {best_chain:.2f} s "
          f"(best of 3 each), ratio {min(loops) / best_chain:.2f}x (target 2x)")
    benchmark.extra_info["ratio_to_chain"] = min(loops) / best_chain
