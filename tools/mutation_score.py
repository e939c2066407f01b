"""The score per module of a mutmut run in a staging folder, and the surviving mutants' diffs.

Usage: python tools/mutation_score.py STAGE MODULE... (modules as repository paths, e.g. plant/triggers.py).
Reads ``mutmut results --all true`` (STAGE/results.txt); writes STAGE/survivors.diff.
A mutant counts as killed when a test failed or timed out on it; every other status (survived,
no tests, suspicious, …) counts against the score.
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

KILLED = {"killed", "timeout"}
LINE = re.compile(r"^\s*(?P<name>\S+): (?P<status>.+?)\s*$")


def module_of(name: str) -> str:
    """``ncs.plant.triggers.x_lambda_function__mutmut_3`` -> ``plant/triggers.py``."""
    dotted = re.split(r"\.x[_ǁ]", name, maxsplit=1)[0]
    return "/".join(dotted.split(".")[1:]) + ".py"


def main(stage: Path, modules: list[str]) -> int:
    statuses: dict[str, Counter] = defaultdict(Counter)
    survivors: list[str] = []
    for line in (stage / "results.txt").read_text().splitlines():
        match = LINE.match(line)
        if match is None or "__mutmut_" not in match["name"]:
            continue
        name, status = match["name"], match["status"]
        statuses[module_of(name)][status] += 1
        if status not in KILLED:
            survivors.append(name)
    print(f"{'module':28} {'mutants':>8} {'killed':>7} {'score':>7}  other")
    for module in modules:
        counts = statuses.get(module, Counter())
        total = sum(counts.values())
        killed = sum(counts[s] for s in KILLED)
        other = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()) if s not in KILLED)
        score = f"{100 * killed / total:6.1f}%" if total else "    n/a"
        print(f"{module:28} {total:8d} {killed:7d} {score}  {other}")
    mutmut = str(Path(sys.executable).with_name("mutmut"))
    with open(stage / "survivors.diff", "w") as out:
        for name in survivors:
            shown = subprocess.run([mutmut, "show", name], cwd=stage, capture_output=True, text=True)
            out.write(f"# {name}\n{shown.stdout}\n")
    print(f"{len(survivors)} not killed; their diffs: {stage / 'survivors.diff'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), sys.argv[2:]))
