"""Every per-link counter against a scripted sequence of fates counted by hand.

The script offers six 100-byte messages to one link at t = 0, 0.1, …, 0.5 s:

    seq  fate                          delivered at
    0    delay 50 ms                   0.05
    1    delay 300 ms (overtaken)      0.40
    2    duplicated: 10 ms and 20 ms   0.21, 0.22
    3    lost                          –
    4    delay 10 ms, one bit flipped  0.41
    5    delay 10 s                    (after the run: in flight)

In delivery order the sequence numbers are 0, 2, 2, 1, 4: one delivery (seq 1) comes after a
larger one, so one is reordered; the second copy of seq 2 is a duplicate, not a reorder.
"""

from __future__ import annotations

import pytest

from ncs.network.eventqueue import EventQueue
from ncs.network.links import Fate

SCRIPT = [
    Fate(0, (0.05,)),
    Fate(1, (0.3,)),
    Fate(2, (0.01, 0.02), duplicated=True),
    Fate(3, (), cause="loss"),
    Fate(4, (0.01,), corrupt_bits=(3,)),
    Fate(5, (10.0,)),
]


class ScriptedLink:
    def __init__(self, fates: list[Fate]) -> None:
        self.fates = list(fates)

    def offer(self, t_send: float, size: int) -> Fate:
        return self.fates.pop(0)

    def describe(self) -> str:
        return "scripted"


class Message:
    def __init__(self, seq: int) -> None:
        self.seq = seq


def run_script() -> tuple[EventQueue, list[tuple[float, int]]]:
    queue = EventQueue({"uplink": ScriptedLink(SCRIPT), "downlink": ScriptedLink([])})
    for seq in range(6):
        queue.offer("uplink", 0.1 * seq, Message(seq), 100)
    deliveries = []
    while (delivery := queue.next_delivery(1.0)) is not None:
        deliveries.append((round(delivery.t_deliver, 9), delivery.message.seq))
    return queue, deliveries


def test_deliveries_come_in_time_order() -> None:
    _, deliveries = run_script()
    assert deliveries == [(0.05, 0), (0.21, 2), (0.22, 2), (0.4, 1), (0.41, 4)]


def test_every_link_counter_equals_the_hand_count() -> None:
    queue, _ = run_script()
    report = queue.report()["uplink"]
    assert {k: v for k, v in report.items() if k != "queue_delay_ms"} == {
        "sent": 6,
        "delivered": 5,          # copies: 0, 2, 2, 1, 4
        "dropped": 1,            # seq 3
        "duplicated": 1,         # the second copy of seq 2
        "reordered": 1,          # seq 1 after seq 2; the duplicate of 2 is not a reorder
        "corrupted": 1,          # seq 4
        "rejected": 0,
        "bytes": 600,
        "bytes_delivered": 500,
        "in_flight": 1,          # seq 5: 6 offered + 1 duplicate − 1 dropped − 5 delivered
        "drops_by_cause": {"loss": 1, "corruption": 1},
    }
    # A link that was offered nothing spent no time queueing.
    assert queue.report()["downlink"] == {
        "sent": 0, "delivered": 0, "dropped": 0, "duplicated": 0, "reordered": 0, "corrupted": 0, "rejected": 0,
        "bytes": 0, "in_flight": 0, "bytes_delivered": 0, "drops_by_cause": {},
        "queue_delay_ms": {"mean": 0.0, "max": 0.0}}


def test_the_horizon_is_the_earliest_event_still_held() -> None:
    queue, _ = run_script()
    assert queue.horizon == 0.5 + 10.0


def test_a_queue_needs_both_links() -> None:
    with pytest.raises(ValueError, match=r"^links: expected uplink and downlink, got \['uplink'\]$"):
        EventQueue({"uplink": ScriptedLink([])})


def test_a_delivery_due_at_the_bound_waits_for_the_next_window_and_copies_are_numbered() -> None:
    queue = EventQueue({"uplink": ScriptedLink([Fate(0, (0.25, 0.5), duplicated=True)]),
                        "downlink": ScriptedLink([])})
    queue.offer("uplink", 0.0, Message(0), 100)
    assert queue.next_delivery(0.25) is None  # due at 0.25: not before it
    first = queue.next_delivery(0.5)
    assert (first.t_deliver, first.copy) == (0.25, 0)
    assert queue.next_delivery(0.5) is None
    second = queue.next_delivery(0.75)
    assert (second.t_deliver, second.copy, second.message.seq) == (0.5, 1, 0)
