"""A fleet over Zenoh: worker processes hosting K robots' plants or controllers, one relay for all.

Layout. The fleet's N robots are split into groups of K (:func:`robot_groups`, robot order);
each group's plants run in one plant worker (``plant-w<i>``) and its controllers in one
controller worker (``controller-w<i>``). Each robot keeps its own keys
(``ncs/<run>/data/r<j>/…``), so the monitor and the relay count per robot; a worker's
lockstep Advance and Grant travel on its first robot's control keys. Inside a worker every
robot is the single robot's shell (:class:`~runtime.plant.PlantProcess`,
:class:`~runtime.controller.ControllerProcess`), driven together.

Lockstep. The relay (:class:`FleetRelay`) holds one :class:`~network.eventqueue.EventQueue`
over every robot's links, as :func:`loop.fleet.simulate_fleet` does, and advances simulated
time conservatively over the whole fleet, one sample at a time: after sampling t_k every
plant worker puts its robots' measurements (each on its robot's key), then its Advance to
t_{k+1} with the number it has sent in all. Once the relay holds every worker's Advance and
the measurements they count, it offers the measurements of t_k in robot order (the order
the in-process fleet offers them), delivers everything due before t_{k+1} in time order,
waiting after each measurement for its controller's Command or Ack, and grants the window
to every worker (``cmds_delivered``: the commands delivered to that worker's robots so far).
The queue thus sees the same offers in the same order as the in-process fleet, so a lockstep
fleet run reproduces it bit for bit (``tests/test_fleet_distributed.py``).

A robot whose loop diverges stops there, as in process: its plant worker puts ``Stopped``
before its Advance, and the relay forwards nothing more to that robot's controller; a worker
whose robots have all stopped keeps stepping, for what is still in flight to them.

Strangers are refused as by the single relay (:class:`~runtime.relay.WireGate` per robot,
rejections counted by cause); with authentication on, a frame out of place is a bug that
fails the run. A worker or the relay waiting on a silent peer for ``LOCKSTEP_SILENCE_S``
fails the run naming it. Reports go to files (``<name>_report.json``): a fleet's do not fit
a status frame.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ncs.config.build import make_links
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError, ProcessFailure, WireError
from ncs.core.grid import sample_time
from ncs.core.stats import summary_stats
from ncs.loop.clock import WallClock
from ncs.loop.fleet import drive_together, finish_together, stopping_at_divergence
from ncs.loop.metrics import compute_metrics
from ncs.loop.tracefile import (
    PLANT_COLUMNS,
    IncrementalCsv,
    join_traces,
    write_json_atomic,
)
from ncs.network.eventqueue import EventQueue
from ncs.network.keys import RunKeys, role_of, worker_name
from ncs.network.links import make_channels
from ncs.network.wire import Ack, Advance, Grant, Stopped, decode, encode
from ncs.plant.batch import BatchIntegrator
from ncs.runtime.controller import ControllerProcess
from ncs.runtime.plant import LOCKSTEP_SILENCE_S as PLANT_SILENCE_S
from ncs.runtime.plant import FaultPolicy, PlantProcess
from ncs.runtime.process import ProcessRuntime, drain
from ncs.runtime.relay import FIRST_STEP_S, LOCKSTEP_SILENCE_S, Offered, RelayProcess, Scheduler, WireGate, rx_frame
from ncs.runtime.session import ZenohOptions


def robot_groups(n_robots: int, per_process: int) -> list[tuple[int, ...]]:
    """The robots of each worker: consecutive groups of ``per_process``, in robot order."""
    if n_robots < 1 or per_process < 1:
        raise ConfigError(f"--robots-per-process: expected robots ≥ 1 and K ≥ 1, got {n_robots} and {per_process}")
    if per_process > n_robots:
        # Harmless (one worker would host them all), but a K above N is most likely a slip.
        raise ConfigError(f"--robots-per-process: expected at most {n_robots} (the fleet's robots), got {per_process}")
    return [tuple(range(start, min(start + per_process, n_robots))) for start in range(0, n_robots, per_process)]


def default_per_process(n_robots: int, cores: int | None = None) -> int:
    """K such that each side has about one worker per core (2 cores: 2 plant and 2 controller workers)."""
    cores = cores or len(os.sched_getaffinity(0))
    return max(1, math.ceil(n_robots / max(1, cores)))


def robot_dir(out_dir: Path, robot: int) -> Path:
    """Where robot ``robot``'s files go in a fleet run directory (``robots/r<i>``)."""
    return out_dir / "robots" / f"r{robot}"


def report_file(out_dir: Path, name: str) -> Path:
    """Where process ``name`` of a fleet run writes its full report."""
    return out_dir / f"{name}_report.json"


def fleet_files(name: str, robots: Sequence[int] = ()) -> tuple[str, ...]:
    """What fleet process ``name``, hosting ``robots``, writes for the summary: paths under the run directory
    (its full report, and its robots' traces if it is a worker); what its ``--serve-files`` serves."""
    trace = {"plant": "plant_trace.csv", "controller": "controller_log.csv"}.get(role_of(name) or "")
    traces = [(robot_dir(Path(), r) / trace).as_posix() for r in robots] if trace else []
    return (report_file(Path(), name).as_posix(), *traces)


def check_worker(group: Sequence[int], worker: int, n_robots: int) -> None:
    """Refuse a ``--worker`` that hosts another group for every K: the relay would wait for it in vain.

    Worker i of ``--robots-per-process K`` hosts :func:`robot_groups` (N, K)[i]."""
    start, size = group[0], len(group)
    consecutive = tuple(group) == tuple(range(start, start + size))
    # Worker start // K, for each K that starts a group at ``start`` and ends it where this one ends (K = size,
    # or a larger K whose last group is cut short by the fleet's end).
    workers = sorted({start // k for k in range(size, n_robots + 1)
                      if consecutive and start % k == 0 and (k == size or start + size == n_robots)})
    if worker not in workers:
        expected = (f"worker {' or '.join(map(str, workers))} for robots {list(group)}" if workers else
                    f"robots {list(group)} of one worker: consecutive, starting at a multiple of their number")
        raise ConfigError(f"--worker: expected {expected} (worker i of --robots-per-process K hosts robots i·K … "
                          f"i·K + K − 1), got {worker}")


def robot_group(robots: Sequence[int], config: ScenarioConfig) -> tuple[int, ...]:
    """``robots`` as a worker's group: distinct robots of the fleet, in order (else a ConfigError naming --robots)."""
    group = tuple(robots)
    if not group or any(not 0 <= r < config.fleet.robots for r in group) or list(group) != sorted(set(group)):
        raise ConfigError(f"--robots: expected distinct robots of the fleet (0 … {config.fleet.robots - 1}) in "
                          f"order, got {list(group)}")
    return group


class FleetPlantWorker:
    """The plants of one group of robots, in lockstep with the fleet's relay."""

    def __init__(self, config: ScenarioConfig, seed: int, robots: Sequence[int], run: ProcessRuntime,
                 out_dir: Path, worker: int = 0, faults: FaultPolicy | None = None) -> None:
        self.robots = robot_group(robots, config)
        self.worker = worker
        self.extra: dict[str, dict] = {}
        self._t0_ns = 0
        self.run = run
        self.out_dir = out_dir
        self.shells = [PlantProcess(config.robot_scenario(r), seed, r, run, robot_dir(out_dir, r), faults)
                       for r in self.robots]
        self.dt, self.n_samples = config.dt, config.n_samples
        #: Robots whose loop diverged here: the simulated time and the error's text.
        self.diverged: dict[int, tuple[float, str]] = {}
        #: Lockstep: each robot's plant body, ended at a divergence (set once the run starts).
        self._bodies: dict[int, Iterator[float]] = {}
        #: Lockstep: the robots' intervals integrated together where enough share a form (else None).
        self._integrator: BatchIntegrator | None = None
        self._sides = [shell.side for shell in self.shells]
        self._rows = [shell._record for shell in self.shells]
        for shell in self.shells[1:]:
            shell._last_progress = math.inf  # one robot's progress says the worker's
        self.head = run.keys.robot(self.robots[0])
        self.by_key = {shell.keys.downlink_rx: shell for shell in self.shells}
        self.strict = run.edge.secure
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.failure: BaseException | None = None
        self.cmds_seen = 0
        self.advances = 0
        self._grant: Grant | None = None
        self._awaiting: float | None = None
        self._waiting_since = time.monotonic()

    def _resume(self) -> None:
        """Resume every robot's body once (finish the interval, sample, send), then ask for the next window.

        A robot whose loop diverges stops there, as in the in-process fleet: the relay is told
        (``Stopped``, before the Advance) so that nothing more reaches its controller. The
        worker keeps stepping to the end of the grid even when all its robots have stopped,
        so that the relay serves what is still in flight to them at the same instants.
        """
        t_next = None
        stopped = []
        if self._integrator is not None:
            stopped = self._finish_together()
        for shell in self.shells:
            robot = shell.robot_id
            if robot in self.diverged:
                continue
            t = next(self._bodies[robot], None)
            if robot in self.diverged:  # it diverged just now
                stopped.append(robot)
                continue
            if t is None:
                continue
            if t_next is not None and t != t_next:
                raise ProcessFailure(f"plant: expected one sampling grid, got t = {t!r} and {t_next!r}")
            t_next = t
        if t_next is None and self.diverged and self.advances < self.n_samples:
            t_next = sample_time(self.advances + 1, self.dt)  # every robot here has stopped; the fleet goes on
        for robot in stopped:
            self._adv_pub.put(encode(Stopped(robot, self.diverged[robot][0])))
        if t_next is None:
            self._write_held_rows()
            self.done.set()
            return
        sent = sum(shell.side.measurements_sent for shell in self.shells)
        self._adv_pub.put(encode(Advance(self.head.robot, self.advances, t_next, sent)))
        self.advances += 1
        self._awaiting = t_next
        self._waiting_since = time.monotonic()
        # The rows of this step are written while the relay and the controllers serve it.
        self._write_held_rows()

    def _write_held_rows(self) -> None:
        for shell in self.shells:
            shell.write_held_rows()

    def _finish_together(self) -> list[int]:
        """Finish every running robot's interval as its body would, integrating them together (the
        in-process fleet's :func:`~loop.fleet.finish_together`, the same floats); the robots that
        diverged while their commands applied, stopped here."""
        shells, diverged = self.shells, self.diverged
        stopped = {i: diverged[shell.robot_id] for i, shell in enumerate(shells) if shell.robot_id in diverged}
        before = set(stopped)
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging robot's numbers, before it stops
            finish_together(self._sides, self._rows, self._integrator, stopped)
        now = [i for i in stopped if i not in before]
        for i in now:
            diverged[shells[i].robot_id] = stopped[i]
        return [shells[i].robot_id for i in now]

    def on_message(self, key: str, payload: bytes) -> None:
        with self.lock:
            if self.failure is not None or self.done.is_set():
                return
            try:
                self._handle(key, payload)
            except BaseException as exc:  # handed to the main thread, which fails the run
                self.failure = exc
                self.done.set()

    def _handle(self, key: str, payload: bytes) -> None:
        shell = self.by_key.get(key)
        if shell is not None:
            self.cmds_seen += 1
            shell._on_command(payload, time.time_ns())
        elif key == self.head.grant:
            try:
                grant = decode(payload, Grant)
            except WireError as exc:
                self.run.rejections.count(key, exc.cause)
                return
            out_of_place = self._awaiting is None or self._grant is not None or grant.t_until != self._awaiting \
                or grant.robot != self.head.robot or grant.cmds_delivered < 0
            if out_of_place and not self.strict:
                # Unauthenticated, it may be anyone's: refuse it rather than end the run.
                self.run.rejections.count(key, "protocol")
                return
            if self.strict and (out_of_place or grant.cmds_delivered < self.cmds_seen):
                # Authenticated, more frames here than the relay delivered is a disagreement. Without
                # authentication anyone may have put them (a single plant's grant goes through too).
                raise ProcessFailure(f"plant: expected a grant for t < {self._awaiting!r} after "
                                     f"{self.cmds_seen} commands, got one for t < {grant.t_until!r} after "
                                     f"{grant.cmds_delivered} (do the workers and the relay share the config?)")
            self._grant = grant
        grant = self._grant
        if grant is not None and self.cmds_seen >= grant.cmds_delivered:
            self._grant = None
            self._awaiting = None
            self._resume()

    def _watch(self, traces: Sequence[IncrementalCsv]) -> None:
        run = self.run
        while not self.done.wait(0.02):
            drain(run, "plant")
            with self.lock:
                if self.done.is_set():
                    break
                for trace in traces:
                    trace.flush_if_due()
                if self._awaiting is not None and time.monotonic() - self._waiting_since > PLANT_SILENCE_S:
                    raise ProcessFailure(f"plant: the relay is silent: expected a grant for t < {self._awaiting} "
                                         f"within {PLANT_SILENCE_S:g} s")

    # -- realtime ----------------------------------------------------------------------
    def _timed(self, body: Iterator[float], lateness_ms: list[float]) -> Iterator[float]:
        """``body``, noting how late each of its samples left after its deadline t0 + t_k (ms)."""
        deadline = 0.0
        for t_next in body:
            lateness_ms.append((time.time_ns() - self._t0_ns) / 1e6 - deadline * 1e3)
            deadline = t_next
            yield t_next

    def _drain_realtime(self, timeout: float) -> None:
        for shell in self.shells:
            shell._take_arrivals()  # first: a command that came in time is no fault, however late it is read
            if shell.robot_id not in self.diverged:  # a stopped robot's loop is watched no more
                shell._check_loop()
        drain(self.run, "plant", timeout)
        for shell in self.shells:
            shell._take_arrivals()

    def _on_peer(self, name: str, alive: bool) -> None:
        """The relay's or this group's controller worker's liveliness, as each robot's shell sees its peers'."""
        if name in ("relay", worker_name("controller", self.worker)):
            for shell in self.shells:
                shell._on_peer(role_of(name), alive)

    def run_realtime(self, t0_ns: int) -> None:
        self._t0_ns = t0_ns
        lateness = [[] for _ in self.shells]
        bodies = []
        for shell, late in zip(self.shells, lateness, strict=True):
            shell._t0_ns = t0_ns
            bodies.append(stopping_at_divergence(shell.robot_id, shell.side, self._timed(shell._body, late),
                                                 self.diverged))
        side = self.shells[0].side
        clock = WallClock(t0_ns, self._drain_realtime, t_last=side.plant.sample_time(side.n_samples - 1))
        clock.wait_until(0.0)
        drive_together(bodies, clock)
        if self.diverged:  # robots here stopped early: take in what is still sent to them until the end
            clock.wait_until(clock.t_last)
        self.extra = {str(shell.robot_id): {"tick_lateness_ms": summary_stats(late)}
                      for shell, late in zip(self.shells, lateness, strict=True)}

    def execute(self, clock: str) -> dict:
        run = self.run
        lockstep = clock == "lockstep"
        for shell in self.shells:
            shell._meas_pub = run.declare_publisher(shell.keys.uplink_tx)
            shell.out_dir.mkdir(parents=True, exist_ok=True)
            if lockstep:
                run.subscribe(shell.keys.downlink_rx, self.on_message)
            else:
                run.subscribe_stamped(shell.keys.downlink_rx, shell._arrivals)
                run.subscribe(shell.keys.uplink_rx, shell._on_forwarded)
        self._adv_pub = run.declare_publisher(self.head.advance)
        if lockstep:
            run.subscribe(self.head.grant, self.on_message)
        else:
            run.watch_peers(self._on_peer)
        run.announce()
        t0_ns = run.wait_for_start()
        started = time.perf_counter()
        with contextlib.ExitStack() as stack:
            traces = [stack.enter_context(IncrementalCsv(shell.out_dir / "plant_trace.csv", PLANT_COLUMNS))
                      for shell in self.shells]
            if not lockstep:
                for shell, trace in zip(self.shells, traces, strict=True):
                    shell._start_body(trace)
                self.run_realtime(t0_ns)
                return self._report(clock, started)
            with self.lock:
                for shell, trace in zip(self.shells, traces, strict=True):
                    shell._start_body(trace)
                    shell._held_rows = []
                integrator = BatchIntegrator([shell.side.plant for shell in self.shells])
                self._integrator = integrator if integrator.batches else None
                self._bodies = {shell.robot_id: stopping_at_divergence(shell.robot_id, shell.side, shell._body,
                                                                       self.diverged) for shell in self.shells}
                try:
                    self._resume()
                except BaseException as exc:
                    self.failure = exc
                    self.done.set()
            try:
                self._watch(traces)
            finally:
                with self.lock:  # no callback resumes the loop once the traces close
                    self.done.set()
                    self._write_held_rows()
        if isinstance(self.failure, ProcessFailure):
            raise self.failure
        if self.failure is not None:
            raise ProcessFailure(f"plant: {self.failure}") from self.failure
        return self._report(clock, started)

    def _report(self, clock: str, started: float) -> dict:
        def diverged(robot: int) -> dict[str, Any]:
            t, error = self.diverged.get(robot, (None, None))
            return {"diverged_at_s": t, "divergence": error}

        return {"clock": clock, "wall_s": time.perf_counter() - started, "advances": self.advances,
                "batched_integration": self._integrator is not None,
                "robots": {str(shell.robot_id): {**shell.report(), **self.extra.get(str(shell.robot_id), {}),
                                                 **diverged(shell.robot_id)}
                           for shell in self.shells}}


class FleetControllerWorker:
    """The controllers of one group of robots: each answers its own robot's measurements."""

    def __init__(self, config: ScenarioConfig, robots: Sequence[int], run: ProcessRuntime, clock: str,
                 out_dir: Path) -> None:
        self.robots = robot_group(robots, config)
        self.run = run
        self.out_dir = out_dir
        self.shells = [ControllerProcess(config.robot_scenario(r), run, clock, r) for r in self.robots]

    def execute(self) -> dict:
        run = self.run
        try:
            for shell in self.shells:
                folder = robot_dir(self.out_dir, shell.robot)
                folder.mkdir(parents=True, exist_ok=True)
                shell.open(folder / "controller_log.csv")
            run.announce()
            run.wait_for_start()
            while not run.stopped:
                run.next_message(0.05)
                for shell in self.shells:
                    shell.tend()
        finally:
            for shell in self.shells:
                shell.close()
        reports = {}
        for shell in self.shells:
            with shell.lock:
                reports[str(shell.robot)] = {**shell.report(), **self._merged(shell)}
        return {"robots": reports}

    def _merged(self, shell: ControllerProcess) -> dict[str, Any]:
        """Write the robot's ``trace.csv`` (its plant's trace joined with this side's updates), return its figures.

        The plants have finished when the stop comes, so their traces are complete; the workers do
        this in parallel, the orchestrator only collects. ``{}`` when the plant's trace is not here
        (a plant worker on another host): the orchestrator then joins the two itself.
        """
        folder = robot_dir(self.out_dir, shell.robot)
        if not (folder / "plant_trace.csv").is_file():
            return {}
        side = shell.side
        ks, w_norms, rhos = (np.array(c, dtype=float) for c in zip(*side.updates, strict=True)) \
            if side.updates else (np.array([]),) * 3
        n = shell.scenario.n_samples
        trace = join_traces(folder / "plant_trace.csv", {"k": ks, "w_norm": w_norms, "rho": rhos}, shell.scenario,
                            folder / "trace.csv", n)
        stopped = bool(np.isnan(trace.t[-1]))  # padded: its loop diverged (the plants are done)
        n_updates = int(np.count_nonzero(trace.transmit))
        if stopped:  # no metric of a diverged loop (the summary says when it stopped)
            return {"trace_figures": {"n_updates": n_updates}}
        metrics = compute_metrics(trace, shell.scenario)
        return {"trace_figures": {"n_updates": n_updates, "iae_ss": metrics.iae_ss,
                                  "iac_ss": metrics.iac_ss, "in_ultimate_set": metrics.in_ultimate_set,
                                  "ultimate_set_violation": metrics.ultimate_set_violation}}


class FleetRelay:
    """The network of a whole fleet: every robot's links in one event queue, stepped over all robots."""

    def __init__(self, run: ProcessRuntime, config: ScenarioConfig, seed: int,
                 groups: Sequence[Sequence[int]]) -> None:
        self.run = run
        self.config = config
        self.dt = config.dt
        self.n_samples = config.n_samples
        n_robots = config.fleet.robots
        if sorted(r for group in groups for r in group) != list(range(n_robots)):
            raise ConfigError(f"groups: expected every robot of the fleet once, got {[list(g) for g in groups]}")
        self.groups = [tuple(group) for group in groups]
        channels = make_channels(config.network, seed)
        self.queue = EventQueue()
        self.models: dict[str, dict[str, str]] = {}
        for robot in range(n_robots):
            links = make_links(config.robot_scenario(robot).network, seed, robot, channels)
            self.queue.add_robot(robot, links)
            self.models[f"r{robot}"] = {d: link.describe() for d, link in links.items()}
        self.gates = [WireGate(r, self.dt, self.n_samples, lockstep=True) for r in range(n_robots)]
        self.worker_of = {r: w for w, group in enumerate(self.groups) for r in group}
        keys = [run.keys.robot(r) for r in range(n_robots)]
        self.keys = keys
        self.routes: dict[str, tuple[str, int]] = {}
        for r, k in enumerate(keys):
            self.routes[k.uplink_tx] = ("uplink", r)
            self.routes[k.downlink_tx] = ("downlink", r)
            self.routes[k.ack] = ("ack", r)
        for w, group in enumerate(self.groups):
            self.routes[keys[group[0]].advance] = ("advance", w)
        self.rejections = run.rejections
        self.strict = run.edge.secure
        self.lock = threading.Lock()
        self.failure: BaseException | None = None
        #: The step being gathered or served: sample k, and t_{k+1} once its window is open.
        self.k = 0
        self.window: float | None = None
        self.held: dict[int, Offered] = {}
        #: Robots whose loop diverged, and when (s, simulated), as their plant workers said.
        self.stopped: dict[int, float] = {}
        self.received = [0] * len(self.groups)
        self.steps: list[Advance | None] = [None] * len(self.groups)
        self.cmds_delivered = [0] * len(self.groups)
        #: The robots whose controllers owe an answer, in delivery order, and the answers in so far
        #: (a Command to offer, or None for an Ack); all were delivered at ``batch_t``.
        self.awaiting: list[int] = []
        self.answers: dict[int, Offered | None] = {}
        self.batch_t = 0.0
        self.blocked_since: float | None = None
        self.blocked_on = ""
        #: Realtime: one single relay's shell per robot (None in lockstep).
        self.realtime: list[RelayProcess] | None = None

    # -- receiving (Zenoh's threads) ------------------------------------------------------
    def on_message(self, key: str, payload: bytes) -> None:
        with self.lock:
            if self.failure is not None:
                return
            try:
                self.dispatch(key, payload)
            except BaseException as exc:  # handed to the main thread, which fails the run
                self.failure = exc

    def dispatch(self, key: str, payload: bytes) -> None:
        route = self.routes.get(key)
        if route is None:
            return
        kind, index = route
        try:
            if kind == "uplink":
                self._measurement(index, payload)
            elif kind == "downlink":
                gate = self.gates[index]
                message = gate.admit("downlink", payload)
                self.answers[index] = Offered(message, payload)
                gate.answering = None
            elif kind == "ack":
                gate = self.gates[index]
                gate.check_answer(decode(payload, Ack))
                self.answers[index] = None
                gate.answering = None
            else:
                message = decode(payload, (Advance, Stopped))
                if type(message) is Stopped:
                    self._stopped(index, message)
                else:
                    self._step(index, message)
        except WireError as exc:
            self.rejections.count(key, exc.cause)
            if kind in ("uplink", "downlink"):
                self.queue.robots[index][kind].counters.rejected += 1
            if self.strict and exc.cause in ("range", "protocol"):
                raise ProcessFailure(f"relay: {exc}") from exc
            return
        self._serve()

    def _measurement(self, robot: int, payload: bytes) -> None:
        gate = self.gates[robot]
        if robot in self.stopped:  # a stopped plant sends nothing more: a forged Stop, or a forged frame
            raise WireError(f"expected no measurement of robot {robot}, which stopped at "
                            f"t = {self.stopped[robot]!r}", "protocol")
        if self.window is not None or robot in self.held:
            raise WireError(f"expected no measurement of robot {robot} while sample {self.k} is served", "protocol")
        message = gate.admit("uplink", payload)
        if message.k != self.k:
            raise WireError(f"expected a measurement of sample {self.k}, got k = {message.k}", "protocol")
        self.held[robot] = Offered(message, payload)
        self.received[self.worker_of[robot]] += 1

    def _step(self, worker: int, advance: Advance) -> None:
        head = self.groups[worker][0]
        if advance.robot != head or advance.k != self.k or self.steps[worker] is not None or \
                advance.t_until != sample_time(self.k + 1, self.dt) or advance.meas_sent < 0:
            raise WireError(f"expected worker {worker}'s advance to t = {sample_time(self.k + 1, self.dt)!r} "
                            f"(robot {head}), got one of robot {advance.robot} to t = {advance.t_until!r}",
                            "protocol")
        self.steps[worker] = advance

    def _stopped(self, worker: int, stopped: Stopped) -> None:
        """A robot of ``worker`` whose loop diverged: nothing more goes to its controller."""
        # Its body stopped while finishing the interval before t_k or sampling t_k (k = self.k).
        earliest, latest = sample_time(max(self.k - 1, 0), self.dt), sample_time(self.k, self.dt)
        if stopped.robot not in self.groups[worker] or stopped.robot in self.stopped or \
                self.steps[worker] is not None or not earliest <= stopped.t_sim <= latest:
            raise WireError(f"expected a robot of worker {worker} still running, stopped in "
                            f"[{earliest!r}, {latest!r}] before its step {self.k}, got robot {stopped.robot} "
                            f"at t = {stopped.t_sim!r}", "protocol")
        self.stopped[stopped.robot] = stopped.t_sim

    # -- lockstep -------------------------------------------------------------------------
    def _serve(self) -> None:
        """Serve the fleet's steps as far as the messages received so far allow."""
        queue = self.queue
        while self.k < self.n_samples:
            if self.awaiting:
                if self._extend_batch():
                    continue
                if len(self.answers) < len(self.awaiting):
                    owing = next(r for r in self.awaiting if r not in self.answers)
                    return self._block(f"robot {owing}'s controller's answer")
                self._offer_answers()
            if self.window is None:
                for worker, step in enumerate(self.steps):
                    if step is None:
                        return self._block(f"plant worker {worker}'s step {self.k}")
                    if self.received[worker] < step.meas_sent:
                        return self._block(f"plant worker {worker}'s measurement {step.meas_sent - 1}")
                # Offered in robot order, as the in-process fleet's bodies offer them.
                for robot in sorted(self.held):
                    offered = self.held[robot]
                    queue.offer("uplink", offered.message.t_sim, offered, len(offered.frame), robot)
                self.held.clear()
                self.window = sample_time(self.k + 1, self.dt)
            delivery = queue.next_delivery(self.window)
            self.blocked_since = None
            if delivery is None:
                horizon = queue.horizon
                for worker, group in enumerate(self.groups):
                    self._grant_pubs[worker].put(encode(Grant(group[0], self.window, horizon,
                                                              self.cmds_delivered[worker])))
                self.steps = [None] * len(self.groups)
                self.window = None
                self.k += 1
                continue
            self._forward(delivery)
        self.blocked_since = None

    def _forward(self, delivery: Any) -> None:
        robot = delivery.robot
        frame = rx_frame(delivery.message, delivery.t_deliver, delivery.fate)
        if delivery.direction == "uplink":
            if robot in self.stopped:
                return  # delivered (and counted) on the link; its controller is done, as in process
            self._up_pubs[robot].put(frame)
            self.awaiting.append(robot)
            self.batch_t = delivery.t_deliver
            self.gates[robot].answering = (delivery.message.seq, delivery.t_deliver, bool(delivery.fate.corrupt_bits))
        else:
            self._down_pubs[robot].put(frame)
            self.cmds_delivered[self.worker_of[robot]] += 1

    def _extend_batch(self) -> bool:
        """Forward the next delivery too, while answers are owed, if that changes nothing the queue does.

        An answer is offered at its measurement's delivery instant T, after every event already
        queued at T: so deliveries at T queued before it may go out first (they push nothing),
        as long as no robot is asked twice. Any other event waits for the answers, which are
        then offered in delivery order: the queue sees what it sees when each answer is awaited
        in turn (on an ideal network every measurement of a sample goes out at once).
        """
        top = self.queue.peek_delivery()
        if top is None or top[0] != self.batch_t or top[0] >= self.window or \
                (top[2] == "uplink" and top[1] in self.awaiting):
            return False
        self._forward(self.queue.next_delivery(self.window))
        return True

    def _offer_answers(self) -> None:
        for robot in self.awaiting:
            answer = self.answers[robot]
            if answer is not None:
                self.queue.offer("downlink", answer.message.t_sim, answer, len(answer.frame), robot)
        self.awaiting = []
        self.answers = {}

    def _block(self, what: str) -> None:
        if self.blocked_since is None:
            self.blocked_since = time.monotonic()
        self.blocked_on = what

    def _check_silence(self) -> None:
        # The first step comes once every worker has the start and has taken its first samples.
        bound = FIRST_STEP_S if self.k == 0 and not self.awaiting else LOCKSTEP_SILENCE_S
        if self.blocked_since is not None and time.monotonic() - self.blocked_since > bound:
            silent = "controller" if self.awaiting else "plant"
            raise ProcessFailure(f"relay: the {silent} is silent: expected {self.blocked_on} within "
                                 f"{bound:g} s, got nothing")

    def report(self) -> dict[str, Any]:
        if self.realtime is not None:
            links = {str(relay.robot): {"links": relay.network.report()} for relay in self.realtime}
            stopped = {}  # in realtime no one tells the relay: the plant workers' reports say
        else:
            links = {str(r): {"links": self.queue.robot_report(r)} for r in self.queue.robots}
            stopped = {"stopped": {str(r): t for r, t in sorted(self.stopped.items())}}
        return {"robots": links, "channels": self.queue.channel_report(self.config.duration), "models": self.models,
                **stopped}

    def execute_realtime(self) -> dict:
        """Realtime: each robot's links forward as the single relay's do, under one lock (shared channels)."""
        run = self.run
        if self.queue.media:
            raise ConfigError("network.channels: expected no contention channel (csma, aloha) in a realtime fleet, "
                              f"got {', '.join(medium.name for medium in self.queue.media)}")
        scheduler = Scheduler(self.lock)
        self.realtime = []
        for robot, ports in self.queue.robots.items():
            relay = RelayProcess(run, {d: port.link for d, port in ports.items()}, "realtime", self.dt, robot,
                                 self.n_samples)
            relay.lock, relay.scheduler = self.lock, scheduler
            relay._up_pub = run.declare_publisher(relay.keys.uplink_rx)
            relay._down_pub = run.declare_publisher(relay.keys.downlink_rx)
            for key in (relay.keys.uplink_tx, relay.keys.downlink_tx):
                run.subscribe(key, relay.on_message)
            self.realtime.append(relay)
        run.announce()
        scheduler.start()
        t0_ns = run.wait_for_start()
        with self.lock:
            for relay in self.realtime:
                relay.t0_ns = t0_ns
        while not run.stopped:
            run.next_message(0.1)
            with self.lock:
                for relay in self.realtime:
                    if relay.failure is not None:
                        raise ProcessFailure(f"relay: {relay.failure}") from relay.failure
        scheduler.close()
        scheduler.join(timeout=2.0)
        with self.lock:
            for relay in self.realtime:
                relay.closed = True  # what comes after the report is not forwarded (RelayProcess.closed)
            return self.report()

    def execute(self) -> dict:
        run = self.run
        self._up_pubs = [run.declare_publisher(k.uplink_rx) for k in self.keys]
        self._down_pubs = [run.declare_publisher(k.downlink_rx) for k in self.keys]
        self._grant_pubs = [run.declare_publisher(self.keys[group[0]].grant) for group in self.groups]
        for key in self.routes:
            run.subscribe(key, self.on_message)
        run.announce()
        run.wait_for_start()
        with self.lock:
            self.blocked_since = time.monotonic()
            self.blocked_on = "the first step of every plant worker"
        while not run.stopped:
            run.next_message(0.1)
            with self.lock:
                if isinstance(self.failure, ProcessFailure):
                    raise self.failure
                if self.failure is not None:
                    raise ProcessFailure(f"relay: {self.failure}") from self.failure
                if self.k < self.n_samples:
                    self._check_silence()
        with self.lock:
            return self.report()


# -- entry points ----------------------------------------------------------------------------
def _serve_to_file(run: ProcessRuntime, out_dir: Path, work: Any) -> dict:
    """Serve ``work``, its full report written to ``<name>_report.json`` before "done" (which says where)."""
    save, brief = to_report_file(out_dir, run.name)
    return run.serve(work, save, brief)


def to_report_file(out_dir: Path, name: str) -> tuple[Callable[[dict], None], Callable[[dict], dict]]:
    """``save`` and ``brief`` for :meth:`ProcessRuntime.serve`: the full report goes to
    :func:`report_file`, and "done" carries where it is and the rejections (a fleet's outgrow a status frame)."""
    path = report_file(out_dir, name)
    return (lambda report: write_json_atomic(path, report),
            lambda report: {"report_file": path.name, "rejected": report["rejected"]})


def worker_peers(n_workers: int) -> tuple[str, ...]:
    """Who the relay waits for before it says ready: every worker and the monitor."""
    return (*(worker_name(role, w) for role in ("plant", "controller") for w in range(n_workers)), "monitor")


def run_plant_worker(config: ScenarioConfig, seed: int, run_id: str, options: ZenohOptions, out_dir: Path,
                     clock: str, robots: Sequence[int], worker: int, faults: FaultPolicy | None = None) -> dict:
    """Entry point of ``ncs fleet-plant``: the plants of ``robots`` as plant worker ``worker``."""
    with ProcessRuntime("plant", RunKeys(run_id), options, peers=("relay", "monitor"),
                        name=worker_name("plant", worker)) as run:
        return _serve_to_file(run, out_dir, lambda: FleetPlantWorker(config, seed, robots, run, out_dir, worker,
                                                                     faults).execute(clock))


def run_controller_worker(config: ScenarioConfig, run_id: str, options: ZenohOptions, out_dir: Path,
                          clock: str, robots: Sequence[int], worker: int) -> dict:
    """Entry point of ``ncs fleet-controller``: the controllers of ``robots`` as controller worker ``worker``."""
    with ProcessRuntime("controller", RunKeys(run_id), options, peers=("relay", "monitor"),
                        name=worker_name("controller", worker)) as run:
        return _serve_to_file(run, out_dir, lambda: FleetControllerWorker(config, robots, run, clock, out_dir)
                              .execute())


def run_fleet_relay(config: ScenarioConfig, seed: int, run_id: str, options: ZenohOptions, out_dir: Path,
                    clock: str, per_process: int) -> dict:
    """Entry point of ``ncs fleet-relay``: the network of the whole fleet, its workers of ``per_process`` robots."""
    groups = robot_groups(config.fleet.robots, per_process)
    with ProcessRuntime("relay", RunKeys(run_id), options, peers=worker_peers(len(groups))) as run:
        relay = FleetRelay(run, config, seed, groups)
        return _serve_to_file(run, out_dir, relay.execute if clock == "lockstep" else relay.execute_realtime)
