"""Radial-basis-function network (12): Φ ≈ Wᵀ Ψ(z).

Ψ_i(z) = exp(−‖z − m_i 1‖² / (2 v)), with z = [x_e, y_e, θ_e, v_r, ω_r] and centres m_i
times the ones vector (Section V: m_i ∈ {−2, −1, 0, 1, 2}, v = 1).
"""

from __future__ import annotations

from dataclasses import dataclass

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

    def features(self, z: np.ndarray) -> np.ndarray:
        """Ψ(z), shape (r,), for z of shape (5,)."""
        m = np.asarray(self.centres)[:, None]
        return np.exp(-np.sum((np.asarray(z)[None, :] - m) ** 2, axis=1) / (2.0 * self.variance))
