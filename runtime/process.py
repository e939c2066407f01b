"""What every testbed process shares: its session, inbox, status, liveliness and shutdown.

By default a subscription puts ``(key, payload)`` on the process's own queue and the main
thread decodes and acts. Where a thread hop would sit on the lockstep loop's critical path
(relay, controller, monitor, and the plant in lockstep), a handler works in Zenoh's
callback instead, on Zenoh's network thread (:mod:`runtime.callbacks`), under the
process's lock and without ever waiting there. A realtime plant's commands are stamped
there and wait, waking no one, until the plant next reads them
(:meth:`ProcessRuntime.subscribe_stamped`). A process exits when the orchestrator says stop,
when its parent dies (the parent-pid watchdog), or on its own error, always closing its
session.

Every sample passes the process's :class:`~runtime.edge.Edge` before anything else (size,
MAC, writer, replay window) and every put is signed (:mod:`network.auth`); what is refused
is counted by cause in the final report's ``rejected``. Only the orchestrator's
authenticated ``start`` (once, with an origin neither in the past nor far ahead) and
``stop`` move a process on; a process refuses to start beside a live one of its role in
the same run (liveliness tokens under ``ncs/<run>/instance/<role>/``).
"""

from __future__ import annotations

import os
import queue
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from ncs.core.errors import ProcessFailure, RunIdInUse, WireError
from ncs.network.keys import INSTANCE_STAMP, RunKeys, is_concrete
from ncs.network.wire import Control, Status, decode, encode
from ncs.runtime.callbacks import direct_callback
from ncs.runtime.edge import Edge, Rejections
from ncs.runtime.session import ZenohOptions, live_keys
from ncs.runtime.threads import TX_PREFIX, move_threads

#: How long a process waits for its peers before it gives up.
CONNECT_TIMEOUT_S = 30.0
#: A start is obeyed only if its wall-clock origin is at most this far in the past or ahead (s).
START_PAST_S = 5.0
START_AHEAD_S = 10.0
#: How long a process that refused frames lingers after its last put before closing its session.
LINGER_S = 0.5
#: While it waits, a process says every this many seconds what for (on stderr).
ANNOUNCE_EVERY_S = 5.0
#: While it waits for the start, a process repeats "ready" this often, for an ``ncs start`` that comes later.
READY_EVERY_S = 1.0


def waiting_notice(role: str, what: str, waited_s: float, timeout_s: float) -> str:
    """The line a waiting process prints: what it waits for, for how long, and when it gives up."""
    return (f"{time.strftime('%H:%M:%S')} {role}: waiting for {what} ({waited_s:.0f} s; "
            f"gives up after {timeout_s:.0f} s, --wait to change)")


@dataclass
class ProcessRuntime:
    """A process's Zenoh session and plumbing; use as a context manager."""

    role: str
    keys: RunKeys
    options: ZenohOptions
    peers: tuple[str, ...] = ()
    #: The process's name on status, liveliness and instance keys: its role, or a fleet
    #: worker's name (``plant-w0``: :func:`network.keys.worker_name`); frames are signed as ``role``.
    name: str = ""
    inbox: queue.Queue = field(default_factory=queue.Queue)
    #: How long announce() waits for the peers and wait_for_start() for the start (``--wait``).
    connect_timeout_s: ClassVar[float] = CONNECT_TIMEOUT_S
    #: The CPUs that Zenoh's transmit threads move to at the start (``--tx-cpus``; None: they stay).
    tx_cpus: ClassVar[frozenset[int] | None] = None

    def __enter__(self) -> ProcessRuntime:
        import zenoh

        self._zenoh = zenoh
        self.name = self.name or self.role
        self._parent = os.getppid()
        self.rejections = Rejections(self.keys)
        self.edge = Edge(self.options.secret(), self.keys, self.role, self.rejections)
        self.edge.warn_if_insecure()
        self._held: deque[tuple[str, bytes]] = deque()
        self.session = zenoh.open(self.options.build(self.role))
        self._status = self.declare_publisher(self.keys.status(self.name))
        self._subscribers = [self.session.declare_subscriber(self.keys.command, self._enqueue)]
        self.started_at_ns: int | None = None
        self.stopped = False
        self.tx_threads: dict[str, list[int]] = {}
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            if self.rejections.total:
                # Under a flood the last puts ("done" and its report) may still sit in the queues
                # towards the router: give them a moment before the session closes.
                time.sleep(LINGER_S)
            for name in ("_token", "_instance"):
                if hasattr(self, name):
                    getattr(self, name).undeclare()
        finally:
            self.session.close()

    # -- plumbing -------------------------------------------------------------------
    def _enqueue(self, sample: Any) -> None:
        item = self.edge.admit_sample(sample)
        if item is not None:
            self.inbox.put(item)

    def declare_publisher(self, key: str) -> Any:
        """A publisher that blocks rather than drops under congestion, signing every frame.

        Not express: a frame put while Zenoh's transmit thread is still writing the last ones
        joins them in one batch. An express frame takes a batch of its own, and Zenoh keeps
        two per priority, so the third put of a burst (a fleet worker's measurements, the
        relay's grant and command) waited for the transmit thread: 1.2–1.8 ms against
        3.0–3.5 ms median tick lateness in a realtime 20-robot fleet, measured in alternation.
        A lone frame still goes at once (the transmit thread takes a batch as soon as it is told).
        """
        z = self._zenoh
        publisher = self.session.declare_publisher(key, congestion_control=z.CongestionControl.BLOCK,
                                                   reliability=z.Reliability.RELIABLE)
        return self.edge.wrap(publisher, key)

    def subscribe(self, key: str, handler: Any = None) -> None:
        """Route samples on ``key`` to the inbox, or to ``handler(key, payload)`` at once.

        A handler runs on Zenoh's thread and must never wait: it saves the hop to the
        main thread where that hop is on the critical path of the lockstep loop.
        """
        if handler is None:
            callback = self._enqueue
        else:
            admit = self.edge.admit_sample

            def callback(sample: Any) -> None:
                item = admit(sample)
                if item is not None:
                    handler(*item)
        self._subscribers.append(self.session.declare_subscriber(key, direct_callback(callback)))

    def subscribe_stamped(self, key: str, arrivals: deque[tuple[str, bytes, int]]) -> None:
        """Append ``(key, payload, arrival_ns)`` to ``arrivals`` for each admitted sample on ``key``, on Zenoh's thread.

        Nothing wakes the main thread: it takes the samples when it next looks, each with the
        wall-clock instant it came in. A realtime plant reads its commands so, at its deadlines,
        and a command still acts at its arrival instant. A wake-up costs 0.07-0.1 ms of CPU on a
        small virtual machine (``tools/wakeup_cost.py``); a fleet's plant worker would pay one
        per robot per tick, and its robots' processes share the cores.
        """
        def stamp(key: str, payload: bytes) -> None:
            arrivals.append((key, payload, time.time_ns()))
        self.subscribe(key, stamp)

    def subscribe_samples(self, key: str, callback: Any) -> None:
        """Give Zenoh's admitted samples on ``key`` to ``callback(sample)`` as they come (it must not wait)."""
        admit = self.edge.admit

        def admitted(sample: Any) -> None:
            payload = sample.payload
            if admit(str(sample.key_expr), len(payload), payload, sample.attachment):
                callback(sample)
        self._subscribers.append(self.session.declare_subscriber(key, direct_callback(admitted)))

    def watch_peers(self, on_change: Callable[[str, bool], None], history: bool = False) -> None:
        """Call ``on_change(role, alive)`` whenever a peer's liveliness token appears or vanishes
        (a killed process's vanishes as soon as its connection drops); with ``history``, for each
        token already there too."""
        prefix = f"{self.keys.root}/alive/"
        put = self._zenoh.SampleKind.PUT

        def changed(sample: Any) -> None:
            key = str(sample.key_expr)
            if key.startswith(prefix) and is_concrete(key):  # not an outsider's wildcard token
                on_change(key[len(prefix):], sample.kind == put)
        self._subscribers.append(self.session.liveliness().declare_subscriber(self.keys.all_alive, changed,
                                                                              history=history))

    def _live_instances(self) -> list[str]:
        """The stamps of the live processes of this role in this run (liveliness tokens)."""
        prefix = self.keys.instance(self.name, "")
        # Only a token a process of ours would declare counts: one wildcard token (ncs/**) would
        # otherwise match every run's instance keys and keep every process from starting.
        keys = live_keys(self.session, self.keys.instance(self.name),
                         lambda key: key.startswith(prefix) and INSTANCE_STAMP.fullmatch(key[len(prefix):]) is not None)
        return sorted(key[len(prefix):] for key in keys)

    def claim_role(self) -> None:
        """Refuse to start beside a live process of this role in this run (one run id, two sets of processes).

        The check is made before and after declaring this process's own instance token, so
        that of two processes started at once the later one (by start stamp) refuses.
        """
        others = self._live_instances()
        if others:
            raise RunIdInUse(f"{self.role}: run {self.keys.run_id} already has a live {self.role} "
                             f"(pid {others[0].rsplit('-', 1)[-1]}); expected a new run id")
        stamp = f"{time.time_ns()}-{os.getpid()}"
        self._instance = self.session.liveliness().declare_token(self.keys.instance(self.name, stamp))
        earlier = [other for other in self._live_instances() if other < stamp]
        if earlier:
            raise RunIdInUse(f"{self.role}: run {self.keys.run_id} already has a live {self.role} "
                             f"(pid {earlier[0].rsplit('-', 1)[-1]}); expected a new run id")

    def announce(self) -> None:
        """Declare the liveliness token (after every subscriber), then wait for the peers'.

        Declarations of one session travel in order, so once a peer's token is visible
        here its subscribers are known too, and nothing published later is lost.
        """
        self.claim_role()
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
        timeout = self.connect_timeout_s
        began = time.monotonic()
        deadline = began + timeout
        wanted = {self.keys.alive(role) for role in self.peers}
        announced = began
        while True:
            seen = live_keys(self.session, self.keys.all_alive, wanted.__contains__)
            if wanted <= seen:
                return
            self.check_parent()
            missing = sorted(r for r in self.peers if self.keys.alive(r) not in seen)
            now = time.monotonic()
            if now > deadline:
                raise ProcessFailure(f"{self.role}: expected peers {', '.join(missing)} within "
                                     f"{timeout:.0f} s, got none")
            if now - announced >= ANNOUNCE_EVERY_S:
                announced = now
                print(waiting_notice(self.role, f"{', '.join(missing)} on {self.keys.root}/", now - began, timeout),
                      file=sys.stderr, flush=True)
            time.sleep(0.02)

    def status(self, state: str, detail: str = "", report: dict | None = None) -> None:
        if state == "done":
            # The process's own CPU time (all threads, Zenoh's included): where a run's time goes.
            times = os.times()
            report = {**(report or {}), "cpu_s": {"user": times.user, "system": times.system},
                      "cpus": sorted(os.sched_getaffinity(0)),
                      "tx_cpus": sorted(self.tx_cpus) if self.tx_cpus else None,
                      "tx_threads": self.tx_threads,
                      "policy": "batch" if os.sched_getscheduler(0) == os.SCHED_BATCH else "other"}
        self._status.put(encode(Status(self.name, state, os.getpid(), detail, report or {})))
        if state != "running":
            # One line per change of state in the process's log (logs/<role>.log under ncs run).
            stamp = time.strftime("%H:%M:%S")
            print(f"{stamp} {self.name} (pid {os.getpid()}): {state}{': ' + detail if detail else ''}", flush=True)

    def serve(self, work: Callable[[], dict], save: Callable[[dict], None] | None = None,
              brief: Callable[[dict], dict] | None = None) -> dict:
        """Do the process's ``work``; report "failed" with its cause, or ``save`` the report, then "done".

        ``save`` runs before "done", so that whoever waits for "done" finds the files written;
        ``brief``, if given, makes what "done" carries of the report (one too long for a status frame).
        """
        try:
            report = work()
        except ProcessFailure as exc:
            self.status("failed", str(exc))
            raise
        report = {**report, "rejected": self.rejections.report()}
        if save is not None:
            save(report)
        self.status("done", report=report if brief is None else brief(report))
        return report

    def check_parent(self) -> None:
        """Exit if the process that launched this one has died."""
        if os.getppid() != self._parent:
            raise ProcessFailure(f"{self.role}: parent process died")

    def handle_control(self, payload: bytes) -> Control | None:
        """Obey a start (the first one, with a plausible origin) or a stop; refuse and count anything else."""
        key = self.keys.command
        try:
            message = decode(payload, Control)
        except WireError as exc:
            self.rejections.count(key, exc.cause)
            return None
        if message.action == "start":
            ahead_s = (message.t0_wall_ns - time.time_ns()) / 1e9
            if self.started_at_ns is not None:
                self.rejections.count(key, "protocol")
                return None
            if not -START_PAST_S <= ahead_s <= START_AHEAD_S:
                self.rejections.count(key, "range")
                print(f"{self.role}: refused a start {ahead_s:+.1f} s from now (expected {-START_PAST_S:g} to "
                      f"{START_AHEAD_S:g} s)", flush=True)
                return None
            self.started_at_ns = message.t0_wall_ns
        elif message.action == "stop":
            self.stopped = True
        else:
            self.rejections.count(key, "protocol")
            return None
        return message

    def next_message(self, timeout: float) -> tuple[str, bytes] | None:
        """The next inbox item, handling start/stop itself; None on timeout (0: don't wait)."""
        if self._held and self.started_at_ns is not None:
            return self._held.popleft()
        try:
            key, payload = self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait()
        except queue.Empty:
            self.check_parent()
            return None
        if key == self.keys.command:
            self.handle_control(payload)
        return key, payload

    def wait_for_start(self) -> int:
        """Block until the orchestrator's start; returns its wall-clock origin in ns."""
        self.status("ready")
        timeout = self.connect_timeout_s
        began = time.monotonic()
        deadline = began + timeout
        announced = repeated = began
        while self.started_at_ns is None:
            if self.stopped:
                raise ProcessFailure(f"{self.role}: stopped before start")
            now = time.monotonic()
            if now - repeated >= READY_EVERY_S:
                repeated = now
                self._status.put(encode(Status(self.name, "ready", os.getpid(), "", {})))
            if now > deadline:
                raise ProcessFailure(f"{self.role}: no start within {timeout:.0f} s")
            if now - announced >= ANNOUNCE_EVERY_S:
                announced = now
                print(waiting_notice(self.role, f"the start on {self.keys.command} (sent by ncs run or ncs start)",
                                     now - began, timeout), file=sys.stderr, flush=True)
            item = self.next_message(0.05)
            if item is not None and item[0] != self.keys.command:
                self._held.append(item)  # data before start: keep it, in order, for the main loop
        if self.tx_cpus:
            # Every link is up by now (ready waited for the peers), so its transmit threads exist.
            self.tx_threads = move_threads(TX_PREFIX, self.tx_cpus)
        return self.started_at_ns


def drain(run: Any, role: str, timeout: float = 0.0) -> None:
    """Handle what ``run``'s inbox holds (start, stop), waiting up to ``timeout`` s for a first item;
    a stop during the run fails it, naming ``role``."""
    while run.next_message(timeout) is not None:
        timeout = 0.0
    if run.stopped:
        raise ProcessFailure(f"{role}: stopped during the run")
