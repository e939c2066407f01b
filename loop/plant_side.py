"""The plant's half of the closed loop, written once for every clock and transport.

One pass per sample t_k (:func:`plant_process`, the process body):

1. :meth:`PlantSide.sample` measures at t_k and returns the measurement to send if the
   trigger fires;
2. the body yields t_{k+1}: whoever drives it (the in-memory event queue, the lockstep
   relay's grant, the wall clock) returns once every command due before t_{k+1} has been
   handed to :meth:`PlantSide.receive_command`;
3. :meth:`PlantSide.finish_interval` applies those commands at their own instants,
   records the sample's row and integrates to t_{k+1}.

Everything here is pure: no Zenoh, files or clocks. A command's instant is its simulated
delivery time in lockstep and in process, and its arrival on the wall clock in realtime:
the driver says which, the rule that applies it is the same.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator
from typing import NamedTuple, Protocol

from ncs.core.grid import sample_time
from ncs.core.signals import SensorSample
from ncs.plant.robot import PlantState, RobotPlant, SampleOutcome


class MeasurementOut(NamedTuple):
    """A measurement as the loop sends it (the wire's ``Measurement`` carries the same)."""

    seq: int
    k: int
    sample: SensorSample


class CommandIn(Protocol):
    """What the plant reads of a command (the wire's ``Command`` and :class:`CommandOut` both have it)."""

    seq: int
    meas_seq: int
    k: int
    u: tuple[float, float]


#: Told each sample's row: the posture before the sample, the sample's outcome, the input held
#: at the end of the interval (after the commands due in it).
RowSink = Callable[[tuple[float, float, float], SampleOutcome, tuple[float, float]], None]


class PlantSide:
    """The robot's side of one closed loop: sampling, the command receiver, its rows.

    Parameters
    ----------
    plant
        The robot and its sensor side.
    n_samples
        Samples to run, T/dt + 1.
    """

    def __init__(self, plant: RobotPlant, n_samples: int) -> None:
        self.plant = plant
        self.n_samples = n_samples
        self.state: PlantState = plant.initial_state()
        #: What the command receiver counted (the summary's ``receivers.plant``).
        self.receiver = dict.fromkeys(("received", "applied", "stale", "rejected"), 0)
        self.measurements_sent = 0
        #: Age of information of every command applied, in simulated ms (apply instant − its sample).
        self.aoi_ms: list[float] = []
        self._pending: list[tuple[float, int, CommandIn]] = []  # (instant, seq, command)
        self._last_applied = -1
        self._step: tuple[tuple[float, float, float], SampleOutcome] | None = None
        self._dt = plant.dt
        #: t_{k+1} of the sample in progress: commands due before it belong to its interval.
        self.t_next = 0.0

    @property
    def k(self) -> int:
        """The index of the sample in progress (or the next one, between samples)."""
        return self.state.k - 1 if self._step is not None else self.state.k

    def sample(self) -> MeasurementOut | None:
        """Sample at t_k; the measurement to send when the trigger fires, else None."""
        q = self.state.q
        self.state, outcome = self.plant.sample(self.state)
        self._step = (q, outcome)
        self.t_next = sample_time(self.state.k, self._dt)
        if not outcome.transmit:
            return None
        message = MeasurementOut(self.measurements_sent, outcome.sample.k, outcome.sample)
        self.measurements_sent += 1
        return message

    # -- the command receiver ----------------------------------------------------------------
    def receive_command(self, instant: float, command: CommandIn) -> None:
        """A valid command that takes effect at ``instant`` (s, simulated)."""
        self.receiver["received"] += 1
        heapq.heappush(self._pending, (instant, command.seq, command))

    def reject_command(self) -> None:
        """A frame that failed validation (corrupted, malformed, another robot's)."""
        self.receiver["rejected"] += 1

    def is_stale(self, command: CommandIn) -> bool:
        """The plant's stale rule: a command answering no newer measurement than one applied."""
        return command.meas_seq <= self._last_applied

    def finish_interval(self, record: RowSink) -> None:
        """Apply the commands due before t_{k+1} at their instants, record the row, integrate.

        This is the one place where a command due at its instant takes effect. After the
        last sample nothing is integrated: only commands due by t_N apply.
        """
        q, outcome = self._step
        plant, pending = self.plant, self._pending
        t_next = self.t_next
        state = self.state
        last = state.k >= self.n_samples
        while pending and pending[0][0] < t_next:
            if last and pending[0][0] > state.t:
                break
            instant, _, command = heapq.heappop(pending)
            if instant > state.t:
                state = plant.advance(state, instant)
            if self.is_stale(command):
                self.receiver["stale"] += 1
                continue
            self._last_applied = command.meas_seq
            self.receiver["applied"] += 1
            self.aoi_ms.append((state.t - sample_time(command.k, self._dt)) * 1e3)
            state = plant.apply(state, command.u)
        record(q, outcome, state.u)
        self.state = state if last else plant.advance(state, t_next)
        self._step = None


def plant_process(side: PlantSide, send: Callable[[MeasurementOut], None], record: RowSink) -> Iterator[float]:
    """The plant's process body: for each sample, sample and send, wait for t_{k+1}, finish.

    Each value yielded is t_{k+1}; the driver resumes the body once every command due
    before it has reached :meth:`PlantSide.receive_command` (how it waits is its clock's
    business: an event queue, a relay's grant, or the wall clock).
    """
    for _ in range(side.state.k, side.n_samples):
        message = side.sample()
        if message is not None:
            send(message)
        yield side.t_next
        side.finish_interval(record)
