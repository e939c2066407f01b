"""The distributed fleet (runtime/fleet.py, experiments/fleet_run.py): the in-process fleet, bit for bit.

- The fleet relay's stepping, driven by a scripted transport (the loop's own sides exchanging
  real wire frames with it in one thread), reproduces :func:`loop.fleet.simulate_fleet`.
- ``ncs run --robots N`` through real processes does too, for K = 1 and K > 1, on a shared
  channel, for both triggers and a mixed fleet; its summary is a fleet summary with the
  monitor's counts per robot, and the run directory is the in-process fleet's.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ncs.config.build import make_law, make_plant
from ncs.config.loading import load_config
from ncs.core.errors import ConfigError, ProcessFailure
from ncs.experiments.fleet import simulate_fleet_to_dir
from ncs.experiments.fleet_run import FleetOrchestrator
from ncs.loop.controller_side import ControllerSide, Grid
from ncs.loop.fleet import simulate_fleet
from ncs.loop.plant_side import PlantSide
from ncs.loop.summary import FleetSummary, parse_summary
from ncs.loop.tracefile import merge_trace, read_csv
from ncs.network.keys import RunKeys
from ncs.network.wire import Ack, Advance, Command, Grant, Measurement, Stopped, decode, encode
from ncs.runtime.edge import Rejections
from ncs.runtime.fleet import FleetRelay, check_worker, default_per_process, robot_dir, robot_groups
from ncs.runtime.session import ZenohOptions, free_port
from ncs.runtime.supervisor import RunRequest, run_distributed
from tests.cli_helpers import invoke_ok
from tests.golden import digests as golden

SEED = 3


def fleet_config(robots: int, *sets: str, duration: float = 2.0):
    return load_config(None, [f"duration={duration!r}", f"fleet.robots={robots}", *sets])


def in_process_digests(config) -> list[dict[str, str]]:
    run = simulate_fleet(config, SEED)
    return [{**golden.trace_digests(r.trace), "links": golden.counter_digest(r.links),
             "receivers": json.dumps(r.receivers, sort_keys=True)} for r in run.robots]


# -- the relay's stepping, with a scripted transport ------------------------------------------
def stamp() -> int:
    """A wall-clock stamp as the processes put (its size on the wire is a real frame's)."""
    return time.time_ns()


class _Publisher:
    def __init__(self, sent: list, key: str) -> None:
        self.sent, self.key = sent, key

    def put(self, frame: bytes) -> None:
        self.sent.append((self.key, frame))


class _Edge:
    secure = False


class _Run:
    """What FleetRelay reads of its process (keys, rejections, edge) and the publishers it declares."""

    def __init__(self, sent: list) -> None:
        self.keys = RunKeys("unit")
        self.rejections = Rejections(self.keys)
        self.edge = _Edge()
        self.sent = sent

    def declare_publisher(self, key: str) -> _Publisher:
        return _Publisher(self.sent, key)


@pytest.mark.parametrize(("k", "awaiting", "blocked_for", "match"), [
    (0, False, 29.9, None),  # the first step: every worker must have the start and its first samples
    (0, False, 30.001, r"^relay: the plant is silent: expected plant worker 1's step 0 within 30 s, got nothing$"),
    (5, False, 3.0, None),
    (5, False, 3.001, r"^relay: the plant is silent: expected plant worker 1's step 5 within 3 s, got nothing$"),
    (0, True, 3.001, r"^relay: the controller is silent: expected robot 2's controller's answer within 3 s"),
])
def test_the_fleet_relay_names_a_silent_peer_after_its_limit(monkeypatch, k, awaiting, blocked_for, match):
    import types

    import ncs.runtime.fleet as fleet_module

    now = 1000.0
    monkeypatch.setattr(fleet_module, "time", types.SimpleNamespace(monotonic=lambda: now))
    relay = FleetRelay(_Run([]), fleet_config(3), SEED, [(0,), (1, 2)])
    relay.k, relay.awaiting = k, [2] if awaiting else []
    relay.blocked_since = now - blocked_for
    relay.blocked_on = "robot 2's controller's answer" if awaiting else f"plant worker 1's step {k}"
    if match is None:
        relay._check_silence()
    else:
        with pytest.raises(ProcessFailure, match=match):
            relay._check_silence()


def scripted_fleet(config, groups) -> tuple[list, FleetRelay]:
    """Run ``config``'s fleet through a FleetRelay, the plants and controllers scripted in this thread.

    Each plant worker samples its robots and puts their measurements then its Advance; the
    relay's frames are handed at once to the controller (which answers with a Command or an
    Ack) or the plant; a worker goes on at its Grant. Returns each robot's (plant side,
    controller side, rows) and the relay.
    """
    sent: list[tuple[str, bytes]] = []
    run = _Run(sent)
    relay = FleetRelay(run, config, SEED, groups)
    relay._up_pubs = [run.declare_publisher(k.uplink_rx) for k in relay.keys]
    relay._down_pubs = [run.declare_publisher(k.downlink_rx) for k in relay.keys]
    relay._grant_pubs = [run.declare_publisher(relay.keys[g[0]].grant) for g in relay.groups]
    n = config.n_samples
    robots = []
    for r in range(config.fleet.robots):
        scenario = config.robot_scenario(r)
        robots.append((PlantSide(make_plant(scenario, SEED, r), n),
                       ControllerSide(make_law(scenario), Grid(scenario.dt, n)), []))
    by_key = {}
    for r, k in enumerate(relay.keys):
        by_key[k.uplink_rx] = ("controller", r)
        by_key[k.downlink_rx] = ("plant", r)
    for w, g in enumerate(relay.groups):
        by_key[relay.keys[g[0]].grant] = ("grant", w)
    granted = 0

    def deliver() -> None:
        nonlocal granted
        while sent:
            key, frame = sent.pop(0)
            who, index = by_key[key]
            if who == "grant":
                decode(frame, Grant)
                granted += 1
                continue
            if who == "plant":
                plant = robots[index][0]
                try:
                    command = decode(frame, Command)
                except Exception:
                    plant.reject_command()
                    continue
                plant.accept_command(command.t_deliver, command)
                continue
            controller = robots[index][1]
            keys = relay.keys[index]
            try:
                meas = decode(frame, Measurement)
            except Exception:
                controller.reject()
                relay.dispatch(keys.ack, encode(Ack(index, -1, controller.commands_sent)))
                continue
            reply = controller.accept(meas.t_deliver, meas)
            if reply is None:
                relay.dispatch(keys.ack, encode(Ack(index, meas.seq, controller.commands_sent)))
            else:
                command = Command(index, reply.seq, reply.meas_seq, reply.k, meas.t_deliver, meas.t_deliver,
                                  stamp(), meas.t_wall_ns, reply.u)
                relay.dispatch(keys.downlink_tx, encode(command))

    for _ in range(n):
        for w, group in enumerate(relay.groups):
            for r in group:
                plant, _, rows = robots[r]
                if plant.state.k:
                    plant.finish_interval(lambda *row, rows=rows: rows.append(row))
                message = plant.sample()
                if message is not None:
                    s = message.sample
                    relay.dispatch(relay.keys[r].uplink_tx, encode(Measurement.of(r, message.seq, s, s.t, stamp())))
            head = relay.groups[w][0]
            relay.dispatch(relay.keys[head].advance,
                           encode(Advance(head, robots[head][0].k, robots[head][0].t_next,
                                          sum(robots[r][0].measurements_sent for r in group))))
            deliver()
    for plant, _, rows in robots:
        plant.finish_interval(lambda *row, rows=rows: rows.append(row))
    assert granted == n * len(groups)
    return robots, relay


@pytest.mark.parametrize(("sets", "groups"), [
    (['network.profile="wifi-fleet"'], [(0,), (1,), (2,)]),
    (['network.profile="wifi-fleet"', 'trigger.kind="time"'], [(0, 1), (2,)]),
    (['network.profile="lossy-bursty"', 'fleet.robot.r1.trigger="time"'], [(0, 1, 2)]),
    (['trigger.kind="time"'], [(0, 1), (2,)]),  # ideal: every measurement of a sample goes out at once
], ids=["wifi-fleet-event-K1", "wifi-fleet-time-K2", "lossy-mixed-K3", "ideal-time-K2"])
def test_the_fleet_relay_steps_the_in_process_fleets_queue(sets, groups):
    config = fleet_config(3, *sets)
    robots, relay = scripted_fleet(config, groups)
    reference = simulate_fleet(config, SEED)
    for r, (plant, controller, rows) in enumerate(robots):
        expected = reference.robots[r]
        assert len(rows) == config.n_samples
        assert [row[0] for row in rows] == [tuple(q) for q in expected.trace.q]  # every posture, to the bit
        assert [row[2] for row in rows] == [tuple(u) for u in expected.trace.u]
        assert relay.queue.robot_report(r) == expected.links
        assert {"controller": controller.receiver, "plant": plant.receiver} == expected.receivers
    assert relay.queue.channel_report(config.duration) == reference.channels


def test_the_fleet_relay_refuses_a_measurement_out_of_its_step():
    config = fleet_config(2, 'trigger.kind="time"', duration=0.5)
    run = _Run([])
    relay = FleetRelay(run, config, SEED, [(0,), (1,)])
    side = PlantSide(make_plant(config, SEED, 0), config.n_samples)
    side.sample()
    side.finish_interval(lambda *row: None)
    later = side.sample()  # sample 1, while the relay gathers sample 0
    relay.dispatch(relay.keys[0].uplink_tx, encode(Measurement.of(0, 0, later.sample, later.sample.t, 0)))
    assert run.rejections.by_cause["protocol"] == 1
    assert relay.queue.robot_report(0)["uplink"]["rejected"] == 1
    assert relay.held == {}


def test_the_fleet_relay_takes_a_stop_only_from_the_robots_worker_within_its_step():
    config = fleet_config(2, 'trigger.kind="time"', duration=0.5)
    run = _Run([])
    relay = FleetRelay(run, config, SEED, [(0,), (1,)])
    advance = relay.keys[0].advance  # worker 0's, which hosts robot 0 only
    # Step 0: a body can only have stopped at t = 0. Not its robot; later than its step; before the run.
    for forged in (Stopped(1, 0.0), Stopped(0, 0.01), Stopped(0, -0.01)):
        relay.dispatch(advance, encode(forged))
    assert run.rejections.by_cause["protocol"] == 3 and relay.stopped == {}
    relay.dispatch(advance, encode(Stopped(0, 0.0)))
    assert relay.stopped == {0: 0.0}
    relay.dispatch(advance, encode(Stopped(0, 0.0)))  # stopped already
    relay.dispatch(advance, encode(Advance(0, 0, 0.01, 0)))
    relay.dispatch(relay.keys[1].advance, encode(Stopped(1, 0.0)))
    relay.dispatch(advance, encode(Stopped(0, 0.0)))  # after its step, and stopped already
    assert run.rejections.by_cause["protocol"] == 5 and relay.stopped == {0: 0.0, 1: 0.0}


def test_a_measurement_of_a_stopped_robot_is_refused_as_out_of_protocol():
    # A stopped plant sends nothing more, so the measurement or the Stop was forged: counted either way.
    config = fleet_config(2, 'trigger.kind="time"', duration=0.5)
    run = _Run([])
    relay = FleetRelay(run, config, SEED, [(0,), (1,)])
    relay.dispatch(relay.keys[0].advance, encode(Stopped(0, 0.0)))
    side = PlantSide(make_plant(config, SEED, 0), config.n_samples)
    message = side.sample()
    relay.dispatch(relay.keys[0].uplink_tx, encode(Measurement.of(0, 0, message.sample, message.sample.t, 0)))
    assert run.rejections.by_cause["protocol"] == 1
    assert relay.queue.robot_report(0)["uplink"]["rejected"] == 1 and relay.held == {}


# -- the relay's protocol checks, frame by frame ----------------------------------------------
def two_workers(strict: bool = False) -> tuple[_Run, FleetRelay]:
    """A relay over robots 0 and 1, a worker each (time trigger, ideal network), its puts recorded in ``run.sent``."""
    run = _Run([])
    run.edge.secure = strict
    relay = FleetRelay(run, fleet_config(2, 'trigger.kind="time"', duration=0.5), SEED, [(0,), (1,)])
    relay._up_pubs = [run.declare_publisher(k.uplink_rx) for k in relay.keys]
    relay._down_pubs = [run.declare_publisher(k.downlink_rx) for k in relay.keys]
    relay._grant_pubs = [run.declare_publisher(relay.keys[g[0]].grant) for g in relay.groups]
    return run, relay


def causes(run: _Run) -> dict[str, int]:
    return {cause: n for cause, n in run.rejections.by_cause.items() if n}


def measurement_0(relay: FleetRelay, robot: int, seq: int = 0) -> bytes:
    """Robot ``robot``'s sample 0 as its plant puts it, numbered ``seq``."""
    message = PlantSide(make_plant(relay.config.robot_scenario(robot), SEED, robot), relay.n_samples).sample()
    return encode(Measurement.of(robot, seq, message.sample, message.sample.t, 0))


def corrupted(frame: bytes) -> bytes:
    return frame[:-1] + bytes([frame[-1] ^ 1])


def test_the_fleet_relay_waits_for_the_measurements_an_advance_counts():
    """Zenoh may hand the relay an Advance before the measurement it counts (another key): no grant until it comes."""
    run, relay = two_workers()
    relay.dispatch(relay.keys[0].advance, encode(Advance(0, 0, 0.01, 1)))
    relay.dispatch(relay.keys[1].advance, encode(Advance(1, 0, 0.01, 0)))
    assert run.sent == [] and relay.k == 0 and relay.blocked_on == "plant worker 0's measurement 0"
    relay.dispatch(relay.keys[0].uplink_tx, measurement_0(relay, 0))
    assert [key for key, _ in run.sent] == [relay.keys[0].uplink_rx]  # forwarded on the ideal link at once
    assert relay.blocked_on == "robot 0's controller's answer"
    relay.dispatch(relay.keys[0].ack, encode(Ack(0, 0, 0)))
    assert [key for key, _ in run.sent[1:]] == [relay.keys[0].grant, relay.keys[1].grant] and relay.k == 1
    assert causes(run) == {}


@pytest.mark.parametrize("frames", [
    [Advance(1, 0, 0.01, 0)],  # robot 1's on worker 0's key (its head is robot 0)
    [Advance(0, 0, 0.01, 0), Advance(0, 0, 0.01, 1)],  # a second of step 0
    [Advance(0, 0, 0.02, 0)],  # to t_2, not t_1
    [Advance(0, 0, 0.01, -1)],
    [Advance(0, 1, 0.02, 0)],  # of step 1, at step 0
], ids=["another-robot", "twice", "wrong-t-until", "negative-meas-sent", "wrong-step"])
@pytest.mark.parametrize("strict", [False, True], ids=["insecure", "authenticated"])
def test_the_fleet_relay_refuses_an_advance_out_of_its_step(frames, strict):
    """Counted as protocol and ignored (the step as it was); with authentication on, a failure."""
    run, relay = two_workers(strict)
    *taken, forged = frames
    for advance in taken:
        relay.dispatch(relay.keys[0].advance, encode(advance))
    if strict:
        with pytest.raises(ProcessFailure, match=r"^relay: expected worker 0's advance to t = 0\.01 \(robot 0\)"):
            relay.dispatch(relay.keys[0].advance, encode(forged))
    else:
        relay.dispatch(relay.keys[0].advance, encode(forged))
    assert causes(run) == {"protocol": 1}
    assert relay.steps == [taken[0] if taken else None, None] and relay.k == 0


@pytest.mark.parametrize(("t_sim", "taken"), [
    (0.0, False), (0.005, False),  # before t_1: it would have been told at step 0 or 1
    (0.01, True), (0.015, True), (0.02, True),  # finishing [t_1, t_2) or sampling t_2
    (0.025, False),
])
def test_at_step_2_the_fleet_relay_takes_a_stop_only_within_t1_to_t2(t_sim, taken):
    run, relay = two_workers()
    for k in range(2):  # two empty steps (no measurement)
        for w in range(2):
            relay.dispatch(relay.keys[w].advance, encode(Advance(w, k, 0.01 * (k + 1), 0)))
    assert relay.k == 2
    relay.dispatch(relay.keys[0].advance, encode(Stopped(0, t_sim)))
    assert relay.stopped == ({0: t_sim} if taken else {})
    assert causes(run) == ({} if taken else {"protocol": 1})


@pytest.mark.parametrize("seq", [0, 1], ids=["replayed", "renumbered"])
def test_the_fleet_relay_refuses_a_second_measurement_of_a_robot_in_one_step(seq):
    run, relay = two_workers()
    first = measurement_0(relay, 0)
    relay.dispatch(relay.keys[0].uplink_tx, first)
    relay.dispatch(relay.keys[0].uplink_tx, measurement_0(relay, 0, seq))
    assert causes(run) == {"protocol": 1}
    assert relay.queue.robot_report(0)["uplink"]["rejected"] == 1
    assert list(relay.held) == [0] and relay.held[0].frame == first



def command(seq: int) -> bytes:
    """Robot 1's controller's command ``seq``, answering measurement 0 at t = 0."""
    return encode(Command(1, seq, 0, 0, 0.0, 0.0, 0, 0, (0.0, 0.0)))


@pytest.mark.parametrize(("direction", "frame", "cause"), [
    ("uplink", lambda relay: measurement_0(relay, 1, seq=5), "range"),  # measurement 0 is due
    ("uplink", lambda relay: corrupted(measurement_0(relay, 1)), "crc"),
    ("downlink", lambda relay: command(5), "range"),  # command 0 is due
    ("downlink", lambda relay: corrupted(command(0)), "crc"),
    ("downlink", lambda relay: command(0), "protocol"),  # no measurement of robot 1 delivered to answer
], ids=["uplink-range", "uplink-crc", "downlink-range", "downlink-crc", "downlink-protocol"])
@pytest.mark.parametrize("strict", [False, True], ids=["insecure", "authenticated"])
def test_the_fleet_relay_counts_a_refused_frame_by_its_cause_and_on_its_link(direction, frame, cause, strict):
    """With authentication on, a frame out of range or protocol is the robot's own sender out of step: a failure."""
    run, relay = two_workers(strict)
    key = relay.keys[1].uplink_tx if direction == "uplink" else relay.keys[1].downlink_tx
    if strict and cause != "crc":
        with pytest.raises(ProcessFailure, match=r"^relay: expected "):
            relay.dispatch(key, frame(relay))
    else:
        relay.dispatch(key, frame(relay))
    assert causes(run) == {cause: 1}
    assert relay.queue.robot_report(1)[direction]["rejected"] == 1
    assert relay.held == {} and run.sent == []


@pytest.mark.parametrize(("n", "k", "expected"), [
    (5, 2, [(0, 1), (2, 3), (4,)]), (3, 1, [(0,), (1,), (2,)]), (3, 3, [(0, 1, 2)]),
])
def test_robot_groups_are_consecutive(n, k, expected):
    assert robot_groups(n, k) == expected


@pytest.mark.parametrize(("n", "cores", "expected"), [(50, 2, 25), (3, 2, 2), (1, 4, 1), (5, 1, 5)])
def test_the_default_keeps_about_one_worker_per_core(n, cores, expected):
    assert default_per_process(n, cores) == expected


@pytest.mark.parametrize(("args", "exc", "match"), [
    ((0, 1), ConfigError, "expected robots ≥ 1 and K ≥ 1, got 0 and 1"),
    ((3, 0), ConfigError, "expected robots ≥ 1 and K ≥ 1, got 3 and 0"),
    ((3, 7), ConfigError, r"expected at most 3 \(the fleet's robots\), got 7"),
])
def test_bad_groups_are_refused(args, exc, match):
    with pytest.raises(exc, match=match):
        robot_groups(*args)


@pytest.mark.parametrize(("args", "message"), [
    (["--robots", "3", "--clock", "realtime", "--profile", "wifi-fleet"], "expected no contention channel"),
    (["--robots", "3", "--robots-per-process", "0"], "--robots-per-process"),
])
@pytest.mark.parametrize("command", [["run"], ["start", "--run-id", "x", "--connect", "tcp/127.0.0.1:9"]],
                         ids=["run", "start"])
@pytest.mark.slow
def test_run_refuses_what_a_fleet_cannot_do(command, args, message, tmp_path):
    result = subprocess.run([sys.executable, "-m", "ncs.cli.app", *command, *args, "--duration", "1", "--out",
                             str(tmp_path / "x")], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("fleet", [[], ["--robots", "3"]], ids=["single", "fleet"])
@pytest.mark.parametrize("existing", [False, True], ids=["new-dir", "existing-dir"])
@pytest.mark.slow
def test_a_start_whose_processes_never_come_keeps_nothing_and_can_be_given_again(fleet, existing, tmp_path):
    """No process answers: ncs start gives up after --wait, says so, and leaves the directory as it found it
    (a failed status there would refuse the same command once the processes are up)."""
    out = tmp_path / "run"
    if existing:
        out.mkdir()
        (out / "notes.txt").write_text("mine\n")
    command = [sys.executable, "-m", "ncs.cli.app", "start", "--run-id", "nobody", "--insecure", "--connect",
               f"tcp/127.0.0.1:{free_port()}", "--wait", "1", "--out", str(out), *fleet]
    for _ in range(2):
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
        assert result.returncode == 1, result.stderr
        assert "error: timed out after 1 s waiting for every process to be ready" in result.stderr
        assert f"the run never started, so ncs start took back what it wrote in {out}" in result.stderr
        assert "Traceback" not in result.stderr
        if existing:
            assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
        else:
            assert not out.exists()


def _start_nobody(out: Path, *args: str, wait: str = "1") -> list[str]:
    return [sys.executable, "-m", "ncs.cli.app", "start", "--run-id", "nobody", "--insecure", "--connect",
            f"tcp/127.0.0.1:{free_port()}", "--wait", wait, "--out", str(out), *args]


@pytest.mark.slow
def test_a_start_that_never_starts_takes_back_only_its_own_files(tmp_path):
    """What others write into the run directory meanwhile stays (a hand-started process's log, a user's
    file); with --force, the collected run it would have replaced comes back as it was."""
    out = tmp_path / "run"
    out.mkdir()
    collected = {"summary.json": b'{"old": 1}', "status.json": b'{"state": "finished"}', "trace.csv": b"t\r\n0.0\r\n",
                 "config.toml": b"seed = 0\n", "controller_log.csv": b"meas_seq\r\n"}
    for name, data in collected.items():
        (out / name).write_bytes(data)
    child = subprocess.Popen(_start_nobody(out, "--force", wait="4"), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    time.sleep(2.5)  # meanwhile (before or after ncs start looks: kept either way)
    log = b"a hand-started plant's log\n"
    (out / "plant.log").write_bytes(log)
    _, stderr = child.communicate(timeout=120)
    assert child.returncode == 1, stderr
    assert f"the run never started, so ncs start took back what it wrote in {out}" in stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == {**collected, "plant.log": log}


@pytest.mark.slow
def test_ctrl_c_before_the_start_keeps_nothing_and_exits_130(tmp_path):
    out = tmp_path / "run"
    child = subprocess.Popen(_start_nobody(out, wait="60"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not out.exists() and time.monotonic() < deadline:  # it is waiting once its directory is there
        time.sleep(0.05)
    time.sleep(1.5)  # into its wait for the processes
    child.send_signal(signal.SIGINT)
    _, stderr = child.communicate(timeout=60)
    assert child.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == ("error: interrupted by signal 2 (SIGINT, Ctrl-C): before the run "
                                               f"started; ncs start took back what it wrote in {out}")
    assert not out.exists()


# -- through real processes ---------------------------------------------------------------------
def distributed_fleet(config, out: Path, per_process: int | None) -> tuple[dict, list[dict[str, str]]]:
    request = RunRequest(config, SEED, "lockstep", out, ZenohOptions(), timeout_s=120.0)
    summary = run_distributed(request, orchestrator=FleetOrchestrator(request, per_process))
    relay = json.loads((out / "relay_report.json").read_text())
    digests = []
    for r, record in enumerate(summary["robots"]):
        folder = robot_dir(out, r)
        scenario = config.robot_scenario(r)
        trace = merge_trace(read_csv(folder / "plant_trace.csv"), read_csv(folder / "controller_log.csv"), scenario)
        digests.append({**golden.trace_digests(trace), "links": golden.counter_digest(relay["robots"][str(r)]["links"]),
                        "receivers": json.dumps(record["receivers"], sort_keys=True)})
    return summary, digests


CASES = [
    (1, ['network.profile="wifi-fleet"', 'trigger.kind="lambda"']),
    (2, ['network.profile="wifi-fleet"', 'trigger.kind="time"']),
    (2, ['network.profile="wifi-fleet"', 'trigger.kind="event"', 'fleet.robot.r1.trigger="time"']),
    (3, ['network.profile="lossy-bursty"', 'trigger.kind="event"']),
    (2, ['network.profile="ideal"', 'trigger.kind="time"']),
    (2, ['network.profile="ideal"', 'trigger.kind="event"']),
    (1, ['network.delay="30ms"', 'network.jitter="10ms"', 'trigger.kind="event"']),
]


@pytest.mark.integration
@pytest.mark.lockstep
def test_plant_workers_that_integrate_their_robots_together_are_the_in_process_fleet_bit_for_bit(tmp_path):
    """25 robots a worker, as 50 have on 2 cores: enough of one form for the batched integration
    (plant.batch.MIN_BATCH; robot 0 tracks the ellipse unplaced, the others share a form)."""
    config = fleet_config(50, 'network.profile="lossy-bursty"', 'trigger.kind="event"', duration=0.5)
    _, digests = distributed_fleet(config, tmp_path / "run", 25)
    assert digests == in_process_digests(config)
    reports = [json.loads(path.read_text()) for path in sorted((tmp_path / "run").glob("plant-w*_report.json"))]
    assert [report["batched_integration"] for report in reports] == [True, True]


@pytest.mark.integration
@pytest.mark.lockstep
@pytest.mark.parametrize(("per_process", "sets"), CASES,
                         ids=["K1-wifi-fleet-lambda", "K2-wifi-fleet-time", "K2-wifi-fleet-mixed", "K3-lossy-event",
                              "K2-ideal-time", "K2-ideal-event", "K1-delayed-event"])
def test_a_lockstep_fleet_run_is_the_in_process_fleet_bit_for_bit(per_process, sets, tmp_path):
    config = fleet_config(3, *sets)
    _, digests = distributed_fleet(config, tmp_path / "run", per_process)
    assert digests == in_process_digests(config)
    reference = simulate_fleet(config, SEED)
    relay = json.loads((tmp_path / "run" / "relay_report.json").read_text())
    assert relay["channels"] == json.loads(json.dumps(reference.channels))


def test_a_worker_number_is_taken_exactly_when_some_k_gives_it_that_group():
    """check_worker against its definition: worker i of K hosts robot_groups(N, K)[i] (every group of
    every fleet up to 8 robots, every worker number)."""
    import itertools

    for n in range(1, 9):
        hosts: dict[tuple[int, ...], set[int]] = {}
        for k in range(1, n + 1):
            for worker, group in enumerate(robot_groups(n, k)):
                hosts.setdefault(group, set()).add(worker)
        for size in range(1, n + 1):
            for group in itertools.combinations(range(n), size):
                for worker in range(n + 1):
                    try:
                        check_worker(group, worker, n)
                        taken = True
                    except ConfigError:
                        taken = False
                    assert taken == (worker in hosts.get(group, set())), (n, group, worker)


@pytest.mark.integration
@pytest.mark.lockstep
def test_run_and_simulate_run_a_single_robots_override_alike(tmp_path):
    """[fleet.robot.r0] of a one-robot scenario file: run ignored it, simulate applied it, both named the
    scenario's own trigger (found by a careless-input helper)."""
    toml = tmp_path / "r0.toml"
    toml.write_text('duration = 1.0\n[fleet.robot.r0]\ntrigger = "time"\n[fleet.robot.r0.network]\nloss = 0.5\n')
    runs = {command: json.loads(invoke_ok(command, "--config", toml, "--json", "--out", tmp_path / command).stdout)
            for command in ("simulate", "run")}
    uplinks = [runs["simulate"]["links"]["uplink"]["emulator"], runs["run"]["links"]["uplink"]["relay"]]
    for summary, uplink in zip(runs.values(), uplinks, strict=True):
        assert summary["trigger"] == "time" and summary["n_updates"] == 101  # every sample of 1 s
        assert 0 < uplink["dropped"] < 101  # about half of them lost, as the override says
    assert [(u["sent"], u["delivered"], u["dropped"]) for u in uplinks] == [(101, uplinks[0]["delivered"],
                                                                             uplinks[0]["dropped"])] * 2


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_fleet_too_large_for_one_status_frame_runs_and_is_counted_per_robot(tmp_path):
    """500 robots: the monitor's counts (about 150 B a robot) outgrow a 64-KiB status frame, and the
    relay and the monitor more than 256 keys each (both once ended the run)."""
    text = invoke_ok("run", "--robots", "500", "--robots-per-process", "250", "--duration", "0.1", "--json",
                     "--out", str(tmp_path / "fleet")).stdout
    robots = json.loads(text)["robots"]
    assert len(robots) == 500
    for record in robots:
        for direction in ("uplink", "downlink"):
            assert record["monitor"][direction]["sent"] == record[direction]["sent"] > 0


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_fleet_runs_json_and_directory_are_the_in_process_fleets(tmp_path):
    out = tmp_path / "fleet"
    text = invoke_ok("run", "--robots", "3", "--robots-per-process", "2", "--duration", "2", "--profile",
                     "wifi-fleet", "--seed", str(SEED), "--json", "--out", str(out)).stdout
    payload = json.loads(text)
    summary = parse_summary(json.loads((out / "summary.json").read_text()))
    assert isinstance(summary, FleetSummary) and summary.clock == "lockstep"
    assert [r["robot"] for r in payload["robots"]] == [0, 1, 2]
    reference = simulate_fleet(fleet_config(3, 'network.profile="wifi-fleet"'), SEED)
    for record, expected in zip(payload["robots"], reference.robots, strict=True):
        for direction in ("uplink", "downlink"):
            relay, monitor = record[direction], record["monitor"][direction]
            assert relay["sent"] == expected.links[direction]["sent"] == monitor["sent"]
            assert relay["delivered"] == expected.links[direction]["delivered"] == monitor["delivered"]
            assert monitor["dropped"] == monitor["sent"] - monitor["delivered"]
    assert set(payload["channel"]) == set(reference.channels)
    assert payload["fleet"]["robots"] == 3
    in_process = simulate_fleet_to_dir(fleet_config(3, 'network.profile="wifi-fleet"'), SEED, tmp_path / "ref")[1]
    for r in range(3):
        # Each robot's trace.csv (written by its controller worker) is the in-process fleet's, byte for byte.
        written = (out / "robots" / f"r{r}" / "trace.csv").read_bytes()
        assert written == (tmp_path / "ref" / "robots" / f"r{r}" / "trace.csv").read_bytes()
        assert (out / "robots" / f"r{r}" / "config.toml").is_file()
        for figure in ("n_updates", "iae_ss", "iac_ss", "in_ultimate_set", "ultimate_set_violation"):
            assert payload["robots"][r][figure] == in_process["robots"][r][figure]
    assert payload["fleet"]["mean"] == in_process["fleet"]["mean"]
    shown = invoke_ok("show", str(out)).stdout
    # Its results are per robot: ncs show prints the robots' table and the fleet's line, as ncs run does.
    assert f"fleet: N_up {payload['fleet']['total']['n_updates']} in all" in shown
    assert "(ncs show" not in shown  # it is what ncs show printed
    assert all(f"│ r{r} " in shown for r in range(3)) and re.search(r"network\s*│\s*│\s*wifi-fleet", shown)
    listed = invoke_ok("ls", str(tmp_path)).stdout
    assert "fleet" in listed


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_fleet_of_one_stays_the_single_robot_run(tmp_path):
    case = ("lambda", "cl_smc", "wifi-good")
    assert golden.distributed(*case, tmp_path / "run") == golden.in_process(*case)


@pytest.mark.integration
@pytest.mark.lockstep
def test_compare_robots_compares_two_fleets_on_the_wire(tmp_path):
    out = tmp_path / "cmp"
    payload = json.loads(invoke_ok("compare", "--robots", "2", "--duration", "2", "--profile", "wifi-fleet",
                                   "--json", "--out", str(out)).stdout)
    sent = {kind: sum(r["monitor"][d]["sent"] for r in payload[kind]["robots"] for d in ("uplink", "downlink"))
            for kind in ("event", "time")}
    assert payload["event"]["kind"] == payload["time"]["kind"] == "fleet"
    assert sent["time"] == payload["time"]["fleet"]["total"]["sent"]["total"]
    assert payload["reduction"] == pytest.approx(1.0 - sent["event"] / sent["time"], rel=1e-12, abs=0.0)
    assert (out / "event" / "robots" / "r1" / "trace.csv").is_file()
    shown = json.loads(invoke_ok("show", str(out), "--json").stdout)
    n_up = {kind: sum(r["n_updates"] for r in payload[kind]["robots"]) for kind in ("event", "time")}
    assert shown["update_reduction"] == pytest.approx(1.0 - n_up["event"] / n_up["time"], rel=1e-12, abs=0.0)


@pytest.mark.integration
def test_a_realtime_fleet_reports_each_robots_timing_and_the_worst(tmp_path):
    payload = json.loads(invoke_ok("run", "--robots", "3", "--clock", "realtime", "--duration", "2", "--json",
                                   "--out", str(tmp_path / "rt")).stdout)
    assert payload["clock"] == "realtime"
    for record in payload["robots"]:
        assert record["tick_lateness_ms"]["n"] == payload["n_samples"]
        assert record["latency_ms"]["n"] >= 1
        assert record["monitor"]["uplink"]["sent"] == record["uplink"]["sent"]
        # The relay stops counting at the stop; the monitor, counting until every writer is done, may
        # see one more command: the answer to a measurement sent at the last sample.
        assert 0 <= record["monitor"]["downlink"]["sent"] - record["downlink"]["sent"] <= 1
        # ... which the relay, its report taken, no longer forwards: what the monitor saw delivered,
        # the relay counted.
        for direction in ("uplink", "downlink"):
            assert record["monitor"][direction]["delivered"] == record[direction]["delivered"], record
    drain = json.loads((tmp_path / "rt" / "monitor_report.json").read_text())["drain"]
    workers = len(robot_groups(3, default_per_process(3)))
    assert drain["ended"] in ("done", "gone") and len(drain["writers"]) == 2 * workers + 1, drain
    timing = payload["fleet"]["timing"]
    worst = max(payload["robots"], key=lambda r: r["tick_lateness_ms"]["p99"])
    assert timing["tick_lateness_ms"]["robot"] == worst["robot"]
    assert timing["tick_lateness_ms"]["p99"] == worst["tick_lateness_ms"]["p99"]
    assert timing["kept_up"] is (worst["tick_lateness_ms"]["p99"] <= 1e3 * payload["dt"])


@pytest.mark.integration
@pytest.mark.lockstep
@pytest.mark.parametrize(("per_process", "profile", "duration"),
                         [(1, "wifi-fleet", 10.0), (2, "lossy-bursty", 10.0), (3, "ideal", 7.52)],
                         ids=["K1-wifi-fleet", "K2-lossy-bursty", "K3-ideal-at-the-last-sample"])
def test_a_diverging_robot_stops_and_the_fleet_goes_on_as_in_process(per_process, profile, duration, tmp_path):
    # Robot 1's 0.5 s delay each way loses it near t = 7 s (on the ideal network at 7.52 s, the last
    # sample of a 7.52-s run); with K = 1 its worker has no robot left and must keep stepping, since
    # the shared channel still carries what is in flight to it.
    config = fleet_config(3, f'network.profile="{profile}"', 'fleet.robot.r1.network.delay="0.5s"', duration=duration)
    summary, _ = distributed_fleet(config, tmp_path / "run", per_process)
    reference, in_process = simulate_fleet_to_dir(config, SEED, tmp_path / "ref")
    assert list(reference.diverged) == [1]
    assert [r["diverged_at_s"] for r in summary["robots"]] == [None, reference.diverged[1][0], None]
    for r in range(3):
        written = (tmp_path / "run" / "robots" / f"r{r}" / "trace.csv").read_bytes()
        assert written == (tmp_path / "ref" / "robots" / f"r{r}" / "trace.csv").read_bytes()
        for figure in ("n_updates", "iae_ss", "iac_ss", "in_ultimate_set", "uplink", "downlink", "receivers"):
            assert summary["robots"][r][figure] == json.loads(json.dumps(in_process["robots"][r][figure]))
    assert summary["fleet"]["worst"] == in_process["fleet"]["worst"]
    assert summary["fleet"]["diverged"] == 1
    relay = json.loads((tmp_path / "run" / "relay_report.json").read_text())
    assert relay["channels"] == json.loads(json.dumps(reference.channels))
    assert relay["stopped"] == {"1": reference.diverged[1][0]}


@pytest.mark.integration
def test_a_realtime_fleet_goes_on_past_a_diverging_robot_and_watches_it_no_more(tmp_path):
    # Its last measurements are implausible and go unanswered: were the stopped robot still watched,
    # --on-fault fail would end the run 1.5 s after it stopped (its worker stays up to the end; its
    # round trip is 1 s).
    payload = json.loads(invoke_ok("run", "--robots", "3", "--robots-per-process", "1", "--clock", "realtime",
                                   "--duration", "11", "--set", 'fleet.robot.r1.network.delay="0.5s"',
                                   "--fault-deadline", "1.5", "--on-fault", "fail", "--json",
                                   "--out", str(tmp_path / "rt")).stdout)
    robots = payload["robots"]
    assert robots[1]["diverged_at_s"] is not None and 6.0 < robots[1]["diverged_at_s"] < 9.0
    assert robots[0]["diverged_at_s"] is None and robots[2]["diverged_at_s"] is None
    assert robots[0]["tick_lateness_ms"]["n"] == payload["n_samples"]
    assert payload["fleet"]["diverged"] == 1 and payload["fleet"]["worst"]["robot"] == 1
    # Its worker took in every command still sent to it after it stopped.
    assert robots[1]["receivers"]["plant"]["received"] == robots[1]["downlink"]["delivered"]
