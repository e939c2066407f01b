"""Control laws: the event-triggered neuro-adaptive SMC (17) and Kanayama's baseline.

A law is a pure object with ``initial_state()`` and ``update(state, sample) -> (state, u)``,
called once per received sample. Between samples it holds u (zero-order hold on the
plant side) and its sampled data.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple, Protocol

import numpy as np

from controller.adaptive import concurrent_learning_step, gradient_step, robust_gain_step
from controller.history import HistoryStack
from controller.rbfnn import RBFNetwork, network_input
from controller.sliding import sliding_rate, sliding_terms, sliding_variable
from scenario.config import ControllerConfig, ScenarioConfig, SurfaceConfig
from scenario.errors import ConfigError
from scenario.signals import SensorSample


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
        """‖Ŵ‖ (Frobenius)."""
        return float(np.linalg.norm(self.weights))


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
    def network(self) -> RBFNetwork:
        """Built once: ``update`` runs at every event."""
        return RBFNetwork(self.params.rbf_centres, self.params.rbf_variance)

    def initial_state(self) -> ControllerState:
        r = self.params.n_neurons
        return ControllerState(np.zeros((r, 2)), self.params.initial_rho,
                               HistoryStack.empty(r, self.params.history_capacity,
                                                  self.params.history_novelty))

    def update(self, state: ControllerState, sample: SensorSample) -> tuple[ControllerState, np.ndarray]:
        p = self.params
        e = np.asarray(sample.e, dtype=float)
        s = sliding_variable(e, sample.v_r, self.surface)
        psi = self.network.features(network_input(e, sample.v_r, sample.omega_r))
        weights, rho, stack = state.weights, state.rho, state.stack
        if state.held_t is not None:
            elapsed = sample.t - state.held_t
            if self.concurrent:
                sigma_mod = p.sigma if stack.rank(p.rank_tolerance) < p.n_neurons else 0.0
                weights = concurrent_learning_step(weights, state.held_psi, state.held_s,
                                                   stack.regressors, stack.targets, p.gamma1,
                                                   sigma_mod, elapsed,
                                                   stack.shifted_gram_eigh(p.gamma1, sigma_mod))
            else:
                weights = gradient_step(weights, state.held_psi, state.held_s, p.gamma1, elapsed)
            rho = robust_gain_step(rho, state.held_s, p.gamma, self.alpha, elapsed)
        A, B = sliding_terms(e, sample.v_r, sample.omega_r, sample.v_r_dot, self.surface)
        if self.concurrent and sample.rate_valid:
            s_dot = sliding_rate(e, np.asarray(sample.e_dot), sample.v_r, sample.v_r_dot, self.surface)
            target = s_dot - A - B @ np.asarray(sample.u_applied, dtype=float)
            stack = stack.record(psi, target)
        u = -np.linalg.solve(B, A + weights.T @ psi + (rho + p.K) * np.tanh(s / p.epsilon))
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


def make_law(config: ScenarioConfig) -> ControlLaw:
    """Build the control law that ``config.controller.law`` names."""
    p = config.controller
    if p.law in ("cl_smc", "smc"):
        return NeuroAdaptiveSMC(p, config.surface, config.trigger.alpha, concurrent=p.law == "cl_smc")
    if p.law == "kanayama":
        return KanayamaController(p.kanayama_kx, p.kanayama_ky, p.kanayama_ktheta)
    raise ConfigError(f"controller.law: expected cl_smc, smc or kanayama, got {p.law!r}")
