"""The clocks a process body runs on, as SimPy runs one process on either environment.

A body (:func:`~ncs.loop.plant_side.plant_process`) yields the simulated instant it must
wait for; :func:`drive` hands each one to a :class:`Clock`, which returns once the loop may
go on to it:

- simulated time: the in-memory event queue (:class:`~ncs.loop.simulation.InMemoryNetwork`)
  delivers everything due before the instant, and time is simply the next event's;
- wall time: :class:`WallClock` takes in what arrives until the wall clock reaches the
  instant's deadline.

The lockstep process over Zenoh drives the same body from its callbacks instead: a step
that must wait for the relay's grant returns, and the grant resumes the body, which saves
a thread hop per step (``ncs.runtime.plant``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Protocol


class Clock(Protocol):
    """Whatever makes simulated time pass for a process body."""

    def wait_until(self, t: float) -> None:
        """Return once the loop may go on to the simulated instant ``t`` (s)."""


def drive(body: Iterator[float], clock: Clock) -> None:
    """Run ``body`` to its end on ``clock``."""
    for t_next in body:
        clock.wait_until(t_next)


class WallClock:
    """Simulated seconds as wall-clock time since ``t0_ns``, with absolute deadlines.

    Deadlines are absolute (t0 + t), so lateness never accumulates. While it waits the clock
    calls ``take_in(timeout_s)`` to receive what arrives (``timeout_s`` 0 means: do not block);
    it sleeps most of the way through ``take_in`` and spins the last stretch for a tight
    deadline. Instants after ``t_last`` are not waited for (nothing is due there).

    Parameters
    ----------
    t0_ns
        The wall-clock origin (``time.time_ns()`` scale).
    take_in
        Receives messages for at most the given number of seconds.
    t_last
        The last instant worth waiting for, s (the last sample's).
    """

    SPIN_S = 0.0015
    NAP_S = 0.002

    def __init__(self, t0_ns: int, take_in: Callable[[float], None], t_last: float = float("inf")) -> None:
        self.t0_ns = t0_ns
        self.take_in = take_in
        self.t_last = t_last
        #: How late each wait returned, ms.
        self.lateness_ms: list[float] = []

    def now(self) -> float:
        """The current instant, in simulated seconds."""
        return (time.time_ns() - self.t0_ns) / 1e9

    def wait_until(self, t: float) -> None:
        if t > self.t_last:
            return
        deadline_ns = self.t0_ns + round(t * 1e9)
        while (remaining := (deadline_ns - time.time_ns()) / 1e9) > 0:
            self.take_in(min(remaining, self.NAP_S) if remaining > self.SPIN_S else 0.0)
        self.lateness_ms.append((time.time_ns() - deadline_ns) / 1e6)
        self.take_in(0.0)
