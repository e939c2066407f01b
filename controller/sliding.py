"""Sliding variable (8) and the terms A(e), B(e) of its dynamics (9).

With R = √(c + x_e² + y_e²):

    s  = [k1 x_e, k2 θ_e + v_r y_e / R]
    ṡ  = A(e) + B(e) u + Φ                      (9)
    A  = [k1 v_r cos θ_e,
          (R² y_e v̇_r + (c + x_e²) v_r² sin θ_e − v_r² x_e y_e cos θ_e)/R³ + k2 ω_r]
    B  = [[−k1, k1 y_e], [v_r x_e y_e / R³, −v_r x_e / R − k2]]

(the corrected forms of NOTES.md). Functions broadcast over leading axes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ncs.core.validation import ConfigModel, Positive


class SurfaceConfig(ConfigModel):
    """Sliding surface (8): s1 = k1 x_e, s2 = k2 θ_e + v_r y_e / √(c + x_e² + y_e²)."""

    section = "surface"

    k1: Positive = 1.0
    k2: Positive = 1.0
    c: Positive = 0.1


def sliding_variable(e: np.ndarray, v_r: np.ndarray | float, surface: SurfaceConfig) -> np.ndarray:
    """s of (8).

    Parameters
    ----------
    e : ndarray, shape (..., 3)
        Posture error [x_e, y_e, θ_e].
    v_r : float or ndarray, shape (...)
        Reference speed.

    Returns
    -------
    ndarray, shape (..., 2)
    """
    e = np.asarray(e, dtype=float)
    x, y, th = e[..., 0], e[..., 1], e[..., 2]
    R = np.sqrt(surface.c + x * x + y * y)
    return np.stack([surface.k1 * x, surface.k2 * th + v_r * y / R], axis=-1)


def sliding_terms(e: np.ndarray, v_r: float, omega_r: float, v_r_dot: float,
                  surface: SurfaceConfig) -> tuple[np.ndarray, np.ndarray]:
    """A(e), shape (2,), and B(e), shape (2, 2), of (9) at one error e, shape (3,)."""
    at = sliding_at((float(e[0]), float(e[1]), float(e[2])), v_r, omega_r, v_r_dot, surface)
    return np.array(at.A), np.array(at.B).reshape(2, 2)


def sliding_rate(e: np.ndarray, e_dot: np.ndarray, v_r: float, v_r_dot: float,
                 surface: SurfaceConfig) -> np.ndarray:
    """ṡ = (∂s/∂e) ė + (∂s/∂v_r) v̇_r, shape (2,), from an estimate ė, shape (3,)."""
    at = sliding_at((float(e[0]), float(e[1]), float(e[2])), v_r, 0.0, v_r_dot, surface, e_dot)
    return np.array(at.s_dot)


class SlidingSample(NamedTuple):
    """What (17) needs of the surface at one sample, as Python floats (see :func:`sliding_at`).

    Attributes
    ----------
    s, A : (float, float)
        s of (8) and A(e) of (9).
    B : (float, float, float, float)
        B(e) of (9) row by row (numpy builds a (2, 2) array faster from a flat tuple).
    s_dot : (float, float) or None
        ṡ, when an estimate ė was given.
    """

    s: tuple[float, float]
    A: tuple[float, float]
    B: tuple[float, float, float, float]
    s_dot: tuple[float, float] | None


def sliding_at(e: tuple[float, float, float], v_r: float, omega_r: float, v_r_dot: float,
               surface: SurfaceConfig, e_dot: Sequence[float] | None = None) -> SlidingSample:
    """s (8), A(e) and B(e) (9) and, given ``e_dot`` (ė, three floats), ṡ at one sample.

    ``e`` is the posture error as three floats. The computation is on Python floats with R
    computed once, rather than numpy on two-element arrays, whose per-call overhead would
    dominate: the control law calls this at every event. ``math.sqrt`` is correctly rounded
    like ``np.sqrt``; cos and sin stay numpy's, as math's need not agree with them to the
    last bit. :func:`sliding_variable` computes s with the same operations, so the two agree
    to the bit.
    """
    x, y, th = e
    k1, k2, c = surface.k1, surface.k2, surface.c
    R2 = c + x * x + y * y
    R = math.sqrt(R2)
    R3 = R2 * R
    cos_t, sin_t = float(np.cos(th)), float(np.sin(th))
    s = (k1 * x, k2 * th + v_r * y / R)
    A = (k1 * v_r * cos_t,
         (R2 * y * v_r_dot + (c + x * x) * v_r * v_r * sin_t - v_r * v_r * x * y * cos_t) / R3 + k2 * omega_r)
    B = (-k1, k1 * y, v_r * x * y / R3, -v_r * x / R - k2)
    if e_dot is None:
        return SlidingSample(s, A, B, None)
    ds2 = (-v_r * x * y / R3) * e_dot[0] + (v_r * (c + x * x) / R3) * e_dot[1] + k2 * e_dot[2]
    return SlidingSample(s, A, B, (k1 * e_dot[0], ds2 + (y / R) * v_r_dot))


def error_dynamics(e: np.ndarray, u: np.ndarray, v_r: float, omega_r: float,
                   matched: np.ndarray | None = None, mu: float = 0.0) -> np.ndarray:
    """ė of (6): F(e) + G(e)(u + φ) + ξ, shape (3,); φ = ``matched``, ξ = [0, μ, 0]."""
    x, y, th = float(e[0]), float(e[1]), float(e[2])
    v, w = float(u[0]), float(u[1])
    if matched is not None:
        v, w = v + float(matched[0]), w + float(matched[1])
    return np.array([v_r * np.cos(th) - v + y * w, v_r * np.sin(th) - x * w + mu, omega_r - w])
