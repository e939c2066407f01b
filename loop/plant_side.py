"""The plant's half of the closed loop, written once for every clock and transport.

One pass per sample t_k (:func:`plant_process`, the process body):

1. :meth:`PlantSide.sample` measures at t_k and returns the measurement to send if the
   trigger fires;
2. the body yields t_{k+1}: whoever drives it (the in-memory event queue, the lockstep
   relay's grant, the wall clock) returns once every command due before t_{k+1} has been
   handed to :meth:`PlantSide.accept_command`;
3. :meth:`PlantSide.finish_interval` applies those commands at their own instants,
   records the sample's row and integrates to t_{k+1}.

The command receiver applies the loop's rules to every command, from whatever transport:
it refuses one that is implausible (:meth:`PlantSide.implausible`: it answers a measurement
never sent or a sample not yet taken, or asks for more than :data:`COMMAND_BOUND`), drops a
stale one, and counts the ones beyond the configured actuator limits, which the robot
saturates (``saturated``). A real command is never refused, so clean runs are unchanged.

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


class Failsafe(NamedTuple):
    """The input a fault puts in place of the controller's (``ncs.runtime.plant``'s fault watch)."""

    u: tuple[float, float]


class CommandIn(Protocol):
    """What the plant reads of a command (the wire's ``Command`` and :class:`CommandOut` both have it)."""

    seq: int
    meas_seq: int
    k: int
    u: tuple[float, float]


#: The largest |v| (m/s) or |ω| (rad/s) a command may ask for at all; beyond the configured
#: actuator limits (``plant.v_limit``, ``plant.w_limit``) it is saturated, beyond this refused.
COMMAND_BOUND = 1e3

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
        #: Commands that asked for more than the actuator limits (the robot saturates them).
        self.saturated = 0
        #: Age of information of every command applied, in simulated ms (apply instant − its sample).
        self.aoi_ms: list[float] = []
        # (instant, seq, arrival, command): the arrival number breaks ties between copies of one
        # command due at one instant (a duplicate), which must never compare the commands.
        self._pending: list[tuple[float, int, int, CommandIn]] = []
        self._arrivals = 0
        #: Set by a latched failsafe (stop): no command applies any more.
        self.latched = False
        self._last_applied = -1
        self._step: tuple[tuple[float, float, float], SampleOutcome] | None = None
        self._dt = plant.dt
        #: t_{k+1} of the sample in progress: commands due before it belong to its interval.
        self.t_next = 0.0
        #: The state that :meth:`settle` left to integrate to :attr:`t_next` (None: nothing left).
        self.settled: PlantState | None = None

    @property
    def in_interval(self) -> bool:
        """Whether a sample is in progress: taken, its interval not yet finished."""
        return self._step is not None

    @property
    def k(self) -> int:
        """The index of the sample in progress (or the next one, between samples)."""
        return self.state.k - 1 if self._step is not None else self.state.k

    def sample(self) -> MeasurementOut | None:
        """Sample at t_k; the measurement to send when the trigger fires, else None."""
        if self.settled is not None:
            raise RuntimeError("sample: expected the last interval finished, got its state not yet integrated")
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
    def implausible(self, command: CommandIn) -> str | None:
        """Why ``command`` cannot be a real answer of this loop's controller (None: it can).

        It must answer a measurement this side has sent (so a sequence number far ahead locks
        nothing out), for a sample already taken, and ask for a finite input within
        :data:`COMMAND_BOUND`.
        """
        if not 0 <= command.meas_seq < self.measurements_sent:
            return f"answers measurement {command.meas_seq}, of {self.measurements_sent} sent"
        k = self.state.k - 1 if self._step is not None else self.state.k  # self.k, inline (every command)
        if not 0 <= command.k <= k:
            return f"answers sample {command.k}, at sample {k}"
        v, w = command.u
        if not (abs(v) <= COMMAND_BOUND and abs(w) <= COMMAND_BOUND):
            return f"asks for u beyond ±{COMMAND_BOUND:g}"
        return None

    def failsafe(self, instant: float, u: tuple[float, float] | None, latch: bool = False) -> None:
        """Hold ``u`` from ``instant`` on (None: keep the input held); with ``latch`` refuse every
        command from then on (an emergency stop)."""
        if latch:
            self.latched = True
        if u is not None:
            self._arrivals += 1
            heapq.heappush(self._pending, (instant, -1, self._arrivals, Failsafe(u)))

    def accept_command(self, instant: float, command: CommandIn) -> bool:
        """The receiver's entry: a well-formed command that takes effect at ``instant`` (s, simulated),
        refused (counted as rejected, False) if :meth:`implausible`, or dropped after a latched failsafe."""
        if self.latched:
            return True  # obeyed by no one: the robot stays stopped
        if self.implausible(command) is not None:
            self.receiver["rejected"] += 1
            return False
        self.receive_command(instant, command)
        return True

    def receive_command(self, instant: float, command: CommandIn) -> None:
        """A command that passed :meth:`accept_command`'s rules, taking effect at ``instant`` (s, simulated)."""
        self.receiver["received"] += 1
        limits = self.plant.config
        v, w = command.u
        if (limits.v_limit is not None and abs(v) > limits.v_limit) or \
                (limits.w_limit is not None and abs(w) > limits.w_limit):
            self.saturated += 1
        self._arrivals += 1
        heapq.heappush(self._pending, (instant, command.seq, self._arrivals, command))

    def reject_command(self) -> None:
        """A frame that failed validation (corrupted, malformed, another robot's, implausible)."""
        self.receiver["rejected"] += 1

    def is_stale(self, command: CommandIn) -> bool:
        """The plant's stale rule: a command answering no newer measurement than one applied."""
        return command.meas_seq <= self._last_applied

    def finish_interval(self, record: RowSink) -> None:
        """Apply the commands due before t_{k+1} at their instants, record the row, integrate.

        This is the one place where a command due at its instant takes effect. After the
        last sample nothing is integrated: only commands due by t_N apply. An interval that a
        driver has already finished (:meth:`settle`, then :meth:`integrated`) is not finished again.
        """
        if self._step is None:
            return
        if self.settled is None and self.settle(record) is None:
            return
        self.integrated(self.plant.advance(self.settled, self.t_next))

    def settle(self, record: RowSink) -> PlantState | None:
        """:meth:`finish_interval` but its last integration: the state to integrate to t_{k+1}
        (kept as :attr:`settled` until :meth:`integrated` or :meth:`finish_interval`), or None after
        the last sample, when the interval is finished."""
        if self._step is None or self.settled is not None:
            raise RuntimeError("settle: expected a sample in progress whose commands are not yet applied, got "
                               + ("none" if self._step is None else "one settled already"))
        q, outcome = self._step
        plant, pending = self.plant, self._pending
        t_next = self.t_next
        state = self.state
        last = state.k >= self.n_samples
        while pending and pending[0][0] < t_next:
            if last and pending[0][0] > state.t:
                break
            instant, _, _, command = heapq.heappop(pending)
            if instant > state.t:
                state = plant.advance(state, instant)
            if type(command) is Failsafe:
                state = plant.apply(state, command.u)
                continue
            if self.is_stale(command):
                self.receiver["stale"] += 1
                continue
            self._last_applied = command.meas_seq
            self.receiver["applied"] += 1
            self.aoi_ms.append((state.t - sample_time(command.k, self._dt)) * 1e3)
            state = plant.apply(state, command.u)
        record(q, outcome, state.u)
        if last:
            self.state = state
            self._step = None
            return None
        self.settled = state  # the sample stays in progress until the state reaches t_{k+1}
        return state

    def integrated(self, state: PlantState) -> None:
        """The :attr:`settled` state, integrated to t_{k+1} by the driver (``plant.advance`` to the bit)."""
        self.state = state
        self.settled = None
        self._step = None


def plant_process(side: PlantSide, send: Callable[[MeasurementOut], None], record: RowSink) -> Iterator[float]:
    """The plant's process body: for each sample, sample and send, wait for t_{k+1}, finish.

    Each value yielded is t_{k+1}; the driver resumes the body once every command due
    before it has reached :meth:`PlantSide.accept_command` (how it waits is its clock's
    business: an event queue, a relay's grant, or the wall clock).
    """
    for _ in range(side.state.k, side.n_samples):
        message = side.sample()
        if message is not None:
            send(message)
        yield side.t_next
        side.finish_interval(record)
