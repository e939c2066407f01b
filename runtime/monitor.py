"""The passive monitor: counts every data-plane message and byte per key, trusting no one.

It subscribes to ``ncs/<run>/data/**`` and never publishes on the data plane. Counting
happens in Zenoh's callback (two dictionary updates, no wait), because the monitor sees
every data-plane message and on two cores its CPU share slows the loop it watches.

It trusts no one's counts, but it does check who wrote each frame: with authentication on,
only frames whose MAC verifies for their key's writer are counted; anything else (injected,
replayed, moved to another key) is counted apart in the report's ``rejected``. After the
stop it counts on until every process that writes on the data plane has said "done" (each
says so on its own session after its last frame, and a session's frames reach the monitor in
order, so then all of theirs are in) or is gone; a monitor that does not know its writers
counts on until the authenticated traffic has been quiet for ``DRAIN_S``. Never longer than
``DRAIN_MAX_S``, so that no trickle of junk, and no writer that died, can keep it from
finishing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from ncs.core.errors import ConfigError, WireError
from ncs.network.keys import RunKeys, parse_data_key
from ncs.network.wire import Status, decode
from ncs.runtime.process import ProcessRuntime
from ncs.runtime.session import ZenohOptions

PEERS = ("plant", "controller", "relay")
DRAIN_S = 0.2
DRAIN_MAX_S = 2.0
#: How often the monitor looks whether it may finish, after the stop.
FINISH_POLL_S = 0.005


class DataPlaneCounter:
    """Messages and bytes per key expression, updated from Zenoh's callbacks."""

    def __init__(self) -> None:
        self.messages: dict[str, int] = {}
        self.bytes: dict[str, int] = {}
        self.last_ns = time.monotonic_ns()
        self._lock = threading.Lock()

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        size = len(sample.payload)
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
    """Which of the data plane's writers have said "done", or are gone (``writers`` None: never all of them)."""

    def __init__(self, keys: RunKeys, writers: tuple[str, ...] | None, rejections: Any) -> None:
        self.keys = keys
        self.writers = writers
        self.rejections = rejections
        self.finished: set[str] = set()
        #: Writers whose liveliness token vanished (a killed process's, once its connection drops):
        #: nothing more comes from them, so the count need not wait for their "done".
        self.gone: set[str] = set()

    def on_peer(self, role: str, alive: bool) -> None:
        """A peer's liveliness token appeared (``alive``) or vanished (:meth:`ProcessRuntime.watch_peers`)."""
        if not alive and role in (self.writers or ()):
            self.gone.add(role)

    def on_status(self, key: str, payload: bytes) -> None:
        """An admitted status frame (the edge checked its MAC): a "done" on its own role's key counts."""
        try:
            status = decode(payload, Status)
        except WireError as exc:
            self.rejections.count(key, exc.cause)
            return
        if status.state == "done" and status.role in (self.writers or ()) and key == self.keys.status(status.role):
            self.finished.add(status.role)

    @property
    def all_in(self) -> bool:
        return self.writers is not None and self.finished.issuperset(self.writers)

    def may_finish(self, quiet_s: float) -> bool:
        """Whether the count after the stop is complete, the authenticated traffic quiet for ``quiet_s``.

        With its writers known, only once each of them is done or gone: a writer held up (a busy CPU)
        goes quiet for a while and then puts its last frames, so quiet is no sign of the end. Knowing none,
        once quiet for :data:`DRAIN_S`. The caller bounds the wait by :data:`DRAIN_MAX_S` either way.
        """
        if self.writers is None:
            return quiet_s >= DRAIN_S
        return self.finished.union(self.gone).issuperset(self.writers)


def run_monitor(run_id: str, options: ZenohOptions, save: Callable[[dict], None] | None = None,
                peers: tuple[str, ...] = PEERS, writers: tuple[str, ...] | None = PEERS,
                brief: Callable[[dict], dict] | None = None) -> dict:
    """Entry point of ``ncs monitor``: count until the orchestrator says stop.

    ``save(report)`` runs before the monitor says it is done (with ``brief(report)`` only, if given:
    a fleet's counts outgrow a status frame); ``peers``: whom it waits for
    (a fleet's monitor, only for the relay, which waits for every worker); ``writers``: the
    processes that write on the data plane, whose "done" ends the count (None: the quiet rule
    only).
    """
    counter = DataPlaneCounter()
    with ProcessRuntime("monitor", RunKeys(run_id), options, peers=peers) as run:
        run.subscribe_samples(run.keys.data_plane, counter.on_sample)
        done = WritersDone(run.keys, writers, run.rejections)
        for writer in writers or ():
            run.subscribe(run.keys.status(writer), done.on_status)
        if writers:
            run.watch_peers(done.on_peer)
        run.announce()

        def count() -> dict:
            run.wait_for_start()
            while not run.stopped:
                run.next_message(0.1)
            # The stop may overtake data from other publishers: count on until every writer is done (or,
            # knowing none, the traffic is quiet: admitted frames only update last_ns), within a bound.
            give_up = time.monotonic() + DRAIN_MAX_S
            while not done.may_finish((time.monotonic_ns() - counter.last_ns) / 1e9) \
                    and time.monotonic() < give_up:
                time.sleep(FINISH_POLL_S)
            return {"keys": counter.report()}

        return run.serve(count, save, brief)
