"""Sliding variable (8), the terms A(e), B(e) of (9) and the error dynamics (6)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ncs.config.scenario import SurfaceConfig
from ncs.controller.sliding import error_dynamics, sliding_rate, sliding_terms, sliding_variable
from ncs.plant.reference import Ellipse

PAPER = SurfaceConfig()
ELLIPSE = Ellipse()
H = 1e-6

surfaces = st.builds(
    SurfaceConfig, k1=st.floats(0.2, 3.0), k2=st.floats(0.2, 3.0), c=st.floats(0.02, 1.0)
)
errors = st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
inputs = st.tuples(st.floats(-2.0, 2.0), st.floats(-3.0, 3.0))
times = st.floats(0.0, 50.0)


def _rk4_error_step(e: np.ndarray, u: np.ndarray, t: float, h: float) -> np.ndarray:
    """Advance the unperturbed error dynamics (6) by h (possibly negative) along the ellipse."""

    def f(tau, x):
        ref = ELLIPSE.evaluate(tau)
        return error_dynamics(x, u, ref.v, ref.omega)

    k1 = f(t, e)
    k2 = f(t + h / 2, e + h / 2 * k1)
    k3 = f(t + h / 2, e + h / 2 * k2)
    k4 = f(t + h, e + h * k3)
    return e + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_sliding_variable_formula():
    e = np.array([0.3, -0.4, 0.5])
    R = math.sqrt(0.1 + 0.09 + 0.16)
    np.testing.assert_allclose(
        sliding_variable(e, 0.4, PAPER), [0.3, 0.5 - 0.4 * 0.4 / R], rtol=1e-14, atol=1e-15
    )
    custom = SurfaceConfig(k1=2.0, k2=3.0, c=0.5)
    R = math.sqrt(0.5 + 0.25)
    np.testing.assert_allclose(
        sliding_variable(e, 0.4, custom), [0.6, 1.5 - 0.16 / R], rtol=1e-14, atol=1e-15
    )


def test_sliding_variable_broadcasts():
    rng = np.random.default_rng(1)
    e = rng.uniform(-1, 1, size=(7, 3))
    v_r = rng.uniform(0.1, 0.4, size=7)
    batch = sliding_variable(e, v_r, PAPER)
    assert batch.shape == (7, 2)
    rows = np.array([sliding_variable(e[i], v_r[i], PAPER) for i in range(7)])
    np.testing.assert_allclose(batch, rows, rtol=1e-15, atol=0)


def test_error_dynamics_formula():
    e, u = np.array([0.2, -0.3, 0.4]), np.array([0.5, 0.7])
    expected = [0.4 * math.cos(0.4) - 0.5 - 0.3 * 0.7, 0.4 * math.sin(0.4) - 0.2 * 0.7, 0.8 - 0.7]
    np.testing.assert_allclose(error_dynamics(e, u, 0.4, 0.8), expected, rtol=1e-14, atol=1e-15)
    # matched perturbation adds to u; μ enters ẏ_e only
    disturbed = error_dynamics(e, u, 0.4, 0.8, matched=np.array([0.1, -0.2]), mu=0.05)
    shifted = error_dynamics(e, u + np.array([0.1, -0.2]), 0.4, 0.8)
    np.testing.assert_allclose(
        disturbed, shifted + np.array([0.0, 0.05, 0.0]), rtol=1e-14, atol=1e-15
    )


@settings(max_examples=200, deadline=None)
@given(e=errors, u=inputs, t=times, surface=surfaces)
def test_a_plus_bu_is_the_derivative_of_s_along_6(e, u, t, surface):
    """A(e) + B(e)u = d/dt s(e(t), v_r(t)), e advanced by (6), v_r by v̇_r."""
    e, u = np.array(e), np.array(u)
    ref = ELLIPSE.evaluate(t)
    e_dot = error_dynamics(e, u, ref.v, ref.omega)
    s_plus = sliding_variable(e + H * e_dot, ref.v + H * ref.v_dot, surface)
    s_minus = sliding_variable(e - H * e_dot, ref.v - H * ref.v_dot, surface)
    fd = (s_plus - s_minus) / (2 * H)
    A, B = sliding_terms(e, ref.v, ref.omega, ref.v_dot, surface)
    assert A.shape == (2,) and B.shape == (2, 2)
    np.testing.assert_allclose(A + B @ u, fd, rtol=0, atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(e=errors, u=inputs, t=st.floats(0.01, 50.0))
def test_a_plus_bu_along_the_integrated_ellipse_trajectory(e, u, t):
    """Same check with e(t ± h) integrated through (6) and v_r(t ± h) from the reference."""
    e, u = np.array(e), np.array(u)
    h = 1e-5
    ahead, behind = ELLIPSE.evaluate(t + h), ELLIPSE.evaluate(t - h)
    s_plus = sliding_variable(_rk4_error_step(e, u, t, h), ahead.v, PAPER)
    s_minus = sliding_variable(_rk4_error_step(e, u, t, -h), behind.v, PAPER)
    ref = ELLIPSE.evaluate(t)
    A, B = sliding_terms(e, ref.v, ref.omega, ref.v_dot, PAPER)
    np.testing.assert_allclose(A + B @ u, (s_plus - s_minus) / (2 * h), rtol=0, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(
    e=errors,
    e_dot=st.tuples(*[st.floats(-3.0, 3.0)] * 3),
    v_r=st.floats(0.0, 1.0),
    v_r_dot=st.floats(-1.0, 1.0),
    surface=surfaces,
)
def test_sliding_rate_is_the_chain_rule(e, e_dot, v_r, v_r_dot, surface):
    e, e_dot = np.array(e), np.array(e_dot)
    fd = (
        sliding_variable(e + H * e_dot, v_r + H * v_r_dot, surface)
        - sliding_variable(e - H * e_dot, v_r - H * v_r_dot, surface)
    ) / (2 * H)
    np.testing.assert_allclose(sliding_rate(e, e_dot, v_r, v_r_dot, surface), fd, rtol=0, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(e=errors, u=inputs, t=times, surface=surfaces)
def test_sliding_rate_of_6_equals_a_plus_bu(e, u, t, surface):
    e, u = np.array(e), np.array(u)
    ref = ELLIPSE.evaluate(t)
    A, B = sliding_terms(e, ref.v, ref.omega, ref.v_dot, surface)
    rate = sliding_rate(e, error_dynamics(e, u, ref.v, ref.omega), ref.v, ref.v_dot, surface)
    np.testing.assert_allclose(rate, A + B @ u, rtol=0, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    e=errors,
    u=inputs,
    t=times,
    phi=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
    mu=st.floats(-0.5, 0.5),
)
def test_perturbation_enters_s_dot_as_b_phi_plus_ds2_dy_mu(e, u, t, phi, mu):
    """ṡ = A + B(u + φ) + [0, ∂s2/∂y_e μ] with ∂s2/∂y_e = v_r (c + x_e²)/R³."""
    e, u, phi = np.array(e), np.array(u), np.array(phi)
    ref = ELLIPSE.evaluate(t)
    A, B = sliding_terms(e, ref.v, ref.omega, ref.v_dot, PAPER)
    e_dot = error_dynamics(e, u, ref.v, ref.omega, matched=phi, mu=mu)
    rate = sliding_rate(e, e_dot, ref.v, ref.v_dot, PAPER)
    R2 = PAPER.c + e[0] ** 2 + e[1] ** 2
    expected = A + B @ (u + phi) + np.array([0.0, ref.v * (PAPER.c + e[0] ** 2) / R2**1.5 * mu])
    np.testing.assert_allclose(rate, expected, rtol=0, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(e=errors, v_r=st.floats(-0.9, 0.9), omega_r=st.floats(-1, 1), surface=surfaces)
def test_det_b_formula_and_invertibility(e, v_r, omega_r, surface):
    e = np.array(e)
    _, B = sliding_terms(e, v_r, omega_r, 0.0, surface)
    x, y = e[0], e[1]
    R2 = surface.c + x * x + y * y
    det = surface.k1 * (surface.k2 + v_r * x * (surface.c + x * x) / R2**1.5)
    np.testing.assert_allclose(np.linalg.det(B), det, rtol=1e-9, atol=1e-12)
    if surface.k2 > abs(v_r):
        # |v_r x (c + x²)/R³| < |v_r|, so det B ≥ k1 (k2 − |v_r|) > 0
        assert det >= surface.k1 * (surface.k2 - abs(v_r)) * (1 - 1e-12)


def test_sliding_terms_hand_values():
    e = np.array([0.3, -0.4, 0.5])
    v_r, omega_r, v_r_dot = 0.4, 0.8, 0.1
    c = 0.1
    R2 = c + 0.09 + 0.16
    R = math.sqrt(R2)
    A, B = sliding_terms(e, v_r, omega_r, v_r_dot, PAPER)
    A2 = (
        R2 * -0.4 * 0.1 + (c + 0.09) * 0.16 * math.sin(0.5) - 0.16 * 0.3 * -0.4 * math.cos(0.5)
    ) / R**3 + 0.8
    np.testing.assert_allclose(A, [0.4 * math.cos(0.5), A2], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(
        B, [[-1.0, -0.4], [0.4 * 0.3 * -0.4 / R**3, -0.4 * 0.3 / R - 1.0]], rtol=1e-14, atol=1e-15
    )
