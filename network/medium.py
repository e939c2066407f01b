"""Contention on a shared medium: CSMA/CA (IEEE 802.11 DCF) and slotted ALOHA, in simulated time.

A channel with ``access = "csma"`` or ``"aloha"`` (:class:`~network.linkconfig.ChannelConfig`)
is a discrete-event model with collisions and retries. Whether a frame collides depends on
what the other stations do *after* it arrives, so its fate cannot be decided when it is offered:
the model holds the frame and reports its outcome later. It therefore runs inside the event
queue (:class:`~network.eventqueue.EventQueue`), which hands it the arrivals in time order and
calls it back at the instants it asks for (:meth:`Medium.bind`); the in-process simulation and
the lockstep relay both drive it that way. Everything here is pure: no clock, no I/O.

Stations. Each robot's uplink is a station. Its downlink is one too, unless the channel has an
access point (``access_point = true``, the default), which sends every robot's downlink from one
queue, as the controllers sit behind it. A station sends its frames in FIFO order, one at a time
(head of line), and holds at most ``queue_limit`` frames (tail drop, cause ``queue``).

CSMA/CA, 802.11 DCF basic access (IEEE Std 802.11-2020, clause 10.3; the saturation model of
G. Bianchi, "Performance analysis of the IEEE 802.11 distributed coordination function", IEEE
JSAC 18(3), 2000). After the medium has been idle for DIFS, time is cut into slots σ aligned
for every station. A station with a new head frame draws a backoff b uniformly from
{0, …, CW}, CW = ``cw_min``, and counts it down by one per idle slot, starting at the first slot
boundary at least DIFS after its frame arrived; it transmits when the count reaches zero. A
station that has not reached zero when another starts freezes its count and resumes after the
medium has been idle for DIFS again. Stations that reach zero at the same boundary collide (no
station can sense a transmission that starts in its own slot). A success occupies the medium
for the frame's airtime, SIFS and the ACK; a collision for the longest frame's airtime and the
ACK timeout (SIFS + ACK). After a collision each station involved doubles its window,
CW ← min(2·CW + 1, ``cw_max``), and draws again; after ``max_attempts`` transmissions the frame
is dropped (cause ``collision``). Simplifications, all documented in docs/network-models.md:
every new frame backs off (also on an idle medium, as 802.15.4's CSMA-CA and Bianchi's model
do); no channel errors, capture, hidden terminals, EIFS, RTS/CTS or rate adaptation; the ACK is
never lost; the copies of a duplicated message leave back to back in one transmission.

Slotted ALOHA (N. Abramson, 1970; L. G. Roberts, 1975). Time is cut into slots of
``aloha_slot``; a new head frame is sent at the next slot boundary, and takes ceil(airtime/slot)
slots. Transmissions that overlap collide, all of them. A collided frame is sent again in each
following slot with probability ``persistence`` (a geometric wait), up to ``max_attempts``
transmissions. With Poisson attempts of G per slot, a slot carries a success with probability
G·e^{−G} (:func:`slotted_aloha_throughput`).

Random numbers. Every station draws its backoffs from its own stream,
``stream(seed, NETWORK, 0, channel, *station, block)``, one uniform per draw in blocks of
4096: the draws of a station depend on the seed, the channel's position among the network's
channels and the station, never on the number of stations. When they are used depends on time,
as everything on a shared channel does.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from typing import Any, Protocol

from ncs.core.errors import NetworkEmulationError
from ncs.core.seeding import NETWORK, stream
from ncs.core.units import format_duration, format_rate
from ncs.network.linkconfig import ChannelConfig

#: Station keys: (kind, number). Kinds: a robot's uplink, a robot's own downlink, the access point.
UPLINK_STATION, DOWNLINK_STATION, ACCESS_POINT = 0, 1, 2
#: Uniforms per block of a station's draws (each block is its own stream).
DRAW_BLOCK = 4096

#: What a medium reports for a frame it held: (token, departure of each copy (s), cause).
#: Departures are empty when the frame was dropped; the cause is then ``"collision"``.
Completion = tuple[Any, tuple[float, ...], str]
#: How a medium asks to be called back: ``schedule(t, medium, version)``.
Schedule = Callable[[float, "Medium", int], None]


class Medium(Protocol):
    """A contention model the event queue drives."""

    config: ChannelConfig

    def bind(self, schedule: Schedule) -> None: ...

    def enqueue(self, t: float, station: tuple[int, int], size: int, copies: int, token: Any) -> bool: ...

    def fire(self, t: float, version: int) -> list[Completion]: ...

    def report(self, t_end: float) -> dict[str, Any]: ...


def station_of(config: ChannelConfig, link: tuple[int, ...]) -> tuple[int, int]:
    """The station that sends link ``(robot, direction)`` (direction 0 uplink, 1 downlink) on ``config``."""
    if len(link) != 2:
        raise NetworkEmulationError(f"channel {config.name}: expected a link id (robot, direction), got {link!r}")
    robot, direction = link
    if direction == 0:
        return UPLINK_STATION, robot
    return (ACCESS_POINT, 0) if config.access_point else (DOWNLINK_STATION, robot)


# -- counters -------------------------------------------------------------------------------------
class ChannelStats:
    """What a shared channel did: frames, drops by cause, collisions, airtime, queue length, by bin.

    A *frame* is one message offered to the channel (the copies of a duplicated message travel
    as one frame). The queue length is the number of frames the channel holds (waiting, or
    contending, or in transmission), integrated over time: its mean over a bin is the integral
    divided by the bin's width.
    """

    def __init__(self, config: ChannelConfig) -> None:
        self.config = config
        self.window = config.window
        self.frames = 0
        self.delivered = 0
        self.bytes_delivered = 0
        self.drops_by_cause: dict[str, int] = {}
        self.attempts = 0
        self.collisions = 0
        self.collided = 0
        self.busy_s = 0.0
        self.queue_max = 0
        self.delay_sum = 0.0
        self.delay_max = 0.0
        self.stations: set[tuple[int, int]] = set()
        self._busy_bins: dict[int, float] = collections.defaultdict(float)
        self._held_bins: dict[int, float] = collections.defaultdict(float)
        self._held_integral = 0.0

    def _spread(self, bins: dict[int, float], start: float, end: float) -> None:
        width = self.window
        b = int(start // width)
        while start < end:
            edge = min(end, (b + 1) * width)
            bins[b] += edge - start
            start = edge
            b += 1

    def busy(self, start: float, end: float) -> None:
        """The medium carried a signal on [start, end)."""
        if end > start:
            self.busy_s += end - start
            self._spread(self._busy_bins, start, end)

    def held(self, start: float, end: float) -> None:
        """One frame was held by the channel on [start, end)."""
        if end > start:
            self._held_integral += end - start
            self._spread(self._held_bins, start, end)

    def drop(self, cause: str) -> None:
        self.drops_by_cause[cause] = self.drops_by_cause.get(cause, 0) + 1

    def success(self, t_arrival: float, t_departure: float, wire_bytes: int) -> None:
        """A frame left: its last bit at ``t_departure``; ``wire_bytes`` counts every copy and the overhead."""
        self.delivered += 1
        self.bytes_delivered += wire_bytes
        delay = t_departure - t_arrival
        self.delay_sum += delay
        self.delay_max = max(self.delay_max, delay)

    def report(self, t_end: float, held_since: list[float] = ()) -> dict[str, Any]:
        """The counters as plain JSON over [0, ``t_end``]; ``held_since``: arrivals of frames still held."""
        for start in held_since:
            self.held(start, t_end)
        n_bins = max(1, math.ceil(t_end / self.window - 1e-9))
        widths = [min(self.window, t_end - b * self.window) or self.window for b in range(n_bins)]
        busy = min(self.busy_s, sum(self._busy_bins[b] for b in range(n_bins)))
        held = sum(self._held_bins[b] for b in range(n_bins))
        config = self.config
        return {
            "access": config.access, "rate_bps": config.rate, "stations": len(self.stations),
            "frames": self.frames, "delivered": self.delivered, "dropped": sum(self.drops_by_cause.values()),
            "drops_by_cause": dict(sorted(self.drops_by_cause.items())),
            "attempts": self.attempts, "collisions": self.collisions, "collided": self.collided,
            "busy_s": busy, "utilization": busy / t_end if t_end > 0 else 0.0,
            "throughput_bps": self.bytes_delivered * 8.0 / t_end if t_end > 0 else 0.0,
            "access_delay_ms": {"mean": self.delay_sum / self.delivered * 1e3 if self.delivered else 0.0,
                                "max": self.delay_max * 1e3},
            "queue_length": {"mean": held / t_end if t_end > 0 else 0.0, "max": self.queue_max},
            "window_s": self.window,
            "utilization_series": [self._busy_bins[b] / w for b, w in enumerate(widths)],
            "queue_length_series": [self._held_bins[b] / w for b, w in enumerate(widths)],
        }


# -- stations -------------------------------------------------------------------------------------
class _Frame:
    __slots__ = ("airtime", "attempts", "copies", "size", "t_arrival", "token")

    def __init__(self, token: Any, size: int, airtime: float, copies: int, t_arrival: float) -> None:
        self.token = token
        self.size = size
        self.airtime = airtime
        self.copies = copies
        self.t_arrival = t_arrival
        self.attempts = 0


class _Station:
    """A sender's queue and its backoff state, with its own stream of uniforms."""

    __slots__ = ("_block", "_draws", "_key", "_seed", "_used", "cw", "due", "key", "queue", "start")

    def __init__(self, seed: int, channel: int, key: tuple[int, int]) -> None:
        self.key = key
        self.queue: collections.deque[_Frame] = collections.deque()
        self.cw = 0
        self.due = 0      # csma: the slot index (of the current idle period) it transmits at; aloha: absolute slot
        self.start = 0    # csma: the first slot index of the current idle period it counts
        self._seed = seed
        self._key = (NETWORK, 0, channel, *key)
        self._block = -1
        self._draws: list[float] = []
        self._used = DRAW_BLOCK

    def uniform(self) -> float:
        """The station's next uniform in [0, 1)."""
        if self._used == DRAW_BLOCK:
            self._block += 1
            self._draws = stream(self._seed, *self._key, self._block).random(DRAW_BLOCK).tolist()
            self._used = 0
        value = self._draws[self._used]
        self._used += 1
        return value


class _ContentionChannel:
    """What both contention models share: stations, tail drop, the callback, the counters."""

    def __init__(self, config: ChannelConfig, seed: int, index: int) -> None:
        self.config = config
        self.name = config.name
        self.seed = seed
        self.index = index
        self.stats = ChannelStats(config)
        self._stations: dict[tuple[int, int], _Station] = {}
        #: Stations holding frames, in the order they got their current head frame.
        self._active: dict[tuple[int, int], _Station] = {}
        self._schedule: Schedule | None = None
        self._version = 0
        self._timer_at = math.inf
        self._last_arrival = -math.inf
        self._held = 0  # frames held by all stations

    def bind(self, schedule: Schedule) -> None:
        """Make ``schedule(t, self, version)`` the way to ask for a call of :meth:`fire` at ``t``."""
        if self._schedule is not None and self._schedule != schedule:
            raise NetworkEmulationError(f"channel {self.name}: expected one event queue to drive it, got a second")
        self._schedule = schedule

    def describe(self) -> str:
        c = self.config
        limit = f" limit {c.queue_limit} per station" if c.queue_limit else ""
        preamble = f" preamble {format_duration(c.preamble)}" if c.preamble else ""
        sender = ", downlinks from one access point" if c.access_point else ""
        return (f"channel {self.name} {c.access} rate {format_rate(c.rate)} overhead {c.overhead}B"
                f"{preamble}{limit}{sender}")

    def _station(self, key: tuple[int, int]) -> _Station:
        station = self._stations.get(key)
        if station is None:
            station = self._stations[key] = _Station(self.seed, self.index, key)
            self.stats.stations.add(key)
        return station

    def enqueue(self, t: float, station: tuple[int, int], size: int, copies: int, token: Any) -> bool:
        """Hold a ``size``-byte message (``copies`` copies) of ``station`` arriving at ``t``; False: tail-dropped."""
        if t < self._last_arrival:
            raise NetworkEmulationError(f"channel {self.name}: offers must come in non-decreasing t_send, got "
                                        f"{t!r} after {self._last_arrival!r}")
        if self._schedule is None:
            raise NetworkEmulationError(f"channel {self.name}: expected an event queue to drive access "
                                        f"{self.config.access} (bind), got none")
        self._last_arrival = t
        sender = self._station(station)
        stats = self.stats
        stats.frames += 1
        limit = self.config.queue_limit
        if limit and len(sender.queue) >= limit:
            stats.drop("queue")
            return False
        sender.queue.append(_Frame(token, size, self.config.airtime(size), copies, t))
        self._held += 1
        stats.queue_max = max(stats.queue_max, self._held)
        if len(sender.queue) == 1:
            self._active[station] = sender
            self._new_head(sender, t)
        self._reschedule()
        return True

    def _finish(self, station: _Station, t: float) -> _Frame:
        """Take the head frame off ``station`` (it left or was dropped at ``t``); the next one contends."""
        frame = station.queue.popleft()
        self._held -= 1
        self.stats.held(frame.t_arrival, t)
        if station.queue:
            self._new_head(station, t)
        else:
            del self._active[station.key]
        return frame

    def _ask(self, t: float) -> None:
        if t != self._timer_at:
            self._version += 1
            self._timer_at = t
            self._schedule(t, self, self._version)

    def report(self, t_end: float) -> dict[str, Any]:
        held = [frame.t_arrival for station in self._active.values() for frame in station.queue]
        return self.stats.report(t_end, held)

    # -- what each model defines --------------------------------------------------------------
    def _new_head(self, station: _Station, t: float) -> None:
        raise NotImplementedError

    def _reschedule(self) -> None:
        raise NotImplementedError


class CsmaChannel(_ContentionChannel):
    """CSMA/CA with binary exponential backoff, IEEE 802.11 DCF basic access (see the module's text).

    Parameters
    ----------
    config
        The channel (``access = "csma"``).
    seed
        The run seed.
    index
        The channel's position among the network's channels (names its streams).
    """

    def __init__(self, config: ChannelConfig, seed: int, index: int) -> None:
        super().__init__(config, seed, index)
        self._idle_since = 0.0  # start of the current (or, while busy, the next) idle period

    def _draw(self, station: _Station) -> int:
        return int(station.uniform() * (station.cw + 1))

    def _new_head(self, station: _Station, t: float) -> None:
        station.cw = self.config.cw_min
        # The first slot boundary at least DIFS after t: idle_since + DIFS + k·σ >= t + DIFS.
        station.start = max(0, math.ceil((t - self._idle_since) / self.config.slot))
        station.due = station.start + self._draw(station)

    def _reschedule(self) -> None:
        if self._active:
            first = min(station.due for station in self._active.values())
            c = self.config
            self._ask(self._idle_since + c.difs + first * c.slot)

    def fire(self, t: float, version: int) -> list[Completion]:
        """The transmissions that start at ``t``, and what becomes of them."""
        if version != self._version:
            return []  # superseded by a later request
        self._timer_at = math.inf
        config, stats = self.config, self.stats
        first = min(station.due for station in self._active.values())
        senders = [station for station in self._active.values() if station.due == first]
        for station in self._active.values():
            if station.due != first:  # frozen: the idle slots it counted are spent
                station.due -= max(station.start, first)
                station.start = 0
        completions: list[Completion] = []
        stats.attempts += len(senders)
        if len(senders) == 1:
            station = senders[0]
            frame = station.queue[0]
            departures = tuple(t + frame.airtime * (n + 1) for n in range(frame.copies))
            busy_end = departures[-1] + config.sifs + config.ack_airtime
            self._idle_since = busy_end
            stats.busy(t, busy_end)
            stats.success(frame.t_arrival, departures[0], (frame.size + config.overhead) * frame.copies)
            self._finish(station, departures[0])
            completions.append((frame.token, departures, ""))
        else:
            busy_end = t + max(station.queue[0].airtime for station in senders) + config.sifs + config.ack_airtime
            self._idle_since = busy_end
            stats.busy(t, busy_end)
            stats.collisions += 1
            stats.collided += len(senders)
            for station in senders:
                frame = station.queue[0]
                frame.attempts += 1
                if frame.attempts >= config.max_attempts:
                    stats.drop("collision")
                    self._finish(station, busy_end)
                    completions.append((frame.token, (), "collision"))
                else:
                    station.cw = min(2 * station.cw + 1, config.cw_max)
                    station.start = 0
                    station.due = self._draw(station)
        self._reschedule()
        return completions


class AlohaChannel(_ContentionChannel):
    """Slotted ALOHA with geometric retransmission (see the module's text); parameters as :class:`CsmaChannel`."""

    def __init__(self, config: ChannelConfig, seed: int, index: int) -> None:
        super().__init__(config, seed, index)
        self._slot = config.aloha_slot
        #: Transmissions on the air: [end slot, station, collided].
        self._on_air: list[list[Any]] = []
        self._busy_to = -math.inf

    def _boundary(self, t: float) -> int:
        """The index of the first slot boundary at or after ``t`` (a boundary itself, to rounding)."""
        k = t / self._slot
        nearest = round(k)
        return nearest if abs(k - nearest) < 1e-9 else math.ceil(k)

    def _new_head(self, station: _Station, t: float) -> None:
        station.due = self._boundary(t)
        station.start = 0  # 0: waiting to send, 1: on the air

    def _reschedule(self) -> None:
        waiting = [station.due for station in self._active.values() if station.start == 0]
        ends = [entry[0] for entry in self._on_air]
        if waiting or ends:
            self._ask(min(waiting + ends) * self._slot)

    def _wait(self, station: _Station) -> int:
        """Slots until the next try: each slot, send with probability q (≥ 0 slots, geometric)."""
        q = self.config.persistence
        if q >= 1.0:
            return 0
        return int(math.log1p(-station.uniform()) / math.log1p(-q))

    def fire(self, t: float, version: int) -> list[Completion]:
        """Transmissions that end at ``t`` (their outcome), then those that start at ``t``."""
        if version != self._version:
            return []
        self._timer_at = math.inf
        config, stats, slot = self.config, self.stats, self._slot
        k = round(t / slot)
        completions: list[Completion] = []
        ending = [entry for entry in self._on_air if entry[0] <= k]
        self._on_air = [entry for entry in self._on_air if entry[0] > k]
        for _, station, collided in ending:
            frame = station.queue[0]
            frame.attempts += 1
            station.start = 0
            if not collided:
                departures = tuple(t - (math.ceil(frame.copies * frame.airtime / slot) * slot)
                                   + frame.airtime * (n + 1) for n in range(frame.copies))
                stats.success(frame.t_arrival, departures[0], (frame.size + config.overhead) * frame.copies)
                self._finish(station, departures[0])
                completions.append((frame.token, departures, ""))
            elif frame.attempts >= config.max_attempts:
                stats.drop("collision")
                self._finish(station, t)
                completions.append((frame.token, (), "collision"))
            else:
                station.due = k + self._wait(station)
        starting = [station for station in self._active.values() if station.start == 0 and station.due == k]
        if starting:
            stats.attempts += len(starting)
            crowded = len(starting) > 1 or bool(self._on_air)
            if crowded:
                stats.collisions += 1
                stats.collided += len(starting) + sum(1 for entry in self._on_air if not entry[2])
                for entry in self._on_air:
                    entry[2] = True
            for station in starting:
                frame = station.queue[0]
                airtime = frame.copies * frame.airtime
                station.start = 1
                self._on_air.append([k + math.ceil(airtime / slot), station, crowded])
                stats.busy(max(t, self._busy_to), t + airtime)
                self._busy_to = max(self._busy_to, t + airtime)
        self._reschedule()
        return completions


def make_medium(config: ChannelConfig, seed: int, index: int) -> CsmaChannel | AlohaChannel:
    """The contention model of a ``csma`` or ``aloha`` channel."""
    if config.access == "csma":
        return CsmaChannel(config, seed, index)
    if config.access == "aloha":
        return AlohaChannel(config, seed, index)
    raise NetworkEmulationError(f"channel {config.name}: expected access csma or aloha, got {config.access!r}")


# -- closed forms ---------------------------------------------------------------------------------
def slotted_aloha_throughput(G: float) -> float:
    """S = G·e^{−G}: successes per slot of slotted ALOHA under Poisson attempts of G per slot."""
    return G * math.exp(-G)


def bianchi_saturation(config: ChannelConfig, n: int, size: int) -> dict[str, float]:
    """Bianchi's (2000) saturation model of 802.11 DCF for ``n`` always-backlogged stations.

    Solves τ = 2(1 − 2p) / ((1 − 2p)(W + 1) + pW(1 − (2p)^m)) and p = 1 − (1 − τ)^{n−1} (his
    (7) and (9), W = cw_min + 1, 2^m W = cw_max + 1, no retry limit) by bisection, and returns
    τ, p, the successful transmissions per second
    P_tr P_s / ((1 − P_tr)σ + P_tr P_s T_s + P_tr (1 − P_s) T_c) (his (13) per frame) and the
    share of time carrying successful frames, with T_s = T_c = airtime + SIFS + ACK + DIFS as in
    :class:`CsmaChannel` (frames of ``size`` bytes).
    """
    if n < 1:
        raise ValueError(f"n: expected at least one station, got {n!r}")
    W = config.cw_min + 1
    m = round(math.log2((config.cw_max + 1) / W))

    def tau_of(p: float) -> float:
        # (7) divided through by 1 − 2p: (1 − (2p)^m)/(1 − 2p) = Σ_{i<m} (2p)^i, regular at p = 1/2.
        return 2.0 / (W + 1 + p * W * sum((2 * p) ** i for i in range(m)))

    low, high = 0.0, 1.0
    for _ in range(200):  # p ↦ 1 − (1 − τ(p))^{n−1} − p is decreasing: bisection on p
        p = 0.5 * (low + high)
        if 1 - (1 - tau_of(p)) ** (n - 1) > p:
            low = p
        else:
            high = p
    p = 0.5 * (low + high)
    tau = tau_of(p)
    p_tr = 1 - (1 - tau) ** n
    p_s = n * tau * (1 - tau) ** (n - 1) / p_tr
    airtime = config.airtime(size)
    t_s = t_c = airtime + config.sifs + config.ack_airtime + config.difs
    mean_slot = (1 - p_tr) * config.slot + p_tr * p_s * t_s + p_tr * (1 - p_s) * t_c
    rate = p_tr * p_s / mean_slot
    return {"tau": tau, "p": p, "frames_per_s": rate, "success_airtime": rate * airtime}
