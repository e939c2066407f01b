"""The equal-performance periodic baseline of an event-triggered run.

Event triggering is usually credited with its saving against sampling at every dt. A
fairer yardstick is the longest periodic sampling (every ``period`` samples) that tracks
as well: :func:`find_baseline` scans periods 1, 2, … and keeps the longest whose IAE_ss
is no worse than the event-triggered run's.

IAE_ss is not monotone in the period (a disturbance tone can beat with the sampling), so
the scan does not bisect: it goes on until ``patience`` consecutive periods in a row are
worse than the event-triggered run, or ``max_period`` is reached. The whole scanned curve
is reported, so a reader can see whether a longer period might still have qualified.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError
from ncs.experiments.sweep import parallel_map, worker_pool
from ncs.loop.metrics import compute_metrics
from ncs.loop.simulation import simulate


@dataclass(frozen=True)
class PeriodPoint:
    """One scanned period."""

    period: int
    n_updates: int
    iae_ss: float
    iac_ss: float
    no_worse: bool


@dataclass(frozen=True)
class BaselineResult:
    """The event-triggered run, the scanned periodic curve and the verdict."""

    event: dict[str, Any]
    curve: tuple[PeriodPoint, ...]
    n_samples: int
    dt: float
    stopped_by: str

    @property
    def best(self) -> PeriodPoint | None:
        """The longest scanned period whose IAE_ss is no worse than the event-triggered run's."""
        good = [p for p in self.curve if p.no_worse]
        return max(good, key=lambda p: p.period) if good else None

    @property
    def reduction_vs_dt(self) -> float:
        """1 − N_up(event)/N_samples: the saving against sampling every dt."""
        return 1.0 - self.event["n_updates"] / self.n_samples

    @property
    def reduction_vs_baseline(self) -> float | None:
        """1 − N_up(event)/N_up(best period): the saving against the equal-performance periodic run."""
        best = self.best
        return None if best is None else 1.0 - self.event["n_updates"] / best.n_updates

    def as_dict(self) -> dict[str, Any]:
        best = self.best
        return {"event": self.event, "n_samples": self.n_samples, "dt": self.dt,
                "curve": [dataclasses.asdict(p) for p in self.curve],
                "best_period": None if best is None else best.period,
                "best_period_s": None if best is None else best.period * self.dt,
                "best": None if best is None else dataclasses.asdict(best),
                "reduction_vs_dt": self.reduction_vs_dt, "reduction_vs_baseline": self.reduction_vs_baseline,
                "stopped_by": self.stopped_by}


def with_trigger(config: ScenarioConfig, kind: str, period: int = 1) -> ScenarioConfig:
    """``config`` with its trigger replaced (the rest of the scenario, seeds included, untouched)."""
    return config.replace(trigger=config.trigger.replace(kind=kind, period=period))


def metrics_of(config: ScenarioConfig, seed: int) -> dict[str, Any]:
    """Metrics of one in-process run (a top-level function, so spawned workers can run it)."""
    return compute_metrics(simulate(config, seed).trace, config).as_dict()


def find_baseline(config: ScenarioConfig, seed: int, jobs: int = 1, max_period: int = 500, patience: int = 10,
                  on_scanned: Callable[[int], None] | None = None) -> BaselineResult:
    """Scan periodic sampling against the event-triggered run of ``config``.

    Parameters
    ----------
    config
        The scenario; its trigger is replaced by the λ trigger and by periodic ones.
    seed
        The disturbance seed of every run.
    jobs
        Periods simulated in parallel (one batch of ``jobs`` periods at a time).
    max_period
        The longest period scanned, in samples.
    patience
        Stop after this many consecutive periods worse than the event-triggered run.
    on_scanned
        Optional; told how many periods have been scanned.
    """
    if max_period < 1 or patience < 1:
        raise ConfigError(f"baseline: expected max_period ≥ 1 and patience ≥ 1, got {max_period} and {patience}")
    event = metrics_of(with_trigger(config, "event"), seed)
    curve: list[PeriodPoint] = []
    worse_in_a_row = 0
    period = 1
    batch = max(1, jobs)
    with worker_pool(jobs) as pool:
        while period <= max_period and worse_in_a_row < patience:
            periods = list(range(period, min(period + batch, max_period + 1)))
            results = parallel_map(metrics_of, [(with_trigger(config, "periodic", p), seed) for p in periods], pool)
            for p, metrics in zip(periods, results, strict=True):
                if worse_in_a_row >= patience:
                    break
                no_worse = metrics["iae_ss"] <= event["iae_ss"]
                curve.append(PeriodPoint(p, int(metrics["n_updates"]), float(metrics["iae_ss"]),
                                         float(metrics["iac_ss"]), bool(no_worse)))
                worse_in_a_row = 0 if no_worse else worse_in_a_row + 1
            period = periods[-1] + 1
            if on_scanned is not None:
                on_scanned(len(curve))
    stopped_by = "patience" if worse_in_a_row >= patience else "max_period"
    return BaselineResult(event, tuple(curve), config.n_samples, config.dt, stopped_by)
