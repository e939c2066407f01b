"""The trace of a closed-loop run: one row per sample t_k, k = 0 … T/dt."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class Trace:
    """Arrays sampled at t_k (N = T/dt + 1 rows).

    Attributes
    ----------
    t : (N,) time in s
    q, q_r : (N, 3) posture and reference posture [x, y, θ]
    e : (N, 3) posture error (5)
    s : (N, 2) sliding variable (8)
    u : (N, 2) input held on [t_k, t_{k+1}) after the sample's update
    lam : (N,) λ(t_k) of (18) against the held sample, before the decision
    transmit : (N,) bool, whether t_k was an event
    w_norm, rho : (N,) ‖Ŵ‖ and ϱ̂ after the sample's update
    v_r, omega_r : (N,) reference inputs
    """

    t: np.ndarray
    q: np.ndarray
    q_r: np.ndarray
    e: np.ndarray
    s: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    transmit: np.ndarray
    w_norm: np.ndarray
    rho: np.ndarray
    v_r: np.ndarray
    omega_r: np.ndarray

    @property
    def event_times(self) -> np.ndarray:
        """t_k of every event, shape (N_up,)."""
        return self.t[self.transmit]

    def arrays(self) -> dict[str, np.ndarray]:
        """The trace's arrays by field name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def max_abs_difference(self, other: Trace) -> float:
        """The largest elementwise |difference| over all arrays (inf if shapes differ)."""
        worst = 0.0
        for name, mine in self.arrays().items():
            theirs = getattr(other, name)
            if mine.shape != theirs.shape:
                return float("inf")
            if mine.size:
                worst = max(worst, float(np.max(np.abs(mine.astype(float) - theirs.astype(float)))))
        return worst


def forward_fill(n: int, ks: np.ndarray, values: np.ndarray, initial: float) -> np.ndarray:
    """Per-sample series from per-event values: ``values[j]`` holds from sample ``ks[j]`` on.

    Events are taken in sample order (stably, so the later of two events at one sample
    wins). Shapes: ``ks`` and ``values`` (M,), result (n,).
    """
    out = np.full(n, initial, dtype=float)
    if ks.size:
        ks = ks.astype(int)
        order = np.argsort(ks, kind="stable")
        idx = np.searchsorted(ks[order], np.arange(n), side="right") - 1
        have = idx >= 0
        out[have] = values[order][idx[have]]
    return out
