"""``ncs start``: start, stop and collect a run whose four processes were started by hand.

The :class:`~ncs.runtime.supervisor.Orchestrator` of ``ncs run`` does it all but launch
them: it waits until plant, controller, relay and monitor report ready on
``ncs/<run>/ctl/status/<role>``, publishes ``start``, waits for the plant's final report,
publishes ``stop``, collects the other reports and writes the run directory. Here nothing is
spawned; instead

- while it waits it says, every few seconds, which processes it has not heard from;
- a process is gone when its liveliness token ``ncs/<run>/alive/<role>`` is withdrawn and no final
  report follows within ``REPORT_GRACE_S`` (there is no child to poll; a report may trail the
  withdrawal, which travels apart), and the run then fails naming it;
- before it stops listening it fetches the trace files of the processes that serve theirs
  (``--serve-files``, :mod:`ncs.runtime.files`); the others must have written them into the
  same directory (``--out``) as ``ncs start``'s.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from ncs.core.errors import ProcessFailure
from ncs.loop.tracefile import write_json_atomic
from ncs.network.keys import RunKeys
from ncs.runtime.files import fetch_served_files
from ncs.runtime.process import ANNOUNCE_EVERY_S
from ncs.runtime.supervisor import REPORT_GRACE_S, Orchestrator, RunRequest, run_distributed

#: How long ``ncs start`` waits for the processes to be ready (they are started by hand).
ATTACH_READY_TIMEOUT_S = 600.0


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _and(names: tuple[str, ...]) -> str:
    """"relay, monitor and plant-w0"."""
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


class AttachedRun(Orchestrator):
    """One run of hand-started processes under the key prefix ``ncs/<key_id>/``."""

    def __init__(self, request: RunRequest, key_id: str, progress: Any = None,
                 say: Callable[[str], None] = _stderr, **more: Any) -> None:
        # ``more``: what a run of other processes takes (a fleet's per_process), for the class it is mixed with.
        super().__init__(request, progress=progress, **more)
        self.keys = RunKeys(key_id)
        self.say = say
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        #: When each process that went away was seen going (monotonic s).
        self._gone: dict[str, float] = {}
        self._began = time.monotonic()
        self._announced = self._began
        self.fetched: list[str] = []

    # -- the Orchestrator's hooks ---------------------------------------------------------------
    def _spawn(self, options: Any) -> None:
        """Nothing to launch: say what is expected."""
        self._began = self._announced = time.monotonic()
        self.say(f"ncs start: waiting for {_and(self.roles)} on {self.keys.root}/ "
                 f"(each started with --run-id {self.keys.run_id})")

    def _unused_run_id(self, session: Any) -> None:
        """Keep the given id: the processes started by hand are live under it, which is the point."""

    def _on_session(self, session: Any) -> None:
        import zenoh

        self._delete = zenoh.SampleKind.DELETE
        session.liveliness().declare_subscriber(self.keys.all_alive, self._on_liveliness, history=True)

    def _on_liveliness(self, sample: Any) -> None:
        """On Zenoh's thread: note who came and who went (no waiting)."""
        role = str(sample.key_expr).rsplit("/", 1)[-1]
        if role not in self.roles:
            return
        with self._lock:
            if sample.kind == self._delete:
                self._alive.discard(role)
                self._gone.setdefault(role, time.monotonic())
            else:
                self._alive.add(role)

    def _drain(self) -> None:
        super()._drain()
        missing = [role for role in self.roles if role not in self.statuses]
        now = time.monotonic()
        if missing and now - self._announced >= ANNOUNCE_EVERY_S:
            self._announced = now
            with self._lock:
                seen = sorted(self._alive & set(missing))
            joining = f" ({', '.join(seen)} connected, not ready yet)" if seen else ""
            self.say(f"ncs start: waiting for {', '.join(missing)}{joining} on {self.keys.root}/ "
                     f"({now - self._began:.0f} s; gives up after {self.request.ready_timeout_s:.0f} s)")

    def _dead_child(self) -> str | None:
        with self._lock:
            # Its "done" may trail the withdrawal of its token (they travel apart): fail once it is overdue.
            gone = [role for role, when in self._gone.items()
                    if role not in self.reports and time.monotonic() - when >= REPORT_GRACE_S]
        if gone:
            return (f"process '{gone[0]}' went away before its final report (its liveliness token "
                    f"{self.keys.alive(gone[0])} was withdrawn; see its own output)")
        return None

    def _after_reports(self, session: Any) -> None:
        """Fetch the trace files of the processes that serve them, while the session is still open.

        The relay's and the monitor's reports came with their status; written here, the run
        directory holds them wherever those processes ran.
        """
        out = self.request.out_dir
        self.fetched = [path.name for path in fetch_served_files(session, self.keys, out)]
        for role in ("relay", "monitor"):
            if not (out / f"{role}_report.json").is_file():
                write_json_atomic(out / f"{role}_report.json", self.reports[role])
        for name in ("plant_trace.csv", "controller_log.csv"):
            if not (self.request.out_dir / name).is_file():
                role = "plant" if name.startswith("plant") else "controller"
                raise ProcessFailure(
                    f"ncs start: expected {name} in {self.request.out_dir} (start the {role} with --out "
                    f"{self.request.out_dir}, or with --serve-files when it runs on another host), got none")


def run_attached(request: RunRequest, key_id: str, progress: Any = None,
                 say: Callable[[str], None] = _stderr) -> dict[str, Any]:
    """Start, stop and collect the hand-started run ``key_id``; SIGINT/SIGTERM end it cleanly."""
    return run_distributed(request, progress, AttachedRun(request, key_id, progress, say))
