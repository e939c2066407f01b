"""Sensor-side estimates of ė for concurrent learning.

Concurrent learning needs Φ(z_i) = ṡ_i − A(e_i) − B(e_i)u_i at recorded points. The
controller only sees events, far apart, so differentiating there would be coarse.
The plant side samples e every dt and runs the estimator below on each component (θ_e
unwrapped), and the measurement carries ė̂. The controller maps it to ṡ through the
Jacobian of (8) (:func:`controller.sliding.sliding_rate`).

Two estimators:

- :class:`LevantDifferentiator`: Levant's first-order robust exact differentiator
  (Levant 1998), z0' = −1.5 L^½ |z0 − f|^½ sgn(z0 − f) + z1, z1' = −1.1 L sgn(z0 − f),
  integrated by explicit Euler at dt. Exact for |f̈| ≤ L after a finite transient.
- :class:`BackwardDifference`: (e_k − e_{k−1})/dt, the mean rate over the last sample,
  during which the applied u was constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from ncs.plant.plantconfig import PlantConfig
from ncs.plant.posture import wrap_angle

Vector3 = tuple[float, float, float]


class DifferentiatorState(NamedTuple):
    """Estimator memory: last unwrapped signal, its estimate z0 and the rate z1."""

    last: Vector3
    z0: Vector3
    z1: Vector3
    started: bool


def unwrap_error(e: Vector3, previous: Vector3) -> Vector3:
    """e with θ_e unwrapped to lie within π of ``previous``'s angle."""
    return e[0], e[1], previous[2] + wrap_angle(e[2] - previous[2])


class DerivativeEstimator(Protocol):
    """``update(state, e, dt) -> (state, ė̂)``; the first call returns ė̂ = 0."""

    def update(self, state: DifferentiatorState | None, e: Vector3, dt: float
               ) -> tuple[DifferentiatorState, Vector3]: ...


@dataclass(frozen=True)
class LevantDifferentiator:
    """Levant's robust exact differentiator with Lipschitz constant ``lipschitz`` of ė."""

    lipschitz: float = 2.0

    def update(self, state: DifferentiatorState | None, e: Vector3, dt: float
               ) -> tuple[DifferentiatorState, Vector3]:
        if state is None:
            zero = (0.0, 0.0, 0.0)
            return DifferentiatorState(e, e, zero, True), zero
        f = unwrap_error(e, state.last)
        L = self.lipschitz
        # −1.5·√L·√|gap|·sgn and −1.1·L·sgn evaluate left to right: the constant heads are exact.
        gain0, gain1 = -1.5 * math.sqrt(L), -1.1 * L
        (z0x, z0y, z0t), (z1x, z1y, z1t) = state.z0, state.z1
        z0x, z1x = _levant_step(z0x, z1x, f[0], dt, gain0, gain1)
        z0y, z1y = _levant_step(z0y, z1y, f[1], dt, gain0, gain1)
        z0t, z1t = _levant_step(z0t, z1t, f[2], dt, gain0, gain1)
        rate = (z1x, z1y, z1t)
        return DifferentiatorState(f, (z0x, z0y, z0t), rate, True), rate


def _levant_step(z0: float, z1: float, f: float, dt: float, gain0: float, gain1: float
                 ) -> tuple[float, float]:
    """One explicit-Euler step of the differentiator on one component."""
    gap = z0 - f
    sign = (gap > 0) - (gap < 0)
    return z0 + dt * (gain0 * math.sqrt(abs(gap)) * sign + z1), z1 + dt * (gain1 * sign)


@dataclass(frozen=True)
class BackwardDifference:
    """ė̂_k = (e_k − e_{k−1})/dt."""

    def update(self, state: DifferentiatorState | None, e: Vector3, dt: float
               ) -> tuple[DifferentiatorState, Vector3]:
        zero = (0.0, 0.0, 0.0)
        if state is None:
            return DifferentiatorState(e, e, zero, True), zero
        f = unwrap_error(e, state.last)
        last_x, last_y, last_theta = state.last
        rate = ((f[0] - last_x) / dt, (f[1] - last_y) / dt, (f[2] - last_theta) / dt)
        return DifferentiatorState(f, f, rate, True), rate


def make_estimator(config: PlantConfig) -> DerivativeEstimator:
    """Build the estimator that ``config.derivative_estimator`` names."""
    if config.derivative_estimator == "levant":
        return LevantDifferentiator(config.levant_lipschitz)
    return BackwardDifference()
