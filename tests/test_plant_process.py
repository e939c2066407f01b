"""The plant process's lockstep loop, driven through a stand-in for its Zenoh runtime."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from ncs.config.loading import load_config
from ncs.core.errors import ProcessFailure
from ncs.loop.tracefile import PLANT_COLUMNS, IncrementalCsv, read_csv
from ncs.network.auth import RunSecret
from ncs.network.keys import RunKeys
from ncs.network.wire import Command, Grant, Measurement, decode, encode
from ncs.runtime.edge import Edge, Rejections
from ncs.runtime.plant import FaultPolicy, PlantProcess


class Publisher:
    def __init__(self, key: str, sent: list[tuple[str, bytes]]) -> None:
        self.key, self.sent = key, sent

    def put(self, frame: bytes) -> None:
        self.sent.append((self.key, frame))


class StandInRuntime:
    """Records what the plant puts; ``answer(plant)`` plays the relay and controller."""

    def __init__(self, answer=None, stopped: bool = False) -> None:
        self.keys = RunKeys("test")
        self.rejections = Rejections(self.keys)
        self.edge = Edge(RunSecret.generate(), self.keys, "plant", self.rejections)
        self.stopped = stopped
        self.sent: list[tuple[str, bytes]] = []
        self.answer = answer

    def declare_publisher(self, key: str) -> Publisher:
        return Publisher(key, self.sent)

    def status(self, *args, **kwargs) -> None:
        pass

    def next_message(self, timeout: float):
        if self.answer is not None:
            self.answer()
        return None


def plant_for(tmp_path: Path, runtime: StandInRuntime, duration: float = 0.05) -> PlantProcess:
    config = load_config(None, [f"duration={duration}", 'trigger.kind="time"'])
    plant = PlantProcess(config, 0, 0, runtime, tmp_path)
    plant._meas_pub = runtime.declare_publisher(plant.keys.uplink_tx)
    plant._adv_pub = runtime.declare_publisher(plant.keys.advance)
    return plant


def run(plant: PlantProcess, tmp_path: Path) -> None:
    with IncrementalCsv(tmp_path / "plant_trace.csv", PLANT_COLUMNS) as trace:
        plant.run_lockstep(trace)


def answering(plant_box: list[PlantProcess], grants: int = 1, window_shift: float = 0.0):
    """Answer each new measurement with its command, then ``grants`` grants for its window."""
    answered = [0]

    def answer() -> None:
        plant = plant_box[0]
        runtime = plant.run
        measurements = [decode(f, Measurement) for k, f in runtime.sent if k == plant.keys.uplink_tx]
        for meas in measurements[answered[0]:]:
            answered[0] += 1
            command = Command(0, meas.seq, meas.seq, meas.k, meas.t_sim, meas.t_sim, 0, meas.t_wall_ns, (0.1, 0.0))
            plant.on_message(plant.keys.downlink_rx, encode(command))
            for _ in range(grants):
                grant = Grant(0, (meas.k + 1) * plant.config.dt + window_shift, float("inf"), meas.seq + 1)
                plant.on_message(plant.keys.grant, encode(grant))

    return answer


def test_the_loop_runs_to_the_end_resumed_by_grants(tmp_path: Path) -> None:
    box: list[PlantProcess] = []
    plant = plant_for(tmp_path, StandInRuntime())
    box.append(plant)
    plant.run.answer = answering(box)
    run(plant, tmp_path)
    assert plant.side.measurements_sent == plant.config.n_samples == 6
    assert plant.side.receiver["applied"] == 6
    assert len((tmp_path / "plant_trace.csv").read_text().splitlines()) == 1 + 6


@pytest.mark.parametrize(("grants", "shift", "match"), [
    (2, 0.0, r"expected a grant for t < 0\.02, got one for t < 0\.01"),  # a duplicate
    (1, 0.005, "do plant and relay share the config"),
])
def test_a_grant_out_of_turn_fails_the_run(tmp_path: Path, grants: int, shift: float, match: str) -> None:
    box: list[PlantProcess] = []
    plant = plant_for(tmp_path, StandInRuntime())
    box.append(plant)
    plant.run.answer = answering(box, grants, shift)
    with pytest.raises(ProcessFailure, match=match):
        run(plant, tmp_path)


def test_nothing_resumes_the_loop_after_a_stop(tmp_path: Path) -> None:
    plant = plant_for(tmp_path, StandInRuntime(stopped=True))
    with pytest.raises(ProcessFailure, match="plant: stopped during the run"):
        run(plant, tmp_path)
    sent = len(plant.run.sent)
    awaiting = plant._awaiting
    # A grant that comes late, after the trace has closed, is ignored rather than acted on.
    plant.on_message(plant.keys.grant, encode(Grant(0, awaiting, float("inf"), 0)))
    assert plant.side.k == 0 and plant.failure is None and len(plant.run.sent) == sent


def test_a_grant_that_overtakes_its_command_waits_for_it(tmp_path: Path) -> None:
    """Zenoh may hand the plant a grant before the command it counts: the plant must wait for that command."""
    box: list[PlantProcess] = []
    answered = [0]
    waited: list[tuple[int, int]] = []

    def answer() -> None:
        plant = box[0]
        keys = plant.keys
        measurements = [decode(f, Measurement) for k, f in plant.run.sent if k == keys.uplink_tx]
        for meas in measurements[answered[0]:]:
            answered[0] += 1
            plant.on_message(keys.grant, encode(Grant(0, (meas.k + 1) * plant.config.dt, float("inf"), meas.seq + 1)))
            # Granted, but one command short: no new sample yet.
            waited.append((plant.side.measurements_sent, plant.side.state.k))
            u = (0.1 * (meas.seq + 1), 0.0)
            command = Command(0, meas.seq, meas.seq, meas.k, meas.t_sim, meas.t_sim, 0, meas.t_wall_ns, u)
            plant.on_message(keys.downlink_rx, encode(command))

    plant = plant_for(tmp_path, StandInRuntime(answer))
    box.append(plant)
    run(plant, tmp_path)
    assert waited == [(k + 1, k + 1) for k in range(6)]
    assert plant.side.receiver["applied"] == 6
    rows = read_csv(tmp_path / "plant_trace.csv")
    # Each command is due at its own sample, so it is the input held over that sample's interval.
    np.testing.assert_allclose(rows["v"], 0.1 * np.arange(1, 7), rtol=1e-15, atol=0)


FAULTS = [{"t": 1.0, "recovered_t": 2.0}, {"t": 3.0, "recovered_t": None}]


@pytest.mark.parametrize(("faults", "t", "flag"), [
    ([], 1.5, 0),
    (FAULTS[:1], 1.0, 0), (FAULTS[:1], 1.001, 1), (FAULTS[:1], 2.0, 1), (FAULTS[:1], 2.001, 0), (FAULTS[:1], 9.0, 0),
    (FAULTS, 1.5, 1), (FAULTS, 2.5, 0), (FAULTS, 3.0, 0), (FAULTS, 3.001, 1), (FAULTS, 9.0, 1),
])
def test_a_row_is_faulty_when_its_interval_ends_with_the_fault_on(faults: list[dict], t: float, flag: int) -> None:
    """``t`` is the end of the row's interval: a failsafe or a command acting exactly there belongs
    to the next interval (PlantSide applies only what is due before t_{k+1})."""
    from ncs.runtime.plant import faulty_at

    assert faulty_at(faults, t) == flag


def test_a_realtime_command_acts_at_its_arrival_however_late_the_plant_reads_it(tmp_path: Path) -> None:
    """Zenoh's thread stamps each command as it comes (``subscribe_stamped``) and wakes no one; the plant
    reads its commands once per tick, and each still takes effect at the instant it arrived."""
    plant = plant_for(tmp_path, StandInRuntime())
    plant._t0_ns = 5_000_000_000
    with IncrementalCsv(tmp_path / "plant_trace.csv", PLANT_COLUMNS) as trace:
        plant._start_body(trace)
        assert next(plant._body) == pytest.approx(0.01)  # sampled t_0 and sent measurement 0
    for seq, arrived_ms in enumerate((3, 7)):  # two answers to it, 3 and 7 ms after the start
        command = Command(0, seq, 0, 0, 0.0, 0.0, 0, 0, (0.1 * (seq + 1), 0.0))
        plant._arrivals.append((plant.keys.downlink_rx, encode(command), plant._t0_ns + arrived_ms * 1_000_000))
    plant._drain_realtime(0.0)
    assert not plant._arrivals
    assert sorted(instant for instant, *_ in plant.side._pending) == [pytest.approx(0.003, abs=1e-12),
                                                                      pytest.approx(0.007, abs=1e-12)]
    assert plant.side.receiver["received"] == 2


def test_a_command_that_came_in_time_is_no_fault_however_late_the_plant_reads_it(tmp_path: Path) -> None:
    """The fault watch runs after the stamped commands are taken: one answered within the deadline,
    still waiting when the plant next looks, past the deadline, must not be called a silence."""
    plant = plant_for(tmp_path, StandInRuntime(), duration=1.0)
    plant.policy = FaultPolicy(deadline_s=0.5, failsafe="zero")
    plant._t0_ns = time.time_ns() - 600_000_000  # the plant looks 0.6 s after the start
    with IncrementalCsv(tmp_path / "plant_trace.csv", PLANT_COLUMNS) as trace:
        plant._start_body(trace)
        next(plant._body)  # measurement 0, sent at the start (below)
        plant._sent_wall_ns[0] = plant._t0_ns
        plant._unanswered = (0, plant._t0_ns)
        command = Command(0, 0, 0, 0, 0.0, 0.0, 0, 0, (0.3, 0.0))
        plant._arrivals.append((plant.keys.downlink_rx, encode(command), plant._t0_ns + 450_000_000))
        plant._drain_realtime(0.0)
    assert plant.faults == []
    assert [(instant, type(c).__name__) for instant, _, _, c in plant.side._pending] == [
        (pytest.approx(0.45, abs=1e-9), "Command")]


def test_a_fleet_worker_takes_its_robots_stamped_commands_before_it_watches_their_loops(tmp_path: Path) -> None:
    from ncs.runtime.fleet import FleetPlantWorker

    config = load_config(None, ["duration=1.0", 'trigger.kind="time"', "fleet.robots=2"])
    worker = FleetPlantWorker(config, 0, (0, 1), StandInRuntime(), tmp_path, faults=FaultPolicy(deadline_s=0.5))
    worker._t0_ns = time.time_ns() - 600_000_000
    with IncrementalCsv(tmp_path / "t0.csv", PLANT_COLUMNS) as t0, IncrementalCsv(tmp_path / "t1.csv",
                                                                                 PLANT_COLUMNS) as t1:
        for shell, trace in zip(worker.shells, (t0, t1), strict=True):
            shell._meas_pub = worker.run.declare_publisher(shell.keys.uplink_tx)
            shell._t0_ns = worker._t0_ns
            shell._start_body(trace)
            next(shell._body)
            shell._sent_wall_ns[0] = worker._t0_ns
            shell._unanswered = (0, worker._t0_ns)
            command = Command(shell.robot_id, 0, 0, 0, 0.0, 0.0, 0, 0, (0.3, 0.0))
            shell._arrivals.append((shell.keys.downlink_rx, encode(command), worker._t0_ns + 450_000_000))
        worker._drain_realtime(0.0)
    assert [shell.faults for shell in worker.shells] == [[], []]
    assert [shell.side.receiver["received"] for shell in worker.shells] == [1, 1]


@pytest.mark.parametrize("strict", [False, True])
def test_a_fleet_worker_takes_its_grant_after_junk_on_a_robots_downlink_as_a_single_plant_does(
        tmp_path: Path, strict: bool) -> None:
    """Without authentication anyone can put a frame on ``downlink/rx``; it is counted (``crc``)
    and, as for a single plant, the grant still resumes the worker (it stalled the whole fleet).
    With authentication only the relay's frames get there, so more than it delivered is a failure."""
    from ncs.runtime.fleet import FleetPlantWorker

    config = load_config(None, ["duration=0.05", "fleet.robots=2"])
    runtime = StandInRuntime()
    worker = FleetPlantWorker(config, 0, (0, 1), runtime, tmp_path)
    worker.strict = strict
    resumed: list[int] = []
    worker._resume = lambda: resumed.append(worker.cmds_seen)
    worker._awaiting = 0.01
    worker.on_message(runtime.keys.robot(1).downlink_rx, bytes(7))
    worker.on_message(runtime.keys.robot(0).grant, encode(Grant(0, 0.01, 0.01, 0)))
    assert runtime.rejections.by_cause["crc"] == 1
    if strict:
        assert isinstance(worker.failure, ProcessFailure) and not resumed
        assert str(worker.failure) == ("plant: expected a grant for t < 0.01 after 1 commands, got one for "
                                       "t < 0.01 after 0 (do the workers and the relay share the config?)")
    else:
        assert worker.failure is None and resumed == [1]
        assert runtime.rejections.by_cause["protocol"] == 0


#: (awaiting, grants): the worker awaits a grant for t < ``awaiting`` after no command; the last grant is out of place.
GRANTS_OUT_OF_PLACE = [
    (None, [Grant(0, 0.01, 0.01, 0)]),  # none awaited
    (0.01, [Grant(0, 0.02, 0.02, 0)]),  # the wrong window
    (0.01, [Grant(1, 0.01, 0.01, 0)]),  # another robot's (robot 0 heads this worker)
    (0.01, [Grant(0, 0.01, 0.01, 1), Grant(0, 0.01, 0.01, 1)]),  # a second, while the first waits for its command
    (0.01, [Grant(0, 0.01, 0.01, -1)]),
]
GRANT_IDS = ["unawaited", "wrong-window", "wrong-robot", "second-pending", "negative-count"]


def fleet_worker(tmp_path: Path, strict: bool, awaiting: float | None):
    """Plant worker 0 of robots 0 and 1, its resumption recorded rather than run."""
    from ncs.runtime.fleet import FleetPlantWorker

    runtime = StandInRuntime()
    worker = FleetPlantWorker(load_config(None, ["duration=0.05", "fleet.robots=2"]), 0, (0, 1), runtime, tmp_path)
    worker.strict = strict
    resumed: list[int] = []
    worker._resume = lambda: resumed.append(worker.cmds_seen)
    worker._awaiting = awaiting
    return worker, runtime, resumed


@pytest.mark.parametrize(("awaiting", "grants"), GRANTS_OUT_OF_PLACE, ids=GRANT_IDS)
def test_without_authentication_a_fleet_worker_refuses_a_grant_out_of_place(tmp_path: Path, awaiting, grants) -> None:
    """Anyone may have put it: counted as protocol and ignored, the worker still waiting."""
    worker, runtime, resumed = fleet_worker(tmp_path, False, awaiting)
    for grant in grants:
        worker.on_message(runtime.keys.robot(0).grant, encode(grant))
    assert worker.failure is None and resumed == []
    assert {cause: n for cause, n in runtime.rejections.by_cause.items() if n} == {"protocol": 1}
    assert worker._awaiting == awaiting


@pytest.mark.parametrize(("commands", "awaiting", "grants"), [
    *((0, *case) for case in GRANTS_OUT_OF_PLACE),
    (1, 0.01, [Grant(0, 0.01, 0.01, 0)]),  # one frame on a downlink, none delivered
], ids=[*GRANT_IDS, "fewer-commands-than-seen"])
def test_with_authentication_a_grant_out_of_place_fails_the_fleet_worker(tmp_path: Path, commands, awaiting,
                                                                          grants) -> None:
    """Only the relay's frames get here: a grant out of place, or counting fewer commands than came, is a
    disagreement."""
    worker, runtime, resumed = fleet_worker(tmp_path, True, awaiting)
    for _ in range(commands):
        worker.on_message(runtime.keys.robot(1).downlink_rx, bytes(7))
    for grant in grants:
        worker.on_message(runtime.keys.robot(0).grant, encode(grant))
    assert isinstance(worker.failure, ProcessFailure) and resumed == []
    assert str(worker.failure).startswith("plant: expected a grant for t < ")
