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

import numpy as np


def gradient_step(weights: np.ndarray, psi: np.ndarray, s: np.ndarray, gamma1: float,
                  elapsed: float) -> np.ndarray:
    """(15) over ``elapsed`` seconds: Ŵ + Δ γ1 Ψ sᵀ; ``weights`` shape (r, 2)."""
    return weights + elapsed * gamma1 * np.outer(psi, s)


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
    r = weights.shape[0]
    if decomposition is None:
        decomposition = np.linalg.eigh(gamma1 * (regressors.T @ regressors) + sigma_mod * np.eye(r))
    G = gamma1 * (np.outer(psi, s) + regressors.T @ targets)
    eigvals, Q = decomposition
    eigvals = np.maximum(eigvals, 0.0)
    decay = np.exp(-eigvals * elapsed)
    # (1 − e^{−λΔ})/λ, continuous at λ = 0 where it equals Δ.
    small = eigvals * elapsed < 1e-12
    safe = np.where(small, 1.0, eigvals)
    gain = np.where(small, elapsed, -np.expm1(-eigvals * elapsed) / safe)
    return Q @ (decay[:, None] * (Q.T @ weights) + gain[:, None] * (Q.T @ G))


def robust_gain_step(rho: float, s: np.ndarray, gamma: float, alpha: float, elapsed: float) -> float:
    """(26) over ``elapsed`` seconds: ϱ̂ + Δ γ ‖s‖ when ‖s‖ > α, else ϱ̂."""
    norm = float(np.hypot(s[0], s[1]))
    return rho + elapsed * gamma * norm if norm > alpha else rho
