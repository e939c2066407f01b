"""Table I of the paper reproduced in simulation: with and without concurrent learning."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ncs.config.scenario import ScenarioConfig
from ncs.core.validation import FieldError
from ncs.loop.metrics import Metrics, compute_metrics
from ncs.loop.simulation import simulate

#: The paper's Table I (hardware, Quanser QBot 2e).
PAPER_TABLE_I = {
    "smc": {"n_updates": 316, "iae_ss": 2.11, "iac_ss": 22.49},
    "cl_smc": {"n_updates": 273, "iae_ss": 1.38, "iac_ss": 18.72},
}
TABLE_METRICS = ("n_updates", "iae_ss", "iac_ss")
LAW_LABELS = {"smc": "Without concurrent learning", "cl_smc": "With concurrent learning"}


@dataclass(frozen=True)
class TableRow:
    """One law over several seeds: the per-seed metrics and their mean and std."""

    law: str
    seeds: tuple[int, ...]
    runs: tuple[Metrics, ...]

    def values(self, metric: str) -> np.ndarray:
        return np.array([getattr(m, metric) for m in self.runs], dtype=float)

    def mean(self, metric: str) -> float:
        return float(np.mean(self.values(metric)))

    def std(self, metric: str) -> float:
        """Sample standard deviation (ddof = 1; 0 for a single seed)."""
        values = self.values(metric)
        return float(np.std(values, ddof=1)) if values.size > 1 else 0.0


#: Table I's rows: the RBFNN weight update without and with concurrent learning.
TABLE_LAWS = ("smc", "cl_smc")


def check_table_law(config: ScenarioConfig) -> None:
    """Refuse a scenario whose law is none of Table I's rows (one without the RBFNN)."""
    if config.controller.law not in TABLE_LAWS:
        raise FieldError("controller.law", f"expected {' or '.join(TABLE_LAWS)} for Table I (its rows are both), "
                                           f"got {config.controller.law!r}")


def table_one(config: ScenarioConfig, seeds: list[int]) -> list[TableRow]:
    """Run the λ-triggered scenario without and with concurrent learning over ``seeds``.

    Its rows are :data:`TABLE_LAWS`, whatever ``config``'s own law; another law (one without the
    RBFNN) has no place in the table and is refused.
    """
    check_table_law(config)
    rows = []
    for law in TABLE_LAWS:
        law_config = config.replace(controller=config.controller.replace(law=law))
        runs = tuple(compute_metrics(simulate(law_config, seed).trace, law_config) for seed in seeds)
        rows.append(TableRow(law, tuple(seeds), runs))
    return rows


def improvement_verdicts(rows: list[TableRow]) -> dict[str, bool]:
    """Whether concurrent learning lowers the mean of each Table I metric."""
    by_law = {row.law: row for row in rows}
    return {m: by_law["cl_smc"].mean(m) < by_law["smc"].mean(m) for m in TABLE_METRICS}


class PairedDifference(NamedTuple):
    """With − without concurrent learning, seed by seed: the mean, the sample std and how many seeds are lower."""

    mean: float
    std: float
    lower: int
    seeds: int


def paired_differences(rows: list[TableRow]) -> dict[str, PairedDifference]:
    """Per Table I metric, the paired difference cl_smc − smc over the seeds both rows ran."""
    by_law = {row.law: row for row in rows}
    out = {}
    for metric in TABLE_METRICS:
        diff = by_law["cl_smc"].values(metric) - by_law["smc"].values(metric)
        std = float(np.std(diff, ddof=1)) if diff.size > 1 else 0.0
        out[metric] = PairedDifference(float(np.mean(diff)), std, int(np.sum(diff < 0)), int(diff.size))
    return out
