"""The lockstep relay's state after an answer and after an Advance, written for mutants that survived
the 2026-12-20 run. Driven as tests/test_relay_process.py drives it (scripted links, a stand-in runtime).
"""

from __future__ import annotations

import types

import pytest

from ncs.core.errors import ProcessFailure
from ncs.network.wire import Ack, Advance, encode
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
