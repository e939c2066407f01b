"""Reference trajectories (plant.reference): the ellipse (32)-(33) and the other curves."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ncs.config.scenario import ReferenceConfig
from ncs.core.errors import ConfigError
from ncs.plant.reference import (
    Circle,
    Ellipse,
    FigureEight,
    StraightLine,
    make_reference,
)

PAPER_ELLIPSE = Ellipse(rate=0.5, l1=0.5, l2=0.8)


def _integrate_unicycle(reference, theta0: float, t_end: float, t_eval: np.ndarray) -> np.ndarray:
    """Integrate ẋ = v_r cos θ, ẏ = v_r sin θ, θ̇ = ω_r from the reference's own start."""
    start = reference.evaluate(0.0)

    def rhs(t, q):
        ref = reference.evaluate(t)
        return [ref.v * math.cos(q[2]), ref.v * math.sin(q[2]), ref.omega]

    sol = solve_ivp(
        rhs,
        (0.0, t_end),
        [start.x, start.y, theta0],
        method="DOP853",
        t_eval=t_eval,
        rtol=1e-11,
        atol=1e-12,
    )
    assert sol.success, sol.message
    return sol.y


def _notes_closed_forms(rate: float, l1: float, l2: float, t: float) -> tuple[float, float, float]:
    """v_r, ω_r and v̇_r of NOTES.md for the ellipse."""
    s, c = math.sin(rate * t), math.cos(rate * t)
    q = l1 * l1 * s * s + l2 * l2 * c * c
    return (
        rate * math.sqrt(q),
        rate * l1 * l2 / q,
        rate * rate * (l1 * l1 - l2 * l2) * s * c / math.sqrt(q),
    )


def test_ellipse_starts_heading_plus_y_at_l1_zero():
    ref = PAPER_ELLIPSE.evaluate(0.0)
    np.testing.assert_allclose(
        [ref.x, ref.y, ref.theta], [0.5, 0.0, math.pi / 2], rtol=0, atol=1e-15
    )


def test_integrating_the_ellipse_inputs_reproduces_the_ellipse():
    t_end = 2 * (2 * math.pi / PAPER_ELLIPSE.rate)  # two laps
    t = np.linspace(0.0, t_end, 401)
    y = _integrate_unicycle(PAPER_ELLIPSE, PAPER_ELLIPSE.evaluate(0.0).theta, t_end, t)
    np.testing.assert_allclose(y[0], 0.5 * np.cos(0.5 * t), rtol=0, atol=1e-8)
    np.testing.assert_allclose(y[1], 0.8 * np.sin(0.5 * t), rtol=0, atol=1e-8)
    # the integrated heading equals the reference heading (mod 2π)
    theta_r = np.array([PAPER_ELLIPSE.evaluate(ti).theta for ti in t])
    np.testing.assert_allclose(np.angle(np.exp(1j * (y[2] - theta_r))), 0.0, rtol=0, atol=1e-8)


@pytest.mark.parametrize("rate, l1, l2", [(0.5, 0.5, 0.8), (1.0, 1.2, 0.4), (0.3, 0.7, 0.7)])
def test_integrating_other_ellipses_reproduces_them(rate, l1, l2):
    ellipse = Ellipse(rate, l1, l2)
    t_end = 2 * math.pi / rate
    t = np.linspace(0.0, t_end, 101)
    y = _integrate_unicycle(ellipse, ellipse.evaluate(0.0).theta, t_end, t)
    np.testing.assert_allclose(y[0], l1 * np.cos(rate * t), rtol=0, atol=1e-8)
    np.testing.assert_allclose(y[1], l2 * np.sin(rate * t), rtol=0, atol=1e-8)


@settings(max_examples=200, deadline=None)
@given(
    t=st.floats(0.0, 200.0),
    rate=st.floats(0.1, 2.0),
    l1=st.floats(0.1, 2.0),
    l2=st.floats(0.1, 2.0),
)
def test_ellipse_matches_notes_closed_forms(t, rate, l1, l2):
    ref = Ellipse(rate, l1, l2).evaluate(t)
    v, omega, v_dot = _notes_closed_forms(rate, l1, l2, t)
    np.testing.assert_allclose(
        [ref.v, ref.omega, ref.v_dot], [v, omega, v_dot], rtol=1e-10, atol=1e-12
    )
    np.testing.assert_allclose(
        [ref.x, ref.y], [l1 * math.cos(rate * t), l2 * math.sin(rate * t)], rtol=1e-12, atol=1e-12
    )
    heading = math.atan2(l2 * rate * math.cos(rate * t), -l1 * rate * math.sin(rate * t))
    np.testing.assert_allclose(ref.theta, heading, rtol=0, atol=1e-12)


def test_ellipse_has_no_singularity_at_multiples_of_pi_over_rate():
    # the printed (33) divides by sin²(ϖt), zero at t = kπ/ϖ
    for k in range(4):
        ref = PAPER_ELLIPSE.evaluate(k * math.pi / 0.5)
        assert math.isfinite(ref.omega)
        np.testing.assert_allclose(ref.omega, 0.5 * 0.5 * 0.8 / 0.8**2, rtol=1e-12, atol=0)


def test_paper_ellipse_bounds():
    np.testing.assert_allclose(PAPER_ELLIPSE.v_max, 0.4, rtol=1e-12, atol=0)
    np.testing.assert_allclose(PAPER_ELLIPSE.omega_max, 0.8, rtol=1e-12, atol=0)
    samples = [PAPER_ELLIPSE.evaluate(t) for t in np.linspace(0.0, 4 * math.pi, 4001)]
    np.testing.assert_allclose(max(r.v for r in samples), 0.4, rtol=1e-9, atol=0)
    np.testing.assert_allclose(max(r.omega for r in samples), 0.8, rtol=1e-9, atol=0)
    assert min(r.v for r in samples) > 0.0
    assert min(r.omega for r in samples) > 0.0


@settings(max_examples=50, deadline=None)
@given(rate=st.floats(0.1, 2.0), l1=st.floats(0.1, 2.0), l2=st.floats(0.1, 2.0))
def test_ellipse_bounds_are_suprema(rate, l1, l2):
    ellipse = Ellipse(rate, l1, l2)
    samples = [ellipse.evaluate(t) for t in np.linspace(0.0, 2 * math.pi / rate, 2001)]
    assert max(r.v for r in samples) <= ellipse.v_max * (1 + 1e-12)
    assert max(abs(r.omega) for r in samples) <= ellipse.omega_max * (1 + 1e-12)
    np.testing.assert_allclose(max(r.v for r in samples), ellipse.v_max, rtol=1e-6, atol=0)
    np.testing.assert_allclose(
        max(abs(r.omega) for r in samples), ellipse.omega_max, rtol=1e-5, atol=0
    )


def test_circle_has_constant_speed_and_turn_rate():
    circle = Circle(rate=0.4, radius=0.75)
    for t in np.linspace(0.0, 30.0, 61):
        ref = circle.evaluate(t)
        np.testing.assert_allclose(
            [ref.v, ref.omega, ref.v_dot], [0.3, 0.4, 0.0], rtol=1e-12, atol=1e-14
        )
        np.testing.assert_allclose(math.hypot(ref.x, ref.y), 0.75, rtol=1e-12, atol=0)
    np.testing.assert_allclose([circle.v_max, circle.omega_max], [0.3, 0.4], rtol=1e-12, atol=0)


def test_figure_eight_speed_positive_and_bounded():
    fig8 = FigureEight(rate=0.5, l1=0.5, l2=0.8)
    samples = [fig8.evaluate(t) for t in np.linspace(0.0, 4 * math.pi, 2001)]
    assert min(r.v for r in samples) > 0.1
    np.testing.assert_allclose(fig8.v_max, max(r.v for r in samples), rtol=1e-9, atol=0)
    assert fig8.omega_max >= max(abs(r.omega) for r in samples) * (1 - 1e-3)
    assert fig8.omega_max > 0.0


def test_integrating_the_figure_eight_inputs_reproduces_it():
    fig8 = FigureEight(rate=0.5, l1=0.5, l2=0.8)
    t_end = 2 * math.pi / 0.5
    t = np.linspace(0.0, t_end, 101)
    y = _integrate_unicycle(fig8, fig8.evaluate(0.0).theta, t_end, t)
    np.testing.assert_allclose(y[0], 0.5 * np.sin(0.5 * t), rtol=0, atol=1e-8)
    np.testing.assert_allclose(y[1], 0.8 * np.sin(0.5 * t) * np.cos(0.5 * t), rtol=0, atol=1e-8)


def test_straight_line():
    line = StraightLine(speed=0.3, heading=0.7)
    ref = line.evaluate(10.0)
    np.testing.assert_allclose(
        [ref.x, ref.y, ref.theta, ref.v, ref.omega, ref.v_dot],
        [3.0 * math.cos(0.7), 3.0 * math.sin(0.7), 0.7, 0.3, 0.0, 0.0],
        rtol=1e-12,
        atol=1e-15,
    )
    assert line.v_max == 0.3
    assert line.omega_max == 0.0


@pytest.mark.parametrize(
    "reference",
    [PAPER_ELLIPSE, Circle(0.5, 0.6), FigureEight(0.5, 0.5, 0.8), StraightLine(0.3, 1.1)],
    ids=["ellipse", "circle", "fig8", "line"],
)
@pytest.mark.parametrize("t", [0.3, 2.0, 7.7, 13.1])
def test_sample_is_self_consistent(reference, t):
    """Position, heading, speed and their rates agree with central finite differences."""
    h = 1e-5
    ref, ahead, behind = reference.evaluate(t), reference.evaluate(t + h), reference.evaluate(t - h)
    velocity = [(ahead.x - behind.x) / (2 * h), (ahead.y - behind.y) / (2 * h)]
    np.testing.assert_allclose(
        velocity, [ref.v * math.cos(ref.theta), ref.v * math.sin(ref.theta)], rtol=0, atol=1e-8
    )
    d_theta = math.remainder(ahead.theta - behind.theta, 2 * math.pi) / (2 * h)
    np.testing.assert_allclose(d_theta, ref.omega, rtol=0, atol=1e-7)
    np.testing.assert_allclose((ahead.v - behind.v) / (2 * h), ref.v_dot, rtol=0, atol=1e-7)
    assert ref.v > 0.0


@pytest.mark.parametrize(
    "kind, cls",
    [
        ("ellipse", Ellipse),
        ("circle", Circle),
        ("figure_eight", FigureEight),
        ("line", StraightLine),
    ],
)
def test_make_reference_builds_each_kind(kind, cls):
    config = ReferenceConfig(kind=kind, rate=0.4, l1=0.6, l2=0.9, speed=0.2, heading=0.5)
    reference = make_reference(config)
    assert isinstance(reference, cls)
    if kind == "circle":
        assert reference == Circle(0.4, 0.6)
    if kind == "line":
        assert reference == StraightLine(0.2, 0.5)
    if kind == "ellipse":
        assert reference == Ellipse(0.4, 0.6, 0.9)


@pytest.mark.parametrize(
    "args, exc, match",
    [
        ({"kind": "spiral"}, ConfigError, "reference.kind"),
        ({"rate": 0.0}, ConfigError, "reference.rate"),
        ({"l2": -1.0}, ConfigError, "reference.l2"),
        ({"heading": math.inf}, ConfigError, "reference.heading"),
    ],
)
def test_reference_config_refuses(args, exc, match):
    with pytest.raises(exc, match=match):
        ReferenceConfig(**args)


def test_make_reference_refuses_unknown_kind():
    with pytest.raises(ConfigError, match=r"reference\.kind"):
        make_reference(SimpleNamespace(kind="spiral"))


@settings(max_examples=50, deadline=None)
@given(t=st.floats(0.0, 100.0))
def test_posture_is_bit_for_bit_the_start_of_evaluate(t):
    for reference in (PAPER_ELLIPSE, Ellipse(0.7, 1.2, 0.3), Circle(0.4, 0.9), FigureEight(), StraightLine(0.3, 0.4)):
        assert reference.posture(t) == tuple(reference.evaluate(t)[:3])
