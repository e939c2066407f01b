"""Every receiver survives anything on any key: 10,000 malformed frames per key, none escapes.

Each process's handler is driven through a stand-in for its Zenoh runtime (the same
:class:`~ncs.runtime.edge.Edge` in front as in a real process), without authentication, so
that every frame reaches the handler, and with it, where every frame must stop at the edge.
Whatever comes, no exception leaves a handler, no process records a failure, and every
frame is counted exactly once: refused under its cause, or taken as a valid message.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import pytest

from ncs.config.loading import load_config
from ncs.core.errors import WireError
from ncs.loop.tracefile import PLANT_COLUMNS, IncrementalCsv
from ncs.network.auth import RunSecret, Signer
from ncs.network.keys import RunKeys
from ncs.network.wire import (
    Ack,
    Advance,
    Command,
    Control,
    Grant,
    Measurement,
    Status,
    decode,
    encode,
)
from ncs.runtime.controller import ControllerProcess
from ncs.runtime.edge import Edge, Rejections
from ncs.runtime.monitor import DRAIN_S, PEERS, DataPlaneCounter, WritersDone
from ncs.runtime.plant import PlantProcess
from ncs.runtime.process import ProcessRuntime
from ncs.runtime.relay import RelayProcess, build_links
from ncs.runtime.session import ZenohOptions
from ncs.runtime.supervisor import Orchestrator, RunRequest
from tests.fuzz_frames import malformed

N = 10_000
CONFIG = load_config(None, ["duration=1.0", 'trigger.kind="time"'])
KEYS = RunKeys("fuzz")
ROBOT = KEYS.robot(0)
WALL = 1_797_000_000_000_000_000
VALID = {
    ROBOT.uplink_tx: Measurement(0, 0, 0, 0.0, 0.0, WALL, (0.1, -0.2, 0.3), (0.0, 0.5, -0.5), True, 0.4, 0.1, 0.0,
                                 (0.3, -0.2)),
    ROBOT.downlink_tx: Command(0, 0, 0, 0, 0.0, 0.0, WALL, WALL, (0.5, -1.0)),
    ROBOT.ack: Ack(0, -1, 0),
    ROBOT.advance: Advance(0, 0, 0.01, 0),
    ROBOT.grant: Grant(0, 0.01, math.inf, 0),
    KEYS.command: Control("start", WALL),
    KEYS.status("relay"): Status("relay", "ready", 4242, "", {"k": 1}),
}
VALID[ROBOT.uplink_rx] = VALID[ROBOT.uplink_tx]
VALID[ROBOT.downlink_rx] = VALID[ROBOT.downlink_tx]


class Publisher:
    def __init__(self, key: str, sent: list) -> None:
        self.key, self.sent = key, sent

    def put(self, frame: bytes) -> None:
        self.sent.append((self.key, frame))


class StandIn:
    """What a process shell uses of its runtime: keys, edge, rejections, publishers."""

    def __init__(self, role: str, secret: RunSecret | None = None) -> None:
        self.keys = KEYS
        self.rejections = Rejections(KEYS)
        self.edge = Edge(secret, KEYS, role, self.rejections)
        self.sent: list = []
        self.stopped = False

    def declare_publisher(self, key: str) -> Publisher:
        return Publisher(key, self.sent)

    def status(self, *args, **kwargs) -> None:
        pass

    def next_message(self, timeout: float):
        return None


def flood(runtime: StandIn, key: str, handler, n: int = N) -> Counter:
    """Put ``n`` malformed frames on ``key`` through the edge into ``handler``; the causes decode gives."""
    expected: Counter = Counter()
    kind = type(VALID[key])
    for frame in malformed(VALID[key], n, seed=hash(key) % 1000):
        try:
            decode(frame, kind)
            expected["valid"] += 1
        except WireError as exc:
            expected[exc.cause] += 1
        if runtime.edge.admit(key, len(frame), frame, None):
            handler(key, frame)
    return expected


def assert_counted(runtime: StandIn, key: str, expected: Counter, taken: int) -> None:
    """Every frame refused under its decoder's cause, or taken (or refused as implausible) when valid."""
    got = runtime.rejections.report()["by_key"].get(key[len(KEYS.root) + 1:], {})
    for cause, n in expected.items():
        if cause != "valid":
            assert got.get(cause, 0) >= n, (cause, got, expected)
    assert sum(got.values()) + taken == sum(expected.values()), (got, expected, taken)


def test_the_generator_makes_every_kind_of_bad_frame() -> None:
    causes = Counter()
    for frame in malformed(VALID[ROBOT.uplink_tx], 1200):
        try:
            decode(frame, Measurement)
            causes["valid"] += 1
        except WireError as exc:
            causes[exc.cause] += 1
    assert {"size", "crc", "decode", "schema", "range"} <= set(causes)
    assert causes["valid"] < 0.1 * 1200  # a few bit flips make another valid frame: forged, not malformed


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
@pytest.mark.slow
def test_the_relay_survives_anything_on_its_keys(clock: str) -> None:
    runtime = StandIn("relay")
    relay = RelayProcess(runtime, build_links(CONFIG, 0), clock, CONFIG.dt, 0, CONFIG.n_samples)
    relay._up_pub = relay._down_pub = relay._grant_pub = runtime.declare_publisher("out")
    relay.t0_ns = WALL
    for key in (ROBOT.uplink_tx, ROBOT.downlink_tx, ROBOT.ack, ROBOT.advance):
        expected = flood(runtime, key, relay.on_message)
        assert relay.failure is None
        taken = {ROBOT.uplink_tx: relay._next_seq["uplink"], ROBOT.downlink_tx: relay._next_seq["downlink"]}
        if key in taken:
            assert_counted(runtime, key, expected, taken[key])
    if relay.scheduler is not None:
        relay.scheduler.close()


def test_the_controller_survives_anything_on_its_key() -> None:
    runtime = StandIn("controller")
    controller = ControllerProcess(CONFIG, runtime, "lockstep")
    controller._cmd_pub = controller._ack_pub = runtime.declare_publisher("out")
    controller.log = SimpleNamespace(write=lambda row, t=None: None)
    expected = flood(runtime, ROBOT.uplink_rx, controller.on_measurement)
    assert controller.failure is None
    assert_counted(runtime, ROBOT.uplink_rx, expected, controller.side.receiver["received"])
    # In lockstep every frame that passed the edge is answered (a command or an Ack), so the relay never stalls.
    assert len(runtime.sent) == runtime.edge.admitted


@pytest.mark.slow
def test_the_plant_survives_anything_on_its_keys(tmp_path: Path) -> None:
    runtime = StandIn("plant")
    plant = PlantProcess(CONFIG, 0, 0, runtime, tmp_path)
    plant._meas_pub = plant._adv_pub = runtime.declare_publisher("out")
    with IncrementalCsv(tmp_path / "plant_trace.csv", PLANT_COLUMNS) as trace:
        plant._start_body(trace)
        with plant.lock:
            plant._resume()  # samples t_0 and sends its measurement: now it waits for a grant
        for key in (ROBOT.downlink_rx, ROBOT.grant):
            expected = flood(runtime, key, plant.on_message)
            assert plant.failure is None
            if key == ROBOT.downlink_rx:
                assert_counted(runtime, key, expected, plant.side.receiver["received"])
        for i, frame in enumerate(malformed(VALID[ROBOT.downlink_rx], N)):  # the realtime path
            plant._on_command(frame, WALL + i, 0.001)
    assert plant.failure is None


def test_every_process_survives_anything_on_the_command_key() -> None:
    runtime = SimpleNamespace(keys=KEYS, rejections=Rejections(KEYS), started_at_ns=None, stopped=False, role="plant")
    handle = ProcessRuntime.handle_control.__get__(runtime)
    expected = Counter()
    for frame in malformed(Control("start", WALL), N):
        try:
            decode(frame, Control)
            expected["valid"] += 1
        except WireError as exc:
            expected[exc.cause] += 1
        handle(frame)
    assert runtime.started_at_ns is None  # no start in range among them: a start an hour ahead is refused too
    got = runtime.rejections.report()
    assert got["total"] == N - (1 if runtime.stopped else 0)


@pytest.mark.slow
def test_the_orchestrator_survives_anything_on_the_status_keys(tmp_path: Path) -> None:
    orchestrator = Orchestrator(RunRequest(CONFIG, 0, "lockstep", tmp_path, ZenohOptions(insecure=True)))
    orchestrator.keys = KEYS
    orchestrator.edge = Edge(None, KEYS, "orchestrator")
    orchestrator.children = {role: SimpleNamespace(pid=4242, poll=lambda: None)
                             for role in ("relay", "controller", "monitor", "plant")}
    refused = 0
    for role in ("relay", "plant"):
        key = KEYS.status(role)
        for frame in malformed(Status(role, "running", 4242, "", {"k": 1}), N):
            try:
                decode(frame, Status)
            except WireError:
                refused += 1
            if orchestrator.edge.admit(key, len(frame), frame, None):
                orchestrator._inbox.append((key, frame))
            orchestrator._drain()
    # Every malformed one refused; the rest are bit flips that left a valid status of the same role
    # and pid (unauthenticated, nothing tells them from the real one: they update its status).
    assert orchestrator.edge.rejections.total >= refused > 2 * N * 0.95
    # What it refused goes into the summary's processes, beside the processes' own reports.
    orchestrator.reports["relay"] = {"rejected": {"total": 0}}
    reports = orchestrator.process_reports()
    assert reports["relay"] == {"rejected": {"total": 0}}
    assert reports["orchestrator"]["rejected"]["total"] == orchestrator.edge.rejections.total


def test_the_monitor_counts_apart_whatever_is_not_authenticated() -> None:
    secret = RunSecret.generate()
    runtime = StandIn("monitor", secret)
    counter = DataPlaneCounter()
    real = Signer(secret, ROBOT.uplink_tx, "plant", time.time_ns)
    frame = encode(VALID[ROBOT.uplink_tx])
    samples = [(ROBOT.uplink_tx, frame, real.sign(frame)) for _ in range(50)]
    samples += [(ROBOT.uplink_tx, junk, None) for junk in malformed(VALID[ROBOT.uplink_tx], N)]
    samples += [(ROBOT.downlink_rx, frame, real.sign(frame))]  # a plant's frame moved to the relay's key
    samples += samples[:10]  # replays
    for key, payload, attachment in samples:
        if runtime.edge.admit(key, len(payload), payload, attachment):
            counter.on_sample(SimpleNamespace(key_expr=key, payload=payload))
    assert counter.report() == {"r0/uplink/tx": {"messages": 50, "bytes": 50 * len(frame)}}
    got = runtime.rejections.report()
    assert got["replay"] == 10 and got["key"] == 1 and got["auth"] + got["size"] == N


def test_without_authentication_the_monitor_counts_on_tx_keys_only_what_decodes() -> None:
    """--insecure: the edge checks sizes only, so the monitor's own check is all that keeps an
    outsider's junk out of the plant's and the controller's sent counts."""
    rejections = Rejections(KEYS)
    counter = DataPlaneCounter(rejections)
    measurement, command = encode(VALID[ROBOT.uplink_tx]), encode(VALID[ROBOT.downlink_tx])
    junk = [bytes(7), measurement[:-1], measurement[:-4] + bytes(4), encode(VALID[ROBOT.ack]), b"\xff" * 40]
    samples = [(ROBOT.uplink_tx, measurement)] * 50 + [(ROBOT.uplink_tx, frame) for frame in junk * 20]
    samples += [(ROBOT.downlink_tx, measurement), (ROBOT.downlink_tx, command)]  # a measurement is no command
    samples += [(ROBOT.downlink_rx, bytes(7))]  # delivered: the relay's corruption looks like this
    for key, payload in samples:
        counter.on_sample(SimpleNamespace(key_expr=key, payload=payload))
    assert counter.report() == {"r0/uplink/tx": {"messages": 50, "bytes": 50 * len(measurement)},
                                "r0/downlink/tx": {"messages": 1, "bytes": len(command)},
                                "r0/downlink/rx": {"messages": 1, "bytes": 7}}
    # Four of the five junk frames fail their checksum; an ack, and the measurement on the downlink, their kind.
    assert {cause: n for cause, n in rejections.by_cause.items() if n} == {"crc": 80, "schema": 21}


def _done(role: str, state: str = "done") -> bytes:
    return encode(Status(role, state, 4242, "", {}))


@pytest.mark.parametrize(("statuses", "all_in"), [
    ([(KEYS.status(r), _done(r)) for r in PEERS], True),
    ([(KEYS.status(r), _done(r)) for r in PEERS[:-1]], False),  # one writer still going
    ([(KEYS.status(r), _done(r, "ready" if r == "relay" else "done")) for r in PEERS], False),
    ([(KEYS.status(r), _done(r, "running" if r == "plant" else "done")) for r in PEERS], False),
    # The relay's key saying the plant is done stands for neither.
    ([(KEYS.status("relay"), _done("plant"))] + [(KEYS.status(r), _done(r)) for r in PEERS if r != "plant"],
     False),
    ([(KEYS.status(r), _done(r)) for r in PEERS] + [(KEYS.status("relay"), b"\x00junk")], True),
    ([(KEYS.status("monitor"), _done("monitor"))], False),  # not a writer
])
def test_the_monitor_ends_its_count_only_once_every_writer_said_done_on_its_own_key(statuses, all_in: bool) -> None:
    rejections = Rejections(KEYS)
    done = WritersDone(KEYS, PEERS, rejections)
    for key, payload in statuses:
        done.on_status(key, payload)
    assert (done.ending(0.0) == "done") is all_in
    assert rejections.total == sum(1 for _, payload in statuses if payload == b"\x00junk")


def test_a_monitor_that_knows_no_writers_keeps_to_the_quiet_rule() -> None:
    done = WritersDone(KEYS, None, Rejections(KEYS))
    for role in PEERS:
        done.on_status(KEYS.status(role), _done(role))
    assert done.ending(0.0) is None
    assert done.ending(0.0) is None and done.ending(0.9 * DRAIN_S) is None
    assert done.ending(DRAIN_S) == done.ending(10.0) == "quiet"


def test_a_monitor_that_knows_its_writers_waits_for_the_last_however_quiet_the_traffic() -> None:
    """A writer held up by a busy CPU is quiet, then puts its last frames: they must still be counted."""
    done = WritersDone(KEYS, PEERS, Rejections(KEYS))
    for role in PEERS[:-1]:
        done.on_status(KEYS.status(role), _done(role))
    assert done.ending(0.0) is None and done.ending(10 * DRAIN_S) is None
    done.on_status(KEYS.status(PEERS[-1]), _done(PEERS[-1]))
    assert done.ending(0.0) == "done"


def test_a_writer_that_is_gone_ends_the_count_only_once_the_traffic_is_quiet() -> None:
    """A killed writer never says "done"; its token vanishes instead. But a token's withdrawal may
    overtake its process's last frames (and anyone may withdraw a token): quiet must follow."""
    done = WritersDone(KEYS, PEERS, Rejections(KEYS))
    plant, *others = PEERS
    for role in others:
        done.on_status(KEYS.status(role), _done(role))
    done.on_peer(plant, True)  # its token appearing says nothing about the end
    done.on_peer("monitor", False)  # nor does a process that writes no data
    assert done.ending(10 * DRAIN_S) is None
    done.on_peer(plant, False)
    assert done.ending(0.0) is None and done.ending(0.9 * DRAIN_S) is None
    assert done.ending(DRAIN_S) == "gone"
    done.on_peer(plant, True)  # back (a client that reconnected): waited for again
    assert done.ending(10 * DRAIN_S) is None
    done.on_status(KEYS.status(plant), _done(plant))
    assert done.ending(0.0) == "done"


def test_one_writer_gone_ends_no_count_while_another_has_not_said_done() -> None:
    """"gone" ends the count only when every writer that did not say done is gone: the relay done
    and the plant killed leave the controller, still running, to be counted."""
    done = WritersDone(KEYS, ("plant", "controller", "relay"), Rejections(KEYS))
    done.on_status(KEYS.status("relay"), _done("relay"))
    done.on_peer("plant", False)
    assert done.ending(10 * DRAIN_S) is None
    done.on_peer("controller", False)
    assert done.ending(DRAIN_S) == "gone"


def test_a_bad_status_is_counted_by_its_own_cause() -> None:
    rejections = Rejections(KEYS)
    done = WritersDone(KEYS, ("plant",), rejections)
    flipped = bytearray(_done("plant"))
    flipped[-1] ^= 1  # in its checksum
    done.on_status(KEYS.status("plant"), bytes(flipped))
    done.on_status(KEYS.status("plant"), _done("plant")[:3])  # no longer than a checksum
    assert {cause: n for cause, n in rejections.by_cause.items() if n} == {"crc": 1, "size": 1}
    assert done.ending(0.0) is None


def test_each_counted_frame_restarts_the_quiet(monkeypatch) -> None:
    """The quiet rule reads the time of the last counted frame: each one must set it."""
    import ncs.runtime.monitor as monitor

    counter = DataPlaneCounter()
    monkeypatch.setattr(monitor.time, "monotonic_ns", lambda: 123_456_789)
    counter.on_sample(SimpleNamespace(key_expr=ROBOT.uplink_tx, payload=b"x" * 40))
    assert counter.last_ns == 123_456_789


def test_every_writer_gone_and_none_done_still_waits_for_quiet() -> None:
    done = WritersDone(KEYS, PEERS, Rejections(KEYS))
    for role in PEERS:
        done.on_peer(role, False)
    assert done.ending(0.0) is None and done.ending(DRAIN_S) == "gone"


def test_a_fleets_monitor_finds_its_workers_by_their_tokens() -> None:
    """``ncs fleet-monitor`` is not told K: every live process named as a worker is waited for, and the relay."""
    from ncs.network.keys import is_worker_name, worker_name

    done = WritersDone(KEYS, ("relay",), Rejections(KEYS), discover=is_worker_name)
    workers = [worker_name(side, w) for side in ("plant", "controller") for w in range(3)]
    for name in [*workers, "monitor", "relay", "orchestrator"]:
        done.on_peer(name, True)
    assert done.writers == {*workers, "relay"}
    for name in ["relay", *workers[:-1]]:
        done.on_status(KEYS.status(name), _done(name))
        assert done.ending(10 * DRAIN_S) is None
    done.on_status(KEYS.status(workers[-1]), _done(workers[-1]))
    assert done.ending(0.0) == "done"


def test_an_outsiders_tokens_add_a_bounded_number_of_writers() -> None:
    from ncs.network.keys import is_worker_name
    from ncs.runtime.monitor import MAX_WRITERS

    done = WritersDone(KEYS, ("relay",), Rejections(KEYS), discover=is_worker_name)
    for w in range(MAX_WRITERS + 500):
        done.on_peer(f"plant-w{w}", True)
    for name in ("plant-w01", "plant-w", "relay-w0", "plant-w1234567"):  # not a worker's name
        done.on_peer(name, True)
    assert len(done.writers) == MAX_WRITERS and "plant-w0" in done.writers


@pytest.mark.parametrize("key", sorted(VALID))
def test_with_authentication_nothing_malformed_passes_the_edge(key: str) -> None:
    runtime = StandIn("relay", RunSecret.generate())
    passed = sum(runtime.edge.admit(key, len(frame), frame, attachment)
                 for frame, attachment in zip(malformed(VALID[key], N), _attachments(), strict=False))
    assert passed == 0
    got = runtime.rejections.report()
    assert got["total"] == N and got["auth"] + got["size"] + got["key"] == N


def _attachments():
    """No attachment, random ones, and well-formed ones signed with another key."""
    import random

    rng = random.Random(1)
    other = Signer(RunSecret.generate(), ROBOT.uplink_tx, "plant", time.time_ns)
    while True:
        yield None
        yield rng.randbytes(rng.choice([0, 1, 26, 27, 100]))
        yield other.sign(b"x")
