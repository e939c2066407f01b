"""The in-process closed loop: the reference that every distributed lockstep run reproduces.

It runs the same process body as the plant process (:func:`~ncs.loop.plant_side.plant_process`)
and the same controller side as the controller process, over the in-memory transport: the
scenario's links as an event queue in simulated time (:class:`~ncs.network.eventqueue.EventQueue`,
the relay's own), with the controller at its far end answering each delivery at once. Over an
ideal network every event is answered at its own sample, as in the paper's loop.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import NamedTuple

import numpy as np

from ncs.config.build import make_law, make_links, make_plant
from ncs.config.scenario import ScenarioConfig
from ncs.controller.sliding import sliding_variable
from ncs.loop.clock import drive
from ncs.loop.controller_side import ControllerSide, Grid
from ncs.loop.plant_side import MeasurementOut, PlantSide, plant_process
from ncs.loop.trace import Trace, forward_fill
from ncs.network.eventqueue import Delivery, EventQueue, Link
from ncs.network.frame_size import command_size, measurement_size
from ncs.plant.robot import SampleOutcome

#: Called after each sample k with the trace buffers filled up to row k (``s`` is filled only at the end).
SampleObserver = Callable[[int, Trace], None]


class Run(NamedTuple):
    """An in-process run: the trace, the per-link counters, the receivers' counters, the channels'."""

    trace: Trace
    links: dict
    receivers: dict
    #: Each shared channel's counters by name (:meth:`~network.eventqueue.EventQueue.channel_report`).
    channels: dict = {}  # noqa: RUF012 - a NamedTuple default, never mutated


#: Float columns of a recorded row: q (3), t, q_r (3), e (3), u (2), λ, v_r, ω_r, ‖Ŵ‖, ϱ̂.
ROW_WIDTH = 17


class TraceRecorder:
    """The trace buffers of one loop and the row sink that fills them (``record``).

    Parameters
    ----------
    n
        Samples, T/dt + 1.
    controller
        The loop's controller side (‖Ŵ‖ and ϱ̂ are read from it at each row).
    observer
        Optional; told each sample as it is produced (see :func:`simulate`).
    fill
        What unwritten float rows hold (a fleet's diverged robot leaves rows unwritten: NaN).
    """

    def __init__(self, n: int, controller: ControllerSide, observer: SampleObserver | None = None,
                 fill: float | None = None) -> None:
        self.controller = controller
        # One row of every float column per sample, so that recording a sample is one assignment
        # (a dozen numpy item assignments cost more than the rest of the recorder); the columns
        # are views of it while the run goes, for the observer, and contiguous copies at the end.
        rows = np.empty((n, ROW_WIDTH)) if fill is None else np.full((n, ROW_WIDTH), fill)
        transmit = np.zeros(n, dtype=bool)
        s = np.empty((n, 2)) if fill is None else np.full((n, 2), fill)
        self.trace = buffers = Trace(rows[:, 3], rows[:, 0:3], rows[:, 4:7], rows[:, 7:10], s, rows[:, 10:12],
                                     rows[:, 12], transmit, rows[:, 15], rows[:, 16], rows[:, 13], rows[:, 14])

        def record(posture: tuple[float, float, float], outcome: SampleOutcome, held: tuple[float, float]) -> None:
            sample, ref, state = outcome.sample, outcome.reference, controller.state
            k = sample.k
            rows[k] = (*posture, sample.t, ref.x, ref.y, ref.theta, *sample.e, *held, outcome.lam,
                       ref.v, ref.omega, state.weight_norm, state.rho)
            transmit[k] = outcome.transmit
            if observer is not None:
                observer(k, buffers)

        self.record = record

    def finish(self, config: ScenarioConfig) -> Trace:
        """The trace with ‖Ŵ‖ and ϱ̂ forward-filled from the updates, and s computed."""
        buffers, controller = self.trace, self.controller
        n = buffers.t.size
        ks, w_updates, rho_updates = (np.array(column) for column in zip(*controller.updates, strict=True)) \
            if controller.updates else (np.array([]),) * 3
        buffers.w_norm[:] = forward_fill(n, ks, w_updates, controller.initial.weight_norm)
        buffers.rho[:] = forward_fill(n, ks, rho_updates, float(controller.initial.rho))
        buffers.s[:] = sliding_variable(buffers.e, buffers.v_r, config.surface)
        return Trace(**{name: np.ascontiguousarray(column) for name, column in buffers.arrays().items()})


class InMemoryNetwork:
    """The in-process transport: both links as one event queue, the controller at the far end.

    :meth:`send` offers a measurement to the uplink at its sample time; :meth:`wait_until`
    (the simulated :class:`~ncs.loop.clock.Clock`) hands every copy due before ``t`` to its
    receiver in time order, the controller's answers going back over the downlink as the
    relay's would.
    """

    def __init__(self, links: Mapping[str, Link], plant: PlantSide, controller: ControllerSide,
                 robot: int = 0) -> None:
        self.queue = EventQueue(links)
        self.plant = plant
        self.controller = controller
        self.robot = robot

    def send(self, message: MeasurementOut) -> None:
        self.queue.offer("uplink", message.sample.t, message, measurement_size(self.robot, message.seq, message.k))

    def wait_until(self, t_until: float) -> None:
        queue, plant, controller, robot = self.queue, self.plant, self.controller, self.robot
        while (delivery := queue.next_delivery(t_until)) is not None:
            hand_over(queue, delivery, plant, controller, robot)


def hand_over(queue: EventQueue, delivery: Delivery, plant: PlantSide, controller: ControllerSide,
              robot: int = 0) -> None:
    """Hand one delivery to its receiver, as the relay's rx frame would (``robot``: the loop's robot id).

    A corrupted copy is rejected; a command goes to the plant's receiver, a measurement to the
    controller's, whose answer is offered to the downlink at the delivery instant. The
    in-process transports (one robot, a fleet) both deliver through here.
    """
    message = delivery.message
    if delivery.direction == "downlink":
        if delivery.fate.corrupt_bits:
            plant.reject_command()
        else:
            plant.accept_command(delivery.t_deliver, message)
        return
    if delivery.fate.corrupt_bits:
        controller.reject()
        return
    reply = controller.accept(delivery.t_deliver, message)
    if reply is not None:
        queue.offer("downlink", delivery.t_deliver, reply, command_size(robot, reply.seq, reply.meas_seq, reply.k),
                    delivery.robot)


def simulate(config: ScenarioConfig, seed: int = 0, observer: SampleObserver | None = None,
             links: Mapping[str, Link] | None = None, robot: int = 0) -> Run:
    """Run the closed loop of ``config`` for one seed in one process: the reference run.

    Parameters
    ----------
    config, seed
        The scenario and its seed (disturbances and network).
    observer
        Optional; sees every sample as it is produced, so that a caller can write the trace
        incrementally or report progress without the loop knowing about files or terminals.
        ‖Ŵ‖ and ϱ̂ belong to the sample of the measurement that produced them; an observer
        sees the values known so far, and the returned trace the final ones.
    links
        Link models to use instead of those of ``config.network`` (e.g. a replay).
    robot
        The robot of the fleet to run, alone: its scenario (:meth:`ScenarioConfig.robot_scenario`),
        reference placement, disturbance and link streams, and frame sizes. Robot 0 is the
        single-robot run. When no channel carries another robot's links, robot ``robot`` of
        :func:`loop.fleet.simulate_fleet` equals this run bit for bit.
    """
    config = config.robot_scenario(robot)
    n = config.n_samples
    plant = PlantSide(make_plant(config, seed, robot), n)
    controller = ControllerSide(make_law(config), Grid(config.dt, n))
    network = InMemoryNetwork(links if links is not None else make_links(config.network, seed, robot),
                              plant, controller, robot)
    recorder = TraceRecorder(n, controller, observer)
    drive(plant_process(plant, network.send, recorder.record), network)
    trace = recorder.finish(config)
    receivers = {"controller": dict(controller.receiver), "plant": dict(plant.receiver)}
    return Run(trace, network.queue.report(), receivers, network.queue.channel_report(config.duration))
