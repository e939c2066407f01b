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

import numpy as np

from scenario.config import SurfaceConfig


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
    x, y, th = float(e[0]), float(e[1]), float(e[2])
    k1, k2, c = surface.k1, surface.k2, surface.c
    R2 = c + x * x + y * y
    R = np.sqrt(R2)
    R3 = R2 * R
    cos_t, sin_t = np.cos(th), np.sin(th)
    A = np.array([
        k1 * v_r * cos_t,
        (R2 * y * v_r_dot + (c + x * x) * v_r * v_r * sin_t - v_r * v_r * x * y * cos_t) / R3 + k2 * omega_r,
    ])
    B = np.array([[-k1, k1 * y], [v_r * x * y / R3, -v_r * x / R - k2]])
    return A, B


def sliding_rate(e: np.ndarray, e_dot: np.ndarray, v_r: float, v_r_dot: float,
                 surface: SurfaceConfig) -> np.ndarray:
    """ṡ = (∂s/∂e) ė + (∂s/∂v_r) v̇_r, shape (2,), from an estimate ė, shape (3,)."""
    x, y = float(e[0]), float(e[1])
    c = surface.c
    R2 = c + x * x + y * y
    R = np.sqrt(R2)
    R3 = R2 * R
    ds2 = (-v_r * x * y / R3) * e_dot[0] + (v_r * (c + x * x) / R3) * e_dot[1] + surface.k2 * e_dot[2]
    return np.array([surface.k1 * e_dot[0], ds2 + (y / R) * v_r_dot])


def error_dynamics(e: np.ndarray, u: np.ndarray, v_r: float, omega_r: float,
                   matched: np.ndarray | None = None, mu: float = 0.0) -> np.ndarray:
    """ė of (6): F(e) + G(e)(u + φ) + ξ, shape (3,); φ = ``matched``, ξ = [0, μ, 0]."""
    x, y, th = float(e[0]), float(e[1]), float(e[2])
    v, w = float(u[0]), float(u[1])
    if matched is not None:
        v, w = v + float(matched[0]), w + float(matched[1])
    return np.array([v_r * np.cos(th) - v + y * w, v_r * np.sin(th) - x * w + mu, omega_r - w])
