"""Batched RK4 over a fleet's robots (plant/batch.py): the scalar integration's floats, to the bit.

The in-process fleet integrates its robots together (loop/fleet.py, ``finish_together``); every
robot must still be the single robot's loop exactly, which tests/test_fleet.py checks end to end
with batching forced on small fleets. Here the integrator itself is held to
:meth:`RobotPlant.advance` on states far from any run: large and negative angles, angles a hair
from the wrap, partial intervals of several lengths in one call, skid on and off, overridden
substeps.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
import pytest

from ncs.config.build import make_plant
from ncs.config.loading import load_config
from ncs.core.errors import DivergenceError
from ncs.loop.plant_side import PlantSide
from ncs.plant import batch
from ncs.plant.batch import BatchIntegrator
from ncs.plant.disturbances import no_disturbances
from ncs.plant.kinematics import PlantParams

ROBOTS = 7


def fleet_plants(*sets: str, robots: int = ROBOTS):
    config = load_config(None, ["duration=6.0", f"fleet.robots={robots}", *sets])
    return config, [make_plant(config.robot_scenario(robot), 5, robot) for robot in range(robots)]


def bits(state) -> bytes:
    """A state's floats as bytes: −0.0 is not 0.0 here."""
    return np.array([*state.q, state.t, *state.u]).tobytes()


def random_items(plants, rng, dt):
    """(robot, state, t_end) for robots 1.. with a random posture, input and (partial) interval."""
    items = []
    for robot, plant in enumerate(plants[1:], start=1):
        state = plant.initial_state()
        t0 = float(rng.uniform(0.0, 50.0))
        theta = float(rng.choice([rng.uniform(-40.0, 40.0), math.pi * rng.choice([-3, -1, 1, 5]) + 1e-15]))
        q = (float(rng.normal(0.0, 2.0)), float(rng.normal(0.0, 2.0)), theta)
        state = plant.apply(state._replace(t=t0, q=q), (float(rng.uniform(-1, 1)), float(rng.uniform(-2, 2))))
        span = float(rng.choice([dt, dt, rng.uniform(0.0, dt), rng.uniform(dt, 3 * dt)]))
        items.append((robot, state, t0 + span))
    return items


def test_numpy_agrees_with_the_math_module_here():
    # Without this every robot is stepped alone and the tests below would hold vacuously.
    assert batch.agrees()


@pytest.mark.parametrize("sets", [[], ["disturbance.skid_gain=0.0"], ["fleet.robot.r3.plant.substeps=5"],
                                  ["disturbance.n_tones=1", "disturbance.dv_amplitude=0.0"]],
                         ids=["paper", "no skid", "one robot's substeps", "one tone"])
def test_batched_integration_is_robot_by_robot_integration_to_the_bit(sets):
    config, plants = fleet_plants(*sets)
    integrator = BatchIntegrator(plants, min_batch=2)
    rng = np.random.default_rng(11)
    batched = 0
    for _ in range(40):
        items = random_items(plants, rng, config.dt)
        done = integrator.advance(items)
        for robot, state, t_end in items:
            alone = plants[robot].advance(state, t_end)
            if robot in done:
                assert bits(done[robot]) == bits(alone) and done[robot][:2] == alone[:2]
        batched += len(done)
    assert batched >= 20 * (ROBOTS - 1)  # most robots batch (one alone in its step count is left out)


def test_a_robot_alone_in_its_form_or_in_its_step_count_is_left_to_the_scalar_code():
    _, plants = fleet_plants("fleet.robot.r2.reference.kind=\"circle\"")
    integrator = BatchIntegrator(plants, min_batch=2)
    state = plants[1].apply(plants[1].initial_state(), (0.3, 0.1))
    assert integrator.member[0] is None and integrator.member[2] is None  # the ellipse; the circle
    items = [(robot, plants[robot].apply(plants[robot].initial_state(), (0.3, 0.1)), 0.01) for robot in range(ROBOTS)]
    items[4] = (4, items[4][1], 0.025)  # three steps where the others take two
    done = integrator.advance(items)
    assert sorted(done) == [1, 3, 5, 6]
    assert bits(done[1]) == bits(plants[1].advance(state, 0.01))


def test_a_non_finite_result_is_left_to_the_scalar_code_which_raises():
    _, plants = fleet_plants()
    integrator = BatchIntegrator(plants, min_batch=2)
    items = [(robot, plants[robot].apply(plants[robot].initial_state(), (0.3, 0.1)), 0.01) for robot in range(ROBOTS)]
    robot, state, t_end = items[3]
    items[3] = (robot, state._replace(q=(state.q[0], state.q[1], math.inf)), t_end)
    done = integrator.advance(items)
    assert 3 not in done and len(done) == ROBOTS - 2
    with pytest.raises(DivergenceError, match="expected a finite posture"):
        plants[3].advance(items[3][1], t_end)


def test_the_right_hand_side_over_robots_is_each_robots_own_to_the_bit():
    # q̇ itself, where the integration's rounding cannot hide an ulp of μ: at v = 0, ẋ is μ sin θ,
    # and next to the reference sin²θ_e outweighs 0.1|x_e y_e| in μ.
    _, plants = fleet_plants()
    integrator = BatchIntegrator(plants, min_batch=2)
    family = integrator.member[1][0]
    constants = family.constants(list(range(ROBOTS - 1)))
    rng = np.random.default_rng(4)
    m = ROBOTS - 1
    for _ in range(300):
        t = rng.uniform(0.0, 50.0, (1, m))
        near = np.array([plant.params._rhs.posture(float(t[0, row])) for row, plant in enumerate(plants[1:])]).T
        q = near + np.vstack([rng.normal(0.0, 1e-3, m), rng.normal(0.0, 1e-3, m), rng.uniform(-30.0, 30.0, m)])
        u = np.vstack([np.zeros(m), rng.uniform(-2.0, 2.0, m)])
        rates = family.rates(constants, family.terms(constants, t, u[0], u[1]), 0, q, np.empty_like(q))
        for row, plant in enumerate(plants[1:]):
            rhs = plant.params._rhs
            alone = rhs.rates(rhs.at(float(t[0, row]), 0.0, float(u[1, row])), *q[:, row].tolist())
            assert tuple(rates[:, row].tolist()) == alone


def test_the_wrap_over_robots_is_wrap_angle_to_the_bit_next_to_odd_multiples_of_pi():
    from ncs.plant.posture import wrap_angle

    odd = np.array([k * math.pi for k in (-7, -5, -3, -1, 1, 3, 5, 7, 101)])
    angles = np.concatenate([np.nextafter(odd, np.inf), odd, np.nextafter(odd, -np.inf),
                             np.random.default_rng(2).uniform(-100.0, 100.0, 200)])
    assert batch._wrap(angles).tolist() == [wrap_angle(a) for a in angles.tolist()]


def test_robots_without_tones_integrate_together_too():
    # The unperturbed plant: every multisine is its bias alone.
    _, plants = fleet_plants()
    plants = [dataclasses.replace(p, params=PlantParams(p.params.reference, no_disturbances())) for p in plants]
    integrator = BatchIntegrator(plants, min_batch=2)
    items = random_items(plants, np.random.default_rng(8), 0.01)
    items = [(robot, state, state.t + 0.01) for robot, state, _ in items]
    done = integrator.advance(items)
    assert len(done) == ROBOTS - 1
    for robot, state, t_end in items:
        assert bits(done[robot]) == bits(plants[robot].advance(state, t_end))


def test_a_robot_listed_twice_is_refused_and_times_not_finite_are_left_alone():
    _, plants = fleet_plants()
    integrator = BatchIntegrator(plants, min_batch=2)
    items = [(robot, plants[robot].apply(plants[robot].initial_state(), (0.3, 0.1)), 0.01) for robot in range(ROBOTS)]
    with pytest.raises(ValueError, match="expected each robot once, got robot 1 twice"):
        integrator.advance([items[1], *items[1:]])
    odd = [(2, items[2][1], math.nan), (3, items[3][1], math.inf), (4, items[4][1]._replace(t=-math.inf), 0.01)]
    done = integrator.advance([items[1], *odd, items[5], items[6]])
    assert sorted(done) == [1, 5, 6]


class Command(NamedTuple):
    seq: int
    meas_seq: int
    k: int
    u: tuple[float, float]


def test_a_sample_settles_once_and_is_integrated_before_the_next():
    config = load_config(None, ["duration=1.0"])
    side = PlantSide(make_plant(config, 0), config.n_samples)
    side.sample()
    assert side.accept_command(0.005, Command(0, 0, 0, (0.3, 0.1)))
    rows = []
    settled = side.settle(lambda *row: rows.append(row))
    assert settled.u == (0.3, 0.1) and settled.t == 0.005 and len(rows) == 1
    with pytest.raises(RuntimeError, match=r"settle: expected a sample in progress .* got one settled already"):
        side.settle(lambda *row: rows.append(row))
    with pytest.raises(RuntimeError, match="sample: expected the last interval finished"):
        side.sample()
    side.finish_interval(lambda *row: rows.append(row))  # integrates the settled state, records nothing more
    assert len(rows) == 1 and side.state.t == config.dt and side.receiver["applied"] == 1
    assert bits(side.state) == bits(side.plant.advance(settled, config.dt))
    side.finish_interval(lambda *row: rows.append(row))  # finished: nothing to do
    side.sample()
    assert len(rows) == 1 and side.k == 1
