"""Adaptive laws (15), (20), (26), the RBFNN and the control laws built on them."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ncs.config.build import make_law
from ncs.config.scenario import ControllerConfig, ScenarioConfig
from ncs.controller.adaptive import concurrent_learning_step, gradient_step, robust_gain_step
from ncs.controller.history import HistoryStack
from ncs.controller.laws import ControllerState, KanayamaController, NeuroAdaptiveSMC
from ncs.controller.rbfnn import RBFNetwork, network_input
from ncs.controller.sliding import sliding_rate, sliding_terms, sliding_variable
from ncs.core.errors import ConfigError
from ncs.core.signals import SensorSample

CONFIG = ScenarioConfig()
P = CONFIG.controller


def _ode_solution(W0, psi, s, regressors, targets, gamma1, sigma_mod, elapsed):
    """Integrate (20) written with ε_i = Ŵᵀ Ψ_i − Φ_i, independently of the closed form."""
    r = W0.shape[0]

    def rhs(_t, flat):
        W = flat.reshape(r, 2)
        dW = gamma1 * np.outer(psi, s) - sigma_mod * W
        for psi_i, phi_i in zip(regressors, targets, strict=True):
            eps_i = W.T @ psi_i - phi_i
            dW -= gamma1 * np.outer(psi_i, eps_i)
        return dW.ravel()

    sol = solve_ivp(rhs, (0.0, elapsed), W0.ravel(), method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success, sol.message
    return sol.y[:, -1].reshape(r, 2)


def _random_problem(rng, r, p, features=True):
    W = rng.normal(size=(r, 2))
    psi = rng.uniform(0.0, 1.0, r)
    s = rng.normal(size=2)
    regressors = rng.uniform(0.0, 1.0, (p, r)) if features else rng.normal(size=(p, r))
    targets = rng.normal(size=(p, 2))
    return W, psi, s, regressors, targets


# --- (20): concurrent learning --------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    r=st.integers(1, 6),
    p=st.integers(0, 8),
    gamma1=st.floats(0.1, 2.0),
    sigma_mod=st.sampled_from([0.0, 0.01, 0.5]),
    elapsed=st.floats(0.0, 5.0),
)
def test_concurrent_learning_step_is_the_exact_solution(seed, r, p, gamma1, sigma_mod, elapsed):
    rng = np.random.default_rng(seed)
    W, psi, s, regressors, targets = _random_problem(rng, r, p)
    got = concurrent_learning_step(W, psi, s, regressors, targets, gamma1, sigma_mod, elapsed)
    assert got.shape == (r, 2)
    if elapsed == 0.0:
        np.testing.assert_allclose(got, W, rtol=0, atol=1e-14)
        return
    expected = _ode_solution(W, psi, s, regressors, targets, gamma1, sigma_mod, elapsed)
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-9)


def test_concurrent_learning_step_paper_sizes_long_interval():
    rng = np.random.default_rng(11)
    W, psi, s, regressors, targets = _random_problem(rng, 5, 10)
    for elapsed in (0.01, 0.5, 3.0, 20.0):
        got = concurrent_learning_step(W, psi, s, regressors, targets, 0.8, 0.0, elapsed)
        expected = _ode_solution(W, psi, s, regressors, targets, 0.8, 0.0, elapsed)
        np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    p=st.integers(0, 8),
    d1=st.floats(0.0, 3.0),
    d2=st.floats(0.0, 3.0),
    sigma_mod=st.sampled_from([0.0, 0.01]),
)
def test_concurrent_learning_step_composes_over_time(seed, p, d1, d2, sigma_mod):
    rng = np.random.default_rng(seed)
    W, psi, s, regressors, targets = _random_problem(rng, 5, p)
    once = concurrent_learning_step(W, psi, s, regressors, targets, 0.8, sigma_mod, d1 + d2)
    mid = concurrent_learning_step(W, psi, s, regressors, targets, 0.8, sigma_mod, d1)
    twice = concurrent_learning_step(mid, psi, s, regressors, targets, 0.8, sigma_mod, d2)
    np.testing.assert_allclose(twice, once, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("sigma, elapsed", [(0.01, 0.01), (0.01, 7.3), (0.5, 2.0), (2.0, 0.25)])
def test_sigma_modification_alone_decays_exponentially(sigma, elapsed):
    """Empty stack and Ψ = 0: Ŵ̇ = −σŴ, so Ŵ(Δ) = e^{−σΔ} Ŵ; with σ' = 0 nothing moves."""
    W = np.random.default_rng(0).normal(size=(5, 2))
    empty = HistoryStack.empty(5, 10)
    args = (np.zeros(5), np.array([0.3, -0.2]), empty.regressors, empty.targets, 0.8)
    np.testing.assert_allclose(
        concurrent_learning_step(W, *args, sigma, elapsed),
        math.exp(-sigma * elapsed) * W,
        rtol=1e-13,
        atol=1e-15,
    )
    np.testing.assert_allclose(concurrent_learning_step(W, *args, 0.0, elapsed), W, rtol=0, atol=0)


@pytest.mark.parametrize("sigma, elapsed", [(0.01, 0.3), (0.2, 4.0)])
def test_sigma_modification_on_vs_off_with_a_gradient_term(sigma, elapsed):
    """Empty stack: W' = G − σW gives e^{−σΔ}W + (1 − e^{−σΔ})/σ·G; σ = 0 gives (15)."""
    rng = np.random.default_rng(3)
    W, psi, s = rng.normal(size=(5, 2)), rng.uniform(0, 1, 5), rng.normal(size=2)
    empty = np.zeros((0, 5)), np.zeros((0, 2))
    G = 0.8 * np.outer(psi, s)
    on = concurrent_learning_step(W, psi, s, *empty, 0.8, sigma, elapsed)
    off = concurrent_learning_step(W, psi, s, *empty, 0.8, 0.0, elapsed)
    decay = math.exp(-sigma * elapsed)
    np.testing.assert_allclose(on, decay * W + (1 - decay) / sigma * G, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(off, W + elapsed * G, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(off, gradient_step(W, psi, s, 0.8, elapsed), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(
        on - off, (decay - 1) * W + ((1 - decay) / sigma - elapsed) * G, rtol=1e-9, atol=1e-14
    )


def test_full_rank_stack_converges_to_the_least_squares_weights():
    """With σ' = 0 and a full-rank stack, Ŵ → M⁻¹G: with Ψ̆ s̆ᵀ = 0 that is the LS fit of Φ."""
    rng = np.random.default_rng(4)
    regressors = rng.uniform(0, 1, (8, 5))
    W_true = rng.normal(size=(5, 2))
    targets = regressors @ W_true
    got = concurrent_learning_step(
        np.zeros((5, 2)), np.zeros(5), np.zeros(2), regressors, targets, 0.8, 0.0, 1e5
    )
    np.testing.assert_allclose(got, W_true, rtol=1e-8, atol=1e-9)


# --- (15) and (26) --------------------------------------------------------------------------


def test_gradient_step_formula():
    W = np.arange(10.0).reshape(5, 2)
    psi, s = np.array([1.0, 0.5, 0.0, -0.5, 2.0]), np.array([0.2, -0.4])
    np.testing.assert_allclose(
        gradient_step(W, psi, s, 0.8, 0.25), W + 0.2 * np.outer(psi, s), rtol=1e-14, atol=1e-15
    )
    np.testing.assert_array_equal(gradient_step(W, psi, s, 0.8, 0.0), W)


@pytest.mark.parametrize(
    "s, expected",
    [
        ((0.0, 0.0), 1.0),
        ((0.09, 0.12), 1.0),  # ‖s‖ = 0.15 = α: inside the dead zone
        ((0.1, -0.05), 1.0),
        ((0.3, 0.4), 1.0 + 2.0 * 0.15 * 0.5),
        ((-0.6, 0.8), 1.0 + 2.0 * 0.15 * 1.0),
    ],
)
def test_robust_gain_step_dead_zone(s, expected):
    np.testing.assert_allclose(
        robust_gain_step(1.0, np.array(s), 0.15, 0.15, 2.0), expected, rtol=1e-14, atol=0
    )


@settings(max_examples=200, deadline=None)
@given(
    s=st.tuples(st.floats(-2, 2), st.floats(-2, 2)), rho=st.floats(0, 10), elapsed=st.floats(0, 5)
)
def test_robust_gain_never_decreases_and_moves_only_outside_alpha(s, rho, elapsed):
    new = robust_gain_step(rho, np.array(s), 0.15, 0.15, elapsed)
    norm = math.hypot(*s)
    if norm <= 0.15:
        assert new == rho
    else:
        np.testing.assert_allclose(new, rho + elapsed * 0.15 * norm, rtol=1e-14, atol=1e-15)
    assert new >= rho


# --- RBFNN ------------------------------------------------------------------------------------


def test_rbf_features():
    net = RBFNetwork()
    assert net.size == 5
    z = network_input(np.array([0.1, -0.2, 0.3]), 0.4, 0.8)
    np.testing.assert_array_equal(z, [0.1, -0.2, 0.3, 0.4, 0.8])
    expected = [math.exp(-sum((zi - m) ** 2 for zi in z) / 2.0) for m in (-2, -1, 0, 1, 2)]
    np.testing.assert_allclose(net.features(z), expected, rtol=1e-14, atol=0)
    np.testing.assert_allclose(net.features(np.ones(5))[3], 1.0, rtol=0, atol=0)
    wide = RBFNetwork((0.0,), variance=4.0)
    np.testing.assert_allclose(wide.features(np.ones(5)), [math.exp(-5 / 8)], rtol=1e-14, atol=0)


# --- the law (17) with (20): the rank switch ---------------------------------------------------


def _sample(t: float, rate_valid: bool = False, **kw) -> SensorSample:
    fields = {
        "k": round(t / 0.01),
        "t": t,
        "e": (0.12, -0.05, 0.2),
        "e_dot": (0.01, -0.02, 0.03),
        "rate_valid": rate_valid,
        "v_r": 0.35,
        "omega_r": 0.6,
        "v_r_dot": 0.05,
        "u_applied": (0.3, 0.5),
    }
    fields.update(kw)
    return SensorSample(**fields)


def _state_with(regressors: np.ndarray, rng: np.random.Generator) -> ControllerState:
    stack = HistoryStack(regressors, rng.normal(size=(regressors.shape[0], 2)), capacity=10)
    return ControllerState(
        rng.normal(size=(5, 2)),
        0.2,
        stack,
        held_psi=rng.uniform(0, 1, 5),
        held_s=np.array([0.4, -0.3]),
        held_t=1.0,
    )


def _rank_cases():
    rng = np.random.default_rng(21)
    full = rng.uniform(0, 1, (7, 5))
    deficient = rng.uniform(0, 1, (5, 5))
    deficient[4] = deficient[0] + deficient[1]  # p = r rows but rank r − 1
    return {
        "empty": (np.zeros((0, 5)), 0),
        "rank3": (rng.uniform(0, 1, (3, 5)), 3),
        "p_eq_r_rank4": (deficient, 4),
        "full5": (rng.uniform(0, 1, (5, 5)), 5),
        "full7": (full, 5),
    }


@pytest.mark.parametrize("name", list(_rank_cases()))
def test_law_20_applies_sigma_modification_only_below_full_rank(name):
    regressors, rank = _rank_cases()[name]
    law = make_law(CONFIG)
    assert isinstance(law, NeuroAdaptiveSMC) and law.concurrent
    state = _state_with(regressors, np.random.default_rng(5))
    assert state.stack.rank(P.rank_tolerance) == rank
    elapsed = 0.5
    new_state, _ = law.update(state, _sample(state.held_t + elapsed))
    common = (
        state.weights,
        state.held_psi,
        state.held_s,
        state.stack.regressors,
        state.stack.targets,
        P.gamma1,
    )
    with_sigma = concurrent_learning_step(*common, P.sigma, elapsed)
    without = concurrent_learning_step(*common, 0.0, elapsed)
    assert np.max(np.abs(with_sigma - without)) > 1e-5  # the two branches are distinguishable
    expected = with_sigma if rank < P.n_neurons else without
    np.testing.assert_allclose(new_state.weights, expected, rtol=1e-13, atol=1e-15)
    # ϱ̂ by (26) with the held s̆, and the held data replaced by this sample's
    np.testing.assert_allclose(
        new_state.rho,
        robust_gain_step(0.2, state.held_s, P.gamma, 0.15, elapsed),
        rtol=1e-14,
        atol=0,
    )
    assert new_state.stack is state.stack  # rate_valid False: nothing recorded
    assert new_state.held_t == state.held_t + elapsed


def test_law_control_is_equation_17():
    law = make_law(CONFIG)
    state = _state_with(np.random.default_rng(1).uniform(0, 1, (6, 5)), np.random.default_rng(2))
    sample = _sample(1.2)
    new_state, u = law.update(state, sample)
    e = np.array(sample.e)
    s = sliding_variable(e, sample.v_r, CONFIG.surface)
    psi = RBFNetwork().features(network_input(e, sample.v_r, sample.omega_r))
    A, B = sliding_terms(e, sample.v_r, sample.omega_r, sample.v_r_dot, CONFIG.surface)
    # Ŵ(t_k) and ϱ̂(t_k) independently of the law: (20) integrated numerically over the 0.2 s since
    # the held sample (the stack has rank 5 = r, so σ' = 0), and (26) by hand: ‖s̆‖ = ‖(0.4, −0.3)‖ = 0.5
    # > α = 0.15, so ϱ̂ = 0.2 + 0.2·γ·0.5 = 0.2 + 0.2·0.15·0.5 = 0.215.
    assert state.stack.rank(P.rank_tolerance) == P.n_neurons and (P.gamma, CONFIG.trigger.alpha) == (0.15, 0.15)
    elapsed = sample.t - state.held_t
    weights = _ode_solution(state.weights, state.held_psi, state.held_s, state.stack.regressors,
                            state.stack.targets, P.gamma1, 0.0, elapsed)
    rho = 0.215
    np.testing.assert_allclose(new_state.weights, weights, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(new_state.rho, rho, rtol=1e-14, atol=0)
    expected = -np.linalg.solve(B, A + weights.T @ psi + (rho + P.K) * np.tanh(s / P.epsilon))
    np.testing.assert_allclose(u, expected, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(new_state.held_psi, psi, rtol=1e-15, atol=0)
    np.testing.assert_allclose(new_state.held_s, s, rtol=1e-15, atol=0)
    # and u makes ṡ = −Ŵᵀψ − (ϱ̂ + K) tanh(s/ε) for the nominal model
    np.testing.assert_allclose(
        A + B @ u,
        -(new_state.weights.T @ psi + (new_state.rho + P.K) * np.tanh(s / P.epsilon)),
        rtol=1e-12,
        atol=1e-13,
    )


def test_first_update_does_not_adapt():
    law = make_law(CONFIG)
    state = law.initial_state()
    assert state.held_t is None and state.stack.size == 0
    new_state, _ = law.update(state, _sample(0.0))
    np.testing.assert_array_equal(new_state.weights, np.zeros((5, 2)))
    assert new_state.rho == P.initial_rho
    assert new_state.held_t == 0.0


def test_law_records_phi_targets_when_the_rate_is_valid():
    law = make_law(CONFIG)
    state = law.initial_state()
    sample = _sample(0.3, rate_valid=True)
    new_state, _ = law.update(state, sample)
    assert new_state.stack.size == 1
    e = np.array(sample.e)
    A, B = sliding_terms(e, sample.v_r, sample.omega_r, sample.v_r_dot, CONFIG.surface)
    s_dot = sliding_rate(e, np.array(sample.e_dot), sample.v_r, sample.v_r_dot, CONFIG.surface)
    np.testing.assert_allclose(
        new_state.stack.targets[0],
        s_dot - A - B @ np.array(sample.u_applied),
        rtol=1e-13,
        atol=1e-15,
    )
    np.testing.assert_allclose(
        new_state.stack.regressors[0],
        RBFNetwork().features(network_input(e, sample.v_r, sample.omega_r)),
        rtol=1e-15,
        atol=0,
    )


def test_smc_law_uses_the_gradient_law_15():
    config = CONFIG.replace(controller=P.replace(law="smc"))
    law = make_law(config)
    assert isinstance(law, NeuroAdaptiveSMC) and not law.concurrent
    state = _state_with(np.random.default_rng(3).uniform(0, 1, (6, 5)), np.random.default_rng(4))
    new_state, _ = law.update(state, _sample(1.4, rate_valid=True))
    np.testing.assert_allclose(
        new_state.weights,
        gradient_step(state.weights, state.held_psi, state.held_s, P.gamma1, 0.4),
        rtol=1e-13,
        atol=1e-15,
    )
    assert new_state.stack is state.stack  # (15) keeps no history


def test_kanayama_law():
    law = KanayamaController(kx=1.0, ky=4.0, ktheta=4.0)
    sample = _sample(2.0)
    _, u = law.update(law.initial_state(), sample)
    x, y, th = sample.e
    np.testing.assert_allclose(
        u, [0.35 * math.cos(th) + x, 0.6 + 0.35 * (4 * y + 4 * math.sin(th))], rtol=1e-14, atol=0
    )
    config = CONFIG.replace(controller=P.replace(law="kanayama", kanayama_kx=2.0))
    assert make_law(config) == KanayamaController(2.0, 4.0, 4.0)


def test_make_law_refuses_unknown_law():
    with pytest.raises(ConfigError, match=r"controller\.law"):
        make_law(SimpleNamespace(controller=SimpleNamespace(law="pid")))


@pytest.mark.parametrize(
    "args, exc, match",
    [
        ({"law": "pid"}, ConfigError, "controller.law"),
        ({"K": 0.0}, ConfigError, "controller.K"),
        ({"sigma": -0.1}, ConfigError, "controller.sigma"),
        ({"history_capacity": 3}, ConfigError, "controller.history_capacity"),
        ({"rbf_centres": ()}, ConfigError, "controller.rbf_centres"),
    ],
)
def test_controller_config_refuses(args, exc, match):
    with pytest.raises(exc, match=match):
        ControllerConfig(**args)


def test_concurrent_learning_step_uses_the_decomposition_it_is_given():
    # A decomposition of M = 0 (no decay): Ŵ(Δ) = W + Δ G with G = γ1 (Ψ sᵀ + ZᵀΦ), whatever the stack says.
    rng = np.random.default_rng(4)
    W, psi, s, regressors, targets = _random_problem(rng, 3, 4)
    zero = (np.zeros(3), np.eye(3))
    got = concurrent_learning_step(W, psi, s, regressors, targets, 0.8, 0.0, 0.5, decomposition=zero)
    G = 0.8 * (np.outer(psi, s) + regressors.T @ targets)
    np.testing.assert_allclose(got, W + 0.5 * G, rtol=1e-13, atol=1e-15)


def test_a_network_without_neurons_has_nothing_to_learn():
    empty = np.zeros((0, 2))
    got = concurrent_learning_step(empty, np.zeros(0), np.array([0.1, 0.2]), np.zeros((0, 0)), empty, 0.8, 0.0, 1.0)
    assert got.shape == (0, 2)
