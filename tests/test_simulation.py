"""The in-process closed loop (loop.simulation) and its metrics (loop.metrics)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ncs.config.loading import load_config
from ncs.config.scenario import ScenarioConfig, TriggerConfig
from ncs.loop.metrics import (
    compute_metrics,
    integral_abs_control,
    integral_abs_error,
    inter_event_histogram,
    inter_event_times,
    steady_state_mask,
    ultimate_set_excess,
)
from ncs.loop.simulation import simulate
from ncs.loop.trace import Trace

PAPER = ScenarioConfig()
SHORT = load_config(overrides=["duration=5.0"])


@pytest.fixture(scope="module")
def event_run():
    trace = simulate(PAPER, seed=0).trace
    return trace, compute_metrics(trace, PAPER)


@pytest.fixture(scope="module")
def time_run():
    config = PAPER.replace(trigger=TriggerConfig(kind="time"))
    trace = simulate(config, seed=0).trace
    return trace, compute_metrics(trace, config)


def test_event_triggered_saves_at_least_94_percent(event_run):
    trace, metrics = event_run
    assert metrics.n_samples == 5001
    assert metrics.n_updates <= 0.06 * 5001, metrics.n_updates
    assert metrics.reduction >= 0.94
    assert trace.transmit[0]  # the first sample always transmits (held error starts at zero)


def test_time_triggered_updates_every_sample(time_run):
    trace, metrics = time_run
    assert metrics.n_updates == 5001
    assert metrics.n_samples == 5001
    assert trace.transmit.all()
    np.testing.assert_allclose(metrics.min_inter_event_s, 0.01, rtol=1e-9, atol=0)
    assert metrics.reduction == 0.0


@pytest.mark.parametrize("run", ["event_run", "time_run"])
def test_paper_scenario_ends_in_the_ultimate_set_with_bounded_estimates(run, request):
    trace, metrics = request.getfixturevalue(run)
    assert metrics.in_ultimate_set, metrics.ultimate_set_violation
    assert metrics.ultimate_set_violation == 0.0
    for value in (metrics.final_w_norm, metrics.final_rho, metrics.max_w_norm, metrics.max_rho):
        assert math.isfinite(value) and 0.0 <= value < 100.0
    assert np.all(np.isfinite(trace.q)) and np.all(np.isfinite(trace.u))
    # the error decays from e(0) = [0.2, 0.2, 0.2π]
    assert np.linalg.norm(trace.e[-500:], axis=1).max() < np.linalg.norm(trace.e[0])


def test_trace_layout(event_run):
    trace, _ = event_run
    n = PAPER.n_samples
    assert trace.t.shape == (n,) and trace.q.shape == (n, 3) and trace.e.shape == (n, 3)
    assert trace.s.shape == (n, 2) and trace.u.shape == (n, 2) and trace.transmit.dtype == bool
    np.testing.assert_allclose(trace.t, np.arange(n) * 0.01, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trace.e[0], [0.2, 0.2, 0.2 * math.pi], rtol=0, atol=1e-14)
    # s of (8) written out: s1 = k1 x_e, s2 = k2 θ_e + v_r y_e / √(c + x_e² + y_e²), with k1 = k2 = 1, c = 0.1
    assert (PAPER.surface.k1, PAPER.surface.k2, PAPER.surface.c) == (1.0, 1.0, 0.1)
    x, y, th = trace.e.T
    np.testing.assert_allclose(trace.s[:, 0], x, rtol=0, atol=0)
    np.testing.assert_allclose(trace.s[:, 1], th + trace.v_r * y / np.sqrt(0.1 + x**2 + y**2), rtol=1e-14, atol=1e-15)
    # at t = 0 by hand: e = (0.2, 0.2, 0.2π), so s2 = 0.2π + 0.2 v_r(0)/√0.18
    np.testing.assert_allclose(trace.s[0], [0.2, 0.2 * math.pi + 0.2 * trace.v_r[0] / math.sqrt(0.18)],
                               rtol=1e-14, atol=0)
    # λ against the held sample exceeds α exactly at the events
    np.testing.assert_array_equal(trace.transmit, trace.lam > PAPER.trigger.alpha)
    # between events the input is held
    changed = np.any(np.diff(trace.u, axis=0) != 0.0, axis=1)
    assert not np.any(changed & ~trace.transmit[1:])
    assert np.all(np.abs(trace.e[:, 2]) <= math.pi)


def test_same_seed_is_bit_identical():
    a, b = simulate(SHORT, seed=4).trace, simulate(SHORT, seed=4).trace
    arrays_a, arrays_b = a.arrays(), b.arrays()
    assert set(arrays_a) == set(arrays_b) == {f.name for f in dataclasses.fields(Trace)}
    for name, value in arrays_a.items():
        assert np.array_equal(value, arrays_b[name]), name
    assert a.max_abs_difference(b) == 0.0


def test_different_seeds_differ():
    a, b = simulate(SHORT, seed=4).trace, simulate(SHORT, seed=5).trace
    assert not np.array_equal(a.q, b.q)
    assert not np.array_equal(a.e, b.e)
    assert a.max_abs_difference(b) > 1e-6
    # the reference and time base do not depend on the seed
    assert np.array_equal(a.t, b.t) and np.array_equal(a.q_r, b.q_r)


# --- metric definitions ---------------------------------------------------------------------


def _hand_trapezoid(t: np.ndarray, y: np.ndarray, start: float) -> float:
    total = 0.0
    for k in range(len(t) - 1):
        if t[k] >= start - 1e-9:
            total += 0.5 * (y[k] + y[k + 1]) * (t[k + 1] - t[k])
    return total


def test_iae_and_iac_match_hand_computation():
    trace = simulate(SHORT, seed=1).trace
    norm_e = [math.sqrt(sum(x * x for x in row)) for row in trace.e]
    iae = _hand_trapezoid(trace.t, norm_e, 2.5)
    metrics = compute_metrics(trace, SHORT)
    np.testing.assert_allclose(metrics.iae_ss, iae, rtol=1e-12, atol=0)
    np.testing.assert_allclose(integral_abs_error(trace), iae, rtol=1e-12, atol=0)
    norm_u = [math.hypot(*row) for row in trace.u]
    iac = sum(
        norm_u[k] * (trace.t[k + 1] - trace.t[k])
        for k in range(len(trace.t) - 1)
        if trace.t[k] >= 2.5 - 1e-9
    )
    np.testing.assert_allclose(metrics.iac_ss, iac, rtol=1e-12, atol=0)
    np.testing.assert_allclose(integral_abs_control(trace), iac, rtol=1e-12, atol=0)
    mask = steady_state_mask(trace)
    assert mask.sum() == 251 and trace.t[mask][0] == pytest.approx(2.5, abs=1e-12)


def _synthetic_trace(n: int = 11, dt: float = 1.0, transmit=None, e=None, u=None) -> Trace:
    t = np.arange(n) * dt
    zeros3, zeros = np.zeros((n, 3)), np.zeros(n)
    e = np.column_stack([t, np.zeros(n), np.zeros(n)]) if e is None else e
    u = np.column_stack([np.full(n, 3.0), np.full(n, 4.0)]) if u is None else u
    transmit = np.zeros(n, dtype=bool) if transmit is None else np.asarray(transmit)
    return Trace(
        t,
        zeros3,
        zeros3,
        e,
        np.zeros((n, 2)),
        u,
        zeros,
        transmit,
        np.linspace(0, 1, n),
        np.linspace(0, 2, n),
        zeros,
        zeros,
    )


def _synthetic_config(duration: float = 10.0) -> ScenarioConfig:
    return load_config(overrides=["dt=1.0", f"duration={duration}"])


def test_metrics_on_a_synthetic_trace():
    transmit = np.zeros(11, dtype=bool)
    transmit[[0, 3, 4, 10]] = True  # both end samples are events
    trace = _synthetic_trace(transmit=transmit)
    m = compute_metrics(trace, _synthetic_config())
    assert m.n_updates == 4 and m.n_samples == 11
    np.testing.assert_allclose(m.reduction, 1 - 4 / 11, rtol=1e-14, atol=0)
    # ‖e‖ = t: ∫_5^10 t dt = 37.5, exact for the trapezoid rule
    np.testing.assert_allclose(m.iae_ss, 37.5, rtol=1e-14, atol=0)
    # ‖u‖ = 5 held over [5, 10]
    np.testing.assert_allclose(m.iac_ss, 25.0, rtol=1e-14, atol=0)
    np.testing.assert_allclose(inter_event_times(trace), [3.0, 1.0, 6.0], rtol=0, atol=0)
    np.testing.assert_allclose(
        [m.min_inter_event_s, m.mean_inter_event_s], [1.0, 10 / 3], rtol=1e-14, atol=0
    )
    np.testing.assert_allclose(
        [m.final_w_norm, m.final_rho, m.max_w_norm, m.max_rho], [1, 2, 1, 2], rtol=0, atol=0
    )
    assert not m.in_ultimate_set  # |x_e| = t ≫ α/k1


def test_n_updates_counts_both_end_samples():
    transmit = np.zeros(11, dtype=bool)
    transmit[[0, 10]] = True
    assert compute_metrics(_synthetic_trace(transmit=transmit), _synthetic_config()).n_updates == 2
    every = compute_metrics(_synthetic_trace(transmit=np.ones(11, dtype=bool)), _synthetic_config())
    assert every.n_updates == 11 == _synthetic_config().n_samples  # T/dt + 1


def test_no_events_gives_nan_inter_event_times():
    m = compute_metrics(_synthetic_trace(), _synthetic_config())
    assert m.n_updates == 0
    assert math.isnan(m.min_inter_event_s) and math.isnan(m.mean_inter_event_s)
    counts, edges = inter_event_histogram(_synthetic_trace(), bins=5)
    assert counts.sum() == 0 and edges.shape == (6,)


@pytest.mark.parametrize(
    "x_e, y_e, th_e, inside, excess",
    [
        (0.1, 0.1, 0.1, True, 0.1 - 0.15 / 1.1),
        (0.15, 0.15, 0.15 / 1.1, True, 0.0),
        (0.2, 0.0, 0.0, False, 0.05),
        (0.0, -0.25, 0.0, False, 0.1),
        (0.0, 0.0, -0.3, False, 0.3 - 0.15 / 1.1),
    ],
)
def test_ultimate_set_of_proposition_1(x_e, y_e, th_e, inside, excess):
    e = np.zeros((11, 3))
    e[5:] = (x_e, y_e, th_e)  # second half only
    e[:5] = (5.0, 5.0, 3.0)  # the transient does not count
    trace = _synthetic_trace(e=e)
    cfg = _synthetic_config()
    np.testing.assert_allclose(ultimate_set_excess(trace, cfg), excess, rtol=0, atol=1e-12)
    m = compute_metrics(trace, cfg)
    assert m.in_ultimate_set == inside
    np.testing.assert_allclose(m.ultimate_set_violation, max(excess, 0.0), rtol=0, atol=1e-12)


def test_metrics_as_dict_has_reduction():
    m = compute_metrics(_synthetic_trace(transmit=np.ones(11, dtype=bool)), _synthetic_config())
    d = m.as_dict()
    assert d["n_updates"] == 11 and d["reduction"] == 0.0
    assert {"iae_ss", "iac_ss", "min_inter_event_s", "in_ultimate_set"} <= set(d)


def test_a_diverging_loop_stops_with_a_divergence_error() -> None:
    # 300 ms each way at 100 Hz: the time-triggered loop loses the robot (see the satellite profile).
    from ncs.core.errors import DivergenceError

    config = load_config(None, ['network.profile="satellite"', 'trigger.kind="time"'])
    with pytest.raises(DivergenceError, match=r"expected a finite posture at t = \d+\.\d\d s.*diverged"):
        simulate(config, 0)


def test_the_law_reports_divergence_rather_than_a_linear_algebra_error() -> None:
    from ncs.config.build import make_law
    from ncs.core.errors import DivergenceError
    from ncs.core.signals import SensorSample

    law = make_law(ScenarioConfig())
    state = law.initial_state()
    sample = SensorSample(0, 0.0, (0.1, 0.1, 0.1), (0.0, 0.0, 0.0), True, 0.5, 0.1, 0.0, (0.0, 0.0))
    state, _ = law.update(state, sample)
    broken = sample._replace(k=1, t=0.01, e=(math.nan, math.nan, 0.1))
    with pytest.raises(DivergenceError, match="the closed loop has diverged"):
        for _ in range(3):
            state, _ = law.update(state, broken)


def test_inter_event_histogram_by_hand():
    transmit = np.zeros(11, dtype=bool)
    transmit[[0, 3, 4, 10]] = True  # gaps 3, 1, 6 s
    counts, edges = inter_event_histogram(_synthetic_trace(transmit=transmit), bins=5)
    np.testing.assert_allclose(edges, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(counts, [1, 0, 1, 0, 1])
    counts, edges = inter_event_histogram(_synthetic_trace(transmit=transmit))  # 20 bins by default
    assert counts.shape == (20,) and counts.sum() == 3


def test_inter_event_histogram_of_no_gaps_is_empty_on_zero_to_one():
    counts, edges = inter_event_histogram(_synthetic_trace(), bins=4)
    np.testing.assert_array_equal(counts, [0, 0, 0, 0])
    assert counts.dtype.kind == "i"
    np.testing.assert_allclose(edges, [0.0, 0.25, 0.5, 0.75, 1.0], rtol=0, atol=0)
    counts, edges = inter_event_histogram(_synthetic_trace())
    assert counts.shape == (20,) and edges[0] == 0.0 and edges[-1] == 1.0


def test_the_steady_state_is_the_second_half_of_the_samples():
    # t = 0 … 11 s: the second half is t ≥ 5.5 s
    np.testing.assert_array_equal(steady_state_mask(_synthetic_trace(n=12)), np.arange(12) >= 6)
    np.testing.assert_array_equal(steady_state_mask(_synthetic_trace(n=11)), np.arange(11) >= 5)


def test_the_ultimate_set_scales_with_each_gain():
    # α = 0.15, k1 = 2, c2 = 3, c3 = 5: bounds 0.075, 0.05, 0.03 (c1 = 4 keeps (19))
    cfg = load_config(overrides=["dt=1.0", "duration=10.0", "surface.k1=2.0", "trigger.c1=4.0",
                                     "trigger.c2=3.0", "trigger.c3=5.0"])
    for error, excess in [((0.1, 0.0, 0.0), 0.025), ((0.0, 0.06, 0.0), 0.01), ((0.0, 0.0, 0.04), 0.01)]:
        e = np.zeros((11, 3))
        e[5:] = error
        np.testing.assert_allclose(ultimate_set_excess(_synthetic_trace(e=e), cfg), excess, rtol=0, atol=1e-15)
