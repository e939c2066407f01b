"""Control laws: the event-triggered neuro-adaptive SMC (17) and Kanayama's baseline.

A law is a pure object with ``initial_state()`` and ``update(state, sample) -> (state, u)``,
called once per received sample. Between samples it holds u (zero-order hold on the
plant side) and its sampled data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Annotated, Literal, NamedTuple, Protocol

import numpy as np
from pydantic import model_validator

from ncs.controller.adaptive import gradient_step, robust_gain_step
from ncs.controller.history import HistoryStack
from ncs.controller.rbfnn import RBFNetwork
from ncs.controller.sliding import SurfaceConfig, sliding_at
from ncs.core.errors import DivergenceError
from ncs.core.signals import SensorSample
from ncs.core.validation import Array, ConfigModel, FieldError, Finite, NonNegative, Positive, finite_within

try:
    # LAPACK's dgesv as np.linalg.solve calls it, without the wrapper's type checks and error
    # state (a quarter of its cost on a 2×2 system); the same routine, so the same bits.
    from numpy.linalg._umath_linalg import solve1 as _lapack_solve
except ImportError:  # pragma: no cover - a numpy without the private module: the public path
    _lapack_solve = None

#: |det B| below this (or not finite) takes np.linalg.solve, whose error state turns a singular
#: or overflowing solve into LinAlgError; above it dgesv raises no floating-point flag.
_WELL_POSED_DET = 1e-100

LawKind = Literal["cl_smc", "smc", "kanayama"]


#: ε ≥ 1e-12: narrower, tanh(s/ε) is sgn(s) to the last bit for any |s| above 1e-11 anyway, and a
#: subnormal one overflowed s/ε (numpy's RuntimeWarning on stderr, mid-run).
MIN_EPSILON = 1e-12
Width = finite_within(MIN_EPSILON, math.inf, f"a finite width >= {MIN_EPSILON:g}")


class ControllerConfig(ConfigModel):
    """Control law and adaptation (Section V defaults).

    ``law``: ``cl_smc`` is (17) with (20) and (26); ``smc`` is (17) with (15) and (26);
    ``kanayama`` is Kanayama et al. (1990). ``epsilon`` is the boundary-layer width of
    tanh(s/ε) replacing sgn(s) in (17). ``gamma1`` is the scalar of Γ1 = gamma1·I.
    """

    section = "controller"

    law: LawKind = "cl_smc"
    """cl_smc: (17) with (20) and (26); smc: (17) with (15) and (26); kanayama: Kanayama et al. (1990)."""
    K: Positive = 2.5
    """K of (17), the switching gain (m/s and rad/s per unit of tanh)."""
    epsilon: Width = 0.18
    """ε, the boundary-layer width of tanh(s/ε) replacing sgn(s) in (17) (units of s), ≥ 1e-12."""
    gamma: NonNegative = 0.15
    """γ of (26), the adaptation rate of ϱ̂ (1/s)."""
    gamma1: Positive = 0.8
    """Γ1 = gamma1·I of (15) and (20), the weight adaptation rate."""
    sigma: NonNegative = 0.01
    """σ of (20), the σ-modification while the history stack is not full rank."""
    rbf_centres: Annotated[tuple[Finite, ...], Array] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    """The centres m_i of the r Gaussians, each the vector m_i·1 in R⁵."""
    rbf_variance: Positive = 1.0
    """The Gaussians' variance."""
    history_capacity: int = 10
    """p̄, the history stack's capacity (points, ≥ r)."""
    history_novelty: NonNegative = 0.02
    """How far a new regressor must be from the last recorded one to be considered (Chowdhary & Johnson)."""
    rank_tolerance: NonNegative = 1e-6
    """Singular values below it count as zero for rank Z < r in (20)."""
    initial_rho: NonNegative = 0.0
    """ϱ̂(0)."""
    kanayama_kx: Positive = 1.0
    """Kanayama's k_x (1/s)."""
    kanayama_ky: Positive = 4.0
    """Kanayama's k_y (1/m²)."""
    kanayama_ktheta: Positive = 4.0
    """Kanayama's k_θ (1/m)."""

    @model_validator(mode="after")
    def _enough_history(self) -> ControllerConfig:
        if not self.rbf_centres:
            raise FieldError("rbf_centres", "expected at least one centre, got []")
        if self.history_capacity < len(self.rbf_centres):
            raise FieldError("history_capacity", f"expected ≥ r = {len(self.rbf_centres)}, "
                                                 f"got {self.history_capacity!r}")
        return self

    @property
    def n_neurons(self) -> int:
        """r, the number of Gaussian basis functions."""
        return len(self.rbf_centres)


class ControllerState(NamedTuple):
    """Adaptive state: Ŵ (r × 2), ϱ̂, the history stack and the held sampled data."""

    weights: np.ndarray
    rho: float
    stack: HistoryStack
    held_psi: np.ndarray | None = None
    held_s: np.ndarray | None = None
    held_t: float | None = None

    @property
    def weight_norm(self) -> float:
        """‖Ŵ‖ (Frobenius), computed as np.linalg.norm does (√ of the flattened dot product)."""
        flat = self.weights.ravel(order="K")
        return math.sqrt(flat.dot(flat))


class ControlLaw(Protocol):
    """A control law driven by received samples."""

    def initial_state(self) -> ControllerState: ...

    def update(self, state: ControllerState, sample: SensorSample) -> tuple[ControllerState, np.ndarray]: ...


@dataclass(frozen=True)
class NeuroAdaptiveSMC:
    """(17): u = −B⁻¹(ĕ)(A(ĕ) + Ŵᵀ(t_k) Ψ(z̆) + (ϱ̂(t_k) + K) tanh(s̆/ε)).

    With ``concurrent`` the weights follow (20) with the SVD-maximising history stack;
    without, (15). ϱ̂ follows (26) with the dead zone ‖s‖ ≤ α in both.
    """

    params: ControllerConfig
    surface: SurfaceConfig
    alpha: float
    concurrent: bool = True

    @cached_property
    def rbf(self) -> RBFNetwork:
        """Built once: ``update`` runs at every event."""
        return RBFNetwork(self.params.rbf_centres, self.params.rbf_variance)

    @cached_property
    def _gains(self) -> tuple[float, float, int, float, float, float, float]:
        """(σ, rank tolerance, r, Γ1, γ, ε, K), read once: a field of a validated model costs more to read
        than a float, and ``update`` reads each at every event."""
        p = self.params
        return p.sigma, p.rank_tolerance, p.n_neurons, p.gamma1, p.gamma, p.epsilon, p.K

    def initial_state(self) -> ControllerState:
        r = self.params.n_neurons
        return ControllerState(np.zeros((r, 2)), self.params.initial_rho,
                               HistoryStack.empty(r, self.params.history_capacity,
                                                  self.params.history_novelty))

    def update(self, state: ControllerState, sample: SensorSample) -> tuple[ControllerState, np.ndarray]:
        try:
            return self._update(state, sample)
        except np.linalg.LinAlgError as exc:
            # Non-finite or enormous data: the loop has left any region where (17) means anything.
            raise DivergenceError(f"the control law failed at t = {sample.t:.2f} s ({exc}): expected a "
                                  f"bounded error, got e = {tuple(sample.e)}; the closed loop has diverged") from exc

    def _update(self, state: ControllerState, sample: SensorSample) -> tuple[ControllerState, np.ndarray]:
        # Python floats wherever the operations are elementwise: on data of two to five
        # elements numpy's per-call overhead, not arithmetic, is the cost. The result is the
        # same to the bit as with the public functions of controller.sliding, .rbfnn and .adaptive.
        sigma, rank_tolerance, r, gamma1, gamma, epsilon, K = self._gains
        e = (float(sample.e[0]), float(sample.e[1]), float(sample.e[2]))
        v_r, omega_r = float(sample.v_r), float(sample.omega_r)
        record = self.concurrent and sample.rate_valid
        s, A, B, s_dot = sliding_at(e, v_r, omega_r, float(sample.v_r_dot), self.surface,
                                    tuple(map(float, sample.e_dot)) if record else None)
        psi = self.rbf.features((*e, v_r, omega_r))  # z of (12), as network_input builds it
        weights, rho, stack = state.weights, state.rho, state.stack
        if state.held_t is not None:
            elapsed = sample.t - state.held_t
            if self.concurrent:
                sigma_mod = sigma if stack.rank(rank_tolerance) < r else 0.0
                flow = stack.concurrent_flow(gamma1, sigma_mod)
                weights = flow.step(weights, state.held_psi, state.held_s, elapsed)
            else:
                weights = gradient_step(weights, state.held_psi, state.held_s, gamma1, elapsed)
            rho = robust_gain_step(rho, state.held_s, gamma, self.alpha, elapsed)
        B_flat, B = B, np.array(B).reshape(2, 2)
        # ndarray.dot rather than @ for matrix times vector: the same dgemv call, with less overhead.
        if record:
            Bu = B.dot(np.asarray(sample.u_applied, dtype=float)).tolist()
            stack = stack.record(psi, np.array([s_dot[0] - A[0] - Bu[0], s_dot[1] - A[1] - Bu[1]]))
        s = np.array(s)
        # (17), with A + Ŵᵀψ + (ϱ̂ + K) tanh(s/ε) summed elementwise in that order.
        Wpsi, tanh = weights.T.dot(psi).tolist(), np.tanh(s / epsilon).tolist()
        gain = rho + K
        rhs = np.array([A[0] + Wpsi[0] + gain * tanh[0], A[1] + Wpsi[1] + gain * tanh[1]])
        det = B_flat[0] * B_flat[3] - B_flat[1] * B_flat[2]
        if _lapack_solve is not None and abs(det) > _WELL_POSED_DET and math.isfinite(det):
            u = -_lapack_solve(B, rhs, signature="dd->d")
        else:
            u = -np.linalg.solve(B, rhs)
        return ControllerState(weights, rho, stack, psi, s, sample.t), u


@dataclass(frozen=True)
class KanayamaController:
    """Kanayama et al. (1990): v = v_r cos θ_e + k_x x_e, ω = ω_r + v_r(k_y y_e + k_θ sin θ_e)."""

    kx: float = 1.0
    ky: float = 4.0
    ktheta: float = 4.0

    def initial_state(self) -> ControllerState:
        return ControllerState(np.zeros((0, 2)), 0.0, HistoryStack.empty(0, 0))

    def update(self, state: ControllerState, sample: SensorSample) -> tuple[ControllerState, np.ndarray]:
        x, y, th = sample.e
        u = np.array([sample.v_r * np.cos(th) + self.kx * x,
                      sample.omega_r + sample.v_r * (self.ky * y + self.ktheta * np.sin(th))])
        return state._replace(held_t=sample.t), u
