"""The default scenario sits at the paper's operating point (controller.epsilon = 0.18, chosen
from the ε sweep of docs/results.md): its event count and Table I's direction."""

from __future__ import annotations

import dataclasses

import pytest

from ncs.config.scenario import ScenarioConfig
from ncs.experiments.table import PAPER_TABLE_I, TableRow, improvement_verdicts, paired_differences, table_one
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate

PAPER = ScenarioConfig()


def test_the_default_sends_the_papers_number_of_updates_within_15_percent():
    metrics = compute_metrics(simulate(PAPER, seed=0).trace, PAPER)
    paper = PAPER_TABLE_I["cl_smc"]["n_updates"]  # 273
    assert 0.85 * paper <= metrics.n_updates <= 1.15 * paper, metrics.n_updates
    assert metrics.n_updates == 268  # measured, docs/results.md
    assert metrics.reduction >= 0.94


@pytest.mark.slow
def test_concurrent_learning_lowers_every_table_i_metric_at_the_default():
    rows = table_one(PAPER, [0, 1, 2])
    assert improvement_verdicts(rows) == {"n_updates": True, "iae_ss": True, "iac_ss": True}


def test_the_paired_difference_is_with_minus_without_seed_by_seed() -> None:
    short = PAPER.replace(duration=1.0)
    base = compute_metrics(simulate(short, seed=0).trace, short)

    def row(law: str, counts: tuple[int, ...]) -> TableRow:
        return TableRow(law, (0, 1, 2), tuple(dataclasses.replace(base, n_updates=n) for n in counts))

    d = paired_differences([row("smc", (10, 20, 30)), row("cl_smc", (8, 21, 25))])["n_updates"]
    # Differences −2, +1, −5: mean −2, sample std 3, two of three seeds lower.
    assert (d.mean, d.std, d.lower, d.seeds) == (-2.0, 3.0, 2, 3)
