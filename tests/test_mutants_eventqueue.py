"""EventQueue.peek_delivery and LinkCounters.count_sent, written for mutants that survived the 2026-12-20 run.

The fleet's batching only uses peek_delivery as a shortcut (without it the fleet does the same,
more slowly), so it is tested here on its own, against a scripted link whose one fate is known.
"""

from __future__ import annotations

import pytest

from ncs.network.eventqueue import EventQueue, LinkCounters
from ncs.network.links import Fate
from tests.test_link_counters import Message, ScriptedLink


def test_peek_shows_a_queued_delivery_and_nothing_else_without_handling_it() -> None:
    queue = EventQueue({"uplink": ScriptedLink([Fate(0, (0.25,))]), "downlink": ScriptedLink([])}, robot=3)
    assert queue.peek_delivery() is None                      # nothing queued
    queue.offer("uplink", 0.5, Message(7), 100)
    assert queue.peek_delivery() is None                      # the earliest event is an offer
    assert queue.next_delivery(0.6) is None                   # handles the offer: a copy due at 0.75
    assert queue.peek_delivery() == (0.75, 3, "uplink")
    assert queue.peek_delivery() == (0.75, 3, "uplink")       # peeking handles nothing
    delivery = queue.next_delivery(1.0)
    assert (delivery.t_deliver, delivery.robot, delivery.direction, delivery.message.seq) == (0.75, 3, "uplink", 7)
    assert queue.peek_delivery() is None


def test_messages_whose_fate_comes_later_add_up_their_bytes() -> None:
    counters = LinkCounters()
    counters.count_sent(100)
    counters.count_sent(60)
    assert (counters.offered, counters.bytes_offered) == (2, 160)
    assert counters.report()["bytes"] == 160


def test_the_report_gives_the_mean_and_the_largest_queueing_delay_in_ms() -> None:
    counters = LinkCounters()
    assert counters.report()["queue_delay_ms"] == {"mean": 0.0, "max": 0.0}   # nothing offered yet
    counters.count_offer(100, Fate(0, (0.010,), queue_delay=0.004))
    counters.count_offer(100, Fate(1, (0.020,), queue_delay=0.002))
    counters.count_offer(100, Fate(2, (), cause="queue", queue_delay=0.0))   # tail-dropped, never queued
    # (4 + 2 + 0) ms over the 3 messages offered; the largest, 4 ms.
    assert counters.report()["queue_delay_ms"] == {"mean": pytest.approx(2.0, rel=1e-12), "max": pytest.approx(4.0)}


def test_count_fate_adds_up_queue_delays_corruptions_and_copies_by_hand() -> None:
    counters = LinkCounters()
    fates = [Fate(0, (0.01,), queue_delay=0.002),                        # delivered, waited 2 ms
             Fate(1, (0.01,), corrupt_bits=(3,), queue_delay=0.003),     # corrupted, waited 3 ms
             Fate(2, (0.01,), corrupt_bits=(5,)),                        # corrupted again
             Fate(3, (0.01, 0.02, 0.03)),                                # three copies: two duplicates
             Fate(4, (), "loss")]                                        # lost
    for fate in fates:
        counters.count_offer(100, fate)
    assert counters.queue_delay_sum == pytest.approx(0.005, abs=1e-15)
    assert (counters.corrupted, counters.duplicated, counters.dropped) == (2, 2, 1)
    assert counters.drops_by_cause == {"corruption": 2, "loss": 1}


def test_a_queue_for_one_robot_is_robot_0s_by_default() -> None:
    queue = EventQueue({"uplink": ScriptedLink([Fate(0, (0.25,))]), "downlink": ScriptedLink([])})
    assert sorted(queue.robots) == [0]
    queue.offer("uplink", 0.5, Message(1), 100)
    assert queue.next_delivery(0.6) is None
    assert queue.next_delivery(1.0).robot == 0
    assert queue.robot_report(0)["uplink"]["sent"] == 1


class _Medium:
    """A contention channel stand-in: records who bound it."""

    def __init__(self) -> None:
        self.bound: list[object] = []

    def bind(self, wake) -> None:
        self.bound.append(wake)


class _OnMedium:
    def __init__(self, medium: _Medium) -> None:
        self.medium = medium


def test_each_contention_channel_is_bound_once_whatever_the_links_on_it() -> None:
    queue = EventQueue()
    first, second = _Medium(), _Medium()
    queue.add_robot(0, {"uplink": _OnMedium(first), "downlink": _OnMedium(first)})
    queue.add_robot(1, {"uplink": _OnMedium(first), "downlink": _OnMedium(second)})
    assert queue.media == [first, second]
    assert (len(first.bound), len(second.bound)) == (1, 1)


def test_a_robot_added_twice_is_refused_naming_it() -> None:
    queue = EventQueue({"uplink": ScriptedLink([]), "downlink": ScriptedLink([])}, robot=4)
    with pytest.raises(ValueError, match="robot: expected a robot not in the queue yet, got 4 again"):
        queue.add_robot(4, {"uplink": ScriptedLink([]), "downlink": ScriptedLink([])})
