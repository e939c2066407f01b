"""Speed of fleets (issue 13, must-show 9): distributed lockstep and in process, measured in one run.

    .venv/bin/python tools/bench_fleet.py [--robots 50] [--duration 50] [--per-process K] [--profile P]

Prints

- the wall time of a whole ``ncs run --robots N`` of the event-triggered scenario in lockstep
  (start-up of every process, the loop, the summary; target ≤ 20 s for N = 50 and 50 s), with the
  loop's own wall time from the summary and the processes it used;
- the CPU time of the in-process fleet of N robots against one robot's run (target ≤ N×),
  best of 2, since the machine is shared; and, interleaved with single runs (``--rounds``), the
  median of the fleet against the single runs beside it;
- with ``--batch``, one sample's integration of robots 1..N−1 by :class:`ncs.plant.batch.BatchIntegrator`
  against robot-by-robot :meth:`RobotPlant.advance`, for N = 8, 13, 17, 25, 50 (where batching pays).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ncs.config.loading import load_config
from ncs.core.stats import cpu_best
from ncs.loop.fleet import simulate_fleet
from ncs.loop.simulation import simulate

ROOT = Path(__file__).resolve().parent.parent


def distributed(robots: int, duration: float, per_process: int | None, profile: str | None) -> None:
    with tempfile.TemporaryDirectory(prefix="ncs-bench-fleet-") as folder:
        out = Path(folder) / "run"
        command = [sys.executable, "-m", "ncs.cli.app", "run", "--robots", str(robots), "--duration", str(duration),
                   "--trigger", "event", "--json", "--out", str(out)]
        if per_process is not None:
            command += ["--robots-per-process", str(per_process)]
        if profile is not None:
            command += ["--profile", profile]
        started = time.perf_counter()
        result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - started
        if result.returncode != 0:
            print(result.stdout + result.stderr, file=sys.stderr)
            raise SystemExit(f"ncs run failed (exit {result.returncode})")
        summary = json.loads(result.stdout)
    workers = sum(1 for name in summary["processes"] if name.startswith("plant-"))
    fleet = summary["fleet"]
    print(f"distributed lockstep fleet: {robots} robots, event-triggered, {duration:g} s, network "
          f"{profile or 'ideal'}, {workers} plant + {workers} controller workers: whole ncs run {wall:.2f} s wall "
          f"(target <= 20 s for 50 robots, 50 s), the loop {summary['wall_s']:.2f} s; "
          f"{fleet['total']['sent']['total']} messages, N_up {fleet['total']['n_updates']}")


def in_process(robots: int, duration: float, rounds: int) -> None:
    """The in-process fleet's CPU time against one robot's, two ways: best against best (a short run's
    best of 3 is luckier than a long run's best of 2 on a shared machine), and, round by round, the
    fleet against the mean of the single runs just before and after it, whose median is the figure
    the machine's drift moves least."""
    one = load_config(None, [f"duration={duration!r}"])
    many = load_config(None, [f"duration={duration!r}", f"fleet.robots={robots}"])
    single_s = cpu_best(lambda: simulate(one, 0), 3)
    fleet_s = cpu_best(lambda: simulate_fleet(many, 0), 2)
    print(f"in-process fleet: one robot {single_s:.3f} s CPU, {robots} robots {fleet_s:.2f} s: "
          f"{fleet_s / single_s:.1f}x best against best (target <= {robots}x)")
    singles = [cpu_best(lambda: simulate(one, 0), 1)]
    ratios = []
    for _ in range(rounds):
        fleet = cpu_best(lambda: simulate_fleet(many, 0), 1)
        singles.append(cpu_best(lambda: simulate(one, 0), 1))
        ratios.append(fleet / ((singles[-2] + singles[-1]) / 2))
    print(f"in-process fleet, interleaved: {robots} robots against the single runs beside each, "
          f"{' '.join(f'{r:.1f}x' for r in ratios)}: median {statistics.median(ratios):.1f}x over {rounds} rounds "
          f"(single runs {min(singles):.3f}-{max(singles):.3f} s CPU)")


def batch_against_scalar(sizes: tuple[int, ...] = (8, 13, 17, 25, 50), repeats: int = 200) -> None:
    """Wall time of one sample's integration of a fleet's placed robots, batched and robot by robot."""
    from ncs.config.build import make_plant
    from ncs.plant.batch import BatchIntegrator

    for size in sizes:
        config = load_config(None, ["duration=6.0", f"fleet.robots={size}"])
        plants = [make_plant(config.robot_scenario(robot), 0, robot) for robot in range(size)]
        integrator = BatchIntegrator(plants, min_batch=2)
        states = [plant.apply(plant.initial_state(), (0.3, 0.1)) for plant in plants]
        items = [(robot, state, config.dt) for robot, state in enumerate(states)]
        best_batch = best_scalar = float("inf")
        for _ in range(3):
            started = time.perf_counter()
            for _ in range(repeats):
                done = integrator.advance(items)
            best_batch = min(best_batch, (time.perf_counter() - started) / repeats)
            started = time.perf_counter()
            for _ in range(repeats):
                alone = [plant.advance(state, config.dt) for plant, state in zip(plants, states, strict=True)]
            best_scalar = min(best_scalar, (time.perf_counter() - started) / repeats)
        if any(done[robot].q != alone[robot].q for robot in done) or len(done) != size - 1:
            raise SystemExit("batched integration differs from the scalar one")
        print(f"one sample, {size - 1} placed robots: batched {best_batch * 1e6:.0f} us, robot by robot "
              f"{best_scalar * 1e6:.0f} us: {best_batch / best_scalar:.2f}x (best of 3 x {repeats})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=50)
    parser.add_argument("--duration", type=float, default=50.0)
    parser.add_argument("--per-process", type=int, default=None)
    parser.add_argument("--profile", default=None)
    parser.add_argument("--skip-in-process", action="store_true")
    parser.add_argument("--skip-distributed", action="store_true")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved in-process rounds")
    parser.add_argument("--batch", action="store_true", help="only the batched integration against the scalar")
    args = parser.parse_args()
    if args.batch:
        batch_against_scalar()
        return
    if not args.skip_distributed:
        distributed(args.robots, args.duration, args.per_process, args.profile)
    if not args.skip_in_process:
        in_process(args.robots, args.duration, args.rounds)


if __name__ == "__main__":
    main()
