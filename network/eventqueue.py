"""The network in simulated time: one event queue that the relay and the in-process simulation share.

One queue may hold the links of many robots (a fleet, :mod:`loop.fleet`), and it drives the
contention channels on them (:mod:`network.medium`): a message offered to such a channel gets
its fate when the channel has sent or dropped it, at an instant the channel asks the queue for.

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
    """One copy of a message arriving at the rx side of a link (of robot ``robot``)."""

    t_deliver: float
    direction: str
    message: Any
    fate: Fate
    copy: int
    robot: int = 0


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

    def count_sent(self, size: int) -> None:
        """A message offered whose fate comes later (a contention channel holds it)."""
        self.offered += 1
        self.bytes_offered += size

    def count_fate(self, fate: Fate) -> None:
        """The fate of a message counted by :meth:`count_sent`."""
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

    def count_offer(self, size: int, fate: Fate) -> None:
        """A message offered and its fate, decided at once (:meth:`count_sent` then :meth:`count_fate`)."""
        self.offered += 1  # count_sent, inline: this runs for every message
        self.bytes_offered += size
        self.count_fate(fate)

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


class _Port:
    """One link of one robot in the queue: its model, its counters, its names."""

    __slots__ = ("counters", "deferred", "direction", "link", "robot")

    def __init__(self, robot: int, direction: str, link: Link) -> None:
        self.robot = robot
        self.direction = direction
        self.link = link
        self.counters = LinkCounters()
        #: On a contention channel: fates come later, through begin/finish.
        self.deferred = getattr(link, "medium", None) is not None


#: Kinds of events; an event is (t, order, kind, port or medium, message or version, size, fate, copy).
DELIVERY, OFFER, TIMER = 0, 1, 2


class EventQueue:
    """Every robot's uplink and downlink as one discrete-event queue in simulated time.

    Parameters
    ----------
    links
        ``{"uplink": Link, "downlink": Link}`` of one robot (``robot``); more robots join with
        :meth:`add_robot`. One queue holds the links of a whole fleet, so that everything offered
        to a shared channel reaches it in time order.
    robot
        The number of the robot ``links`` belong to.

    Contention channels (:mod:`network.medium`) found on the links are driven by this queue:
    they ask for their calls with :meth:`_wake`, and their instants are events like any other
    (``horizon`` sees them).
    """

    def __init__(self, links: Mapping[str, Link] | None = None, robot: int = 0) -> None:
        self.robots: dict[int, dict[str, _Port]] = {}
        #: The contention channels this queue drives, in the order they were met.
        self.media: list[Any] = []
        self._heap: list[tuple[float, int, int, Any, Any, int, Fate | None, int]] = []
        self._order = itertools.count()
        self._first: dict[str, _Port] | None = None
        if links is not None:
            self.add_robot(robot, links)

    def add_robot(self, robot: int, links: Mapping[str, Link]) -> None:
        """Add the uplink and downlink of robot ``robot``."""
        missing = [d for d in DIRECTIONS if d not in links]
        if missing:
            raise ValueError(f"links: expected uplink and downlink, got {sorted(links)}")
        if robot in self.robots:
            raise ValueError(f"robot: expected a robot not in the queue yet, got {robot!r} again")
        ports = {d: _Port(robot, d, links[d]) for d in DIRECTIONS}
        for port in ports.values():
            medium = getattr(port.link, "medium", None)
            if medium is not None and all(medium is not known for known in self.media):
                medium.bind(self._wake)
                self.media.append(medium)
        self.robots[robot] = ports
        if self._first is None:
            self._first = ports

    @property
    def links(self) -> dict[str, Link]:
        """The first robot's ``{"uplink": …, "downlink": …}``."""
        return {d: port.link for d, port in self._first.items()}

    @property
    def counters(self) -> dict[str, LinkCounters]:
        """The first robot's counters per direction (the one robot of a relay or a single run)."""
        return {d: port.counters for d, port in self._first.items()}

    def offer(self, direction: str, t_send: float, message: Any, size: int, robot: int | None = None) -> None:
        """Queue ``message`` (``size`` bytes on the wire) of robot ``robot`` (default: the first) at ``t_send``."""
        port = (self._first if robot is None else self.robots[robot])[direction]
        heapq.heappush(self._heap, (t_send, next(self._order), OFFER, port, message, size, None, 0))

    def _wake(self, t: float, medium: Any, version: int) -> None:
        """A contention channel's request to be called at ``t`` (its ``version`` tells stale requests apart)."""
        heapq.heappush(self._heap, (t, next(self._order), TIMER, medium, version, 0, None, 0))

    def peek_delivery(self) -> tuple[float, int, str] | None:
        """(time, robot, direction) of the earliest event if it is a delivery, else None (nothing is handled)."""
        if not self._heap:
            return None
        t, _, kind, port, *_ = self._heap[0]
        return (t, port.robot, port.direction) if kind == DELIVERY else None

    def idle_before(self, t_until: float) -> bool:
        """Whether nothing at all (no offer, channel event or delivery) is queued before ``t_until``, so
        that :meth:`next_delivery` would return None and leave :attr:`horizon` as it is."""
        return not self._heap or self._heap[0][0] >= t_until

    @property
    def horizon(self) -> float:
        """The time of the earliest event still queued (inf when none)."""
        return self._heap[0][0] if self._heap else float("inf")

    def next_delivery(self, t_until: float) -> Delivery | None:
        """The next delivery before ``t_until``, after handling every offer due before it."""
        heap = self._heap
        push, order = heapq.heappush, self._order
        while heap and heap[0][0] < t_until:
            t, _, kind, port, message, size, fate, copy = heapq.heappop(heap)
            if kind == DELIVERY:
                port.counters.count_delivery(message.seq, size)
                return Delivery(t, port.direction, message, fate, copy, port.robot)
            if kind == OFFER:
                if port.deferred:
                    port.counters.count_sent(size)
                    fate = port.link.begin(t, size, (port, message, size))
                    if fate is None:
                        continue  # the channel has it
                    port.counters.count_fate(fate)
                else:
                    fate = port.link.offer(t, size)
                    port.counters.count_offer(size, fate)
                for n, delay in enumerate(fate.delays):
                    push(heap, (t + delay, next(order), DELIVERY, port, message, size, fate, n))
                continue
            for ((sender, sent, sent_size), pending), departures, cause in port.fire(t, message):
                fate = sender.link.finish(pending, departures, cause)
                sender.counters.count_fate(fate)
                t_send = pending.t_send
                for n, delay in enumerate(fate.delays):
                    push(heap, (t_send + delay, next(order), DELIVERY, sender, sent, sent_size, fate, n))
        return None

    def report(self) -> dict[str, dict[str, Any]]:
        """The first robot's counters per direction, as plain JSON."""
        return {d: port.counters.report() for d, port in self._first.items()}

    def robot_report(self, robot: int) -> dict[str, dict[str, Any]]:
        """Robot ``robot``'s counters per direction, as plain JSON."""
        return {d: port.counters.report() for d, port in self.robots[robot].items()}

    def channels(self) -> dict[str, Any]:
        """Every shared channel on the queue's links (FIFO channels and contention models), by name."""
        found: dict[str, Any] = {}
        for ports in self.robots.values():
            for port in ports.values():
                channel = getattr(port.link, "channel", None)
                if channel is not None:
                    found.setdefault(channel.name, channel)
        return found

    def channel_report(self, t_end: float) -> dict[str, dict[str, Any]]:
        """Every shared channel's counters over [0, ``t_end``] s, by name."""
        return {name: channel.report(t_end) for name, channel in sorted(self.channels().items())}
