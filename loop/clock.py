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
    calls ``take_in(timeout_s)`` to receive what arrives (``timeout_s`` 0 means: do not block).
    It sleeps in ``take_in`` until ``SPIN_S`` before the deadline, in naps of at most ``NAP_S``,
    then spins the last stretch. Every wake-up costs CPU (0.07-0.1 ms on a small virtual
    machine: ``tools/wakeup_cost.py``), and so does spinning, which also holds a core the other
    processes of the loop need: a 10-ms sample period takes one nap and at most ``SPIN_S`` of
    spinning. Instants after ``t_last`` are not waited for (nothing is due there).

    Parameters
    ----------
    t0_ns
        The wall-clock origin (``time.time_ns()`` scale).
    take_in
        Receives messages for at most the given number of seconds.
    t_last
        The last instant worth waiting for, s (the last sample's).
    now_ns
        The wall clock, ns (``time.time_ns``; a test's fake clock).
    """

    #: A sleep there wakes about 0.3 ms late (without spinning the plant's tick lateness was
    #: 0.32-0.36 ms at p50), so the last half millisecond is spun.
    SPIN_S = 0.0005
    #: The longest sleep, so that the caller's watch (a silent peer, a dead parent) runs at least this often.
    NAP_S = 0.01

    def __init__(self, t0_ns: int, take_in: Callable[[float], None], t_last: float = float("inf"),
                 now_ns: Callable[[], int] = time.time_ns) -> None:
        self.t0_ns = t0_ns
        self.now_ns = now_ns
        self.take_in = take_in
        self.t_last = t_last
        #: How late each wait returned, ms.
        self.lateness_ms: list[float] = []

    def now(self) -> float:
        """The current instant, in simulated seconds."""
        return (self.now_ns() - self.t0_ns) / 1e9

    def wait_until(self, t: float) -> None:
        if t > self.t_last:
            return
        deadline_ns = self.t0_ns + round(t * 1e9)
        now_ns = self.now_ns
        while (remaining := (deadline_ns - now_ns()) / 1e9) > 0:
            self.take_in(min(remaining - self.SPIN_S, self.NAP_S) if remaining > self.SPIN_S else 0.0)
        self.lateness_ms.append((now_ns() - deadline_ns) / 1e6)
        self.take_in(0.0)
