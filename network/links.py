"""Link-emulation models, at the message level (interim: ideal and fixed delay).

A model decides the fate of each message offered to it: dropped (and why) or delivered
after a delay, possibly more than once.
"""

from __future__ import annotations

from typing import NamedTuple

from scenario.errors import ConfigError


class Fate(NamedTuple):
    """What happens to the ``index``-th message on a link: delays in s (empty when dropped)."""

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


class FixedDelayLink:
    """Delivers everything after ``delay`` seconds (0: an ideal link)."""

    def __init__(self, delay: float = 0.0) -> None:
        if not delay >= 0:
            raise ConfigError(f"delay: expected >= 0 s, got {delay!r}")
        self.delay = delay
        self._index = 0

    def offer(self, t_send: float, size: int) -> Fate:
        fate = Fate(self._index, (self.delay,))
        self._index += 1
        return fate

    def describe(self) -> str:
        return "ideal (no delay, no loss)" if self.delay == 0 else f"fixed delay {self.delay * 1e3:g} ms"


def make_link(delay_s: float = 0.0) -> FixedDelayLink:
    """The link model for the given options (ideal at zero delay)."""
    return FixedDelayLink(delay_s)
