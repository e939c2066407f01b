"""The controller process: the control law as a thin shell over Zenoh.

It reacts to measurements only. Policy for stale input: a measurement whose sequence
number is not newer than the last one used is dropped (a duplicate or overtaken
message). In lockstep every handled measurement is acknowledged on the control plane,
with the number of commands sent so far, so the relay knows when it may advance time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from cli.results import CONTROLLER_COLUMNS, IncrementalCsv
from controller.laws import make_law
from network.keys import RunKeys
from network.runtime import ProcessRuntime
from network.session import ZenohOptions
from network.wire import Ack, Command, Measurement, decode, encode
from scenario.config import ScenarioConfig
from scenario.errors import ProcessFailure, WireError
from scenario.signals import SensorSample

PEERS = ("relay", "plant", "monitor")


@dataclass
class ControllerCounters:
    measurements_received: int = 0
    measurements_stale: int = 0
    measurements_rejected: int = 0
    commands_sent: int = 0
    bytes_sent: int = 0


def run_controller(config: ScenarioConfig, run_id: str, options: ZenohOptions, out_dir: Path,
                   clock: str, robot: int = 0) -> dict:
    """Entry point of ``ncs controller``: serve until the orchestrator says stop."""
    law = make_law(config)
    state = law.initial_state()
    counters = ControllerCounters()
    last_seq = -1
    aoi_ms: list[float] = []
    with ProcessRuntime("controller", RunKeys(run_id), options, peers=PEERS) as run:
        keys = run.keys.robot(robot)
        cmd_pub = run.declare_publisher(keys.downlink_tx)
        ack_pub = run.declare_publisher(keys.ack)
        run.subscribe(keys.uplink_rx)
        run.announce()
        try:
            run.wait_for_start()
            with IncrementalCsv(out_dir / "controller_log.csv", CONTROLLER_COLUMNS) as log:
                while not run.stopped:
                    item = run.next_message(0.2)
                    if item is None or item[0] != keys.uplink_rx:
                        continue
                    try:
                        meas = decode(item[1], Measurement)
                    except WireError:
                        counters.measurements_rejected += 1
                        continue
                    if meas.robot != robot:
                        counters.measurements_rejected += 1
                        continue
                    counters.measurements_received += 1
                    aoi_ms.append((time.time_ns() - meas.t_wall_ns) / 1e6)
                    if meas.seq > last_seq:
                        last_seq = meas.seq
                        sample = SensorSample(meas.k, meas.t_sim, meas.e, meas.e_dot, meas.rate_valid,
                                              meas.v_r, meas.omega_r, meas.v_r_dot, meas.u_applied)
                        state, u = law.update(state, sample)
                        frame = encode(Command(robot, counters.commands_sent, meas.seq, meas.k,
                                               meas.t_deliver, meas.t_deliver, time.time_ns(),
                                               meas.t_wall_ns, (float(u[0]), float(u[1]))))
                        cmd_pub.put(frame)
                        counters.commands_sent += 1
                        counters.bytes_sent += len(frame)
                        log.write([meas.seq, meas.k, meas.t_sim, meas.t_deliver, float(u[0]), float(u[1]),
                                   state.weight_norm, float(state.rho)])
                    else:
                        counters.measurements_stale += 1
                    if clock == "lockstep":
                        ack_pub.put(encode(Ack(robot, meas.seq, counters.commands_sent)))
        except ProcessFailure as exc:
            run.status("failed", str(exc))
            raise
        report = {"counters": vars(counters), "final_w_norm": state.weight_norm,
                  "final_rho": float(state.rho)}
        run.status("done", report=report)
        return report
