"""Adaptive laws (15), (20) and (26), integrated exactly over each inter-event interval.

The controller holds only the last sampled data (Ψ̆, s̆) between events. Treating that
data as held (a zero-order hold on the regressor, like the one on u), each law becomes a
linear ODE with constant coefficients over [t_{k−1}, t_k), which is solved in closed form
at t_k, whatever the interval's length:

- (15)  Ŵ̇ = Γ1 Ψ̆ s̆ᵀ                       →  Ŵ += Δ Γ1 Ψ̆ s̆ᵀ
- (20)  Ŵ̇ = Γ1 Ψ̆ s̆ᵀ − Σ_i Γ1 Ψ_i ε_iᵀ − σ' Ŵ,  ε_i = Ŵᵀ Ψ_i − Φ_i, σ' = σ while rank Z < r
        = G − M Ŵ with M = γ1 (Z Zᵀ) + σ' I and G = γ1 (Ψ̆ s̆ᵀ + Σ_i Ψ_i Φ_iᵀ),
        so Ŵ(t_k) = e^{−MΔ} Ŵ + M⁻¹(I − e^{−MΔ}) G, through the eigendecomposition of M
- (26)  ϱ̂̇ = γ ‖s̆‖ outside the dead zone ‖s̆‖ ≤ α, else 0  →  ϱ̂ += Δ γ ‖s̆‖

Γ1 = γ1 I is scalar (Section V), which keeps M symmetric. With time-triggered sampling
this is the exact discretisation at dt; with events it avoids the instability of an Euler
step of a long interval.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: How many interval lengths a ``ConcurrentLearningFlow`` remembers its decay and gain for.
_MAX_INTERVALS = 64


def gradient_step(weights: np.ndarray, psi: np.ndarray, s: np.ndarray, gamma1: float,
                  elapsed: float) -> np.ndarray:
    """(15) over ``elapsed`` seconds: Ŵ + Δ γ1 Ψ sᵀ; ``weights`` (r, 2), ``psi`` (r,), ``s`` (2,)."""
    # multiply.outer: np.outer's products of 1-D operands, without its ravel-and-reshape overhead.
    return weights + elapsed * gamma1 * np.multiply.outer(psi, s)


@dataclass(frozen=True, eq=False)
class ConcurrentLearningFlow:
    """What (20) keeps constant while the stack does: M's eigendecomposition and Σ_i Ψ_i Φ_iᵀ.

    Built (with :meth:`from_stack`) once per history stack and σ', see
    ``HistoryStack.concurrent_flow``, so that an event pays only for :meth:`step`.

    Attributes
    ----------
    basis : ndarray, shape (r, r)
        Q, the eigenvectors of M = γ1 Z Zᵀ + σ' I.
    neg_rates : ndarray, shape (r, 1)
        −max(λ_i, 0) for the eigenvalues λ_i of M, as a column to scale the rows of Qᵀ Ŵ.
    min_rate : float
        min_i max(λ_i, 0) (NaN if any λ_i is).
    cross : ndarray, shape (r, 2)
        Σ_i Ψ_i Φ_iᵀ = Zᵀ Φ over the stack.
    gamma1 : float
    """

    basis: np.ndarray
    neg_rates: np.ndarray
    min_rate: float
    cross: np.ndarray
    gamma1: float

    @classmethod
    def from_stack(cls, regressors: np.ndarray, targets: np.ndarray, gamma1: float, sigma_mod: float,
                   decomposition: tuple[np.ndarray, np.ndarray] | None = None) -> ConcurrentLearningFlow:
        """The flow of one stack; arguments as in :func:`concurrent_learning_step`."""
        if decomposition is None:
            r = regressors.shape[1]
            decomposition = np.linalg.eigh(gamma1 * (regressors.T @ regressors) + sigma_mod * np.eye(r))
        eigvals, Q = decomposition
        rates = np.maximum(eigvals, 0.0)
        return cls(Q, -rates[:, None], float(np.min(rates)) if rates.size else np.inf,
                   regressors.T @ targets, gamma1)

    def step(self, weights: np.ndarray, psi: np.ndarray, s: np.ndarray, elapsed: float) -> np.ndarray:
        """Ŵ after ``elapsed`` seconds of (20) from ``weights`` (r, 2), with Ψ̆ = ``psi`` (r,) and s̆ = ``s`` (2,).

        The operations of the closed form in the module docstring, in the order
        :func:`concurrent_learning_step` has always used, so the result is the same to the bit.
        """
        G = np.multiply.outer(psi, s)
        G += self.cross
        G *= self.gamma1
        decay, gain = self._interval(elapsed)
        # ndarray.dot rather than @: for these operands (2-D, contiguous, r ≥ 2) numpy's dot and
        # matmul make the same dgemm call with the same arguments; dot has half the overhead.
        Qt = self.basis.T
        rotated = Qt.dot(weights)
        rotated *= decay
        forced = Qt.dot(G)
        forced *= gain
        rotated += forced
        return self.basis.dot(rotated)

    def _interval(self, elapsed: float) -> tuple[np.ndarray, np.ndarray]:
        """e^{−λΔ} and (1 − e^{−λΔ})/λ, columns (r, 1), for Δ = ``elapsed``.

        Remembered for a bounded number of Δ: a time-triggered run has only a handful of
        distinct t_k − t_{k−1} in floating point.
        """
        found = self._intervals.get(elapsed)
        if found is not None:
            return found
        neg_rates = self.neg_rates
        exponent = neg_rates * elapsed
        # (1 − e^{−λΔ})/λ is continuous at λ = 0, where it equals Δ. For Δ > 0, λΔ ≥ (min λ)Δ
        # (rounding is monotonic), so when that bound clears the threshold no λ needs the
        # limit; and −expm1(−λΔ)/λ is expm1(−λΔ)/(−λ) exactly, IEEE division being sign-symmetric.
        if elapsed > 0.0 and self.min_rate * elapsed >= 1e-12:
            found = np.exp(exponent), np.expm1(exponent) / neg_rates
            if len(self._intervals) < _MAX_INTERVALS:
                self._intervals[elapsed] = found
            return found
        rates = -neg_rates
        small = rates * elapsed < 1e-12
        return np.exp(exponent), np.where(small, elapsed, -np.expm1(exponent) / np.where(small, 1.0, rates))

    @cached_property
    def _intervals(self) -> dict[float, tuple[np.ndarray, np.ndarray]]:
        return {}


def concurrent_learning_step(weights: np.ndarray, psi: np.ndarray, s: np.ndarray,
                             regressors: np.ndarray, targets: np.ndarray, gamma1: float,
                             sigma_mod: float, elapsed: float,
                             decomposition: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(20) solved exactly over ``elapsed`` seconds with (Ψ̆, s̆) and the stack held.

    Parameters
    ----------
    weights : ndarray, shape (r, 2)
        Ŵ at the start of the interval.
    psi : ndarray, shape (r,)
    s : ndarray, shape (2,)
    regressors : ndarray, shape (p, r)
    targets : ndarray, shape (p, 2)
    sigma_mod : float
        σ' of (20): σ while rank Z < r, else 0.
    decomposition : (ndarray (r,), ndarray (r, r)), optional
        ``eigh`` of M = γ1 Z Zᵀ + σ' I if already known (see ``HistoryStack.shifted_gram_eigh``).
    """
    flow = ConcurrentLearningFlow.from_stack(regressors, targets, gamma1, sigma_mod, decomposition)
    return flow.step(weights, np.ravel(psi), np.ravel(s), elapsed)


def robust_gain_step(rho: float, s: np.ndarray, gamma: float, alpha: float, elapsed: float) -> float:
    """(26) over ``elapsed`` seconds: ϱ̂ + Δ γ ‖s‖ when ‖s‖ > α, else ϱ̂."""
    norm = float(np.hypot(s[0], s[1]))
    return rho + elapsed * gamma * norm if norm > alpha else rho
