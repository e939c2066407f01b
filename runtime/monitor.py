"""The passive monitor: counts every data-plane message and byte per key, trusting no one.

It subscribes to ``ncs/<run>/data/**`` and never publishes on the data plane. Counting
happens in Zenoh's callback (two dictionary updates, no wait), because the monitor sees
every data-plane message and on two cores its CPU share slows the loop it watches.

It trusts no one's counts, but it does check who wrote each frame: with authentication on,
only frames whose MAC verifies for their key's writer are counted; anything else (injected,
replayed, moved to another key) is counted apart in the report's ``rejected``. After the
stop it counts on until every process that writes on the data plane has said "done" (each
says so on its own session after its last frame, and a session's frames reach the monitor in
order, so then all of theirs are in); a fleet's monitor, not told its workers, finds them by
their liveliness tokens. A writer that is gone (its token vanished) is waited for no more once
the authenticated traffic has been quiet for ``DRAIN_S``. Never longer than ``DRAIN_MAX_S``,
so that no trickle of junk, and no writer that died, can keep it from finishing
(:class:`WritersDone`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from ncs.config.fleet import MAX_ROBOTS
from ncs.core.errors import ConfigError, WireError
from ncs.network.keys import RunKeys, parse_data_key
from ncs.network.wire import Command, Measurement, Status, decode
from ncs.runtime.process import ProcessRuntime
from ncs.runtime.session import ZenohOptions

PEERS = ("plant", "controller", "relay")
DRAIN_S = 0.2
DRAIN_MAX_S = 2.0
#: At most this many writers that said no "done" are named in the report's ``drain``.
MAX_NAMED_MISSING = 16
#: At most this many writers are found by their tokens (a fleet's largest: two workers a robot, and
#: the relay); tokens are not authenticated, so an outsider's are bounded too.
MAX_WRITERS = 2 * MAX_ROBOTS + 1
#: How often the monitor looks whether it may finish, after the stop.
FINISH_POLL_S = 0.005


class DataPlaneCounter:
    """Messages and bytes per key expression, updated from Zenoh's callbacks.

    ``rejections`` (``--insecure``, where the edge checks sizes only): a frame on a tx key counts
    only if it is a measurement (uplink) or a command (downlink), else it is counted there by
    cause. Plants and controllers never send anything else; a frame on an rx key still counts
    whatever it holds, since the relay delivers frames it corrupted on purpose.
    """

    def __init__(self, rejections: Any = None) -> None:
        self.messages: dict[str, int] = {}
        self.bytes: dict[str, int] = {}
        self.last_ns = time.monotonic_ns()
        self._lock = threading.Lock()
        self._rejections = rejections

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        payload = sample.payload
        size = len(payload)
        if self._rejections is not None and key.endswith("/tx"):
            try:
                decode(payload if type(payload) is bytes else payload.to_bytes(),
                       Measurement if "/uplink/" in key else Command)
            except WireError as exc:
                self._rejections.count(key, exc.cause)
                return
        with self._lock:
            self.messages[key] = self.messages.get(key, 0) + 1
            self.bytes[key] = self.bytes.get(key, 0) + size
            self.last_ns = time.monotonic_ns()

    def report(self) -> dict[str, dict[str, int]]:
        """``{"r0/uplink/tx": {"messages": n, "bytes": b}, …}``; keys outside the data plane are skipped."""
        counts: dict[str, dict[str, int]] = {}
        with self._lock:
            for key, n in self.messages.items():
                try:
                    _, robot, direction, side = parse_data_key(key)
                except ConfigError:
                    continue
                entry = counts.setdefault(f"{robot}/{direction}/{side}", {"messages": 0, "bytes": 0})
                entry["messages"] += n
                entry["bytes"] += self.bytes[key]
        return counts


class WritersDone:
    """Which of the data plane's writers have said "done", and which are gone.

    ``writers``: the processes known to write on the data plane. ``discover`` (a fleet's monitor,
    which is not told its workers): a test of a process's name; every live process so named is a
    writer too, as its liveliness token shows (:meth:`on_peer`). Neither: never all in (the quiet
    rule of :meth:`ending`).
    """

    def __init__(self, keys: RunKeys, writers: tuple[str, ...] | None, rejections: Any,
                 discover: Callable[[str], bool] | None = None) -> None:
        self.keys = keys
        self.writers: set[str] | None = None if writers is None and discover is None else set(writers or ())
        self.discover = discover
        self.rejections = rejections
        self.finished: set[str] = set()
        #: Writers whose liveliness token vanished (a killed process's, once its connection drops).
        self.gone: set[str] = set()

    def on_peer(self, name: str, alive: bool) -> None:
        """A process's liveliness token appeared (``alive``) or vanished (:meth:`ProcessRuntime.watch_peers`)."""
        if self.writers is None:
            return
        if alive:
            if self.discover is not None and self.discover(name) and len(self.writers) < MAX_WRITERS:
                self.writers.add(name)
            self.gone.discard(name)  # back (a client that reconnected)
        elif name in self.writers:
            self.gone.add(name)

    def on_status(self, key: str, payload: bytes) -> None:
        """An admitted status frame (the edge checked its MAC): a "done" on its own role's key counts."""
        try:
            status = decode(payload, Status)
        except WireError as exc:
            self.rejections.count(key, exc.cause)
            return
        if status.state == "done" and status.role in (self.writers or ()) and key == self.keys.status(status.role):
            self.finished.add(status.role)

    def ending(self, quiet_s: float) -> str | None:
        """How the count after the stop may end now, the authenticated traffic quiet for ``quiet_s``
        (None: not yet): "done" once every writer said so; "gone" once those that did not are gone
        and the traffic has been quiet for :data:`DRAIN_S` (a token's withdrawal may overtake its
        process's last frames, and anyone may withdraw a token); "quiet" knowing no writers, after
        :data:`DRAIN_S` of quiet. A writer held up (a busy CPU) goes quiet for a while and then puts
        its last frames, so quiet alone ends no count whose writers are known. The caller bounds the
        wait by :data:`DRAIN_MAX_S`.
        """
        if self.writers is None:
            return "quiet" if quiet_s >= DRAIN_S else None
        pending = self.writers - self.finished
        if not pending:
            return "done"
        return "gone" if pending <= self.gone and quiet_s >= DRAIN_S else None


def run_monitor(run_id: str, options: ZenohOptions, save: Callable[[dict], None] | None = None,
                peers: tuple[str, ...] = PEERS, writers: tuple[str, ...] | None = PEERS,
                brief: Callable[[dict], dict] | None = None, discover: Callable[[str], bool] | None = None) -> dict:
    """Entry point of ``ncs monitor``: count until the orchestrator says stop.

    ``save(report)`` runs before the monitor says it is done (with ``brief(report)`` only, if given:
    a fleet's counts outgrow a status frame); ``peers``: whom it waits for
    (a fleet's monitor, only for the relay, which waits for every worker); ``writers`` and
    ``discover``: the processes that write on the data plane, whose "done" ends the count
    (:class:`WritersDone`). The report's ``drain`` says how the count ended and what it waited for.
    """
    with ProcessRuntime("monitor", RunKeys(run_id), options, peers=peers) as run:
        counter = DataPlaneCounter(None if run.edge.secure else run.rejections)
        run.subscribe_samples(run.keys.data_plane, counter.on_sample)
        done = WritersDone(run.keys, writers, run.rejections, discover)
        if discover is not None:
            run.subscribe(run.keys.all_status, done.on_status)
        else:
            for writer in writers or ():
                run.subscribe(run.keys.status(writer), done.on_status)
        if done.writers is not None:
            # With history: the tokens of processes that were up before this subscriber count too.
            run.watch_peers(done.on_peer, history=True)
        run.announce()

        def count() -> dict:
            run.wait_for_start()
            while not run.stopped:
                run.next_message(0.1)
            # The stop may overtake data from other publishers: count on until every writer is done (or
            # gone, or, knowing none, the traffic is quiet: admitted frames only update last_ns), within a bound.
            began = time.monotonic()
            give_up = began + DRAIN_MAX_S
            while (ending := done.ending((time.monotonic_ns() - counter.last_ns) / 1e9)) is None \
                    and time.monotonic() < give_up:
                time.sleep(FINISH_POLL_S)
            missing = sorted((done.writers or set()) - done.finished)
            return {"keys": counter.report(),
                    "drain": {"ended": ending or "cap", "waited_s": round(time.monotonic() - began, 3),
                              "writers": sorted(done.writers) if done.writers is not None else None,
                              "missing": missing[:MAX_NAMED_MISSING]}}

        return run.serve(count, save, brief)
