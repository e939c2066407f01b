"""Link emulation at the message level: netem-like, composable, seeded, in simulated time.

A :class:`LinkEmulator` decides the :class:`Fate` of each message offered to one direction of
one robot's link: dropped (and why) or delivered after some delays, once or twice, possibly with
a flipped bit. The caller passes ``t_send`` in seconds (simulated time, or wall-clock seconds
since start in realtime mode); the models hold no clock.

Order of composition (like a netem qdisc, top to bottom):

1. **outage**: t_send inside an outage window → dropped, cause ``"outage"``;
2. **loss**: Bernoulli, then the Gilbert–Elliott chain → dropped, cause ``"loss"``;
3. **corruption**: one bit of the frame marked for flipping (``corrupt_bits``);
4. **duplication**: a second copy (same corruption, own jitter);
5. **rate / queue**: FIFO at ``rate`` bit/s (own, or the shared channel's); each copy takes
   (size + overhead)·8/rate s; a message (with its copy: the pair takes one queue slot) is
   tail-dropped (cause ``"queue"``) when ``queue_limit`` messages are already waiting;
   ``queue_delay`` is the time from t_send until the first copy's last bit leaves (waiting +
   serialisation). On a contention channel (CSMA/CA or slotted ALOHA, :mod:`network.medium`)
   this step is the channel's: the message waits at its station, contends, may collide and be
   sent again, and is dropped after too many collisions (cause ``"collision"``);
6. **delay + jitter**: each copy then takes max(0, delay + jitter draw) more;
7. **reorder / preserve_order**: a reordered message (both copies) skips step 6 (netem's
   reorder); with ``preserve_order`` a copy never departs before the previously delivered one.

Common random numbers. Every random component (loss, Gilbert–Elliott, corruption, duplication,
jitter, reorder) has its own stream per (seed, link), and the i-th message consumes a fixed
number of uniforms from each whether or not it matters (a lost message still draws its jitter),
so the random part of message i's fate depends only on (seed, link, i): never on message times,
sizes, configuration of other components, or how many other links and messages exist. Event- and
time-triggered runs thus face the same network realisation message by message. The chains (the
Gilbert–Elliott state and the AR(1) jitter correlation) advance once per message index, so they
are index-determined too. What cannot be index-determined is documented as time-dependent: the
outage windows, the rate-limit queue and the shared channel, and the preserve_order clamp,
depend on t_send (and sizes); offers must come in non-decreasing t_send per link and channel.

Deferred fates. A contention channel decides a message's fate only once the other stations
have had their say, so a link on one is driven in two steps by the event queue:
:meth:`LinkEmulator.begin` (steps 1–4, then the message is handed to the channel) and
:meth:`LinkEmulator.finish` (steps 6–7, once the channel has sent or dropped it);
:meth:`LinkEmulator.offer` refuses such a link.

The relay and the in-process simulation build their links with :func:`config.build.make_links`.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple, Protocol

import numpy as np

from ncs.core.errors import ConfigError, NetworkEmulationError
from ncs.core.seeding import NETWORK, stream
from ncs.core.units import format_duration, format_fraction, format_rate
from ncs.network.linkconfig import ChannelConfig, LinkConfig, NetworkConfig
from ncs.network.medium import AlohaChannel, ChannelStats, CsmaChannel, make_medium, station_of
from ncs.network.wire import MAX_SMALL_FRAME_BYTES


def ndtr(x: Any) -> Any:
    """The standard normal CDF (scipy's, imported on first use: most processes never draw a Pareto-normal delay)."""
    from scipy.special import ndtr as scipy_ndtr

    return scipy_ndtr(x)


def ndtri(p: Any) -> Any:
    """The standard normal quantile (scipy's, imported on first use)."""
    from scipy.special import ndtri as scipy_ndtri

    return scipy_ndtri(p)


class Fate(NamedTuple):
    """What happens to the ``index``-th message offered to a link.

    Attributes
    ----------
    index : int
        Position of the message among the link's offers, from 0.
    delays : tuple of float
        Seconds after t_send, one per delivered copy (two if duplicated); empty if dropped.
    cause : str
        ``""`` delivered, else ``"loss"``, ``"queue"`` or ``"outage"``.
    corrupt_bits : tuple of int
        Bit positions (< size·8, bit 0 = most significant bit of byte 0) to flip in every copy.
    queue_delay : float
        Seconds spent in the rate limiter by the first copy (waiting + serialisation).
    duplicated, reordered : bool
        Whether a second copy is delivered; whether the message skipped delay and jitter.
    """

    index: int
    delays: tuple[float, ...]
    cause: str = ""
    corrupt_bits: tuple[int, ...] = ()
    queue_delay: float = 0.0
    duplicated: bool = False
    reordered: bool = False

    @property
    def delivered(self) -> bool:
        return bool(self.delays)


class LinkModel(Protocol):
    """``offer(t_send, size) -> Fate`` for the next message on the link, in offer order."""

    def offer(self, t_send: float, size: int) -> Fate: ...

    def describe(self) -> str: ...


def flip_bits(frame: bytes, bits: Iterable[int]) -> bytes:
    """``frame`` with each bit position in ``bits`` flipped (bit 0 is the MSB of byte 0)."""
    out = bytearray(frame)
    for bit in bits:
        out[bit // 8] ^= 0x80 >> (bit % 8)
    return bytes(out)


# -- the random part ------------------------------------------------------------------------------
#: Stream components and how many uniforms each message takes from them (fixed, for CRN).
LOSS, GILBERT_ELLIOTT, CORRUPTION, DUPLICATION, JITTER, REORDER, JITTER_START = range(7)
DRAWS_PER_MESSAGE = {LOSS: 1, GILBERT_ELLIOTT: 2, CORRUPTION: 2, DUPLICATION: 1, JITTER: 4, REORDER: 1}
#: Messages per block of draws; each block has its own stream, so a block is a pure function of its key.
BLOCK = 4096

#: netem's pareto table: X ~ Pareto(x_m = 1, α = 3), shifted and scaled to mean 0.
PARETO_SHAPE = 3.0
PARETO_SHIFT = 1.5
PARETO_SCALE = 4.0 / 3.0
#: netem's paretonormal, read as a mixture: this share of draws is normal, the rest pareto.
PARETONORMAL_NORMAL_WEIGHT = 0.75


def pareto_quantile(u: np.ndarray) -> np.ndarray:
    """Standardised jitter of netem's pareto at probability ``u`` (mean 0, support ≥ −2/3)."""
    return PARETO_SCALE * ((1.0 - u) ** (-1.0 / PARETO_SHAPE) - PARETO_SHIFT)


def pareto_cdf(x: np.ndarray) -> np.ndarray:
    """CDF of :func:`pareto_quantile`'s distribution at standardised jitter ``x``."""
    pareto = np.asarray(x) / PARETO_SCALE + PARETO_SHIFT
    return np.where(pareto < 1.0, 0.0, 1.0 - np.maximum(pareto, 1.0) ** -PARETO_SHAPE)


def standard_jitter(distribution: str, value_u: np.ndarray, select_u: np.ndarray) -> np.ndarray:
    """Jitter in units of the configured jitter, from uniforms: quantile of ``value_u``.

    ``select_u`` picks the mixture component of ``paretonormal``; other shapes ignore it.
    """
    if distribution == "uniform":
        return 2.0 * value_u - 1.0
    if distribution == "normal":
        return ndtri(value_u)
    if distribution == "pareto":
        return pareto_quantile(value_u)
    return np.where(select_u < PARETONORMAL_NORMAL_WEIGHT, ndtri(value_u), pareto_quantile(value_u))


def jitter_cdf(distribution: str, x: np.ndarray) -> np.ndarray:
    """CDF of :func:`standard_jitter` at ``x`` (the reference for goodness-of-fit tests)."""
    if distribution == "uniform":
        return np.clip((np.asarray(x) + 1.0) / 2.0, 0.0, 1.0)
    if distribution == "normal":
        return ndtr(x)
    if distribution == "pareto":
        return pareto_cdf(x)
    return PARETONORMAL_NORMAL_WEIGHT * ndtr(x) + (1 - PARETONORMAL_NORMAL_WEIGHT) * pareto_cdf(x)


class _Block(NamedTuple):
    """One block of per-message draws, as Python lists for fast scalar access."""

    loss: list[float]
    ge_move: list[float]
    ge_loss: list[float]
    corrupt: list[float]
    corrupt_position: list[float]
    duplicate: list[float]
    jitter: list[float]
    jitter_copy: list[float]
    reorder: list[float]


class LinkDraws:
    """The random part of a link's fates, by message index, in blocks of :data:`BLOCK`.

    Block ``b`` of component ``c`` comes from ``stream(seed, NETWORK, len(link), *link, c, b)``,
    so it does not depend on anything else. Only the jitter's AR(1) carries from block to block,
    which is why blocks must be asked for in order (as offers are).
    """

    def __init__(self, config: LinkConfig, seed: int, link: tuple[int, ...]) -> None:
        self.config = config
        self.seed = seed
        self.link = tuple(int(part) for part in link)
        self._blocks: dict[int, _Block] = {}
        start = stream(seed, NETWORK, len(self.link), *self.link, JITTER_START)
        self._latent = float(start.standard_normal())  # z_{-1}, so that z_0 is stationary too

    def _uniforms(self, component: int, block: int) -> np.ndarray:
        generator = stream(self.seed, NETWORK, len(self.link), *self.link, component, block)
        return generator.random((BLOCK, DRAWS_PER_MESSAGE[component]))

    def block(self, number: int) -> _Block:
        """Draws for messages ``number·BLOCK`` … ``(number + 1)·BLOCK − 1``."""
        if number in self._blocks:
            return self._blocks[number]
        if self._blocks and number != max(self._blocks) + 1:
            raise NetworkEmulationError(f"link {self.link}: draw blocks must be taken in order, asked for {number}")
        config = self.config
        ge = self._uniforms(GILBERT_ELLIOTT, number)
        corruption = self._uniforms(CORRUPTION, number)
        jitter = self._uniforms(JITTER, number)
        primary = jitter[:, 0]
        if config.correlation > 0:
            primary = ndtr(self._correlate(ndtri(primary)))
        scale = config.jitter
        drawn = _Block(
            loss=self._uniforms(LOSS, number)[:, 0].tolist(),
            ge_move=ge[:, 0].tolist(), ge_loss=ge[:, 1].tolist(),
            corrupt=corruption[:, 0].tolist(), corrupt_position=corruption[:, 1].tolist(),
            duplicate=self._uniforms(DUPLICATION, number)[:, 0].tolist(),
            jitter=(scale * standard_jitter(config.distribution, primary, jitter[:, 1])).tolist(),
            jitter_copy=(scale * standard_jitter(config.distribution, jitter[:, 2], jitter[:, 3])).tolist(),
            reorder=self._uniforms(REORDER, number)[:, 0].tolist(),
        )
        self._blocks = {number: drawn}  # offers move forward: older blocks are done with
        return drawn

    def _correlate(self, innovations: np.ndarray) -> np.ndarray:
        """z_i = ρ z_{i−1} + √(1 − ρ²) ε_i over the block, carrying z across blocks."""
        rho = self.config.correlation
        gain = math.sqrt(1.0 - rho * rho)
        latent = np.empty_like(innovations)
        previous = self._latent
        for i, innovation in enumerate(innovations.tolist()):
            previous = rho * previous + gain * innovation
            latent[i] = previous
        self._latent = previous
        return latent


# -- the time-dependent part ----------------------------------------------------------------------
class RateLimiter:
    """A FIFO server of ``rate`` bit/s with tail drop when ``queue_limit`` messages wait (0: never).

    Entries are (start, finish) of accepted messages still in the system at the last arrival.
    """

    def __init__(self, rate: float, overhead: int, queue_limit: int, name: str) -> None:
        self.rate = rate
        self.overhead = overhead
        self.queue_limit = queue_limit
        self.name = name
        self._in_system: collections.deque[tuple[float, float]] = collections.deque()
        self._busy_until = -math.inf
        self._last_arrival = -math.inf

    @property
    def in_system(self) -> int:
        """Messages accepted and not yet fully sent at the last arrival (the new one included)."""
        return len(self._in_system)

    @property
    def last_start(self) -> float:
        """When the last accepted message's service started, s."""
        return self._in_system[-1][0]

    def admit(self, t_arrival: float, size: int, copies: int) -> tuple[float, ...] | None:
        """Finish times (s) of each copy of a ``size``-byte message, or None if tail-dropped."""
        if t_arrival < self._last_arrival:
            raise NetworkEmulationError(f"{self.name}: offers must come in non-decreasing t_send, got "
                                        f"{t_arrival!r} after {self._last_arrival!r}")
        self._last_arrival = t_arrival
        in_system = self._in_system
        while in_system and in_system[0][1] <= t_arrival:
            in_system.popleft()
        waiting = len(in_system) - (1 if in_system and in_system[0][0] <= t_arrival else 0)
        if self.queue_limit and waiting >= self.queue_limit:
            return None
        start = max(t_arrival, self._busy_until)
        service = (size + self.overhead) * 8.0 / self.rate
        finishes = tuple(start + service * (k + 1) for k in range(copies))
        self._busy_until = finishes[-1]
        in_system.append((start, finishes[-1]))
        return finishes


class SharedChannel:
    """One shared medium with ``access = "fifo"``: all its links' messages in one FIFO, no contention.

    It counts what it does (:class:`~network.medium.ChannelStats`): frames, tail drops,
    airtime by bin, frames held by bin.
    """

    def __init__(self, config: ChannelConfig) -> None:
        if config.access != "fifo":
            raise ConfigError(f"channel {config.name}: expected access fifo for a SharedChannel, got {config.access}")
        self.config = config
        self.limiter = RateLimiter(config.rate, config.overhead, config.queue_limit, f"channel {config.name}")
        self.stats = ChannelStats(config)

    @property
    def name(self) -> str:
        return self.config.name

    def admit(self, t_arrival: float, size: int, copies: int) -> tuple[float, ...] | None:
        """:meth:`RateLimiter.admit` of the channel's FIFO, counted."""
        limiter, stats = self.limiter, self.stats
        finishes = limiter.admit(t_arrival, size, copies)
        stats.frames += 1
        if finishes is None:
            stats.drop("queue")
            return None
        stats.attempts += 1
        stats.queue_max = max(stats.queue_max, limiter.in_system)
        stats.busy(limiter.last_start, finishes[-1])
        stats.held(t_arrival, finishes[-1])
        stats.success(t_arrival, finishes[0], (size + self.config.overhead) * copies)
        return finishes

    def report(self, t_end: float) -> dict[str, Any]:
        """The channel's counters over [0, ``t_end``] (:meth:`~network.medium.ChannelStats.report`)."""
        return self.stats.report(t_end)

    def describe(self) -> str:
        limit = f" limit {self.config.queue_limit}" if self.config.queue_limit else ""
        preamble = f" preamble {format_duration(self.config.preamble)}" if self.config.preamble else ""
        return (f"channel {self.name} rate {format_rate(self.config.rate)} overhead {self.config.overhead}B"
                f"{preamble}{limit}")


#: Any shared channel: one FIFO, or a contention model.
Channel = SharedChannel | CsmaChannel | AlohaChannel


class _Pending(NamedTuple):
    """A message past steps 1–4 of its fate, waiting for its rate limiter or channel."""

    index: int
    t_send: float
    size: int
    copies: int
    corrupt_bits: tuple[int, ...]
    duplicated: bool
    reordered: bool
    jitters: tuple[float, float]


def _in_outage(config: LinkConfig, t_send: float) -> bool:
    period = config.outage_period
    for start, end in config.outages:
        if period > 0:
            if t_send >= start and (t_send - start) % period < end - start:
                return True
        elif start <= t_send < end:
            return True
    return False


class LinkEmulator:
    """The deterministic emulator of one direction of one robot's link.

    Parameters
    ----------
    config : LinkConfig
        The model.
    seed : int
        Run seed (≥ 0).
    link : tuple of int
        Names the link's random streams, e.g. (robot, direction); distinct links need distinct ids.
        On a contention channel it must be (robot, direction): it names the sending station.
    channel : SharedChannel, CsmaChannel or AlohaChannel, optional
        The channel ``config.channel`` names, shared with the other links on it.
    """

    def __init__(self, config: LinkConfig, seed: int, link: tuple[int, ...],
                 channel: Channel | None = None) -> None:
        if bool(config.channel) != (channel is not None) or (channel is not None and channel.name != config.channel):
            raise ConfigError(f"channel: link names {config.channel or 'no channel'!r} but was given "
                              f"{channel.name if channel else 'none'!r}")
        self.config = config
        self.link = tuple(link)
        self.channel = channel
        self.draws = LinkDraws(config, seed, self.link)
        #: The contention model that decides step 5 later (None: decided at the offer).
        self.medium: CsmaChannel | AlohaChannel | None = None
        self.limiter: RateLimiter | None = None
        if isinstance(channel, SharedChannel):
            self.limiter = channel.limiter
            self._admit = channel.admit
        elif channel is not None:
            self.medium = channel
            self.station = station_of(channel.config, self.link)
        elif config.rate > 0:
            self.limiter = RateLimiter(config.rate, config.overhead, config.queue_limit, f"link {self.link}")
            self._admit = self.limiter.admit
        self._count = 0
        # Every draw of an ideal link meets a zero probability or a zero scale.
        self._ideal = config.is_ideal
        if not self._ideal:
            # The first block now, not at the first offer: with normal or Pareto-normal jitter it imports
            # scipy.special (0.18-0.4 s), which stalled a realtime run's relay mid-run (a latency max of
            # 454 ms against 33 ms with uniform jitter; found by a new-user helper). Later blocks take ~2 ms.
            self.draws.block(0)
        self._bad = False  # Gilbert–Elliott state of the next message; the chain starts in good
        self._last_t_send = -math.inf
        self._last_departure = -math.inf

    @property
    def offered(self) -> int:
        """How many messages have been offered."""
        return self._count

    def offer(self, t_send: float, size: int) -> Fate:
        """The fate of the next message, sent at ``t_send`` s, ``size`` bytes long."""
        if self.medium is not None:
            raise NetworkEmulationError(f"link {self.link}: expected begin and finish from an event queue (channel "
                                        f"{self.medium.name}, access {self.medium.config.access}, decides fates in "
                                        "simulated time, in process or lockstep), got offer")
        pending = self._draw(t_send, size)
        if type(pending) is Fate:
            return pending
        if self.limiter is not None:
            finishes = self._admit(t_send, size, pending.copies)
            if finishes is None:
                return Fate(pending.index, (), "queue")
            queued = tuple(finish - t_send for finish in finishes)
        else:
            queued = (0.0,) * pending.copies
        return self._complete(pending, queued)

    def begin(self, t_send: float, size: int, token: Any) -> Fate | None:
        """Steps 1–4 of the next message's fate, then hand it to the contention channel.

        Returns its fate if it is decided now (lost, or tail-dropped at its station), else None:
        the channel reports ``((token, pending), departures, cause)`` later, to be passed to
        :meth:`finish`.
        """
        pending = self._draw(t_send, size)
        if type(pending) is Fate:
            return pending
        if not self.medium.enqueue(t_send, self.station, size, pending.copies, (token, pending)):
            return Fate(pending.index, (), "queue")
        return None

    def finish(self, pending: _Pending, departures: tuple[float, ...], cause: str) -> Fate:
        """The fate of a message the channel sent (each copy's last bit at ``departures``) or dropped."""
        if not departures:
            return Fate(pending.index, (), cause)
        t_send = pending.t_send
        return self._complete(pending, tuple(departure - t_send for departure in departures))

    def _draw(self, t_send: float, size: int) -> Fate | _Pending:
        """Steps 1–4: the fate if decided (ideal, outage, loss), else what step 5 needs."""
        if not t_send >= self._last_t_send:
            raise NetworkEmulationError(f"link {self.link}: offers must come in non-decreasing t_send, got "
                                        f"{t_send!r} after {self._last_t_send!r}")
        if size < 0:
            raise NetworkEmulationError(f"link {self.link}: size: expected ≥ 0 bytes, got {size!r}")
        self._last_t_send = t_send
        index = self._count
        self._count += 1
        if self._ideal:
            return Fate(index, (0.0,))
        block = self.draws.block(index // BLOCK)
        row = index % BLOCK
        config = self.config
        # The chain moves for every message, dropped or not, so that its path is index-determined.
        bad = self._bad
        ge_lost = block.ge_loss[row] < (config.ge_loss_bad if bad else config.ge_loss_good)
        self._bad = block.ge_move[row] >= config.ge_r if bad else block.ge_move[row] < config.ge_p

        if config.outages and _in_outage(config, t_send):
            return Fate(index, (), "outage")
        if block.loss[row] < config.loss or ge_lost:
            return Fate(index, (), "loss")
        corrupt_bits: tuple[int, ...] = ()
        if block.corrupt[row] < config.corrupt and size > 0:
            corrupt_bits = (min(int(block.corrupt_position[row] * size * 8), size * 8 - 1),)
        duplicated = block.duplicate[row] < config.duplicate
        return _Pending(index, t_send, size, 2 if duplicated else 1, corrupt_bits, duplicated,
                        block.reorder[row] < config.reorder, (block.jitter[row], block.jitter_copy[row]))

    def _complete(self, pending: _Pending, queued: tuple[float, ...]) -> Fate:
        """Steps 6–7: delay, jitter, reorder and the preserve-order clamp after the queue."""
        config = self.config
        if pending.reordered:
            delays = queued
        else:
            delays = tuple(q + max(0.0, config.delay + jitter)
                           for q, jitter in zip(queued, pending.jitters, strict=False))
        if config.preserve_order:
            t_send = pending.t_send
            ordered = []
            for delay in delays:
                departure = max(t_send + delay, self._last_departure)
                self._last_departure = departure
                ordered.append(departure - t_send)
            delays = tuple(ordered)
        return Fate(pending.index, delays, "", pending.corrupt_bits, queued[0], pending.duplicated,
                    pending.reordered)

    def describe(self) -> str:
        """The effective model on one line, in familiar units."""
        return describe_link(self.config, self.channel)


def describe_link(config: LinkConfig, channel: Channel | None = None) -> str:
    """One line naming each active part of ``config`` in netem-like words and familiar units."""
    if config.is_ideal:
        return "ideal (no delay, no loss)"
    parts = []
    if config.delay or config.jitter:
        delay = f"delay {format_duration(config.delay)}"
        if config.jitter:
            delay += f" ± {format_duration(config.jitter)} {config.distribution}"
            if config.correlation:
                delay += f" corr {format_fraction(config.correlation)}"
        parts.append(delay)
    if config.loss:
        parts.append(f"loss {format_fraction(config.loss)}")
    if config.has_gilbert_elliott:
        parts.append(f"gemodel p {format_fraction(config.ge_p)} r {format_fraction(config.ge_r)} "
                     f"1-h {format_fraction(config.ge_loss_bad)} 1-k {format_fraction(config.ge_loss_good)}")
    if config.outages:
        windows = ", ".join(f"[{format_duration(a)}, {format_duration(b)})" for a, b in config.outages)
        every = f" every {format_duration(config.outage_period)}" if config.outage_period else ""
        parts.append(f"outages {windows}{every}")
    for name in ("duplicate", "reorder", "corrupt"):
        if getattr(config, name):
            parts.append(f"{name} {format_fraction(getattr(config, name))}")
    if config.preserve_order:
        parts.append("in order")
    if config.rate:
        limit = f" limit {config.queue_limit}" if config.queue_limit else ""
        parts.append(f"rate {format_rate(config.rate)} overhead {config.overhead}B{limit}")
    if channel is not None:
        parts.append(f"on {channel.describe()}")
    return ", ".join(parts)


def make_channels(network: NetworkConfig, seed: int = 0) -> dict[str, Channel]:
    """One channel per channel of ``network``; share the dict among all robots.

    ``fifo`` channels are :class:`SharedChannel`; ``csma`` and ``aloha`` ones are the contention
    models of :mod:`network.medium`, whose backoffs draw from streams of ``seed`` named by the
    channel's position in ``network.channels``.
    """
    return {config.name: SharedChannel(config) if config.access == "fifo" else make_medium(config, seed, index)
            for index, config in enumerate(network.channels)}


#: Link-id component per direction, after the robot number.
DIRECTION_IDS = {"uplink": 0, "downlink": 1}


# -- record and replay ----------------------------------------------------------------------------
#: The keys of a fate record (:meth:`FateLog.to_record`) and the causes a fate may give.
FATE_RECORD_KEYS = frozenset({"index", "size", "delays", "cause", "corrupt_bits", "queue_delay", "duplicated",
                              "reordered"})
FATE_CAUSES = ("", "loss", "queue", "outage", "collision")


def _is_seconds(value: Any) -> bool:
    return type(value) in (int, float) and math.isfinite(value) and value >= 0


class FateLog:
    """Offered sizes and fates of one link, as plain JSON-able records (floats survive JSON exactly).

    A record is ``{"index", "size", "delays", "cause", "corrupt_bits", "queue_delay",
    "duplicated", "reordered"}``; Python's ``json`` writes floats by ``repr``, which reads back
    to the same float. Fates are kept as they come and turned into records when asked for,
    since the relay logs one per message on the loop's critical path.
    """

    def __init__(self, records: Iterable[Mapping[str, Any]] = ()) -> None:
        self._entries: list[tuple[Fate, int]] = [self.from_record(record) for record in records]

    @property
    def records(self) -> list[dict[str, Any]]:
        """Every record, in message order."""
        return [self.to_record(fate, size) for fate, size in self.entries()]

    @staticmethod
    def to_record(fate: Fate, size: int) -> dict[str, Any]:
        """The plain-data record of ``fate`` for a ``size``-byte message."""
        return {"index": fate.index, "size": size, "delays": list(fate.delays), "cause": fate.cause,
                "corrupt_bits": list(fate.corrupt_bits), "queue_delay": fate.queue_delay,
                "duplicated": fate.duplicated, "reordered": fate.reordered}

    @staticmethod
    def record_problem(record: Any, last_index: int = -1) -> str | None:
        """What is wrong with a record that :meth:`to_record` did not write (None: nothing), the one
        before it having index ``last_index``: a replayed log is checked so before its run starts."""
        if not isinstance(record, dict) or set(record) != FATE_RECORD_KEYS:
            return f"the keys {', '.join(sorted(FATE_RECORD_KEYS))}"
        index, size, delays, bits = record["index"], record["size"], record["delays"], record["corrupt_bits"]
        if type(index) is not int or index <= last_index:
            return "index: a whole number above the record before's"
        if type(size) is not int or not 1 <= size <= MAX_SMALL_FRAME_BYTES:
            return f"size: a whole number of bytes from 1 to {MAX_SMALL_FRAME_BYTES}"
        if not isinstance(delays, list) or len(delays) > 2 or not all(_is_seconds(d) for d in delays):
            return "delays: at most two finite delays ≥ 0 s"
        if record["cause"] not in FATE_CAUSES or (record["cause"] == "") != bool(delays):
            return "cause: \"\" with delays, or one of loss, queue, outage, collision without"
        if not isinstance(bits, list) or not all(type(b) is int and 0 <= b < 8 * size for b in bits):
            return "corrupt_bits: bit positions within the frame's size"
        if not _is_seconds(record["queue_delay"]):
            return "queue_delay: a finite delay ≥ 0 s"
        if type(record["duplicated"]) is not bool or type(record["reordered"]) is not bool:
            return "duplicated and reordered: true or false"
        return None

    @staticmethod
    def from_record(record: Mapping[str, Any]) -> tuple[Fate, int]:
        """The fate and size of a record written by :meth:`to_record`."""
        try:
            fate = Fate(int(record["index"]), tuple(float(d) for d in record["delays"]), str(record["cause"]),
                        tuple(int(b) for b in record["corrupt_bits"]), float(record["queue_delay"]),
                        bool(record["duplicated"]), bool(record["reordered"]))
            return fate, int(record["size"])
        except (KeyError, TypeError, ValueError) as exc:
            raise NetworkEmulationError(f"fate record: expected the keys of FateLog.to_record, got {record!r}") from exc

    def append(self, fate: Fate, size: int) -> None:
        self._entries.append((fate, size))

    def entries(self) -> list[tuple[Fate, int]]:
        """Every (fate, size), in message order (a contention channel decides fates out of that order)."""
        return sorted(self._entries, key=lambda entry: entry[0].index)


class RecordingLink:
    """Wraps a link model and logs each offer's fate in :attr:`log`."""

    def __init__(self, model: LinkModel, log: FateLog | None = None) -> None:
        self.model = model
        self.log = log if log is not None else FateLog()

    @property
    def medium(self) -> Any:
        """The wrapped model's contention channel, if any (the event queue then calls begin and finish)."""
        return getattr(self.model, "medium", None)

    @property
    def channel(self) -> Any:
        """The wrapped model's shared channel, if any."""
        return getattr(self.model, "channel", None)

    def offer(self, t_send: float, size: int) -> Fate:
        fate = self.model.offer(t_send, size)
        self.log.append(fate, size)
        return fate

    def begin(self, t_send: float, size: int, token: Any) -> Fate | None:
        fate = self.model.begin(t_send, size, token)
        if fate is not None:
            self.log.append(fate, size)
        return fate

    def finish(self, pending: Any, departures: tuple[float, ...], cause: str) -> Fate:
        fate = self.model.finish(pending, departures, cause)
        self.log.append(fate, pending.size)
        return fate

    def describe(self) -> str:
        return f"{self.model.describe()} (recording)"


class ReplayLink:
    """Gives back recorded fates in order; refuses an offer the log does not match."""

    def __init__(self, log: FateLog | Sequence[Mapping[str, Any]]) -> None:
        self._entries = log.entries() if isinstance(log, FateLog) else [FateLog.from_record(r) for r in log]
        self._count = 0

    def offer(self, t_send: float, size: int) -> Fate:
        index = self._count
        if index >= len(self._entries):
            raise NetworkEmulationError(f"replay: expected at most {len(self._entries)} messages, as many as the log "
                                        f"holds fates, got message {index + 1} (a log of a shorter run, or of "
                                        "another scenario?)")
        fate, recorded_size = self._entries[index]
        if fate.index != index:
            raise NetworkEmulationError(f"replay: record {index} is for message {fate.index}")
        if size != recorded_size:
            raise NetworkEmulationError(f"replay: message {index} is {size} bytes, the log recorded {recorded_size} "
                                        "(a log of another scenario or trigger?)")
        self._count += 1
        return fate

    def describe(self) -> str:
        return f"replay of {len(self._entries)} recorded fates"
