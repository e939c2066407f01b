"""Both receivers' entries, written for mutants that survived the 2026-12-20 run.

The plant's rule for commands and the controller's accept, driven directly (the runtime calls
them in the distributed runs, which the unit tests do not start).
"""

from __future__ import annotations

import math

from ncs.config.build import make_law, make_plant
from ncs.config.loading import load_config
from ncs.loop.controller_side import CommandOut, ControllerSide, Grid
from ncs.loop.plant_side import PlantSide
from tests.test_loop import CONFIG, Measurement, _sample_at


def test_the_plant_refuses_a_command_for_a_measurement_not_sent_or_a_sample_not_taken() -> None:
    side = PlantSide(make_plant(CONFIG, 1), CONFIG.n_samples)       # a time trigger: every sample is sent
    assert side.implausible(CommandOut(0, 0, 0, (0.1, 0.0))) == "answers measurement 0, of 0 sent"
    assert side.sample() is not None                                 # sample 0 taken and sent, in progress
    assert side.implausible(CommandOut(0, 0, 0, (0.1, 0.0))) is None
    assert side.implausible(CommandOut(0, 1, 0, (0.1, 0.0))) == "answers measurement 1, of 1 sent"
    assert side.implausible(CommandOut(0, 0, 1, (0.1, 0.0))) == "answers sample 1, at sample 0"
    assert side.implausible(CommandOut(0, 0, 0, (1e3, -1e3))) is None  # at the bound
    for u in ((0.0, 1001.0), (-1001.0, 0.0), (math.nan, 0.0), (0.0, -math.inf)):
        assert side.implausible(CommandOut(0, 0, 0, u)) == "asks for u beyond ±1000"
    side.finish_interval(lambda *row: None)                           # between samples: k is the next one, 1
    assert side.k == 1
    assert side.implausible(CommandOut(0, 0, 1, (0.1, 0.0))) is None
    assert side.implausible(CommandOut(0, 0, 2, (0.1, 0.0))) == "answers sample 2, at sample 1"


def test_the_controller_counts_each_implausible_measurement_once_and_answers_none() -> None:
    side = ControllerSide(make_law(CONFIG), Grid(0.01, 10))
    for count in (1, 2):
        assert side.accept(0.0, Measurement(1, 0, _sample_at(0, 0.0))) is None   # seq 1 at sample 0
        assert side.last_refusal == "measurement 1 at sample 0: expected 0 ≤ seq ≤ k"
        assert side.receiver == {"received": 0, "used": 0, "stale": 0, "rejected": count}
    command = side.accept(0.002, Measurement(0, 0, _sample_at(0, 0.0)))
    assert side.last_refusal is None
    assert (command.seq, command.meas_seq, command.k) == (0, 0, 0)
    assert side.receiver == {"received": 1, "used": 1, "stale": 0, "rejected": 2}


def test_the_plant_counts_each_implausible_command_once_and_a_latched_stop_obeys_none() -> None:
    side = PlantSide(make_plant(CONFIG, 1), CONFIG.n_samples)
    side.sample()                                                     # measurement 0 of sample 0 sent
    for count in (1, 2):
        assert side.accept_command(0.001, CommandOut(0, 1, 0, (0.1, 0.0))) is False  # measurement 1 not sent
        assert side.receiver == {"received": 0, "applied": 0, "stale": 0, "rejected": count}
    assert side.accept_command(0.002, CommandOut(0, 0, 0, (0.1, 0.0))) is True
    assert side.receiver == {"received": 1, "applied": 0, "stale": 0, "rejected": 2}
    side.failsafe(0.003, (0.0, 0.0), latch=True)
    assert side.accept_command(0.004, CommandOut(1, 0, 0, (0.1, 0.0))) is True       # taken, and ignored
    assert side.accept_command(0.004, CommandOut(2, 1, 0, (0.1, 0.0))) is True       # even an implausible one
    assert side.receiver == {"received": 1, "applied": 0, "stale": 0, "rejected": 2}


def test_the_plant_counts_each_command_beyond_an_actuator_limit() -> None:
    config = load_config(None, ["duration=0.05", 'trigger.kind="time"', "plant.v_limit=0.5", "plant.w_limit=1.0"])
    side = PlantSide(make_plant(config, 1), config.n_samples)
    side.sample()
    # At the limits: not saturated; beyond v, beyond ω, beyond both: one each.
    for seq, u, saturated in [(0, (0.5, -1.0), 0), (1, (0.6, 0.0), 1), (2, (0.0, -1.5), 2), (3, (-0.7, 2.0), 3)]:
        assert side.accept_command(0.001, CommandOut(seq, 0, 0, u)) is True
        assert side.saturated == saturated
    unlimited = PlantSide(make_plant(CONFIG, 1), CONFIG.n_samples)
    unlimited.sample()
    unlimited.accept_command(0.001, CommandOut(0, 0, 0, (900.0, -900.0)))
    assert unlimited.saturated == 0


def test_failsafes_at_one_instant_apply_in_arrival_order_with_a_command_received_between_them() -> None:
    side = PlantSide(make_plant(CONFIG, 1), CONFIG.n_samples)
    rows: list = []
    side.sample()                                                      # sample 0; its interval ends at 0.01
    side.failsafe(0.005, (0.3, 0.0))
    assert side.accept_command(0.015, CommandOut(0, 0, 0, (0.2, 0.2)))  # due in the next interval
    side.failsafe(0.005, (0.1, 0.0))                                  # the later failsafe of the instant wins
    side.finish_interval(lambda q, outcome, u: rows.append(u))
    assert rows == [(0.1, 0.0)]
