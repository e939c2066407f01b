"""Perturbed differential-drive kinematics (3) and their fixed-step integration.

q̇ = J(θ)(u + ψ_m) + ψ_u with J(θ) = [[cos θ, 0], [sin θ, 0], [0, 1]],
ψ_m = [δv, δω] and ψ_u = [μ sin θ, −μ cos θ, 0].

The right-hand side is evaluated on floats (a 3-vector in numpy costs more than the
arithmetic); :func:`perturbed_kinematics` is the ``f(t, x, u, params) -> ndarray`` form.
RK4 runs some 40 000 stages per simulated run, so the right-hand side is split into its
part in t, evaluated once per distinct stage time, and its part in q (see :class:`_SplitRhs`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from math import cos, sin, sqrt

import numpy as np

from ncs.plant.disturbances import Disturbances, Tones
from ncs.plant.posture import wrap_angle
from ncs.plant.reference import ReferenceTrajectory

State = tuple[float, float, float]

#: What q̇ needs at one instant besides the posture: v + δv, ω + δω, g·m(t) and q_r(t).
StageTerms = tuple[float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class _SplitRhs:
    """q̇ of (3) split into a part in (t, u) and a part in q: ``rates(at(t, v, ω), x, y, θ)``.

    The split lets RK4 evaluate the multisines and q_r once per distinct stage time
    rather than once per stage (k2 and k3 share t + h/2; k4 and the next step's k1 usually
    share t + h). Every float is computed by the same operations, in the same order, as
    :meth:`Disturbances.matched`, :meth:`Disturbances.skid`, :func:`~plant.disturbances.skid_bound` and
    :func:`~plant.posture.posture_error` would, so the trajectory is bit for bit that of
    the unsplit (3): v + δv = v + (κ_v v + dv(t)), μ = (g·m(t))·bound (the left-most
    product, as ``skid`` evaluates it), and cos θ, sin θ serve both (3) and (5), which
    take them of the same θ. The constants sit in slots, one look-up away instead of the
    three of ``params.disturbances.dv.bias``.
    """

    posture: Callable[[float], State]
    dv_bias: float
    dv_tones: Tones
    dw_bias: float
    dw_tones: Tones
    m_bias: float
    m_tones: Tones
    dv_scale: float
    dw_scale: float
    gain: float
    chi: float
    skids: bool

    @classmethod
    def of(cls, reference: ReferenceTrajectory, dist: Disturbances) -> _SplitRhs:
        return cls(reference.posture, dist.dv.bias, dist.dv.tones, dist.dw.bias, dist.dw.tones,
                   dist.skid_shape.bias, dist.skid_shape.tones, dist.dv_scale, dist.dw_scale,
                   dist.skid_gain, dist.chi, dist.skid_gain != 0.0)

    def at(self, t: float, v: float, w: float) -> StageTerms:
        """(v + δv, ω + δω, g·m(t), x_r, y_r, θ_r) at ``t``; the last four are zero without skid."""
        dv = self.dv_bias
        for a, angular, p in self.dv_tones:
            dv += a * sin(angular * t + p)
        dw = self.dw_bias
        for a, angular, p in self.dw_tones:
            dw += a * sin(angular * t + p)
        if not self.skids:
            return v + (self.dv_scale * v + dv), w + (self.dw_scale * w + dw), 0.0, 0.0, 0.0, 0.0
        m = self.m_bias
        for a, angular, p in self.m_tones:
            m += a * sin(angular * t + p)
        x_r, y_r, theta_r = self.posture(t)
        return (v + (self.dv_scale * v + dv), w + (self.dw_scale * w + dw), self.gain * m,
                x_r, y_r, theta_r)

    def rates(self, terms: StageTerms, x: float, y: float, theta: float) -> State:
        """q̇ at the posture (x, y, θ), given :meth:`at` of its instant."""
        v_total, w_total, skid_scale, x_r, y_r, theta_r = terms
        c, s = cos(theta), sin(theta)
        mu = 0.0
        if self.skids:
            dx, dy = x_r - x, y_r - y
            x_e, y_e = c * dx + s * dy, -s * dx + c * dy
            theta_e = wrap_angle(theta_r - theta)
            mu = skid_scale * ((sin(theta_e) ** 2 + 0.1 * abs(x_e * y_e)) * sqrt(x_e * x_e + self.chi))
        # ``+ mu * s`` stays when μ = 0: it decides the sign of a zero component.
        return v_total * c + mu * s, v_total * s - mu * c, w_total


@dataclass(frozen=True)
class PlantParams:
    """What the right-hand side needs: the reference (for μ(e)) and the perturbations."""

    reference: ReferenceTrajectory
    disturbances: Disturbances
    #: The two, unpacked for the integrator (derived, so neither compared nor shown).
    _rhs: _SplitRhs = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rhs", _SplitRhs.of(self.reference, self.disturbances))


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
    rhs = params._rhs
    return np.array(rhs.rates(rhs.at(t, float(u[0]), float(u[1])), float(x[0]), float(x[1]), float(x[2])))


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
    # RK4 reads 0.5·h·k and h/6·(…): hoisting these left-most products is exact.
    half, sixth = 0.5 * h, h / 6.0
    at, rates = params._rhs.at, params._rhs.rates
    x, y, th = q
    v, w = u
    end_t, end = math.nan, None
    for i in range(n):
        t = t0 + i * h
        # t0 + i·h often equals the previous step's t + h, and then so do their terms
        # (neither time can be −0.0, as h > 0, so == means bit for bit here).
        start = end if end is not None and t == end_t else at(t, v, w)
        mid = at(t + half, v, w)
        end_t = t + h
        end = at(end_t, v, w)
        k1x, k1y, k1t = rates(start, x, y, th)
        k2x, k2y, k2t = rates(mid, x + half * k1x, y + half * k1y, th + half * k1t)
        k3x, k3y, k3t = rates(mid, x + half * k2x, y + half * k2y, th + half * k2t)
        k4x, k4y, k4t = rates(end, x + h * k3x, y + h * k3y, th + h * k3t)
        x += sixth * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        y += sixth * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        th += sixth * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
    return x, y, th


def saturate(u: tuple[float, float], v_limit: float | None, w_limit: float | None) -> tuple[float, float]:
    """Clip the input to the actuator limits |v| ≤ v_limit, |ω| ≤ w_limit (None: no limit)."""
    v, w = u
    if v_limit is not None:
        v = min(max(v, -v_limit), v_limit)
    if w_limit is not None:
        w = min(max(w, -w_limit), w_limit)
    return v, w
