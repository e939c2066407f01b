"""Radial-basis-function network (12): Φ ≈ Wᵀ Ψ(z).

Ψ_i(z) = exp(−‖z − m_i 1‖² / (2 v)), with z = [x_e, y_e, θ_e, v_r, ω_r] and centres m_i
times the ones vector (Section V: m_i ∈ {−2, −1, 0, 1, 2}, v = 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

INPUT_SIZE = 5


def network_input(e: np.ndarray, v_r: float, omega_r: float) -> np.ndarray:
    """z = [x_e, y_e, θ_e, v_r, ω_r], shape (5,)."""
    return np.array([e[0], e[1], e[2], v_r, omega_r], dtype=float)


@dataclass(frozen=True)
class RBFNetwork:
    """Gaussian basis with scalar centres (each times 1 ∈ R⁵) and a common variance."""

    centres: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    variance: float = 1.0

    @property
    def size(self) -> int:
        """r, the number of neurons."""
        return len(self.centres)

    @cached_property
    def _centres(self) -> tuple[float, ...]:
        """The centres as floats: ``features`` runs at every event."""
        return tuple(float(m) for m in self.centres)

    @cached_property
    def _neg_twice_variance(self) -> float:
        """−2v: −Σ/(2v) is Σ/(−2v) exactly, IEEE division being sign-symmetric."""
        return -(2.0 * self.variance)

    def features(self, z: Sequence[float] | np.ndarray) -> np.ndarray:
        """Ψ(z), shape (r,), for z of shape (5,) (an array or any sequence of five floats)."""
        # Python floats rather than an (r, 5) array, whose numpy overhead would dominate: this
        # runs at every event. Each sum runs left to right, which is how np.sum adds fewer than
        # eight terms (its pairwise summation works in blocks of eight), so Ψ is the same to
        # the bit as exp(−Σ (z − m)² / 2v) in numpy. (The sum builtin compensates from Python
        # 3.12 on, so it would not do.)
        z0, z1, z2, z3, z4 = z
        scale = self._neg_twice_variance
        exponents = []
        for m in self._centres:
            d0, d1, d2, d3, d4 = z0 - m, z1 - m, z2 - m, z3 - m, z4 - m
            exponents.append((d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3 + d4 * d4) / scale)
        return np.exp(np.array(exponents))
