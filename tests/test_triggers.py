"""Event generators (plant.triggers) and the angle wrap (plant.posture.wrap_angle)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from ncs.config.build import make_plant
from ncs.config.scenario import ScenarioConfig, TriggerConfig
from ncs.core.errors import ConfigError
from ncs.plant.posture import wrap_angle
from ncs.plant.triggers import (
    ZERO_ERROR,
    LambdaTrigger,
    PeriodicTrigger,
    RelativeThresholdTrigger,
    TimeTrigger,
    canonical_trigger_kind,
    decide,
    lambda_function,
    make_trigger,
)

E0 = (0.2, 0.2, 0.2 * math.pi)
errors = st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-math.pi, math.pi))


# --- wrap_angle -----------------------------------------------------------------------------


def _odd_pi_neighbours() -> list[float]:
    """Floats within a few ulps of odd multiples of π, where the wrap is decided."""
    out = []
    for k in range(-20, 21):
        base = (2 * k + 1) * math.pi
        for direction in (math.inf, -math.inf):
            a = base
            for _ in range(3):
                a = math.nextafter(a, direction)
                out.append(a)
        out.append(base)
    return out


@settings(max_examples=500, deadline=None)
@given(angle=st.floats(-1e4, 1e4))
@example(angle=math.pi)
@example(angle=-math.pi)
@example(angle=math.nextafter(-math.pi, 0.0))
@example(angle=math.nextafter(math.pi, math.inf))
@example(angle=3 * math.pi)
def test_wrap_angle_maps_into_half_open_interval(angle):
    wrapped = wrap_angle(angle)
    assert -math.pi < wrapped <= math.pi
    turns = (angle - wrapped) / (2 * math.pi)
    np.testing.assert_allclose(turns, round(turns), rtol=0, atol=1e-9)


@pytest.mark.parametrize("angle", _odd_pi_neighbours())
def test_wrap_angle_range_at_the_boundary(angle):
    assert -math.pi < wrap_angle(angle) <= math.pi


@pytest.mark.parametrize(
    "angle, expected",
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (2 * math.pi, 0.0),
        (-0.5, -0.5),
        (math.pi + 0.5, -math.pi + 0.5),
        (-math.pi - 0.5, math.pi - 0.5),
        (7.0, 7.0 - 2 * math.pi),
    ],
)
def test_wrap_angle_values(angle, expected):
    np.testing.assert_allclose(wrap_angle(angle), expected, rtol=0, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(angle=st.floats(-math.pi, math.pi, exclude_min=True))
def test_wrap_angle_leaves_wrapped_angles(angle):
    assert wrap_angle(angle) == angle


# --- λ trigger ------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(e=errors, held=errors, c=st.tuples(*[st.floats(0.1, 5.0)] * 3))
def test_lambda_function_is_equation_18(e, held, c):
    expected = (
        c[0] * abs(e[0] - held[0])
        + c[1] * abs(e[1] - held[1])
        + c[2] * abs(wrap_angle(e[2] - held[2]))
    )
    np.testing.assert_allclose(lambda_function(e, held, *c), expected, rtol=1e-14, atol=0)


def test_lambda_wraps_the_angle_difference():
    lam = lambda_function((0.0, 0.0, math.pi - 0.01), (0.0, 0.0, -math.pi + 0.01), 2.1, 1.0, 1.1)
    np.testing.assert_allclose(lam, 1.1 * 0.02, rtol=1e-9, atol=0)
    assert not LambdaTrigger().should_transmit(
        (0.0, 0.0, math.pi - 0.01), (0.0, 0.0, -math.pi + 0.01)
    )


def test_lambda_trigger_fires_on_the_first_sample():
    expected_lam = 2.1 * 0.2 + 1.0 * 0.2 + 1.1 * 0.2 * math.pi
    assert LambdaTrigger().should_transmit(E0, ZERO_ERROR)
    plant = make_plant(ScenarioConfig(), seed=0)
    state = plant.initial_state()
    assert state.held == ZERO_ERROR
    state, outcome = plant.sample(state)
    assert outcome.transmit
    np.testing.assert_allclose(outcome.lam, expected_lam, rtol=1e-12, atol=0)
    np.testing.assert_allclose(outcome.sample.e, E0, rtol=0, atol=1e-14)
    assert state.held == outcome.sample.e
    assert not outcome.sample.rate_valid
    # the same error again (no time elapsed): λ = 0 against the new held sample
    state, again = plant.sample(state)
    assert not again.transmit
    assert again.lam == 0.0


@pytest.mark.parametrize(
    "e, held, fires",
    [
        ((0.0, 0.15, 0.0), ZERO_ERROR, False),  # λ = α exactly: strict inequality
        ((0.0, 0.1501, 0.0), ZERO_ERROR, True),
        ((0.15 / 2.1 * 0.999, 0.0, 0.0), ZERO_ERROR, False),
        ((0.15 / 2.1 * 1.001, 0.0, 0.0), ZERO_ERROR, True),
        ((0.5, 0.5, 0.5), (0.47, 0.53, 0.53), False),  # λ = 0.063 + 0.03 + 0.033 = 0.126
        ((0.5, 0.5, 0.5), (0.45, 0.55, 0.5), True),  # λ = 0.105 + 0.05 = 0.155
        ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5 - 0.15 / 1.1 * 1.01), True),
        ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5 - 0.15 / 1.1 * 0.99), False),
    ],
)
def test_lambda_trigger_fires_iff_lambda_exceeds_alpha(e, held, fires):
    lam = lambda_function(e, held, 2.1, 1.0, 1.1)
    assert (lam > 0.15) == fires
    assert LambdaTrigger().should_transmit(e, held) == fires


def _lambda_by_hand(e, held, c1, c2, c3):
    """(18) written out, with the angle gap wrapped by atan2 rather than by plant.posture.wrap_angle."""
    gap = e[2] - held[2]
    return c1 * abs(e[0] - held[0]) + c2 * abs(e[1] - held[1]) + c3 * abs(math.atan2(math.sin(gap), math.cos(gap)))


@settings(max_examples=200, deadline=None)
@given(e=errors, held=errors, c=st.tuples(st.floats(0.1, 3.0), st.floats(0.1, 3.0), st.floats(0.1, 3.0)),
       alpha=st.floats(0.01, 1.0))
def test_lambda_trigger_agrees_with_equation_18(e, held, c, alpha):
    expected = _lambda_by_hand(e, held, *c)
    np.testing.assert_allclose(lambda_function(e, held, *c), expected, rtol=1e-12, atol=1e-12)
    assume(abs(expected - alpha) > 1e-9)  # rounding decides a tie; (18) does not
    assert LambdaTrigger(*c, alpha).should_transmit(e, held) == (expected > alpha)


# --- other triggers -------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(e=errors, held=errors)
def test_time_trigger_always_transmits(e, held):
    assert TimeTrigger().should_transmit(e, held)
    assert TimeTrigger().should_transmit(e, e)


@settings(max_examples=200, deadline=None)
@given(e=errors, held=errors, sigma=st.floats(0.0, 1.0), eps0=st.floats(0.0, 0.2))
def test_relative_threshold_formula(e, held, sigma, eps0):
    gap = np.array([e[0] - held[0], e[1] - held[1], wrap_angle(e[2] - held[2])])
    expected = np.linalg.norm(gap) > sigma * np.linalg.norm(e) + eps0
    assert RelativeThresholdTrigger(sigma, eps0).should_transmit(e, held) == expected


@pytest.mark.parametrize(
    "e, held, fires",
    [
        ((0.3, 0.4, 0.0), (0.3, 0.4, 0.0), False),  # no gap
        ((0.3, 0.4, 0.0), (0.3, 0.4 - 0.11, 0.0), False),  # 0.11 < 0.2·0.5 + 0.02 = 0.12
        ((0.3, 0.4, 0.0), (0.3, 0.4 - 0.13, 0.0), True),  # 0.13 > 0.12
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.03), True),  # 0.03 > 0.02 at e = 0
    ],
)
def test_relative_threshold_values(e, held, fires):
    assert RelativeThresholdTrigger(0.2, 0.02).should_transmit(e, held) == fires


def test_make_trigger_builds_each_kind():
    config = TriggerConfig(c1=3.0, c2=2.0, c3=1.5, alpha=0.1, rel_sigma=0.3, rel_eps0=0.05)
    assert make_trigger(config) == LambdaTrigger(3.0, 2.0, 1.5, 0.1)
    assert make_trigger(TriggerConfig(kind="time")) == TimeTrigger()
    assert make_trigger(
        TriggerConfig(kind="relative", rel_sigma=0.3, rel_eps0=0.05)
    ) == RelativeThresholdTrigger(0.3, 0.05)


def test_make_trigger_refuses_unknown_kind():
    with pytest.raises(ConfigError, match=r"^trigger\.kind: expected one of event, time, relative, periodic, "
                                          r'got "sometimes"$'):
        make_trigger(SimpleNamespace(kind="sometimes"))


@pytest.mark.parametrize(("name", "match"), [
    ("sometimes", r"^expected one of event, time, relative, periodic \(or lambda, event-triggered, time-triggered\), "
                  r'got "sometimes"$'),
    (3, r"got 3$"),
])
def test_an_unknown_trigger_name_is_refused_with_every_name_listed(name, match):
    with pytest.raises(ConfigError, match=match):
        canonical_trigger_kind(name)


@pytest.mark.parametrize("period", [True, 1.5, 0, -2])
def test_a_periodic_trigger_needs_a_whole_period_of_at_least_one(period):
    with pytest.raises(ConfigError, match=r"^trigger\.period: expected an integer ≥ 1, got "):
        PeriodicTrigger(period)


def test_a_periodic_trigger_fires_every_period_th_sample_whatever_the_error():
    trigger = PeriodicTrigger(3)
    assert [decide(trigger, k, E0, E0) for k in range(7)] == [True, False, False, True, False, False, True]


def test_time_triggered_plant_transmits_every_sample():
    plant = make_plant(ScenarioConfig(trigger=TriggerConfig(kind="time")), seed=0)
    state = plant.initial_state()
    for k in range(5):
        state, outcome = plant.sample(state)
        assert outcome.transmit
        assert outcome.sample.k == k
        assert outcome.sample.rate_valid == (k > 0)
        state = plant.advance(state, plant.sample_time(k + 1))
