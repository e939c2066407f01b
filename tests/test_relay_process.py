"""The relay process's forwarding and counting, driven through a stand-in for its Zenoh runtime.

Links are scripted (one fate per offer, in order), so every forwarded frame, every grant and
every counter below is counted by hand from the script, not taken from the relay.
"""

from __future__ import annotations

import math
import re

import pytest

from ncs.core.errors import ProcessFailure, WireError
from ncs.network.links import Fate
from ncs.network.wire import Ack, Advance, Command, Grant, Measurement, decode, encode
from ncs.runtime.process import ProcessRuntime
from ncs.runtime.relay import RelayProcess, WireGate
from tests.test_plant_process import StandInRuntime

WALL = 1_700_000_000_000_000_000


class ScriptedLink:
    def __init__(self, fates: list[Fate]) -> None:
        self.fates = list(fates)
        self.sizes: list[int] = []

    def offer(self, t_send: float, size: int) -> Fate:
        self.sizes.append(size)
        return self.fates[len(self.sizes) - 1]

    def describe(self) -> str:
        return "scripted"


class StandInScheduler:
    """Keeps what the realtime relay schedules, to be run by the test in due order."""

    def __init__(self) -> None:
        self.due: list[tuple[int, object, bytes, object, int]] = []

    def schedule(self, due_ns: int, publisher, frame: bytes, counters, seq: int) -> None:
        self.due.append((due_ns, publisher, frame, counters, seq))

    def run_all(self) -> None:
        for _, publisher, frame, counters, seq in sorted(self.due, key=lambda item: item[0]):
            publisher.put(frame)
            counters.count_delivery(seq, len(frame))
        self.due.clear()


def measurement(seq: int, k: int, dt: float = 0.01, robot: int = 0) -> bytes:
    t = k * dt
    return encode(Measurement(robot, seq, k, t, t, WALL + seq, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0), True, 0.3, 0.1, 0.0,
                              (0.0, 0.0)))


def command(seq: int, meas_seq: int, k: int, t: float) -> bytes:
    return encode(Command(0, seq, meas_seq, k, t, t, WALL + 100 + seq, WALL + meas_seq, (0.2, 0.1)))


def relay_for(clock: str, uplink: list[Fate], downlink: list[Fate]) -> RelayProcess:
    run = StandInRuntime()
    relay = RelayProcess(run, {"uplink": ScriptedLink(uplink), "downlink": ScriptedLink(downlink)}, clock, 0.01)
    keys = relay.keys
    relay._up_pub = run.declare_publisher(keys.uplink_rx)
    relay._down_pub = run.declare_publisher(keys.downlink_rx)
    relay._grant_pub = run.declare_publisher(keys.grant)
    return relay


def sent_on(relay: RelayProcess, key: str) -> list[bytes]:
    return [frame for k, frame in relay.run.sent if k == key]


def grants(relay: RelayProcess) -> list[tuple[float, float, int]]:
    return [(g.t_until, g.horizon, g.cmds_delivered)
            for g in (decode(f, Grant) for f in sent_on(relay, relay.keys.grant))]


# -- lockstep -------------------------------------------------------------------------------------
UP = [Fate(0, (0.0,)), Fate(1, (), "loss"), Fate(2, (0.015,)), Fate(3, (0.0,)), Fate(4, (0.0,))]
DOWN = [Fate(0, (0.002, 0.004), duplicated=True), Fate(1, (0.0,))]


def test_lockstep_grants_count_every_command_delivered_before_them() -> None:
    relay = relay_for("lockstep", UP, DOWN)
    keys = relay.keys
    relay.on_message(keys.uplink_tx, measurement(0, 0))     # m0 due at 0: the relay waits for its answer
    assert grants(relay) == []
    relay.on_message(keys.downlink_tx, command(0, 0, 0, 0.0))  # c0, two copies at 2 ms and 4 ms
    assert grants(relay) == [(0.01, math.inf, 2)]
    relay.on_message(keys.uplink_tx, measurement(1, 1))     # m1 lost
    relay.on_message(keys.uplink_tx, measurement(2, 2))     # m2 due at 0.035: held past t < 0.03
    assert grants(relay)[1:] == [(0.02, math.inf, 2), (0.03, pytest.approx(0.035, abs=1e-15), 2)]
    relay.on_message(keys.uplink_tx, measurement(3, 3))     # m3 due at 0.03, before m2
    relay.on_message(keys.downlink_tx, command(1, 3, 3, 0.03))  # c1 at 0.03; then m2 is delivered
    assert len(grants(relay)) == 3                          # still waiting for the answer to m2
    relay.on_message(keys.ack, encode(Ack(0, 2, 2)))        # the controller found m2 stale
    assert grants(relay)[3:] == [(0.04, math.inf, 3)]
    # An explicit Advance that overtook measurement 4 waits for it.
    relay.on_message(keys.advance, encode(Advance(0, 4, 0.05, 5)))
    assert len(grants(relay)) == 4 and relay.blocked_on == "measurement 4"
    relay.on_message(keys.uplink_tx, measurement(4, 4))
    relay.on_message(keys.ack, encode(Ack(0, 4, 2)))
    assert grants(relay)[4:] == [(0.05, math.inf, 3), (0.05, math.inf, 3)]

    uplink = [decode(f, Measurement) for f in sent_on(relay, keys.uplink_rx)]
    assert [(m.seq, m.t_deliver) for m in uplink] == [(0, 0.0), (3, 0.03), (2, pytest.approx(0.035, abs=1e-15)),
                                                     (4, 0.04)]
    downlink = [decode(f, Command) for f in sent_on(relay, keys.downlink_rx)]
    assert [(c.seq, c.t_deliver) for c in downlink] == [(0, 0.002), (0, 0.004), (1, 0.03)]
    assert relay.cmds_delivered == 3


def test_lockstep_counters_of_the_script() -> None:
    relay = relay_for("lockstep", UP, DOWN)
    keys = relay.keys
    for message in [(keys.uplink_tx, measurement(0, 0)), (keys.downlink_tx, command(0, 0, 0, 0.0)),
                    (keys.uplink_tx, measurement(1, 1)), (keys.uplink_tx, measurement(2, 2)),
                    (keys.uplink_tx, measurement(3, 3)), (keys.downlink_tx, command(1, 3, 3, 0.03)),
                    (keys.ack, encode(Ack(0, 2, 2)))]:
        relay.on_message(*message)
    assert relay.failure is None
    up, down = relay.network.report()["uplink"], relay.network.report()["downlink"]
    up_sizes, down_sizes = relay.links["uplink"].sizes, relay.links["downlink"].sizes
    assert (up["sent"], up["delivered"], up["dropped"], up["reordered"], up["in_flight"]) == (4, 3, 1, 1, 0)
    assert (up["bytes"], up["bytes_delivered"]) == (sum(up_sizes), sum(up_sizes) - up_sizes[1])
    assert (down["sent"], down["delivered"], down["duplicated"], down["reordered"]) == (2, 3, 1, 0)
    assert down["bytes_delivered"] == 2 * down_sizes[0] + down_sizes[1]


# -- realtime -------------------------------------------------------------------------------------
RT_UP = [Fate(0, (0.0,)), Fate(1, (0.0, 0.02), duplicated=True), Fate(2, (0.05,), corrupt_bits=(30,)),
         Fate(3, (), "queue")]
RT_DOWN = [Fate(0, (0.0,), corrupt_bits=(9,)), Fate(1, (0.03,))]


def test_realtime_counts_zero_delay_copies_at_once_and_delayed_ones_when_sent() -> None:
    relay = relay_for("realtime", RT_UP, RT_DOWN)
    relay.scheduler = StandInScheduler()
    keys = relay.keys
    for seq in range(4):
        relay.on_message(keys.uplink_tx, measurement(seq, seq))
    relay.on_message(keys.downlink_tx, command(0, 0, 0, 0.0))
    relay.on_message(keys.downlink_tx, command(1, 1, 1, 0.01))
    relay.on_message(keys.uplink_tx, b"not a frame at all")  # a stranger: counted, not forwarded
    assert relay.failure is None
    up, down = relay.counters["uplink"].report(), relay.counters["downlink"].report()
    # At once: m0 and m1's first copy; c0 (corrupted, forwarded all the same).
    assert (up["sent"], up["delivered"], up["in_flight"], up["rejected"]) == (4, 2, 2, 1)
    assert (down["sent"], down["delivered"], down["in_flight"]) == (2, 1, 1)
    assert [decode(f, Measurement).seq for f in sent_on(relay, keys.uplink_rx)] == [0, 1]
    assert len(relay.scheduler.due) == 3

    relay.scheduler.run_all()  # m1's second copy (20 ms), m2 (50 ms, corrupted), c1 (30 ms)
    up, down = relay.counters["uplink"].report(), relay.counters["downlink"].report()
    sizes = relay.links["uplink"].sizes
    assert {k: up[k] for k in ("sent", "delivered", "dropped", "duplicated", "reordered", "corrupted",
                               "rejected", "in_flight", "bytes", "bytes_delivered", "drops_by_cause")} == {
        "sent": 4, "delivered": 4, "dropped": 1, "duplicated": 1, "reordered": 0, "corrupted": 1, "rejected": 1,
        "in_flight": 0, "bytes": sum(sizes), "bytes_delivered": sizes[0] + 2 * sizes[1] + sizes[2],
        "drops_by_cause": {"queue": 1, "corruption": 1},
    }
    assert (down["delivered"], down["in_flight"], down["corrupted"]) == (2, 0, 1)
    frames = sent_on(relay, keys.uplink_rx)
    assert [decode(f, Measurement).seq for f in frames[:3]] == [0, 1, 1]
    assert decode(frames[1], Measurement).t_deliver == 0.01
    assert decode(frames[2], Measurement).t_deliver == pytest.approx(0.03, abs=1e-15)
    with pytest.raises(WireError, match="checksum"):
        decode(frames[3])  # m2's bit flipped
    commands = sent_on(relay, keys.downlink_rx)
    with pytest.raises(WireError, match="checksum"):
        decode(commands[0])
    assert decode(commands[1], Command).seq == 1


# -- the process around it: execute, run_relay, its links, the scheduler thread ------------------
class ScriptedRuntime(StandInRuntime):
    """A runtime whose subscriptions receive ``script`` (key, payload) pairs, one per wait, then stop."""

    def __init__(self, script: list[tuple[str, bytes]]) -> None:
        super().__init__()
        self.script = list(script)
        self.handlers: dict[str, object] = {}
        self.calls: list[str] = []
        self.statuses: list[tuple] = []
        self.timeouts: list[float] = []

    def subscribe(self, key: str, handler=None) -> None:
        self.calls.append(f"subscribe {key}")
        self.handlers[key] = handler

    def announce(self) -> None:
        self.calls.append("announce")

    def wait_for_start(self) -> int:
        self.calls.append("start")
        return WALL

    def next_message(self, timeout: float):
        self.timeouts.append(timeout)
        if self.script:
            key, payload = self.script.pop(0)
            self.handlers[key](key, payload)
        else:
            self.stopped = True
        return None

    def status(self, *args, **kwargs) -> None:
        self.statuses.append((args, kwargs))

    serve = ProcessRuntime.serve  # the real one: "failed" or save-then-"done", around the stand-in

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


def keys_of(runtime: StandInRuntime):
    return runtime.keys.robot(0)


def test_execute_subscribes_before_it_announces_and_reports_every_link() -> None:
    keys = keys_of(StandInRuntime())
    runtime = ScriptedRuntime([(keys.uplink_tx, measurement(0, 0)), (keys.downlink_tx, command(0, 0, 0, 0.0))])
    relay = RelayProcess(runtime, {"uplink": ScriptedLink(UP), "downlink": ScriptedLink(DOWN)}, "lockstep", 0.01)
    report = relay.execute()
    assert runtime.calls == [f"subscribe {k}" for k in (keys.uplink_tx, keys.downlink_tx, keys.ack, keys.advance)] + \
        ["announce", "start"]
    assert report["models"] == {"uplink": "scripted", "downlink": "scripted"}
    assert (report["links"]["uplink"]["delivered"], report["links"]["downlink"]["delivered"]) == (1, 2)
    assert grants(relay) == [(0.01, math.inf, 2)]
    assert relay.t0_ns == WALL


def test_execute_in_realtime_runs_the_scheduler_and_closes_it() -> None:
    keys = keys_of(StandInRuntime())
    runtime = ScriptedRuntime([(keys.uplink_tx, measurement(0, 0)), (keys.uplink_tx, measurement(1, 1))])
    relay = RelayProcess(runtime, {"uplink": ScriptedLink([Fate(0, (0.0,)), Fate(1, (3600.0,))]),
                                   "downlink": ScriptedLink([])}, "realtime", 0.01)
    report = relay.execute()
    assert not relay.scheduler.is_alive()  # closed and joined, though m1 is still held
    assert (report["links"]["uplink"]["delivered"], report["links"]["uplink"]["in_flight"]) == (1, 1)
    assert [decode(f, Measurement).seq for f in sent_on(relay, keys.uplink_rx)] == [0]


def test_a_realtime_relay_forwards_nothing_after_its_report() -> None:
    """A frame in flight at the stop, arriving after the report, is neither counted nor forwarded:
    otherwise the monitor would see delivered what the relay's report never counted."""
    keys = keys_of(StandInRuntime())
    runtime = ScriptedRuntime([(keys.uplink_tx, measurement(0, 0))])
    relay = RelayProcess(runtime, {"uplink": ScriptedLink([Fate(0, (0.0,)), Fate(1, (0.0,))]),
                                   "downlink": ScriptedLink([])}, "realtime", 0.01)
    report = relay.execute()
    relay.on_message(keys.uplink_tx, measurement(1, 1))  # late: after the report
    assert report["links"]["uplink"]["delivered"] == 1
    assert [decode(f, Measurement).seq for f in sent_on(relay, keys.uplink_rx)] == [0]
    assert relay.counters["uplink"].report()["sent"] == 1 and relay.failure is None


def replay_of(uplink: list[Fate], downlink: list[Fate]) -> dict:
    from ncs.network.links import FateLog

    return {"uplink": [FateLog.to_record(f, len(measurement(i, i))) for i, f in enumerate(uplink)],
            "downlink": [FateLog.to_record(f, len(command(i, i, i, 0.0))) for i, f in enumerate(downlink)]}


def test_build_links_records_the_scenarios_links_or_a_replay() -> None:
    from ncs.config.loading import load_config
    from ncs.core.errors import ConfigError
    from ncs.network.links import RecordingLink, ReplayLink
    from ncs.runtime.relay import build_links, describe_links

    config = load_config(None, ['network.delay="20ms"', 'network.downlink.loss="5%"'])
    links = build_links(config, 1)
    assert set(links) == {"uplink", "downlink"} and all(isinstance(m, RecordingLink) for m in links.values())
    assert links["uplink"].describe() == "delay 20ms (recording)"
    assert describe_links(config, 1) == {"uplink": "delay 20ms", "downlink": "delay 20ms, loss 5%"}
    replayed = build_links(config, 1, replay=replay_of([Fate(0, (0.0,))], []))
    assert isinstance(replayed["uplink"].model, ReplayLink)
    with pytest.raises(ConfigError, match=r"expected a log with uplink and downlink, missing \['downlink'\]"):
        build_links(config, 1, replay={"uplink": []})


class Recorder:
    """A publisher that records what it is given (and runs ``then`` after each put)."""

    def __init__(self, ran: list, then=None) -> None:
        self.ran, self.then = ran, then

    def put(self, frame: bytes) -> None:
        self.ran.append(frame)
        if self.then is not None:
            self.then()


def test_the_scheduler_sends_what_is_due_in_due_order_counts_it_and_ends_when_closed() -> None:
    import threading
    import time

    from ncs.network.eventqueue import LinkCounters
    from ncs.runtime.relay import Scheduler

    scheduler = Scheduler(threading.Lock())
    assert scheduler.daemon and scheduler.name == "relay-scheduler"
    ran: list[bytes] = []
    counters = LinkCounters()
    first = threading.Event()
    scheduler.start()
    scheduler.schedule(5, Recorder(ran, first.set), b"0", counters, 0)  # wakes the waiting thread
    assert first.wait(10.0)
    for due in (3, 1, 2):  # already due, scheduled out of order
        scheduler.schedule(due, Recorder(ran), b"%d" % due * due, counters, due)
    scheduler.schedule(time.time_ns() + 3_600_000_000_000, Recorder(ran), b"-1", counters, 9)  # an hour from now
    scheduler.close()
    scheduler.join(10.0)
    assert not scheduler.is_alive()
    assert ran == [b"0", b"1", b"22", b"333"]
    assert (counters.delivered, counters.bytes_delivered, counters.reordered) == (4, 7, 0)


def test_the_scheduler_counts_deliveries_under_the_relays_lock() -> None:
    import threading

    from ncs.network.eventqueue import LinkCounters
    from ncs.runtime.relay import Scheduler

    lock = threading.Lock()
    held: list[bool] = []

    class Watched(LinkCounters):
        def count_delivery(self, seq: int, size: int) -> None:
            held.append(lock.locked())
            super().count_delivery(seq, size)

    scheduler = Scheduler(lock)
    counters = Watched()
    sent: list[bytes] = []
    for seq in range(3):
        scheduler.schedule(seq, Recorder(sent, lambda: held.append(lock.locked())), b"f", counters, seq)
    scheduler.schedule(3, Recorder(sent, scheduler.close), b"f", counters, 3)
    scheduler.run()  # on this thread: everything is due at once, then it is closed
    # The puts go out without the lock (the receiving thread may need it meanwhile); the counts take it.
    assert held == [False, False, False, True, True, True, True] and counters.delivered == 4


class TimedLink(ScriptedLink):
    """A scripted link that also keeps each offer's t_send."""

    def __init__(self, fates: list[Fate]) -> None:
        super().__init__(fates)
        self.sent_at: list[float] = []

    def offer(self, t_send: float, size: int) -> Fate:
        self.sent_at.append(t_send)
        return super().offer(t_send, size)


def test_the_clock_decides_whether_there_is_a_scheduler() -> None:
    from ncs.runtime.relay import Scheduler

    assert isinstance(relay_for("realtime", [], []).scheduler, Scheduler)
    assert relay_for("lockstep", [], []).scheduler is None


def test_lockstep_knows_when_it_is_blocked_and_when_not() -> None:
    relay = relay_for("lockstep", UP, DOWN)
    keys = relay.keys
    assert relay.blocked_since is None
    relay.on_message(keys.uplink_tx, measurement(0, 0))
    since = relay.blocked_since
    assert isinstance(since, float) and relay.blocked_on == "the controller's answer"
    relay.on_message(keys.advance, encode(Advance(0, 0, 0.01, 1)))  # still blocked: the wait keeps its start
    assert relay.blocked_since == since
    relay.on_message(keys.downlink_tx, command(0, 0, 0, 0.0))
    assert relay.blocked_since is None
    assert [decode(f, Grant).robot for f in sent_on(relay, keys.grant)] == [0, 0]


def test_realtime_counts_every_frame_it_rejects() -> None:
    relay = relay_for("realtime", RT_UP, RT_DOWN)
    relay.scheduler = StandInScheduler()
    for payload in (b"junk", command(0, 0, 0, 0.0), b"\x00" * 9):  # a command on the uplink is refused too
        relay.on_message(relay.keys.uplink_tx, payload)
    assert relay.counters["uplink"].rejected == 3 and relay.counters["uplink"].offered == 0


class FakeClockCondition:
    """Stands in for the scheduler's condition: a wait moves a fake clock on by its timeout (1 ns at least)."""

    def __init__(self, now: list[int]) -> None:
        self.now = now
        self.waits: list[float | None] = []

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass

    def notify(self) -> None:
        pass

    def wait(self, timeout: float | None) -> None:
        assert timeout is not None, "the scheduler would wait forever"
        self.waits.append(timeout)
        self.now[0] += max(1, round(timeout * 1e9))


def test_the_scheduler_waits_exactly_until_each_due_time(monkeypatch) -> None:
    import threading
    import types

    import ncs.runtime.relay as relay_module
    from ncs.network.eventqueue import LinkCounters
    from ncs.runtime.relay import Scheduler

    now = [WALL]
    monkeypatch.setattr(relay_module, "time", types.SimpleNamespace(time_ns=lambda: now[0], monotonic=lambda: 0.0))
    scheduler = Scheduler(threading.Lock())
    scheduler._cv = FakeClockCondition(now)
    ran: list[tuple[bytes, int]] = []
    counters = LinkCounters()

    class Stamped(Recorder):
        def put(self, frame: bytes) -> None:
            super().put((frame, now[0]))

    scheduler.schedule(WALL + 400_000_000, Stamped(ran, scheduler.close), b"b", counters, 1)
    scheduler.schedule(WALL + 250_000_000, Stamped(ran), b"a", counters, 0)
    scheduler.schedule(WALL + 400_000_000, Stamped(ran), b"c", counters, 2)  # due as b closes: still sent
    scheduler.schedule(WALL + 900_000_000, Stamped(ran), b"never", counters, 3)  # due after the close
    scheduler.run()  # on this thread: it returns once closed with nothing left due
    assert ran == [(b"a", WALL + 250_000_000), (b"b", WALL + 400_000_000), (b"c", WALL + 400_000_000)]
    assert scheduler._cv.waits == [0.25, 0.15]
    assert counters.delivered == 3


def test_the_scheduler_is_woken_only_by_a_new_earliest_frame() -> None:
    import threading

    from ncs.network.eventqueue import LinkCounters
    from ncs.runtime.relay import Scheduler

    notified: list[int] = []
    scheduler = Scheduler(threading.Lock())
    condition = FakeClockCondition([WALL])
    condition.notify = lambda: notified.append(len(scheduler._heap))
    scheduler._cv = condition
    for due in (WALL + 5, WALL + 9, WALL + 7, WALL + 2, WALL + 2):
        scheduler.schedule(due, Recorder([]), b"f", LinkCounters(), 0)
    # The first, then the one due before it; a frame due at or after the earliest waits its turn unwoken.
    assert notified == [1, 4]
    scheduler.close()
    assert notified == [1, 4, 5]


def test_execute_turns_any_other_error_into_a_relay_failure() -> None:
    class Broken(ScriptedLink):
        def offer(self, t_send: float, size: int) -> Fate:
            raise RuntimeError("the model broke")

    keys = keys_of(StandInRuntime())
    runtime = ScriptedRuntime([(keys.uplink_tx, measurement(0, 0))])
    relay = RelayProcess(runtime, {"uplink": Broken([]), "downlink": ScriptedLink([])}, "lockstep", 0.01)
    with pytest.raises(ProcessFailure, match=r"^relay: the model broke$"):
        relay.execute()


def test_execute_publishes_each_direction_on_its_rx_key() -> None:
    keys = keys_of(StandInRuntime())
    runtime = ScriptedRuntime([(keys.uplink_tx, measurement(0, 0)), (keys.downlink_tx, command(0, 0, 0, 0.0))])
    relay = RelayProcess(runtime, {"uplink": ScriptedLink(UP), "downlink": ScriptedLink(DOWN)}, "lockstep", 0.01)
    relay.execute()
    # The command comes twice (DOWN duplicates it): the first copy goes out as it is due, the second is
    # the window's last delivery, so the grant, known by then, goes before it.
    assert [k for k, _ in runtime.sent] == [keys.uplink_rx, keys.downlink_rx, keys.grant, keys.downlink_rx]
    grant = decode(runtime.sent[2][1], Grant)
    assert (grant.t_until, grant.cmds_delivered) == (0.01, 2)


def test_the_relays_links_are_the_robots_own_for_the_seed() -> None:
    from ncs.config.build import make_links
    from ncs.config.loading import load_config
    from ncs.runtime.relay import build_links

    config = load_config(None, ['network.loss="30%"', 'network.jitter="5ms"'])
    def fates(links):
        return [links["uplink"].offer(0.01 * i, 100) for i in range(40)]
    assert fates(build_links(config, 3)) == fates(make_links(config.network, 3, 0))
    assert fates(build_links(config, 3, robot=2)) == fates(make_links(config.network, 3, 2))
    assert fates(build_links(config, 3)) != fates(make_links(config.network, 4, 0))


# -- rewritten against the hardened relay: authenticated peers, rejections by cause ---------------
def relative(relay: RelayProcess, key: str) -> str:
    return key[len(relay.run.keys.root) + 1:]


def test_a_long_delay_is_scheduled_to_the_nanosecond(monkeypatch) -> None:
    import types

    import ncs.runtime.relay as relay_module

    monkeypatch.setattr(relay_module, "time", types.SimpleNamespace(time_ns=lambda: WALL, monotonic=lambda: 0.0))
    relay = relay_for("realtime", [Fate(0, (3.0,)), Fate(1, (123.456789,))], [])
    relay.scheduler = StandInScheduler()
    relay.on_message(relay.keys.uplink_tx, measurement(0, 0))
    relay.on_message(relay.keys.uplink_tx, measurement(1, 1))
    assert [entry[0] for entry in relay.scheduler.due] == [WALL + 3_000_000_000, WALL + 123_456_789_000]


@pytest.mark.parametrize(("key", "payload", "direction"), [
    ("ack", measurement(0, 0), None),
    ("advance", encode(Ack(0, 0, 0)), None),
    ("uplink_tx", command(0, 0, 0, 0.0), "uplink"),
    ("downlink_tx", measurement(0, 0), "downlink"),
])
def test_each_key_takes_only_its_own_kind(key: str, payload: bytes, direction: str | None) -> None:
    relay = relay_for("lockstep", UP, DOWN)
    relay.on_message(getattr(relay.keys, key), payload)
    # A frame of another kind is refused as malformed (schema), counted on its key; the run goes on.
    assert relay.failure is None
    assert relay.rejections.report()["by_key"] == {relative(relay, getattr(relay.keys, key)): {"schema": 1}}
    assert relay.rejections.total == 1
    rejected = {d: relay.counters[d].rejected for d in ("uplink", "downlink")}
    assert rejected == {d: int(d == direction) for d in ("uplink", "downlink")}
    assert relay.run.sent == []  # nothing forwarded, no grant


OFF_GRID = encode(Measurement(0, 0, 0, 0.005, 0.005, WALL, (0.1, 0.2, 0.3), (0.0,) * 3, True, 0.3, 0.1, 0.0,
                              (0.0, 0.0)))


@pytest.mark.parametrize(("key", "payload", "cause", "fails"), [
    # Noise (a frame the network mangled) is counted and ignored, whoever the sender.
    ("uplink_tx", b"\x00" * 12, "crc", None),
    ("downlink_tx", measurement(0, 0)[:-1] + b"\x00", "crc", None),
    ("ack", b"junk", "size", None),
    ("advance", b"\x01" * 600, "size", None),
    # An authenticated peer's valid frame out of place is a bug: it fails the lockstep run.
    ("uplink_tx", measurement(1, 1), "range", r"^relay: expected measurement 0, got 1$"),
    ("uplink_tx", OFF_GRID, "range", r"^relay: expected a sample after -1 on the grid, got k = 0$"),
    ("downlink_tx", command(0, 0, 0, 0.0), "protocol", r"^relay: expected an answer to the measurement delivered "
     r"\(None\), got one to 0 at t = 0\.0$"),
    ("ack", encode(Ack(0, 0, 0)), "protocol", r"^relay: expected an answer to the measurement delivered \(None\), got "
     r"an Ack of 0$"),
    # A frame for another robot is refused by key, not a failure.
    ("uplink_tx", measurement(0, 0, robot=1), "key", None),
])
def test_lockstep_fails_on_a_peers_frame_out_of_place_and_counts_noise(key: str, payload: bytes, cause: str,
                                                                        fails: str | None) -> None:
    relay = relay_for("lockstep", UP, DOWN)
    relay.on_message(getattr(relay.keys, key), payload)
    assert relay.rejections.report()["by_key"] == {relative(relay, getattr(relay.keys, key)): {cause: 1}}
    if fails is None:
        assert relay.failure is None
    else:
        with pytest.raises(ProcessFailure, match=fails):
            raise relay.failure
    tx = {"uplink_tx": "uplink", "downlink_tx": "downlink"}.get(key)
    assert {d: relay.counters[d].rejected for d in ("uplink", "downlink")} == \
        {d: int(d == tx) for d in ("uplink", "downlink")}
    assert all(relay.counters[d].offered == 0 for d in ("uplink", "downlink"))


def test_without_authentication_a_frame_out_of_place_is_only_counted() -> None:
    relay = relay_for("lockstep", UP, DOWN)
    relay.strict = False  # --insecure: anyone may have put it
    relay.on_message(relay.keys.uplink_tx, measurement(1, 1))
    relay.on_message(relay.keys.downlink_tx, command(0, 0, 0, 0.0))
    assert relay.failure is None
    assert relay.rejections.by_cause["range"] == 1 and relay.rejections.by_cause["protocol"] == 1
    relay.on_message(relay.keys.uplink_tx, measurement(0, 0))  # the real one still gets through
    assert [decode(f, Measurement).seq for f in sent_on(relay, relay.keys.uplink_rx)] == [0]


@pytest.mark.parametrize(("script", "match"), [
    ("out-of-place", r"^relay: expected measurement 0, got 1$"),
    ("silent-controller", r"^relay: the controller is silent: expected the controller's answer within -1 s, "
                          r"got nothing$"),
])
def test_execute_fails_once_with_the_cause(monkeypatch, script: str, match: str) -> None:
    import ncs.runtime.relay as relay_module

    monkeypatch.setattr(relay_module, "LOCKSTEP_SILENCE_S", -1.0)
    keys = keys_of(StandInRuntime())
    first = measurement(1, 1) if script == "out-of-place" else measurement(0, 0)
    runtime = ScriptedRuntime([(keys.uplink_tx, b"\x00" * 12), (keys.uplink_tx, first),
                               (keys.uplink_tx, measurement(5, 5))])
    relay = RelayProcess(runtime, {"uplink": ScriptedLink(UP * 2), "downlink": ScriptedLink(DOWN)}, "lockstep", 0.01)
    with pytest.raises(ProcessFailure, match=match):
        relay.execute()
    assert runtime.script == [(keys.uplink_tx, measurement(5, 5))]  # it stopped at the first failure
    assert relay.rejections.by_cause["crc"] == 1


def test_realtime_offers_at_the_seconds_since_the_start_never_backwards(monkeypatch) -> None:
    import types

    import ncs.runtime.relay as relay_module

    now = [0]
    monkeypatch.setattr(relay_module, "time", types.SimpleNamespace(time_ns=lambda: now[0], monotonic=lambda: 0.0))
    uplink = TimedLink([Fate(i, (0.02,)) for i in range(4)])
    relay = relay_for("realtime", [], [])
    relay.links["uplink"] = uplink
    relay.scheduler = StandInScheduler()
    keys = relay.keys
    relay.on_message(keys.uplink_tx, measurement(0, 0))   # before the start: at 0
    relay.t0_ns = WALL
    for seq, at_ns in [(1, WALL + 2_500_000_000), (2, WALL + 1_000_000_000), (3, WALL + 3_000_000_000)]:
        now[0] = at_ns
        relay.on_message(keys.uplink_tx, measurement(seq, seq))
    assert uplink.sent_at == [0.0, 2.5, 2.5, 3.0]  # the clock went back for m2: its send time did not
    # Each copy is due its delay after it came in, on the wall clock.
    assert [entry[0] for entry in relay.scheduler.due] == [20_000_000, WALL + 2_520_000_000, WALL + 1_020_000_000,
                                                       WALL + 3_020_000_000]


def test_run_relay_passes_on_its_options_clock_and_robot(monkeypatch) -> None:
    import ncs.runtime.relay as relay_module
    from ncs.config.loading import load_config
    from ncs.runtime.session import ZenohOptions

    robot = StandInRuntime().keys.robot(1)
    runtime = ScriptedRuntime([(robot.uplink_tx, measurement(0, 0, robot=1)),
                               (robot.uplink_tx, measurement(1, 1, robot=1)),
                               (robot.uplink_tx, measurement(2, 2))])  # robot 0's: refused by key
    options = ZenohOptions("client", ("tcp/127.0.0.1:7447",))
    made = []
    monkeypatch.setattr(relay_module, "ProcessRuntime", lambda *args, **kwargs: made.append(args[2]) or runtime)
    report, _ = relay_module.run_relay("r1", options, "realtime", load_config(None), 0, robot=1)
    assert made == [options]
    # Both forwarded at once (realtime: no waiting for an answer, no grant)
    assert [k for k, _ in runtime.sent] == [robot.uplink_rx] * 2
    assert report["links"]["uplink"]["delivered"] == 2
    assert report["rejected"]["key"] == 1 and report["rejected"]["total"] == 1


def test_run_relay_replays_a_log_saves_before_it_says_done_and_returns_the_fates(monkeypatch) -> None:
    import ncs.runtime.relay as relay_module
    from ncs.config.loading import load_config
    from ncs.runtime.session import ZenohOptions

    keys = keys_of(StandInRuntime())
    runtime = ScriptedRuntime([(keys.uplink_tx, measurement(0, 0)), (keys.downlink_tx, command(0, 0, 0, 0.0))])
    made: list[tuple] = []

    def runtime_for(role, run_keys, options, peers):
        made.append((role, run_keys.run_id, peers))
        return runtime

    monkeypatch.setattr(relay_module, "ProcessRuntime", runtime_for)
    saved: list[tuple] = []

    def save(report, fates):
        saved.append((report, fates, len(runtime.statuses)))

    replay = replay_of([Fate(0, (0.0,))], [Fate(0, (0.002, 0.004), duplicated=True)])
    report, fates = relay_module.run_relay("r1", ZenohOptions(), "lockstep", load_config(None), 9, 0, replay, save)
    assert made == [("relay", "r1", ("plant", "controller", "monitor"))]
    assert fates == replay  # what was met, recorded as it came
    assert saved == [(report, fates, 0)]  # saved before any status
    assert runtime.statuses == [(("done",), {"report": report})]
    assert report["models"] == {"uplink": "replay of 1 recorded fates (recording)",
                                "downlink": "replay of 1 recorded fates (recording)"}
    assert report["links"]["downlink"]["delivered"] == 2
    assert report["rejected"]["total"] == 0


def test_run_relay_says_failed_and_raises(monkeypatch) -> None:
    import ncs.runtime.relay as relay_module
    from ncs.config.loading import load_config
    from ncs.runtime.session import ZenohOptions

    keys = keys_of(StandInRuntime())
    runtime = ScriptedRuntime([(keys.uplink_tx, measurement(1, 1))])  # the plant's, but not its first
    monkeypatch.setattr(relay_module, "ProcessRuntime", lambda *args, **kwargs: runtime)
    saved = []
    with pytest.raises(ProcessFailure, match=r"^relay: expected measurement 0, got 1$"):
        relay_module.run_relay("r1", ZenohOptions(), "lockstep", load_config(None), 0,
                               save=lambda *a: saved.append(a))
    assert runtime.statuses == [(("failed", "relay: expected measurement 0, got 1"), {})]
    assert saved == []


def test_a_lockstep_relay_that_hears_nothing_until_stopped_reports_nothing() -> None:
    runtime = ScriptedRuntime([])
    relay = RelayProcess(runtime, {"uplink": ScriptedLink([]), "downlink": ScriptedLink([])}, "lockstep", 0.01)
    report = relay.execute()
    assert runtime.timeouts == [0.1]  # it looks up from waiting every 0.1 s, to notice a silent peer
    assert runtime.sent == [] and relay.failure is None
    for direction in ("uplink", "downlink"):
        assert report["links"][direction]["sent"] == report["links"][direction]["delivered"] == 0


class StandInThread:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def start(self) -> None:
        self.calls.append(("start",))

    def close(self) -> None:
        self.calls.append(("close",))

    def join(self, timeout: float | None = None) -> None:
        self.calls.append(("join", timeout))


def test_execute_in_realtime_waits_at_most_2_s_for_the_scheduler_once_closed() -> None:
    runtime = ScriptedRuntime([])
    relay = RelayProcess(runtime, {"uplink": ScriptedLink([]), "downlink": ScriptedLink([])}, "realtime", 0.01)
    relay.scheduler = StandInThread()
    relay.execute()
    assert relay.scheduler.calls == [("start",), ("close",), ("join", 2.0)]


@pytest.mark.parametrize(("blocked_for", "awaiting", "advances", "heard_ago", "stepped", "match"), [
    (3.0, True, 1, 0.0, True, None),   # exactly the limit: not yet
    (3.001, True, 1, 0.0, True, r"^relay: the controller is silent: expected the controller's answer within 3 s, "
                                r"got nothing$"),
    (3.001, False, 1, 0.0, True, r"^relay: the plant is silent: expected measurement 4 within 3 s, got nothing$"),
    (None, False, 0, 4.0, True, None),  # nothing owed, the plant heard exactly 4 s ago: not yet
    (None, False, 0, 4.001, True, r"^relay: the plant is silent: expected its next step within 4 s, got nothing$"),
    (None, False, 1, 9.0, True, None),  # an advance to serve: the relay is not waiting for the plant
    (None, False, 0, 29.9, False, None),  # no step yet since the start: it has 30 s to take its first
    (None, False, 0, 30.001, False, r"^relay: the plant is silent: expected its first step after the start within "
                                    r"30 s, got nothing$"),
])
def test_lockstep_names_the_silent_peer_after_its_limit(monkeypatch, blocked_for, awaiting, advances, heard_ago,
                                                       stepped, match) -> None:
    import types

    import ncs.runtime.relay as relay_module

    now = 1000.0
    monkeypatch.setattr(relay_module, "time", types.SimpleNamespace(monotonic=lambda: now))
    relay = relay_for("lockstep", UP, DOWN)
    relay.blocked_since = None if blocked_for is None else now - blocked_for
    relay.blocked_on = "the controller's answer" if awaiting else "measurement 4"
    relay.awaiting_answer = awaiting
    relay.advances.extend([Advance(0, 3, 0.04, 4)] * advances)
    relay.plant_heard = now - heard_ago
    relay.plant_stepped = stepped
    if match is None:
        relay._check_silence()
    else:
        with pytest.raises(ProcessFailure, match=match):
            relay._check_silence()


def test_run_relay_refuses_a_sample_past_the_scenarios_last(monkeypatch) -> None:
    import ncs.runtime.relay as relay_module
    from ncs.config.loading import load_config
    from ncs.runtime.session import ZenohOptions

    config = load_config(None, ["duration=0.02"])  # samples t_0, t_1, t_2 at dt = 10 ms
    assert (config.dt, config.n_samples) == (0.01, 3)
    keys = keys_of(StandInRuntime())
    runtime = ScriptedRuntime([(keys.uplink_tx, measurement(k, k)) for k in range(4)])
    monkeypatch.setattr(relay_module, "ProcessRuntime", lambda *args, **kwargs: runtime)
    report, _ = relay_module.run_relay("r1", ZenohOptions(), "realtime", config, 0)
    assert report["links"]["uplink"]["delivered"] == 3
    assert report["rejected"]["range"] == 1 and report["links"]["uplink"]["rejected"] == 1


def cmd(robot: int = 0, seq: int = 0, meas_seq: int = 0, t: float = 0.0) -> Command:
    return Command(robot, seq, meas_seq, 0, t, t, WALL, WALL, (0.1, 0.0))


GRID = "expected an advance of robot 0 to the next sample on the grid, got one to t = {} at sample {}"


@pytest.mark.parametrize(("check", "message", "answering", "next_seq", "match", "cause"), [
    ("command", cmd(robot=1), (0, 0.0, False), 0, r"^expected robot 0, got 1$", "key"),
    ("command", cmd(seq=1), (0, 0.0, False), 0, r"^expected command 0, got 1$", "range"),
    ("command", cmd(seq=1), (0, 0.0, False), 2, r"^expected command 2, got 1$", "replay"),
    ("command", cmd(seq=2, meas_seq=1), (0, 0.0, False), 2, r"^expected an answer to the measurement delivered "
     r"\(\(0, 0\.0, False\)\), got one to 1 at t = 0\.0$", "protocol"),
    ("command", cmd(seq=2, t=0.01), (0, 0.0, False), 2, r"^expected an answer to the measurement delivered "
     r"\(\(0, 0\.0, False\)\), got one to 0 at t = 0\.01$", "protocol"),
    ("command", cmd(seq=2), (0, 0.0, False), 2, None, None),
    ("answer", Ack(1, 0, 0), (0, 0.0, False), 0, r"^expected robot 0, got 1$", "key"),
    ("answer", Ack(0, 1, 0), (0, 0.0, False), 0, r"^expected an answer to the measurement delivered "
     r"\(\(0, 0\.0, False\)\), got an Ack of 1$", "protocol"),
    ("answer", Ack(0, 0, 0), (0, 0.0, False), 0, None, None),
    # -1: the controller could not read the frame, which the relay's own is only if it corrupted it; an Ack of
    # -1 for a frame delivered intact answers an outsider's bytes (--insecure), and must not step the loop on
    ("answer", Ack(0, -1, 0), (0, 0.0, True), 0, None, None),
    ("answer", Ack(0, -1, 0), (0, 0.0, False), 0, r"^expected an answer to the measurement delivered "
     r"\(\(0, 0\.0, False\)\), got an Ack of -1$", "protocol"),
    ("advance", Advance(1, 1, 0.02, 1), None, 0, "^" + re.escape(GRID.format(0.02, 1)) + "$", "protocol"),
    ("advance", Advance(0, 1, 0.02, -1), None, 0, "^" + re.escape(GRID.format(0.02, 1)) + "$", "protocol"),
    ("advance", Advance(0, 1, 0.02, 3), None, 0, "^" + re.escape(GRID.format(0.02, 1)) + "$", "protocol"),
    ("advance", Advance(0, 1, 0.03, 1), None, 0, "^" + re.escape(GRID.format(0.03, 1)) + "$", "protocol"),
    ("advance", Advance(0, 5, 0.06, 1), None, 0, "^" + re.escape(GRID.format(0.06, 5)) + "$", "protocol"),
    ("advance", Advance(0, 1, 0.02, 0), None, 0, None, None),   # nothing sent yet: fine
    ("advance", Advance(0, 1, 0.02, 2), None, 0, None, None),   # every sample sent: fine
    ("advance", Advance(0, 4, 0.05, 5), None, 0, None, None),   # the last sample of 5
])
def test_the_relay_refuses_a_frame_out_of_place_naming_why_and_the_cause(check, message, answering, next_seq,
                                                                        match, cause) -> None:
    gate = WireGate(0, 0.01, n_samples=5, lockstep=True)  # the checks the lockstep relay makes of robot 0
    gate.answering = answering
    gate.next_seq["downlink"] = next_seq
    method = getattr(gate, f"check_{check}")
    if match is None:
        method(message)
        return
    with pytest.raises(WireError, match=match) as raised:
        method(message)
    assert raised.value.cause == cause
