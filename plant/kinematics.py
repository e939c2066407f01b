"""Perturbed differential-drive kinematics (3) and their fixed-step integration.

q̇ = J(θ)(u + ψ_m) + ψ_u with J(θ) = [[cos θ, 0], [sin θ, 0], [0, 1]],
ψ_m = [δv, δω] and ψ_u = [μ sin θ, −μ cos θ, 0].

The right-hand side is evaluated on floats (a 3-vector in numpy costs more than the
arithmetic); :func:`perturbed_kinematics` is the ``f(t, x, u, params) -> ndarray`` form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.disturbances import Disturbances
from plant.error import posture_error
from plant.reference import ReferenceTrajectory

State = tuple[float, float, float]


@dataclass(frozen=True)
class PlantParams:
    """What the right-hand side needs: the reference (for μ(e)) and the perturbations."""

    reference: ReferenceTrajectory
    disturbances: Disturbances


def _rates(t: float, x: float, y: float, theta: float, v: float, w: float,
           params: PlantParams) -> State:
    dist = params.disturbances
    dv, dw = dist.matched(t, v, w)
    c, s = math.cos(theta), math.sin(theta)
    mu = 0.0
    if dist.skid_gain != 0.0:
        ref = params.reference.evaluate(t)
        x_e, y_e, theta_e = posture_error(x, y, theta, ref.x, ref.y, ref.theta)
        mu = dist.skid(t, x_e, y_e, theta_e)
    v_total = v + dv
    return v_total * c + mu * s, v_total * s - mu * c, w + dw


def perturbed_kinematics(t: float, x: np.ndarray, u: np.ndarray, params: PlantParams) -> np.ndarray:
    """q̇ of (3).

    Parameters
    ----------
    t : float
        Time in s.
    x : ndarray, shape (3,)
        Posture q = [x, y, θ].
    u : ndarray, shape (2,)
        Input [v, ω] in m/s and rad/s.
    params : PlantParams

    Returns
    -------
    ndarray, shape (3,)
    """
    return np.array(_rates(t, float(x[0]), float(x[1]), float(x[2]), float(u[0]), float(u[1]), params))


def integrate_zoh(q: State, u: tuple[float, float], t0: float, t1: float, params: PlantParams,
                  step: float) -> State:
    """Integrate (3) from ``t0`` to ``t1`` with u held, by fixed-step RK4.

    The interval is split into ceil((t1 − t0)/step) equal steps (at least one), so a
    whole sample uses exactly ``dt/step`` steps and a partial one keeps the step no
    larger than ``step``.
    """
    span = t1 - t0
    if span <= 0.0:
        return q
    n = max(1, math.ceil(span / step - 1e-9))
    h = span / n
    x, y, th = q
    v, w = u
    for i in range(n):
        t = t0 + i * h
        k1 = _rates(t, x, y, th, v, w, params)
        k2 = _rates(t + 0.5 * h, x + 0.5 * h * k1[0], y + 0.5 * h * k1[1], th + 0.5 * h * k1[2], v, w, params)
        k3 = _rates(t + 0.5 * h, x + 0.5 * h * k2[0], y + 0.5 * h * k2[1], th + 0.5 * h * k2[2], v, w, params)
        k4 = _rates(t + h, x + h * k3[0], y + h * k3[1], th + h * k3[2], v, w, params)
        x += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        th += h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    return x, y, th


def saturate(u: tuple[float, float], v_limit: float | None, w_limit: float | None) -> tuple[float, float]:
    """Clip the input to the actuator limits |v| ≤ v_limit, |ω| ≤ w_limit (None: no limit)."""
    v, w = u
    if v_limit is not None:
        v = min(max(v, -v_limit), v_limit)
    if w_limit is not None:
        w = min(max(w, -w_limit), w_limit)
    return v, w
