"""The lockstep relay's state after an answer and after an Advance, written for mutants that survived
the 2026-12-20 run. Driven as tests/test_relay_process.py drives it (scripted links, a stand-in runtime).
"""

from __future__ import annotations

import types

import pytest

from ncs.core.errors import ProcessFailure, WireError
from ncs.network.wire import Ack, Advance, Measurement, decode, encode
from ncs.runtime.relay import WireGate
from tests.test_relay_process import DOWN, UP, grants, measurement, relay_for


def test_after_an_ack_no_answer_is_owed_so_a_second_ack_is_out_of_place() -> None:
    relay = relay_for("lockstep", UP, DOWN)
    keys = relay.keys
    relay.on_message(keys.uplink_tx, measurement(0, 0))    # m0 delivered at once: its answer is owed
    relay.on_message(keys.ack, encode(Ack(0, 0, 0)))       # answered without a command
    assert relay.failure is None and grants(relay) == [(0.01, float("inf"), 0)]
    relay.on_message(keys.ack, encode(Ack(0, 0, 0)))       # the same answer again: nothing is owed now
    with pytest.raises(ProcessFailure, match=r"^relay: expected an answer to the measurement delivered \(None\), "
                                             r"got an Ack of 0$"):
        raise relay.failure
    assert relay.rejections.by_cause["protocol"] == 1


def test_an_explicit_advance_counts_as_hearing_from_the_plant(monkeypatch) -> None:
    import ncs.runtime.relay as relay_module

    clock = types.SimpleNamespace(now=1000.0)
    monkeypatch.setattr(relay_module, "time", types.SimpleNamespace(monotonic=lambda: clock.now))
    relay = relay_for("lockstep", UP, DOWN)                 # the plant last heard at 1000 s
    clock.now = 1003.0
    relay.on_message(relay.keys.advance, encode(Advance(0, 0, 0.01, 0)))  # nothing to deliver: granted at once
    assert relay.failure is None and grants(relay) == [(0.01, float("inf"), 0)] and not relay.advances
    clock.now = 1006.0                                      # 6 s after the start, 3 s after the advance
    relay._check_silence()
    clock.now = 1007.001                                    # 4.001 s after the advance
    with pytest.raises(ProcessFailure, match=r"^relay: the plant is silent: expected its next step within 4 s, "
                                             r"got nothing$"):
        relay._check_silence()


# -- the gate's rule for measurements ---------------------------------------------------------
def test_a_measurement_of_another_robot_is_refused_by_key_naming_both() -> None:
    gate = WireGate(0, 0.01, None, lockstep=True)
    with pytest.raises(WireError, match=r"^expected robot 0, got 1$") as caught:
        gate.check_measurement(decode(measurement(0, 0, robot=1), Measurement))
    assert caught.value.cause == "key"


def test_a_measurement_seen_before_is_a_replay_and_one_ahead_out_of_range() -> None:
    gate = WireGate(0, 0.01, None, lockstep=True)
    gate.admit("uplink", measurement(0, 0))
    with pytest.raises(WireError, match=r"^expected measurement 1, got 0$") as caught:
        gate.admit("uplink", measurement(0, 0))
    assert caught.value.cause == "replay"
    with pytest.raises(WireError, match=r"^expected measurement 1, got 2$") as caught:
        gate.admit("uplink", measurement(2, 2))
    assert caught.value.cause == "range"


def test_a_second_measurement_of_the_same_sample_is_out_of_range() -> None:
    gate = WireGate(0, 0.01, None, lockstep=True)
    gate.admit("uplink", measurement(0, 1))      # sample 1 (sample 0 lost before the relay)
    with pytest.raises(WireError, match=r"^expected a sample after 1 on the grid, got k = 1$") as caught:
        gate.admit("uplink", measurement(1, 1))  # the next seq, but the same sample
    assert caught.value.cause == "range"
    gate.admit("uplink", measurement(1, 2))      # refused, it moved nothing on
