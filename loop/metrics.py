"""Performance indices as the paper defines them (Section V), computed from a trace."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ncs.config.scenario import ScenarioConfig
from ncs.loop.trace import Trace


@dataclass(frozen=True)
class Metrics:
    """N_up, IAE_ss, IAC_ss, inter-event statistics, Proposition 1 and final estimates."""

    n_updates: int
    n_samples: int
    iae_ss: float
    iac_ss: float
    min_inter_event_s: float
    mean_inter_event_s: float
    in_ultimate_set: bool
    ultimate_set_violation: float
    final_w_norm: float
    final_rho: float
    max_w_norm: float
    max_rho: float

    @property
    def reduction(self) -> float:
        """1 − N_up / N_samples, the saving against time-triggered sampling."""
        return 1.0 - self.n_updates / self.n_samples

    def as_dict(self) -> dict[str, float | int | bool]:
        out = asdict(self)
        out["reduction"] = self.reduction
        return out


def steady_state_mask(trace: Trace) -> np.ndarray:
    """Samples in the second half [T/2, T]."""
    half = 0.5 * trace.t[-1]
    return trace.t >= half - 1e-9


def integral_abs_error(trace: Trace) -> float:
    """IAE_ss = ∫_{T/2}^{T} ‖e‖ dt by the trapezoidal rule on the samples."""
    mask = steady_state_mask(trace)
    return float(np.trapezoid(np.linalg.norm(trace.e[mask], axis=1), trace.t[mask]))


def integral_abs_control(trace: Trace) -> float:
    """IAC_ss = ∫_{T/2}^{T} ‖u‖ dt, exact for the held input: Σ ‖u_k‖ (t_{k+1} − t_k)."""
    mask = steady_state_mask(trace)
    t = trace.t[mask]
    norms = np.linalg.norm(trace.u[mask], axis=1)
    return float(np.sum(norms[:-1] * np.diff(t)))


def inter_event_times(trace: Trace) -> np.ndarray:
    """t_{k+1} − t_k between consecutive events, shape (N_up − 1,)."""
    return np.diff(trace.event_times)


def ultimate_set_excess(trace: Trace, config: ScenarioConfig) -> float:
    """max over the second half of (|x_e| − α/k1, |y_e| − α/c2, |θ_e| − α/c3), Proposition 1's set (28).

    Non-positive when the error stays inside the set.
    """
    alpha = config.trigger.alpha
    bounds = np.array([alpha / config.surface.k1, alpha / config.trigger.c2, alpha / config.trigger.c3])
    mask = steady_state_mask(trace)
    return float(np.max(np.abs(trace.e[mask]) - bounds))


def compute_metrics(trace: Trace, config: ScenarioConfig) -> Metrics:
    """All indices of one run."""
    gaps = inter_event_times(trace)
    excess = ultimate_set_excess(trace, config)
    return Metrics(
        n_updates=int(np.count_nonzero(trace.transmit)),
        n_samples=int(trace.t.size),
        iae_ss=integral_abs_error(trace),
        iac_ss=integral_abs_control(trace),
        min_inter_event_s=float(gaps.min()) if gaps.size else float("nan"),
        mean_inter_event_s=float(gaps.mean()) if gaps.size else float("nan"),
        in_ultimate_set=bool(excess <= 0.0),
        ultimate_set_violation=max(excess, 0.0),
        final_w_norm=float(trace.w_norm[-1]),
        final_rho=float(trace.rho[-1]),
        max_w_norm=float(np.max(trace.w_norm)),
        max_rho=float(np.max(trace.rho)),
    )


def inter_event_histogram(trace: Trace, bins: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Counts and bin edges (s) of the inter-event times."""
    gaps = inter_event_times(trace)
    if not gaps.size:
        return np.zeros(bins, dtype=int), np.linspace(0.0, 1.0, bins + 1)
    return np.histogram(gaps, bins=bins)
