"""Check given mutants again against given tests, in one process, in a mutmut staging copy.

Usage: python tools/mutation_recheck.py MUTANTS_DIR PLAN OUT
  MUTANTS_DIR  mutmut's trampolined copy (``.mutation/mutants``, with today's ``tests/`` copied in)
  PLAN         lines ``MUTANT<TAB>TEST [TEST…]`` (pytest node ids)
  OUT          appended: ``MUTANT<TAB>killed|SURVIVED<TAB>the first test that failed``

mutmut's trampolines read the mutant under test at call time, so one process can run each
mutant's own tests in turn, without mutmut's per-run setup (stats, the clean run).
"""

from __future__ import annotations

import os
import sys


class _Failures:
    def __init__(self) -> None:
        self.failed: list[str] = []

    def pytest_runtest_logreport(self, report) -> None:
        if report.failed:
            self.failed.append(report.nodeid)


def main(mutants_dir: str, plan: str, out: str) -> int:
    os.chdir(mutants_dir)
    sys.path.insert(0, os.getcwd())
    os.environ["MUTANT_UNDER_TEST"] = ""
    import pytest
    from mutmut.mutation.trampoline import set_mutant_under_test

    with open(plan) as lines, open(out, "a") as results:
        for line in lines:
            if not line.strip() or line.startswith("#"):
                continue
            mutant, tests = line.rstrip("\n").split("\t")
            set_mutant_under_test(mutant)
            failures = _Failures()
            code = pytest.main(["-x", "-q", "-p", "no:cacheprovider", "-p", "no:randomly", "--benchmark-skip",
                                "-m", "not integration", *tests.split()], plugins=[failures])
            status = "killed" if failures.failed else ("SURVIVED" if code == 0 else f"error {int(code)}")
            results.write(f"{mutant}\t{status}\t{failures.failed[0] if failures.failed else ''}\n")
            results.flush()
    set_mutant_under_test("")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
