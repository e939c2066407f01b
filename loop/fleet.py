"""A fleet in one process: N closed loops over one network, every robot's links in one event queue.

Each robot is the single robot's loop, written once: a :class:`~loop.plant_side.PlantSide`
running :func:`~loop.plant_side.plant_process`, a :class:`~loop.controller_side.ControllerSide`
at the far end of its links. What the robots share is the event queue
(:class:`~network.eventqueue.EventQueue`): every robot's offers reach the link models in time
order, so a channel that several robots' links name (``[[network.channels]]``, by default every
link of a profile that has one) sees the fleet's traffic as it comes, and the contention models
of :mod:`network.medium` run inside the same queue.

Stepping. Every robot samples on the same grid t_k = k·dt. At each step the driver
(:func:`drive_together`) resumes every robot's body in robot order (each finishes its last
interval, samples t_k and offers what it sends at t_k), then the queue delivers everything due
before t_{k+1}, in time order and, at equal times, in the order it was offered. Before the
bodies are resumed, :func:`finish_together` finishes every robot's interval as its body would,
integrating robots of one form together (:class:`~plant.batch.BatchIntegrator`, the scalar
floats to the bit), which is most of a fleet's CPU time. A distributed
fleet can keep these pieces: the per-robot sides as they are, and one queue (the relay's) for
all robots' links.

What holds (``tests/test_fleet.py``):

- a fleet of one robot is :func:`loop.simulation.simulate`, bit for bit;
- robot i's reference placement, disturbances and link random numbers depend on (seed, i) only;
  so when no channel carries links of two robots, robot i's trace and counters are the same to
  the bit in every fleet that has it, and equal ``simulate(config, seed, robot=i)`` (robot 0:
  the single-robot run);
- on a shared channel the robots interact through it only, and a rerun is identical to the bit.

A robot whose loop diverges (:class:`~core.errors.DivergenceError`) stops there; the others go
on. Its trace holds NaN from the sample where it stopped, and :attr:`FleetRun.diverged` says when.
Nothing is handed to its controller after that (what was in flight still counts on the links).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import NamedTuple

import numpy as np

from ncs.config.build import make_law, make_links, make_plant
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import DivergenceError
from ncs.core.grid import sample_time
from ncs.loop.clock import Clock
from ncs.loop.controller_side import ControllerSide, Grid
from ncs.loop.plant_side import MeasurementOut, PlantSide, RowSink, plant_process
from ncs.loop.simulation import Run, SampleObserver, TraceRecorder, hand_over
from ncs.network.eventqueue import EventQueue
from ncs.network.frame_size import measurement_size
from ncs.network.links import make_channels
from ncs.plant.batch import BatchIntegrator

#: Told (simulated time s of the sample just made, events so far over the fleet) after every step.
FleetProgress = Callable[[float, int], None]


class FleetRun(NamedTuple):
    """An in-process fleet run.

    Attributes
    ----------
    robots : list of Run
        Per robot, in order: its trace, link counters, receivers (``channels`` empty).
    channels : dict
        Each shared channel's counters, by name.
    scenarios : list of ScenarioConfig
        The scenario each robot ran (:meth:`ScenarioConfig.robot_scenario`).
    diverged : dict of int to (float, str)
        Robots whose loop diverged: the simulated time (s) and the error's text.
    """

    robots: list[Run]
    channels: dict
    scenarios: list[ScenarioConfig]
    diverged: dict[int, tuple[float, str]]


def drive_together(bodies: Sequence[Iterator[float]], clock: Clock,
                   stopped: Callable[[int], bool] = lambda _robot: False,
                   after_step: Callable[[float], None] | None = None,
                   before_resume: Callable[[], None] | None = None) -> None:
    """Run process bodies in lockstep on one clock: resume each once, then wait for their common instant.

    Parameters
    ----------
    bodies
        One body per robot (they yield the same t_{k+1} at every step: one sampling grid).
    clock
        What makes simulated time pass (here the fleet's in-memory network).
    stopped
        Told a body's index before it is resumed; True ends that body (a diverged robot).
    after_step
        Optional; told the instant waited for after every step.
    before_resume
        Optional; called after every wait, before the bodies are resumed (the in-process fleet
        finishes its robots' intervals together there: :func:`finish_together`).
    """
    active = list(enumerate(bodies))
    while active:
        t_next: float | None = None
        still = []
        for index, body in active:
            if stopped(index):
                continue
            t = next(body, None)
            if t is None:
                continue
            if t_next is None:
                t_next = t
            elif t != t_next:
                raise ValueError(f"bodies: expected one sampling grid, got t = {t!r} and {t_next!r} in one step")
            still.append((index, body))
        if t_next is None:
            return
        clock.wait_until(t_next)
        if after_step is not None:
            after_step(t_next)
        if before_resume is not None:
            before_resume()
        active = still


class FleetNetwork:
    """The in-process transport of a fleet: every robot's links in one event queue, controllers at the far ends.

    Robot ``i`` is ``plants[i]``, ``controllers[i]``; its links were added to ``queue`` as robot ``i``.
    """

    def __init__(self, queue: EventQueue, plants: Sequence[PlantSide], controllers: Sequence[ControllerSide]
                 ) -> None:
        self.queue = queue
        self.plants = list(plants)
        self.controllers = list(controllers)
        #: Robots whose loop diverged: the simulated time and the error's text.
        self.diverged: dict[int, tuple[float, str]] = {}

    def sender(self, robot: int) -> Callable[[MeasurementOut], None]:
        """What robot ``robot``'s plant body sends its measurements with."""
        queue = self.queue

        def send(message: MeasurementOut) -> None:
            queue.offer("uplink", message.sample.t, message, measurement_size(robot, message.seq, message.k), robot)

        return send

    def wait_until(self, t_until: float) -> None:
        queue, plants, controllers, diverged = self.queue, self.plants, self.controllers, self.diverged
        while (delivery := queue.next_delivery(t_until)) is not None:
            robot = delivery.robot
            if delivery.direction == "uplink" and robot in diverged:
                continue  # its loop is over: its controller gets nothing more (what was in flight still counts)
            try:
                hand_over(queue, delivery, plants[robot], controllers[robot], robot)
            except DivergenceError as exc:
                diverged[robot] = (delivery.t_deliver, str(exc))


def finish_together(sides: Sequence[PlantSide], records: Sequence[RowSink], integrator: BatchIntegrator,
                    diverged: dict[int, tuple[float, str]]) -> None:
    """Finish every running robot's interval as its body would, integrating the robots together.

    Each robot's commands apply and its row is recorded (:meth:`PlantSide.settle`), in robot
    order; then ``integrator`` takes all of them to t_{k+1} at once. Robots only meet in the
    event queue, which none of this touches, so each robot's numbers are its body's own. A robot
    the integrator leaves out (alone in its form, or not finite) is integrated by its body, as
    without this. A divergence while applying a command stops the robot as
    :func:`stopping_at_divergence` would.
    """
    items = []
    for robot, side in enumerate(sides):
        if robot in diverged or side.settled is not None or not side.in_interval:
            continue
        try:
            state = side.settle(records[robot])
        except DivergenceError as exc:
            diverged.setdefault(robot, (side.state.t, str(exc)))
            continue
        if state is not None:
            items.append((robot, state, side.t_next))
    for robot, state in integrator.advance(items).items():
        sides[robot].integrated(state)


def stopping_at_divergence(robot: int, side: PlantSide, body: Iterator[float],
                           diverged: dict[int, tuple[float, str]]) -> Iterator[float]:
    """``body``, ended at a divergence of its plant, noted in ``diverged[robot]`` (simulated time, error text).

    The in-process fleet and the distributed fleet's plant workers stop a robot with it alike.
    """
    try:
        yield from body
    except DivergenceError as exc:
        diverged.setdefault(robot, (side.state.t, str(exc)))


def simulate_fleet(config: ScenarioConfig, seed: int = 0, progress: FleetProgress | None = None,
                   observers: Sequence[SampleObserver | None] | None = None) -> FleetRun:
    """Run the ``config.fleet.robots`` closed loops of ``config`` together in one process.

    Parameters
    ----------
    config, seed
        The scenario (its ``[fleet]`` section says how many robots, where, and what each changes)
        and the run seed.
    progress
        Optional; told the simulated time and the fleet's events so far after every step.
    observers
        Optional; robot i's is told each of its samples as it is produced (as :func:`simulate`'s).
    """
    n_robots = config.fleet.robots
    n = config.n_samples
    channels = make_channels(config.network, seed)
    queue = EventQueue()
    scenarios, plants, controllers, recorders = [], [], [], []
    for robot in range(n_robots):
        scenario = config.robot_scenario(robot)
        plant = PlantSide(make_plant(scenario, seed, robot), n)
        controller = ControllerSide(make_law(scenario), Grid(scenario.dt, n))
        queue.add_robot(robot, make_links(scenario.network, seed, robot, channels))
        scenarios.append(scenario)
        plants.append(plant)
        controllers.append(controller)
        recorders.append(TraceRecorder(n, controller, observers[robot] if observers else None, fill=float("nan")))
    network = FleetNetwork(queue, plants, controllers)
    bodies = [stopping_at_divergence(robot, plants[robot], plant_process(plants[robot], network.sender(robot),
                                                                         recorders[robot].record), network.diverged)
              for robot in range(n_robots)]
    integrator = BatchIntegrator([plant.plant for plant in plants])
    rows = [recorder.record for recorder in recorders]

    def finish_all() -> None:
        finish_together(plants, rows, integrator, network.diverged)

    before_resume = finish_all if integrator.batches else None  # else each body finishes its own

    after_step = None
    if progress is not None:
        def after_step(t_next: float) -> None:
            progress(t_next - config.dt, sum(plant.measurements_sent for plant in plants))

    with np.errstate(over="ignore", invalid="ignore"):  # a diverging robot's numbers, before it stops
        drive_together(bodies, network, lambda robot: robot in network.diverged, after_step, before_resume)
        # The network runs on to the end when robots stopped early (what they sent still counts).
        network.wait_until(sample_time(n, config.dt))
    runs = []
    for robot in range(n_robots):
        with np.errstate(over="ignore", invalid="ignore"):
            trace = recorders[robot].finish(scenarios[robot])
        receivers = {"controller": dict(controllers[robot].receiver), "plant": dict(plants[robot].receiver)}
        runs.append(Run(trace, queue.robot_report(robot), receivers, {}))
    return FleetRun(runs, queue.channel_report(config.duration), scenarios, dict(sorted(network.diverged.items())))
