"""The robot with its sensor side, as a pure state machine.

One object serves the in-process simulation and the plant process alike:

- :meth:`RobotPlant.sample` at t_k computes e (5), ė̂ and λ, and asks the trigger;
- :meth:`RobotPlant.apply` makes a received command the held input from now on;
- :meth:`RobotPlant.advance` integrates (3) to a later instant with u held.

A command that arrives between two samples is applied by advancing to its instant,
applying it, then advancing to the next sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

from ncs.core.errors import DivergenceError
from ncs.core.grid import sample_time
from ncs.core.signals import SensorSample
from ncs.plant.differentiator import DerivativeEstimator, DifferentiatorState
from ncs.plant.kinematics import PlantParams, State, integrate_zoh, saturate
from ncs.plant.plantconfig import PlantConfig
from ncs.plant.posture import posture_error, posture_from_error
from ncs.plant.reference import ReferenceSample
from ncs.plant.triggers import ZERO_ERROR, Error, PeriodicTrigger, Trigger, decide, lambda_function


class PlantState(NamedTuple):
    """Everything the plant side remembers.

    ``k`` is the index of the next sample, ``t`` the current time, ``q`` the posture,
    ``u`` the held input, ``held`` the last transmitted error ĕ.
    """

    k: int
    t: float
    q: State
    u: tuple[float, float]
    held: Error
    estimator: DifferentiatorState | None


class SampleOutcome(NamedTuple):
    """The result of sampling at t_k."""

    sample: SensorSample
    transmit: bool
    lam: float
    reference: ReferenceSample


@dataclass(frozen=True)
class RobotPlant:
    """The perturbed robot, its reference and its sensor side for one scenario and seed.

    Parameters
    ----------
    dt
        The sample period, s.
    config
        Integration substeps, actuator limits and the initial error.
    lambda_gains
        (c1, c2, c3) of λ (18), which every sample reports whatever the trigger.
    params
        The reference and the realised disturbances.
    trigger, estimator
        The event generator and the sensor-side estimator of ė.

    :func:`config.build.make_plant` builds one from a scenario and a seed.
    """

    dt: float
    config: PlantConfig
    lambda_gains: tuple[float, float, float]
    params: PlantParams
    trigger: Trigger | PeriodicTrigger
    estimator: DerivativeEstimator

    def sample_time(self, k: int) -> float:
        """t_k on the grid the relay keeps too (:func:`~ncs.core.grid.sample_time`)."""
        return sample_time(k, self.dt)

    def initial_state(self) -> PlantState:
        ref = self.params.reference.evaluate(0.0)
        q0 = posture_from_error(self.config.initial_error, ref.x, ref.y, ref.theta)
        return PlantState(0, 0.0, (float(q0[0]), float(q0[1]), float(q0[2])), (0.0, 0.0),
                          ZERO_ERROR, None)

    def sample(self, state: PlantState) -> tuple[PlantState, SampleOutcome]:
        """Sample at the current instant t_k; returns the state with k advanced."""
        k, t, (x, y, th), u, held, memory = state
        ref = self.params.reference.evaluate(t)
        e = posture_error(x, y, th, ref.x, ref.y, ref.theta)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            raise DivergenceError(f"expected a finite posture at t = {t:.2f} s, got q = {(x, y, th)}: "
                                  "the closed loop has diverged")
        est_state, e_dot = self.estimator.update(memory, e, self.dt)
        c1, c2, c3 = self.lambda_gains
        lam = lambda_function(e, held, c1, c2, c3)
        transmit = decide(self.trigger, k, e, held)
        sample = SensorSample(k, t, e, e_dot, memory is not None, ref.v, ref.omega, ref.v_dot, u)
        new_state = PlantState(k + 1, t, state.q, u, e if transmit else held, est_state)
        return new_state, SampleOutcome(sample, transmit, lam, ref)

    @cached_property
    def _limits(self) -> tuple[float | None, float | None]:
        """The actuator limits, read once (``apply`` runs at every command)."""
        return self.config.v_limit, self.config.w_limit

    @cached_property
    def _step(self) -> float:
        """The RK4 step dt/substeps."""
        return self.dt / self.config.substeps

    def apply(self, state: PlantState, u: tuple[float, float]) -> PlantState:
        """Hold ``u`` (saturated to the actuator limits) from the current instant on."""
        v_limit, w_limit = self._limits
        u_held = saturate((float(u[0]), float(u[1])), v_limit, w_limit)
        # The constructor, not _replace: this runs at every sample.
        return PlantState(state.k, state.t, state.q, u_held, state.held, state.estimator)

    def advance(self, state: PlantState, t_end: float) -> PlantState:
        """Integrate (3) from ``state.t`` to ``t_end`` with the held input."""
        try:
            q = integrate_zoh(state.q, state.u, state.t, t_end, self.params, self._step)
        except (ValueError, OverflowError) as exc:  # a NaN or an infinity met an angle's wrap
            raise DivergenceError(f"expected a finite posture while integrating from t = {state.t:.2f} s, got "
                                  f"q = {state.q} under u = {state.u} ({exc}): the closed loop has diverged") from exc
        return PlantState(state.k, t_end, q, state.u, state.held, state.estimator)
