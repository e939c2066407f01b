"""Concurrent-learning history stack with singular-value-maximising recording.

Z = [Ψ(z_1) … Ψ(z_p)] (r × p) holds recorded regressors and Φ (p × 2) the matching
targets Φ(z_i). Recording follows Chowdhary & Johnson (2011): a point is a candidate when
it is novel, ‖Ψ − Ψ_last‖² / ‖Ψ‖ ≥ novelty. While the stack has room the candidate is
appended. Once it holds p̄ points the candidate replaces the stored point whose
replacement gives the largest minimum singular value, and only if that raises σ_min(Z).
σ_min(Z) is the r-th singular value, √λ_min(Z Zᵀ), zero while p < r, so recording never
lowers it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ncs.controller.adaptive import ConcurrentLearningFlow


def min_singular_value(gram: np.ndarray) -> float:
    """√λ_min of a Gram matrix Z Zᵀ, shape (r, r)."""
    return float(np.sqrt(max(np.linalg.eigvalsh(gram)[0], 0.0)))


@dataclass(frozen=True)
class HistoryStack:
    """An immutable history stack; :meth:`record` returns the updated one.

    Attributes
    ----------
    regressors : ndarray, shape (p, r)
        Rows Ψ(z_i)ᵀ.
    targets : ndarray, shape (p, 2)
        Rows Φ(z_i)ᵀ.
    capacity : int
        p̄.
    """

    regressors: np.ndarray
    targets: np.ndarray
    capacity: int
    novelty: float = 0.02
    last: np.ndarray | None = None

    @classmethod
    def empty(cls, n_neurons: int, capacity: int, novelty: float = 0.02) -> HistoryStack:
        return cls(np.zeros((0, n_neurons)), np.zeros((0, 2)), capacity, novelty)

    @property
    def size(self) -> int:
        """p, the number of stored points."""
        return self.regressors.shape[0]

    @property
    def gram(self) -> np.ndarray:
        """Σ Ψ(z_i) Ψ(z_i)ᵀ = Z Zᵀ, shape (r, r)."""
        return self.regressors.T @ self.regressors

    @property
    def sigma_min(self) -> float:
        """σ_min(Z), the r-th singular value (0 while p < r)."""
        if self.size < self.regressors.shape[1]:
            return 0.0
        return min_singular_value(self.gram)

    @cached_property
    def singular_values(self) -> np.ndarray:
        """Singular values of Z, shape (min(p, r),); computed once per stack (stacks are immutable)."""
        if self.size == 0:
            return np.zeros(0)
        return np.linalg.svd(self.regressors, compute_uv=False)

    def rank(self, tolerance: float) -> int:
        """Number of singular values of Z above ``tolerance``; remembered per tolerance."""
        found = self._rank_cache.get(tolerance)
        if found is None:
            found = self._rank_cache[tolerance] = int(np.sum(self.singular_values > tolerance))
        return found

    @cached_property
    def _rank_cache(self) -> dict[float, int]:
        return {}

    def shifted_gram_eigh(self, scale: float, shift: float) -> tuple[np.ndarray, np.ndarray]:
        """Eigendecomposition of ``scale``·Z Zᵀ + ``shift``·I, remembered per (scale, shift).

        Between two recordings the stack is the same object, so the adaptive law's
        decomposition is computed once per stack rather than once per event.
        Returns eigenvalues (r,) and eigenvectors (r, r) as :func:`numpy.linalg.eigh` does.
        """
        key = (scale, shift)
        found = self._eigh_cache.get(key)
        if found is None:
            matrix = scale * (self.regressors.T @ self.regressors) + shift * np.eye(self.regressors.shape[1])
            found = self._eigh_cache[key] = np.linalg.eigh(matrix)
        return found

    @cached_property
    def _eigh_cache(self) -> dict[tuple[float, float], tuple[np.ndarray, np.ndarray]]:
        return {}

    def concurrent_flow(self, gamma1: float, sigma_mod: float) -> ConcurrentLearningFlow:
        """The stack's part of (20) with Γ1 = ``gamma1``·I and σ' = ``sigma_mod``, remembered per pair.

        Like :meth:`shifted_gram_eigh` (whose decomposition it uses), so that an event that
        records nothing pays only for ``ConcurrentLearningFlow.step``.
        """
        key = (gamma1, sigma_mod)
        found = self._flow_cache.get(key)
        if found is None:
            found = self._flow_cache[key] = ConcurrentLearningFlow.from_stack(
                self.regressors, self.targets, gamma1, sigma_mod, self.shifted_gram_eigh(gamma1, sigma_mod))
        return found

    @cached_property
    def _flow_cache(self) -> dict[tuple[float, float], ConcurrentLearningFlow]:
        return {}

    def record(self, psi: np.ndarray, target: np.ndarray) -> HistoryStack:
        """Offer the point (Ψ(z), Φ(z)); return the stack after the SVD-maximising rule."""
        psi = np.asarray(psi, dtype=float)
        target = np.asarray(target, dtype=float)
        if self.last is not None:
            # ‖Ψ‖ and ‖Ψ − Ψ_last‖² by the calls np.linalg.norm and np.sum(… ** 2) make, without
            # their Python overhead: √ of the dot product of the flattened Ψ; add.reduce of squares.
            flat = psi.ravel(order="K")
            norm = math.sqrt(flat.dot(flat))
            if norm == 0.0 or float(np.add.reduce(np.square(psi - self.last), axis=None)) / norm < self.novelty:
                return self
        if self.size < self.capacity:
            return HistoryStack(np.vstack([self.regressors, psi]), np.vstack([self.targets, target]),
                                self.capacity, self.novelty, psi)
        gram = self.gram
        # Gram of each one-column replacement: G − z_j z_jᵀ + z zᵀ, all at once.
        swapped = (gram[None, :, :] - np.einsum("pi,pj->pij", self.regressors, self.regressors)
                   + np.outer(psi, psi)[None, :, :])
        smallest = np.linalg.eigvalsh(swapped)[:, 0]
        best = int(np.argmax(smallest))
        current = np.linalg.eigvalsh(gram)[0]
        if smallest[best] <= current:
            return self
        regressors = self.regressors.copy()
        targets = self.targets.copy()
        regressors[best] = psi
        targets[best] = target
        return HistoryStack(regressors, targets, self.capacity, self.novelty, psi)
