"""The loop's two sides and its clocks (ncs.loop), against hand-built expectations.

The plant's expectations are built by driving :class:`~ncs.plant.robot.RobotPlant` step by
step by hand (advance to the instant, apply, advance on), the schedule written out here
rather than taken from the code under test.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import pytest

from ncs.config.build import make_law, make_plant
from ncs.config.loading import load_config
from ncs.loop.clock import WallClock, drive
from ncs.loop.controller_side import ControllerSide
from ncs.loop.plant_side import PlantSide, plant_process

CONFIG = load_config(None, ["duration=0.05", 'trigger.kind="time"'])


class Command(NamedTuple):
    seq: int
    meas_seq: int
    k: int
    u: tuple[float, float]


class Measurement(NamedTuple):
    seq: int
    k: int
    sample: object


def rows_of(side: PlantSide):
    rows = []
    return rows, lambda q, outcome, u: rows.append((q, outcome.sample.k, u))


def test_a_command_takes_effect_at_its_instant_between_samples() -> None:
    side = PlantSide(make_plant(CONFIG, 0), CONFIG.n_samples)
    rows, record = rows_of(side)
    body = plant_process(side, lambda message: None, record)
    assert next(body) == pytest.approx(0.01)
    side.receive_command(0.004, Command(0, 0, 0, (0.3, 0.1)))
    next(body)  # finishes sample 0, samples 1
    # By hand: hold (0, 0) up to 4 ms, then (0.3, 0.1) up to t_1.
    plant = make_plant(CONFIG, 0)
    state = plant.initial_state()
    state, _ = plant.sample(state)
    state = plant.advance(state, 0.004)
    state = plant.apply(state, (0.3, 0.1))
    state = plant.advance(state, 0.01)
    assert rows == [(plant.initial_state().q, 0, (0.3, 0.1))]
    assert side.state.q == state.q
    assert side.receiver["applied"] == 1
    assert side.aoi_ms == [pytest.approx(4.0)]


def test_a_command_due_after_the_interval_waits_for_the_next_one() -> None:
    side = PlantSide(make_plant(CONFIG, 0), CONFIG.n_samples)
    rows, record = rows_of(side)
    body = plant_process(side, lambda message: None, record)
    next(body)
    side.receive_command(0.01, Command(0, 0, 0, (0.3, 0.0)))  # due exactly at t_1: not before it
    next(body)
    next(body)
    assert [u for _, _, u in rows] == [(0.0, 0.0), (0.3, 0.0)]


@pytest.mark.parametrize(("meas_seqs", "applied", "stale"), [
    ((0, 1, 2), 3, 0),
    ((0, 0), 1, 1),        # a duplicated copy is stale (<=, not <)
    ((3, 1, 2, 4), 2, 2),  # older answers than one applied are stale
])
def test_the_plants_stale_rule(meas_seqs: tuple[int, ...], applied: int, stale: int) -> None:
    side = PlantSide(make_plant(CONFIG, 0), CONFIG.n_samples)
    body = plant_process(side, lambda message: None, lambda *row: None)
    next(body)
    for i, meas_seq in enumerate(meas_seqs):
        side.receive_command(0.001 * (i + 1), Command(i, meas_seq, 0, (0.1 * i, 0.0)))
    next(body)
    assert side.receiver == {"received": len(meas_seqs), "applied": applied, "stale": stale, "rejected": 0}


def test_only_commands_due_by_the_last_sample_apply_after_it() -> None:
    config = load_config(None, ["duration=0.01", 'trigger.kind="time"'])
    side = PlantSide(make_plant(config, 0), config.n_samples)
    rows, record = rows_of(side)
    body = plant_process(side, lambda message: None, record)
    next(body)
    next(body)  # sample 1 (the last one, t = 0.01)
    side.receive_command(0.01, Command(0, 0, 0, (0.2, 0.0)))
    side.receive_command(0.015, Command(1, 1, 1, (0.4, 0.0)))
    with pytest.raises(StopIteration):
        next(body)
    assert rows[-1][2] == (0.2, 0.0)
    assert side.receiver["applied"] == 1


@pytest.mark.parametrize(("seqs", "used", "stale"), [
    ((0, 1, 2), 3, 0),
    ((0, 0, 1), 2, 1),     # a duplicate
    ((2, 0, 1, 3), 2, 2),  # overtaken ones
])
def test_the_controllers_stale_rule(seqs: tuple[int, ...], used: int, stale: int) -> None:
    side = ControllerSide(make_law(CONFIG))
    plant = make_plant(CONFIG, 0)
    _, outcome = plant.sample(plant.initial_state())
    answers = [side.receive(0.0, Measurement(seq, 0, outcome.sample)) for seq in seqs]
    assert (side.receiver["received"], side.receiver["used"], side.receiver["stale"]) == (len(seqs), used, stale)
    assert [a is not None for a in answers].count(True) == used == side.commands_sent == len(side.updates)
    # Commands are numbered in the order sent and name the measurement they answer.
    sent = [a for a in answers if a is not None]
    assert [a.seq for a in sent] == list(range(used))


def test_the_wall_clock_skips_instants_after_the_last_and_measures_lateness() -> None:
    taken: list[float] = []
    # An origin one second ago: every deadline has passed, so nothing sleeps.
    clock = WallClock(time.time_ns() - 1_000_000_000, taken.append, t_last=0.5)
    drive(iter([0.0, 0.25, 0.5, 0.75]), clock)
    assert len(clock.lateness_ms) == 3
    assert all(late > 490.0 for late in clock.lateness_ms)
    assert taken == [0.0, 0.0, 0.0]


class FakeWall:
    """A wall clock for :class:`WallClock` that moves only when it is waited on: a sleep wakes
    ``late_ns`` after its timeout, a spin round (``take_in(0)``) takes ``spin_ns``."""

    def __init__(self, late_ns: int = 200_000, spin_ns: int = 10_000) -> None:
        self.ns, self.late_ns, self.spin_ns = 0, late_ns, spin_ns
        self.naps: list[float] = []
        self.spins = 0

    def take_in(self, timeout_s: float) -> None:
        if timeout_s > 0:
            self.naps.append(timeout_s)
            self.ns += round(timeout_s * 1e9) + self.late_ns
        else:
            self.spins += 1
            self.ns += self.spin_ns


def test_the_wall_clock_naps_once_per_sample_and_spins_only_its_last_stretch() -> None:
    # Each wake-up and each spun microsecond cost CPU that a fleet's processes share: a 10-ms
    # period takes one nap, which ends SPIN_S before the deadline, and then spins to it.
    wall = FakeWall()
    clock = WallClock(0, wall.take_in, now_ns=lambda: wall.ns)
    drive(iter([0.01 * k for k in range(1, 101)]), clock)
    assert len(wall.naps) == 100
    assert max(wall.naps) <= 0.01 - WallClock.SPIN_S + 1e-12
    spun_s = wall.spins * wall.spin_ns / 1e9
    assert spun_s <= 100 * (WallClock.SPIN_S - wall.late_ns / 1e9 + 2 * wall.spin_ns / 1e9)
    assert max(clock.lateness_ms) < wall.spin_ns / 1e6  # within one spin round of every deadline
    assert min(clock.lateness_ms) >= 0.0


def test_the_wall_clock_naps_at_most_nap_s_so_its_caller_watches_a_long_period() -> None:
    wall = FakeWall(late_ns=0)
    clock = WallClock(0, wall.take_in, now_ns=lambda: wall.ns)
    clock.wait_until(0.1)
    assert max(wall.naps) <= WallClock.NAP_S
    assert len(wall.naps) == math.ceil((0.1 - WallClock.SPIN_S) / WallClock.NAP_S)
    assert sum(wall.naps) == pytest.approx(0.1 - WallClock.SPIN_S, abs=1e-9)


def test_the_controller_measures_the_age_of_each_measurement_it_uses() -> None:
    side = ControllerSide(make_law(CONFIG))
    plant = make_plant(CONFIG, 0)
    state, _ = plant.sample(plant.initial_state())
    state = plant.advance(state, 0.01)
    _, outcome = plant.sample(state)  # sampled at t = 0.01
    side.receive(0.03, Measurement(0, 1, outcome.sample))
    side.receive(0.05, Measurement(0, 1, outcome.sample))  # stale: not used, not aged
    assert side.aoi_ms == [pytest.approx(20.0, abs=1e-9)]


def test_the_plant_measures_the_age_of_each_command_it_applies() -> None:
    side = PlantSide(make_plant(CONFIG, 0), CONFIG.n_samples)
    body = plant_process(side, lambda message: None, lambda *row: None)
    next(body)
    next(body)  # sample 1 at t = 0.01
    side.receive_command(0.013, Command(0, 1, 1, (0.1, 0.0)))  # answers sample 1, applied 3 ms after it
    side.receive_command(0.016, Command(1, 1, 1, (0.1, 0.0)))  # its duplicate: stale, not aged
    next(body)
    assert side.aoi_ms == [pytest.approx(3.0, abs=1e-9)]


def test_the_sample_index_between_and_during_samples() -> None:
    side = PlantSide(make_plant(CONFIG, 0), CONFIG.n_samples)
    assert (side.k, side.state.k) == (0, 0)
    side.sample()
    assert (side.k, side.state.k) == (0, 1)  # sample 0 in progress
    side.finish_interval(lambda *row: None)
    assert (side.k, side.state.k) == (1, 1)


def test_a_body_on_a_side_that_has_sampled_runs_the_rest_and_stops_at_the_last_sample() -> None:
    side = PlantSide(make_plant(CONFIG, 0), CONFIG.n_samples)
    rows, record = rows_of(side)
    side.sample()
    side.finish_interval(record)  # sample 0 by hand
    sent = []
    list(plant_process(side, sent.append, record))
    assert [k for _, k, _ in rows] == list(range(CONFIG.n_samples))
    assert [m.k for m in sent] == list(range(1, CONFIG.n_samples))
    # After the last sample nothing is integrated: the run ends at t_N, not at t_{N+1}.
    assert side.state.t == pytest.approx((CONFIG.n_samples - 1) * CONFIG.dt, abs=1e-12)


def test_a_failsafe_holds_its_input_from_its_instant_and_a_latched_one_refuses_every_command() -> None:
    side = PlantSide(make_plant(CONFIG, 0), CONFIG.n_samples)
    rows, record = rows_of(side)
    body = plant_process(side, lambda message: None, record)
    next(body)
    side.receive_command(0.002, Command(0, 0, 0, (0.3, 0.1)))
    side.failsafe(0.006, (0.0, 0.0))                       # hold zero from 6 ms on
    side.failsafe(0.007, None)                             # None: keep what is held, nothing queued
    next(body)
    # By hand: (0, 0) to 2 ms, (0.3, 0.1) to 6 ms, then zero to t_1.
    plant = make_plant(CONFIG, 0)
    state, _ = plant.sample(plant.initial_state())
    for instant, u in ((0.002, (0.3, 0.1)), (0.006, (0.0, 0.0))):
        state = plant.apply(plant.advance(state, instant), u)
    state = plant.advance(state, 0.01)
    assert rows == [(plant.initial_state().q, 0, (0.0, 0.0))] and side.state.q == state.q
    assert not side.latched and side.receiver["applied"] == 1  # a failsafe is no command applied
    assert side.accept_command(0.012, Command(1, 5, 1, (0.2, 0.0))) is False  # measurement 5 not sent yet
    side.failsafe(0.013, (0.0, 0.0), latch=True)           # an emergency stop
    assert side.latched
    assert side.accept_command(0.014, Command(1, 0, 1, (0.5, 0.5))) is True  # taken, obeyed by no one
    next(body)
    assert rows[-1][2] == (0.0, 0.0)
    assert side.receiver == {"received": 1, "applied": 1, "stale": 0, "rejected": 1}


def test_failsafes_at_one_instant_apply_in_arrival_order_and_before_a_command_of_that_instant() -> None:
    side = PlantSide(make_plant(CONFIG, 0), CONFIG.n_samples)
    rows, record = rows_of(side)
    body = plant_process(side, lambda message: None, record)
    next(body)
    side.failsafe(0.003, (0.3, 0.0))
    side.failsafe(0.003, (0.0, 0.0))  # the later one is applied last: it holds
    next(body)
    assert rows[-1][2] == (0.0, 0.0)
    side.failsafe(0.015, (0.0, 0.0))
    side.receive_command(0.015, Command(0, 0, 1, (0.2, 0.1)))  # at the failsafe's instant: the command wins
    next(body)
    assert rows[-1][2] == (0.2, 0.1) and side.receiver["applied"] == 1


def _sample_at(k: int, t: float):
    from ncs.core.signals import SensorSample

    return SensorSample(k, t, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), True, 0.3, 0.1, 0.0, (0.0, 0.0))


@pytest.mark.parametrize(("seq", "k", "t", "why"), [
    (0, 9, 9 * 0.01, None),                                                  # the last sample of 10
    (0, 10, 10 * 0.01, "sample 10 at t = 0.1: expected t = k·dt within the run"),  # past the run
    (0, 2, 0.025, "sample 2 at t = 0.025: expected t = k·dt within the run"),  # off the grid
    (2, 3, 3 * 0.01, None),  # the last one used again, at an earlier sample: not ahead (stale, later)
    (9, 6, 6 * 0.01, "measurement 9 at sample 6: expected 0 ≤ seq ≤ k"),
    (4, 6, 6 * 0.01, "measurement 4 at sample 6: ran ahead of the samples since 2"),  # 2 more seqs in 1 sample
])
def test_the_controllers_plausibility_rule_on_a_grid(seq: int, k: int, t: float, why: str | None) -> None:
    from ncs.loop.controller_side import Grid

    side = ControllerSide(make_law(CONFIG), Grid(0.01, 10))
    side._last_used, side._last_k = 2, 5  # measurement 2 at sample 5 was the last one used
    assert side.implausible(Measurement(seq, k, _sample_at(k, t))) == why


def test_a_value_at_the_measurement_bound_is_plausible_and_beyond_it_not() -> None:
    from ncs.core.signals import SensorSample
    from ncs.loop.controller_side import MEASUREMENT_BOUND

    side = ControllerSide(make_law(CONFIG))
    for value, why in ((MEASUREMENT_BOUND, None), (-MEASUREMENT_BOUND, None),
                       (math.nextafter(MEASUREMENT_BOUND, math.inf), f"a value beyond ±{MEASUREMENT_BOUND:g}")):
        sample = SensorSample(0, 0.0, (value, 0.0, 0.0), (0.0, 0.0, 0.0), True, 0.3, 0.1, 0.0, (0.0, 0.0))
        assert side.implausible(Measurement(0, 0, sample)) == why
