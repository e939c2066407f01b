"""The sampling grid t_k = k·dt, shared by the plant and by the relay that keeps its time."""

from __future__ import annotations


def sample_time(k: int, dt: float) -> float:
    """t_k, computed from k so that no rounding accumulates (never by summing dt)."""
    return k * dt
