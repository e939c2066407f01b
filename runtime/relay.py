"""The relay process: the testbed's network, between the tx and rx sides of every link.

Lockstep. The relay is the time authority for deliveries. Messages are offered to a
:class:`~network.eventqueue.EventQueue`, the same event queue the in-process
simulation uses. On ``Advance(t_until)`` the relay first waits until it holds every
measurement the plant has sent, then delivers, in time order, everything due before
``t_until``: after a measurement it waits for the controller's answer (its ``Command``,
or an ``Ack`` when it sends none), which may add deliveries; a command goes to the
plant. Then it sends ``Grant(t_until, horizon)``, with ``horizon`` the earliest event it
still holds. Nothing is ever dropped for timing. The relay does this work in Zenoh's
callbacks, under one lock, and never waits there: a wait is simply a return until the
next message comes, which saves a thread hop per message on the loop's critical path.

Realtime. Each message meets its fate on arrival, in wall-clock seconds since the start,
and every copy is held for its real delay by a scheduler thread, then forwarded.

Corruption. A corrupted copy is forwarded with its bits flipped; the receiver's CRC
check rejects it (see :mod:`network.wire`).

Strangers. Nothing on a tx key, the Ack key or the Advance key can end the run: a frame
that fails validation, or a valid one out of place (a sequence number other than the
sender's next, a sample off the grid, an answer to no measurement the relay delivered), is
counted in ``rejected`` by cause and ignored; the link counters see only what passed.
With authentication on, only the plant's and the controller's own frames get that far, and
one out of place there is a bug that fails the run.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

from ncs.config.build import make_links
from ncs.config.scenario import ScenarioConfig
from ncs.core.errors import ConfigError, ProcessFailure, WireError
from ncs.core.grid import sample_time
from ncs.network.eventqueue import DIRECTIONS, EventQueue, Link, LinkCounters
from ncs.network.keys import RunKeys
from ncs.network.links import Fate, RecordingLink, ReplayLink, flip_bits
from ncs.network.wire import Ack, Advance, Command, Grant, Measurement, decode, encode, encode_with
from ncs.runtime.process import ProcessRuntime
from ncs.runtime.session import ZenohOptions

PEERS = ("plant", "controller", "monitor")
#: Lockstep: how long the relay waits for an answer it is owed (the controller's), or for the
#: plant's next step, before it names the silent one and fails the run.
LOCKSTEP_SILENCE_S = 3.0
PLANT_SILENCE_S = 4.0
#: ... and for the plant's first step after the start, which it must receive and act on first
#: (3.4 s was measured on 2 cores loaded nine deep, where steps then came within 1 s).
FIRST_STEP_S = 30.0
KINDS = {"uplink": Measurement, "downlink": Command}


class Offered(NamedTuple):
    """A validated message as offered to a link, with the frame it came in."""

    message: Any
    frame: bytes

    @property
    def seq(self) -> int:
        """The message's sequence number (what the link counters read)."""
        return self.message.seq


class Scheduler(threading.Thread):
    """Publishes frames at their wall-clock due time (realtime clock) and counts each delivery.

    Parameters
    ----------
    lock : threading.Lock
        The relay's lock, which guards the link counters: taken once for every batch of frames
        due together, not once a frame, since taking it against the receiving thread costs a
        thread switch.
    """

    def __init__(self, lock: threading.Lock) -> None:
        super().__init__(daemon=True, name="relay-scheduler")
        self.lock = lock
        self._heap: list[tuple[int, int, Any, bytes, LinkCounters, int]] = []
        self._order = itertools.count()
        self._cv = threading.Condition()
        self._closed = False

    def schedule(self, due_ns: int, publisher: Any, frame: bytes, counters: LinkCounters, seq: int) -> None:
        """Put ``frame`` on ``publisher`` at ``due_ns`` (``time.time_ns``), then count message ``seq`` delivered."""
        with self._cv:
            heap = self._heap
            order = next(self._order)
            heapq.heappush(heap, (due_ns, order, publisher, frame, counters, seq))
            if heap[0][1] == order:
                # Only a new earliest frame changes the wait: a later one is due after the
                # wait's end anyway, and waking the thread for it costs a switch per frame.
                self._cv.notify()

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()

    def run(self) -> None:
        heap, cv = self._heap, self._cv
        while True:
            with cv:
                now = time.time_ns()
                while not self._closed and (not heap or heap[0][0] > now):
                    cv.wait(None if not heap else (heap[0][0] - now) / 1e9)
                    now = time.time_ns()
                if self._closed and (not heap or heap[0][0] > now):
                    return
                # Every frame due by now, in due order, at one wake: under load they come
                # faster than a thread switch.
                due = []
                while heap and heap[0][0] <= now:
                    due.append(heapq.heappop(heap))
            for entry in due:
                entry[2].put(entry[3])
            with self.lock:
                for _, _, _, frame, counters, seq in due:
                    counters.count_delivery(seq, len(frame))


class WireGate:
    """What one robot's real senders' frames look like, as the relay checks them (lockstep or realtime).

    The tx side is reliable and in order, so each sender's next sequence number is known; a
    measurement is a sample after the last one, on the grid; in lockstep a command answers the
    measurement delivered (:attr:`answering`). A frame that fails raises :class:`WireError`
    with its cause; :meth:`admit` advances the state only for one that passes.
    """

    def __init__(self, robot: int, dt: float, n_samples: int | None, lockstep: bool) -> None:
        self.robot = robot
        self.dt = dt
        self.n_samples = n_samples
        self.lockstep = lockstep
        #: The next sequence number due from each sender.
        self.next_seq = dict.fromkeys(DIRECTIONS, 0)
        self.last_k = -1
        #: Lockstep: (seq, t_deliver, corrupted) of the measurement delivered whose answer the relay awaits.
        self.answering: tuple[int, float, bool] | None = None

    def check_measurement(self, message: Measurement) -> None:
        seq, k = message.seq, message.k
        if message.robot != self.robot:
            raise WireError(f"expected robot {self.robot}, got {message.robot}", "key")
        if seq != self.next_seq["uplink"]:
            raise WireError(f"expected measurement {self.next_seq['uplink']}, got {seq}",
                            "replay" if seq < self.next_seq["uplink"] else "range")
        if not (self.last_k < k and seq <= k and (self.n_samples is None or k < self.n_samples)
                and message.t_sim == sample_time(k, self.dt)):
            raise WireError(f"expected a sample after {self.last_k} on the grid, got k = {k}", "range")

    def check_command(self, message: Command) -> None:
        if message.robot != self.robot:
            raise WireError(f"expected robot {self.robot}, got {message.robot}", "key")
        if message.seq != self.next_seq["downlink"]:
            raise WireError(f"expected command {self.next_seq['downlink']}, got {message.seq}",
                            "replay" if message.seq < self.next_seq["downlink"] else "range")
        if self.lockstep:
            answering = self.answering
            if answering is None or message.meas_seq != answering[0] or message.t_sim != answering[1]:
                raise WireError(f"expected an answer to the measurement delivered ({answering}), got one to "
                                f"{message.meas_seq} at t = {message.t_sim!r}", "protocol")

    def check_answer(self, ack: Ack) -> None:
        answering = self.answering
        if ack.robot != self.robot:
            raise WireError(f"expected robot {self.robot}, got {ack.robot}", "key")
        # -1: the controller could not read what came (CRC, decoding), which the relay's own frame is only if
        # it corrupted it; for a frame it delivered intact, an Ack of -1 answers an outsider's bytes
        # (--insecure), and taking it would let the loop step on without the controller's real answer.
        if answering is None or not (ack.meas_seq == answering[0] or (ack.meas_seq == -1 and answering[2])):
            raise WireError(f"expected an answer to the measurement delivered ({answering}), got an Ack of "
                            f"{ack.meas_seq}", "protocol")

    def check_advance(self, advance: Advance) -> Advance:
        k = advance.k
        if advance.robot != self.robot or not 0 <= advance.meas_sent <= k + 1 or \
                (self.n_samples is not None and k >= self.n_samples) or \
                advance.t_until != sample_time(k + 1, self.dt):
            raise WireError(f"expected an advance of robot {self.robot} to the next sample on the grid, got one "
                            f"to t = {advance.t_until!r} at sample {k}", "protocol")
        return advance

    def admit(self, direction: str, payload: bytes) -> Any:
        """The message of ``payload`` on ``direction``'s tx key, checked; the sender's state moves on."""
        message = decode(payload, KINDS[direction])
        if direction == "uplink":
            self.check_measurement(message)
            self.last_k = message.k
        else:
            self.check_command(message)
        self.next_seq[direction] += 1
        return message


def rx_frame(offered: Offered, t_deliver: float, fate: Fate) -> bytes:
    """The rx-side frame of ``offered`` due at ``t_deliver``, corrupted if its fate says so."""
    if t_deliver == offered.message.t_deliver and not fate.corrupt_bits:
        # The sender's frame says the same (validated) thing: forward it as it came.
        return offered.frame
    frame = encode_with(offered.message, t_deliver=t_deliver)
    return flip_bits(frame, fate.corrupt_bits)


class RelayProcess:
    """Forwards one robot's uplink and downlink through their link models."""

    def __init__(self, run: ProcessRuntime, links: Mapping[str, Link], clock: str, dt: float,
                 robot: int = 0, n_samples: int | None = None) -> None:
        self.run = run
        self.dt = dt
        self.n_samples = n_samples
        self.rejections = run.rejections
        self.strict = run.edge.secure
        self.gate = WireGate(robot, dt, n_samples, lockstep=clock != "realtime")
        self.robot = robot
        self.keys = run.keys.robot(robot)
        self.links = dict(links)
        self.network = EventQueue(self.links)
        self.measurements_received = 0
        self.advances: deque[Advance] = deque()
        self.awaiting_answer = False
        self.t0_ns: int | None = None  # realtime origin, once the start has come
        self._last_t_send = 0.0
        self.cmds_delivered = 0
        self.lock = threading.Lock()
        self.scheduler = Scheduler(self.lock) if clock == "realtime" else None
        self.failure: BaseException | None = None
        #: Set once the report is taken: what comes later (in flight at the stop) is neither
        #: counted nor forwarded, so the report and what the monitor saw delivered agree.
        self.closed = False
        self.blocked_since: float | None = None
        self.blocked_on = ""
        self.plant_heard = time.monotonic()  # the last valid frame from the plant (lockstep)
        self.plant_stepped = False  # a measurement or an Advance has come since the start

    @property
    def _next_seq(self) -> dict[str, int]:
        """The next sequence number due from each sender."""
        return self.gate.next_seq

    @property
    def counters(self) -> dict[str, LinkCounters]:
        return self.network.counters

    # -- receiving (Zenoh's threads) ------------------------------------------------------
    def on_message(self, key: str, payload: bytes) -> None:
        with self.lock:
            if self.failure is not None or self.closed:
                return  # the run is failing (keep its first cause), or its report is taken
            try:
                self.dispatch(key, payload)
            except BaseException as exc:  # handed to the main thread, which fails the run
                self.failure = exc

    def dispatch(self, key: str, payload: bytes) -> None:
        keys = self.keys
        try:
            if key == keys.uplink_tx:
                self._receive("uplink", payload)
                self.plant_heard = time.monotonic()
                self.plant_stepped = True
            elif key == keys.downlink_tx:
                self._receive("downlink", payload)
                self.awaiting_answer = False
                self.gate.answering = None
            elif key == keys.ack:
                self.gate.check_answer(decode(payload, Ack))
                self.awaiting_answer = False
                self.gate.answering = None
            elif key == keys.advance:
                self.advances.append(self.gate.check_advance(decode(payload, Advance)))
                self.plant_heard = time.monotonic()
                self.plant_stepped = True
        except WireError as exc:
            self.rejections.count(key, exc.cause)
            if key == keys.uplink_tx or key == keys.downlink_tx:
                self.counters["uplink" if key == keys.uplink_tx else "downlink"].rejected += 1
            if self.strict and exc.cause in ("range", "protocol") and self.scheduler is None:
                # Authenticated, it is the plant's or the controller's own: a real disagreement.
                raise ProcessFailure(f"relay: {exc}") from exc
            return
        if self.scheduler is None:
            self._serve()

    def _receive(self, direction: str, payload: bytes) -> None:
        message = self.gate.admit(direction, payload)
        if self.scheduler is None:
            self.network.offer(direction, message.t_sim, Offered(message, payload), len(payload))
            if direction == "uplink":
                # The plant has sampled t_k, so everything before t_k is already out; the
                # measurement stands for its Advance to t_{k+1}, computed as the plant does.
                self.measurements_received += 1
                self.advances.append(Advance(self.robot, message.k, sample_time(message.k + 1, self.dt),
                                             message.seq + 1))
        else:
            self._forward_realtime(direction, Offered(message, payload))

    # -- sending --------------------------------------------------------------------------
    def _frame(self, direction: str, offered: Offered, t_deliver: float, fate: Fate) -> tuple[Any, bytes]:
        """The rx-side frame of ``offered`` due at ``t_deliver``, corrupted if its fate says so."""
        publisher = self._up_pub if direction == "uplink" else self._down_pub
        return publisher, rx_frame(offered, t_deliver, fate)

    def _forward_realtime(self, direction: str, offered: Offered) -> None:
        # Wall-clock seconds since the start (0 for a message that overtook the start signal);
        # never backwards, as the link models require.
        elapsed = 0.0 if self.t0_ns is None else (time.time_ns() - self.t0_ns) / 1e9
        t_send = max(self._last_t_send, elapsed)
        self._last_t_send = t_send
        message, size = offered.message, len(offered.frame)
        fate = self.links[direction].offer(t_send, size)
        counters = self.counters[direction]
        counters.count_offer(size, fate)
        for delay in fate.delays:
            publisher, frame = self._frame(direction, offered, message.t_sim + delay, fate)
            if delay <= 0.0:
                publisher.put(frame)
                counters.count_delivery(message.seq, len(frame))
            else:
                self.scheduler.schedule(time.time_ns() + round(delay * 1e9), publisher, frame, counters, message.seq)

    # -- lockstep -------------------------------------------------------------------------
    def _serve(self) -> None:
        """Serve pending advances as far as the messages received so far allow."""
        network = self.network
        while self.advances:
            if self.awaiting_answer:
                return self._block("the controller's answer")
            request = self.advances[0]
            if self.measurements_received < request.meas_sent:
                # An explicit Advance may overtake a measurement sent on another key.
                return self._block(f"measurement {request.meas_sent - 1}")
            delivery = network.next_delivery(request.t_until)
            if delivery is None:
                self._grant(request)
                continue
            self.blocked_since = None
            publisher, frame = self._frame(delivery.direction, delivery.message, delivery.t_deliver,
                                           delivery.fate)
            if delivery.direction == "uplink":
                publisher.put(frame)
                self.awaiting_answer = True
                self.gate.answering = (delivery.message.seq, delivery.t_deliver, bool(delivery.fate.corrupt_bits))
                continue
            self.cmds_delivered += 1
            if network.idle_before(request.t_until):
                # The window's last delivery: its grant is known already, and goes first. The plant
                # resumes once it holds both; on the loop's path is then the command's hop alone,
                # not the command's and then the grant's one behind it.
                self._grant(request)
            publisher.put(frame)
        self.blocked_since = None

    def _grant(self, request: Advance) -> None:
        """Grant ``request``'s window (everything due before its end is out) and take it off the queue."""
        self._grant_pub.put(encode(Grant(self.robot, request.t_until, self.network.horizon, self.cmds_delivered)))
        self.advances.popleft()

    def _check_silence(self) -> None:
        """Lockstep: fail the run, naming the peer, when one the loop waits for has gone silent."""
        now = time.monotonic()
        if self.blocked_since is not None and now - self.blocked_since > LOCKSTEP_SILENCE_S:
            silent = "controller" if self.awaiting_answer else "plant"
            raise ProcessFailure(f"relay: the {silent} is silent: expected {self.blocked_on} within "
                                 f"{LOCKSTEP_SILENCE_S:g} s, got nothing")
        if self.blocked_since is None and not self.advances:
            bound, what = (PLANT_SILENCE_S, "next step") if self.plant_stepped else \
                (FIRST_STEP_S, "first step after the start")
            if now - self.plant_heard > bound:
                raise ProcessFailure(f"relay: the plant is silent: expected its {what} within {bound:g} s, "
                                     "got nothing")

    def _block(self, what: str) -> None:
        if self.blocked_since is None:
            self.blocked_since = time.monotonic()
        self.blocked_on = what

    # -- entry ----------------------------------------------------------------------------
    def execute(self) -> dict:
        run = self.run
        self._up_pub = run.declare_publisher(self.keys.uplink_rx)
        self._down_pub = run.declare_publisher(self.keys.downlink_rx)
        self._grant_pub = run.declare_publisher(self.keys.grant)
        for key in (self.keys.uplink_tx, self.keys.downlink_tx, self.keys.ack, self.keys.advance):
            run.subscribe(key, self.on_message)
        run.announce()
        if self.scheduler is not None:
            self.scheduler.start()
        t0_ns = run.wait_for_start()
        with self.lock:
            self.t0_ns = t0_ns
            self.plant_heard = time.monotonic()
        while not run.stopped:
            run.next_message(0.1)
            with self.lock:
                if isinstance(self.failure, ProcessFailure):  # already says "relay: …"
                    raise self.failure
                if self.failure is not None:
                    raise ProcessFailure(f"relay: {self.failure}") from self.failure
                if self.scheduler is None:
                    self._check_silence()
        if self.scheduler is not None:
            self.scheduler.close()
            self.scheduler.join(timeout=2.0)
        with self.lock:
            self.closed = True
            return {"links": self.network.report(),
                    "models": {d: m.describe() for d, m in self.links.items()}}


def build_links(config: ScenarioConfig, seed: int, robot: int = 0,
                replay: Mapping[str, Any] | None = None) -> dict[str, RecordingLink]:
    """The relay's links: the scenario's network (or a replayed fate log), each recording its fates."""
    if replay is not None:
        missing = [d for d in DIRECTIONS if d not in replay]
        if missing:
            raise ConfigError(f"--replay-fates: expected a log with uplink and downlink, missing {missing}")
        models = {d: ReplayLink(replay[d]) for d in DIRECTIONS}
    else:
        models = make_links(config.network, seed, robot)
    return {d: RecordingLink(m) for d, m in models.items()}


def describe_links(config: ScenarioConfig, seed: int, robot: int = 0) -> dict[str, str]:
    """The effective model of every link, one line each (``ncs relay --describe``)."""
    return {d: m.describe() for d, m in make_links(config.network, seed, robot).items()}


def run_relay(run_id: str, options: ZenohOptions, clock: str, config: ScenarioConfig, seed: int,
              robot: int = 0, replay: Mapping[str, Any] | None = None,
              save: Callable[[dict, dict], None] | None = None) -> tuple[dict, dict]:
    """Entry point of ``ncs relay``: returns the report and the fate log.

    ``save(report, fates)`` runs before the relay says it is done, so that whoever waits for
    "done" finds the files written.
    """
    links = build_links(config, seed, robot, replay)
    with ProcessRuntime("relay", RunKeys(run_id), options, peers=PEERS) as run:
        fates: dict[str, list[dict[str, Any]]] = {}

        def keep(report: dict) -> None:
            fates.update(fates_of(links))
            if save is not None:
                save(report, fates)

        return run.serve(RelayProcess(run, links, clock, config.dt, robot, config.n_samples).execute, keep), fates


def fates_of(links: Mapping[str, RecordingLink]) -> dict[str, list[dict[str, Any]]]:
    """The fate log of every link."""
    return {d: link.log.records for d, link in links.items()}
