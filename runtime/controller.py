"""The controller process: the control law as a thin shell over Zenoh.

It reacts to measurements only, in Zenoh's callback: decoding, one law update (about
0.1 ms), one put and the row of ``controller_log.csv``, never a wait, so the loop's
critical path has no thread hop here.

Policy for stale input: a measurement whose sequence number is not newer than the last
one used is dropped (a duplicate or an overtaken message); so is one that fails
validation (e.g. a corrupted frame). In lockstep every measurement delivered is
answered: by its ``Command``, or by an ``Ack`` on the control plane when no command is
sent, so the relay knows when it may advance time.

Age of information: for every measurement used, its age at use, in simulated time
(``t_deliver − t_sim``) and in wall-clock time (arrival − the plant's stamp).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from ncs.config.build import make_law
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ProcessFailure, WireError
from ncs.core.stats import summary_stats
from ncs.loop.controller_side import ControllerSide, Grid
from ncs.loop.tracefile import CONTROLLER_COLUMNS, IncrementalCsv
from ncs.network.keys import RunKeys
from ncs.network.wire import Ack, Command, Measurement, decode, encode
from ncs.runtime.process import ProcessRuntime
from ncs.runtime.session import ZenohOptions

PEERS = ("relay", "plant", "monitor")
#: A wall-clock age of information beyond this (ms, or below 0) is impossible here: not counted.
MAX_AGE_MS = 60_000.0


class ControllerProcess:
    """One robot's controller: a shell around the loop's controller side."""

    def __init__(self, config: ScenarioConfig, run: ProcessRuntime, clock: str, robot: int = 0) -> None:
        self.scenario = config
        self.side = ControllerSide(make_law(config), Grid(config.dt, config.n_samples))
        self.run = run
        self.rejections = run.rejections
        self.clock = clock
        self.robot = robot
        self.keys = run.keys.robot(robot)
        self.bytes_sent = 0
        self.acks_sent = 0
        self.aoi_wall_ms: list[float] = []
        self.compute_us: list[float] = []
        self.log: IncrementalCsv | None = None
        self.closed = False
        self.lock = threading.Lock()
        self.failure: BaseException | None = None

    def on_measurement(self, key: str, payload: bytes) -> None:
        with self.lock:
            if self.failure is not None or self.closed:
                return  # the run is failing (keep its first cause) or over
            try:
                self._handle(payload)
            except BaseException as exc:  # handed to the main thread, which fails the run
                self.failure = exc

    def _handle(self, payload: bytes) -> None:
        side = self.side
        key = self.keys.uplink_rx
        try:
            meas = decode(payload, Measurement)
            if meas.robot != self.robot:
                raise WireError(f"expected robot {self.robot}, got {meas.robot}", "key")
        except WireError as exc:
            self.rejections.count(key, exc.cause)
            side.reject()
            return self._ack(-1)
        arrival_ns = time.time_ns()
        started = time.perf_counter()
        command = side.accept(meas.t_deliver, meas)
        if command is None:
            if side.last_refusal is not None:  # read, and refused (a stale copy, an implausible value)
                self.rejections.count(key, "range")
            # Answered by its number, read or refused: -1 stays for a frame that could not be read at all.
            return self._ack(meas.seq)
        self.compute_us.append((time.perf_counter() - started) * 1e6)
        age_ms = (arrival_ns - meas.t_wall_ns) / 1e6
        if 0.0 <= age_ms <= MAX_AGE_MS:
            self.aoi_wall_ms.append(age_ms)
        frame = encode(Command(self.robot, command.seq, command.meas_seq, command.k, meas.t_deliver,
                               meas.t_deliver, time.time_ns(), meas.t_wall_ns, command.u))
        self._cmd_pub.put(frame)
        self.bytes_sent += len(frame)
        _, w_norm, rho = side.updates[-1]
        self.log.write([meas.seq, meas.k, meas.t_sim, meas.t_deliver, *command.u, w_norm, rho], meas.t_sim)

    def _ack(self, meas_seq: int) -> None:
        if self.clock == "lockstep":
            self._ack_pub.put(encode(Ack(self.robot, meas_seq, self.side.commands_sent)))
            self.acks_sent += 1

    def report(self) -> dict:
        side = self.side
        return {"counters": {"commands_sent": side.commands_sent, "bytes_sent": self.bytes_sent,
                             "acks_sent": self.acks_sent},
                "receiver": dict(side.receiver), "final_w_norm": side.state.weight_norm,
                "final_rho": float(side.state.rho),
                "aoi_ms": {"sim": summary_stats(side.aoi_ms), "wall": summary_stats(self.aoi_wall_ms)},
                "update_us": summary_stats(self.compute_us)}

    def open(self, log_path: Path) -> None:
        """Declare this robot's publishers, open its log and subscribe to its measurements."""
        run = self.run
        self._cmd_pub = run.declare_publisher(self.keys.downlink_tx)
        self._ack_pub = run.declare_publisher(self.keys.ack)
        self.log = IncrementalCsv(log_path, CONTROLLER_COLUMNS)
        run.subscribe(self.keys.uplink_rx, self.on_measurement)

    def tend(self) -> None:
        """The main thread's round: flush the log when due; fail with the callback's failure."""
        with self.lock:
            self.log.flush_if_due()
            if self.failure is not None:
                raise ProcessFailure(f"controller: {self.failure}") from self.failure

    def close(self) -> None:
        with self.lock:
            self.closed = True
            if self.log is not None:
                self.log.close()

    def execute(self, out_dir: Path) -> dict:
        run = self.run
        try:
            self.open(out_dir / "controller_log.csv")
            run.announce()
            run.wait_for_start()
            while not run.stopped:
                run.next_message(0.05)
                self.tend()
        finally:
            self.close()
        with self.lock:
            return self.report()


def run_controller(config: ScenarioConfig, run_id: str, options: ZenohOptions, out_dir: Path,
                   clock: str, robot: int = 0) -> dict:
    """Entry point of ``ncs controller``: serve until the orchestrator says stop."""
    with ProcessRuntime("controller", RunKeys(run_id), options, peers=PEERS) as run:
        return run.serve(lambda: ControllerProcess(config, run, clock, robot).execute(out_dir))
