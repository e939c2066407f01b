"""The relay process: the testbed's network, between the tx and rx sides of every link.

Lockstep. The relay is the time authority for deliveries. It keeps every message in
flight in a heap ordered by delivery time. On ``Advance(t_until)`` it first waits until it
holds every measurement the plant has sent, then delivers, in time order, everything
due before ``t_until``: a measurement goes to the controller and the relay waits for the
controller's ``Ack`` (and the commands it announces), which may add deliveries to the
heap; a command goes to the plant. Then it sends ``Grant(t_until, horizon)``, with
``horizon`` the earliest delivery still held. No message is ever dropped for timing.

Realtime. Each message is held for its real delay by a scheduler thread and then
forwarded.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from network.keys import RunKeys
from network.links import LinkModel, make_link
from network.runtime import CONNECT_TIMEOUT_S, ProcessRuntime
from network.session import ZenohOptions
from network.wire import Ack, Advance, Command, Grant, Measurement, decode, encode
from scenario.errors import ProcessFailure, WireError

PEERS = ("plant", "controller", "monitor")


@dataclass
class LinkCounters:
    """Per-link counts, as the relay sees them."""

    offered: int = 0
    delivered: int = 0
    dropped: int = 0
    rejected: int = 0
    bytes_offered: int = 0
    bytes_delivered: int = 0
    drops_by_cause: dict[str, int] = field(default_factory=dict)

    def report(self) -> dict[str, Any]:
        return {"sent": self.offered, "delivered": self.delivered, "dropped": self.dropped,
                "rejected": self.rejected, "bytes": self.bytes_offered,
                "bytes_delivered": self.bytes_delivered, "drops_by_cause": dict(self.drops_by_cause)}


class Scheduler(threading.Thread):
    """Publishes frames at their wall-clock due time (realtime clock)."""

    def __init__(self) -> None:
        super().__init__(daemon=True, name="relay-scheduler")
        self._heap: list[tuple[int, int, Any, bytes]] = []
        self._order = itertools.count()
        self._cv = threading.Condition()
        self._closed = False

    def schedule(self, due_ns: int, publisher: Any, frame: bytes) -> None:
        with self._cv:
            heapq.heappush(self._heap, (due_ns, next(self._order), publisher, frame))
            self._cv.notify()

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()

    def run(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._heap or self._heap[0][0] > time.time_ns()):
                    timeout = None if not self._heap else max(0.0, (self._heap[0][0] - time.time_ns()) / 1e9)
                    self._cv.wait(timeout)
                if self._closed and not self._heap:
                    return
                if self._closed and self._heap[0][0] > time.time_ns():
                    return
                _, _, publisher, frame = heapq.heappop(self._heap)
            publisher.put(frame)


class RelayProcess:
    """Forwards one robot's uplink and downlink through their link models."""

    def __init__(self, run: ProcessRuntime, uplink: LinkModel, downlink: LinkModel, clock: str,
                 robot: int = 0) -> None:
        self.run = run
        self.clock = clock
        self.robot = robot
        self.keys = run.keys.robot(robot)
        self.models = {"uplink": uplink, "downlink": downlink}
        self.counters = {"uplink": LinkCounters(), "downlink": LinkCounters()}
        self.heap: list[tuple[float, int, str, Any]] = []
        self._order = itertools.count()
        self.acks: dict[int, int] = {}
        self.advances: list[Advance] = []
        self.cmds_delivered = 0
        self.scheduler = Scheduler() if clock == "realtime" else None

    # -- receiving ------------------------------------------------------------------------
    def dispatch(self, key: str, payload: bytes) -> None:
        if key == self.keys.uplink_tx:
            self._offer("uplink", payload, Measurement)
        elif key == self.keys.downlink_tx:
            self._offer("downlink", payload, Command)
        elif key == self.keys.ack:
            ack = decode(payload, Ack)
            self.acks[ack.meas_seq] = ack.cmds_sent
        elif key == self.keys.advance:
            self.advances.append(decode(payload, Advance))

    def _offer(self, direction: str, payload: bytes, kind: type) -> None:
        counters = self.counters[direction]
        try:
            message = decode(payload, kind)
        except WireError:
            counters.rejected += 1
            return
        index = counters.offered
        counters.offered += 1
        counters.bytes_offered += len(payload)
        fate = self.models[direction].fate(index, message.t_sim, len(payload))
        if not fate.delivered:
            counters.dropped += 1
            counters.drops_by_cause[fate.cause] = counters.drops_by_cause.get(fate.cause, 0) + 1
            return
        for delay in fate.delays:
            if self.scheduler is None:
                heapq.heappush(self.heap, (message.t_sim + delay, next(self._order), direction, message))
            else:
                self._forward_realtime(direction, message, delay)

    # -- sending --------------------------------------------------------------------------
    def _stamp(self, direction: str, message: Any, t_deliver: float) -> tuple[Any, bytes]:
        """The rx-side frame of ``message`` due at ``t_deliver``, counted as delivered."""
        frame = encode(type(message)(**{**vars(message), "t_deliver": t_deliver}))
        counters = self.counters[direction]
        counters.delivered += 1
        counters.bytes_delivered += len(frame)
        return (self._up_pub if direction == "uplink" else self._down_pub), frame

    def _deliver(self, direction: str, message: Any, t_deliver: float) -> None:
        publisher, frame = self._stamp(direction, message, t_deliver)
        publisher.put(frame)

    def _forward_realtime(self, direction: str, message: Any, delay: float) -> None:
        publisher, frame = self._stamp(direction, message, message.t_sim + delay)
        if delay <= 0.0:
            publisher.put(frame)
        else:
            self.scheduler.schedule(time.time_ns() + round(delay * 1e9), publisher, frame)

    # -- lockstep -------------------------------------------------------------------------
    def _pump_until(self, condition, what: str) -> None:
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while not condition():
            item = self.run.next_message(0.5)
            if self.run.stopped:
                raise ProcessFailure(f"relay: stopped while waiting for {what}")
            if item is not None:
                self.dispatch(*item)
            elif time.monotonic() > deadline:
                raise ProcessFailure(f"relay: waited {CONNECT_TIMEOUT_S:.0f} s for {what}")

    def _received(self, direction: str) -> int:
        """Frames received on ``direction``'s tx side, valid or not."""
        counters = self.counters[direction]
        return counters.offered + counters.rejected

    def _advance(self, request: Advance) -> None:
        self._pump_until(lambda: self._received("uplink") >= request.meas_sent,
                         f"measurement {request.meas_sent - 1}")
        while self.heap and self.heap[0][0] < request.t_until:
            t_deliver, _, direction, message = heapq.heappop(self.heap)
            self._deliver(direction, message, t_deliver)
            if direction == "uplink":
                seq = message.seq
                self._pump_until(lambda s=seq: s in self.acks and self._received("downlink") >= self.acks[s],
                                 f"the controller's answer to measurement {seq}")
                self.acks.pop(seq)
            else:
                self.cmds_delivered += 1
        horizon = self.heap[0][0] if self.heap else float("inf")
        self._grant_pub.put(encode(Grant(self.robot, request.t_until, horizon, self.cmds_delivered)))

    # -- entry ----------------------------------------------------------------------------
    def execute(self) -> dict:
        run = self.run
        self._up_pub = run.declare_publisher(self.keys.uplink_rx)
        self._down_pub = run.declare_publisher(self.keys.downlink_rx)
        self._grant_pub = run.declare_publisher(self.keys.grant)
        for key in (self.keys.uplink_tx, self.keys.downlink_tx, self.keys.ack, self.keys.advance):
            run.subscribe(key)
        run.announce()
        if self.scheduler is not None:
            self.scheduler.start()
        run.wait_for_start()
        while not run.stopped:
            item = run.next_message(0.2)
            if item is not None:
                self.dispatch(*item)
            while self.advances:
                self._advance(self.advances.pop(0))
        if self.scheduler is not None:
            self.scheduler.close()
            self.scheduler.join(timeout=2.0)
        return {"links": {d: c.report() for d, c in self.counters.items()},
                "models": {d: m.describe() for d, m in self.models.items()}}


def run_relay(run_id: str, options: ZenohOptions, clock: str, delay_s: float = 0.0, robot: int = 0) -> dict:
    """Entry point of ``ncs relay``."""
    with ProcessRuntime("relay", RunKeys(run_id), options, peers=PEERS) as run:
        process = RelayProcess(run, make_link(delay_s), make_link(delay_s), clock, robot)
        try:
            report = process.execute()
        except ProcessFailure as exc:
            run.status("failed", str(exc))
            raise
        run.status("done", report=report)
        return report
