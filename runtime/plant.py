"""The plant process: the robot and its sensor side as a thin shell over Zenoh.

Lockstep (simulated time). After sampling t_k the plant needs every command due in
[t_k, t_{k+1}) and waits for the relay's ``Grant`` when it could be owed one: when it has
just transmitted (the measurement itself stands for the Advance to t_{k+1}), or, with an
explicit ``Advance``, when the relay's last ``horizon`` (the earliest event it holds)
falls before t_{k+1}. Commands take effect at their own ``t_deliver``, between samples if
need be. ``counters.advances`` counts the explicit Advance messages only. The loop runs
in Zenoh's callbacks, resumed once a grant and the commands it counts are in, so no step
waits for a thread hop.

Realtime (wall clock). Samples fall on a 100 Hz (1/dt) grid of absolute deadlines from
the start instant, so lateness never accumulates. Commands are applied at the instant
they arrive, mapped to simulated time, and the tick jitter and measurement-to-command
latency are measured.
"""

from __future__ import annotations

import heapq
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ncs.config.build import make_plant
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ProcessFailure, WireError
from ncs.core.stats import summary_stats
from ncs.loop.tracefile import PLANT_COLUMNS, IncrementalCsv
from ncs.network.keys import RunKeys
from ncs.network.wire import Advance, Command, Grant, Measurement, decode, encode
from ncs.plant.robot import PlantState, SampleOutcome
from ncs.runtime.process import CONNECT_TIMEOUT_S, ProcessRuntime
from ncs.runtime.session import ZenohOptions

PEERS = ("relay", "controller", "monitor")
PROGRESS_EVERY_S = 0.25


@dataclass
class PlantCounters:
    """What the plant counts itself (the monitor counts independently)."""

    measurements_sent: int = 0
    bytes_sent: int = 0
    commands_received: int = 0
    commands_applied: int = 0
    commands_stale: int = 0
    commands_rejected: int = 0
    advances: int = 0


class PlantProcess:
    """Runs one robot's plant side for a whole scenario."""

    def __init__(self, config: ScenarioConfig, seed: int, robot: int, run: ProcessRuntime,
                 out_dir: Path) -> None:
        self.config = config
        self.robot_id = robot
        self.plant = make_plant(config, seed)
        self.run = run
        self.keys = run.keys.robot(robot)
        self.out_dir = out_dir
        self.counters = PlantCounters()
        self.latencies_ms: list[float] = []
        self.aoi_sim_ms: list[float] = []
        self.last_applied_meas = -1
        self.cmds_seen = 0
        self.pending: list[tuple[float, int, Command]] = []  # (t_deliver, seq, command)
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.failure: BaseException | None = None
        # The lockstep loop's position, shared by the callbacks that resume it.
        self._trace: IncrementalCsv | None = None
        self._state = self.plant.initial_state()
        self._k = 0
        self._horizon = 0.0
        self._step: tuple[float, SampleOutcome, tuple[float, float, float]] | None = None
        self._grant: Grant | None = None
        self._last_progress = time.monotonic()
        self._waiting_since = time.monotonic()

    # -- messages ----------------------------------------------------------------------
    def _on_command(self, payload: bytes, arrival_ns: int) -> Command | None:
        # Every frame counts towards the relay's grant, valid or not.
        self.cmds_seen += 1
        try:
            command = decode(payload, Command)
        except WireError:
            self.counters.commands_rejected += 1
            return None
        if command.robot != self.robot_id:
            self.counters.commands_rejected += 1
            return None
        self.counters.commands_received += 1
        self.latencies_ms.append((arrival_ns - command.meas_wall_ns) / 1e6)
        return command

    def _apply(self, state: PlantState, command: Command) -> PlantState:
        # Policy: a command answering an older measurement than one already applied is stale.
        if command.meas_seq <= self.last_applied_meas:
            self.counters.commands_stale += 1
            return state
        self.last_applied_meas = command.meas_seq
        self.counters.commands_applied += 1
        self.aoi_sim_ms.append((state.t - self.plant.sample_time(command.k)) * 1e3)
        return self.plant.apply(state, command.u)

    def _send(self, outcome: SampleOutcome, t_deliver: float) -> None:
        s = outcome.sample
        frame = encode(Measurement(self.robot_id, self.counters.measurements_sent, s.k, s.t, t_deliver,
                                   time.time_ns(), s.e, s.e_dot, s.rate_valid, s.v_r, s.omega_r,
                                   s.v_r_dot, s.u_applied))
        self._meas_pub.put(frame)
        self.counters.measurements_sent += 1
        self.counters.bytes_sent += len(frame)

    def _row(self, trace: IncrementalCsv, state: PlantState, outcome: SampleOutcome,
             q: tuple[float, float, float]) -> None:
        s, ref = outcome.sample, outcome.reference
        trace.write([s.k, s.t, *q, ref.x, ref.y, ref.theta, *s.e, *state.u, outcome.lam,
                     outcome.transmit, ref.v, ref.omega])

    def _progress(self, k: int, last: float) -> float:
        now = time.monotonic()
        if now - last >= PROGRESS_EVERY_S:
            self.run.status("running", report={"k": k, "n": self.config.n_samples,
                                               "sent": self.counters.measurements_sent,
                                               "received": self.cmds_seen})
            return now
        return last

    # -- lockstep ----------------------------------------------------------------------
    # The loop runs in Zenoh's callback: a step that needs a grant returns, and the grant's
    # arrival resumes it, which saves the hop to the main thread on every step.
    def run_lockstep(self, trace: IncrementalCsv) -> None:
        with self.lock:
            self._trace = trace
            self._last_progress = self._waiting_since = time.monotonic()
            self._guarded(self._loop)
        try:
            self._watch()
        finally:
            # Whatever ends the run, no callback may resume the loop once the trace and the
            # session close; one still running finishes first, since it holds the lock.
            with self.lock:
                self.done.set()
        if isinstance(self.failure, ProcessFailure):
            raise self.failure
        if self.failure is not None:
            raise ProcessFailure(f"plant: {self.failure}") from self.failure

    def _watch(self) -> None:
        """Wait for the loop to end, failing on stop, a dead parent or a relay that went quiet."""
        run = self.run
        while not self.done.wait(0.02):
            while run.next_message(0.0) is not None:
                pass
            if run.stopped:
                raise ProcessFailure("plant: stopped during the run")
            with self.lock:
                step, grant = self._step, self._grant
                if self.failure is None and step is not None and \
                        time.monotonic() - self._waiting_since > CONNECT_TIMEOUT_S:
                    owed = (f"got it, but only {self.cmds_seen} of its {grant.cmds_delivered} commands"
                            if grant is not None else "got none")
                    raise ProcessFailure(f"plant: expected a grant for t < {step[0]} from the relay within "
                                         f"{CONNECT_TIMEOUT_S:.0f} s, {owed}")

    def _guarded(self, work: Callable[[], None]) -> None:
        """Run ``work`` (holding the lock); a failure ends the loop and goes to the main thread."""
        try:
            work()
        except BaseException as exc:
            self.failure = exc
            self.done.set()

    def on_message(self, key: str, payload: bytes) -> None:
        """A command or a grant, on Zenoh's thread: the loop goes on once the grant is complete."""
        with self.lock:
            if self.failure is None and not self.done.is_set():
                self._guarded(lambda: self._handle(key, payload))

    def _handle(self, key: str, payload: bytes) -> None:
        if key == self.keys.downlink_rx:
            command = self._on_command(payload, time.time_ns())
            if command is not None:
                heapq.heappush(self.pending, (command.t_deliver, command.seq, command))
        elif key == self.keys.grant:
            self._on_grant(decode(payload, Grant))
        grant = self._grant
        if grant is not None and self.cmds_seen >= grant.cmds_delivered:
            self._grant = None
            self._horizon = grant.horizon
            self._finish_step()
            self._loop()

    def _on_grant(self, grant: Grant) -> None:
        if self._step is None or self._grant is not None:
            raise ProcessFailure(f"plant: expected no grant, got one for t < {grant.t_until!r}")
        if grant.t_until != self._step[0]:
            # One grant answers each Advance, so another window means the two disagree on the grid.
            raise ProcessFailure(f"plant: expected a grant for t < {self._step[0]!r}, got one for "
                                 f"t < {grant.t_until!r} (do plant and relay share the config?)")
        self._grant = grant

    def _loop(self) -> None:
        """Sample on until a step needs the relay's grant (then return) or the run ends."""
        plant, n = self.plant, self.config.n_samples
        while self._k < n:
            k = self._k
            q = self._state.q
            self._state, outcome = plant.sample(self._state)
            if outcome.transmit:
                self._send(outcome, outcome.sample.t)
            t_next = plant.sample_time(k + 1)
            self._step = (t_next, outcome, q)
            if outcome.transmit or self._horizon < t_next:
                if not outcome.transmit:
                    self._adv_pub.put(encode(Advance(self.robot_id, k, t_next, self.counters.measurements_sent)))
                    self.counters.advances += 1
                self._waiting_since = time.monotonic()
                return
            self._finish_step()
        self.done.set()

    def _finish_step(self) -> None:
        t_next, outcome, q = self._step
        self._step = None
        k = self._k
        self._state = self._apply_due(self._state, t_next, self._trace, outcome, q,
                                      last=k + 1 == self.config.n_samples)
        self._last_progress = self._progress(k, self._last_progress)
        self._k = k + 1

    def _apply_due(self, state: PlantState, t_next: float, trace: IncrementalCsv,
                   outcome: SampleOutcome, q: tuple[float, float, float], last: bool) -> PlantState:
        """Apply the commands due before ``t_next`` at their instants, log the row, advance.

        After the last sample nothing is integrated: only commands due at t_N apply.
        """
        plant = self.plant
        while self.pending and self.pending[0][0] < t_next:
            if last and self.pending[0][0] > state.t:
                break
            t_deliver, _, command = heapq.heappop(self.pending)
            if t_deliver > state.t:
                state = plant.advance(state, t_deliver)
            state = self._apply(state, command)
        self._row(trace, state, outcome, q)
        return state if last else plant.advance(state, t_next)

    # -- realtime ----------------------------------------------------------------------
    def run_realtime(self, trace: IncrementalCsv, t0_ns: int) -> dict:
        plant, n, dt = self.plant, self.config.n_samples, self.config.dt
        state = plant.initial_state()
        lateness_ms: list[float] = []
        last_progress = time.monotonic()
        for k in range(n):
            deadline_ns = t0_ns + round(k * dt * 1e9)
            # Sleep most of the way, then spin the last stretch for a tight deadline.
            while True:
                remaining = (deadline_ns - time.time_ns()) / 1e9
                if remaining <= 0:
                    break
                self._drain_realtime(min(remaining, 0.002) if remaining > 0.0015 else 0.0, t0_ns)
            lateness_ms.append((time.time_ns() - deadline_ns) / 1e6)
            t_k = plant.sample_time(k)
            state = self._apply_arrived(state, t_k)
            q = state.q
            state, outcome = plant.sample(state)
            if outcome.transmit:
                self._send(outcome, outcome.sample.t)
            self._row(trace, state, outcome, q)
            if k + 1 < n:
                # Commands that arrive during the interval are applied at their arrival time.
                self._drain_realtime(0.0, t0_ns)
            last_progress = self._progress(k, last_progress)
        return {"tick_lateness_ms": summary_stats(lateness_ms)}

    def _drain_realtime(self, timeout: float, t0_ns: int) -> None:
        item = self.run.next_message(timeout)
        while item is not None:
            key, payload = item
            if key == self.keys.downlink_rx:
                arrival = time.time_ns()
                command = self._on_command(payload, arrival)
                if command is not None:
                    t_arrival = (arrival - t0_ns) / 1e9
                    heapq.heappush(self.pending, (t_arrival, command.seq, command))
            if self.run.stopped:
                raise ProcessFailure("plant: stopped during the run")
            item = self.run.next_message(0.0)

    def _apply_arrived(self, state: PlantState, t_k: float) -> PlantState:
        """Integrate from the last sample to t_k, switching u at each arrival instant."""
        while self.pending:
            t_arrival, _, command = heapq.heappop(self.pending)
            t_apply = min(max(t_arrival, state.t), t_k)
            state = self.plant.advance(state, t_apply)
            state = self._apply(state, command)
        return self.plant.advance(state, t_k)

    # -- entry ---------------------------------------------------------------------------
    def execute(self, clock: str) -> dict:
        run = self.run
        self._meas_pub = run.declare_publisher(self.keys.uplink_tx)
        self._adv_pub = run.declare_publisher(self.keys.advance)
        handler = self.on_message if clock == "lockstep" else None
        run.subscribe(self.keys.downlink_rx, handler)
        run.subscribe(self.keys.grant, handler)
        run.announce()
        t0_ns = run.wait_for_start()
        started = time.perf_counter()
        extra: dict = {}
        with IncrementalCsv(self.out_dir / "plant_trace.csv", PLANT_COLUMNS) as trace:
            if clock == "lockstep":
                self.run_lockstep(trace)
            else:
                extra = self.run_realtime(trace, t0_ns)
        report = {"clock": clock, "wall_s": time.perf_counter() - started,
                  "counters": vars(self.counters), "latency_ms": summary_stats(self.latencies_ms),
                  "aoi_ms": {"sim": summary_stats(self.aoi_sim_ms)}, **extra}
        return report


def run_plant(config: ScenarioConfig, seed: int, run_id: str, options: ZenohOptions, out_dir: Path,
              clock: str, robot: int = 0) -> dict:
    """Entry point of ``ncs plant``."""
    with ProcessRuntime("plant", RunKeys(run_id), options, peers=PEERS) as run:
        process = PlantProcess(config, seed, robot, run, out_dir)
        try:
            report = process.execute(clock)
        except ProcessFailure as exc:
            run.status("failed", str(exc))
            raise
        run.status("done", report=report)
        return report
