"""The network section's models: per-direction link parameters and shared channels, validated.

All values are SI (seconds, bit/s, bytes, probabilities in [0, 1]) once validated; on input they
may also be unit strings (``"20ms"``, ``"2%"``, ``"64kbit"``, ``"1500b"``: the field types of
:mod:`core.units`). :class:`NetworkConfig` is the resolved form, both directions explicit; the
``[network]`` section of a scenario, with its profile and keys shared by both directions, is
resolved into it by :mod:`config.network`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, get_args

from pydantic import Field, model_validator

from ncs.core.errors import ConfigError
from ncs.core.units import Duration, Fraction, Rate, Size
from ncs.core.validation import Array, ConfigModel, Count, FieldError, PositiveCount, array, show

DelayDistribution = Literal["uniform", "normal", "pareto", "paretonormal"]
DISTRIBUTIONS: tuple[str, ...] = get_args(DelayDistribution)
DIRECTIONS: tuple[str, ...] = ("uplink", "downlink")

#: An outage window [t_start, t_end), s.
Window = Annotated[tuple[Duration, Duration], array(2)]


class LinkConfig(ConfigModel):
    """One direction of one robot's link, at the message level, with netem's semantics.

    Parameters
    ----------
    delay, jitter : float
        Mean one-way delay and its spread, s. The jitter is netem's sigma: the half-width of
        ``uniform`` (delay ± jitter), the standard deviation of ``normal``, the scale of
        ``pareto`` (netem's table: delay + jitter·(4/3)(X − 1.5), X ~ Pareto(x_m = 1, α = 3),
        which has mean delay and support ≥ delay − 2/3·jitter) and of ``paretonormal``, the
        mixture 0.75·normal + 0.25·pareto. Total delays are clipped at ≥ 0.
    distribution : {"uniform", "normal", "pareto", "paretonormal"}
        Shape of the jitter (netem's default is uniform).
    correlation : float
        ρ in [0, 1): lag-1 correlation of the latent standard normals z_i = ρ z_{i−1} +
        √(1 − ρ²) ε_i of successive messages' jitter (a Gaussian-copula AR(1)). Each jitter is the
        configured distribution's quantile of Φ(z_i), so the marginal stays exactly the configured
        one; for ``normal`` ρ is the Pearson correlation of successive jitters, for ``uniform`` and
        ``pareto`` their Spearman correlation is (6/π)·asin(ρ/2); ``paretonormal`` picks its
        component independently per message, which weakens it. Duplicate copies draw independent
        jitter. (netem's own correlation is not this, and is known to distort the marginal.)
    loss : float
        Independent (Bernoulli) loss probability per message.
    ge_p, ge_r, ge_loss_bad, ge_loss_good : float
        Gilbert–Elliott chain, netem's ``loss gemodel p r 1-h 1-k``: P(good → bad), P(bad → good),
        loss probability in bad (1 − h) and in good (1 − k). The chain starts in good and moves
        once per message; ``ge_p = ge_loss_good = 0`` (the default) is off.
    outages : tuple of (float, float)
        Windows [t_start, t_end) of t_send, s, in which every message is dropped.
    outage_period : float
        When > 0, each window repeats every ``outage_period`` s: [t_start + kP, t_end + kP), k ≥ 0.
    duplicate : float
        Probability that a delivered message arrives twice (the copy has its own jitter).
    reorder : float
        Probability that a message skips delay and jitter and goes out at once (netem's reorder).
    preserve_order : bool
        Jitter never reorders: a message never departs before the previous one (netem with rate).
    corrupt : float
        Probability that a delivered message has one bit flipped (netem flips one bit too).
    rate : float
        Serialisation rate, bit/s; 0 is unlimited.
    overhead : int
        Bytes added to each message for the rate (headers below the message), bytes.
    queue_limit : int
        Messages that may wait for the rate limiter before tail drop; 0 is unlimited.
    channel : str
        Name of a :class:`ChannelConfig` whose capacity this link shares ("" is none). A link on a
        channel takes rate, overhead and queue limit from the channel and must leave its own at 0.
    """

    delay: Duration = 0.0
    jitter: Duration = 0.0
    distribution: DelayDistribution = "uniform"
    correlation: Fraction = 0.0
    loss: Fraction = 0.0
    ge_p: Fraction = 0.0
    ge_r: Fraction = 0.0
    ge_loss_bad: Fraction = 1.0
    ge_loss_good: Fraction = 0.0
    outages: Annotated[tuple[Window, ...], Array] = ()
    outage_period: Duration = 0.0
    duplicate: Fraction = 0.0
    reorder: Fraction = 0.0
    preserve_order: bool = False
    corrupt: Fraction = 0.0
    rate: Rate = 0.0
    overhead: Size = 0
    queue_limit: Count = 0
    channel: str = ""

    @model_validator(mode="after")
    def _consistent(self) -> LinkConfig:
        if self.correlation >= 1.0:
            raise FieldError("correlation", f"expected a value in [0, 1), got {show(self.correlation)}")
        if self.ge_p > 0.0 and self.ge_r <= 0.0:
            raise FieldError("ge_r", f"expected > 0 when ge_p > 0 (else the bad state never ends), "
                                     f"got {show(self.ge_r)}")
        if self.preserve_order and self.reorder > 0:
            raise FieldError("reorder", f"expected 0 with preserve_order = true (they contradict), "
                                        f"got {show(self.reorder)}")
        if self.channel:
            for name in ("rate", "overhead", "queue_limit"):
                if getattr(self, name) != 0:
                    raise FieldError(name, f"expected 0 on a link on channel {show(self.channel)} (the channel's "
                                           f"applies), got {show(getattr(self, name))}")
        for i, (start, end) in enumerate(self.outages):
            if not (math.isfinite(end) and end > start):
                raise FieldError(f"outages[{i}]", f"expected t_end > t_start, got {show([start, end])}")
            if self.outage_period != 0.0 and end - start > self.outage_period:
                raise FieldError("outage_period", f"expected ≥ every window's length ({end - start:g} s), "
                                                  f"got {show(self.outage_period)}")
        return self

    @property
    def is_ideal(self) -> bool:
        """Whether the link delivers every message once, at once, intact."""
        return self == LinkConfig()

    @property
    def has_gilbert_elliott(self) -> bool:
        """Whether the Gilbert–Elliott chain can lose anything."""
        return self.ge_p > 0 or self.ge_loss_good > 0

    @property
    def ge_stationary_bad(self) -> float:
        """π_B = p/(p + r), the long-run fraction of messages that see the bad state."""
        return self.ge_p / (self.ge_p + self.ge_r) if self.ge_p > 0 else 0.0

    @property
    def ge_stationary_loss(self) -> float:
        """π_G·(1 − k) + π_B·(1 − h), the long-run Gilbert–Elliott loss probability."""
        bad = self.ge_stationary_bad
        return (1 - bad) * self.ge_loss_good + bad * self.ge_loss_bad

    @property
    def mean_loss(self) -> float:
        """Long-run probability that a message is lost by Bernoulli or Gilbert–Elliott loss."""
        return 1 - (1 - self.loss) * (1 - self.ge_stationary_loss)


#: How the links on a channel get the medium: one FIFO (an ideal scheduler), CSMA/CA or slotted ALOHA.
ChannelAccess = Literal["fifo", "csma", "aloha"]
CHANNEL_ACCESS: tuple[str, ...] = get_args(ChannelAccess)


class ChannelConfig(ConfigModel):
    """A shared medium: every link naming it shares its capacity (docs/network-models.md).

    Parameters
    ----------
    name : str
        What the links' ``channel`` key names.
    rate : float
        Bit rate of the medium, bit/s.
    overhead : int
        Bytes added to each message below it (headers, FCS), B.
    queue_limit : int
        ``fifo``: messages that may wait in the one FIFO before tail drop. ``csma``, ``aloha``:
        frames one station may hold (the one contending included) before tail drop. 0: no limit.
    access : {"fifo", "csma", "aloha"}
        ``fifo``: one FIFO server for all links, no contention (an ideal scheduler). ``csma``:
        CSMA/CA with binary exponential backoff, IEEE 802.11 DCF basic access (no RTS/CTS).
        ``aloha``: slotted ALOHA. Both contention models are discrete-event models in simulated
        time, run by the event queue (in process and in lockstep), with collisions and retries.
    preamble : float
        PHY preamble and header sent before every frame, s: a frame's airtime is
        ``preamble + (size + overhead)·8/rate``.
    slot, sifs, difs : float
        ``csma``: backoff slot σ, short and DCF interframe spaces, s (802.11b DSSS: 20, 10, 50 µs).
    cw_min, cw_max : int
        ``csma``: contention window: a backoff is drawn uniformly from {0, …, CW}; CW starts at
        ``cw_min`` and becomes min(2·CW + 1, ``cw_max``) after each collision (802.11b: 31, 1023).
    max_attempts : int
        ``csma``, ``aloha``: transmissions of a frame before it is dropped (cause ``collision``);
        802.11's dot11ShortRetryLimit is 7.
    ack_size : int
        ``csma``: bytes of the ACK frame (802.11: 14), sent at ``rate`` after SIFS with its own
        preamble; a collision costs the ACK timeout, the same time.
    aloha_slot : float
        ``aloha``: the slot, s; a frame takes ceil(airtime/slot) slots and collides with any
        transmission that overlaps it.
    persistence : float
        ``aloha``: probability that a collided frame is sent again in each following slot.
    access_point : bool
        ``csma``, ``aloha``: every robot's downlink is sent by one station, the access point
        behind which the controllers sit, from one queue; false: each downlink is its own
        station. Each robot's uplink is always its own station.
    window : float
        Width of the bins of the channel's utilization and queue-length series, s.
    """

    name: str
    rate: Rate
    overhead: Size = 0
    queue_limit: Count = 0
    access: ChannelAccess = "fifo"
    preamble: Duration = 0.0
    slot: Duration = 20e-6
    sifs: Duration = 10e-6
    difs: Duration = 50e-6
    cw_min: PositiveCount = 31
    cw_max: PositiveCount = 1023
    max_attempts: PositiveCount = 7
    ack_size: Size = 14
    aloha_slot: Duration = 0.0
    persistence: Fraction = 0.1
    access_point: bool = True
    window: Duration = 1.0

    @model_validator(mode="after")
    def _named_and_fast(self) -> ChannelConfig:
        if not self.name:
            raise FieldError("name", f"expected a channel name, got {show(self.name)}")
        if not self.rate > 0:
            raise FieldError("rate", f"expected a rate > 0 bit/s, got {show(self.rate)}")
        if not self.window > 0:
            raise FieldError("window", f"expected a bin width > 0 s, got {show(self.window)}")
        if self.access == "csma":
            if not self.slot > 0:
                raise FieldError("slot", f"expected a backoff slot > 0 s with access = \"csma\", got {show(self.slot)}")
            if self.cw_max < self.cw_min:
                raise FieldError("cw_max", f"expected ≥ cw_min ({self.cw_min}), got {show(self.cw_max)}")
        if self.access == "aloha":
            if not self.aloha_slot > 0:
                raise FieldError("aloha_slot", f"expected a slot > 0 s with access = \"aloha\", "
                                               f"got {show(self.aloha_slot)}")
            if not self.persistence > 0:
                raise FieldError("persistence", f"expected a probability > 0 with access = \"aloha\" (else a "
                                                f"collided frame never goes again), got {show(self.persistence)}")
        return self

    def airtime(self, size: int) -> float:
        """Seconds on the medium of a ``size``-byte message: preamble + (size + overhead)·8/rate."""
        service = (size + self.overhead) * 8.0 / self.rate
        return self.preamble + service if self.preamble else service

    @property
    def ack_airtime(self) -> float:
        """Seconds on the medium of an ACK (``csma``): preamble + ack_size·8/rate."""
        return self.preamble + self.ack_size * 8.0 / self.rate


class NetworkConfig(ConfigModel):
    """Both directions of every robot's link and the channels they may share.

    ``profile`` names the profile this started from; it is informational once resolved.
    """

    section = "network"

    profile: str = ""
    uplink: LinkConfig = Field(default_factory=LinkConfig)
    downlink: LinkConfig = Field(default_factory=LinkConfig)
    channels: Annotated[tuple[ChannelConfig, ...], Array] = ()

    @model_validator(mode="after")
    def _channels_exist(self) -> NetworkConfig:
        names = [c.name for c in self.channels]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise FieldError("channels", f"expected unique names, got {show(duplicated[0])} twice")
        for direction in DIRECTIONS:
            link = getattr(self, direction)
            if link.channel and link.channel not in names:
                defined = ", ".join(names) or "none defined"
                raise FieldError(f"{direction}.channel",
                                 f"expected one of the channels ({defined}), got {show(link.channel)}")
        return self

    @property
    def is_ideal(self) -> bool:
        """Whether both directions are ideal links."""
        return self.uplink.is_ideal and self.downlink.is_ideal

    @property
    def links(self) -> dict[str, LinkConfig]:
        """``{"uplink": …, "downlink": …}``."""
        return {direction: getattr(self, direction) for direction in DIRECTIONS}

    def channel(self, name: str) -> ChannelConfig:
        """The channel called ``name``."""
        for candidate in self.channels:
            if candidate.name == name:
                return candidate
        raise ConfigError(f"network.channels: expected a channel named {show(name)}")
