"""The default scenario sits at the paper's operating point (controller.epsilon = 0.18, chosen
from the ε sweep of docs/results.md): its event count and Table I's direction."""

from __future__ import annotations

from ncs.config.scenario import ScenarioConfig
from ncs.experiments.table import PAPER_TABLE_I, improvement_verdicts, table_one
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate

PAPER = ScenarioConfig()


def test_the_default_sends_the_papers_number_of_updates_within_15_percent():
    metrics = compute_metrics(simulate(PAPER, seed=0).trace, PAPER)
    paper = PAPER_TABLE_I["cl_smc"]["n_updates"]  # 273
    assert 0.85 * paper <= metrics.n_updates <= 1.15 * paper, metrics.n_updates
    assert metrics.n_updates == 268  # measured, docs/results.md
    assert metrics.reduction >= 0.94


def test_concurrent_learning_lowers_every_table_i_metric_at_the_default():
    rows = table_one(PAPER, [0, 1, 2])
    assert improvement_verdicts(rows) == {"n_updates": True, "iae_ss": True, "iac_ss": True}
