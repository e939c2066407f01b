"""Plant kinematics (3), perturbations, posture error (5) and the sensor-side estimators."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ncs.config.build import make_plant
from ncs.config.scenario import DisturbanceConfig, PlantConfig, ScenarioConfig
from ncs.controller.sliding import error_dynamics
from ncs.plant.differentiator import BackwardDifference, LevantDifferentiator, make_estimator
from ncs.plant.disturbances import (
    Multisine,
    no_disturbances,
    realise_disturbances,
    skid_bound,
)
from ncs.plant.kinematics import PlantParams, integrate_zoh, perturbed_kinematics, saturate
from ncs.plant.posture import posture_error, posture_from_error, wrap_angle
from ncs.plant.reference import Circle, Ellipse, FigureEight, StraightLine

UNPERTURBED = PlantParams(Ellipse(), no_disturbances())
PERTURBED = PlantParams(Ellipse(), realise_disturbances(DisturbanceConfig(), seed=3))

angles = st.floats(-math.pi, math.pi)
coords = st.floats(-3.0, 3.0)


def _circle(q0, v, w, t):
    x0, y0, th0 = q0
    return (
        x0 + (v / w) * (math.sin(th0 + w * t) - math.sin(th0)),
        y0 - (v / w) * (math.cos(th0 + w * t) - math.cos(th0)),
        th0 + w * t,
    )


def test_constant_input_traces_the_exact_circle_paper_values():
    q0 = (0.3, -0.2, 0.4)
    for t_end in (0.5, 5.0, 20.0):
        q = integrate_zoh(q0, (0.4, 0.8), 0.0, t_end, UNPERTURBED, step=1e-3)
        np.testing.assert_allclose(q, _circle(q0, 0.4, 0.8, t_end), rtol=0, atol=1e-11)


@settings(max_examples=40, deadline=None)
@given(
    x0=coords,
    y0=coords,
    th0=angles,
    v=st.floats(-1.0, 1.0),
    w=st.one_of(st.floats(0.1, 2.0), st.floats(-2.0, -0.1)),
    t0=st.floats(0.0, 10.0),
    span=st.floats(0.01, 4.0),
)
def test_constant_input_traces_the_exact_circle(x0, y0, th0, v, w, t0, span):
    q = integrate_zoh((x0, y0, th0), (v, w), t0, t0 + span, UNPERTURBED, step=2e-3)
    np.testing.assert_allclose(q, _circle((x0, y0, th0), v, w, span), rtol=0, atol=1e-10)


def test_zero_turn_rate_is_a_straight_line():
    q = integrate_zoh((1.0, 2.0, 0.3), (0.5, 0.0), 0.0, 4.0, UNPERTURBED, step=0.01)
    np.testing.assert_allclose(
        q, (1.0 + 2.0 * math.cos(0.3), 2.0 + 2.0 * math.sin(0.3), 0.3), rtol=0, atol=1e-13
    )


@pytest.mark.parametrize("t1", [1.0, 0.999, 0.5])
def test_empty_or_backward_interval_leaves_the_state(t1):
    q0 = (0.1, 0.2, 0.3)
    assert integrate_zoh(q0, (1.0, 1.0), 1.0, t1, PERTURBED, 1e-3) == q0


def test_splitting_an_interval_changes_nothing_but_rounding():
    q0 = (0.2, -0.1, 1.0)
    whole = integrate_zoh(q0, (0.3, -0.6), 2.0, 3.0, PERTURBED, step=0.005)
    mid = integrate_zoh(q0, (0.3, -0.6), 2.0, 2.37, PERTURBED, step=0.005)
    split = integrate_zoh(mid, (0.3, -0.6), 2.37, 3.0, PERTURBED, step=0.005)
    np.testing.assert_allclose(split, whole, rtol=0, atol=1e-10)


def _unsplit_rates(t, x, y, th, v, w, params):
    """(3) composed from the public pieces, as the integrator evaluated it before the split."""
    dist = params.disturbances
    dv, dw = dist.matched(t, v, w)
    c, s = math.cos(th), math.sin(th)
    mu = 0.0
    if dist.skid_gain != 0.0:
        ref = params.reference.evaluate(t)
        mu = dist.skid(t, *posture_error(x, y, th, ref.x, ref.y, ref.theta))
    v_total = v + dv
    return v_total * c + mu * s, v_total * s - mu * c, w + dw


def _unsplit_rk4(q, u, t0, t1, params, step):
    span = t1 - t0
    n = max(1, math.ceil(span / step - 1e-9))
    h = span / n
    (x, y, th), (v, w) = q, u
    for i in range(n):
        t = t0 + i * h
        k1 = _unsplit_rates(t, x, y, th, v, w, params)
        k2 = _unsplit_rates(t + 0.5 * h, x + 0.5 * h * k1[0], y + 0.5 * h * k1[1], th + 0.5 * h * k1[2], v, w,
                            params)
        k3 = _unsplit_rates(t + 0.5 * h, x + 0.5 * h * k2[0], y + 0.5 * h * k2[1], th + 0.5 * h * k2[2], v, w,
                            params)
        k4 = _unsplit_rates(t + h, x + h * k3[0], y + h * k3[1], th + h * k3[2], v, w, params)
        x += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        th += h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    return x, y, th


SPLIT_CASES = [
    PERTURBED,
    UNPERTURBED,
    PlantParams(FigureEight(), realise_disturbances(DisturbanceConfig(), seed=5)),
    PlantParams(Circle(), realise_disturbances(DisturbanceConfig(skid_gain=0.0), seed=6)),
    PlantParams(StraightLine(0.3, 0.4), realise_disturbances(DisturbanceConfig(n_tones=1), seed=7)),
    PlantParams(Ellipse(), realise_disturbances(DisturbanceConfig(skid_gain=1.0), seed=8)),  # Assumption 1's edge
]


@settings(max_examples=60, deadline=None)
@given(case=st.integers(0, len(SPLIT_CASES) - 1), x=coords, y=coords, th=st.floats(-30.0, 30.0),
       v=st.floats(-1, 1), w=st.floats(-2, 2), t0=st.floats(0, 50), span=st.floats(1e-4, 0.05))
def test_the_split_right_hand_side_is_bit_for_bit_the_unsplit_one(case, x, y, th, v, w, t0, span):
    """The stage-time split of (3) only saves work: every float is that of the plain formula."""
    params = SPLIT_CASES[case]
    assert tuple(perturbed_kinematics(t0, np.array([x, y, th]), np.array([v, w]), params)) == \
        _unsplit_rates(t0, x, y, th, v, w, params)
    t1 = t0 + span
    assert integrate_zoh((x, y, th), (v, w), t0, t1, params, 0.005) == \
        _unsplit_rk4((x, y, th), (v, w), t0, t1, params, 0.005)


def test_step_longer_than_interval_is_one_rk4_step():
    # one RK4 step of a circle: compare with a hand-written step
    q0, (v, w), h = (0.0, 0.0, 0.0), (1.0, 1.0), 0.1
    got = integrate_zoh(q0, (v, w), 0.0, h, UNPERTURBED, step=10.0)

    def f(q):
        return np.array([v * math.cos(q[2]), v * math.sin(q[2]), w])

    q = np.array(q0)
    k1 = f(q)
    k2 = f(q + 0.5 * h * k1)
    k3 = f(q + 0.5 * h * k2)
    k4 = f(q + h * k3)
    np.testing.assert_allclose(got, q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=0, atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(x=coords, y=coords, th=angles, v=st.floats(-1, 1), w=st.floats(-2, 2), t=st.floats(0, 50))
def test_perturbed_kinematics_matches_equation_3(x, y, th, v, w, t):
    dist = PERTURBED.disturbances
    dv, dw = dist.matched(t, v, w)
    ref = PERTURBED.reference.evaluate(t)
    mu = dist.skid(t, *posture_error(x, y, th, ref.x, ref.y, ref.theta))
    expected = [
        (v + dv) * math.cos(th) + mu * math.sin(th),
        (v + dv) * math.sin(th) - mu * math.cos(th),
        w + dw,
    ]
    got = perturbed_kinematics(t, np.array([x, y, th]), np.array([v, w]), PERTURBED)
    assert got.shape == (3,)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-14)


@settings(max_examples=100, deadline=None)
@given(
    x=coords,
    y=coords,
    th=angles,
    v=st.floats(-1, 1),
    w=st.floats(-2, 2),
    t=st.floats(0, 50),
    seed=st.integers(0, 50),
)
def test_error_dynamics_6_is_the_derivative_of_5_under_3(x, y, th, v, w, t, seed):
    """d/dt posture_error(q(t), q_r(t)) = (6) with δv, δω and μ of the realised perturbations."""
    params = PlantParams(Ellipse(), realise_disturbances(DisturbanceConfig(), seed))
    h = 1e-6
    q = np.array([x, y, th])
    q_dot = perturbed_kinematics(t, q, np.array([v, w]), params)
    ref, ahead, behind = (params.reference.evaluate(s) for s in (t, t + h, t - h))
    e = np.array(posture_error(x, y, th, ref.x, ref.y, ref.theta))
    e_plus = np.array(posture_error(*(q + h * q_dot), ahead.x, ahead.y, ahead.theta))
    e_minus = np.array(posture_error(*(q - h * q_dot), behind.x, behind.y, behind.theta))
    fd = (e_plus - e_minus) / (2 * h)
    fd[2] = wrap_angle(e_plus[2] - e_minus[2]) / (2 * h)
    dist = params.disturbances
    expected = error_dynamics(
        e,
        np.array([v, w]),
        ref.v,
        ref.omega,
        matched=np.array(dist.matched(t, v, w)),
        mu=dist.skid(t, *e),
    )
    np.testing.assert_allclose(fd, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "u, v_limit, w_limit, expected",
    [
        ((0.5, 1.0), None, None, (0.5, 1.0)),
        ((0.5, 1.0), 0.4, None, (0.4, 1.0)),
        ((-0.5, -1.0), 0.4, 0.8, (-0.4, -0.8)),
        ((0.1, 2.0), 0.4, 0.8, (0.1, 0.8)),
    ],
)
def test_saturate(u, v_limit, w_limit, expected):
    np.testing.assert_allclose(saturate(u, v_limit, w_limit), expected, rtol=0, atol=0)


# --- perturbations -------------------------------------------------------------------------


def test_no_disturbances_is_zero():
    dist = no_disturbances()
    for t in (0.0, 1.3, 40.0):
        assert dist.matched(t, 0.7, -0.4) == (0.0, 0.0)
        assert dist.skid(t, 0.5, -0.5, 1.0) == 0.0


@settings(max_examples=100, deadline=None)
@given(t=st.floats(0, 100), seed=st.integers(0, 1000))
def test_multisines_stay_within_their_peak(t, seed):
    config = DisturbanceConfig()
    dist = realise_disturbances(config, seed)
    for sine, bias, peak in (
        (dist.dv, config.dv_bias, config.dv_amplitude),
        (dist.dw, config.dw_bias, config.dw_amplitude),
        (dist.skid_shape, 0.0, 1.0),
    ):
        np.testing.assert_allclose(sine.peak, peak, rtol=1e-12, atol=1e-15)
        assert abs(sine(t) - bias) <= peak + 1e-12
        assert all(config.f_min <= f <= config.f_max for f in sine.frequencies)


def test_multisine_value():
    sine = Multisine(0.5, (0.2, 0.1), (1.0, 0.25), (0.0, math.pi / 2))
    np.testing.assert_allclose(
        sine(0.25), 0.5 + 0.2 * 1.0 + 0.1 * math.cos(2 * math.pi * 0.0625), rtol=1e-12, atol=1e-15
    )


@settings(max_examples=100, deadline=None)
@given(
    t=st.floats(0, 100),
    x=st.floats(-1.5, 1.5),
    y=st.floats(-1.5, 1.5),
    th=angles,
    seed=st.integers(0, 1000),
)
def test_skid_respects_assumption_1(t, x, y, th, seed):
    config = DisturbanceConfig()
    dist = realise_disturbances(config, seed)
    bound = (math.sin(th) ** 2 + 0.1 * abs(x * y)) * math.sqrt(x * x + config.chi)
    np.testing.assert_allclose(skid_bound(x, y, th, config.chi), bound, rtol=1e-12, atol=1e-15)
    assert abs(dist.skid(t, x, y, th)) <= config.skid_gain * bound + 1e-15


def test_disturbances_are_seeded():
    config = DisturbanceConfig()
    assert realise_disturbances(config, 7) == realise_disturbances(config, 7)
    assert realise_disturbances(config, 7) != realise_disturbances(config, 8)
    a, b = realise_disturbances(config, 7), realise_disturbances(config, 8)
    assert a.dv.phases != b.dv.phases
    # each channel has its own stream
    assert a.dv.frequencies != a.dw.frequencies


def test_matched_disturbance_scales_the_input():
    dist = realise_disturbances(DisturbanceConfig(dv_scale=-0.2, dw_scale=0.1), 0)
    dv, dw = dist.matched(2.0, 0.5, -1.0)
    np.testing.assert_allclose(
        [dv, dw], [-0.1 + dist.dv(2.0), -0.1 + dist.dw(2.0)], rtol=1e-12, atol=1e-15
    )


# --- posture error ------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(x=coords, y=coords, th=angles, xr=coords, yr=coords, thr=angles)
def test_posture_error_round_trip(x, y, th, xr, yr, thr):
    e = posture_error(x, y, th, xr, yr, thr)
    assert -math.pi < e[2] <= math.pi
    np.testing.assert_allclose(
        np.hypot(e[0], e[1]), np.hypot(xr - x, yr - y), rtol=1e-12, atol=1e-12
    )
    q = posture_from_error(e, xr, yr, thr)
    np.testing.assert_allclose(q[:2], [x, y], rtol=0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(q[2] - th), 0.0, rtol=0, atol=1e-12)


def test_posture_error_is_in_the_robot_frame():
    # robot at origin heading +y; reference one metre ahead and one to the left (−x)
    e = posture_error(0.0, 0.0, math.pi / 2, -1.0, 1.0, math.pi)
    np.testing.assert_allclose(e, (1.0, 1.0, math.pi / 2), rtol=0, atol=1e-15)


def test_initial_state_has_the_paper_initial_error():
    plant = make_plant(ScenarioConfig(), seed=0)
    state = plant.initial_state()
    ref = plant.params.reference.evaluate(0.0)
    e0 = posture_error(*state.q, ref.x, ref.y, ref.theta)
    np.testing.assert_allclose(e0, (0.2, 0.2, 0.2 * math.pi), rtol=0, atol=1e-14)
    np.testing.assert_allclose(state.q[2], math.pi / 2 - 0.2 * math.pi, rtol=0, atol=1e-15)
    assert state.u == (0.0, 0.0)
    assert state.held == (0.0, 0.0, 0.0)


def test_plant_apply_saturates_and_advance_integrates():
    config = ScenarioConfig(plant=PlantConfig(v_limit=0.3, w_limit=0.5))
    plant = make_plant(config, seed=0)
    state = plant.apply(plant.initial_state(), (1.0, -2.0))
    assert state.u == (0.3, -0.5)
    moved = plant.advance(state, 0.01)
    expected = integrate_zoh(
        state.q, (0.3, -0.5), 0.0, 0.01, plant.params, 0.01 / config.plant.substeps
    )
    assert moved.t == 0.01
    np.testing.assert_allclose(moved.q, expected, rtol=0, atol=0)


# --- derivative estimators -------------------------------------------------------------------


def test_backward_difference_is_exact_on_ramps_and_unwraps():
    est = BackwardDifference()
    state, rate = est.update(None, (0.0, 0.0, math.pi - 0.01), 0.01)
    assert rate == (0.0, 0.0, 0.0)
    state, rate = est.update(state, (0.001, -0.002, -math.pi + 0.01), 0.01)  # θ_e crossed ±π
    np.testing.assert_allclose(rate, (0.1, -0.2, 2.0), rtol=1e-9, atol=1e-12)


def test_levant_differentiator_tracks_a_smooth_rate():
    est = LevantDifferentiator(lipschitz=2.0)
    state, dt = None, 0.001
    errors = []
    for k in range(6001):
        t = k * dt
        e = (0.3 * math.sin(t), 0.1 * t, wrap_angle(3.0 + 0.5 * math.cos(t) + 0.2 * t))
        state, rate = est.update(state, e, dt)
        if t >= 3.0:
            errors.append(np.subtract(rate, (0.3 * math.cos(t), 0.1, -0.5 * math.sin(t) + 0.2)))
    assert np.max(np.abs(errors)) < 0.01


@pytest.mark.parametrize(
    "kind, cls", [("levant", LevantDifferentiator), ("backward", BackwardDifference)]
)
def test_make_estimator(kind, cls):
    est = make_estimator(PlantConfig(derivative_estimator=kind, levant_lipschitz=3.0))
    assert isinstance(est, cls)
    if kind == "levant":
        assert est.lipschitz == 3.0


def test_a_skid_gain_of_one_skids():
    # Built here, not at import: the split is fixed when the parameters are made.
    params = PlantParams(Ellipse(), realise_disturbances(DisturbanceConfig(skid_gain=1.0), seed=8))
    for x, y, th, t in [(0.3, -0.2, 0.5, 1.0), (1.0, 0.5, -2.0, 7.5)]:
        assert tuple(perturbed_kinematics(t, np.array([x, y, th]), np.array([0.3, 0.1]), params)) == \
            _unsplit_rates(t, x, y, th, 0.3, 0.1, params)
    dist = params.disturbances
    ref = params.reference.evaluate(1.0)
    assert dist.skid(1.0, *posture_error(0.3, -0.2, 0.5, ref.x, ref.y, ref.theta)) != 0.0
