"""The network in simulated time: one event queue that the relay and the in-process simulation share.

Events are kept in a heap ordered by ``(time, insertion order)``. Offering a message
pushes an *offer* event at its send time; when the offer is reached, the link model
decides its fate and pushes one *delivery* per copy. Offers are therefore presented to
the link models in time order, even when a command is sent after a later measurement
has already arrived, so rate limits, queues and shared channels see a causal sequence.

The caller drives the queue: :meth:`EventQueue.next_delivery` returns the next
delivery strictly before a bound, handling every offer on the way. The relay process
calls it while serving an ``Advance``; the in-process simulation calls it between two
samples. Both push in the same order, so both see the same deliveries bit for bit.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from ncs.network.links import Fate

DIRECTIONS = ("uplink", "downlink")


class Link(Protocol):
    """A link model: the fate of each message offered to it, in offer order."""

    def offer(self, t_send: float, size: int) -> Fate: ...

    def describe(self) -> str: ...


class Delivery(NamedTuple):
    """One copy of a message arriving at the rx side of a link."""

    t_deliver: float
    direction: str
    message: Any
    fate: Fate
    copy: int


@dataclass
class LinkCounters:
    """What one link did, as the relay (or the simulation) sees it."""

    offered: int = 0
    delivered: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    rejected: int = 0
    bytes_offered: int = 0
    bytes_delivered: int = 0
    drops_by_cause: dict[str, int] = field(default_factory=dict)
    queue_delay_sum: float = 0.0
    queue_delay_max: float = 0.0
    _last_seq_delivered: int = -1

    def count_offer(self, size: int, fate: Fate) -> None:
        self.offered += 1
        self.bytes_offered += size
        self.queue_delay_sum += fate.queue_delay
        self.queue_delay_max = max(self.queue_delay_max, fate.queue_delay)
        if not fate.delays:
            self.dropped += 1
            self.drops_by_cause[fate.cause] = self.drops_by_cause.get(fate.cause, 0) + 1
        elif fate.corrupt_bits:
            # A corrupted frame is forwarded (receivers must reject it), but it is lost to the loop.
            self.corrupted += 1
            self.drops_by_cause["corruption"] = self.drops_by_cause.get("corruption", 0) + 1
        if len(fate.delays) > 1:
            self.duplicated += len(fate.delays) - 1

    def count_delivery(self, seq: int, size: int) -> None:
        self.delivered += 1
        self.bytes_delivered += size
        if seq < self._last_seq_delivered:
            self.reordered += 1
        self._last_seq_delivered = max(self._last_seq_delivered, seq)

    def report(self) -> dict[str, Any]:
        """The counters as plain JSON (``sent`` is the number offered)."""
        mean_queue = self.queue_delay_sum / self.offered if self.offered else 0.0
        return {"sent": self.offered, "delivered": self.delivered, "dropped": self.dropped,
                "duplicated": self.duplicated, "reordered": self.reordered, "corrupted": self.corrupted,
                "rejected": self.rejected, "bytes": self.bytes_offered,
                # Copies not delivered when the run ended: due after its last sample (lockstep),
                # or still held by the scheduler when it closed (realtime).
                "in_flight": self.offered + self.duplicated - self.dropped - self.delivered,
                "bytes_delivered": self.bytes_delivered,
                "drops_by_cause": dict(self.drops_by_cause),
                "queue_delay_ms": {"mean": mean_queue * 1e3, "max": self.queue_delay_max * 1e3}}


class EventQueue:
    """The uplink and downlink of one robot as a discrete-event queue in simulated time.

    Parameters
    ----------
    links
        ``{"uplink": Link, "downlink": Link}``.
    """

    def __init__(self, links: Mapping[str, Link]) -> None:
        missing = [d for d in DIRECTIONS if d not in links]
        if missing:
            raise ValueError(f"links: expected uplink and downlink, got {sorted(links)}")
        self.links = dict(links)
        self.counters = {d: LinkCounters() for d in DIRECTIONS}
        self._heap: list[tuple[float, int, bool, str, Any, int, Fate | None, int]] = []
        self._order = itertools.count()

    def offer(self, direction: str, t_send: float, message: Any, size: int) -> None:
        """Queue ``message`` (``size`` bytes on the wire) for sending at ``t_send``."""
        heapq.heappush(self._heap, (t_send, next(self._order), True, direction, message, size, None, 0))

    @property
    def horizon(self) -> float:
        """The time of the earliest event still queued (inf when none)."""
        return self._heap[0][0] if self._heap else float("inf")

    def next_delivery(self, t_until: float) -> Delivery | None:
        """The next delivery before ``t_until``, after handling every offer due before it."""
        heap = self._heap
        while heap and heap[0][0] < t_until:
            t, _, is_offer, direction, message, size, fate, copy = heapq.heappop(heap)
            if not is_offer:
                self.counters[direction].count_delivery(message.seq, size)
                return Delivery(t, direction, message, fate, copy)
            fate = self.links[direction].offer(t, size)
            self.counters[direction].count_offer(size, fate)
            for n, delay in enumerate(fate.delays):
                heapq.heappush(heap, (t + delay, next(self._order), False, direction, message, size, fate, n))
        return None

    def report(self) -> dict[str, dict[str, Any]]:
        return {d: c.report() for d, c in self.counters.items()}
