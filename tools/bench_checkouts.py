"""Speed of two checkouts of the testbed, measured in one session, alternating them.

    .venv/bin/python tools/bench_checkouts.py BEFORE_DIR [AFTER_DIR] [--rounds 3] [--no-callgrind] [--whole]

Each checkout runs in its own ``.venv`` (``tools/bootstrap.sh`` there, or any venv with the
project installed). Per round and checkout it prints, at ε = 0.5 (the old default, for a
like-for-like comparison with checkouts before 0.18 became the default):

- in-process CPU seconds of a 50-s run, best of 7, event- and time-triggered;
- with valgrind on the PATH, instructions per sample: (instructions of a 25-s run − those of a
  5-s run) / 2000, with ``PYTHONHASHSEED=0`` (callgrind counts are not moved by other load);
- ``ncs run --json``'s ``wall_s`` of lockstep runs, best of 3, both triggers (and with
  ``--insecure`` where the checkout knows the flag).

With ``--whole``, only the wall time of a whole ``ncs run`` of the default scenario instead, as a
user waits for it (start-up, the loop, the summary, the exit), both triggers, one per round and
checkout, alternating the checkouts; then each one's best and mean, and after/before.

Checkouts older than the restructuring (``scenario/`` rather than ``loop/``) are handled.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EPSILON = "controller.epsilon=0.5"
IMPORTS = """
try:
    from ncs.config.loading import load_config
    from ncs.loop.simulation import simulate
except ImportError:
    from scenario.loading import load_config
    from scenario.simulation import simulate
"""
CPU = IMPORTS + """
import time
for kind in ("lambda", "time"):
    cfg = load_config(None, [f'trigger.kind="{kind}"', "EPS"])
    simulate(cfg, 0)
    times = []
    for _ in range(7):
        t0 = time.process_time(); simulate(cfg, 0); times.append(time.process_time() - t0)
    print(kind, min(times))
""".replace("EPS", EPSILON)
ONE_RUN = IMPORTS + """
import sys
simulate(load_config(None, [f'trigger.kind="{sys.argv[1]}"', "EPS", f"duration={sys.argv[2]}"]), 0)
""".replace("EPS", EPSILON)


def python_of(root: Path) -> str:
    return str(root / ".venv" / "bin" / "python")


def in_process_cpu(root: Path) -> dict[str, float]:
    out = subprocess.run([python_of(root), "-c", CPU], cwd=root, capture_output=True, text=True, check=True).stdout
    return {kind: float(value) for kind, value in (line.split() for line in out.splitlines() if line)}


def instructions(root: Path, kind: str, duration: int) -> int:
    with tempfile.TemporaryDirectory() as scratch:
        result = subprocess.run(
            ["valgrind", "--tool=callgrind", f"--callgrind-out-file={scratch}/out", python_of(root), "-c", ONE_RUN,
             kind, str(duration)], cwd=root, capture_output=True, text=True, env={**os.environ, "PYTHONHASHSEED": "0"})
    match = re.search(r"Collected : (\d+)", result.stderr)
    if match is None:
        raise SystemExit(f"bench_checkouts: callgrind gave no count for {root}: {result.stderr[-300:]}")
    return int(match.group(1))


def lockstep_wall(root: Path, trigger: str, *extra: str) -> float:
    walls = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as scratch:
            result = subprocess.run([str(root / ".venv" / "bin" / "ncs"), "run", "--json", "--trigger", trigger,
                                     "--set", EPSILON, "--out", f"{scratch}/run", *extra],
                                    cwd=root, capture_output=True, text=True)
            if result.returncode != 0:
                raise SystemExit(f"bench_checkouts: ncs run failed in {root}: {result.stderr[-300:]}")
            walls.append(json.loads(Path(scratch, "run", "summary.json").read_text())["wall_s"])
    return min(walls)


def whole_run_wall(root: Path, trigger: str) -> float:
    """Seconds from starting ``ncs run --trigger TRIGGER`` to its exit (the default scenario, lockstep)."""
    with tempfile.TemporaryDirectory() as scratch:
        started = time.perf_counter()
        result = subprocess.run([str(root / ".venv" / "bin" / "ncs"), "run", "--trigger", trigger,
                                 "--out", f"{scratch}/run"], cwd=scratch, capture_output=True, text=True)
        wall = time.perf_counter() - started
    if result.returncode != 0:
        raise SystemExit(f"bench_checkouts: ncs run failed in {root}: {result.stderr[-300:]}")
    return wall


def whole_runs(roots: dict[str, Path], rounds: int) -> None:
    walls: dict[tuple[str, str], list[float]] = {}
    for round_ in range(1, rounds + 1):
        for name, root in roots.items():
            row = {trigger: whole_run_wall(root, trigger) for trigger in ("event", "time")}
            for trigger, wall in row.items():
                walls.setdefault((name, trigger), []).append(wall)
            print(json.dumps({"round": round_, "checkout": name,
                              **{f"whole_run_{t}_s": round(w, 3) for t, w in row.items()}}), flush=True)
    for trigger in ("event", "time"):
        best = {name: min(walls[name, trigger]) for name in roots}
        mean = {name: sum(walls[name, trigger]) / rounds for name in roots}
        print(f"whole ncs run, {trigger}-triggered, {rounds} rounds: "
              + ", ".join(f"{name} best {best[name]:.2f} s mean {mean[name]:.2f} s" for name in roots)
              + f"; after/before: best {best['after'] / best['before']:.2f}, mean {mean['after'] / mean['before']:.2f}")


def knows_insecure(root: Path) -> bool:
    result = subprocess.run([str(root / ".venv" / "bin" / "ncs"), "run", "--help"], cwd=root,
                            capture_output=True, text=True, env={**os.environ, "COLUMNS": "200"})
    return "--insecure" in result.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path, nargs="?", default=Path(__file__).resolve().parent.parent)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-callgrind", action="store_true")
    parser.add_argument("--whole", action="store_true", help="only the wall time of whole ncs runs")
    args = parser.parse_args()
    roots = {"before": args.before.resolve(), "after": args.after.resolve()}
    for name, root in roots.items():
        if not Path(python_of(root)).exists():
            raise SystemExit(f"bench_checkouts: {name}: expected a checkout with .venv/bin/python, got {root}")
    if args.whole:
        whole_runs(roots, args.rounds)
        sys.exit(0)
    callgrind = shutil.which("valgrind") is not None and not args.no_callgrind
    for round_ in range(1, args.rounds + 1):
        for name, root in roots.items():
            row: dict[str, float] = {f"cpu_{k}_s": v for k, v in in_process_cpu(root).items()}
            if callgrind:
                for kind in ("lambda", "time"):
                    row[f"instructions_per_sample_{kind}"] = \
                        (instructions(root, kind, 25) - instructions(root, kind, 5)) / 2000
            for trigger in ("event", "time"):
                row[f"lockstep_{trigger}_wall_s"] = lockstep_wall(root, trigger)
                if knows_insecure(root):
                    row[f"lockstep_{trigger}_insecure_wall_s"] = lockstep_wall(root, trigger, "--insecure")
            print(json.dumps({"round": round_, "checkout": name, **{k: round(v, 4) for k, v in row.items()}}),
                  flush=True)
    sys.exit(0)


if __name__ == "__main__":
    main()
