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
the start instant, so lateness never accumulates. Commands are stamped on Zenoh's thread
as they arrive and read at the deadlines, waking no one; each is applied at the instant it
arrived, mapped to simulated time. The tick jitter and measurement-to-command latency are
measured.

Faults (realtime). The plant watches its loop (:class:`FaultPolicy`): a measurement with no
command back within ``deadline_s``, or the liveliness token of the relay or the controller
vanishing, is a fault, named after the silent peer (the relay if it has not forwarded the
measurement, which the plant sees on ``uplink/rx``, else the controller). With ``on_fault``
``fail`` the run ends there; with ``continue`` the plant applies its failsafe (``hold`` the
input, ``zero`` it, or ``stop``: zero it and obey no command again), marks the samples in the
trace's ``fault`` column, and recovers at the next command. Every fault is in the report.
Lockstep cannot go on without its peers: a relay silent for ``LOCKSTEP_SILENCE_S`` fails the
run, naming it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ncs.config.build import make_plant
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError, ProcessFailure, WireError
from ncs.core.stats import summary_stats
from ncs.loop.clock import WallClock, drive
from ncs.loop.plant_side import MeasurementOut, PlantSide, plant_process
from ncs.loop.tracefile import PLANT_COLUMNS, IncrementalCsv
from ncs.network.keys import RunKeys
from ncs.network.wire import Advance, Command, Grant, Measurement, decode, encode
from ncs.plant.robot import SampleOutcome
from ncs.runtime.process import ProcessRuntime, drain
from ncs.runtime.session import ZenohOptions

PEERS = ("relay", "controller", "monitor")
#: The most rows a lockstep plant holds back before writing them (a plant that needs no grant runs on).
MAX_HELD_ROWS = 64
PROGRESS_EVERY_S = 0.25
#: A measurement-to-command latency beyond this (ms, or below 0) is impossible here: not counted.
MAX_LATENCY_MS = 60_000.0
#: Lockstep: how long the plant waits for a grant before it names the relay silent (the relay
#: names a silent controller sooner, ``runtime.relay.LOCKSTEP_SILENCE_S``).
LOCKSTEP_SILENCE_S = 4.0
FAILSAFES = {"hold": None, "zero": (0.0, 0.0), "stop": (0.0, 0.0)}


def faulty_at(faults: list[dict], t: float) -> int:
    """1 if the fault watch had seen the loop silent just before the instant ``t``, else 0.

    ``faults`` are the plant's fault records in the order they began, each with ``t`` (the
    instant it was seen, where the failsafe acts) and ``recovered_t`` (where the command that
    ended it acts; None while it lasts). A sample's row is asked at the end of its interval
    t_{k+1}: its input (``v``, ``ω``) is the last one applied before then, so a row is flagged
    exactly when that input is the failsafe's.
    """
    for fault in reversed(faults):
        if fault["recovered_t"] is not None and fault["recovered_t"] < t:
            return 0  # this one and every earlier one were over before t
        if fault["t"] < t:
            return 1
    return 0


@dataclass(frozen=True)
class FaultPolicy:
    """What the realtime plant does when its loop goes silent."""

    deadline_s: float = 0.5
    failsafe: str = "hold"  # hold | zero | stop
    on_fault: str = "continue"  # continue | fail

    def __post_init__(self) -> None:
        if self.failsafe not in FAILSAFES:
            raise ConfigError(f"--failsafe: expected hold, zero or stop, got {self.failsafe!r}")
        if self.on_fault not in ("continue", "fail"):
            raise ConfigError(f"--on-fault: expected continue or fail, got {self.on_fault!r}")
        if not 0.0 < self.deadline_s <= 60.0:
            raise ConfigError(f"--fault-deadline: expected 0 < s ≤ 60, got {self.deadline_s!r}")


class PlantProcess:
    """Runs one robot's plant side for a whole scenario: a shell around the loop's plant side.

    The process body is :func:`~ncs.loop.plant_side.plant_process`, the in-process run's
    own; this class only turns Zenoh samples into calls and calls into puts, and decides how
    the body waits for t_{k+1}: for the relay's grant in lockstep, for the wall clock in
    realtime.
    """

    def __init__(self, config: ScenarioConfig, seed: int, robot: int, run: ProcessRuntime,
                 out_dir: Path, faults: FaultPolicy | None = None) -> None:
        self.config = config
        self.policy = faults or FaultPolicy()
        #: Every fault seen (realtime): who went silent, when, how it was handled, when it ended.
        self.faults: list[dict] = []
        self._fault: dict | None = None
        self._unanswered: tuple[int, int] | None = None  # (seq, wall ns sent) of the oldest unanswered measurement
        self._forwarded = -1  # the newest measurement the relay forwarded (seen on uplink/rx)
        #: Realtime: the commands as they came in, stamped on Zenoh's thread (``subscribe_stamped``).
        self._arrivals: deque[tuple[str, bytes, int]] = deque()
        self._peer_lost: str | None = None
        self.robot_id = robot
        self.side = PlantSide(make_plant(config, seed, robot), config.n_samples)
        self.run = run
        self.keys = run.keys.robot(robot)
        self.out_dir = out_dir
        self.bytes_sent = 0
        self.advances = 0
        self.latencies_ms: list[float] = []
        #: The wall stamp of every measurement sent, by seq: latencies are measured against the
        #: plant's own clock, never against a stamp a frame brings.
        self._sent_wall_ns: dict[int, int] = {}
        self.rejections = run.rejections
        #: Whether frames are authenticated: then a grant out of place is a bug, not a stranger.
        self.strict = run.edge.secure
        self.cmds_seen = 0
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.failure: BaseException | None = None
        # How the body waits (set by run_lockstep or run_realtime).
        self._trace: IncrementalCsv | None = None
        #: Lockstep: rows made but not yet written, written once the step's puts are out (None: at once).
        self._held_rows: list[tuple[list[Any], float]] | None = None
        self._body: Iterator[float] | None = None
        self._sent = False
        self._horizon = 0.0
        self._awaiting: float | None = None  # lockstep: the t_{k+1} whose grant the body waits for
        self._grant: Grant | None = None
        self._t0_ns = 0
        self._last_progress = time.monotonic()
        self._waiting_since = time.monotonic()

    # -- the loop's calls, as puts and rows ------------------------------------------------
    def _send(self, message: MeasurementOut) -> None:
        s = message.sample
        stamp = time.time_ns()
        frame = encode(Measurement.of(self.robot_id, message.seq, s, s.t, stamp))
        self._sent_wall_ns[message.seq] = stamp
        if self._unanswered is None:
            self._unanswered = (message.seq, stamp)
        self._meas_pub.put(frame)
        self._sent = True
        self.bytes_sent += len(frame)

    def _record(self, q: tuple[float, float, float], outcome: SampleOutcome, u: tuple[float, float]) -> None:
        s, ref = outcome.sample, outcome.reference
        row = [s.k, s.t, *q, ref.x, ref.y, ref.theta, *s.e, *u, outcome.lam, outcome.transmit, ref.v, ref.omega,
               self._faulty(s.k)]
        held = self._held_rows
        if held is None:
            self._trace.write(row, s.t)
        else:
            held.append((row, s.t))
            if len(held) >= MAX_HELD_ROWS:
                self.write_held_rows()
        now = time.monotonic()
        if now - self._last_progress >= PROGRESS_EVERY_S:
            self._last_progress = now
            self.run.status("running", report={"k": s.k, "n": self.config.n_samples,
                                               "sent": self.side.measurements_sent, "received": self.cmds_seen})

    def write_held_rows(self) -> None:
        """Write the rows held back in lockstep (formatting them is most of a row's cost, and off the
        loop's path once the step's measurement or Advance is out)."""
        held = self._held_rows
        if held:
            self._trace.write_rows([row for row, _ in held], held[-1][1])
            held.clear()

    def _faulty(self, k: int) -> int:
        """The ``fault`` flag of sample k's row: the loop seen silent at the end of its interval."""
        return faulty_at(self.faults, self.side.plant.sample_time(k + 1)) if self.faults else 0

    def _on_command(self, payload: bytes, arrival_ns: int, instant: float | None = None) -> None:
        """A frame on downlink/rx: validated at the edge, then the loop's command receiver."""
        # Every frame that passed the edge counts towards the relay's grant, valid or not.
        self.cmds_seen += 1
        key = self.keys.downlink_rx
        try:
            command = decode(payload, Command)
        except WireError as exc:
            self.rejections.count(key, exc.cause)
            return self.side.reject_command()
        if command.robot != self.robot_id:
            self.rejections.count(key, "key")
            return self.side.reject_command()
        if not self.side.accept_command(command.t_deliver if instant is None else instant, command):
            self.rejections.count(key, "range")
            return
        self._answered(command.meas_seq, instant, arrival_ns)
        sent_ns = self._sent_wall_ns.get(command.meas_seq)
        latency_ms = (arrival_ns - sent_ns) / 1e6 if sent_ns is not None else -1.0
        if 0.0 <= latency_ms <= MAX_LATENCY_MS:
            self.latencies_ms.append(latency_ms)

    # -- the fault watch (realtime) --------------------------------------------------------
    def _answered(self, meas_seq: int, instant: float | None = None, arrival_ns: int | None = None) -> None:
        """A command answered ``meas_seq``: the loop is alive; watch the next unanswered measurement.

        A fault ends at ``instant``, where the command takes effect (None: now), and never before
        it began; the next deadline runs from ``arrival_ns``, when the command came (None: now)."""
        watch = self._unanswered
        if watch is not None and meas_seq >= watch[0]:
            nxt = meas_seq + 1
            # Its deadline runs from its sending or from this sign of life, whichever is later (after
            # an outage the backlog comes back in a burst, each answer a sign of life).
            alive_ns = time.time_ns() if arrival_ns is None else arrival_ns
            self._unanswered = (nxt, max(self._sent_wall_ns[nxt], alive_ns)) if nxt in self._sent_wall_ns else None
        fault = self._fault
        if fault is not None and not self.side.latched:
            # A command stamped before the fault was declared still ends it only from then on: the
            # failsafe took effect at the fault's instant, and the plant applies inputs in time order.
            fault["recovered_t"] = self._now_sim() if instant is None else max(instant, fault["t"])
            self._fault = None
            print(f"plant: recovered from the {fault['peer']}'s fault at t = {fault['recovered_t']:.3f} s",
                  flush=True)

    def _on_forwarded(self, key: str, payload: bytes) -> None:
        try:
            self._forwarded = max(self._forwarded, decode(payload, Measurement).seq)
        except WireError as exc:
            self.rejections.count(key, exc.cause)

    def _on_peer(self, role: str, alive: bool) -> None:
        if role in ("relay", "controller"):
            if not alive:
                self._peer_lost = role
            elif self._peer_lost == role:
                self._peer_lost = None

    def _now_sim(self) -> float:
        return (time.time_ns() - self._t0_ns) / 1e9

    def _check_loop(self) -> None:
        """Detect a silent loop (a missed deadline, a vanished peer) and handle it by the policy."""
        if self._fault is not None:
            return
        policy, watch = self.policy, self._unanswered
        if self._peer_lost is not None:
            peer, why = self._peer_lost, "its liveliness token vanished"
        elif watch is not None and time.time_ns() - watch[1] > policy.deadline_s * 1e9:
            peer = "controller" if self._forwarded >= watch[0] else "relay"
            why = f"no command for measurement {watch[0]} within {policy.deadline_s:g} s"
        else:
            return
        if policy.on_fault == "fail":
            raise ProcessFailure(f"plant: the {peer} is silent: {why}")
        t = self._now_sim()
        self._fault = {"peer": peer, "why": why, "t": t, "failsafe": policy.failsafe, "recovered_t": None}
        self.faults.append(self._fault)
        self.side.failsafe(t, FAILSAFES[policy.failsafe], latch=policy.failsafe == "stop")
        print(f"plant: the {peer} is silent ({why}) at t = {t:.3f} s: failsafe {policy.failsafe}", flush=True)

    def _start_body(self, trace: IncrementalCsv) -> None:
        self._trace = trace
        self._body = plant_process(self.side, self._send, self._record)

    # -- lockstep ----------------------------------------------------------------------
    # The body runs in Zenoh's callback: a step that needs a grant returns, and the grant's
    # arrival resumes it, which saves the hop to the main thread on every step.
    def run_lockstep(self, trace: IncrementalCsv) -> None:
        with self.lock:
            self._start_body(trace)
            self._held_rows = []
            self._last_progress = self._waiting_since = time.monotonic()
            self._guarded(self._resume)
        try:
            self._watch()
        finally:
            # Whatever ends the run, no callback may resume the loop once the trace and the
            # session close; one still running finishes first, since it holds the lock.
            with self.lock:
                self.done.set()
                self.write_held_rows()
        if isinstance(self.failure, ProcessFailure):
            raise self.failure
        if self.failure is not None:
            raise ProcessFailure(f"plant: {self.failure}") from self.failure

    def _resume(self) -> None:
        """Run the body until a step needs the relay's grant (then return) or the run ends.

        A step needs one when the plant could be owed a command: when it has just transmitted
        (the measurement stands for the Advance), or when the relay's last horizon (the
        earliest event it holds) falls before t_{k+1} (then an explicit Advance asks).
        """
        for t_next in self._body:
            if self._sent or self._horizon < t_next:
                if not self._sent:
                    self._adv_pub.put(encode(Advance(self.robot_id, self.side.k, t_next,
                                                     self.side.measurements_sent)))
                    self.advances += 1
                self._sent = False
                self._awaiting = t_next
                self._waiting_since = time.monotonic()
                self.write_held_rows()
                return
        self.write_held_rows()
        self.done.set()

    def _watch(self) -> None:
        """Wait for the loop to end, failing on stop, a dead parent or a relay that went quiet."""
        run = self.run
        while not self.done.wait(0.02):
            drain(run, "plant")
            with self.lock:
                if not self.done.is_set():
                    self._trace.flush_if_due()
                awaiting, grant = self._awaiting, self._grant
                if self.failure is None and awaiting is not None and \
                        time.monotonic() - self._waiting_since > LOCKSTEP_SILENCE_S:
                    owed = (f"got it, but only {self.cmds_seen} of its {grant.cmds_delivered} commands"
                            if grant is not None else "got none")
                    raise ProcessFailure(f"plant: the relay is silent: expected a grant for t < {awaiting} within "
                                         f"{LOCKSTEP_SILENCE_S:g} s, {owed}")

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
            self._on_command(payload, time.time_ns())
        elif key == self.keys.grant:
            try:
                grant = decode(payload, Grant)
            except WireError as exc:
                self.rejections.count(key, exc.cause)
                return
            self._on_grant(grant)
        grant = self._grant
        if grant is not None and self.cmds_seen >= grant.cmds_delivered:
            self._grant = None
            self._awaiting = None
            self._horizon = grant.horizon
            self._resume()

    def _on_grant(self, grant: Grant) -> None:
        out_of_place = self._awaiting is None or self._grant is not None or grant.t_until != self._awaiting \
            or grant.robot != self.robot_id or grant.cmds_delivered < 0
        if out_of_place and not self.strict:
            # Unauthenticated, it may be anyone's: refuse it rather than end the run.
            self.rejections.count(self.keys.grant, "protocol")
            return
        if self._awaiting is None or self._grant is not None:
            raise ProcessFailure(f"plant: expected no grant, got one for t < {grant.t_until!r}")
        if grant.t_until != self._awaiting:
            # One grant answers each Advance, so another window means the two disagree on the grid.
            raise ProcessFailure(f"plant: expected a grant for t < {self._awaiting!r}, got one for "
                                 f"t < {grant.t_until!r} (do plant and relay share the config?)")
        self._grant = grant

    # -- realtime ----------------------------------------------------------------------
    def run_realtime(self, trace: IncrementalCsv, t0_ns: int) -> dict:
        """Run the body on the wall clock: t_k falls at t0 + k·dt, commands act when they arrive."""
        self._t0_ns = t0_ns
        self._start_body(trace)
        side = self.side
        clock = WallClock(t0_ns, self._drain_realtime, t_last=side.plant.sample_time(side.n_samples - 1))
        clock.wait_until(0.0)
        drive(self._body, clock)
        return {"tick_lateness_ms": summary_stats(clock.lateness_ms)}

    def _drain_realtime(self, timeout: float) -> None:
        self._take_arrivals()  # first: a command that came in time is no fault, however late it is read
        self._check_loop()
        drain(self.run, "plant", timeout)
        self._take_arrivals()

    def _take_arrivals(self) -> None:
        arrivals = self._arrivals
        while arrivals:
            _, payload, arrival = arrivals.popleft()
            # A command acts at its arrival, on the loop's simulated time axis.
            self._on_command(payload, arrival, (arrival - self._t0_ns) / 1e9)

    # -- entry ---------------------------------------------------------------------------
    def report(self) -> dict:
        side = self.side
        counters = {"measurements_sent": side.measurements_sent, "bytes_sent": self.bytes_sent,
                    "advances": self.advances, "saturated": side.saturated}
        return {"counters": counters, "receiver": dict(side.receiver), "faults": self.faults,
                "fault_policy": {"deadline_s": self.policy.deadline_s, "failsafe": self.policy.failsafe,
                                 "on_fault": self.policy.on_fault},
                "latency_ms": summary_stats(self.latencies_ms), "aoi_ms": {"sim": summary_stats(side.aoi_ms)}}

    def execute(self, clock: str) -> dict:
        run = self.run
        self._meas_pub = run.declare_publisher(self.keys.uplink_tx)
        self._adv_pub = run.declare_publisher(self.keys.advance)
        if clock == "lockstep":
            run.subscribe(self.keys.downlink_rx, self.on_message)
            run.subscribe(self.keys.grant, self.on_message)
        else:
            run.subscribe_stamped(self.keys.downlink_rx, self._arrivals)
            run.subscribe(self.keys.uplink_rx, self._on_forwarded)
            run.subscribe(self.keys.grant)  # none comes in realtime: what does is counted at the edge
            run.watch_peers(self._on_peer)
        run.announce()
        t0_ns = run.wait_for_start()
        started = time.perf_counter()
        extra: dict = {}
        with IncrementalCsv(self.out_dir / "plant_trace.csv", PLANT_COLUMNS) as trace:
            if clock == "lockstep":
                self.run_lockstep(trace)
            else:
                extra = self.run_realtime(trace, t0_ns)
        return {"clock": clock, "wall_s": time.perf_counter() - started, **self.report(), **extra}


def run_plant(config: ScenarioConfig, seed: int, run_id: str, options: ZenohOptions, out_dir: Path,
              clock: str, robot: int = 0, faults: FaultPolicy | None = None) -> dict:
    """Entry point of ``ncs plant``."""
    with ProcessRuntime("plant", RunKeys(run_id), options, peers=PEERS) as run:
        return run.serve(lambda: PlantProcess(config, seed, robot, run, out_dir, faults).execute(clock))
