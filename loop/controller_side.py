"""The controller's half of the closed loop, written once for every clock and transport.

It is reactive: :meth:`ControllerSide.accept` takes one delivered measurement and returns
the command to send back, or None when the measurement is stale or invalid (in lockstep
the shell then sends an ``Ack`` so the relay knows the controller is done with it). Pure:
no Zenoh, files or clocks.

Its rules, the same for every transport: a measurement is used only if it is newer than the
last one used (``stale`` otherwise) and plausible (:meth:`ControllerSide.implausible`): on
the sampling grid (t = k·dt, 0 ≤ seq ≤ k < N, since at most one measurement leaves per
sample), with a sequence number that has not run ahead of the samples since the last one
used (so a forged jump cannot make every later real measurement stale), and with every
value finite and within :data:`MEASUREMENT_BOUND`. A real measurement is never refused.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

from ncs.controller.laws import ControlLaw, ControllerState
from ncs.core.grid import sample_time
from ncs.core.signals import SensorSample

#: The largest magnitude of any value of a plausible measurement (errors in m and rad,
#: rates, reference inputs, the input held); a closed loop that got there has diverged.
MEASUREMENT_BOUND = 1e3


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


class Grid(NamedTuple):
    """The sampling grid the measurements come from: t_k = k·dt, k < n_samples."""

    dt: float
    n_samples: int


class ControllerSide:
    """The control law behind its measurement receiver.

    Parameters
    ----------
    law
        The control law; its state starts at ``law.initial_state()``.
    grid
        The plant's sampling grid, for the plausibility rule (None: not checked against one).
    """

    def __init__(self, law: ControlLaw, grid: Grid | None = None) -> None:
        self.law = law
        self.grid = grid
        self._last_k = -1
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
        self.last_refusal: str | None = None

    def is_stale(self, message: MeasurementIn) -> bool:
        """The controller's stale rule: a measurement no newer than the last one used."""
        return message.seq <= self._last_used

    def implausible(self, message: MeasurementIn) -> str | None:
        """Why ``message`` cannot be a real measurement of this loop's plant (None: it can)."""
        seq, k = message.seq, message.k
        sample = message.sample
        if not 0 <= seq <= k:
            return f"measurement {seq} at sample {k}: expected 0 ≤ seq ≤ k"
        grid = self.grid
        if grid is not None and (k >= grid.n_samples or sample.t != sample_time(k, grid.dt)):
            return f"sample {k} at t = {sample.t!r}: expected t = k·dt within the run"
        if seq > self._last_used and seq - self._last_used > k - self._last_k:
            return f"measurement {seq} at sample {k}: ran ahead of the samples since {self._last_used}"
        values = (*sample.e, *sample.e_dot, sample.v_r, sample.omega_r, sample.v_r_dot, *sample.u_applied)
        # In C, not a generator: this runs for every measurement. A NaN fails the first test
        # wherever it stands (max may skip it, the sum cannot), an inf the second.
        if not (math.isfinite(sum(values)) and max(map(abs, values)) <= MEASUREMENT_BOUND):
            return f"a value beyond ±{MEASUREMENT_BOUND:g}"
        return None

    def reject(self) -> None:
        """A frame that failed validation (corrupted, malformed, another robot's, implausible)."""
        self.receiver["rejected"] += 1

    def accept(self, t_deliver: float, message: MeasurementIn) -> CommandOut | None:
        """The receiver's entry: :meth:`receive` a well-formed measurement unless it is implausible.

        None when it is stale, or implausible (then counted as rejected: :attr:`last_refusal` says why).
        """
        self.last_refusal = self.implausible(message)
        if self.last_refusal is not None:
            self.receiver["rejected"] += 1
            return None
        return self.receive(t_deliver, message)

    def receive(self, t_deliver: float, message: MeasurementIn) -> CommandOut | None:
        """Answer the measurement ``message`` delivered at ``t_deliver`` (s, simulated); None if stale."""
        receiver = self.receiver
        receiver["received"] += 1
        if self.is_stale(message):
            receiver["stale"] += 1
            return None
        self._last_used = message.seq
        self._last_k = message.k
        receiver["used"] += 1
        sample = message.sample
        self.aoi_ms.append((t_deliver - sample.t) * 1e3)
        self.state, u = self.law.update(self.state, sample)
        state = self.state
        self.updates.append((message.k, state.weight_norm, float(state.rho)))
        command = CommandOut(self.commands_sent, message.seq, message.k, (float(u[0]), float(u[1])))
        self.commands_sent += 1
        return command
