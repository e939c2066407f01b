"""Behaviour unchanged to the bit: every golden digest recomputed, in process and distributed.

The digests (``tests/golden/digests.json``) were recorded before the restructuring of issue 10;
see :mod:`tests.golden.digests`.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.golden import digests as golden

GOLDEN = golden.load()
CASES = golden.cases()
IDS = [golden.case_name(*case) for case in CASES]


def test_every_case_has_a_golden_digest() -> None:
    assert sorted(GOLDEN) == sorted(IDS)
    # Every configuration must be a different run, or the digests would prove little.
    assert len({d["u"] for d in GOLDEN.values()}) == len(GOLDEN)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_in_process_run_equals_its_golden_digest(case: tuple[str, str, str]) -> None:
    assert golden.in_process(*case) == GOLDEN[golden.case_name(*case)]


@pytest.mark.integration
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_distributed_lockstep_run_equals_its_golden_digest(case: tuple[str, str, str], tmp_path: Path) -> None:
    assert golden.distributed(*case, tmp_path / "run") == GOLDEN[golden.case_name(*case)]
