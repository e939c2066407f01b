"""The controller's half of the closed loop, written once for every clock and transport.

It is reactive: :meth:`ControllerSide.receive` takes one delivered measurement and returns
the command to send back, or None when the measurement is stale or invalid (in lockstep
the shell then sends an ``Ack`` so the relay knows the controller is done with it). Pure:
no Zenoh, files or clocks.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from ncs.controller.laws import ControlLaw, ControllerState
from ncs.core.signals import SensorSample


class MeasurementIn(Protocol):
    """What the controller reads of a measurement."""

    seq: int
    k: int

    @property
    def sample(self) -> SensorSample: ...


class CommandOut(NamedTuple):
    """A command as the loop sends it (the wire's ``Command`` carries the same)."""

    seq: int
    meas_seq: int
    k: int
    u: tuple[float, float]


class ControllerSide:
    """The control law behind its measurement receiver.

    Parameters
    ----------
    law
        The control law; its state starts at ``law.initial_state()``.
    """

    def __init__(self, law: ControlLaw) -> None:
        self.law = law
        self.state: ControllerState = law.initial_state()
        self.initial = self.state
        #: What the measurement receiver counted (the summary's ``receivers.controller``).
        self.receiver = dict.fromkeys(("received", "used", "stale", "rejected"), 0)
        self.commands_sent = 0
        #: One ``(k, ‖Ŵ‖, ϱ̂)`` per law update: the sample it answered, the adaptation state after it.
        self.updates: list[tuple[int, float, float]] = []
        #: Age of information of every measurement used, in simulated ms (delivery − sample).
        self.aoi_ms: list[float] = []
        self._last_used = -1

    def is_stale(self, message: MeasurementIn) -> bool:
        """The controller's stale rule: a measurement no newer than the last one used."""
        return message.seq <= self._last_used

    def reject(self) -> None:
        """A frame that failed validation (corrupted, malformed, another robot's)."""
        self.receiver["rejected"] += 1

    def receive(self, t_deliver: float, message: MeasurementIn) -> CommandOut | None:
        """Answer the valid measurement ``message`` delivered at ``t_deliver`` (s, simulated)."""
        receiver = self.receiver
        receiver["received"] += 1
        if self.is_stale(message):
            receiver["stale"] += 1
            return None
        self._last_used = message.seq
        receiver["used"] += 1
        sample = message.sample
        self.aoi_ms.append((t_deliver - sample.t) * 1e3)
        self.state, u = self.law.update(self.state, sample)
        state = self.state
        self.updates.append((message.k, state.weight_norm, float(state.rho)))
        command = CommandOut(self.commands_sent, message.seq, message.k, (float(u[0]), float(u[1])))
        self.commands_sent += 1
        return command
