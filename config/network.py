"""The network configuration: per-direction link models and shared channels, frozen and validated.

All values are SI (seconds, bit/s, bytes, probabilities in [0, 1]). :func:`network_from_dict`
builds a :class:`NetworkConfig` from the plain ``[network]`` section of a scenario TOML, where
values may also be unit strings (``"20ms"``, ``"2%"``, ``"64kbit"``, see :mod:`core.units`):

1. ``profile = "NAME"`` starts from a shipped profile (:mod:`config.profiles`);
2. link keys directly under ``[network]`` apply to both directions;
3. ``[network.uplink]`` / ``[network.downlink]`` override one direction;
4. ``[[network.channels]]``, when given, replace the profile's channels.

:func:`apply_network_override` gives ``--set network.…`` its meaning (see there).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from ncs.core.errors import ConfigError
from ncs.core.units import parse_duration, parse_fraction, parse_rate, parse_size
from ncs.core.validation import require as _require

DelayDistribution = Literal["uniform", "normal", "pareto", "paretonormal"]
DISTRIBUTIONS: tuple[str, ...] = ("uniform", "normal", "pareto", "paretonormal")
DIRECTIONS: tuple[str, ...] = ("uplink", "downlink")


def _check_non_negative(name: str, value: float, unit: str) -> None:
    _require(isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
             and value >= 0, f"{name}: expected a finite value >= 0 {unit}, got {value!r}")


def _check_probability(name: str, value: float) -> None:
    _require(isinstance(value, int | float) and not isinstance(value, bool) and 0.0 <= value <= 1.0,
             f"{name}: expected a probability in [0, 1], got {value!r}")


def _check_count(name: str, value: int) -> None:
    _require(isinstance(value, int) and not isinstance(value, bool) and value >= 0,
             f"{name}: expected an integer >= 0, got {value!r}")


@dataclass(frozen=True)
class LinkConfig:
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

    delay: float = 0.0
    jitter: float = 0.0
    distribution: DelayDistribution = "uniform"
    correlation: float = 0.0
    loss: float = 0.0
    ge_p: float = 0.0
    ge_r: float = 0.0
    ge_loss_bad: float = 1.0
    ge_loss_good: float = 0.0
    outages: tuple[tuple[float, float], ...] = ()
    outage_period: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    preserve_order: bool = False
    corrupt: float = 0.0
    rate: float = 0.0
    overhead: int = 0
    queue_limit: int = 0
    channel: str = ""

    def __post_init__(self) -> None:
        for name in ("delay", "jitter", "outage_period"):
            _check_non_negative(name, getattr(self, name), "s")
        _check_non_negative("rate", self.rate, "bit/s")
        _require(self.distribution in DISTRIBUTIONS,
                 f"distribution: expected one of {', '.join(DISTRIBUTIONS)}, got {self.distribution!r}")
        for name in ("correlation", "loss", "ge_p", "ge_r", "ge_loss_bad", "ge_loss_good", "duplicate",
                     "reorder", "corrupt"):
            _check_probability(name, getattr(self, name))
        _require(self.correlation < 1.0, f"correlation: expected a value in [0, 1), got {self.correlation!r}")
        _require(self.ge_p == 0.0 or self.ge_r > 0.0,
                 f"ge_r: expected > 0 when ge_p > 0 (else the bad state never ends), got {self.ge_r!r}")
        for name in ("overhead", "queue_limit"):
            _check_count(name, getattr(self, name))
        _require(isinstance(self.preserve_order, bool),
                 f"preserve_order: expected a bool, got {self.preserve_order!r}")
        _require(not (self.preserve_order and self.reorder > 0),
                 f"reorder: expected 0 with preserve_order = true (they contradict), got {self.reorder!r}")
        _require(isinstance(self.channel, str), f"channel: expected a name, got {self.channel!r}")
        if self.channel:
            for name in ("rate", "overhead", "queue_limit"):
                _require(getattr(self, name) == 0,
                         f"{name}: expected 0 on a link on channel {self.channel!r} (the channel's applies), "
                         f"got {getattr(self, name)!r}")
        for i, window in enumerate(self.outages):
            _require(len(window) == 2, f"outages[{i}]: expected (t_start, t_end), got {window!r}")
            start, end = window
            _check_non_negative(f"outages[{i}] start", start, "s")
            _require(isinstance(end, int | float) and math.isfinite(end) and end > start,
                     f"outages[{i}]: expected t_end > t_start, got {window!r}")
            _require(self.outage_period == 0.0 or end - start <= self.outage_period,
                     f"outage_period: expected >= every window's length ({end - start:g} s), "
                     f"got {self.outage_period!r}")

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


@dataclass(frozen=True)
class ChannelConfig:
    """A shared medium: every link naming it shares one FIFO of ``rate`` bit/s.

    ``overhead`` bytes are added to each message, and ``queue_limit`` messages may wait (0: no
    limit) before tail drop.
    """

    name: str
    rate: float
    overhead: int = 0
    queue_limit: int = 0

    def __post_init__(self) -> None:
        _require(isinstance(self.name, str) and self.name != "", f"name: expected a channel name, got {self.name!r}")
        _require(isinstance(self.rate, int | float) and math.isfinite(self.rate) and self.rate > 0,
                 f"channels.{self.name}.rate: expected a rate > 0 bit/s, got {self.rate!r}")
        _check_count(f"channels.{self.name}.overhead", self.overhead)
        _check_count(f"channels.{self.name}.queue_limit", self.queue_limit)


@dataclass(frozen=True)
class NetworkConfig:
    """Both directions of every robot's link and the channels they may share.

    ``profile`` names the profile this started from; it is informational once resolved.
    """

    profile: str = ""
    uplink: LinkConfig = field(default_factory=LinkConfig)
    downlink: LinkConfig = field(default_factory=LinkConfig)
    channels: tuple[ChannelConfig, ...] = ()

    def __post_init__(self) -> None:
        _require(isinstance(self.profile, str), f"network.profile: expected a name, got {self.profile!r}")
        names = [c.name for c in self.channels]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise ConfigError(f"network.channels: expected unique names, got {duplicated[0]!r} twice")
        for direction in DIRECTIONS:
            link = getattr(self, direction)
            _require(not link.channel or link.channel in names,
                     f"network.{direction}.channel: expected one of the channels "
                     f"({', '.join(names) or 'none defined'}), got {link.channel!r}")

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
        raise ConfigError(f"network.channels: expected a channel named {name!r}")


# -- from plain data ------------------------------------------------------------------------------
def _choice(allowed: Sequence[str]) -> Callable[[Any, str], str]:
    def parse(value: Any, name: str) -> str:
        _require(value in allowed, f"{name}: expected one of {', '.join(allowed)}, got {value!r}")
        return value
    return parse


def _boolean(value: Any, name: str) -> bool:
    _require(isinstance(value, bool), f"{name}: expected true or false, got {value!r}")
    return value


def _integer(value: Any, name: str) -> int:
    _require(isinstance(value, int) and not isinstance(value, bool) and value >= 0,
             f"{name}: expected an integer >= 0, got {value!r}")
    return value


def _text(value: Any, name: str) -> str:
    _require(isinstance(value, str), f"{name}: expected a string, got {value!r}")
    return value


def _windows(value: Any, name: str) -> tuple[tuple[float, float], ...]:
    _require(isinstance(value, list | tuple), f"{name}: expected an array of [t_start, t_end], got {value!r}")
    out = []
    for i, window in enumerate(value):
        _require(isinstance(window, list | tuple) and len(window) == 2,
                 f"{name}[{i}]: expected [t_start, t_end] like [\"10s\", \"12s\"], got {window!r}")
        out.append((parse_duration(window[0], f"{name}[{i}][0]"), parse_duration(window[1], f"{name}[{i}][1]")))
    return tuple(out)


#: How each link key is read from plain data: unit strings or SI numbers.
LINK_PARSERS: dict[str, Callable[[Any, str], Any]] = {
    "delay": parse_duration, "jitter": parse_duration, "distribution": _choice(DISTRIBUTIONS),
    "correlation": parse_fraction, "loss": parse_fraction, "ge_p": parse_fraction, "ge_r": parse_fraction,
    "ge_loss_bad": parse_fraction, "ge_loss_good": parse_fraction, "outages": _windows,
    "outage_period": parse_duration, "duplicate": parse_fraction, "reorder": parse_fraction,
    "preserve_order": _boolean, "corrupt": parse_fraction, "rate": parse_rate, "overhead": parse_size,
    "queue_limit": _integer, "channel": _text,
}
CHANNEL_PARSERS: dict[str, Callable[[Any, str], Any]] = {
    "name": _text, "rate": parse_rate, "overhead": parse_size, "queue_limit": _integer,
}
NETWORK_KEYS: tuple[str, ...] = ("profile", *DIRECTIONS, "channels")


def _parsed(data: Mapping[str, Any], parsers: Mapping[str, Callable[[Any, str], Any]], prefix: str,
            extra: Sequence[str] = ()) -> dict[str, Any]:
    """The keys of ``data`` read by ``parsers``, refusing unknown ones (``extra`` are skipped)."""
    unknown = sorted(set(data) - set(parsers) - set(extra))
    _require(not unknown, f"unknown key {prefix}{unknown[0] if unknown else ''}: expected one of "
             f"{', '.join(sorted({*parsers, *extra}))}")
    return {key: parsers[key](value, f"{prefix}{key}") for key, value in data.items() if key in parsers}


def _link(base: LinkConfig, values: Mapping[str, Any], prefix: str) -> LinkConfig:
    try:
        return replace(base, **values)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}") from exc


def _channel(data: Mapping[str, Any], prefix: str) -> ChannelConfig:
    values = _parsed(data, CHANNEL_PARSERS, prefix)
    missing = [key for key in ("name", "rate") if key not in values]
    _require(not missing, f"{prefix}{missing[0] if missing else ''}: expected a value (a channel needs name and rate)")
    return ChannelConfig(**values)


def network_from_dict(data: Mapping[str, Any], prefix: str = "network.") -> NetworkConfig:
    """Resolve a plain ``[network]`` section (see the module docstring for the order)."""
    _require(isinstance(data, Mapping), f"{prefix.rstrip('.')}: expected a table, got {data!r}")
    base = NetworkConfig()
    profile = data.get("profile", "")
    if profile:
        from ncs.config.profiles import load_profile

        base = load_profile(_text(profile, f"{prefix}profile"))
    shared = _parsed(data, LINK_PARSERS, prefix, extra=NETWORK_KEYS)
    links = {}
    for direction in DIRECTIONS:
        table = data.get(direction, {})
        _require(isinstance(table, Mapping), f"{prefix}{direction}: expected a table, got {table!r}")
        own = _parsed(table, LINK_PARSERS, f"{prefix}{direction}.")
        links[direction] = _link(getattr(base, direction), {**shared, **own}, f"{prefix}{direction}.")
    channels = base.channels
    if "channels" in data:
        raw = data["channels"]
        _require(isinstance(raw, list | tuple) and all(isinstance(c, Mapping) for c in raw),
                 f"{prefix}channels: expected an array of tables, got {raw!r}")
        channels = tuple(_channel(c, f"{prefix}channels[{i}].") for i, c in enumerate(raw))
    return NetworkConfig(profile=profile, channels=channels, **links)


def apply_network_override(section: dict[str, Any], path: Sequence[str], value: Any) -> None:
    """Set ``--set network.<path>=value`` in the plain ``[network]`` section, in place.

    ``profile`` starts the section afresh from that profile (so that it also works on a resolved
    config.toml, where every link value is explicit); a bare link key sets it in both directions,
    so that it beats the file's per-direction values; anything else is set where it names.
    """
    if list(path) == ["profile"]:
        section.clear()
        section["profile"] = value
        return
    if len(path) == 1 and path[0] in LINK_PARSERS:
        for direction in DIRECTIONS:
            table = section.setdefault(direction, {})
            _require(isinstance(table, dict), f"override network.{direction}: expected a table")
            table[path[0]] = value
        return
    node = section
    for part in path[:-1]:
        child = node.setdefault(part, {})
        _require(isinstance(child, dict), f"override network.{'.'.join(path)}: {part} is not a table")
        node = child
    node[path[-1]] = value
