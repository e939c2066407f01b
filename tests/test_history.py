"""The concurrent-learning history stack (controller.history)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ncs.controller.history import HistoryStack, min_singular_value
from ncs.controller.rbfnn import RBFNetwork, network_input


def _sigma_min_svd(regressors: np.ndarray) -> float:
    """r-th singular value of Z = regressorsᵀ (0 while p < r), straight from the SVD."""
    p, r = regressors.shape
    if p < r:
        return 0.0
    return float(np.linalg.svd(regressors, compute_uv=False)[r - 1])


def _full_stack(rng: np.random.Generator, r: int = 5, capacity: int = 6) -> HistoryStack:
    stack = HistoryStack.empty(r, capacity, novelty=0.0)
    while stack.size < capacity:
        stack = stack.record(rng.uniform(0.0, 1.0, r), rng.normal(size=2))
    return stack


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    capacity=st.integers(5, 12),
    novelty=st.floats(0.0, 0.05),
    r=st.integers(2, 6),
)
@pytest.mark.slow
def test_recording_never_lowers_sigma_min(seed, capacity, novelty, r):
    capacity = max(capacity, r)
    rng = np.random.default_rng(seed)
    stack = HistoryStack.empty(r, capacity, novelty)
    previous = stack.sigma_min
    for _ in range(150):
        # a mix of spread-out points and near-repeats of the last offer
        psi = (
            rng.uniform(0.0, 1.0, r)
            if rng.random() < 0.7
            else np.abs(
                (stack.last if stack.last is not None else np.ones(r))
                + rng.normal(scale=0.01, size=r)
            )
        )
        stack = stack.record(psi, rng.normal(size=2))
        assert stack.size <= capacity
        assert stack.regressors.shape == (stack.size, r)
        assert stack.targets.shape == (stack.size, 2)
        current = stack.sigma_min
        assert current >= previous - 1e-12
        np.testing.assert_allclose(current, _sigma_min_svd(stack.regressors), rtol=1e-7, atol=1e-10)
        previous = current
    assert stack.size == capacity  # 150 offers fill any capacity here


def test_recording_rbf_features_of_a_trajectory_raises_sigma_min():
    net = RBFNetwork()
    stack = HistoryStack.empty(5, 10, novelty=0.02)
    history = [stack.sigma_min]
    for t in np.linspace(0.0, 20.0, 400):
        e = np.array([0.8 * np.cos(t), 0.6 * np.sin(1.3 * t), 1.5 * np.sin(0.7 * t)])
        stack = stack.record(
            net.features(network_input(e, 0.4 * np.cos(t), 0.8 * np.sin(t))),
            np.array([np.sin(t), np.cos(t)]),
        )
        history.append(stack.sigma_min)
    assert np.all(np.diff(history) >= -1e-12)
    assert stack.size == 10
    assert history[-1] > 0.0


def test_appends_while_there_is_room():
    stack = HistoryStack.empty(3, 4, novelty=0.0)
    points = [
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 1.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        np.array([1.0, 1.0, 0.0]),
    ]
    for i, psi in enumerate(points):
        stack = stack.record(psi, np.array([i, -i]))
        assert stack.size == i + 1
        np.testing.assert_array_equal(stack.last, psi)
    np.testing.assert_array_equal(stack.regressors, np.array(points))
    np.testing.assert_array_equal(stack.targets, [[0, 0], [1, -1], [2, -2], [3, -3]])


def test_sigma_min_is_zero_until_r_points_then_the_rth_singular_value():
    stack = HistoryStack.empty(3, 5, novelty=0.0)
    stack = stack.record(np.array([1.0, 0.0, 0.0]), np.zeros(2))
    stack = stack.record(np.array([0.0, 2.0, 0.0]), np.zeros(2))
    assert stack.sigma_min == 0.0
    stack = stack.record(np.array([0.0, 0.0, 0.5]), np.zeros(2))
    np.testing.assert_allclose(stack.sigma_min, 0.5, rtol=1e-12, atol=0)
    np.testing.assert_allclose(min_singular_value(np.diag([4.0, 9.0])), 2.0, rtol=1e-12, atol=0)


def test_full_stack_replaces_the_best_column_only_when_sigma_min_rises():
    rng = np.random.default_rng(5)
    replaced = refused = 0
    for _ in range(60):
        stack = _full_stack(rng)
        psi, target = rng.uniform(0.0, 1.0, 5), rng.normal(size=2)
        # brute force over the six one-row replacements
        candidates = []
        for j in range(stack.size):
            swapped = stack.regressors.copy()
            swapped[j] = psi
            candidates.append(_sigma_min_svd(swapped))
        best = int(np.argmax(candidates))
        after = stack.record(psi, target)
        assert after.size == stack.capacity
        if candidates[best] > stack.sigma_min * (1 + 1e-9):
            np.testing.assert_array_equal(after.regressors[best], psi)
            np.testing.assert_array_equal(after.targets[best], target)
            keep = np.arange(stack.size) != best
            np.testing.assert_array_equal(after.regressors[keep], stack.regressors[keep])
            np.testing.assert_array_equal(after.targets[keep], stack.targets[keep])
            np.testing.assert_allclose(after.sigma_min, candidates[best], rtol=1e-7, atol=1e-12)
            assert after.sigma_min > stack.sigma_min
            replaced += 1
        elif candidates[best] < stack.sigma_min * (1 - 1e-9):
            assert after is stack
            refused += 1
    assert replaced > 0 and refused > 0  # both branches exercised


def test_full_stack_replaces_only_to_raise_sigma_min():
    stack = HistoryStack.empty(2, 2, novelty=0.0)
    stack = stack.record(np.array([1.0, 0.0]), np.array([1.0, 1.0]))
    stack = stack.record(np.array([0.0, 0.5]), np.array([2.0, 2.0]))
    np.testing.assert_allclose(stack.sigma_min, 0.5, rtol=1e-12, atol=0)
    # (0.3, 0.3) in place of either row leaves λ_min(Z Zᵀ) < 0.25: refused
    assert stack.record(np.array([0.3, 0.3]), np.zeros(2)) is stack
    # (2, 0) in place of (1, 0) gives diag(4, 0.25): σ_min stays 0.5, equal is not a rise
    assert stack.record(np.array([2.0, 0.0]), np.zeros(2)) is stack
    # (0, 1) in place of (0, 0.5) gives the identity: σ_min rises to 1
    raised = stack.record(np.array([0.0, 1.0]), np.array([9.0, 9.0]))
    np.testing.assert_array_equal(raised.regressors, [[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(raised.targets, [[1.0, 1.0], [9.0, 9.0]])
    np.testing.assert_allclose(raised.sigma_min, 1.0, rtol=1e-12, atol=0)
    # the original is untouched (immutability)
    np.testing.assert_array_equal(stack.regressors, [[1.0, 0.0], [0.0, 0.5]])


@pytest.mark.parametrize(
    "step, recorded",
    [
        (0.0, False),  # exact repeat
        (0.05, False),  # ‖Δ‖²/‖ψ‖ = 0.0025/‖ψ‖ < 0.02
        (0.5, True),  # 0.25/‖ψ‖ ≥ 0.02
    ],
)
def test_novelty_filter_skips_near_duplicates(step, recorded):
    stack = HistoryStack.empty(3, 10, novelty=0.02)
    first = np.array([1.0, 0.5, 0.2])
    stack = stack.record(first, np.zeros(2))
    assert stack.size == 1  # the first point is always novel
    after = stack.record(first + np.array([step, 0.0, 0.0]), np.ones(2))
    assert (after.size == 2) == recorded
    if not recorded:
        assert after is stack


def test_novelty_threshold_is_squared_distance_over_norm():
    first = np.array([1.0, 0.0])
    stack = HistoryStack.empty(2, 10, novelty=0.1).record(first, np.zeros(2))
    # ψ = (1, d): ‖Δ‖²/‖ψ‖ = d²/√(1 + d²); the threshold 0.1 is crossed at d ≈ 0.3179
    assert stack.record(np.array([1.0, 0.31]), np.zeros(2)).size == 1
    assert stack.record(np.array([1.0, 0.33]), np.zeros(2)).size == 2


def test_zero_regressor_is_never_recorded_after_the_first():
    stack = HistoryStack.empty(2, 10, novelty=0.0).record(np.array([1.0, 1.0]), np.zeros(2))
    assert stack.record(np.zeros(2), np.ones(2)) is stack


def test_novelty_is_measured_from_the_last_offer_recorded():
    stack = HistoryStack.empty(2, 10, novelty=0.02)
    a, b = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    stack = stack.record(a, np.zeros(2)).record(b, np.zeros(2))
    # a was recorded before, but the last one is b, so a is novel again
    assert stack.record(a, np.zeros(2)).size == 3


@pytest.mark.parametrize(
    "rows, tol, rank",
    [
        (np.zeros((0, 3)), 1e-6, 0),
        (np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]), 1e-6, 1),
        (np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]), 1e-6, 2),
        (np.eye(3), 1e-6, 3),
        (np.diag([1.0, 1.0, 1e-8]), 1e-6, 2),
        (np.diag([1.0, 1.0, 1e-8]), 1e-9, 3),
    ],
)
def test_rank(rows, tol, rank):
    stack = HistoryStack(rows, np.zeros((rows.shape[0], 2)), capacity=5)
    assert stack.rank(tol) == rank


def test_gram_is_z_z_transpose():
    rng = np.random.default_rng(2)
    stack = _full_stack(rng)
    Z = stack.regressors.T
    np.testing.assert_allclose(stack.gram, Z @ Z.T, rtol=1e-14, atol=1e-15)


def test_empty_stack():
    stack = HistoryStack.empty(5, 10, novelty=0.03)
    assert stack.size == 0
    assert stack.regressors.shape == (0, 5)
    assert stack.targets.shape == (0, 2)
    assert stack.capacity == 10 and stack.novelty == 0.03 and stack.last is None
    assert stack.sigma_min == 0.0


# -- rank, and the decompositions a stack remembers, against matrices written out by hand --------
def diagonal() -> HistoryStack:
    """Z = diag(2, 0.5, 0), a new stack each time (a stack remembers what it computed)."""
    return HistoryStack(np.array([[2.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.0]]), np.zeros((3, 2)), capacity=5)


@pytest.mark.parametrize(("tolerance", "rank"), [(0.1, 2), (0.5, 1), (0.49, 2), (2.0, 0), (1.99, 1)])
def test_rank_counts_singular_values_strictly_above_the_tolerance(tolerance: float, rank: int) -> None:
    # Z = diag(2, 0.5, 0): singular values 2, 0.5, 0
    assert diagonal().rank(tolerance) == rank


def test_rank_is_remembered_per_tolerance() -> None:
    stack = diagonal()
    assert [stack.rank(t) for t in (0.1, 1.0, 0.1, 3.0, 1.0)] == [2, 1, 2, 0, 1]


def test_shifted_gram_eigh_is_of_scale_z_zt_plus_shift_and_remembered_per_pair() -> None:
    stack = diagonal()
    # Z Zᵀ = diag(4, 0.25, 0): scale·ZZᵀ + shift·I is diagonal, its eigenvalues in ascending order
    for scale, shift, eigenvalues in [(1.0, 0.0, [0.0, 0.25, 4.0]), (0.8, 0.01, [0.01, 0.21, 3.21]),
                                      (1.0, 0.0, [0.0, 0.25, 4.0]), (2.0, 1.0, [1.0, 1.5, 9.0])]:
        values, vectors = stack.shifted_gram_eigh(scale, shift)
        np.testing.assert_allclose(values, eigenvalues, rtol=1e-14, atol=1e-15)
        # each eigenvector is a unit axis
        np.testing.assert_allclose(np.abs(vectors), np.eye(3)[:, [2, 1, 0]], rtol=0, atol=1e-15)


def test_a_stacks_concurrent_flow_is_remembered_per_pair_of_gains() -> None:
    # Ψ = 0, empty history, Ŵ(0) = W: with σ' the flow is Ŵ(Δ) = e^{−σ'Δ} W; without, W.
    stack = HistoryStack.empty(3, 5)
    weights = np.arange(6.0).reshape(3, 2)
    psi, s = np.zeros(3), np.array([0.3, -0.2])
    for gamma1, sigma_mod in [(0.8, 0.5), (0.8, 0.0), (0.8, 0.5), (0.8, 2.0)]:
        got = stack.concurrent_flow(gamma1, sigma_mod).step(weights, psi, s, 1.5)
        np.testing.assert_allclose(got, np.exp(-sigma_mod * 1.5) * weights, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize(("last", "recorded"), [
    ((2.0, 1.0), True),    # ‖Ψ − Ψ_last‖²/‖Ψ‖ = 1/2: exactly the novelty, not below it: new enough
    ((2.0, 0.5), False),   # 0.25/2 = 0.125 < 1/2: too close to the last point
])
def test_the_novelty_threshold_is_strict(last: tuple[float, float], recorded: bool) -> None:
    stack = HistoryStack.empty(2, 5, novelty=0.5).record(np.array(last), np.zeros(2))
    after = stack.record(np.array([2.0, 0.0]), np.zeros(2))
    assert after.size == (2 if recorded else 1)


def test_by_default_a_point_two_percent_away_is_new_enough() -> None:
    # From Ψ_last = (1, 0), ‖Ψ − Ψ_last‖²/‖Ψ‖ for a unit Ψ: (0.6, 0.8) gives 0.8 (80 %), recorded;
    # (0.995, 0.0999) about 1 %, skipped.
    stack = HistoryStack.empty(2, 5).record(np.array([1.0, 0.0]), np.zeros(2))
    assert stack.record(np.array([0.6, 0.8]), np.zeros(2)).size == 2
    assert stack.record(np.array([0.995, 0.0999]), np.zeros(2)).size == 1


def test_a_stack_computes_its_decomposition_and_flow_once_per_pair_and_the_flow_uses_that_decomposition() -> None:
    stack = diagonal()
    values, vectors = stack.shifted_gram_eigh(0.8, 0.01)
    assert stack.shifted_gram_eigh(0.8, 0.01)[1] is vectors  # remembered, not recomputed
    flow = stack.concurrent_flow(0.8, 0.01)
    assert stack.concurrent_flow(0.8, 0.01) is flow
    assert flow.basis is vectors  # (20)'s flow is built on the stack's own decomposition
    np.testing.assert_allclose(-flow.neg_rates[:, 0], np.maximum(values, 0.0), rtol=0, atol=0)


def test_a_point_given_as_integers_is_kept_as_floats() -> None:
    stack = HistoryStack.empty(3, 4).record([1, 0, 2], [3, 4])
    assert stack.last.dtype == np.float64 and stack.regressors.dtype == np.float64
    np.testing.assert_array_equal(stack.last, [1.0, 0.0, 2.0])
    np.testing.assert_array_equal(stack.targets, [[3.0, 4.0]])
