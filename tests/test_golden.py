"""Behaviour unchanged to the bit: every golden digest recomputed in process, and a covering third of
them through real processes.

The digests (``tests/golden/digests.json``) were recorded before the restructuring of issue 10;
see :mod:`tests.golden.digests`.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.golden import digests as golden

CASES = golden.cases()
IDS = [golden.case_name(*case) for case in CASES]
DISTRIBUTED = golden.distributed_cases()


@pytest.mark.parametrize("cpu_class", sorted(golden.load_all()))
def test_every_case_has_a_golden_digest(cpu_class: str) -> None:
    recorded = golden.load_all()[cpu_class]
    assert sorted(recorded) == sorted(IDS)
    # Every configuration must be a different run, or the digests would prove little.
    assert len({d["u"] for d in recorded.values()}) == len(recorded)
    # Only numpy's vector kernels differ between CPU classes: the counters and the time grid do not.
    first = golden.load_all()[min(golden.load_all())]
    assert all(recorded[name][key] == first[name][key] for name in IDS for key in ("links", "t", "transmit", "q_r"))


def test_the_distributed_cases_cover_every_pair_of_trigger_law_and_profile() -> None:
    chosen = set(DISTRIBUTED)
    assert chosen <= set(CASES) and len(chosen) == len(DISTRIBUTED) == 18
    factors = (golden.TRIGGERS, golden.LAWS, golden.PROFILES)
    for a, b in ((0, 1), (0, 2), (1, 2)):
        assert {(case[a], case[b]) for case in chosen} == {(x, y) for x in factors[a] for y in factors[b]}, (a, b)


def test_this_machine_has_golden_digests() -> None:
    golden.load()


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_in_process_run_equals_its_golden_digest(case: tuple[str, str, str]) -> None:
    assert golden.in_process(*case) == golden.load()[golden.case_name(*case)]


@pytest.mark.integration
@pytest.mark.lockstep
@pytest.mark.parametrize("case", DISTRIBUTED, ids=[golden.case_name(*case) for case in DISTRIBUTED])
def test_distributed_lockstep_run_equals_its_golden_digest(case: tuple[str, str, str], tmp_path: Path) -> None:
    assert golden.distributed(*case, tmp_path / "run") == golden.load()[golden.case_name(*case)]
