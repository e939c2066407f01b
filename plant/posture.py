"""Posture error (5) between the robot and the reference, in the robot's frame."""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """Wrap an angle to (−π, π]."""
    wrapped = angle - TWO_PI * math.ceil((angle - math.pi) / TWO_PI)
    # Within an ulp of an odd multiple of π the rounded quotient can put ceil one turn off.
    if wrapped > math.pi:
        wrapped -= TWO_PI
    elif wrapped <= -math.pi:
        wrapped += TWO_PI
    return wrapped


def posture_error(x: float, y: float, theta: float, x_r: float, y_r: float,
                  theta_r: float) -> tuple[float, float, float]:
    """e = T(q)(q_r − q) of (5), with θ_e wrapped to (−π, π].

    Returns
    -------
    tuple of float
        (x_e, y_e, θ_e).
    """
    c, s = math.cos(theta), math.sin(theta)
    dx, dy = x_r - x, y_r - y
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(theta_r - theta)


def posture_from_error(error: tuple[float, float, float], x_r: float, y_r: float,
                       theta_r: float) -> np.ndarray:
    """Invert (5): the robot posture q, shape (3,), whose error to q_r is ``error``.

    θ = θ_r − θ_e and [x, y] = [x_r, y_r] − Rot(θ)[x_e, y_e] (NOTES.md, initial condition).
    """
    x_e, y_e, theta_e = error
    theta = theta_r - theta_e
    c, s = math.cos(theta), math.sin(theta)
    return np.array([x_r - (c * x_e - s * y_e), y_r - (s * x_e + c * y_e), theta])
