"""Link-emulation models, at the message level.

A model decides the fate of the i-th message offered to a link: dropped (and why) or
delivered after a delay, possibly more than once. Fates are pure functions of the
model, its seed and the message index, so event- and time-triggered runs that offer
different messages still face the same network realisation message by message.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

from scenario.errors import ConfigError


class Fate(NamedTuple):
    """What happens to one message: delivery delays in s (empty when dropped)."""

    delays: tuple[float, ...]
    cause: str = ""

    @property
    def delivered(self) -> bool:
        return bool(self.delays)


class LinkModel(Protocol):
    """``fate(index, t_send, size) -> Fate`` for the index-th message on the link."""

    def fate(self, index: int, t_send: float, size: int) -> Fate: ...

    def describe(self) -> str: ...


@dataclass(frozen=True)
class IdealLink:
    """Delivers everything at once."""

    def fate(self, index: int, t_send: float, size: int) -> Fate:
        return Fate((0.0,))

    def describe(self) -> str:
        return "ideal (no delay, no loss)"


@dataclass(frozen=True)
class FixedDelayLink:
    """Delivers everything after ``delay`` seconds."""

    delay: float

    def __post_init__(self) -> None:
        if not self.delay >= 0:
            raise ConfigError(f"delay: expected >= 0 s, got {self.delay!r}")

    def fate(self, index: int, t_send: float, size: int) -> Fate:
        return Fate((self.delay,))

    def describe(self) -> str:
        return f"fixed delay {self.delay * 1e3:g} ms"


def make_link(delay_s: float = 0.0) -> LinkModel:
    """The link model for the given options (ideal at zero delay)."""
    return IdealLink() if delay_s == 0.0 else FixedDelayLink(delay_s)
